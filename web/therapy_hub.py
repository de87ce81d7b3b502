"""The therapy records every tab's therapy panel shows, read in one thread.

`TherapyHub` (one per console) reads the records in its own thread (`icpg-therapy`) every
`READ_INTERVAL_S` s, and at once after an action (`poke`), and writes them into every tab's panel
(`web.therapy_panel.TherapyPanel`); until the service has started (it starts with the API, after
the console) each panel says so. `TherapyContext` is what the panels share.
"""

from __future__ import annotations

import logging
import threading
import time
from collections.abc import Callable, Mapping
from dataclasses import dataclass, field
from typing import TYPE_CHECKING

from web.control_lock import ControlLock

if TYPE_CHECKING:
    import numpy as np
    from cpg import JointLimits
    from server.controller import Controller
    from server.therapy.service import TherapyService
    from web.therapy_panel import TherapyPanel

log = logging.getLogger(__name__)

#: The hub re-reads the records this often (s), and at once after an action.
READ_INTERVAL_S = 2.0
#: The panels' running time and lock state are refreshed this often (s).
SYNC_INTERVAL_S = 0.5


@dataclass(frozen=True)
class TherapyView:
    """The records every panel shows, as read by the hub.

    started: the service is up (it starts a few seconds after the console). patients: what
    `list_patients()` answers (each with "id", "code", "notes", "limits" in rad and rad/s,
    "session" and "exercises"). session: the running session (`get_session`), or None.
    playable: motion names the controller can play now. error: why the records could not be
    read ("" when they were). read_at: unix time of the read. waiting_s: how long the hub has
    waited for the service to start (0 once it has). last_session: for the patients picked in
    some tab, the id of their latest session that is not running (its report, or the page
    saying it is being made), by patient id.
    """

    started: bool
    patients: tuple[dict, ...] = ()
    session: dict | None = None
    playable: frozenset[str] = frozenset()
    error: str = ""
    read_at: float = 0.0
    waiting_s: float = 0.0
    last_session: Mapping[int, int] = field(default_factory=dict)

    def patient(self, patient_id: int | None) -> dict | None:
        return next((p for p in self.patients if p["id"] == patient_id), None)


@dataclass
class TherapyContext:
    """What every tab's therapy panel shares.

    service: the `TherapyService`. controller: the `Controller`. lock: the console's control
    lock. command_error: the refusal classes (CommandError, StorageError). joint_labels: short joint names (n).
    robot_limits: the robot's own `cpg.JointLimits`. on_command: called after every action
    (the console re-reads the controller's state and motions soon). scene_labels: where the
    shared 3D scene's labels are, (3,) m each (`web.scene.RobotScene.label_positions`): a
    preview's label keeps clear of them.
    """

    service: TherapyService
    controller: Controller
    lock: ControlLock
    command_error: tuple[type[Exception], ...]
    joint_labels: list[str]
    robot_limits: JointLimits
    on_command: Callable[[], None]
    scene_labels: tuple[np.ndarray, ...] = ()


class TherapyHub:
    """Reads the therapy records in its own thread and writes them into every tab's panel."""

    def __init__(self, ctx: TherapyContext) -> None:
        self.ctx = ctx
        self.view = TherapyView(started=False)
        self._panels: dict[int, TherapyPanel] = {}
        self._lock = threading.Lock()
        self._poke = threading.Event()
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None
        self._created = time.monotonic()

    def start(self) -> None:
        self._stop.clear()
        self._thread = threading.Thread(target=self._run, name="icpg-therapy", daemon=True)
        self._thread.start()

    def stop(self) -> None:
        self._stop.set()
        self._poke.set()
        if self._thread is not None:
            self._thread.join(timeout=5.0)
            self._thread = None

    def add(self, panel: TherapyPanel) -> None:
        with self._lock:
            self._panels[panel.tab.client_id] = panel
        self.poke()

    def remove(self, client_id: int) -> TherapyPanel | None:
        with self._lock:
            return self._panels.pop(client_id, None)

    def panels(self) -> list[TherapyPanel]:
        with self._lock:
            return list(self._panels.values())

    def poke(self) -> None:
        """Re-read the records now (after an action)."""
        self._poke.set()

    def read(self, picked: set[int] | None = None) -> TherapyView:
        """The records now (never raises: a failed read is a view with its error); the latest
        ended session of the patients `picked` (default: those picked in the open tabs)."""
        service = self.ctx.service
        if picked is None:
            picked = {p.patient_id for p in self.panels() if p.patient_id is not None}
        if not getattr(service, "started", False):
            return TherapyView(started=False, read_at=time.time(),
                               waiting_s=time.monotonic() - self._created)
        try:
            patients = tuple(service.list_patients())
            running = next((p["session"] for p in patients if p.get("session")), None)
            session = service.get_session(running) if running is not None else None
            playable = frozenset(m.name for m in self.ctx.controller.motion_list())
            last_session = {}
            for pid in sorted(picked):
                ended = [x for x in service.list_sessions(pid) if x["state"] != "running"]
                if ended:
                    last_session[pid] = int(ended[-1]["id"])
        except self.ctx.command_error as exc:
            return TherapyView(started=True, error=getattr(exc, "message", str(exc)),
                               read_at=time.time())
        except Exception as exc:  # noqa: BLE001 - the panel says so; the next read retries
            log.exception("therapy panel: the records could not be read")
            return TherapyView(started=True, error=f"the records could not be read ({exc!r})",
                               read_at=time.time())
        return TherapyView(started=True, patients=patients, session=session, playable=playable,
                           read_at=time.time(), last_session=last_session)

    def _run(self) -> None:
        next_read = 0.0
        while not self._stop.is_set():
            now = time.monotonic()
            if not self.panels():  # no tab open: nothing to read for
                self._poke.wait(SYNC_INTERVAL_S)
                continue
            if self._poke.is_set() or now >= next_read:
                self._poke.clear()
                self.view = self.read()
                # while the service starts, look again soon
                next_read = now + (READ_INTERVAL_S if self.view.started else 0.5)
            for panel in self.panels():
                try:
                    panel.sync(self.view)
                except Exception:  # noqa: BLE001 - a tab closing mid-sync must not stop the others
                    log.debug("therapy panel: sync of tab %d failed", panel.tab.client_id,
                              exc_info=True)
            self._poke.wait(SYNC_INTERVAL_S)
