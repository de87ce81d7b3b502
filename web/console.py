"""The therapist console: a viser page that shows the robot live and steers the CPG service.

    console = Console(controller, host="127.0.0.1", port=8080, token=None)
    console.start()          # serves http://host:port/ from viser's own thread
    ...
    console.stop()

The console calls only `server.controller.Controller` methods (`command`, `set_mode`, `hold`,
`resume`, `start_program`, `cancel_program`, `refuse`, `program_status`, `state`, `latest`,
`add_listener`, `remove_listener`, `motion_list`, `robot`, `robot_limits`, `library`,
`motions`) and, with a therapy service, that service's own methods, so a command from the page
goes through the same validation as the same command over REST, and is recorded with
`client="console <name> from <ip:port>"`.

The front door (`web.auth.ConsoleGate`): with a token, the page asks for it (and a name) before
anything else, and the websocket is refused without the login cookie; a websocket from a foreign
`Origin` is refused; browser messages are limited to `max_message_bytes`. Each tab gets its own
controls (`web.controls.TabControls`, per-client GUI handles), so drafts stay in their tab; one tab
at a time holds control, handed over on request (`web.handover`: the holder accepts or declines;
a closed or lost holder's tab does not block; an override asks to confirm and is recorded with
both names); Stop works from every tab. The scene, the charts, the status line and the event feed
are shared.

One console thread (`icpg-console`) moves the robot from `controller.latest()` at `rate_hz`
(default 40 Hz), redraws the end-effector trace at half that rate, refreshes the charts
(`plot_rate_hz`), and writes the service's state into every tab (on every controller event, and
at least `state_poll_hz` times a second).

With a therapy service (`therapy=`, the app's `server.therapy.service.TherapyService`), each tab
also gets the therapy panel (`web.therapy_panel`: patient, session, exercise design), and the
console serves the session and patient reports behind its login (`/icpg/report/...`, see
`web.auth`). Motions added while the service runs (saved exercises) join every tab's motion list
once `controller.motions` grows, and T_min follows the bounds in force (a patient's limits).
"""

from __future__ import annotations

import logging
import threading
import time
from collections.abc import Callable
from typing import Any

import numpy as np
import viser

from web import words
from web.auth import ConsoleGate, ReportPage, guard_viser
from web.control_lock import ControlLock, Tab
from web.controls import ControlsContext, MotionInfo, TabControls, paper_rehabilitation_program
from web.feed import Feed, FeedItem
from web.handover import ControlPanel, Handovers, Heartbeat
from web.panels import LivePanels
from web.scene import RobotScene
from web.state_view import StateView

log = logging.getLogger(__name__)

#: The previous desired path stays on screen after a switch for at least one cycle of the new
#: motion, longer while the controller does not report convergence, at most 3 cycles.
PREVIOUS_PATH_MIN_CYCLES = 1.0
PREVIOUS_PATH_MAX_CYCLES = 3.0
#: Length of a "cycle" for a posture, s (how long the previous path stays after going to rest).
POSTURE_CYCLE_S = 10.0
#: The trace is redrawn every TRACE_EVERY robot updates (it is the costliest message to send; at
#: 40 robot updates/s it still grows 20 times a second).
TRACE_EVERY = 2
#: A failing console tick logs its traceback at most this often, s.
ERROR_LOG_INTERVAL_S = 10.0


class Console:
    """Serve the therapist console for `controller` on http://host:port/.

    Args:
        controller: the service's `server.controller.Controller`.
        host: address to bind (loopback by default).
        port: TCP port; 0 picks a free one (see `port` after `start()`).
        token: when set, the page asks for it and the websocket needs the login it gives.
        allowed_origins: page origins allowed besides the console's own (e.g. behind a proxy).
        allowed_hosts: host names allowed besides IP literals and localhost (see web.auth).
        max_message_bytes: largest websocket message a browser may send, bytes.
        rate_hz: robot and trace updates per second (>= 30).
        plot_rate_hz: chart updates per second.
        state_poll_hz: state refreshes per second when no controller event arrives.
        therapy: the service's `TherapyService`, or None for no therapy panel and no reports.

    Attributes:
        measured_rate_hz: robot updates sent to the page per second, over the last 2 s.
        scene, panels: the shared parts of the page (after `start()`); `tabs`: the connected
        tabs' controls by viser client id; `lock`: who holds control; `feed`: the event feed.
    """

    def __init__(self, controller: Any, host: str = "127.0.0.1", port: int = 8080, *,
                 token: str | None = None, allowed_origins: list[str] | tuple[str, ...] = (),
                 allowed_hosts: list[str] | tuple[str, ...] = (), max_message_bytes: int = 65536, rate_hz: float = 40.0,
                 plot_rate_hz: float = 5.0, state_poll_hz: float = 4.0,
                 therapy: Any = None) -> None:
        if rate_hz < 30.0:
            raise ValueError(f"rate_hz must be >= 30 updates per second, got {rate_hz!r}")
        if plot_rate_hz <= 0 or state_poll_hz <= 0:
            raise ValueError(
                f"plot_rate_hz ({plot_rate_hz!r}) and state_poll_hz ({state_poll_hz!r}) must be > 0")
        self._controller = controller
        self._host = host
        self._requested_port = int(port)
        self.rate_hz = float(rate_hz)
        self.plot_rate_hz = float(plot_rate_hz)
        self.state_poll_hz = float(state_poll_hz)
        self.gate = ConsoleGate(token, allowed_origins=list(allowed_origins),
                                allowed_hosts=list(allowed_hosts),
                                max_message_bytes=max_message_bytes,
                                on_refusal=self._record_gate_refusal,
                                cookie_name=f"icpg_console_{int(port)}")
        self._server: viser.ViserServer | None = None
        self._thread: threading.Thread | None = None
        self._stop = threading.Event()
        self._state_dirty = threading.Event()
        self.measured_rate_hz = 0.0
        self._entries: dict[str, Any] = {}
        self._paths: dict[tuple[str, float | None], np.ndarray] = {}
        self._path_m: dict[str, float] = {}
        self._shown_motion: str | None = None
        self._previous_motion: str | None = None
        self._previous_period: float | None = None
        self._switched_at = 0.0
        self.scene: RobotScene | None = None
        self.panels: LivePanels | None = None
        self.tabs: dict[int, TabControls] = {}
        self._tabs_lock = threading.Lock()
        self.lock = ControlLock()
        self.feed = Feed()
        self.handovers = Handovers(self.lock, self.feed, controller, self._control_panel,
                                   self._state_dirty.set)
        self._heartbeat: Heartbeat | None = None
        self._context: ControlsContext | None = None
        self._view: StateView | None = None
        self._therapy = therapy
        self.therapy_hub: Any = None  # web.therapy_panel.TherapyHub, with a therapy service
        self._motions_key: tuple | None = None
        self._fk_robot: Any = None  # the console thread's own robot model (exercise paths)
        if therapy is not None:
            self.gate.reports = self._report_page

    # -- lifecycle -------------------------------------------------------------------------
    @property
    def port(self) -> int:
        """The port the page is served on (the bound one after `start()`)."""
        return self._server.get_port() if self._server is not None else self._requested_port

    @property
    def url(self) -> str:
        """http://host:port/ of the page."""
        return f"http://{self._host}:{self.port}/"

    def start(self) -> None:
        """Build the page and start serving it; returns once the console thread runs.

        Raises RuntimeError when the websocket cannot be put behind the gate (the console
        would otherwise serve without its checks).
        """
        if self._server is not None:
            raise RuntimeError("console already started")
        library = self._controller.library
        self._entries = {name: library.get(name) for name in library.names}
        # websockets logs every plain HTTP answer of viser's server as a "rejected connection"
        logging.getLogger("websockets.server").setLevel(logging.WARNING)
        with guard_viser(self.gate) as installed:
            server = viser.ViserServer(host=self._host, port=self._requested_port, verbose=False,
                                       label="icpg console")
        if not installed:
            server.stop()
            raise RuntimeError("the console's websocket checks could not be installed in this "
                               "viser version; not serving the console unguarded")
        if self._requested_port and server.get_port() != self._requested_port:
            server.stop()
            raise RuntimeError(f"console port {self._requested_port} is taken")
        self._server = server
        self.gate.cookie_name = f"icpg_console_{server.get_port()}"  # cookies ignore ports
        try:
            self._build(server)
        except BaseException:
            server.stop()  # free the port
            self._server = None
            raise
        self._controller.add_listener(self._on_controller_event)
        if self.therapy_hub is not None:
            self.therapy_hub.start()
        server.on_client_connect(self._on_connect)
        server.on_client_disconnect(self._on_disconnect)
        self._stop.clear()
        self._thread = threading.Thread(target=self._run, name="icpg-console", daemon=True)
        self._thread.start()
        log.info("therapist console on %s", self.url)

    def _build(self, server: viser.ViserServer) -> None:
        """Lay out the shared page: theme, camera, scene, charts, feed; first state read."""
        controller = self._controller
        robot = controller.robot
        server.gui.configure_theme(control_width="large", show_share_button=False, show_logo=False)
        server.gui.main_panel.dock_right()
        # In front of the robot and to its right, a little above the hand: the desired paths
        # sit between the camera and the arm, so the arm rarely hides them. Framed for an arm
        # of about 1 m reach on the origin (iiwa, panda); the user can orbit and zoom.
        server.initial_camera.position = (1.3, -0.78, 0.78)
        server.initial_camera.look_at = (0.3, 0.0, 0.42)
        server.initial_camera.up = (0.0, 0.0, 1.0)

        self.scene = RobotScene(server, robot.urdf_path, robot.joint_names,
                                centre=self._centre_position())
        timing_window = float(getattr(controller.settings, "timing_window_s", 10.0))
        self.panels = LivePanels(server.gui, robot.limits, robot.joint_names, timing_window)
        motions = self._motion_infos()
        self._path_m = {m.name: m.path_m for m in motions}
        self._context = ControlsContext(
            controller=controller, motions=motions,
            aos_gamma=float(robot.gains.gamma) or 10.0,
            command_error=self._command_error_class(), program=self._program_entries(),
            lock=self.lock, on_command=self._state_dirty.set, handovers=self.handovers)
        self._heartbeat = Heartbeat(server, self.lock)
        if self._therapy is not None:
            from web.therapy_panel import TherapyContext, TherapyHub

            self.therapy_hub = TherapyHub(TherapyContext(
                service=self._therapy, controller=controller, lock=self.lock,
                command_error=self._command_error_class(),
                joint_labels=words.joint_labels(list(robot.joint_names)),
                robot_limits=getattr(controller, "robot_limits", robot.limits),
                on_command=self._state_dirty.set))
        self._refresh_state()

    def stop(self) -> None:
        """Stop the console thread and the viser server (idempotent)."""
        self._stop.set()
        if self._thread is not None:
            self._thread.join(timeout=5.0)
            self._thread = None
        if self.therapy_hub is not None:
            self.therapy_hub.stop()
        if self._server is not None:
            try:
                self._controller.remove_listener(self._on_controller_event)
            except (AttributeError, ValueError, KeyError):
                pass
            self._server.stop()
            self._server = None
        with self._tabs_lock:
            self.tabs.clear()

    # -- tabs ----------------------------------------------------------------------------------
    def _on_connect(self, client: viser.ClientHandle) -> None:
        """A tab opened the websocket (the gate admitted it): build its controls."""
        assert self._server is not None and self._context is not None
        # viser keeps each client's raw websocket here (viser.infra.WebsockServer); the gate
        # remembered who it admitted on that connection. Without it the tab gets no controls.
        live = getattr(getattr(self._server, "_websock_server", None), "_live_connections", {})
        connection = live.get(client.client_id)
        visitor = self.gate.claim(connection) if connection is not None else None
        if visitor is None:  # not admitted by the gate: never give it controls
            log.warning("console: client %d has no admitted handshake; no controls", client.client_id)
            return
        name = visitor.name or f"tab {client.client_id + 1}"
        tab = Tab(client_id=client.client_id, name=name, address=visitor.address)
        controls = TabControls(client, tab, self._context)
        with self._tabs_lock:
            self.tabs[client.client_id] = controls
        if client.client_id not in self._server.get_clients():  # closed while it was built
            self._on_disconnect(client)
            return
        if self._view is not None:
            controls.sync(self._view)
        if self.therapy_hub is not None:
            from web.therapy_panel import TherapyPanel

            self.therapy_hub.add(TherapyPanel(client, tab, self.therapy_hub.ctx, self.therapy_hub))
        log.info("console: %s opened a tab", tab.client)
        self._state_dirty.set()

    def _on_disconnect(self, client: viser.ClientHandle) -> None:
        with self._tabs_lock:
            controls = self.tabs.pop(client.client_id, None)
        if controls is None:
            return
        controls.close()
        if self.therapy_hub is not None:
            panel = self.therapy_hub.remove(client.client_id)
            if panel is not None:
                panel.close()
        self.handovers.closed(controls.tab)  # its control passes to an asker, or is free

    def _control_panel(self, client_id: int) -> ControlPanel | None:
        with self._tabs_lock:
            controls = self.tabs.get(client_id)
        return controls.control if controls is not None else None

    def _record_gate_refusal(self, client: str, status: int, message: str,
                             request: dict[str, Any]) -> None:
        self._controller.refuse("console", client=client, status_code=status, message=message,
                                request=request)

    # -- what the console needs from the library ----------------------------------------------
    @staticmethod
    def _command_error_class() -> type[Exception]:
        from server.controller import CommandError

        return CommandError

    def _centre_position(self) -> np.ndarray | None:
        """End-effector position (3,) m of the library's first constant posture, if any."""
        for entry in self._entries.values():
            if entry.kind == "posture":
                return np.asarray(entry.task_path(count=1), dtype=np.float64).reshape(-1, 3)[0]
        return None

    def _program_entries(self) -> list[dict]:
        """The paper's rehabilitation timeline with this library's motion names."""
        names = list(self._entries)
        periodic = [n for n in names if self._entries[n].kind == "periodic"]
        postures = [n for n in names if self._entries[n].kind == "posture"]
        horizontal = next((n for n in periodic if "horizontal" in n), periodic[0] if periodic else names[0])
        vertical = next((n for n in periodic if "vertical" in n), horizontal)
        centre = postures[0] if postures else horizontal
        return paper_rehabilitation_program(horizontal, vertical, centre)

    def _task_path(self, motion: str, period: float | None) -> np.ndarray | None:
        """The desired end-effector path (200, 3) m of a periodic motion, None for a posture:
        a library motion's task path, or for a motion added later (an exercise) the end
        effector of its joint motion over one period."""
        key = (motion, None)  # the geometric path does not depend on the period
        if key in self._paths:
            return self._paths[key]
        entry = self._entries.get(motion)
        if entry is not None:
            if entry.kind != "periodic":
                return None
            path = np.asarray(entry.task_path(period=period, count=200), dtype=np.float64)
        else:
            info = getattr(self._controller, "motions", {}).get(motion)
            if info is None or info.kind != "periodic":
                return None
            path = self._joint_motion_path(info.motion)
        self._paths[key] = path
        return path

    def _joint_motion_path(self, motion: Any, count: int = 200) -> np.ndarray:
        """End-effector points (count, 3) m of a `cpg.FourierMotion` over one period, from the
        console's own robot model (Pinocchio data is not shared between threads)."""
        if self._fk_robot is None:
            from motions.robots import load_robot

            self._fk_robot = load_robot(self._controller.robot.name)
        _, q, _ = motion.sample(None, count)
        return np.asarray(self._fk_robot.forward_kinematics_many(q), dtype=np.float64)

    def _motion_infos(self, listed: list[Any] | None = None) -> list[MotionInfo]:
        """Every motion the controller plays now (`listed`, default `controller.motion_list()`),
        in its order, with T_min under the bounds in force and the length of its path (m)."""
        out = []
        listed = self._controller.motion_list() if listed is None else listed
        for m in listed:
            periodic = m.kind == "periodic"
            path = self._task_path(m.name, None) if periodic else None
            out.append(MotionInfo(name=m.name, periodic=periodic,
                                  t_min=float(m.t_min) if periodic else 0.0,
                                  nominal_period=float(m.nominal_period) if periodic else None,
                                  path_m=words.path_length_m(path) if path is not None else 0.0))
        self._motions_key = _motion_key(listed)
        return out

    def _refresh_motions(self) -> None:
        """New motions (exercises) or new T_min (new bounds): every tab's motion list again."""
        listed = self._controller.motion_list()
        if self._context is None or _motion_key(listed) == self._motions_key:
            return
        motions = self._motion_infos(listed)
        self._path_m = {m.name: m.path_m for m in motions}
        self._context.motions = motions
        self._each_tab("motions update", lambda controls: controls.set_motions(motions))

    def _each_tab(self, what: str, apply: Callable[[TabControls], Any]) -> None:
        """`apply` to every open tab's controls; a tab closing meanwhile does not stop the others."""
        with self._tabs_lock:
            tabs = list(self.tabs.values())
        for controls in tabs:
            try:
                apply(controls)
            except Exception:  # noqa: BLE001
                log.debug("console: %s of tab %d failed", what, controls.tab.client_id, exc_info=True)

    def _report_page(self, kind: str, ident: int) -> ReportPage:
        """The gate's report callback (runs in a worker thread of viser's event loop)."""
        from web.therapy_panel import report_page

        return report_page(self._therapy, kind, ident, self._command_error_class())

    # -- events --------------------------------------------------------------------------------
    def _on_controller_event(self, event: Any = None, *args: Any, **kwargs: Any) -> None:
        """Controller listener (called from a controller thread): a feed line; refresh soon."""
        if isinstance(event, dict):
            try:
                self.feed.add(FeedItem.from_event(event))
            except Exception:  # noqa: BLE001 - one odd event must not stop the feed
                log.exception("console: could not show event %r", event)
        self._state_dirty.set()

    def _refresh_state(self) -> None:
        """Read the controller's state and write it into the inputs, indicators and paths."""
        controller = self._controller
        self._refresh_motions()
        view = StateView.from_state(controller.state(), controller.program_status())
        assert self.panels is not None and self.scene is not None
        self._view = view
        self._each_tab("sync", lambda controls: controls.sync(view))
        self.panels.show_status(view, self._path_m.get(view.motion, 0.0), self.measured_rate_hz)
        self.panels.show_feed(self.feed.markdown())
        now = time.monotonic()
        if view.motion != self._shown_motion:
            self._previous_motion, self._shown_motion = self._shown_motion, view.motion
            self._switched_at = now
            log.debug("console: path switch %s -> %s", self._previous_motion, view.motion)
        previous = None
        if self._previous_motion is not None and self._previous_motion != view.motion:
            cycle = view.period or POSTURE_CYCLE_S
            age = now - self._switched_at
            settled = bool(view.converged) and age > PREVIOUS_PATH_MIN_CYCLES * cycle
            if age < PREVIOUS_PATH_MAX_CYCLES * cycle and not settled:
                previous = self._task_path(self._previous_motion, None)
            else:
                log.debug("console: previous path %s gone after %.2f s (settled %s)", self._previous_motion, age, settled)
                self._previous_motion = None
        self.scene.set_desired_paths(self._task_path(view.motion, view.period), previous)

    # -- the console thread ----------------------------------------------------------------
    def _run(self) -> None:
        assert self._server is not None and self.scene is not None and self.panels is not None
        server, scene, panels = self._server, self.scene, self.panels
        tick = 1.0 / self.rate_hz
        next_plot = next_state = time.monotonic()
        last_seq = None
        deadline = time.monotonic()
        rate_window: list[float] = []
        last_error_log = -ERROR_LOG_INTERVAL_S
        updates = 0
        while not self._stop.is_set():
            deadline += tick
            now = time.monotonic()
            try:
                frame = self._controller.latest()
                if frame is not None and frame.seq != last_seq:
                    last_seq = frame.seq
                    updates += 1
                    with server.atomic():
                        scene.set_joints(frame.q)
                        scene.trace.append(frame.t, frame.ee)
                        if updates % TRACE_EVERY == 0:
                            scene.trace.draw(frame.period)
                    panels.append(frame.t, frame.phase, frame.period, frame.q, frame.dq)
                    # robot updates sent per second, over the last 2 s
                    rate_window.append(now)
                    while rate_window and rate_window[0] < now - 2.0:
                        rate_window.pop(0)
                    if len(rate_window) > 1 and rate_window[-1] > rate_window[0]:
                        self.measured_rate_hz = (len(rate_window) - 1) / (rate_window[-1] - rate_window[0])
                if now >= next_plot:
                    next_plot = now + 1.0 / self.plot_rate_hz
                    panels.draw()
                if self._heartbeat is not None:
                    self._heartbeat.beat(now)
                if self._state_dirty.is_set() or now >= next_state:
                    self._state_dirty.clear()
                    self.handovers.tick()  # a request waiting for a lost holder is granted
                    next_state = now + 1.0 / self.state_poll_hz
                    self._refresh_state()
            except Exception:  # noqa: BLE001 - the page must keep updating after one bad tick
                if now - last_error_log > ERROR_LOG_INTERVAL_S:  # at most one traceback per interval
                    last_error_log = now
                    log.exception("console update failed; continuing")
            delay = deadline - time.monotonic()
            if delay > 0:
                self._stop.wait(delay)
            else:
                deadline = time.monotonic()  # fell behind: do not try to catch up in a burst


def _motion_key(listed: list[Any]) -> tuple:
    """What the tabs' motion lists depend on: each motion's name and T_min, in order (the bounds
    change T_min; `Controller._use_limits` updates one motion after the other)."""
    return tuple((m.name, float(m.t_min)) for m in listed)
