"""Pydantic request and response models of the REST API (they make the OpenAPI at /docs).

Numbers are strict (a JSON number, not a string or a boolean) and must be finite: NaN,
Infinity and overflowing literals such as 1e999 are refused with 422 before the controller
sees them. The controller checks everything that depends on the robot or the motion
(limits, T_min, the largest gamma and period).
"""

from __future__ import annotations

from typing import Annotated, Any, Literal

from pydantic import BaseModel, ConfigDict, Field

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


class ProgramEntry(_Request):
    """One row of a timeline: at `t` s after the start, switch to motion/period."""

    t: Annotated[float, Field(strict=True, allow_inf_nan=False, ge=0, le=24 * 3600)]
    motion: MotionName | None = None
    period: Period | None = None


class ProgramRequest(_Request):
    entries: Annotated[list[ProgramEntry], Field(min_length=1, max_length=1000)]

    model_config = ConfigDict(extra="forbid", json_schema_extra={"examples": [{"entries": [
        {"t": 0, "motion": "horizontal_circle", "period": 10},
        {"t": 26, "period": 7}, {"t": 48, "motion": "vertical_circle", "period": 7}]}]})


class Setpoint(BaseModel):
    motion: str
    period: float | None
    gamma: float
    held: bool


class CommandResult(BaseModel):
    accepted: bool
    kind: str
    message: str
    changed: list[str]
    previous: Setpoint
    new: Setpoint
    t: float = Field(description="CPG time at which the change was applied, s")
    seq: int = Field(description="loop sequence number at which the change was applied")


class ProgramEntryResolved(BaseModel):
    t: float
    motion: str
    period: float | None


class ProgramStatus(BaseModel):
    state: Literal["none", "running", "finished", "cancelled"]
    entries: list[ProgramEntryResolved]
    next_index: int
    elapsed: float
    client: str | None
    next_t: float | None


class ProgramResult(BaseModel):
    accepted: bool = True
    message: str = ""
    program: ProgramStatus


class Error(BaseModel):
    detail: Any = Field(description="one line saying what was wrong and what is allowed "
                                    "(a list of errors for malformed bodies)")
    model_config = ConfigDict(extra="allow")


class Health(BaseModel):
    status: Literal["ok", "degraded"]
    reasons: list[str]
    loop_alive: bool
    faults: int
    last_fault: dict[str, Any] | None
    time: float
    stream_clients: int


class Limits(BaseModel):
    lower: list[float]
    upper: list[float]
    max_velocity: list[float]


class Gains(BaseModel):
    B: list[float]
    K: list[float]
    D: list[float]
    gamma: float
    p: Any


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


class MotionInfo(BaseModel):
    name: str
    kind: Literal["periodic", "posture"]
    nominal_period: float | None
    t_min: float
    description: str


class LoopTiming(BaseModel):
    target_rate_hz: float
    rate_hz: float
    mean_period_ms: float
    p99_period_ms: float
    max_period_ms: float
    p99_period_error_ms: float
    mean_work_ms: float
    p99_work_ms: float
    ticks: int
    steps: int
    overruns: int
    skipped: int
    errors: int
    window: int


class ProgramSummary(BaseModel):
    state: str
    next_index: int
    elapsed: float
    next_t: float | None
    length: int


class State(BaseModel):
    time: float = Field(description="CPG time, s")
    seq: int
    phase: float = Field(description="CPG phase phi, s")
    motion: str
    period: float | None
    gamma: float
    mode: Literal["AS", "AOS"]
    held: bool
    resume_motion: str | None
    resume_period: float | None
    q: list[float] = Field(description="reference position, rad")
    dq: list[float] = Field(description="reference velocity, rad/s")
    ddq: list[float] = Field(description="reference acceleration, rad/s^2")
    ee: list[float] = Field(description="end-effector position of the reference, m")
    mq: list[float] = Field(description="measured (simulated) position, rad")
    mdq: list[float] = Field(description="measured (simulated) velocity, rad/s")
    lyapunov: float
    converged: bool
    converged_threshold: float
    psi_mode: str
    program: ProgramSummary
    loop: LoopTiming


class HistoryItem(BaseModel):
    id: int
    ts: float = Field(description="unix time, s")
    kind: str
    accepted: bool
    status_code: int
    client: str
    message: str
    request: Any
    changed: list[str]
    previous: dict[str, Any]
    new: dict[str, Any]


class HistoryPage(BaseModel):
    total: int
    offset: int
    limit: int
    items: list[HistoryItem]
