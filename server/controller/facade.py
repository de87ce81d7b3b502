"""The `Controller`: the one command path's public face, composed of the rooms beside it.

It builds the rooms (the motion catalogue, the listener bus, the read model, the recorder, the
command executor, the recovery) and wires them to the runtime's supervisor, keeps the service's
lifecycle (`launch`, `start`, `stop`), validates each request once and hands it to the executor.
Every method REST, the websocket, the console and the therapy service call is here.
"""

from __future__ import annotations

import logging
from collections.abc import Sequence
from typing import TYPE_CHECKING

from server.config import Settings
from server.controller.bus import EventBus, Listener
from server.controller.catalogue import MotionCatalogue
from server.controller.executor import CommandExecutor
from server.controller.handlers import CommandHandlers
from server.controller.readmodel import ReadModel, initial_frame
from server.controller.recorder import Recorder, RequestBody
from server.controller.restart import Recovery
from server.frame import Frame
from server.records import (CommandResult, ExerciseSet, JSONObject, LoopTiming, MotionInfo,
                            ProgramStatus, State)
from server.runtime.commands import InitialState
from server.runtime.commands import Setpoint as RuntimeSetpoint
from server.runtime.reader import HOLD_MOTION, FrameReader, SharedRecording
from server.runtime.shared import HOLD_ID
from server.runtime.supervisor import RuntimeSupervisor
from server.station import State as StationState
from server.storage import Event, History, StorageError
from server.storage.events import HistoryPage
from server.therapy import recovery
from server.validation import CommandError, LibraryMotion, Validator

if TYPE_CHECKING:
    import numpy.typing as npt

    from cpg import FourierMotion, JointLimits

__all__ = ["Controller"]

log = logging.getLogger(__name__)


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
        self.dt = settings.dt
        self._catalogue = catalogue = MotionCatalogue(
            self.robot, self.library, max_period=settings.max_period,
            max_gamma=settings.max_gamma)
        if not catalogue.motions:
            raise ValueError(f"motion library {settings.library or settings.robot!r} is empty")
        validator = catalogue.validator
        gamma = validator.gamma(settings.gamma if settings.gamma is not None
                                else self.robot.gains.gamma)
        # still at power-up: the arm holds the rest posture until an operator plays something
        # (`--start-moving MOTION` plays one at once, for demos)
        start_setpoint = RuntimeSetpoint(HOLD_ID, None, gamma, held=True)
        start_name, start_period = HOLD_MOTION, None
        if settings.start_moving is not None:
            info = validator.lookup(settings.start_moving)
            start_name, start_period = info.name, validator.resolve_period(info, settings.period)
            start_setpoint = RuntimeSetpoint(info.id, start_period, gamma)
        self._read = ReadModel(
            settings, self.robot, catalogue,
            InitialState(position=None, velocity=None, setpoint=start_setpoint),
            initial_frame(self.robot, start_name, start_period, start_setpoint.held))
        self._bus = EventBus()
        # the history is opened by `launch()` while the runtime process boots (schema
        # upgrades take seconds)
        self._recorder = Recorder(self._bus, self._read, history)
        self._executor = CommandExecutor(self._read, self._recorder, self.dt)
        self._recovery = Recovery(settings, catalogue, self._read, self._recorder)
        self._handlers = CommandHandlers(catalogue, self._read, self._executor)
        self.recording: SharedRecording | None = None
        #: the patient on the station (their session runs): their exercises play only then
        self.patient: int | None = None
        #: the therapy data folder (recordings, reports, recovery points)
        self.data_dir = recovery.data_folder_for(settings)
        #: the session a crash interrupted, continued at this start (None: none)
        self.recovered: recovery.RecoveryPoint | None = None
        self._started = False

    # ================================================================ the rooms' state
    @property
    def history(self) -> History | None:
        """The session record (None until `launch()` opened it)."""
        return self._recorder.history

    @property
    def supervisor(self) -> RuntimeSupervisor | None:
        """The runtime's supervisor (after `start()`): pid, deaths, `kill()` for drills."""
        return self._read.supervisor

    @property
    def motions(self) -> dict[str, LibraryMotion]:
        """Every motion a client can play, by name, in id order (T_min under the bounds in
        force)."""
        return self._catalogue.motions

    @property
    def validator(self) -> Validator:
        return self._catalogue.validator

    @property
    def limits(self) -> JointLimits:
        """The bounds in force (a patient's, or the robot's)."""
        return self._catalogue.limits

    @property
    def robot_limits(self) -> JointLimits:
        """The robot's own bounds."""
        return self._catalogue.robot_limits

    @property
    def limits_id(self) -> int:
        """The id of the bounds in force: 0 the robot's, then +1 per change."""
        return self._catalogue.limits_id

    @property
    def stops_unrecorded(self) -> int:
        """Stops applied that the history could not take (health counts them)."""
        return self._read.stops.unrecorded

    # ================================================================ lifecycle
    def launch(self) -> None:
        """Spawn the runtime process, open the history meanwhile, and return: the runtime
        imports and warms up (a few seconds) while the caller starts the rest (the console, the
        web server). Raises what opening the history raises (the runtime is stopped then).
        Idempotent."""
        if self._read.supervisor is not None:
            return
        names = self._catalogue.names
        supervisor = RuntimeSupervisor(self.settings, names, self.limits.n,
                                       on_event=self._recovery.on_runtime_event,
                                       on_death=self._recovery.on_death)
        self._read.attach(supervisor, FrameReader(supervisor.shared, names))
        self.recording = SharedRecording(supervisor.shared, list(self.robot.joint_names),
                                         names, self.settings.record_rate)
        point = recovery.load(self.data_dir)
        if point is not None:
            try:
                self._restore(point)
            except (CommandError, ValueError, KeyError) as exc:
                log.error("session %d could not be recovered (%s); starting still without it",
                          point.session, getattr(exc, "message", exc))
                self.recovered = None
        supervisor.launch(self._read.initial)
        if self._recorder.history is None:
            try:
                self._recorder.history = History.from_settings(self.settings)
            except Exception:
                supervisor.stop()
                self._read.supervisor = None
                raise

    def _restore(self, point: recovery.RecoveryPoint) -> None:
        """Before the first runtime starts: continue `point`'s session (see
        `server.therapy.recovery`): its motions, the patient's limits, and a runtime that starts
        still at its posture with the program paused, seq and CPG time carrying on."""
        self._recovery.restore_bounds(point)
        self.patient = point.patient
        self._recovery.restore_start(point)
        self.recovered = point

    def start(self) -> None:
        """Start the event thread and the runtime process (launched now, with the history
        opened, unless `launch()` was called); returns once the runtime publishes frames."""
        if self._started:
            return
        self._started = True
        self._bus.start()
        try:
            self.launch()
            self._read.supervisor.wait_ready()
        except Exception:
            if self._read.supervisor is not None:
                self._read.supervisor.stop()      # its shared memory is gone: no reads after
                self._read.supervisor = None
            raise
        # the timing window starts here: the runtime's first ticks overlap the service's own
        # start-up (imports, the console) and are not what clients get
        self._read.serving_mark = self._read.reader.timing_index()
        self._recorder.quietly(Event(
            kind="start", accepted=True, client="server",
            message=f"service started: robot {self.robot.name}, {self.settings.loop_rate:g} Hz, "
                    f"runtime process {self.supervisor.pid}",
            new=self._read.setpoint().model_dump()))

    def stop(self) -> None:
        """Stop the runtime, record the stop, stop the event thread, close the history."""
        if self._read.stopped:
            return
        self._read.stopped = True
        supervisor = self._read.supervisor
        if supervisor is not None:
            previous = self._read.setpoint().model_dump()
            supervisor.stop()
            self._recorder.quietly(Event(kind="stop", accepted=True, client="server",
                                         message="service stopped", previous=previous))
        self._bus.stop(2.0)
        if self.history is not None:
            self.history.close()

    def set_console_status(self, requested: bool, running: bool, reason: str | None,
                           url: str | None = None) -> None:
        """What /api/health reports about the console."""
        self._read.console = {"requested": bool(requested), "running": bool(running),
                              "reason": reason, "url": url}

    # ================================================================ listeners and notes
    def add_listener(self, listener: Listener) -> None:
        """Call `listener(event)` (from the event thread) for every accepted command and every
        refusal, from any client. `event` has kind, accepted, status_code, client, message,
        request, changed, previous, new, ts."""
        self._bus.add(listener)

    def remove_listener(self, listener: Listener) -> None:
        self._bus.remove(listener)

    def note(self, kind: str, *, client: str, message: str,
             request: RequestBody | None = None, tell_listeners: bool = True) -> None:
        """Record something a client did that does not move the arm (a session started,
        control taken in the console, ...) and tell the listeners unless told not to; a
        history failure is logged, not raised."""
        self._recorder.note(kind, client=client, message=message, request=request,
                            tell_listeners=tell_listeners)

    def refuse(self, kind: str, *, client: str, status_code: int, message: str,
               request: RequestBody | None = None) -> None:
        """Record a refusal that happened before the command path (bad auth, a malformed or
        oversize body, a foreign Host or Origin). These are counted and sampled, not stored one
        row each (`History.record_refusal`), so a flood cannot fill the disk; listeners hear
        every one."""
        self._recorder.refuse(kind, client=client, status_code=status_code, message=message,
                              request=request)

    # ================================================================ reading
    def latest(self) -> Frame:
        """The newest loop frame (never blocks); its `status` says dead/stale when so."""
        return self._read.latest()

    def latest_seq(self) -> int:
        """Sequence number of the newest frame (a cheap read: decides whether to re-send)."""
        return self._read.latest_seq()

    def source_alive(self) -> bool:
        """False while the runtime process is dead (streams close with a dead-source code)."""
        return self._read.source_alive()

    def station(self) -> StationState:
        """The station's state (`server.station`): what the runtime published, or `fault`
        while it is down."""
        return self._read.station()

    def motion_list(self) -> list[MotionInfo]:
        return self._catalogue.motion_list()

    def robot_info(self) -> JSONObject:
        """GET /api/robot (`server.routes.schemas.Robot`)."""
        return self._read.robot_info()

    def loop_timing(self) -> LoopTiming:
        return self._read.loop_timing()

    def state(self) -> State:
        """Everything GET /api/state returns."""
        return self._read.state()

    def health(self) -> JSONObject:
        """{"status": "ok" | "degraded", "reasons": [...], and each part's state}."""
        return self._read.health(self.history)

    def history_page(self, *, limit: int = 50, offset: int = 0, kind: str | None = None,
                     accepted: bool | None = None, all_stations: bool = False) -> HistoryPage:
        """A page of the history, newest first (`History.page`); 503 when it cannot be read."""
        try:
            return self.history.page(limit=limit, offset=offset, kind=kind, accepted=accepted,
                                     all_stations=all_stations)
        except StorageError as exc:        # e.g. PostgreSQL down: 503 naming it, not a 500
            raise CommandError(503, str(exc), {"history": "unreadable"}) from None

    def program_status(self) -> ProgramStatus:
        """The current (or last) program: state, entries, next index, program time elapsed."""
        return self._read.program_status()

    # ================================================================ the command path
    def command(self, motion: str | None = None, period: float | None = None, *,
                client: str) -> CommandResult:
        """Switch motion and/or period. A motion without a period plays at its nominal period;
        a period alone applies to the current motion. While held, nothing moves: the command
        changes what Resume will play. Cancels a running program."""
        return self._handlers.command(motion, period, client=client, patient=self.patient)

    def set_mode(self, gamma: float, *, client: str) -> CommandResult:
        """Set the phase gain online: 0 = AS (trajectory tracking), > 0 = AOS (limit cycle)."""
        return self._handlers.set_mode(gamma, client=client)

    def hold(self, *, client: str) -> CommandResult:
        """Stop: hold the current posture; pauses a running program (Resume continues it).

        Applied first, whatever else fails: no command lock, no history write before it, no
        pipe or queue (the shared-memory stop channel, `RuntimeSupervisor.stop_now`), so the
        loop holds at its next tick. Recorded afterwards when the history can take it; when it
        cannot, the answer says `recorded: false`, health counts it, and the log says so once
        per outage. Refused (503) only when the runtime is down: then nothing moves, and its
        restart comes up still."""
        return self._executor.hold(client)

    def resume(self, *, client: str) -> CommandResult:
        """Return from a stop to the motion and period held from, and continue a paused
        program (also after a restart: what the crash interrupted); 409 when nothing is to
        resume."""
        return self._handlers.resume(client=client)

    # ---------------------------------------------------------------- motions and bounds
    def add_motion(self, motion: FourierMotion, *, description: str, client: str,
                   owner: int | None = None) -> MotionInfo:
        """Add a periodic `cpg.FourierMotion` (an exercise designed while the service runs) to
        the motions every client can play; 409 when the name is taken, 422 when it does not fit
        the bounds in force (naming the joint, the time and the value)."""
        return self._handlers.add_motion(motion, description=description, client=client,
                                         owner=owner)

    def set_limits(self, lower: npt.ArrayLike, upper: npt.ArrayLike,
                   max_velocity: npt.ArrayLike, *, client: str) -> CommandResult:
        """Make (lower, upper, max_velocity), per joint in rad and rad/s and inside the robot's,
        the bounds of the oscillator and of every check (T_min, feasibility): a patient's range
        of motion. The arm holds a posture inside the new bounds first (see
        `server.runtime.commands.SetLimits`); `robot_limits` undoes it via `reset_limits`."""
        return self._handlers.set_limits(lower, upper, max_velocity, client=client)

    def reset_limits(self, *, client: str) -> CommandResult:
        """Back to the robot's own bounds."""
        lim = self.robot_limits
        return self.set_limits(lim.lower.tolist(), lim.upper.tolist(), lim.max_velocity.tolist(),
                               client=client)

    # ---------------------------------------------------------------- programs
    def start_program(self, entries: list[JSONObject], *, client: str) -> JSONObject:
        """Run a timeline from now: entries [{"t": s from now, "motion": name?, "period": s?}],
        t non-decreasing, every entry validated before anything runs. Replaces a running
        program; ends a hold when the first entry is applied. Answers a `ProgramResult` as a
        dict."""
        return self._handlers.start_program(entries, client=client, patient=self.patient)

    def start_sets(self, sets: Sequence[ExerciseSet], *, rest_s: float = 0.0,
                   client: str) -> JSONObject:
        """Run a program of sets from now: each set plays its exercise at its period for its
        repetitions (cycles of the phase, counted while the program runs, so a Stop does not
        eat into them) or minutes, with a rest of `rest_s` s (the arm holds the posture it
        reached) between sets, and a rest after the last. Every set is checked (the exercise
        exists and is periodic, the period is above T_min under the bounds in force) before
        anything runs; replaces a running program; ends a hold at the first set. Answers a
        `ProgramResult` as a dict."""
        return self._handlers.start_sets(sets, rest_s=rest_s, client=client,
                                         patient=self.patient)

    def cancel_program(self, *, client: str) -> JSONObject:
        """Cancel the running or paused program (409 when none); the current motion keeps
        playing. Answers a `ProgramResult` as a dict."""
        return self._handlers.cancel_program(client=client)

    # ================================================================ recovery
    def recovery_point(self, session_id: int) -> recovery.RecoveryPoint | None:
        """What a restart needs to continue session `session_id` (None before the first frame
        or when no patient is on the station)."""
        return self._recovery.point(session_id, self.patient)
