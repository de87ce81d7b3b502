"""The read model: what clients read, from the runtime's shared memory, never waiting for the loop.

The newest frame (with `status` dead/stale when so), the setpoint and the station, GET
/api/state, the program's progress, the loop's timing, the robot, and /api/health with each
part's state. Before the runtime has published a frame, the reads answer from where it will
start (`initial`).
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass
from typing import TYPE_CHECKING

import numpy as np

from server.config import Settings
from server.controller.catalogue import MotionCatalogue
from server.controller.program import NO_PROGRAM, Compiled
from server.frame import Frame
from server.controller.progress import Published, sets_progress
from server.records import (JSONObject, JSONValue, LoopTiming, ProgramStatus, ProgramSummary,
                            Setpoint, State)
from server.runtime.commands import InitialState
from server.runtime.commands import Setpoint as RuntimeSetpoint
from server.runtime.reader import HOLD_MOTION, FrameReader, Snapshot, with_status
from server.runtime.shared import HOLD_ID
from server.station import State as StationState

if TYPE_CHECKING:
    from motions.robots import Robot
    from server.runtime.supervisor import RuntimeSupervisor
    from server.storage import History

__all__ = ["FaultLog", "ReadModel", "StopTally", "initial_frame"]

#: GET /api/state and /api/health reuse loop timing figures this young (s): they sort the whole
#: timing window (about 0.6 ms at 1 kHz), which moves by a hundredth of itself in that time
LOOP_TIMING_MAX_AGE_S = 0.1


class FaultLog:
    """The last loop fault or runtime death (health reports it for ICPG_FAULT_HOLD_S s)."""

    def __init__(self) -> None:
        #: {"message", "t" (CPG time, s), "wall" (unix time, s), "count"}; None before any
        self.last: JSONObject | None = None
        self.mono = -math.inf           # time.monotonic() of the last one

    def note(self, message: str, t: float, count: int) -> None:
        self.mono = time.monotonic()
        self.last = {"message": message, "t": t, "wall": time.time(), "count": count}


@dataclass
class StopTally:
    """Stops applied that the history could not take (health counts them)."""

    unrecorded: int = 0
    #: the last stop was not recorded (the log says so once per outage)
    failing: bool = False


def initial_frame(robot: Robot, motion: str, period: float | None, held: bool) -> Frame:
    """The frame reads show before the runtime publishes: the robot's rest posture, at rest."""
    q0 = np.asarray(robot.rest_posture, dtype=np.float64)
    return Frame(
        seq=0, t=0.0, phase=0.0, motion=motion, period=period, q=q0.copy(),
        dq=np.zeros_like(q0), ddq=np.zeros_like(q0),
        ee=np.asarray(robot.forward_kinematics(q0), dtype=np.float64), mq=q0.copy(),
        mdq=np.zeros_like(q0), status="stale", station="still" if held else "moving")


class ReadModel:
    """The reads. `attach` gives it the runtime (after `Controller.launch`); `initial`,
    `program`, `program_client`, `console`, `serving_mark` and `stopped` are set by the
    controller."""

    def __init__(self, settings: Settings, robot: Robot, catalogue: MotionCatalogue,
                 initial: InitialState, frame: Frame) -> None:
        self.settings = settings
        self.robot = robot
        self.catalogue = catalogue
        #: where the (next) runtime starts
        self.initial = initial
        self._initial_frame = frame
        self.supervisor: RuntimeSupervisor | None = None
        self.reader: FrameReader | None = None
        #: the program sent last, and who sent it
        self.program: Compiled = NO_PROGRAM
        self.program_client: str | None = None
        #: what /api/health reports about the console
        self.console: JSONObject = {"requested": False, "running": False, "reason": None,
                                    "url": None}
        #: the timing window starts here (`Controller.start`)
        self.serving_mark: int | None = None
        self.faults = FaultLog()
        self.stops = StopTally()
        #: the service stopped (`Controller.stop`): health says so, a dying runtime stays dead
        self.stopped = False
        #: (monotonic time, reader, serving mark, figures) of the newest loop timing
        self._timing: tuple[float, FrameReader, int | None, LoopTiming] | None = None

    def attach(self, supervisor: RuntimeSupervisor, reader: FrameReader) -> None:
        self.supervisor = supervisor
        self.reader = reader

    # ---------------------------------------------------------------- frames and setpoints
    def snapshot(self) -> Snapshot | None:
        return self.reader.latest() if self.reader is not None else None

    def status(self) -> str | None:
        """"dead" / "stale" when the runtime is down or its frames stopped; None when fine."""
        supervisor = self.supervisor
        if supervisor is None:
            return "stale"
        if not supervisor.alive:
            return "dead"
        if self.reader is not None and self.reader.stale():
            return "stale"
        return None

    def latest(self) -> Frame:
        """The newest loop frame (never blocks); its `status` says dead/stale when so."""
        snapshot = self.snapshot()
        if snapshot is None:
            return self._initial_frame
        status = self.status()
        return snapshot.frame if status is None else with_status(snapshot.frame, status)

    def latest_seq(self) -> int:
        """Sequence number of the newest frame (a cheap read: decides whether to re-send)."""
        return self.reader.head() if self.reader is not None else 0

    def source_alive(self) -> bool:
        """False while the runtime process is dead (streams close with a dead-source code)."""
        return self.supervisor is not None and self.supervisor.alive

    def station(self) -> StationState:
        """The station's state (`server.station`): what the runtime published, or `fault`
        while it is down."""
        supervisor = self.supervisor
        if supervisor is not None and supervisor.generation >= 0 and not supervisor.alive:
            return StationState.FAULT
        snapshot = self.snapshot()
        if snapshot is None:
            return StationState.STILL if self.initial.setpoint.held else StationState.MOVING
        return snapshot.station

    def setpoint(self) -> Setpoint:
        """What the CPG is told to do now, with the station's state."""
        snapshot = self.snapshot()
        station = self.station().value
        if snapshot is None:
            initial = self.initial.setpoint
            return Setpoint(motion=HOLD_MOTION if initial.held
                            else self.catalogue.names[initial.motion],
                            period=initial.period, gamma=initial.gamma, held=initial.held,
                            station=station)
        frame = snapshot.frame
        return Setpoint(motion=frame.motion, period=frame.period, gamma=snapshot.gamma,
                        held=snapshot.held, station=station)

    def runtime_setpoint(self, setpoint: RuntimeSetpoint | None,
                         station: str | None = None) -> Setpoint | None:
        """A runtime setpoint (motion by id) as clients read it (motion by name)."""
        if setpoint is None:
            return None
        return Setpoint(motion=HOLD_MOTION if setpoint.held or setpoint.motion == HOLD_ID
                        else self.catalogue.names[setpoint.motion], period=setpoint.period,
                        gamma=setpoint.gamma, held=setpoint.held, station=station)

    def current_motion(self) -> str:
        """The motion playing, or while held the one Resume plays (what a period alone or a
        timeline entry without a motion applies to)."""
        snapshot = self.snapshot()
        current = self.setpoint().motion
        if snapshot is not None and snapshot.held:
            current = snapshot.resume_motion or current
        return current

    # ---------------------------------------------------------------- the views
    def robot_info(self) -> JSONObject:
        """GET /api/robot: joints, the robot's limits (rad, rad/s), gains, loop rate."""
        lim, gains = self.catalogue.robot_limits, self.robot.gains
        B, K, D = gains.broadcast(lim.n)
        return {
            "name": self.robot.name, "joints": list(self.robot.joint_names), "n": lim.n,
            "ee_frame": self.robot.ee_frame,
            "limits": lim.to_dict(),
            "gains": {"B": B.tolist(), "K": K.tolist(), "D": D.tolist(),
                      "gamma": self.setpoint().gamma, "p": gains.p},
            "rest_posture": np.asarray(self.robot.rest_posture).tolist(),
            "dt": self.settings.dt, "loop_rate": self.settings.loop_rate,
            "max_gamma": self.settings.max_gamma, "max_period": self.settings.max_period,
        }

    def loop_timing(self) -> LoopTiming:
        """The loop's timing since the service started serving (zeros before the runtime)."""
        if self.reader is None:
            return LoopTiming(target_rate_hz=self.settings.loop_rate, rate_hz=0.0,
                              mean_period_ms=0.0, p99_period_ms=0.0, max_period_ms=0.0,
                              p99_period_error_ms=0.0, mean_work_ms=0.0, p99_work_ms=0.0,
                              ticks=0, steps=0, overruns=0, skipped=0, errors=0, window=0,
                              window_overruns=0, window_overrun_share=0.0)
        now, cached = time.monotonic(), self._timing
        if cached is not None and now - cached[0] < LOOP_TIMING_MAX_AGE_S \
                and cached[1] is self.reader and cached[2] == self.serving_mark:
            return cached[3]
        timing = LoopTiming(**self.reader.timing(self.settings.loop_rate,
                                                 since=self.serving_mark).as_dict())
        self._timing = (now, self.reader, self.serving_mark, timing)
        return timing

    def state(self) -> State:
        """Everything GET /api/state returns."""
        frame = self.latest()
        snapshot = self.snapshot()
        setpoint = self.setpoint()
        lyapunov = frame.lyapunov if snapshot is not None else math.inf
        return State(
            time=frame.t, seq=frame.seq, phase=frame.phase, motion=frame.motion,
            period=frame.period, gamma=setpoint.gamma,
            mode="AS" if setpoint.gamma == 0 else "AOS", held=setpoint.held,
            station=setpoint.station or self.station().value,
            resume_motion=snapshot.resume_motion if snapshot else None,
            resume_period=snapshot.resume_period if snapshot else None,
            status=frame.status, q=frame.q.tolist(), dq=frame.dq.tolist(),
            ddq=frame.ddq.tolist(), ee=frame.ee.tolist(), mq=frame.mq.tolist(),
            mdq=frame.mdq.tolist(), lyapunov=lyapunov if math.isfinite(lyapunov) else 1e300,
            converged=bool(lyapunov < self.settings.converged_threshold),
            converged_threshold=self.settings.converged_threshold,
            psi_mode=snapshot.psi_mode if snapshot else "unknown",
            limits_id=snapshot.limits_id if snapshot else 0,
            limits_pending=snapshot.limits_pending if snapshot else False,
            program=self.program_summary(), loop=self.loop_timing())

    def program_status(self) -> ProgramStatus:
        """The current (or last) program: state, entries, next index, program time elapsed."""
        snapshot = self.snapshot()
        records = self.program.records
        if snapshot is None or snapshot.program_state == "none" or not records:
            return ProgramStatus(state="none", entries=[], next_index=0, elapsed=0.0,
                                 client=None, next_t=None)
        index = snapshot.program_index
        now = Published(state=snapshot.program_state, next_index=index,
                        elapsed=snapshot.program_elapsed, mark=snapshot.program_mark,
                        cycles=snapshot.program_cycles, settled=snapshot.settled,
                        station=snapshot.station.value)
        return ProgramStatus(state=snapshot.program_state, entries=list(records),
                             next_index=index, elapsed=snapshot.program_elapsed,
                             client=self.program_client,
                             next_t=records[index].t if index < len(records) else None,
                             progress=sets_progress(records, now))

    def program_summary(self) -> ProgramSummary:
        status = self.program_status()
        return ProgramSummary(state=status.state, next_index=status.next_index,
                              elapsed=status.elapsed, next_t=status.next_t,
                              length=len(status.entries))

    def health(self, history: History | None) -> JSONObject:
        """{"status": "ok" | "degraded", "reasons": [...], and each part's state} (`history`
        None while it is not open)."""
        reasons: list[JSONValue] = []
        supervisor = self.supervisor
        runtime_alive = supervisor is not None and supervisor.alive
        if self.stopped:
            reasons.append("service stopped")
        elif supervisor is None:
            reasons.append("the runtime process has not been started")
        elif not runtime_alive:
            reasons.append(supervisor.down_reason())
        elif self.reader is not None and self.reader.stale():
            reasons.append(f"the loop published no frame for {self.reader.age_s() * 1e3:.0f} ms")
        since = time.monotonic() - self.faults.mono
        last_fault = self.faults.last
        if last_fault is not None and since < self.settings.fault_hold_s:
            reasons.append(f"loop fault {since:.1f} s ago: {last_fault['message']}")
        timing = self.loop_timing()
        share = timing.window_overrun_share
        # a share needs enough periods to mean something: at least a second's worth
        if timing.window >= self.settings.loop_rate and share > self.settings.max_overrun_share:
            reasons.append(f"the loop missed {share:.2%} of its deadlines over the last "
                           f"{timing.window} periods (more than {self.settings.max_overrun_share:.2%})")
        writable, why = (history.status() if history is not None
                         else (False, "the history is not open yet"))
        if not writable:
            reasons.append(f"history not writable: {why}; commands are refused")
        console = dict(self.console)
        if console["requested"] and not console["running"]:
            reasons.append(f"console not running: {console['reason'] or 'unknown reason'}")
        frame = self.latest()
        if self.stops.failing:
            reasons.append(f"{self.stops.unrecorded} stop(s) applied but not recorded since "
                           "the service started: the history could not take them")
        return {"status": "degraded" if reasons else "ok", "reasons": reasons,
                "station": self.station().value, "stops_unrecorded": self.stops.unrecorded,
                "loop_alive": runtime_alive and not (self.reader and self.reader.stale()),
                "runtime": {"alive": runtime_alive,
                            "pid": supervisor.pid if supervisor else None,
                            "generation": supervisor.generation if supervisor else -1,
                            "shared_memory": supervisor.shared.name if supervisor else None,
                            "died_at": supervisor.died_at if supervisor else None,
                            "restarts": supervisor.deaths if supervisor else 0},
                "history": {"writable": writable, "reason": why},
                "console": console,
                "faults": self.reader.faults() if self.reader else 0,
                "last_fault": last_fault, "time": frame.t,
                "loop_overrun_share": share}
