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

One console thread (`web.console_thread`) moves the robot from `controller.latest()` at `rate_hz`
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
from typing import TYPE_CHECKING

import numpy as np
import viser

from web import words
from web.auth import ConsoleGate, RefusedRequest, ReportPage
from web.control_lock import ControlLock, Tab
from web.console_thread import ConsoleThread
from web.controls import ControlsContext, TabControls
from web.feed import Feed, FeedItem
from web.handover import ControlPanel, Handovers, Heartbeat
from web.library_view import LibraryView, PathSwitch, motion_key
from web.panels import LivePanels
from web.scene import RobotScene
from web.state_view import StateView
from web.viser_hooks import guard_viser, live_connections

if TYPE_CHECKING:
    from server.controller import Controller
    from server.therapy.service import TherapyService
    from web.therapy_hub import TherapyHub

log = logging.getLogger(__name__)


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

    def __init__(self, controller: Controller, host: str = "127.0.0.1", port: int = 8080, *,
                 token: str | None = None, allowed_origins: list[str] | tuple[str, ...] = (),
                 allowed_hosts: list[str] | tuple[str, ...] = (), max_message_bytes: int = 65536, rate_hz: float = 40.0,
                 plot_rate_hz: float = 5.0, state_poll_hz: float = 4.0,
                 therapy: TherapyService | None = None) -> None:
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
        self._thread: ConsoleThread | None = None
        self._state_dirty = threading.Event()
        self._library: LibraryView | None = None
        self._path_m: dict[str, float] = {}
        self._path_switch = PathSwitch()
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
        self.therapy_hub: TherapyHub | None = None  # with a therapy service
        if therapy is not None:
            self.gate.reports = self._report_page

    # -- lifecycle -------------------------------------------------------------------------
    @property
    def port(self) -> int:
        """The port the page is served on (the bound one after `start()`)."""
        return self._server.get_port() if self._server is not None else self._requested_port

    @property
    def measured_rate_hz(self) -> float:
        """Robot updates sent to the page per second, over the last 2 s."""
        return self._thread.measured_rate_hz if self._thread is not None else 0.0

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
        self._library = LibraryView(self._controller)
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
        assert self.scene is not None and self.panels is not None and self._heartbeat is not None
        self._thread = ConsoleThread(self._controller, server, self.scene, self.panels,
                                     self._heartbeat, rate_hz=self.rate_hz,
                                     plot_rate_hz=self.plot_rate_hz,
                                     state_poll_hz=self.state_poll_hz, refresh=self._tick_state,
                                     dirty=self._state_dirty)
        self._thread.start()
        log.info("therapist console on %s", self.url)

    def _build(self, server: viser.ViserServer) -> None:
        """Lay out the shared page: theme, camera, scene, charts, feed; first state read."""
        controller, library = self._controller, self._library
        assert library is not None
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
                                centre=library.centre_position())
        timing_window = float(getattr(controller.settings, "timing_window_s", 10.0))
        self.panels = LivePanels(server.gui, robot.limits, robot.joint_names, timing_window)
        motions = library.motion_infos()
        self._path_m = {m.name: m.path_m for m in motions}
        self._context = ControlsContext(
            controller=controller, motions=motions,
            aos_gamma=float(robot.gains.gamma) or 10.0,
            command_error=self._command_error_class(), program=library.program(),
            lock=self.lock, on_command=self._state_dirty.set, handovers=self.handovers)
        self._heartbeat = Heartbeat(server, self.lock)
        if self._therapy is not None:
            from web.therapy_hub import TherapyContext, TherapyHub

            self.therapy_hub = TherapyHub(TherapyContext(
                service=self._therapy, controller=controller, lock=self.lock,
                command_error=self._command_error_class(),
                joint_labels=words.joint_labels(list(robot.joint_names)),
                robot_limits=getattr(controller, "robot_limits", robot.limits),
                on_command=self._state_dirty.set, scene_labels=self.scene.label_positions))
        self._refresh_state()

    def stop(self) -> None:
        """Stop the console thread and the viser server (idempotent)."""
        if self._thread is not None:
            self._thread.stop()  # keeps its measured rate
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
        # the gate remembered who it admitted on this client's websocket; without that the tab
        # gets no controls
        live = live_connections(self._server)
        connection = live.get(client.client_id) if live is not None else None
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
                             request: RefusedRequest) -> None:
        self._controller.refuse("console", client=client, status_code=status, message=message,
                                request=request)

    # -- what the console needs from the library ----------------------------------------------
    @staticmethod
    def _command_error_class() -> tuple[type[Exception], ...]:
        """What a refusal is: the controller's CommandError, and the history's StorageError (the
        database failed: nothing was done; REST answers both with their status, 503 for storage)."""
        from server.controller import CommandError
        from server.storage import StorageError

        return (CommandError, StorageError)

    def _task_path(self, motion: str, period: float | None) -> np.ndarray | None:
        """The desired end-effector path (200, 3) m of `motion`, None for a posture."""
        assert self._library is not None
        return self._library.task_path(motion, period)

    def _refresh_motions(self) -> None:
        """New motions (exercises) or new T_min (new bounds): every tab's motion list again."""
        listed = self._controller.motion_list()
        if self._context is None or self._library is None or motion_key(listed) == self._library.key:
            return
        motions = self._library.motion_infos(listed)
        self._path_m = {m.name: m.path_m for m in motions}
        self._context.motions = motions
        self._each_tab("motions update", lambda controls: controls.set_motions(motions))

    def _each_tab(self, what: str, apply: Callable[[TabControls], object]) -> None:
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
        from web.therapy_reports import report_page

        return report_page(self._therapy, kind, ident, self._command_error_class())

    # -- events --------------------------------------------------------------------------------
    def _on_controller_event(self, event: dict[str, object]) -> None:
        """Controller listener (called from a controller thread): a feed line; refresh soon."""
        try:
            self.feed.add(FeedItem.from_event(event))
        except Exception:  # noqa: BLE001 - one odd event must not stop the feed
            log.exception("console: could not show event %r", event)
        self._state_dirty.set()

    def _tick_state(self) -> None:
        """The console thread's state refresh."""
        self.handovers.tick()  # a request waiting for a lost holder is granted
        self._refresh_state()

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
        previous = self._path_switch.previous(view, time.monotonic())
        self.scene.set_desired_paths(self._task_path(view.motion, view.period),
                                     None if previous is None else self._task_path(previous, None))
