"""The runtime: the state on the real-time path, built from a `RuntimeConfig`, and the tick.

Each tick (`Runtime.tick`, once a loop period, in the runtime process's main thread) applies a
stop and the commands that are ready, runs the program, steps the oscillator and the simulated
arm, and writes one frame; it never blocks and never raises. A fault keeps the last valid output
and holds it.
"""

from __future__ import annotations

import collections
import logging
import math
import queue
import time
from typing import TYPE_CHECKING

import numpy as np

from server.runtime.apply import CommandApplier, PendingLimits, PreparedCommand
from server.runtime.commands import Ack, Ready, RuntimeConfig, RuntimeEvent, Setpoint
from server.runtime.frames import FrameWriter
from server.runtime.program import Program, ProgramPlayer
from server.runtime.shared import HOLD_ID, PSI_MODES, Header, SharedState
from server.station import State

if TYPE_CHECKING:
    from cpg import ConstantMotion

log = logging.getLogger("icpg.runtime")

#: A fault is reported to the API process at most this often (s); the count is always exact.
FAULT_REPORT_INTERVAL_S = 1.0
#: Commands applied in one tick at most (a switch costs 40-70 us of the 1 ms period): a burst
#: that arrives together is applied over the next ticks, in order, never in one late tick
MAX_COMMANDS_PER_TICK = 4


class Runtime(CommandApplier, ProgramPlayer, FrameWriter):
    """The real-time side of the service, built inside the runtime process from `config`.

    Its parts are mixed in, so the tick reaches every method and every piece of state on
    `self` directly (no object in between): the commands (`server.runtime.apply`), the program
    (`server.runtime.program`) and the output frames (`server.runtime.frames`)."""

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
        # every kernel entry point the loop may call, once before the loop: the compiled kernel
        # loads from numba's cache (or compiles: in a runtime process, `server.runtime.warmup`
        # chose the interpreted kernel instead when the cache is cold)
        from cpg import backend
        backend.exercise(self.osc.kernel_impl)
        self.setpoint = setpoint
        self.resume_to: Setpoint | None = initial.resume
        self.program: Program | None = None
        if initial.program is not None:      # a program a crash interrupted: paused until Resume
            p = initial.program
            self.program = Program(entries=p.entries, next_index=p.next_index,
                                    elapsed=p.elapsed, state="paused",
                                    mark_elapsed=p.mark_elapsed, cycles=p.cycles,
                                    program_id=p.program_id)
        self.recovered = initial.recovered
        #: the station's state (`server.station`): still at power-up and after any restart
        self.station = State.STILL if setpoint.held else State.MOVING
        self._stop_seen = int(shared.header[Header.STOP_REQUEST])
        shared.header[Header.STOP_APPLIED] = self._stop_seen   # a stop for a dead runtime: done
        self.applied = -1
        self._pending_limits: PendingLimits | None = None
        self.sim = None
        if settings.simulate:
            from motions.sim import SimulatedRobot
            self.sim = SimulatedRobot(self.robot, dt=self.dt, q0=q0)
        self.y = self.osc.y.copy()
        self.dy = self.osc.dy.copy()
        self.ddy = self.osc.ddy.copy()
        self.mq, self.mdq = q0.copy(), np.zeros_like(q0)
        self.lyapunov = float(self.osc.lyapunov)
        #: the output is on its motion's cycle (a held posture is; a motion joins it first)
        self.settled = bool(setpoint.held)
        self._settle_from = float(self.osc.t)
        self.seq = int(initial.seq)
        self.fault = False
        self._last_fault_report = -math.inf
        self._record_every = 1.0 / settings.record_rate
        self._next_record_t = -math.inf
        self._status_ok = cpg.StepStatus.OK
        self._psi_codes = {name: i for i, name in enumerate(PSI_MODES)}
        self.inbox: collections.deque[PreparedCommand] = collections.deque()
        self.outbox: queue.SimpleQueue[Ack | RuntimeEvent | Ready | None] = queue.SimpleQueue()
        self.stop_requested = False
        # acknowledgements and events of a tick name the frame that first shows them, and are
        # sent only once that frame is published (so an acknowledged change is already visible)
        self._frame_seq = 0
        self._frame_t = float(self.osc.t)
        self._in_tick = False
        self._deferred: list[Ack | RuntimeEvent] = []
        self.write_frame()

    # ================================================================ the tick
    def _emit(self, message: Ack | RuntimeEvent) -> None:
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
        for _ in range(min(len(inbox), MAX_COMMANDS_PER_TICK)):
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
            self._follow_settling()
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

    def hold_posture(self) -> ConstantMotion:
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
            self._set_motion(self.hold_posture(), None, phase_on_switch="keep", blend=0.0)
        except Exception:  # noqa: BLE001 - the output stays the last valid one regardless
            log.exception("runtime: the hold after a fault failed")
        self.setpoint = Setpoint(motion=HOLD_ID, period=None, gamma=self.setpoint.gamma,
                                 held=True)
        self.resume_to = None
        self.station = State.STILL
