"""The runtime process: everything on the real-time path, and nothing else.

It owns the bounded oscillator, the program timeline, the simulated arm, the kinematics for `ee`,
the recording ring and the fixed-rate loop on absolute deadlines. It shares no interpreter with
uvicorn or the console, so their work never delays a tick through the GIL.

Threads inside it:
- the main thread runs the loop (`server.loop.FixedRateLoop`); each tick applies the commands
  that are ready, runs the program, steps the oscillator and the simulated arm, and writes one
  frame into the shared-memory ring (`server.runtime.shared`); it never blocks, never pickles and
  never waits for the API process;
- the receiver thread reads commands from the pipe, prepares them (`cpg.prepare`: the memoised
  feasibility check and what a switch needs, so the switch inside the tick is cheap) and hands
  them to the tick through a deque;
- the sender thread writes acknowledgements and events (put on a queue by the tick) to the pipe.

The process exits when told (`Shutdown`), on SIGTERM, or when the API process goes away (the pipe
closes). SIGINT is ignored: a Ctrl-C in a terminal reaches the whole process group, and the API
process decides the order of the shutdown.
"""

from __future__ import annotations

import collections
import ctypes
import ctypes.util
import gc
import logging
import math
import os
import queue
import signal
import sys
import threading
import time
from dataclasses import dataclass, replace
from typing import Any

import numpy as np

from server.runtime.commands import (Ack, AddMotion, CancelProgram, Command, Hold, ProgramEntry,
                                     Ready, Resume, RuntimeConfig, RuntimeEvent, SetGamma, SetLimits,
                                     Setpoint, Shutdown, StartProgram, SwitchMotion)
from server.runtime.shared import (FLAG_CONVERGED, FLAG_FAULT, FLAG_HELD, FLAG_LIMITS_PENDING,
                                   FLAG_PROGRAM, FLAG_RECOVERED, HOLD_ID, PROGRAM_STATES, REST_ID,
                                   PSI_MODES, Header, SharedState)
from server.station import STATES, Event, Refusal, State, next_state

log = logging.getLogger("icpg.runtime")

#: A fault is reported to the API process at most this often (s); the count is always exact.
FAULT_REPORT_INTERVAL_S = 1.0
#: The runtime says it is ready once its loop has run this long (s): the first ticks of a new
#: process take first-time paths and overlap the service's own start-up.
READY_AFTER_S = 0.5
#: How often the receiver thread checks that the API process still exists (s).
PARENT_CHECK_S = 0.1
#: New bounds: the posture held while switching keeps this share of each joint's new range
#: from either bound, and they take effect once the output is within half that margin of the
#: posture and every joint moves slower than LIMITS_STILL of its new speed limit.
LIMITS_MARGIN = 0.02
#: what a program's rest (an entry with motion HOLD_ID) is called in events
REST_NAME = "rest"
LIMITS_STILL = 0.05
_MCL_CURRENT, _MCL_FUTURE = 1, 2
#: the station event each command is (None: not a station event)
_EVENTS: dict[type, Event | None] = {
    SwitchMotion: Event.PLAY, StartProgram: Event.PROGRAM, Hold: Event.STOP,
    Resume: Event.RESUME, SetLimits: Event.LIMITS, SetGamma: Event.TUNE, AddMotion: Event.TUNE,
    CancelProgram: Event.CANCEL, Shutdown: None,
}


@dataclass
class _Program:
    """A timeline being played: entries in program time, which advances only while running."""

    entries: tuple[ProgramEntry, ...]
    next_index: int = 0
    elapsed: float = 0.0
    state: str = "running"          # running | paused | finished | cancelled
    #: program time at which the last entry was applied (s), and the cycles its motion has
    #: played since (counted while running, from the phase)
    mark_elapsed: float = 0.0
    cycles: float = 0.0
    last_phase: float | None = None

    def due(self, entry: ProgramEntry) -> bool:
        """Whether `entry` (the next one) is due now."""
        if entry.after_cycles is not None:
            return self.cycles >= entry.after_cycles - 1e-9
        if entry.after_s is not None:
            return self.elapsed - self.mark_elapsed >= entry.after_s - 1e-9
        return entry.t <= self.elapsed + 1e-9


@dataclass(frozen=True)
class _PendingLimits:
    """New bounds waiting for the arm to be inside them: the posture held meanwhile (rad)."""

    command: SetLimits
    limits: Any                     # cpg.JointLimits
    posture: np.ndarray
    #: a stop caught the arm moving into the new bounds: it holds where it was until Resume
    paused: bool = False


@dataclass(frozen=True)
class _Ready:
    """A command the receiver thread has prepared, waiting for the next tick."""

    command: Command
    posture: Any = None             # what prepare built: the posture (Hold), the bounds
                                    # (SetLimits), the motion (AddMotion)


class Runtime:
    """The real-time side of the service, built inside the runtime process from `config`."""

    def __init__(self, config: RuntimeConfig, shared: SharedState) -> None:
        import cpg
        from motions.library import load_library
        from motions.robots import load_robot
        from server.config import Settings

        self._cpg = cpg
        self.config = config
        self.settings = settings = Settings(**config.settings)
        self.shared = shared
        self.layout = shared.layout
        self.robot = load_robot(settings.robot)
        library = load_library(settings.library or settings.robot)
        library_names = config.motion_names[:len(config.motion_names)
                                            - len(config.added_motions)]
        self.motion_names = list(library_names)
        self.motions = [library.get(name).motion for name in library_names]
        for data in config.added_motions:
            self.motion_names.append(data.name)
            self.motions.append(data.build())
        self.limits = self.robot.limits
        self.limits_id = 0
        if config.limits is not None:
            self.limits_id = config.limits[0]
            self.limits = cpg.JointLimits(*config.limits[1:])
        self.dt = settings.dt
        initial = config.initial
        setpoint = initial.setpoint
        gains = self.robot.gains.replace(gamma=setpoint.gamma)
        q0 = np.asarray(initial.position if initial.position is not None
                        else self.robot.rest_posture, dtype=np.float64)
        dq0 = (np.asarray(initial.velocity, dtype=np.float64) if initial.velocity is not None
               else np.zeros_like(q0))
        # a recovered runtime holds where the last one was; it must start inside the bounds
        q0 = np.clip(q0, self.limits.lower + 1e-6 * (self.limits.upper - self.limits.lower),
                     self.limits.upper - 1e-6 * (self.limits.upper - self.limits.lower))
        dq0 = np.clip(dq0, -0.999 * self.limits.max_velocity, 0.999 * self.limits.max_velocity)
        if setpoint.held:
            motion = cpg.ConstantMotion(q0, name="hold")
            cpg.prepare(motion, self.limits, None)
        else:
            motion = self.motions[setpoint.motion]
            cpg.prepare(motion, self.limits, setpoint.period)
        # CPG time and phase carry on from the runtime before (0 at a first start)
        self.osc = cpg.BoundedOscillator(self.limits, gains, motion, period=setpoint.period,
                                         dt=self.dt, position=q0, velocity=dq0,
                                         phase=float(initial.phase), t=float(initial.t))
        # compile (or load from numba's cache) every kernel the loop may call, before the loop:
        # a throwaway copy takes the steps
        import copy
        warm = copy.deepcopy(self.osc)
        warm.step()
        warm.advance(2)
        self.setpoint = setpoint
        self.resume_to: Setpoint | None = initial.resume
        self.program: _Program | None = None
        if initial.program is not None:      # a program a crash interrupted: paused until Resume
            p = initial.program
            self.program = _Program(entries=p.entries, next_index=p.next_index,
                                    elapsed=p.elapsed, state="paused",
                                    mark_elapsed=p.mark_elapsed, cycles=p.cycles)
        self.recovered = initial.recovered
        #: the station's state (`server.station`): still at power-up and after any restart
        self.station = State.STILL if setpoint.held else State.MOVING
        self._stop_seen = int(shared.header[Header.STOP_REQUEST])
        shared.header[Header.STOP_APPLIED] = self._stop_seen   # a stop for a dead runtime: done
        self.applied = -1
        self._pending_limits: _PendingLimits | None = None
        self.sim = None
        if settings.simulate:
            from motions.sim import SimulatedRobot
            self.sim = SimulatedRobot(self.robot, dt=self.dt, q0=q0)
        self.y = self.osc.y.copy()
        self.dy = self.osc.dy.copy()
        self.ddy = self.osc.ddy.copy()
        self.mq, self.mdq = q0.copy(), np.zeros_like(q0)
        self.lyapunov = float(self.osc.lyapunov)
        self.seq = int(initial.seq)
        self.fault = False
        self._last_fault_report = -math.inf
        self._record_every = 1.0 / settings.record_rate
        self._next_record_t = -math.inf
        self._status_ok = cpg.StepStatus.OK
        self._psi_codes = {name: i for i, name in enumerate(PSI_MODES)}
        self.inbox: collections.deque[_Ready] = collections.deque()
        self.outbox: queue.SimpleQueue[Any] = queue.SimpleQueue()
        self.stop_requested = False
        # acknowledgements and events of a tick name the frame that first shows them, and are
        # sent only once that frame is published (so an acknowledged change is already visible)
        self._frame_seq = 0
        self._frame_t = float(self.osc.t)
        self._in_tick = False
        self._deferred: list[Any] = []
        self.write_frame()

    # ================================================================ the tick
    def _emit(self, message: Any) -> None:
        """Send an Ack or RuntimeEvent: after this tick's frame is published when in a tick."""
        if self._in_tick:
            self._deferred.append(message)
        else:
            self.outbox.put(message)

    def tick(self, steps: int) -> None:
        """One loop period (or `steps` of them after a late wake). Never raises."""
        self._in_tick = True
        self._frame_seq = self.seq + steps
        self._frame_t = float(self.osc.t) + steps * self.dt
        try:
            self._tick(steps)
        finally:
            self._in_tick = False
            deferred = self._deferred
            while deferred:
                self.outbox.put(deferred.pop(0))

    def _tick(self, steps: int) -> None:
        header = self.shared.header
        stop = int(header[Header.STOP_REQUEST])
        if stop != self._stop_seen:          # a stop wins: before any queued command
            self._stop_seen = stop
            try:
                self.stop()
            except Exception as exc:  # noqa: BLE001
                self._fault(f"stop raised {exc!r}")
        inbox = self.inbox
        while inbox:
            self._apply(inbox.popleft())
        try:
            self._run_program(steps)
        except Exception as exc:  # noqa: BLE001
            self._fault(f"program step raised {exc!r}")
        osc = self.osc
        self.fault = False
        try:
            status = osc.step() if steps == 1 else osc.advance(steps)
            if status != self._status_ok:
                self._fault(f"CPG step returned {getattr(status, 'name', status)} at "
                            f"t = {osc.t:.3f} s; holding the last valid output")
            y, dy, ddy = osc.y, osc.dy, osc.ddy
            if np.isfinite(y).all() and np.isfinite(dy).all() and np.isfinite(ddy).all():
                self.y[:], self.dy[:], self.ddy[:] = y, dy, ddy
            else:
                self._fault("CPG output is not finite; holding the last valid output")
                self.dy[:] = 0.0
                self.ddy[:] = 0.0
            lyap = float(osc.lyapunov)
            if math.isfinite(lyap):
                self.lyapunov = lyap
        except Exception as exc:  # noqa: BLE001 - hold the last valid output
            self._fault(f"CPG step raised {exc!r}; holding the last valid output")
            self.dy[:] = 0.0
            self.ddy[:] = 0.0
        if self._pending_limits is not None:
            try:
                self._maybe_apply_limits()
            except Exception as exc:  # noqa: BLE001
                self._fault(f"switching to new limits failed: {exc!r}; keeping the old ones")
                self._pending_limits = None
        if self.sim is not None:
            try:
                for _ in range(steps):
                    mq, mdq = self.sim.step(self.y, self.dy, self.ddy)
                if np.isfinite(mq).all() and np.isfinite(mdq).all():
                    self.mq[:], self.mdq[:] = mq, mdq
                else:
                    self._fault("simulated robot returned a non-finite state; holding the last one")
            except Exception as exc:  # noqa: BLE001
                self._fault(f"simulated robot raised {exc!r}; holding its last state")
        else:
            self.mq[:], self.mdq[:] = self.y, self.dy
        self.seq += steps
        try:
            self.write_frame()
        except Exception as exc:  # noqa: BLE001
            self._fault(f"could not write the output frame: {exc!r}")
        if stop != int(header[Header.STOP_APPLIED]):
            header[Header.STOP_SEQ] = self.seq       # the first frame that shows the stop
            header[Header.STOP_APPLIED] = stop

    def write_frame(self) -> None:
        """Publish the current output as frame `seq` (seqlock-guarded slot), and record it."""
        L, shared, osc = self.layout, self.shared, self.osc
        ee = self.robot.forward_kinematics(self.y)
        setpoint, resume, program = self.setpoint, self.resume_to, self.program
        flags = 0
        if setpoint.held:
            flags |= FLAG_HELD
        if self.fault:
            flags |= FLAG_FAULT
        if program is not None and program.state == "running":
            flags |= FLAG_PROGRAM
        if self.recovered:
            flags |= FLAG_RECOVERED
        if self.lyapunov < self.settings.converged_threshold:
            flags |= FLAG_CONVERGED
        if self._pending_limits is not None:
            flags |= FLAG_LIMITS_PENDING
        t, phase = float(osc.t), float(osc.phase)
        period = math.nan if setpoint.period is None else setpoint.period
        row = shared.begin_frame(self.seq)
        row[L.SEQ] = self.seq
        row[L.T] = t
        row[L.PHASE] = phase
        row[L.MOTION] = HOLD_ID if setpoint.held else setpoint.motion
        row[L.PERIOD] = period
        row[L.GAMMA] = setpoint.gamma
        row[L.LYAPUNOV] = self.lyapunov
        row[L.FLAGS] = flags
        row[L.PROGRAM_STATE] = PROGRAM_STATES.index(program.state) if program is not None else 0
        row[L.PROGRAM_INDEX] = program.next_index if program is not None else 0
        row[L.PROGRAM_ELAPSED] = program.elapsed if program is not None else 0.0
        row[L.RESUME_MOTION] = math.nan if resume is None else resume.motion
        row[L.RESUME_PERIOD] = math.nan if resume is None or resume.period is None else resume.period
        row[L.PSI_MODE] = self._psi_codes.get(str(getattr(osc, "psi_mode", "unknown")), 2)
        row[L.APPLIED] = self.applied
        row[L.LIMITS] = self.limits_id
        row[L.STATION] = STATES.index(self.station)
        row[L.PROGRAM_MARK] = program.mark_elapsed if program is not None else 0.0
        row[L.PROGRAM_CYCLES] = program.cycles if program is not None else 0.0
        row[L.q] = self.y
        row[L.dq] = self.dy
        row[L.ddq] = self.ddy
        row[L.ee] = ee
        row[L.mq] = self.mq
        row[L.mdq] = self.mdq
        shared.commit_frame(self.seq, time.monotonic_ns())
        if t + 1e-9 >= self._next_record_t:
            # rows on a fixed grid of CPG time, so late ticks do not stretch the spacing
            every = self._record_every
            self._next_record_t = (math.floor(t / every + 1e-6) + 1) * every
            resting = setpoint.motion == HOLD_ID and not setpoint.held
            self._record(t, phase, REST_ID if resting else row[L.MOTION], period, ee)

    def _record(self, t: float, phase: float, motion: float, period: float, ee: np.ndarray) -> None:
        R, shared = self.shared.rec_layout, self.shared
        header = shared.header
        count = int(header[Header.REC_COUNT])
        rec = shared.recording[count % shared.geometry.recording_rows]
        rec[R.T], rec[R.PHASE], rec[R.MOTION], rec[R.PERIOD] = t, phase, motion, period
        rec[R.q], rec[R.dq], rec[R.ddq] = self.y, self.dy, self.ddy
        rec[R.ee], rec[R.mq], rec[R.mdq] = ee, self.mq, self.mdq
        header[Header.REC_COUNT] = count + 1

    # ================================================================ commands
    def _ack(self, command: Command, accepted: bool, message: str, previous: Setpoint,
             status_code: int = 200) -> None:
        if accepted:
            self.applied = command.id
        self._emit(Ack(id=command.id, accepted=accepted, seq=self._frame_seq, t=self._frame_t,
                            message=message, previous=previous, new=self.setpoint,
                            status_code=status_code))

    def _apply(self, ready: _Ready) -> None:
        command = ready.command
        previous = self.setpoint
        event = _EVENTS[type(command)]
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
                self.program = _Program(entries=command.entries)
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

    def _cancel_program(self, reason: str) -> None:
        program = self.program
        if program is not None and program.state in ("running", "paused"):
            program.state = "cancelled"
            self._emit(RuntimeEvent(
                kind="program_cancel", accepted=True, seq=self._frame_seq, t=self._frame_t,
                message=f"program cancelled ({reason}) after {program.next_index} of "
                        f"{len(program.entries)} entries", previous=self.setpoint,
                new=self.setpoint, request={"reason": reason}))

    def _still_if_resting(self) -> None:
        """A program's rest with no program to go on is the station at rest: `still`."""
        if self.setpoint.motion == HOLD_ID and not self.setpoint.held:
            self.setpoint = replace(self.setpoint, held=True)
            self.station = State.STILL

    def _rest(self) -> None:
        """Hold the posture reached (a program's rest between sets; smooth like a Stop)."""
        posture = self._cpg.ConstantMotion(self.y.copy(), name="rest")
        self.osc.set_motion(posture, None, phase_on_switch="keep",
                            blend=self.settings.switch_blend_s)

    def _play(self, motion_id: int, period: float | None, *, same_phase: bool) -> None:
        blend = self.settings.switch_blend_s
        phase = "keep" if same_phase else self.settings.phase_on_switch
        self.osc.set_motion(self.motions[motion_id], period, phase_on_switch=phase, blend=blend)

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

    def _hold(self, command: Hold, posture: Any, previous: Setpoint) -> None:
        self._ack(command, True, self.stop(posture), previous)

    def stop(self, posture: Any = None) -> str:
        """Hold the current output (`posture`: that hold, prepared off the tick, or None to
        build it here); pauses a running program, and the settling into new bounds. Returns
        what it did. Every stop ends here: the stop channel's and a `Hold` command's."""
        station = self.station
        if station in (State.STILL, State.STOPPED):
            return f"already {station.value}"
        if posture is None:
            posture = self.hold_posture()
        self.osc.set_motion(posture, None, phase_on_switch="keep",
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
            self.osc.set_motion(self._cpg.ConstantMotion(pending.posture, name="hold"), None,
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

    def _set_limits(self, command: SetLimits, limits: Any, previous: Setpoint) -> None:
        """Hold a posture inside the new bounds; `_maybe_apply_limits` switches once there."""
        lower, upper = limits.lower, limits.upper
        margin = LIMITS_MARGIN * (upper - lower)
        posture = np.clip(self.y, lower + margin, upper - margin)
        self._cancel_program("new limits")
        hold = self._cpg.ConstantMotion(posture, name="hold")
        self.osc.set_motion(hold, None, phase_on_switch="keep",
                            blend=self.settings.switch_blend_s)
        self.setpoint = Setpoint(motion=HOLD_ID, period=None, gamma=previous.gamma, held=True)
        self.resume_to = None
        self.station = State.SETTLING
        self._pending_limits = _PendingLimits(command, limits, posture)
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
        self.limits = limits
        self.limits_id = pending.command.limits_id
        self._pending_limits = None
        self.station = State.STILL
        self._emit(RuntimeEvent(
            kind="limits", accepted=True, seq=self._frame_seq, t=self._frame_t,
            message=f"limits {self.limits_id} in effect", previous=self.setpoint,
            new=self.setpoint, request={"limits_id": self.limits_id}))

    def _run_program(self, steps: int) -> None:
        """Advance program time by `steps` loop periods and apply every entry that is due."""
        program = self.program
        if program is None or program.state not in ("running", "paused"):
            return
        phase = float(self.osc.phase)
        last, program.last_phase = program.last_phase, phase
        if program.state != "running":
            return
        program.elapsed += steps * self.dt
        period = self.setpoint.period
        if last is not None and period and self.setpoint.motion != HOLD_ID \
                and 0.0 <= phase - last < 0.5 * period:
            # as the report counts repetitions: a jump of the phase at a switch is no movement
            program.cycles += (phase - last) / period
        entries = program.entries
        while program.next_index < len(entries) and program.due(entries[program.next_index]):
            index = program.next_index
            entry = entries[index]
            program.next_index += 1
            program.mark_elapsed, program.cycles = program.elapsed, 0.0
            previous = self.setpoint
            try:
                if entry.motion == HOLD_ID:
                    self._rest()
                else:
                    same = not previous.held and previous.motion == entry.motion
                    if not (same and previous.period == entry.period):
                        self._play(entry.motion, entry.period, same_phase=same)
                self.setpoint = Setpoint(motion=entry.motion, period=entry.period,
                                         gamma=previous.gamma)
                self.resume_to = None
                name = REST_NAME if entry.motion == HOLD_ID else self.motion_names[entry.motion]
                self._emit(RuntimeEvent(
                    kind="program_step", accepted=True, seq=self._frame_seq, t=self._frame_t,
                    message=name + (f" at {entry.period:g} s" if entry.period is not None else ""),
                    previous=previous, new=self.setpoint,
                    request={"index": index, "t": entry.t, "motion": name,
                             "period": entry.period}))
            except Exception as exc:  # noqa: BLE001 - validated already; report and go on
                self._emit(RuntimeEvent(
                    kind="program_step", accepted=False, seq=self._frame_seq, t=self._frame_t,
                    message=f"entries[{index}]: {exc}", previous=previous, new=previous))
        if program.next_index >= len(entries):
            program.state = "finished"
            self._still_if_resting()
            self._emit(RuntimeEvent(
                kind="program_end", accepted=True, seq=self._frame_seq, t=self._frame_t,
                message=f"program finished: {len(entries)} entries applied",
                previous=self.setpoint, new=self.setpoint))

    def _fault(self, message: str) -> None:
        """A loop fault: the tick keeps the last valid output; the station holds it (`still`,
        as after any fault), and the fault is counted and reported."""
        self.fault = True
        header = self.shared.header
        header[Header.FAULTS] += 1
        if self.station != State.STILL:
            self._hold_after_fault()
        now = time.monotonic()
        if now - self._last_fault_report >= FAULT_REPORT_INTERVAL_S:
            self._last_fault_report = now
            self._emit(RuntimeEvent(kind="fault", accepted=False, seq=self._frame_seq,
                                    t=self._frame_t, message=message,
                                         request={"count": int(header[Header.FAULTS])}))

    def hold_posture(self) -> Any:
        """The current output as a constant posture (`cpg.ConstantMotion`), checked against the
        bounds in force: what every stop and hold switches to."""
        posture = self._cpg.ConstantMotion(self.y.copy(), name="hold")
        self._cpg.prepare(posture, self.limits, None)
        return posture

    def _hold_after_fault(self) -> None:
        """fault -> recovered: hold the last valid output, drop what was playing."""
        try:
            program = self.program
            if program is not None and program.state in ("running", "paused"):
                program.state = "cancelled"
            self._pending_limits = None
            self.osc.set_motion(self.hold_posture(), None, phase_on_switch="keep", blend=0.0)
        except Exception:  # noqa: BLE001 - the output stays the last valid one regardless
            log.exception("runtime: the hold after a fault failed")
        self.setpoint = Setpoint(motion=HOLD_ID, period=None, gamma=self.setpoint.gamma,
                                 held=True)
        self.resume_to = None
        self.station = State.STILL

    # ================================================================ off the tick
    def prepare(self, command: Command) -> _Ready:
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
            return _Ready(command, cpg.JointLimits(command.lower, command.upper,
                                                   command.max_velocity))
        elif isinstance(command, AddMotion):
            return _Ready(command, command.motion.build())
        elif isinstance(command, Hold):
            # the newest output, at most one loop period old, as the posture to hold
            return _Ready(command, self.hold_posture())
        return _Ready(command)


class _SchedAttr(ctypes.Structure):
    """Linux's `struct sched_attr` (sched_setattr(2))."""

    _fields_ = [("size", ctypes.c_uint32), ("policy", ctypes.c_uint32),
                ("flags", ctypes.c_uint64), ("nice", ctypes.c_int32),
                ("priority", ctypes.c_uint32), ("runtime", ctypes.c_uint64),
                ("deadline", ctypes.c_uint64), ("period", ctypes.c_uint64),
                ("util_min", ctypes.c_uint32), ("util_max", ctypes.c_uint32)]


_SYS_SCHED_SETATTR = {"x86_64": 314, "aarch64": 274}


def _request_slice(slice_us: float) -> str:
    """Ask the fair scheduler for a custom slice for this thread (EEVDF, Linux 6.12+): a waking
    task with a short slice gets an early deadline and preempts at once. Still SCHED_OTHER."""
    number = _SYS_SCHED_SETATTR.get(os.uname().machine)
    if number is None:
        return f"time slice not set (sched_setattr unknown on {os.uname().machine})"
    libc = ctypes.CDLL(None, use_errno=True)
    attr = _SchedAttr(size=ctypes.sizeof(_SchedAttr), policy=0, flags=0,
                      nice=os.getpriority(os.PRIO_PROCESS, 0), runtime=int(slice_us * 1000))
    result = libc.syscall(number, 0, ctypes.byref(attr), 0)
    if result != 0:
        return f"time slice {slice_us:g} us refused: {os.strerror(ctypes.get_errno())}"
    return f"time slice {slice_us:g} us"


def _lock_memory() -> str:
    libc = ctypes.CDLL(ctypes.util.find_library("c") or "libc.so.6", use_errno=True)
    if libc.mlockall(_MCL_CURRENT | _MCL_FUTURE) != 0:
        return f"mlockall refused: {os.strerror(ctypes.get_errno())}"
    return "memory locked (mlockall)"


def _configure_process(settings: Any) -> list[str]:
    """CPU affinity, SCHED_FIFO and mlockall as the settings ask; returns what happened."""
    notes = []
    if settings.loop_nice:
        try:
            os.setpriority(os.PRIO_PROCESS, 0, settings.loop_nice)
            notes.append(f"nice {settings.loop_nice}")
        except OSError as exc:
            notes.append(f"nice {settings.loop_nice} refused ({exc}); niceness "
                         f"{os.getpriority(os.PRIO_PROCESS, 0)}")
            log.warning("runtime: nice %d refused (%s)", settings.loop_nice, exc)
    if settings.loop_slice_us and settings.loop_priority <= 0:
        notes.append(_request_slice(settings.loop_slice_us))
    if settings.loop_cpu is not None:
        try:
            os.sched_setaffinity(0, {settings.loop_cpu})
            notes.append(f"pinned to CPU {settings.loop_cpu}")
        except OSError as exc:
            notes.append(f"CPU affinity {settings.loop_cpu} refused: {exc}")
    if settings.loop_priority > 0:
        try:
            os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(settings.loop_priority))
            notes.append(f"SCHED_FIFO priority {settings.loop_priority}")
        except (OSError, AttributeError) as exc:
            notes.append(f"SCHED_FIFO {settings.loop_priority} refused ({exc}); normal scheduling")
        notes.append(_lock_memory())
    return notes


def _receiver(runtime: Runtime, conn: Any, loop: Any) -> None:
    """Read commands until Shutdown; stop the loop when the API process goes away."""
    parent = runtime.config.parent_pid
    while True:
        try:
            if not conn.poll(PARENT_CHECK_S):
                if os.getppid() != parent:
                    break
                continue
            command = conn.recv()
        except (EOFError, OSError):
            break
        try:
            ready = runtime.prepare(command)
        except Exception as exc:  # noqa: BLE001 - answer, do not die
            runtime.outbox.put(Ack(id=getattr(command, "id", -1), accepted=False, seq=runtime.seq,
                                   t=float(runtime.osc.t), message=f"refused: {exc}",
                                   previous=runtime.setpoint, new=runtime.setpoint,
                                   status_code=422))
            continue
        runtime.inbox.append(ready)
        if isinstance(command, Shutdown):
            return                  # the tick applies it and stops the loop
    log.warning("the API process went away; the runtime stops")
    runtime.stop_requested = True
    loop.stop()


def _sender(runtime: Runtime, conn: Any) -> None:
    while True:
        message = runtime.outbox.get()
        if message is None:
            return
        try:
            conn.send(message)
        except (OSError, ValueError, EOFError):
            return


def runtime_main(config: RuntimeConfig, conn: Any) -> None:
    """Entry point of the runtime process (`multiprocessing` spawn target)."""
    from server.loop import FixedRateLoop

    signal.signal(signal.SIGINT, signal.SIG_IGN)
    logging.basicConfig(level=str(config.settings.get("log_level", "info")).upper(),
                        format="%(asctime)s %(levelname)s %(name)s: %(message)s")
    shared = SharedState.attach(config.shm_name)
    runtime = Runtime(config, shared)
    header = shared.header
    header[Header.WRITER_PID] = os.getpid()
    header[Header.GENERATION] = config.generation
    settings = runtime.settings
    sys.setswitchinterval(settings.switch_interval_s)

    ready = Ready(pid=os.getpid(), generation=config.generation)
    warm_until = int(READY_AFTER_S * settings.loop_rate)

    def tick(steps: int) -> None:
        runtime.tick(steps)
        if runtime.stop_requested:
            loop.stop()
        nonlocal warm_until
        if warm_until > 0:
            warm_until -= steps
            if warm_until <= 0:            # the loop has run a while: ready for clients
                runtime.outbox.put(ready)

    loop = FixedRateLoop(tick, settings.loop_rate, periods=shared.periods,
                         work=shared.work, counters=header, index_at=Header.TIMING_INDEX,
                         ticks_at=Header.TICKS, steps_at=Header.STEPS,
                         overruns_at=Header.OVERRUNS, errors_at=Header.ERRORS,
                         spin_s=settings.loop_spin_us * 1e-6,
                         on_error=lambda exc: runtime._fault(f"loop tick raised {exc!r}"))

    def on_term(signum: int, frame: Any) -> None:
        runtime.stop_requested = True
        loop.stop()

    signal.signal(signal.SIGTERM, on_term)
    notes = _configure_process(settings)
    # everything built so far lives until exit: out of the collector's reach
    gc.collect()
    gc.freeze()
    receiver = threading.Thread(target=_receiver, args=(runtime, conn, loop),
                                name="icpg-runtime-commands", daemon=True)
    sender = threading.Thread(target=_sender, args=(runtime, conn), name="icpg-runtime-acks",
                              daemon=True)
    sender.start()
    receiver.start()
    log.info("runtime %d (generation %d) at %g Hz%s", os.getpid(), config.generation,
             settings.loop_rate, "; " + "; ".join(notes) if notes else "")
    try:
        loop.run()
    finally:
        runtime.outbox.put(None)
        sender.join(1.0)
        shared.close()
