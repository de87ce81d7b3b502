"""The service's typed records: what the controller returns, the routes serve and the console reads.

One set of pydantic models, built once by the controller (`server.controller.Controller`) and
served as they are by the REST routes (they make the OpenAPI schema at /docs). Units: s, rad,
rad/s, rad/s^2, m, ms for loop timing.
"""

from __future__ import annotations

from typing import Annotated, Literal

from pydantic import BaseModel, Field, GetPydanticSchema, JsonValue, model_validator
from pydantic_core import core_schema

#: a JSON value (what `json.loads` returns) for type checkers; pydantic takes it as any value,
#: unchecked and published as any value in the OpenAPI schema, as before the alias (its own
#: `JsonValue` would check every value again and add a schema of its own)
JSONValue = Annotated[JsonValue,
                      GetPydanticSchema(lambda _type, _handler: core_schema.any_schema())]
#: a JSON object
JSONObject = dict[str, JSONValue]

ProgramState = Literal["none", "running", "paused", "finished", "cancelled"]
StationState = Literal["still", "moving", "stopped", "settling", "fault"]


class Setpoint(BaseModel):
    """What the CPG is told to do."""

    motion: str = Field(description="motion name; 'hold' while a posture is held")
    period: float | None = Field(description="s; None for a posture")
    gamma: float
    held: bool
    station: StationState | None = Field(
        default=None, description="the station's state (docs/safety.md): still, moving, "
                                  "stopped, settling or fault")


class CommandResult(BaseModel):
    """An accepted command: what changed, and when the runtime applied it."""

    accepted: bool
    kind: str
    message: str
    changed: list[str]
    previous: Setpoint
    new: Setpoint
    t: float = Field(description="CPG time at which the change was applied, s")
    seq: int = Field(description="loop sequence number at which the change was applied")
    recorded: bool = Field(default=True, description="whether the history holds the command; "
                                                     "a stop is applied even when it cannot")


class MotionInfo(BaseModel):
    """A library motion. `t_min` is computed by the server from the robot's velocity limit."""

    name: str
    kind: Literal["periodic", "posture"]
    nominal_period: float | None
    t_min: float = Field(description="shortest period allowed, s (0 for a posture)")
    description: str


class ProgramEntryResolved(BaseModel):
    t: float = Field(description="program time of the entry, s (of a timeline entry; for a "
                                 "set, the time it starts when every set before it runs to plan)")
    motion: str = Field(description="motion name; 'rest' holds the posture reached")
    period: float | None
    after_cycles: float | None = Field(
        default=None, description="due once the entry before has played this many cycles")
    after_s: float | None = Field(
        default=None, description="due this many s of program time after the entry before")
    set_index: int | None = Field(
        default=None, description="the set (from 0) of a program of sets this entry plays; "
                                  "null for a rest or a timeline's entry")


class ExerciseSet(BaseModel):
    """One set of a program of sets: an exercise (a motion name) at a period, for a number of
    repetitions (cycles of its phase) or minutes (exactly one of the two)."""

    exercise: str = Field(min_length=1, max_length=200, description="motion name (GET /api/motions)")
    period: float | None = Field(default=None, gt=0, le=3600, allow_inf_nan=False,
                                 description="s; the exercise's nominal period when left out")
    repetitions: int | None = Field(default=None, ge=1, le=10000, strict=True,
                                    description="cycles to play")
    minutes: float | None = Field(default=None, gt=0, le=24 * 60, allow_inf_nan=False,
                                  description="minutes to play")

    model_config = {"extra": "forbid"}

    @model_validator(mode="after")
    def _one_length(self) -> "ExerciseSet":
        if (self.repetitions is None) == (self.minutes is None):
            raise ValueError("a set needs exactly one of repetitions or minutes")
        return self


class SetsProgress(BaseModel):
    """Where a program of sets is, in a therapist's words (`server.controller.progress`)."""

    phase: Literal["set", "settling", "rest", "stopped", "finished", "ended"] = Field(
        description="set: repetitions being counted; settling: the arm joins the exercise's "
                    "path (not counted); rest: between sets; stopped: Stop pressed, Resume "
                    "continues; finished / ended: every set done / the sets ended early")
    sets: int = Field(description="sets in the program")
    set: int | None = Field(default=None, description="the set being played, from 1")
    repetition: int | None = Field(default=None,
                                   description="the repetition being played, from 1")
    repetitions: int | None = Field(default=None, description="the set's planned repetitions")
    rest_left_s: float | None = Field(default=None, description="s left of the rest")
    text: str = Field(description='e.g. "Set 2 of 3 · repetition 4 of 5"')


class ProgramStatus(BaseModel):
    """The current (or last) program. `elapsed` is program time, which stops while paused.
    `progress`: a program of sets' progress in sets and repetitions (null for a timeline)."""

    state: ProgramState
    entries: list[ProgramEntryResolved]
    next_index: int
    elapsed: float
    client: str | None
    next_t: float | None
    progress: SetsProgress | None = None


class ProgramSummary(BaseModel):
    state: ProgramState
    next_index: int
    elapsed: float
    next_t: float | None
    length: int


class ProgramResult(BaseModel):
    accepted: bool = True
    message: str = ""
    program: ProgramStatus


class LoopTiming(BaseModel):
    """The loop's timing over its window (periods, work) and its counters since start."""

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
    window_overruns: int
    window_overrun_share: float


class State(BaseModel):
    """The newest loop sample plus the mode, convergence, program and loop timing."""

    time: float = Field(description="CPG time, s")
    seq: int
    phase: float = Field(description="CPG phase phi, s")
    motion: str
    period: float | None
    gamma: float
    mode: Literal["AS", "AOS"]
    held: bool
    station: StationState = Field(description="the station's state (docs/safety.md)")
    resume_motion: str | None
    resume_period: float | None
    status: Literal["ok", "held", "fault", "stale", "dead"]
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
    limits_id: int = Field(description="the bounds in force: 0 the robot's, then +1 per change")
    limits_pending: bool = Field(description="the arm is moving inside new bounds; motions are "
                                             "refused until they take effect")
    program: ProgramSummary
    loop: LoopTiming
