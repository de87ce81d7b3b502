"""The controller: the one command path of the service, in the API process.

REST routes, the websocket stream and the therapist console all call these methods, so every
client gets the same validation and the same record. The controller steps nothing: the CPG loop
runs in its own process (`server.runtime`), and the controller

1. validates a request once (`server.validation`: motion names, T_min through `cpg.prepare`,
   finite numbers, bounds, program timelines);
2. writes its history row and waits until the row is durable (`server.storage`); when the
   history cannot be written the request is refused with 503 and nothing changes (fail-closed);
3. sends a typed command (`server.runtime.commands`) to the runtime, which applies it at its
   next tick and acknowledges it (applied at loop sequence number N, or refused with the reason);
4. answers with a typed record (`server.records`) and tells the listeners.

Reads (`latest`, `state`, `program_status`, `health`, the recording) come from the runtime's
shared memory and never wait for the loop. If the runtime process dies, health turns `degraded`
at once, commands answer 503, the stream frames say `dead`, and a new runtime starts that holds
the last published posture; it never resumes a motion by itself.

Threads: callers (uvicorn's worker threads, the console) run the command path, serialised by a
lock; the supervisor's reader thread delivers the runtime's acknowledgements and events; the
event thread calls listeners (`add_listener`), so a slow listener never delays a request.
"""

from __future__ import annotations

import dataclasses
import logging
import math
import queue
import threading
import time
from collections.abc import Callable
from typing import Any

import numpy as np

from server.config import Settings
from server.frame import Frame
from server.records import (CommandResult, ExerciseSet, LoopTiming, MotionInfo, ProgramEntryResolved,
                            ProgramStatus, ProgramSummary, Setpoint, State)
from server.runtime.commands import (AddMotion, CancelProgram, Command, InitialState,
                                     MotionData, ProgramEntry, ProgramProgress, Resume,
                                     RuntimeEvent, SetGamma, SetLimits, StartProgram,
                                     SwitchMotion)
from server.runtime.commands import Setpoint as RuntimeSetpoint
from server.runtime.reader import HOLD_MOTION, FrameReader, SharedRecording, Snapshot, with_status
from server.runtime.shared import HOLD_ID
from server.runtime.supervisor import RuntimeSupervisor, RuntimeUnavailable
from server.therapy import recovery
from server.station import Event as StationEvent
from server.station import Refusal, next_state
from server.station import State as StationState
from server.storage import Event, History, StorageError
from server.validation import (MAX_PROGRAM_SECONDS, MIN_RANGE, MIN_SPEED_LIMIT, CommandError,
                               LibraryMotion, ResolvedEntry, Validator)

__all__ = ["HOLD_MOTION", "CommandError", "Controller"]

log = logging.getLogger(__name__)

#: most sets in one program of sets; longest rest between two sets, s
MAX_SETS = 100
MAX_REST_S = 3600.0
#: the name a program's rest (the arm holds the posture reached) has in the program's entries
REST_MOTION = "rest"



class Controller:
    """One per service. Build with `Controller(settings)`; `start()` starts the runtime.

    Args:
        settings: service settings (robot, library, loop rate, limits on client values, ...).
        history: the session record (default: `History.from_settings(settings)`).
    """

    def __init__(self, settings: Settings, *, history: History | None = None) -> None:
        from motions.library import load_library
        from motions.robots import load_robot

        self.settings = settings
        self.robot = load_robot(settings.robot)
        self.library = load_library(settings.library or settings.robot)
        self.limits = self.robot.limits
        self.dt = settings.dt
        self.motions: dict[str, LibraryMotion] = {}
        for index, name in enumerate(self.library.names):
            entry = self.library.get(name)
            periodic = entry.kind == "periodic"
            # never trust the stored T_min: recompute it from the motion and our limits
            self.motions[name] = LibraryMotion(
                id=index, name=name, kind=entry.kind,
                nominal_period=float(entry.nominal_period) if periodic else None,
                t_min=float(entry.motion.t_min(self.limits)) if periodic else 0.0,
                description=entry.description, motion=entry.motion)
        if not self.motions:
            raise ValueError(f"motion library {settings.library or settings.robot!r} is empty")
        self._names = list(self.motions)
        self.robot_limits = self.limits
        self.limits_id = 0
        self._added: list[MotionData] = []
        self.validator = Validator(self.motions, self.limits, max_period=settings.max_period,
                                   max_gamma=settings.max_gamma)
        gamma = self.validator.gamma(settings.gamma if settings.gamma is not None
                                     else self.robot.gains.gamma)
        # still at power-up: the arm holds the rest posture until an operator plays something
        # (`--start-moving MOTION` plays one at once, for demos)
        start_setpoint = RuntimeSetpoint(HOLD_ID, None, gamma, held=True)
        start_name, start_period = HOLD_MOTION, None
        if settings.start_moving is not None:
            info = self.validator.lookup(settings.start_moving)
            start_name, start_period = info.name, self.validator.resolve_period(info, settings.period)
            start_setpoint = RuntimeSetpoint(info.id, start_period, gamma)
        self._initial = InitialState(position=None, velocity=None, setpoint=start_setpoint)
        q0 = np.asarray(self.robot.rest_posture, dtype=np.float64)
        self._initial_frame = Frame(
            seq=0, t=0.0, phase=0.0, motion=start_name, period=start_period, q=q0.copy(),
            dq=np.zeros_like(q0), ddq=np.zeros_like(q0),
            ee=np.asarray(self.robot.forward_kinematics(q0), dtype=np.float64), mq=q0.copy(),
            mdq=np.zeros_like(q0), status="stale",
            station="still" if start_setpoint.held else "moving")
        # opened by `launch()` while the runtime process boots (schema upgrades take seconds)
        self.history: History | None = history
        self._supervisor: RuntimeSupervisor | None = None
        self._reader: FrameReader | None = None
        self.recording: SharedRecording | None = None
        self._command_lock = threading.RLock()
        self._program_entries: list[ProgramEntryResolved] = []
        self._program_commands: tuple[ProgramEntry, ...] = ()
        self._program_client: str | None = None
        #: the patient on the station (their session runs): their exercises play only then
        self.patient: int | None = None
        #: every bound set by id (0: the robot's), to follow the runtime's after a fault
        self._limits_by_id: dict[int, Any] = {0: self.limits}
        #: the therapy data folder (recordings, reports, recovery points)
        self.data_dir = recovery.data_folder_for(settings)
        #: the session a crash interrupted, continued at this start (None: none)
        self.recovered: recovery.RecoveryPoint | None = None
        #: stops applied that the history could not take (health counts them)
        self.stops_unrecorded = 0
        self._stop_record_failing = False
        self._last_fault: dict[str, Any] | None = None
        self._last_fault_mono = -math.inf
        self._console: dict[str, Any] = {"requested": False, "running": False, "reason": None,
                                         "url": None}
        self._listeners: list[Callable[[dict[str, Any]], None]] = []
        self._events: queue.SimpleQueue[dict[str, Any] | None] = queue.SimpleQueue()
        self._event_thread: threading.Thread | None = None
        self._started = False
        self._stopped = False
        self._serving_mark: int | None = None

    # ================================================================ lifecycle
    def launch(self) -> None:
        """Spawn the runtime process, open the history meanwhile, and return: the runtime
        imports and warms up (a few seconds) while the caller starts the rest (the console, the
        web server). Raises what opening the history raises (the runtime is stopped then).
        Idempotent."""
        if self._supervisor is not None:
            return
        supervisor = RuntimeSupervisor(self.settings, self._names, self.limits.n,
                                       on_event=self._on_runtime_event, on_death=self._on_death)
        self._supervisor = supervisor
        self._reader = FrameReader(supervisor.shared, self._names)
        self.recording = SharedRecording(supervisor.shared, list(self.robot.joint_names),
                                         self._names, self.settings.record_rate)
        point = recovery.load(self.data_dir)
        if point is not None:
            try:
                self._restore(point)
            except (CommandError, ValueError, KeyError) as exc:
                log.error("session %d could not be recovered (%s); starting still without it",
                          point.session, getattr(exc, "message", exc))
                self.recovered = None
        supervisor.launch(self._initial)
        if self.history is None:
            try:
                self.history = History.from_settings(self.settings)
            except Exception:
                supervisor.stop()
                self._supervisor = None
                raise

    def start(self) -> None:
        """Start the event thread and the runtime process (launched now, with the history
        opened, unless `launch()` was called); returns once the runtime publishes frames."""
        if self._started:
            return
        self._started = True
        self._event_thread = threading.Thread(target=self._dispatch_events, name="icpg-events",
                                              daemon=True)
        self._event_thread.start()
        try:
            self.launch()
            self._supervisor.wait_ready()
        except Exception:
            if self._supervisor is not None:
                self._supervisor.stop()
            raise
        # the timing window starts here: the runtime's first ticks overlap the service's own
        # start-up (imports, the console) and are not what clients get
        self._serving_mark = self._reader.timing_index()
        self._record_quietly(Event(
            kind="start", accepted=True, client="server",
            message=f"service started: robot {self.robot.name}, {self.settings.loop_rate:g} Hz, "
                    f"runtime process {self._supervisor.pid}", new=self._setpoint().model_dump()))

    def stop(self) -> None:
        """Stop the runtime, record the stop, stop the event thread, close the history."""
        if self._stopped:
            return
        self._stopped = True
        if self._supervisor is not None:
            previous = self._setpoint().model_dump()
            self._supervisor.stop()
            self._record_quietly(Event(kind="stop", accepted=True, client="server",
                                       message="service stopped", previous=previous))
        self._events.put(None)
        if self._event_thread is not None:
            self._event_thread.join(2.0)
        if self.history is not None:
            self.history.close()

    @property
    def supervisor(self) -> RuntimeSupervisor | None:
        """The runtime's supervisor (after `start()`): pid, deaths, `kill()` for drills."""
        return self._supervisor

    def set_console_status(self, requested: bool, running: bool, reason: str | None,
                           url: str | None = None) -> None:
        """What /api/health reports about the console."""
        self._console = {"requested": bool(requested), "running": bool(running),
                         "reason": reason, "url": url}

    # ================================================================ listeners
    def add_listener(self, listener: Callable[[dict[str, Any]], None]) -> None:
        """Call `listener(event)` (from the event thread) for every accepted command and every
        refusal, from any client. `event` has kind, accepted, status_code, client, message,
        request, changed, previous, new, ts."""
        self._listeners.append(listener)

    def remove_listener(self, listener: Callable[[dict[str, Any]], None]) -> None:
        try:
            self._listeners.remove(listener)
        except ValueError:
            pass

    def _dispatch_events(self) -> None:
        while True:
            event = self._events.get()
            if event is None:
                return
            for listener in list(self._listeners):
                try:
                    listener(event)
                except Exception:  # noqa: BLE001 - a listener must not break the others
                    log.exception("event listener %r raised", listener)

    def _notify(self, event: Event) -> None:
        self._events.put(event.as_dict())

    def _record_quietly(self, event: Event) -> None:
        """Record and notify an event whose loss would not change the robot (start, stop,
        runtime events, refusals): a history failure is logged, not raised."""
        try:
            if self.history is None:
                raise StorageError("the history is not open yet")
            self.history.record(event)
        except StorageError as exc:
            log.error("history: %s event not recorded: %s", event.kind, exc)
        self._notify(event)

    def note(self, kind: str, *, client: str, message: str,
             request: dict[str, Any] | None = None, tell_listeners: bool = True) -> None:
        """Record something a client did that does not move the arm (a session started,
        control taken in the console, ...) and tell the listeners unless told not to; a
        history failure is logged, not raised."""
        event = Event(kind=kind, accepted=True, client=client, message=message,
                      request=dict(request or {}), previous=self._setpoint().model_dump())
        try:
            if self.history is None:
                raise StorageError("the history is not open yet")
            self.history.record(event)
        except StorageError as exc:
            log.error("history: %s event not recorded: %s", kind, exc)
        if tell_listeners:
            self._notify(event)

    def refuse(self, kind: str, *, client: str, status_code: int, message: str,
               request: dict[str, Any] | None = None) -> None:
        """Record a refusal that happened before the command path (bad auth, a malformed or
        oversize body, a foreign Host or Origin). These are counted and sampled, not stored one
        row each (`History.record_refusal`), so a flood cannot fill the disk; listeners hear
        every one."""
        event = Event(kind=kind, accepted=False, client=client, status_code=status_code,
                      message=message, request=dict(request or {}),
                      previous=self._setpoint().model_dump())
        if self.history is not None:
            try:
                self.history.record_refusal(event)
            except StorageError as exc:
                log.error("history: refusal not recorded: %s", exc)
        self._notify(event)

    def _refused(self, kind: str, client: str, request: dict[str, Any], exc: CommandError) -> None:
        self._record_quietly(Event(kind=kind, accepted=False, client=client,
                                   status_code=exc.status_code, message=exc.message,
                                   request=request, previous=self._setpoint().model_dump()))

    def _refused_after_record(self, row: int, kind: str, client: str, request: dict[str, Any],
                              exc: CommandError) -> None:
        """The row written before the command was sent becomes the refusal it turned into."""
        self.history.mark_refused(row, exc.status_code, exc.message)
        self._notify(Event(kind=kind, accepted=False, client=client, status_code=exc.status_code,
                           message=exc.message, request=request,
                           previous=self._setpoint().model_dump()))

    # ================================================================ reading
    def _snapshot(self) -> Snapshot | None:
        return self._reader.latest() if self._reader is not None else None

    def _status(self) -> str | None:
        """"dead" / "stale" when the runtime is down or its frames stopped; None when fine."""
        supervisor = self._supervisor
        if supervisor is None:
            return "stale"
        if not supervisor.alive:
            return "dead"
        if self._reader is not None and self._reader.stale():
            return "stale"
        return None

    def latest(self) -> Frame:
        """The newest loop frame (never blocks); its `status` says dead/stale when so."""
        snapshot = self._snapshot()
        if snapshot is None:
            return self._initial_frame
        status = self._status()
        return snapshot.frame if status is None else with_status(snapshot.frame, status)

    def latest_seq(self) -> int:
        """Sequence number of the newest frame (a cheap read: decides whether to re-send)."""
        return self._reader.head() if self._reader is not None else 0

    def source_alive(self) -> bool:
        """False while the runtime process is dead (streams close with a dead-source code)."""
        return self._supervisor is not None and self._supervisor.alive

    def station(self) -> StationState:
        """The station's state (`server.station`): what the runtime published, or `fault`
        while it is down."""
        supervisor = self._supervisor
        if supervisor is not None and supervisor.generation >= 0 and not supervisor.alive:
            return StationState.FAULT
        snapshot = self._snapshot()
        if snapshot is None:
            return StationState.STILL if self._initial.setpoint.held else StationState.MOVING
        return snapshot.station

    def _setpoint(self) -> Setpoint:
        snapshot = self._snapshot()
        station = self.station().value
        if snapshot is None:
            initial = self._initial.setpoint
            return Setpoint(motion=HOLD_MOTION if initial.held else self._names[initial.motion],
                            period=initial.period, gamma=initial.gamma, held=initial.held,
                            station=station)
        frame = snapshot.frame
        return Setpoint(motion=frame.motion, period=frame.period, gamma=snapshot.gamma,
                        held=snapshot.held, station=station)

    def _runtime_setpoint(self, setpoint: RuntimeSetpoint | None,
                          station: str | None = None) -> Setpoint | None:
        if setpoint is None:
            return None
        return Setpoint(motion=HOLD_MOTION if setpoint.held or setpoint.motion == HOLD_ID
                        else self._names[setpoint.motion], period=setpoint.period,
                        gamma=setpoint.gamma, held=setpoint.held, station=station)

    def motion_list(self) -> list[MotionInfo]:
        return [MotionInfo(name=m.name, kind=m.kind, nominal_period=m.nominal_period,
                           t_min=m.t_min, description=m.description)
                for m in self.motions.values()]

    def robot_info(self) -> dict[str, Any]:
        lim, gains = self.robot_limits, self.robot.gains
        B, K, D = gains.broadcast(lim.n)
        return {
            "name": self.robot.name, "joints": list(self.robot.joint_names), "n": lim.n,
            "ee_frame": self.robot.ee_frame,
            "limits": {"lower": lim.lower.tolist(), "upper": lim.upper.tolist(),
                       "max_velocity": lim.max_velocity.tolist()},
            "gains": {"B": B.tolist(), "K": K.tolist(), "D": D.tolist(),
                      "gamma": self._setpoint().gamma, "p": gains.p},
            "rest_posture": np.asarray(self.robot.rest_posture).tolist(),
            "dt": self.dt, "loop_rate": self.settings.loop_rate,
            "max_gamma": self.settings.max_gamma, "max_period": self.settings.max_period,
        }

    def loop_timing(self) -> LoopTiming:
        if self._reader is None:
            return LoopTiming(target_rate_hz=self.settings.loop_rate, rate_hz=0.0,
                              mean_period_ms=0.0, p99_period_ms=0.0, max_period_ms=0.0,
                              p99_period_error_ms=0.0, mean_work_ms=0.0, p99_work_ms=0.0,
                              ticks=0, steps=0, overruns=0, skipped=0, errors=0, window=0,
                              window_overruns=0, window_overrun_share=0.0)
        return LoopTiming(**self._reader.timing(self.settings.loop_rate,
                                                since=self._serving_mark).as_dict())

    def state(self) -> State:
        """Everything GET /api/state returns."""
        frame = self.latest()
        snapshot = self._snapshot()
        setpoint = self._setpoint()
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
            program=self._program_summary(), loop=self.loop_timing())

    def health(self) -> dict[str, Any]:
        """{"status": "ok" | "degraded", "reasons": [...], and each part's state}."""
        reasons = []
        supervisor = self._supervisor
        runtime_alive = supervisor is not None and supervisor.alive
        if self._stopped:
            reasons.append("service stopped")
        elif supervisor is None:
            reasons.append("the runtime process has not been started")
        elif not runtime_alive:
            reasons.append(supervisor.down_reason())
        elif self._reader is not None and self._reader.stale():
            reasons.append(f"the loop published no frame for {self._reader.age_s() * 1e3:.0f} ms")
        since = time.monotonic() - self._last_fault_mono
        if self._last_fault is not None and since < self.settings.fault_hold_s:
            reasons.append(f"loop fault {since:.1f} s ago: {self._last_fault['message']}")
        timing = self.loop_timing()
        share = timing.window_overrun_share
        # a share needs enough periods to mean something: at least a second's worth
        if timing.window >= self.settings.loop_rate and share > self.settings.max_overrun_share:
            reasons.append(f"the loop missed {share:.2%} of its deadlines over the last "
                           f"{timing.window} periods (more than {self.settings.max_overrun_share:.2%})")
        writable, why = (self.history.status() if self.history is not None
                         else (False, "the history is not open yet"))
        if not writable:
            reasons.append(f"history not writable: {why}; commands are refused")
        console = dict(self._console)
        if console["requested"] and not console["running"]:
            reasons.append(f"console not running: {console['reason'] or 'unknown reason'}")
        frame = self.latest()
        if self._stop_record_failing:
            reasons.append(f"{self.stops_unrecorded} stop(s) applied but not recorded since "
                           "the service started: the history could not take them")
        return {"status": "degraded" if reasons else "ok", "reasons": reasons,
                "station": self.station().value, "stops_unrecorded": self.stops_unrecorded,
                "loop_alive": runtime_alive and not (self._reader and self._reader.stale()),
                "runtime": {"alive": runtime_alive,
                            "pid": supervisor.pid if supervisor else None,
                            "generation": supervisor.generation if supervisor else -1,
                            "shared_memory": supervisor.shared.name if supervisor else None,
                            "died_at": supervisor.died_at if supervisor else None,
                            "restarts": supervisor.deaths if supervisor else 0},
                "history": {"writable": writable, "reason": why},
                "console": console,
                "faults": self._reader.faults() if self._reader else 0,
                "last_fault": self._last_fault, "time": frame.t,
                "loop_overrun_share": share}

    def history_page(self, **kwargs: Any) -> dict[str, Any]:
        try:
            return self.history.page(**kwargs)
        except StorageError as exc:        # e.g. PostgreSQL down: 503 naming it, not a 500
            raise CommandError(503, str(exc), {"history": "unreadable"}) from None

    # ================================================================ the command path
    def _check_station(self, event: StationEvent, kind: str, client: str,
                       request: dict[str, Any]) -> None:
        """Refuse (recorded, nothing written first) what the station's table forbids now."""
        state = self.station()
        outcome = next_state(state, event)
        if isinstance(outcome, Refusal):
            exc = CommandError(outcome.status, outcome.reason, {"station": state.value})
            self._refused(kind, client, request, exc)
            raise exc

    def _execute(self, kind: str, client: str, request: dict[str, Any],
                 make: Callable[[int], Command], event: StationEvent) -> CommandResult:
        """Check the station's table, record durably, send to the runtime, wait for its
        acknowledgement (lock held). The runtime checks the table again when it applies the
        command, so a stop that comes in between wins."""
        self._check_station(event, kind, client, request)
        supervisor = self._supervisor
        if supervisor is None or not supervisor.alive:
            reason = supervisor.down_reason() if supervisor else "the runtime has not started"
            exc = CommandError(503, f"not applied: {reason}; try again in a few seconds",
                               {"runtime": "down"})
            self._refused(kind, client, request, exc)
            raise exc
        previous = self._setpoint()
        epoch = supervisor.stop_epoch()           # a stop from now on beats this command
        event = Event(kind=kind, accepted=True, client=client, message=f"{kind} requested",
                      request=request, previous=previous.model_dump())
        try:
            row = self.history.record(event)           # durable before anything changes
        except StorageError as exc:
            raise CommandError(503, f"not applied: the history cannot be written ({exc}); "
                                    "nothing was changed", {"history": "unwritable"}) from None
        try:
            command = make(supervisor.next_id())
            if hasattr(command, "stop_epoch"):
                command = dataclasses.replace(command, stop_epoch=epoch)
            ack = supervisor.submit(command)
        except RuntimeUnavailable as exc:
            error = CommandError(503, f"not applied: {exc}", {"runtime": "down"})
            self._refused_after_record(row, kind, client, request, error)
            raise error from None
        new = self._runtime_setpoint(ack.new, self.station().value) or previous
        before = self._runtime_setpoint(ack.previous, previous.station) or previous
        if not ack.accepted:
            error = CommandError(ack.status_code, ack.message, {})
            self._refused_after_record(row, kind, client, request, error)
            raise error
        b, a = before.model_dump(), new.model_dump()
        changed = [k for k in b if b[k] != a[k]]
        self.history.mark_applied(row, ack.seq, ack.t, message=ack.message, new=a,
                                  changed=changed)
        self._notify(Event(kind=kind, accepted=True, client=client, message=ack.message,
                           request=request, changed=changed, previous=b, new=a))
        return CommandResult(accepted=True, kind=kind, message=ack.message, changed=changed,
                             previous=before, new=new, t=ack.t, seq=ack.seq)

    def command(self, motion: str | None = None, period: float | None = None, *,
                client: str) -> CommandResult:
        """Switch motion and/or period. A motion without a period plays at its nominal period;
        a period alone applies to the current motion. While held, nothing moves: the command
        changes what Resume will play. Cancels a running program."""
        request = {"motion": motion, "period": period}
        with self._command_lock:
            try:
                if motion is None and period is None:
                    raise CommandError(422, "a command needs `motion`, `period` or both", {})
                if period is not None:
                    period = self.validator.period(period)
                snapshot = self._snapshot()
                current = self._setpoint().motion
                if snapshot is not None and snapshot.held:
                    current = snapshot.resume_motion or current
                info = self.validator.lookup(motion if motion is not None else current)
                if motion is None and info.kind != "periodic":
                    raise CommandError(
                        422, f"current motion {info.name!r} is a posture; a period needs a "
                             f"periodic motion", {"key": "period", "motion": info.name})
                self._check_owner(info)
                target = self.validator.resolve_period(info, period)
            except CommandError as exc:
                self._refused("command", client, request, exc)
                raise
            return self._execute("command", client, request,
                                 lambda i: SwitchMotion(id=i, motion=info.id, period=target),
                                 StationEvent.PLAY)

    def set_mode(self, gamma: float, *, client: str) -> CommandResult:
        """Set the phase gain online: 0 = AS (trajectory tracking), > 0 = AOS (limit cycle)."""
        request = {"gamma": gamma}
        with self._command_lock:
            try:
                value = self.validator.gamma(gamma)
            except CommandError as exc:
                self._refused("mode", client, request, exc)
                raise
            return self._execute("mode", client, request, lambda i: SetGamma(id=i, gamma=value),
                                 StationEvent.TUNE)

    def hold(self, *, client: str) -> CommandResult:
        """Stop: hold the current posture; pauses a running program (Resume continues it).

        Applied first, whatever else fails: no command lock, no history write before it, no
        pipe or queue (the shared-memory stop channel, `RuntimeSupervisor.stop_now`), so the
        loop holds at its next tick. Recorded afterwards when the history can take it; when it
        cannot, the answer says `recorded: false`, health counts it, and the log says so once
        per outage. Refused (503) only when the runtime is down: then nothing moves, and its
        restart comes up still."""
        supervisor = self._supervisor
        previous = self._setpoint()
        try:
            if supervisor is None:
                raise RuntimeUnavailable("the runtime has not started")
            seq = supervisor.stop_now()
        except RuntimeUnavailable as exc:
            error = CommandError(503, f"the loop could not take the stop: {exc}; nothing moves "
                                      "while the runtime is down, and its restart comes up "
                                      "still", {"runtime": "down"})
            self._refused("hold", client, {}, error)
            raise error from None
        snapshot = self._snapshot()
        new = self._setpoint()
        t = snapshot.frame.t - (snapshot.frame.seq - seq) * self.dt if snapshot else 0.0
        was = previous.station
        message = ("stopped: holding the posture" if was in ("moving", "settling")
                   else f"already {was}: holding the posture")
        if was == "moving" and self.program_status().state == "paused":
            message += "; program paused"
        b, a = previous.model_dump(), new.model_dump()
        changed = [k for k in b if b[k] != a[k]]
        event = Event(kind="hold", accepted=True, client=client, message=message, request={},
                      changed=changed, previous=b, new=a)
        recorded = self._record_stop(event, seq, t)
        self._notify(event)
        return CommandResult(accepted=True, kind="hold", message=message, changed=changed,
                             previous=previous, new=new, t=t, seq=seq, recorded=recorded)

    def _record_stop(self, event: Event, seq: int, t: float) -> bool:
        """Record an applied stop; False (counted, logged once per outage) when the history
        cannot take it."""
        try:
            if self.history is None:
                raise StorageError("the history is not open yet")
            row = self.history.record(event)
        except StorageError as exc:
            self.stops_unrecorded += 1
            if not self._stop_record_failing:
                log.error("history: a stop was applied but not recorded (%s); later ones are "
                          "counted in /api/health until the history can be written", exc)
            self._stop_record_failing = True
            return False
        self._stop_record_failing = False
        self.history.mark_applied(row, seq, t)
        return True

    def resume(self, *, client: str) -> CommandResult:
        """Return from a stop to the motion and period held from, and continue a paused
        program (also after a restart: what the crash interrupted); 409 when nothing is to
        resume."""
        with self._command_lock:
            snapshot = self._snapshot()
            self._check_station(StationEvent.RESUME, "resume", client, {})
            if snapshot is not None and snapshot.station == StationState.STOPPED \
                    and snapshot.limits_pending:
                return self._execute("resume", client, {}, lambda i: Resume(id=i),
                                     StationEvent.RESUME)
            if snapshot is None or not snapshot.held:
                exc = CommandError(409, "not holding: nothing to resume", {"held": False})
                self._refused("resume", client, {}, exc)
                raise exc
            if snapshot.resume_motion is None:
                exc = CommandError(409, "nothing to resume: no motion was playing before the "
                                        "hold; send a command", {"held": True})
                self._refused("resume", client, {}, exc)
                raise exc
            return self._execute("resume", client, {}, lambda i: Resume(id=i),
                                 StationEvent.RESUME)

    # ---------------------------------------------------------------- motions and bounds
    def add_motion(self, motion: Any, *, description: str, client: str,
                   owner: int | None = None) -> MotionInfo:
        """Add a periodic `cpg.FourierMotion` (an exercise designed while the service runs) to
        the motions every client can play; 409 when the name is taken, 422 when it does not fit
        the bounds in force (naming the joint, the time and the value)."""
        request = {"name": getattr(motion, "name", None)}
        with self._command_lock:
            try:
                if motion.name in self.motions:
                    raise CommandError(409, f"a motion named {motion.name!r} exists already; "
                                            "choose another name", {"key": "name"})
                if motion.n != self.limits.n:
                    raise CommandError(422, f"motion {motion.name!r} has {motion.n} joints; the "
                                            f"robot has {self.limits.n}", {"key": "motion"})
                info = LibraryMotion(id=len(self._names), name=motion.name, kind="periodic",
                                     nominal_period=float(motion.period),
                                     t_min=float(motion.t_min(self.limits)),
                                     description=description, motion=motion, owner=owner)
                self.validator.resolve_period(info, None)
            except CommandError as exc:
                self._refused("add_motion", client, request, exc)
                raise
            data = MotionData.of(motion)
            self._execute("add_motion", client, request,
                          lambda i: AddMotion(id=i, motion_id=info.id, motion=data),
                          StationEvent.TUNE)
            self.motions[info.name] = info
            self._names.append(info.name)
            self._added.append(data)
            if self._supervisor is not None:
                self._supervisor.motion_names = tuple(self._names)
                self._supervisor.added_motions = tuple(self._added)
            return MotionInfo(name=info.name, kind="periodic", nominal_period=info.nominal_period,
                              t_min=info.t_min, description=description)

    def set_limits(self, lower: Any, upper: Any, max_velocity: Any, *,
                   client: str) -> CommandResult:
        """Make (lower, upper, max_velocity), per joint in rad and rad/s and inside the robot's,
        the bounds of the oscillator and of every check (T_min, feasibility): a patient's range
        of motion. The arm holds a posture inside the new bounds first (see
        `server.runtime.commands.SetLimits`); `robot_limits` undoes it via `reset_limits`."""
        request = {"lower": lower, "upper": upper, "max_velocity": max_velocity}
        with self._command_lock:
            try:
                limits = self._check_limits(lower, upper, max_velocity)
            except CommandError as exc:
                self._refused("limits", client, request, exc)
                raise
            limits_id = max(self._limits_by_id) + 1
            result = self._execute("limits", client, request, lambda i: SetLimits(
                id=i, limits_id=limits_id, lower=tuple(limits.lower.tolist()),
                upper=tuple(limits.upper.tolist()),
                max_velocity=tuple(limits.max_velocity.tolist())), StationEvent.LIMITS)
            self._limits_by_id[limits_id] = limits
            self._use_limits(limits, limits_id)
            return result

    def reset_limits(self, *, client: str) -> CommandResult:
        """Back to the robot's own bounds."""
        lim = self.robot_limits
        return self.set_limits(lim.lower.tolist(), lim.upper.tolist(), lim.max_velocity.tolist(),
                               client=client)

    def _check_owner(self, info: LibraryMotion) -> None:
        """A patient's exercise plays only while that patient is on the station (their session
        runs), so their limits and T_min bind it."""
        if info.owner is not None and info.owner != self.patient:
            raise CommandError(409, f"exercise {info.name!r} was designed for patient "
                                    f"{info.owner}; it plays only in their session, inside their "
                                    "limits: start a session for them first",
                               {"key": "motion", "owner": info.owner})

    def _check_limits(self, lower: Any, upper: Any, max_velocity: Any) -> Any:
        import cpg

        robot = self.robot_limits
        n = robot.n
        arrays = {}
        for key, value in (("lower", lower), ("upper", upper), ("max_velocity", max_velocity)):
            try:
                array = np.asarray(value, dtype=np.float64)
            except (TypeError, ValueError):
                raise CommandError(422, f"limits.{key} must be a list of {n} numbers",
                                   {"key": f"limits.{key}"}) from None
            if array.shape != (n,) or not np.isfinite(array).all():
                raise CommandError(422, f"limits.{key} must be a list of {n} finite numbers, "
                                        f"got shape {array.shape}", {"key": f"limits.{key}"})
            arrays[key] = array
        names = list(self.robot.joint_names)
        for j in range(n):
            lo, hi, v = arrays["lower"][j], arrays["upper"][j], arrays["max_velocity"][j]
            joint = names[j] if j < len(names) else f"joint {j + 1}"
            if lo < robot.lower[j] or hi > robot.upper[j]:
                raise CommandError(422, f"limits of {joint} ({lo:g}, {hi:g}) rad are outside the "
                                        f"robot's ({robot.lower[j]:g}, {robot.upper[j]:g}) rad",
                                   {"key": "limits", "joint": joint})
            if not lo < hi:
                raise CommandError(422, f"limits of {joint}: lower {lo:g} must be below upper "
                                        f"{hi:g} rad", {"key": "limits.lower", "joint": joint})
            if not MIN_SPEED_LIMIT <= v <= robot.max_velocity[j]:
                raise CommandError(422, f"max_velocity of {joint} must be in "
                                        f"[{MIN_SPEED_LIMIT:g}, {robot.max_velocity[j]:g}] rad/s "
                                        f"(the robot's at most), got {v:g}",
                                   {"key": "limits.max_velocity", "joint": joint})
            if hi - lo < MIN_RANGE:
                raise CommandError(422, f"limits of {joint} ({lo:g}, {hi:g}) rad: the range must "
                                        f"be at least {MIN_RANGE:g} rad wide",
                                   {"key": "limits", "joint": joint})
        return cpg.JointLimits(arrays["lower"], arrays["upper"], arrays["max_velocity"])

    def _use_limits(self, limits: Any, limits_id: int) -> None:
        """Checks from now on use `limits`: T_min and feasibility are the patient's."""
        # the motions' T_min first, swapped in whole, then the id: a reader that sees the new
        # limits_id never sees an old T_min
        motions = {name: dataclasses.replace(info, t_min=float(info.motion.t_min(limits))
                                             if info.kind == "periodic" else 0.0)
                   for name, info in self.motions.items()}
        self.motions = self.validator.motions = motions
        self.limits = limits
        self.validator.limits = limits
        self.limits_id = limits_id
        if self._supervisor is not None:
            self._supervisor.limits = (limits_id, tuple(limits.lower.tolist()),
                                       tuple(limits.upper.tolist()),
                                       tuple(limits.max_velocity.tolist()))

    # ---------------------------------------------------------------- programs
    def start_program(self, entries: list[dict[str, Any]], *, client: str) -> dict[str, Any]:
        """Run a timeline from now: entries [{"t": s from now, "motion": name?, "period": s?}],
        t non-decreasing, every entry validated before anything runs. Replaces a running
        program; ends a hold when the first entry is applied."""
        request = {"entries": entries}
        with self._command_lock:
            snapshot = self._snapshot()
            current = self._setpoint().motion
            if snapshot is not None and snapshot.held:
                current = snapshot.resume_motion or current
            try:
                resolved = self.validator.program(entries, current)
                for entry in resolved:
                    self._check_owner(entry.motion)
            except CommandError as exc:
                self._refused("program", client, request, exc)
                raise
            commands = tuple(ProgramEntry(t=e.t, motion=e.motion.id, period=e.period)
                             for e in resolved)
            return self._start(commands, [self._entry_record(e) for e in resolved],
                               kind="program", request=request, client=client)

    def start_sets(self, sets: list[ExerciseSet], *, rest_s: float = 0.0,
                   client: str) -> dict[str, Any]:
        """Run a program of sets from now: each set plays its exercise at its period for its
        repetitions (cycles of the phase, counted while the program runs, so a Stop does not
        eat into them) or minutes, with a rest of `rest_s` s (the arm holds the posture it
        reached) between sets, and a rest after the last. Every set is checked (the exercise
        exists and is periodic, the period is above T_min under the bounds in force) before
        anything runs; replaces a running program; ends a hold at the first set."""
        request = {"sets": [s.model_dump(exclude_none=True) for s in sets], "rest_s": rest_s}
        with self._command_lock:
            try:
                if not sets:
                    raise CommandError(422, "sets: a program needs at least one set", {"key": "sets"})
                if len(sets) > MAX_SETS:
                    raise CommandError(422, f"sets: at most {MAX_SETS} sets, got {len(sets)}",
                                       {"key": "sets"})
                if not (math.isfinite(rest_s) and 0.0 <= rest_s <= MAX_REST_S):
                    raise CommandError(422, f"rest_s must be in [0, {MAX_REST_S:g}] s, got "
                                            f"{rest_s!r}", {"key": "rest_s"})
                commands: list[ProgramEntry] = []
                records: list[ProgramEntryResolved] = []
                planned = 0.0            # program time each entry starts at, if all runs to plan
                trigger: dict[str, float] = {}
                for k, one in enumerate(sets):
                    where = f"sets[{k}]"
                    try:
                        info = self.validator.lookup(one.exercise)
                        self._check_owner(info)
                        if info.kind != "periodic":
                            raise CommandError(422, f"{info.name!r} is a posture; a set needs "
                                                    "an exercise that repeats", {"key": "exercise"})
                        period = self.validator.resolve_period(info, one.period)
                    except CommandError as exc:
                        exc.detail.setdefault("index", k)
                        exc.message = f"{where}: {exc.message}"
                        exc.args = (exc.message,)
                        raise
                    if k and rest_s > 0:
                        self._add_entry(commands, records, None, None, planned, trigger)
                        trigger = {"after_s": rest_s}
                        planned += rest_s
                    self._add_entry(commands, records, info, period, planned, trigger)
                    if one.repetitions is not None:
                        trigger = {"after_cycles": float(one.repetitions)}
                        planned += one.repetitions * period
                    else:
                        trigger = {"after_s": 60.0 * float(one.minutes)}
                        planned += 60.0 * float(one.minutes)
                if planned > MAX_PROGRAM_SECONDS:
                    raise CommandError(422, f"the sets last {planned / 3600:.1f} h; at most "
                                            f"{MAX_PROGRAM_SECONDS / 3600:g} h", {"key": "sets"})
                self._add_entry(commands, records, None, None, planned, trigger)
            except CommandError as exc:
                self._refused("program", client, request, exc)
                raise
            return self._start(tuple(commands), records, kind="program", request=request,
                               client=client)

    @staticmethod
    def _add_entry(commands: list[ProgramEntry], records: list[ProgramEntryResolved],
                   info: LibraryMotion | None, period: float | None, planned: float,
                   trigger: dict[str, float]) -> None:
        """One set (`info`'s motion) or, with info None, a rest: the runtime's entry (motion
        HOLD_ID for a rest) and its record."""
        commands.append(ProgramEntry(t=planned, motion=HOLD_ID if info is None else info.id,
                                     period=period, **trigger))
        records.append(ProgramEntryResolved(t=planned, motion=REST_MOTION if info is None
                                            else info.name, period=period, **trigger))

    def _start(self, commands: tuple[ProgramEntry, ...], records: list[ProgramEntryResolved], *,
               kind: str, request: dict[str, Any], client: str) -> dict[str, Any]:
        """Send a validated program (command lock held) and remember its entries."""
        result = self._execute(kind, client, request,
                               lambda i: StartProgram(id=i, entries=commands),
                               StationEvent.PROGRAM)
        self._program_entries = records
        self._program_commands = commands
        self._program_client = client
        return {"accepted": True, "message": result.message,
                "program": self.program_status().model_dump()}

    def cancel_program(self, *, client: str) -> dict[str, Any]:
        """Cancel the running or paused program (409 when none); the current motion keeps
        playing."""
        with self._command_lock:
            snapshot = self._snapshot()
            if snapshot is None or snapshot.program_state not in ("running", "paused"):
                exc = CommandError(409, "no program is running", {})
                self._refused("program_cancel", client, {}, exc)
                raise exc
            result = self._execute("program_cancel", client, {"reason": "cancelled by client"},
                                   lambda i: CancelProgram(id=i, reason="cancelled by client"),
                                   StationEvent.CANCEL)
            return {"accepted": True, "message": result.message,
                    "program": self.program_status().model_dump()}

    @staticmethod
    def _entry_record(entry: ResolvedEntry) -> ProgramEntryResolved:
        return ProgramEntryResolved(t=entry.t, motion=entry.motion.name, period=entry.period)

    def program_status(self) -> ProgramStatus:
        """The current (or last) program: state, entries, next index, program time elapsed."""
        snapshot = self._snapshot()
        if snapshot is None or snapshot.program_state == "none" or not self._program_entries:
            return ProgramStatus(state="none", entries=[], next_index=0, elapsed=0.0,
                                 client=None, next_t=None)
        entries = self._program_entries
        index = snapshot.program_index
        return ProgramStatus(state=snapshot.program_state, entries=entries, next_index=index,
                             elapsed=snapshot.program_elapsed, client=self._program_client,
                             next_t=entries[index].t if index < len(entries) else None)

    def _program_summary(self) -> ProgramSummary:
        status = self.program_status()
        return ProgramSummary(state=status.state, next_index=status.next_index,
                              elapsed=status.elapsed, next_t=status.next_t,
                              length=len(status.entries))

    # ================================================================ recovery
    def recovery_point(self, session_id: int) -> recovery.RecoveryPoint | None:
        """What a restart needs to continue session `session_id` (None before the first frame
        or when no patient is on the station)."""
        snapshot = self._snapshot()
        if snapshot is None or self.patient is None or not self.supervisor.alive:
            return None
        frame = snapshot.frame
        names = list(self._names)
        program = None
        if snapshot.program_state in ("running", "paused") and self._program_commands:
            program = recovery.SavedProgram(
                entries=[recovery.SavedEntry(t=e.t, motion=REST_MOTION if e.motion == HOLD_ID
                                             else names[e.motion], period=e.period,
                                             after_cycles=e.after_cycles, after_s=e.after_s)
                         for e in self._program_commands],
                next_index=snapshot.program_index, elapsed=snapshot.program_elapsed,
                mark_elapsed=snapshot.program_mark, cycles=snapshot.program_cycles,
                client=self._program_client)
        resume = self._recovery(snapshot).resume
        lim = self.limits
        return recovery.RecoveryPoint(
            session=session_id, patient=self.patient, wall=time.time(), seq=frame.seq,
            t=frame.t, phase=frame.phase, q=frame.q.tolist(), gamma=snapshot.gamma,
            limits={"lower": lim.lower.tolist(), "upper": lim.upper.tolist(),
                    "max_velocity": lim.max_velocity.tolist()},
            motions=[recovery.SavedMotion(name=d.name, offset=list(d.offset),
                                          cos=[list(r) for r in d.cos],
                                          sin=[list(r) for r in d.sin], period=d.period,
                                          description=self.motions[d.name].description,
                                          owner=self.motions[d.name].owner)
                     for d in self._added],
            resume_motion=None if resume is None else (
                REST_MOTION if resume.motion == HOLD_ID else names[resume.motion]),
            resume_period=None if resume is None else resume.period, program=program)

    def _restore(self, point: recovery.RecoveryPoint) -> None:
        """Before the first runtime starts: continue `point`'s session (see
        `server.therapy.recovery`): its motions, the patient's limits, and a runtime that starts
        still at its posture with the program paused, seq and CPG time carrying on."""
        for saved in point.motions:
            data = MotionData(name=saved.name, offset=tuple(saved.offset),
                              cos=tuple(map(tuple, saved.cos)), sin=tuple(map(tuple, saved.sin)),
                              period=saved.period)
            if saved.name in self.motions:
                continue
            motion = data.build()
            self.motions[saved.name] = LibraryMotion(
                id=len(self._names), name=saved.name, kind="periodic",
                nominal_period=float(motion.period), t_min=0.0, description=saved.description,
                motion=motion, owner=saved.owner)
            self._names.append(saved.name)
            self._added.append(data)
        limits = self._check_limits(point.limits["lower"], point.limits["upper"],
                                    point.limits["max_velocity"])
        self._limits_by_id[1] = limits
        self._use_limits(limits, 1)
        self.patient = point.patient

        def motion_id(name: str) -> int:
            return HOLD_ID if name == REST_MOTION else self.motions[name].id

        resume = None
        if point.resume_motion is not None:
            resume = RuntimeSetpoint(motion_id(point.resume_motion), point.resume_period,
                                     point.gamma)
        program = None
        if point.program is not None:
            p = point.program
            self._program_commands = tuple(
                ProgramEntry(t=e.t, motion=motion_id(e.motion), period=e.period,
                             after_cycles=e.after_cycles, after_s=e.after_s) for e in p.entries)
            self._program_entries = [ProgramEntryResolved(**e.model_dump()) for e in p.entries]
            self._program_client = p.client
            program = ProgramProgress(entries=self._program_commands, next_index=p.next_index,
                                      elapsed=p.elapsed, mark_elapsed=p.mark_elapsed,
                                      cycles=p.cycles)
        # time went on while the service was down: so do seq and CPG time, never back
        down_s = max(0.0, time.time() - point.wall)
        self._initial = InitialState(
            position=tuple(point.q), velocity=None,
            setpoint=RuntimeSetpoint(HOLD_ID, None, point.gamma, held=True), resume=resume,
            recovered=True, program=program,
            seq=point.seq + 1 + int(down_s * self.settings.loop_rate),
            t=point.t + down_s, phase=point.phase)
        supervisor = self._supervisor
        supervisor.motion_names = tuple(self._names)
        supervisor.added_motions = tuple(self._added)
        self.recovered = point
        log.warning("continuing session %d of patient %d that a crash interrupted: the arm is "
                    "still; Resume continues it", point.session, point.patient)

    # ================================================================ from the runtime
    def _follow_runtime_limits(self) -> None:
        """After a fault the runtime drops bounds it was settling into: check with its own."""
        snapshot = self._snapshot()
        if snapshot is not None and snapshot.limits_id != self.limits_id \
                and not snapshot.limits_pending and snapshot.limits_id in self._limits_by_id:
            log.warning("limits %d were dropped by a fault; limits %d stay in force",
                        self.limits_id, snapshot.limits_id)
            self._use_limits(self._limits_by_id[snapshot.limits_id], snapshot.limits_id)

    def _on_runtime_event(self, event: RuntimeEvent) -> None:
        """Supervisor's reader thread: record what the runtime did by itself."""
        if event.kind == "fault":
            self._follow_runtime_limits()
            self._last_fault_mono = time.monotonic()
            self._last_fault = {"message": event.message, "t": event.t, "wall": time.time(),
                                "count": int(event.request.get("count", 0))}
            log.error("loop fault: %s", event.message)
        # the station each runtime event comes from (docs/safety.md: settled, a program's step
        # or end); a fault may come from any
        was = {"limits": "settling", "program_step": "moving",
               "program_end": "moving"}.get(event.kind)
        previous = self._runtime_setpoint(event.previous, was)
        # the station the event led to (its frame is published before the event is sent)
        new = self._runtime_setpoint(event.new, self.station().value)
        b = previous.model_dump() if previous else {}
        a = new.model_dump() if new else {}
        client = "program" if event.kind.startswith("program") else "runtime"
        if client == "program" and self._program_client:
            client = f"program:{self._program_client}"
        self._record_quietly(Event(kind=event.kind, accepted=event.accepted, client=client,
                                   status_code=200 if event.accepted else 500,
                                   message=event.message, request=dict(event.request),
                                   changed=[k for k in b if b.get(k) != a.get(k)],
                                   previous=b, new=a))

    def _on_death(self, exitcode: int | None) -> InitialState | None:
        """Watchdog thread: the runtime died. Record it and restart it holding the last
        published posture (never resuming by itself)."""
        snapshot = self._snapshot()
        self._last_fault_mono = time.monotonic()
        self._last_fault = {"message": f"the runtime process died (exit code {exitcode})",
                            "t": snapshot.frame.t if snapshot else 0.0, "wall": time.time(),
                            "count": 0}
        message = (f"the runtime process died (exit code {exitcode}); starting a new one that "
                   "holds the last posture" if exitcode != 0 else
                   "the runtime process was stopped from outside (SIGTERM); not restarted")
        self._record_quietly(Event(kind="runtime_died", accepted=False, client="server",
                                   status_code=503, message=message,
                                   previous=self._setpoint().model_dump()))
        if self._stopped or exitcode == 0:
            # a clean exit nobody here asked for is a SIGTERM to the runtime (e.g. a service
            # manager stopping the whole group): the service is going down, do not restart
            return None
        if snapshot is None:
            initial = self._initial.setpoint
            return dataclasses.replace(self._initial, setpoint=RuntimeSetpoint(
                HOLD_ID, None, initial.gamma, held=True))
        initial = self._recovery(snapshot)
        if initial.program is None:
            self._program_entries = []
        return initial

    def _recovery(self, snapshot: Snapshot) -> InitialState:
        """Where a new runtime starts after `snapshot`, the last frame of the one that died:
        `still` at that posture, with what Resume continues (the motion, the program paused
        with its progress), and seq and CPG time carrying on."""
        frame = snapshot.frame
        gamma = snapshot.gamma
        rest = RuntimeSetpoint(HOLD_ID, None, gamma)
        if snapshot.held:
            name, period = snapshot.resume_motion, snapshot.resume_period
        else:
            name, period = frame.motion, frame.period
        if name == HOLD_MOTION:                       # a program's rest
            resume = rest
        else:
            resume = (RuntimeSetpoint(self.motions[name].id, period, gamma)
                      if name in self.motions else None)
        program = None
        if snapshot.program_state in ("running", "paused") and self._program_commands:
            program = ProgramProgress(entries=self._program_commands,
                                      next_index=snapshot.program_index,
                                      elapsed=snapshot.program_elapsed,
                                      mark_elapsed=snapshot.program_mark,
                                      cycles=snapshot.program_cycles)
        if snapshot.station == StationState.STILL and not snapshot.recovered:
            resume = None                             # it was still: nothing to continue
        return InitialState(position=tuple(frame.q.tolist()), velocity=tuple(frame.dq.tolist()),
                            setpoint=RuntimeSetpoint(HOLD_ID, None, gamma, held=True),
                            resume=resume, recovered=True, program=program,
                            seq=frame.seq + 1, t=frame.t + self.dt, phase=frame.phase + self.dt)
