"""What crosses the process boundary: typed commands in, acknowledgements and events out.

The API process validates a request once (motion names, T_min through `cpg.prepare`, numbers),
then sends one of the commands below to the runtime process over a pipe. The runtime applies it
at its next tick and answers with an `Ack` carrying the same `id`: applied at loop sequence
number `seq` (CPG time `t`), or refused with the reason. No closures cross the boundary: only
these frozen dataclasses (small, pickled by the pipe; never on the per-tick path).

Motions are named by their index in the library's name list, which both processes build from
the same library (`RuntimeConfig.motion_names`); the hold posture has id `HOLD_ID` (-1).
"""

from __future__ import annotations

from dataclasses import dataclass, field

from server.runtime.shared import HOLD_ID

__all__ = ["HOLD_ID", "Ack", "AddMotion", "MotionData", "CancelProgram", "Command", "Hold", "InitialState", "ProgramEntry", "ProgramProgress",
           "Ready", "Resume", "RuntimeConfig", "RuntimeEvent", "SetGamma", "SetLimits",
           "Setpoint", "Shutdown", "StartProgram", "SwitchMotion"]


@dataclass(frozen=True)
class Setpoint:
    """What the CPG is told to do: motion id, period (s, None for a posture), gamma, held."""

    motion: int
    period: float | None
    gamma: float
    held: bool = False


@dataclass(frozen=True)
class SwitchMotion:
    """Play library motion `motion` at `period` (s; None for a posture). While held, only the
    motion `Resume` will play changes (the arm stays held). Cancels a running program when
    `cancel_program`."""

    id: int
    motion: int
    period: float | None
    cancel_program: bool = True
    #: the stop channel's count when the command was validated (-1: not checked); a command
    #: that would start motion after a later stop is refused: the stop wins
    stop_epoch: int = -1


@dataclass(frozen=True)
class SetGamma:
    """Set the phase gain (0 = AS, > 0 = AOS)."""

    id: int
    gamma: float


@dataclass(frozen=True)
class Hold:
    """Smoothly hold the current output (a constant posture); pauses a running program. The
    service's stops take the shared-memory stop channel instead (`Header.STOP_REQUEST`), which
    no queued command can delay; both end in the same `Runtime.stop`."""

    id: int


@dataclass(frozen=True)
class Resume:
    """Return from a hold to the motion held from; continues a paused program."""

    id: int
    #: the stop channel's count when the command was validated (-1: not checked); a command
    #: that would start motion after a later stop is refused: the stop wins
    stop_epoch: int = -1


@dataclass(frozen=True)
class ProgramEntry:
    """Switch to `motion` (id) at `period` (s or None) when the entry is due.

    Due at `t` s of program time; or, when `after_cycles` is set, once the entry before it has
    played that many cycles of its motion (its phase advanced by after_cycles x its period,
    counted only while the program runs); or, when `after_s` is set, that many s of program
    time after the entry before it was applied. `motion` = HOLD_ID is a rest: the arm holds the
    posture it has reached (a program step, not a Stop: the program goes on). `set_index`: the
    set (from 0) of a program of sets the entry plays; None for a rest or a timeline's entry."""

    t: float
    motion: int
    period: float | None
    after_cycles: float | None = None
    after_s: float | None = None
    set_index: int | None = None


@dataclass(frozen=True)
class StartProgram:
    """Run a timeline from now (replaces a running program; ends a hold at its first entry)."""

    id: int
    entries: tuple[ProgramEntry, ...]
    #: the stop channel's count when the command was validated (-1: not checked); a command
    #: that would start motion after a later stop is refused: the stop wins
    stop_epoch: int = -1
    #: its row in the history (0: none): the recording names the program by it, and a report
    #: finds the program's plan (its sets) there
    history_id: int = 0


@dataclass(frozen=True)
class CancelProgram:
    """Cancel the running (or paused) program; the current motion keeps playing."""

    id: int
    reason: str


@dataclass(frozen=True)
class MotionData:
    """A Fourier motion as plain data: offset (n,), cos and sin (n, m) rad (nested tuples),
    nominal period s. A posture has no harmonics (m = 0)."""

    name: str
    offset: tuple[float, ...]
    cos: tuple[tuple[float, ...], ...]
    sin: tuple[tuple[float, ...], ...]
    period: float

    @classmethod
    def of(cls, motion) -> "MotionData":
        return cls(name=motion.name, offset=tuple(map(float, motion.offset)),
                   cos=tuple(tuple(map(float, row)) for row in motion.cos),
                   sin=tuple(tuple(map(float, row)) for row in motion.sin),
                   period=float(motion.period))

    def build(self):
        """The `cpg.FourierMotion` this describes."""
        import cpg

        return cpg.FourierMotion(self.offset, self.cos, self.sin, self.period, name=self.name)


@dataclass(frozen=True)
class AddMotion:
    """Add `motion` to the runtime's motions as id `motion_id` (the next free id): a motion
    designed while the service runs (an exercise). Nothing else changes."""

    id: int
    motion_id: int
    motion: MotionData


@dataclass(frozen=True)
class SetLimits:
    """Make `lower`, `upper` (rad) and `max_velocity` (rad/s), each per joint and inside the
    robot's, the oscillator's bounds (a patient's range of motion), as limit set `limits_id`.

    Switched safely: the arm first holds a posture inside the new bounds (moving there under the
    bounds in force when it is outside them), and only once it is there and nearly still is the
    oscillator rebuilt on the new bounds from its current output. The arm stays held; a running
    program is cancelled. Acknowledged at once; a `RuntimeEvent` of kind "limits" reports when
    the new bounds took effect (the frames' LIMITS field then shows `limits_id`)."""

    id: int
    limits_id: int
    lower: tuple[float, ...]
    upper: tuple[float, ...]
    max_velocity: tuple[float, ...]
    #: the stop channel's count when the command was validated (-1: not checked); a command
    #: that would start motion after a later stop is refused: the stop wins
    stop_epoch: int = -1


@dataclass(frozen=True)
class Shutdown:
    """Stop the loop and exit (the API process is shutting down)."""

    id: int = 0


Command = (SwitchMotion | SetGamma | Hold | Resume | StartProgram | CancelProgram | SetLimits
           | AddMotion | Shutdown)


@dataclass(frozen=True)
class Ack:
    """The runtime's answer to command `id`: applied at `seq` (CPG time `t`, s) or refused
    (`accepted` False, `status_code` 409/422, `message` the reason)."""

    id: int
    accepted: bool
    seq: int
    t: float
    message: str
    previous: Setpoint | None = None
    new: Setpoint | None = None
    status_code: int = 200


@dataclass(frozen=True)
class RuntimeEvent:
    """Something the runtime did by itself: a program step, a program's end, a fault."""

    kind: str                # program_step | program_end | fault
    accepted: bool
    message: str
    seq: int
    t: float
    previous: Setpoint | None = None
    new: Setpoint | None = None
    request: dict = field(default_factory=dict)


@dataclass(frozen=True)
class Ready:
    """Sent once the runtime has warmed up and published its first frame."""

    pid: int
    generation: int


@dataclass(frozen=True)
class ProgramProgress:
    """A program interrupted by a crash, to continue after Resume: its entries, the next one,
    program time elapsed (s), program time the current entry was applied at (s), and the cycles
    the current entry has played (once settled), and the program's history row."""

    entries: tuple[ProgramEntry, ...]
    next_index: int
    elapsed: float
    mark_elapsed: float
    cycles: float
    program_id: int = 0


@dataclass(frozen=True)
class InitialState:
    """Where a runtime starts. It holds `position` (rad; None: the robot's rest posture), from
    `velocity` (rad/s), `still` unless `setpoint` is not held (`icpg serve --start-moving`).
    After a crash the new runtime holds where the last one was and never resumes by itself:
    `resume` is what a later Resume plays (None: nothing), `program` the paused program it
    continues; `seq`, `t` and `phase` carry on from the last frame, so sequence numbers and
    CPG time never go back."""

    position: tuple[float, ...] | None
    velocity: tuple[float, ...] | None
    setpoint: Setpoint
    resume: Setpoint | None = None
    recovered: bool = False
    program: ProgramProgress | None = None
    seq: int = 0
    t: float = 0.0
    phase: float = 0.0


@dataclass(frozen=True)
class RuntimeConfig:
    """Everything the runtime process needs to build itself (sent once, at spawn).

    settings: the service settings as a plain mapping (`Settings.model_dump()`).
    motion_names: the library's names in id order (both processes agree on the ids), then the
        names of `added_motions` (motions added while the service ran), which follow in order.
    limits: (limits_id, lower, upper, max_velocity) in force when not the robot's (a patient's).
    shm_name: the shared-memory segment to write (created by the API process).
    generation: 0 for the first runtime, +1 for each restart.
    parent_pid: the API process; the runtime exits when it goes away.
    """

    settings: dict
    motion_names: tuple[str, ...]
    shm_name: str
    initial: InitialState
    generation: int
    parent_pid: int
    added_motions: tuple[MotionData, ...] = ()
    limits: tuple[int, tuple[float, ...], tuple[float, ...], tuple[float, ...]] | None = None
