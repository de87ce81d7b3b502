"""Pydantic request and response models of the REST API (they make the OpenAPI at /docs).

Numbers are strict (a JSON number, not a string or a boolean) and must be finite: NaN,
Infinity and overflowing literals such as 1e999 are refused with 422 before the controller
sees them. The controller checks everything that depends on the robot or the motion
(limits, T_min, the largest gamma and period).
"""

from __future__ import annotations

from typing import Annotated, Literal

from pydantic import BaseModel, ConfigDict, Field

from server.records import (CommandResult, JSONObject, JSONValue, LoopTiming,  # noqa: F401
                            MotionInfo, ProgramEntryResolved, ProgramResult, ProgramStatus,
                            ProgramSummary, Setpoint, State)

FiniteFloat = Annotated[float, Field(strict=True, allow_inf_nan=False)]
Period = Annotated[float, Field(strict=True, allow_inf_nan=False, gt=0,
                                description="period the motion is played at, s")]
MotionName = Annotated[str, Field(min_length=1, max_length=200, description="library motion name")]


class _Request(BaseModel):
    model_config = ConfigDict(extra="forbid")


class CommandRequest(_Request):
    """Switch motion and/or period. A motion alone plays at its nominal period; a period
    alone applies to the current motion."""

    motion: MotionName | None = None
    period: Period | None = None

    model_config = ConfigDict(extra="forbid", json_schema_extra={
        "examples": [{"motion": "horizontal_circle", "period": 7.0}]})


class ModeRequest(_Request):
    """Phase gain: 0 = AS (trajectory tracking), > 0 = AOS (orbital, limit-cycle tracking)."""

    gamma: Annotated[float, Field(strict=True, allow_inf_nan=False, ge=0)]


# the request form of a timeline row; `ProgramEntryResolved` is the form a program's status
# shows (every motion named, the sets' triggers), `server.runtime.commands.ProgramEntry` the
# runtime's (motions by id)
class ProgramEntry(_Request):
    """One row of a timeline: at `t` s after the start, switch to motion/period."""

    t: Annotated[float, Field(strict=True, allow_inf_nan=False, ge=0, le=24 * 3600)]
    motion: MotionName | None = None
    period: Period | None = None


class ProgramRequest(_Request):
    entries: Annotated[list[ProgramEntry], Field(min_length=1, max_length=1000)]

    model_config = ConfigDict(extra="forbid", json_schema_extra={"examples": [{"entries": [
        {"t": 0, "motion": "horizontal_circle", "period": 12},
        {"t": 60, "period": 9}, {"t": 120, "motion": "centre"}]}]})


class Error(BaseModel):
    """Every refusal: one line in `detail`, and the facts beside it (which key, what is allowed,
    which joint), named per refusal."""

    detail: str = Field(description="one line saying what was wrong and what is allowed")
    model_config = ConfigDict(extra="allow")


class FieldError(BaseModel):
    """One of a malformed request's errors, as pydantic reports it."""

    type: str = Field(description="pydantic's error type, e.g. less_than_equal, missing")
    loc: list[JSONValue] = Field(description="where: body/query/path, then the field's path")
    msg: str
    input: JSONValue = Field(None, description="what was sent there (long values cut)")


class InvalidRequest(Error):
    """A request the routes could not read (422): the first error in words in `detail`, the
    field it names in `field`, and every error (at most 5) in `errors`."""

    field: str = Field(description="the first error's field, dotted (`radius`, `sets.0.period`)")
    errors: list[FieldError]


class RuntimeHealth(BaseModel):
    alive: bool = Field(description="the runtime process (the CPG loop) runs")
    pid: int | None
    generation: int = Field(description="0 for the first runtime, +1 per restart after a crash")
    shared_memory: str | None = Field(description="name of the frame segment (under /dev/shm)")
    died_at: float | None = Field(description="CLOCK_MONOTONIC time (s) at which the last runtime "
                                              "death was noticed; null if none")
    restarts: int


class HistoryHealth(BaseModel):
    writable: bool
    reason: str | None


class ConsoleHealth(BaseModel):
    requested: bool
    running: bool
    reason: str | None
    url: str | None


class Health(BaseModel):
    status: Literal["ok", "degraded"]
    reasons: list[str]
    loop_alive: bool
    runtime: RuntimeHealth
    history: HistoryHealth
    console: ConsoleHealth
    loop_overrun_share: float = Field(description="share of the loop's periods over its timing "
                                                  "window that overran (0..1)")
    station: Literal["still", "moving", "stopped", "settling", "fault"] = Field(
        description="the station's state (docs/safety.md)")
    stops_unrecorded: int = Field(description="stops applied since the service started that "
                                              "the history could not take")
    faults: int
    last_fault: JSONObject | None     # {"message", "t" (CPG s), "wall" (unix s), "count"}
    time: float
    stream_clients: int
    warnings: list[str] = Field(
        default_factory=list, description="settings that expose the robot (e.g. a non-loopback "
                                          "bind without ICPG_TOKEN); logged at start too")


class Limits(BaseModel):
    lower: list[float]
    upper: list[float]
    max_velocity: list[float]


class Gains(BaseModel):
    B: list[float]
    K: list[float]
    D: list[float]
    gamma: float
    p: JSONValue                      # the psi form: "auto", null (exact psi) or a number


class Robot(BaseModel):
    name: str
    joints: list[str]
    n: int
    ee_frame: str
    limits: Limits
    gains: Gains
    rest_posture: list[float]
    dt: float
    loop_rate: float
    max_gamma: float
    max_period: float


class HistoryItem(BaseModel):
    id: int
    ts: float = Field(description="unix time, s")
    kind: str
    accepted: bool
    status_code: int
    client: str
    message: str
    request: JSONValue
    changed: list[str]
    previous: JSONObject
    new: JSONObject
    station: str = Field(description="the icpg serve station that wrote the row")
    seq: int | None = Field(None, description="loop sequence number of the first frame that "
                                              "showed an accepted command")
    t: float | None = Field(None, description="CPG time at which it took effect, s")


class HistoryPage(BaseModel):
    total: int
    offset: int
    limit: int
    items: list[HistoryItem]
