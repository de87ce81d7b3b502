"""What the runtime does with a command: prepared off the tick by the receiver thread
(`CommandApplier.prepare`: the memoised feasibility check and what a switch needs), then applied
at the next tick (`CommandApplier._apply`), as the station's table allows (`server.station`)."""

from __future__ import annotations

from dataclasses import dataclass, replace
from typing import TYPE_CHECKING

import numpy as np

from server.runtime.commands import (Ack, AddMotion, CancelProgram, Command, Hold, Resume,
                                     RuntimeEvent, SetGamma, SetLimits, Setpoint, Shutdown,
                                     StartProgram, SwitchMotion)
from server.runtime.program import REST_NAME, Program
from server.runtime.shared import HOLD_ID
from server.station import Event, Refusal, State, next_state

if TYPE_CHECKING:
    from cpg import ConstantMotion, JointLimits, Motion

#: New bounds: the posture held while switching keeps this share of each joint's new range
#: from either bound, and they take effect once the output is within half that margin of the
#: posture and every joint moves slower than LIMITS_STILL of its new speed limit.
LIMITS_MARGIN = 0.02
LIMITS_STILL = 0.05
#: Settling: after a switch the output joins the new motion's cycle; it is settled (repetitions
#: count, the report measures it) once the Lyapunov value is below the converged threshold, or
#: at the latest after SETTLE_MAX_PERIODS periods of the motion (SETTLE_MAX_S s for a posture)
SETTLE_MAX_PERIODS = 3.0
SETTLE_MAX_S = 10.0
#: the station event each command is (None: not a station event)
STATION_EVENTS: dict[type, Event | None] = {
    SwitchMotion: Event.PLAY, StartProgram: Event.PROGRAM, Hold: Event.STOP,
    Resume: Event.RESUME, SetLimits: Event.LIMITS, SetGamma: Event.TUNE, AddMotion: Event.TUNE,
    CancelProgram: Event.CANCEL, Shutdown: None,
}


@dataclass(frozen=True)
class PendingLimits:
    """New bounds waiting for the arm to be inside them: the posture held meanwhile (rad)."""

    command: SetLimits
    limits: JointLimits
    posture: np.ndarray
    #: a stop caught the arm moving into the new bounds: it holds where it was until Resume
    paused: bool = False


@dataclass(frozen=True)
class PreparedCommand:
    """A command the receiver thread has prepared, waiting for the next tick."""

    command: Command
    #: what prepare built: the posture (Hold), the bounds (SetLimits), the motion (AddMotion)
    posture: Motion | JointLimits | None = None


class CommandApplier:
    """The runtime's commands (a part of `server.runtime.tick.Runtime`, whose state they change:
    `setpoint`, `resume_to`, `station`, `program`, `osc`, `limits`, `motions`; and whose
    `_emit`, `_fault`, `hold_posture`, `_run_program` they call)."""

    # ================================================================ at the tick
    def _ack(self, command: Command, accepted: bool, message: str, previous: Setpoint,
             status_code: int = 200) -> None:
        if accepted:
            self.applied = command.id
        self._emit(Ack(id=command.id, accepted=accepted, seq=self._frame_seq, t=self._frame_t,
                            message=message, previous=previous, new=self.setpoint,
                            status_code=status_code))

    def _apply(self, ready: PreparedCommand) -> None:
        command = ready.command
        previous = self.setpoint
        event = STATION_EVENTS[type(command)]
        outcome = next_state(self.station, event) if event is not None else None
        if isinstance(outcome, Refusal):      # the station's table forbids it: nothing changes
            self._ack(command, False, outcome.reason, previous, outcome.status)
            return
        epoch = getattr(command, "stop_epoch", -1)
        if 0 <= epoch < self._stop_seen and self.station in (State.STILL, State.STOPPED) \
                and (State.MOVING in outcome.to or State.SETTLING in outcome.to):
            self._ack(command, False, "a stop came after this command was sent: the stop wins; "
                                      "send it again to move", previous, 409)
            return
        try:
            if isinstance(command, SetLimits):
                self._set_limits(command, ready.posture, previous)
            elif isinstance(command, AddMotion):
                if command.motion_id != len(self.motions):
                    self._ack(command, False, f"motion id {command.motion_id} is not the next "
                                              f"free one ({len(self.motions)})", previous, 409)
                else:
                    self.motions.append(ready.posture)
                    self.motion_names.append(command.motion.name)
                    self._ack(command, True, f"motion {command.motion.name!r} added", previous)
            elif isinstance(command, SwitchMotion):
                self._switch(command, previous)
            elif isinstance(command, SetGamma):
                self.osc.set_gamma(command.gamma)
                self.setpoint = replace(previous, gamma=command.gamma)
                if self.resume_to is not None:
                    self.resume_to = replace(self.resume_to, gamma=command.gamma)
                self._ack(command, True, f"gamma {previous.gamma:g} -> {command.gamma:g}", previous)
            elif isinstance(command, Hold):
                self._hold(command, ready.posture, previous)
            elif isinstance(command, Resume):
                self._resume(command, previous)
            elif isinstance(command, StartProgram):
                old = self.program
                if old is not None and old.state in ("running", "paused"):
                    old.state = "cancelled"
                self.program = Program(entries=command.entries, program_id=command.history_id)
                if previous.held:       # an explicit start ends a hold at the first entry
                    self.resume_to = None
                self.station = State.MOVING
                self._ack(command, True, f"program of {len(command.entries)} entries started",
                          previous)
                self._run_program(0)
            elif isinstance(command, CancelProgram):
                program = self.program
                if program is None or program.state not in ("running", "paused"):
                    self._ack(command, False, "no program is running", previous, 409)
                else:
                    program.state = "cancelled"
                    self._still_if_resting()
                    if self.station == State.STILL:
                        self.resume_to = None
                    self._ack(command, True, f"program cancelled ({command.reason}) after "
                                             f"{program.next_index} of {len(program.entries)} "
                                             "entries", previous)
            elif isinstance(command, Shutdown):
                self.stop_requested = True
                self._ack(command, True, "runtime stopping", previous)
        except Exception as exc:  # noqa: BLE001 - validated already: report, never kill the loop
            self._fault(f"command {type(command).__name__} failed: {exc!r}")
            self._ack(command, False, f"the CPG refused the change: {exc}", previous, 422)

    def _set_motion(self, motion: Motion, period: float | None, *, phase_on_switch: str,
                    blend: float) -> None:
        """Every switch of the oscillator's motion: the output is settling until it has joined
        the new cycle (`_follow_settling`)."""
        self.osc.set_motion(motion, period, phase_on_switch=phase_on_switch, blend=blend)
        self._unsettle()

    def _unsettle(self) -> None:
        self.settled = False
        self._settle_from = float(self.osc.t)

    def _follow_settling(self) -> None:
        """After a step: settled once on the cycle, or once settling has lasted its longest."""
        if self.settled:
            return
        period = self.setpoint.period
        longest = SETTLE_MAX_PERIODS * period if period else SETTLE_MAX_S
        if self.lyapunov < self.settings.converged_threshold \
                or float(self.osc.t) - self._settle_from >= longest:
            self.settled = True

    def _rest(self) -> None:
        """Hold the posture reached (a program's rest between sets; smooth like a Stop)."""
        posture = self._cpg.ConstantMotion(self.y.copy(), name="rest")
        self._set_motion(posture, None, phase_on_switch="keep",
                            blend=self.settings.switch_blend_s)

    def _play(self, motion_id: int, period: float | None, *, same_phase: bool) -> None:
        blend = self.settings.switch_blend_s
        phase = "keep" if same_phase else self.settings.phase_on_switch
        self._set_motion(self.motions[motion_id], period, phase_on_switch=phase, blend=blend)

    def _switch(self, command: SwitchMotion, previous: Setpoint) -> None:
        name = self.motion_names[command.motion]
        what = name + (f" at {command.period:g} s" if command.period is not None else "")
        if command.cancel_program:
            self._cancel_program("manual command")
        if self.station == State.STOPPED:
            # while stopped nothing moves: the command only changes what Resume will play
            base = self.resume_to or previous
            self.resume_to = Setpoint(motion=command.motion, period=command.period,
                                      gamma=base.gamma)
            self._ack(command, True, f"holding: resume will play {what}", previous)
            return
        same = previous.motion == command.motion
        if not (same and command.period == previous.period):
            self._play(command.motion, command.period, same_phase=same)
        self.setpoint = Setpoint(motion=command.motion, period=command.period,
                                 gamma=previous.gamma)
        self.resume_to = None
        self.recovered = False
        self.station = State.MOVING
        self._ack(command, True, what, previous)

    def _hold(self, command: Hold, posture: ConstantMotion, previous: Setpoint) -> None:
        self._ack(command, True, self.stop(posture), previous)

    def stop(self, posture: ConstantMotion | None = None) -> str:
        """Hold the current output (`posture`: that hold, prepared off the tick, or None to
        build it here); pauses a running program, and the settling into new bounds. Returns
        what it did. Every stop ends here: the stop channel's and a `Hold` command's."""
        station = self.station
        if station in (State.STILL, State.STOPPED):
            return f"already {station.value}"
        if posture is None:
            posture = self.hold_posture()
        self._set_motion(posture, None, phase_on_switch="keep",
                            blend=self.settings.switch_blend_s)
        previous = self.setpoint
        pending = self._pending_limits
        if pending is not None:              # held where it is; Resume settles on
            self._pending_limits = replace(pending, paused=True)
            self.resume_to = None
        else:
            self.resume_to = previous
        self.setpoint = Setpoint(motion=HOLD_ID, period=None, gamma=previous.gamma, held=True)
        self.station = State.STOPPED
        program = self.program
        paused = program is not None and program.state == "running"
        if paused:
            program.state = "paused"
        return (f"stopped: holding the posture at t = {self.osc.t:.3f} s"
                + ("; program paused" if paused else "")
                + ("; the new limits wait for Resume" if pending is not None else ""))

    def _resume(self, command: Resume, previous: Setpoint) -> None:
        pending = self._pending_limits
        if pending is not None and pending.paused:     # settle on into the new bounds
            self._set_motion(self._cpg.ConstantMotion(pending.posture, name="hold"), None,
                                phase_on_switch="keep", blend=self.settings.switch_blend_s)
            self._pending_limits = replace(pending, paused=False)
            self.station = State.SETTLING
            self._ack(command, True, "resumed moving inside the new limits", previous)
            return
        target = self.resume_to
        if target is None:
            self._ack(command, False, "nothing to resume: no motion was playing before the hold",
                      previous, 409)
            return
        if target.motion == HOLD_ID:        # held during a program's rest: rest again
            self._rest()
        else:
            self._play(target.motion, target.period, same_phase=False)
        self.setpoint = Setpoint(motion=target.motion, period=target.period, gamma=previous.gamma)
        self.resume_to = None
        self.recovered = False
        self.station = State.MOVING
        program = self.program
        resumed = program is not None and program.state == "paused"
        if resumed:
            program.state = "running"
        name = REST_NAME if target.motion == HOLD_ID else self.motion_names[target.motion]
        self._ack(command, True, f"resumed {name}" + (f" at {target.period:g} s"
                                                      if target.period is not None else "")
                  + ("; program continues" if resumed else ""), previous)

    def _set_limits(self, command: SetLimits, limits: JointLimits, previous: Setpoint) -> None:
        """Hold a posture inside the new bounds; `_maybe_apply_limits` switches once there."""
        lower, upper = limits.lower, limits.upper
        margin = LIMITS_MARGIN * (upper - lower)
        posture = np.clip(self.y, lower + margin, upper - margin)
        self._cancel_program("new limits")
        hold = self._cpg.ConstantMotion(posture, name="hold")
        self._set_motion(hold, None, phase_on_switch="keep",
                            blend=self.settings.switch_blend_s)
        self.setpoint = Setpoint(motion=HOLD_ID, period=None, gamma=previous.gamma, held=True)
        self.resume_to = None
        self.station = State.SETTLING
        self._pending_limits = PendingLimits(command, limits, posture)
        inside = bool(np.all(np.abs(self.y - posture) < 0.5 * margin))
        self._ack(command, True, "new limits: holding inside them" if inside else
                  "new limits: moving inside them first", previous)
        self._maybe_apply_limits()

    def _maybe_apply_limits(self) -> None:
        """Rebuild the oscillator on the pending bounds once the arm is inside them and still."""
        pending = self._pending_limits
        if pending.paused:
            return
        limits = pending.limits
        margin = LIMITS_MARGIN * (limits.upper - limits.lower)
        if not (np.all(np.abs(self.y - pending.posture) < 0.5 * margin)
                and np.all(np.abs(self.dy) < LIMITS_STILL * limits.max_velocity)):
            return
        cpg = self._cpg
        y, dy = self.y.copy(), self.dy.copy()
        hold = cpg.ConstantMotion(y, name="hold")
        cpg.prepare(hold, limits, None)
        t0 = float(self.osc.t)
        # CPG time and phase carry on; the shape states are rebuilt from (y, dy) on the new bounds
        self.osc = cpg.BoundedOscillator(limits, self.osc.gains, hold, period=None, dt=self.dt,
                                         position=y, velocity=dy, phase=float(self.osc.phase),
                                         t=t0)
        self._unsettle()
        self.limits = limits
        self.limits_id = pending.command.limits_id
        self._pending_limits = None
        self.station = State.STILL
        self._emit(RuntimeEvent(
            kind="limits", accepted=True, seq=self._frame_seq, t=self._frame_t,
            message=f"limits {self.limits_id} in effect", previous=self.setpoint,
            new=self.setpoint, request={"limits_id": self.limits_id}))

    # ================================================================ off the tick
    def prepare(self, command: Command) -> PreparedCommand:
        """Receiver thread: the expensive part of a command, before it reaches the tick."""
        cpg = self._cpg
        if isinstance(command, SwitchMotion):
            cpg.prepare(self.motions[command.motion], self.limits, command.period)
        elif isinstance(command, StartProgram):
            for entry in command.entries:
                cpg.prepare(self.motions[entry.motion], self.limits, entry.period)
        elif isinstance(command, Resume) and self.resume_to is not None:
            cpg.prepare(self.motions[self.resume_to.motion], self.limits, self.resume_to.period)
        elif isinstance(command, SetLimits):
            return PreparedCommand(command, cpg.JointLimits(command.lower, command.upper,
                                                   command.max_velocity))
        elif isinstance(command, AddMotion):
            return PreparedCommand(command, command.motion.build())
        elif isinstance(command, Hold):
            # the newest output, at most one loop period old, as the posture to hold
            return PreparedCommand(command, self.hold_posture())
        return PreparedCommand(command)
