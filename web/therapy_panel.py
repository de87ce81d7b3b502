"""The therapy panel of one tab: the patient, the session, an exercise designed live.

Three folders per tab (per-client GUI, like `web.controls.TabControls`):

- **Patient**: pick one, create one or edit the one picked (a window with the code, notes, one
  range per joint in degrees and a top speed in deg/s; `web.therapy_form`).
- **Session**: start one for the patient picked, end it (its id and running time are shown),
  then "Open the report" and "Patient's progress" open the pages the console serves itself
  (`/icpg/report/...`, behind the login cookie: see `web.auth`).
- **Design an exercise**: shape, size (cm), centre (cm), plane and tilt (deg), line direction,
  period (s), name; "Preview" builds it for the patient without saving and draws the path in
  this tab's 3D view (`web.scene.PreviewPath`); "Save the exercise" builds it for real (the
  service saves it to the patient and adds it to the motions); "Play" plays a saved one.

Everything is done by the therapy service's own methods (`server.therapy.service`, the ones the
REST routes call) and the controller's, with `client="console <name> from <ip:port>"`, so the
history records a console action as it records the same call over REST. What changes the arm or
the records (patients, exercises saved, sessions, play) needs the control lock; reading and a
preview do not. A build runs in its own thread (the build itself in the service's worker
process), never in viser's event loop or the console thread.

`TherapyHub` (one per console) reads the records in its own thread (`icpg-therapy`) every
`READ_INTERVAL_S` s, and at once after an action, and writes them into every tab's panel;
until the service has started (it starts with the API, after the console) each panel says so.
"""

from __future__ import annotations

import dataclasses
import html
import logging
import math
import re
import threading
import time
from collections.abc import Callable, Mapping
from dataclasses import dataclass, field
from typing import Any

import viser

from web import words
from web.auth import ReportPage
from web.controls import (ControlLock, ModalSlot, Tab, ask_to_end_program, format_period,
                          parse_period, set_if_changed)
from web.scene import PreviewPath
from web.state_view import as_mapping
from web.therapy_form import (ExerciseForm, FormError, clean_code, clean_notes, limits_from_form,
                              limits_text, parse_exercise_form, parse_number, robot_range_text)

log = logging.getLogger(__name__)

#: GUI order of the folders: after the tab's library controls and program (web.controls, 4 and
#: 4.5), before the shared feed (web.panels, 5).
ORDER_PATIENT, ORDER_SESSION, ORDER_DESIGN = 4.6, 4.7, 4.8
#: The hub re-reads the records this often (s), and at once after an action.
READ_INTERVAL_S = 2.0
#: The panels' running time and lock state are refreshed this often (s).
SYNC_INTERVAL_S = 0.5
#: After this long without the service started, the panel says it did not start (s).
START_PATIENCE_S = 60.0
#: The design form's first values: a 7 cm circle in a plane tilted by 30 deg, 8 s a lap.
DEFAULT_FORM = ExerciseForm(shape="circle", size_cm="7", centre_cm="60, 0, 50", plane="tilted",
                            tilt_deg="30", direction="side to side", period_s="8", name="")
REPORT_LINK_PATTERN = "/icpg/report/{kind}/{id}"
#: Largest recording the console serves itself (bytes); a longer one is the REST API's.
MAX_CSV_BYTES = 64 * 1024 * 1024
#: Play and Sets wait at most this long (s) for the arm to be inside new limits (a session's start)
LIMITS_WAIT_S = 30.0


# ==================================================================== shared state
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
    lock. command_error: the CommandError class. joint_labels: short joint names (n).
    robot_limits: the robot's own `cpg.JointLimits`. on_command: called after every action
    (the console re-reads the controller's state and motions soon).
    """

    service: Any
    controller: Any
    lock: ControlLock
    command_error: type[Exception]
    joint_labels: list[str]
    robot_limits: Any
    on_command: Callable[[], None]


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

    def add(self, panel: "TherapyPanel") -> None:
        with self._lock:
            self._panels[panel.tab.client_id] = panel
        self.poke()

    def remove(self, client_id: int) -> "TherapyPanel | None":
        with self._lock:
            return self._panels.pop(client_id, None)

    def panels(self) -> list["TherapyPanel"]:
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


# ==================================================================== one tab
class TherapyPanel:
    """The therapy folders of one tab (see the module doc)."""

    def __init__(self, client: viser.ClientHandle, tab: Tab, ctx: TherapyContext,
                 hub: TherapyHub) -> None:
        self.tab = tab
        self._client = client
        self._ctx = ctx
        self._hub = hub
        self._lock = threading.RLock()
        self._view: TherapyView | None = None
        self.patient_id: int | None = None
        self._by_display: dict[str, int] = {}
        self._shown_limits: tuple[list[str], str] | None = None
        self._modal = ModalSlot()
        self._building = False
        self.built: dict | None = None  # the service's answer for the last exercise built here
        self.ended: tuple[int, int] | None = None  # (session id, patient id) ended in this tab
        self._select_saved: str | None = None  # a saved exercise to pick once it is listed
        self._saved_names: dict[str, str] = {}  # shown name -> motion name
        self.preview = PreviewPath(client.scene)
        gui = client.gui

        with gui.add_folder(words.PATIENT_FOLDER, order=ORDER_PATIENT):
            self.patient_status = gui.add_markdown("The patient records are starting…")
            self.patient = gui.add_dropdown(words.PATIENT_LABEL, (words.NO_PATIENT,),
                                            initial_value=words.NO_PATIENT, hint=words.PATIENT_HINT)
            self.patient_text = gui.add_markdown("", visible=False)
            self.new_button = gui.add_button(words.NEW_PATIENT_LABEL)
            self.edit_button = gui.add_button(words.EDIT_PATIENT_LABEL, disabled=True)
            self.patient_message = gui.add_markdown("", visible=False)
        with gui.add_folder(words.SESSION_FOLDER, order=ORDER_SESSION):
            self.session_text = gui.add_markdown("No session is running.")
            self.start_button = gui.add_button(words.START_SESSION_LABEL, color="green",
                                               hint=words.START_SESSION_HINT, disabled=True)
            self.end_button = gui.add_button(words.END_SESSION_LABEL, hint=words.END_SESSION_HINT,
                                             visible=False)
            self.saved = gui.add_dropdown(words.SAVED_LABEL, (words.NONE_SAVED,), disabled=True,
                                          hint=words.SAVED_HINT)
            self.play_period = gui.add_text(words.PLAY_PERIOD_LABEL, "", disabled=True,
                                            hint=words.PLAY_PERIOD_HINT)
            self.play_button = gui.add_button(words.PLAY_LABEL, color="green", hint=words.PLAY_HINT,
                                              disabled=True)
            self.sets_folder = None
            if callable(getattr(ctx.service, "run_sets", None)):
                with gui.add_folder(words.SETS_FOLDER, expand_by_default=False) as self.sets_folder:
                    self.sets_count = gui.add_text(words.SETS_COUNT_LABEL, "3")
                    self.sets_repetitions = gui.add_text(words.SETS_REPETITIONS_LABEL, "10")
                    self.sets_rest = gui.add_text(words.SETS_REST_LABEL, "20",
                                                  hint=words.SETS_REST_HINT)
                    self.sets_button = gui.add_button(words.SETS_LABEL, color="green",
                                                      hint=words.SETS_HINT, disabled=True)
            self.session_message = gui.add_markdown("", visible=False)
            self.links = gui.add_html("", visible=False)
        with gui.add_folder(words.DESIGN_FOLDER, order=ORDER_DESIGN, expand_by_default=False):
            f = DEFAULT_FORM
            self.shape = gui.add_dropdown(words.SHAPE_LABEL, words.SHAPES, initial_value=f.shape)
            self.size = gui.add_text(words.SIZE_LABEL, f.size_cm, hint=words.SIZE_HINT)
            self.centre = gui.add_text(words.CENTRE_LABEL, f.centre_cm, hint=words.CENTRE_HINT)
            self.plane = gui.add_dropdown(words.PLANE_LABEL, words.PLANES, initial_value=f.plane,
                                          hint=words.PLANE_HINT)
            self.tilt = gui.add_text(words.TILT_LABEL, f.tilt_deg, hint=words.TILT_HINT)
            self.direction = gui.add_dropdown(words.DIRECTION_LABEL, words.DIRECTIONS,
                                              initial_value=f.direction, hint=words.DIRECTION_HINT,
                                              visible=False)
            self.design_period = gui.add_text(words.DESIGN_PERIOD_LABEL, f.period_s,
                                              hint=words.DESIGN_PERIOD_HINT)
            self.name = gui.add_text(words.NAME_LABEL, f.name, hint=words.NAME_HINT)
            self.preview_button = gui.add_button(words.PREVIEW_LABEL, hint=words.PREVIEW_HINT,
                                                 disabled=True)
            self.save_button = gui.add_button(words.SAVE_EXERCISE_LABEL,
                                              hint=words.SAVE_EXERCISE_HINT, disabled=True)
            self.design_message = gui.add_markdown("", visible=False)

        self.patient.on_update(self._on_patient)
        self.new_button.on_click(lambda e: self._open_patient_form(e, new=True))
        self.edit_button.on_click(lambda e: self._open_patient_form(e, new=False))
        self.start_button.on_click(self._on_start)
        self.end_button.on_click(self._on_end)
        self.shape.on_update(self._on_shape)
        self.plane.on_update(self._on_shape)
        self.preview_button.on_click(lambda e: self._on_build(e, preview=True))
        self.save_button.on_click(lambda e: self._on_build(e, preview=False))
        self.saved.on_update(self._on_saved)
        self.play_button.on_click(self._on_play)
        if self.sets_folder is not None:
            self.sets_button.on_click(self._on_sets)

    # ---------------------------------------------------------------- helpers
    def _mine(self, event: viser.GuiEvent | None) -> bool:
        return event is not None and event.client is not None and \
            event.client_id == self.tab.client_id

    @staticmethod
    def _say(handle: Any, text: str) -> None:
        """Write a line into a folder's message ("" hides it)."""
        if handle.content != text:
            handle.content = text
        set_if_changed(handle, "visible", bool(text))

    def _refuse(self, handle: Any, action: str, kind: str, status: int, message: str,
                request: dict[str, Any]) -> None:
        """A refusal made by the console itself: shown here and recorded in the history."""
        try:
            self._ctx.controller.refuse(kind, client=self.tab.client, status_code=status,
                                        message=message, request=request)
        except Exception:  # noqa: BLE001
            log.exception("could not record a console refusal")
        self._say(handle, _not_done(action, message))
        self._ctx.on_command()

    def _has_control(self, handle: Any, action: str, kind: str) -> bool:
        if self._ctx.lock.holds(self.tab):
            return True
        holder = self._ctx.lock.holder
        message = words.needs_control_text(holder.name if holder else None)
        self._refuse(handle, action, kind, 409, message, {"action": action})
        return False

    def _call(self, handle: Any, action: str, method: Callable[..., Any], *args: Any,
              **kwargs: Any) -> Any:
        """Call a service or controller method for this tab; show a refusal. None if refused."""
        try:
            result = method(*args, client=self.tab.client, **kwargs)
        except self._ctx.command_error as exc:
            self._say(handle, _not_done(action, getattr(exc, "message", str(exc))))
            result = None
        except Exception as exc:  # noqa: BLE001 - a bug must still show on the page
            log.exception("console therapy action %r failed", action)
            self._say(handle, _not_done(action, f"the service failed: {exc!r}"))
            result = None
        self._hub.poke()
        self._ctx.on_command()
        return result

    def _ready(self, handle: Any, action: str) -> bool:
        view = self._view
        if view is None or not view.started:
            self._say(handle, _not_done(action, "the patient records are still starting; try "
                                                "again in a moment"))
            return False
        return True

    # ---------------------------------------------------------------- patients
    def _on_patient(self, event: viser.GuiEvent) -> None:
        if not self._mine(event):
            return
        with self._lock:
            self.patient_id = self._by_display.get(self.patient.value)
            self.preview.hide()
            self.built = None
            self._say(self.design_message, "")
            self._say(self.patient_message, "")
            if self._view is not None:
                self._sync_patient(self._view, force=True)

    def _open_patient_form(self, event: viser.GuiEvent, *, new: bool) -> None:
        if not self._mine(event):
            return
        action = "create a patient" if new else "edit the patient"
        if not self._ready(self.patient_message, action) or \
                not self._has_control(self.patient_message, action, "patient"):
            return
        view = self._view
        patient = None if new or view is None else view.patient(self.patient_id)
        if not new and patient is None:
            self._say(self.patient_message, _not_done(action, "choose a patient first"))
            return
        gui = self._client.gui
        lim = self._ctx.robot_limits
        if patient is None:
            ranges = [robot_range_text(lo, hi) for lo, hi in zip(lim.lower, lim.upper)]
            speed = words.degrees_text(math.degrees(min(float(v) for v in lim.max_velocity)))
        else:
            ranges, speed = limits_text(patient["limits"])
        shown = (list(ranges), speed)
        modal = self._modal.open(
            lambda: gui.add_modal("New patient" if new else f"Edit patient {patient['code']}"))
        with modal:
            code = gui.add_text(words.CODE_LABEL, "" if new else patient["code"], hint=words.CODE_HINT)
            notes = gui.add_text(words.NOTES_LABEL, "" if new else patient["notes"],
                                 multiline=True, hint=words.NOTES_HINT)
            gui.add_markdown("**Range of motion** (degrees, lowest to highest) and top speed:")
            range_inputs = [gui.add_text(f"{label}{words.RANGE_SUFFIX}", text, hint=words.RANGE_HINT)
                            for label, text in zip(self._ctx.joint_labels, ranges)]
            speed_input = gui.add_text(words.SPEED_LABEL, speed, hint=words.SPEED_HINT)
            message = gui.add_markdown("", visible=False)
            save = gui.add_button(words.SAVE_PATIENT_LABEL, color="green")
            cancel = gui.add_button(words.CANCEL_LABEL)

        def on_save(e: viser.GuiEvent) -> None:
            if not self._mine(e):
                return
            if not self._has_control(message, action, "patient"):
                return
            typed = ([r.value for r in range_inputs], speed_input.value)
            try:
                code_text = clean_code(code.value)
                notes_text = clean_notes(notes.value)
                limits = None
                if new or typed != shown:
                    limits = limits_from_form(typed[0], typed[1], lim, self._ctx.joint_labels)
            except FormError as exc:
                self._refuse(message, action, "patient", 422, exc.message,
                             {"field": exc.field})
                return
            if new:
                result = self._call(message, action, self._ctx.service.create_patient,
                                    code_text, notes_text, limits)
            else:
                result = self._call(message, action, self._ctx.service.update_patient,
                                    patient["id"], code=code_text if code_text != patient["code"] else None,
                                    notes=notes_text if notes_text != patient["notes"] else None,
                                    limits=limits)
            if result is None:
                return
            with self._lock:
                self._modal.close(modal)
                self.patient_id = int(result["id"])
                self._say(self.patient_message, f"Saved: patient **{words.escape_markdown(result['code'])}**.")
                # show it now, before the hub's next read
                patients = [p for p in (self._view.patients if self._view else ())
                            if p["id"] != result["id"]] + [result]
                if self._view is not None:
                    self._view = dataclasses.replace(self._view, patients=tuple(patients))
                    self._sync_patient(self._view, force=True)

        def on_cancel(e: viser.GuiEvent) -> None:
            if not self._mine(e):
                return
            self._modal.close(modal)

        save.on_click(on_save)
        cancel.on_click(on_cancel)

    # ---------------------------------------------------------------- sessions
    def _on_start(self, event: viser.GuiEvent) -> None:
        if not self._mine(event):
            return
        action = "start the session"
        if not self._ready(self.session_message, action) or \
                not self._has_control(self.session_message, action, "session"):
            return
        if self.patient_id is None:
            self._refuse(self.session_message, action, "session", 422, "choose a patient first",
                         {"patient": None})
            return
        result = self._call(self.session_message, action, self._ctx.service.start_session,
                            self.patient_id)
        if result is not None:
            skipped = result.get("exercises_skipped") or []
            extra = ("" if not skipped else " Not loaded: " + "; ".join(
                f"{words.escape_markdown(s['name'])} ({words.escape_markdown(s['reason'])})" for s in skipped) + ".")
            self._say(self.session_message,
                      f"Session {result['id']} started. The arm moves to a still posture inside "
                      f"the patient's range and waits: play an exercise to begin.{extra}")
            with self._lock:
                self.ended = None
                self._show_links()

    def _on_end(self, event: viser.GuiEvent) -> None:
        if not self._mine(event):
            return
        action = "end the session"
        view = self._view
        session = view.session if view is not None else None
        if not self._has_control(self.session_message, action, "session"):
            return
        if session is None:
            self._refuse(self.session_message, action, "session", 409, "no session is running",
                         {})
            return
        result = self._call(self.session_message, action, self._ctx.service.end_session,
                            int(session["id"]))
        if result is not None:
            with self._lock:
                self.ended = (int(result["id"]), int(result["patient"]))
                self._say(self.session_message, f"Session {result['id']} ended; its report is "
                                                "being made (the link opens it when ready).")
                self._show_links()

    def _show_links(self) -> None:
        """The report of the picked patient's latest session (the one ended in this tab, or
        in any tab or over REST as the hub last read) and their progress page (which links
        every report of theirs)."""
        parts = []
        latest = None
        if self.ended is not None and self.ended[1] == self.patient_id:
            latest = self.ended[0]
        elif self._view is not None and self.patient_id is not None:
            latest = self._view.last_session.get(self.patient_id)
        if latest is not None:
            parts.append(_link("session", latest, words.REPORT_LINK))
        if self.patient_id is not None:
            parts.append(_link("patient", self.patient_id, words.PROGRESS_LINK))
        if not parts:
            set_if_changed(self.links, "visible", False)
            return
        content = f'<p style="margin:0.3em 0">{" &nbsp;·&nbsp; ".join(parts)}</p>'
        if self.links.content != content:
            self.links.content = content
        set_if_changed(self.links, "visible", True)

    # ---------------------------------------------------------------- exercises
    def _on_shape(self, event: viser.GuiEvent) -> None:
        if not self._mine(event):
            return
        with self._lock:
            self._show_shape_fields()

    def _show_shape_fields(self) -> None:
        line = self.shape.value == "line"
        set_if_changed(self.plane, "visible", not line)
        set_if_changed(self.tilt, "visible", not line and self.plane.value == "tilted")
        set_if_changed(self.direction, "visible", line)

    def form(self) -> ExerciseForm:
        """The design form as typed in this tab."""
        return ExerciseForm(shape=self.shape.value, size_cm=self.size.value,
                            centre_cm=self.centre.value, plane=self.plane.value,
                            tilt_deg=self.tilt.value, direction=self.direction.value,
                            period_s=self.design_period.value, name=self.name.value)

    def _on_build(self, event: viser.GuiEvent, *, preview: bool) -> None:
        if not self._mine(event):
            return
        action = "preview the exercise" if preview else "save the exercise"
        handle = self.design_message
        if not self._ready(handle, action):
            return
        if not preview and not self._has_control(handle, action, "exercise"):
            return
        if self.patient_id is None:
            self._refuse(handle, action, "exercise", 422, "choose a patient first: the exercise "
                         "is worked out for their range of motion", {"patient": None})
            return
        try:
            spec = parse_exercise_form(self.form())
        except FormError as exc:
            self._refuse(handle, action, "exercise", 422, exc.message, {"field": exc.field})
            return
        with self._lock:
            if self._building:
                self._say(handle, "Still working out the last one…")
                return
            self._building = True
            set_if_changed(self.preview_button, "disabled", True)
            set_if_changed(self.save_button, "disabled", True)
        self._say(handle, f"Working out **{words.escape_markdown(spec.name)}** for this patient…")
        patient_id = self.patient_id
        threading.Thread(target=self._build, args=(action, patient_id, spec, preview),
                         name=f"icpg-console-build-{self.tab.client_id}", daemon=True).start()

    def _build(self, action: str, patient_id: int, spec: Any, preview: bool) -> None:
        """Build thread: the service builds in its worker; the answer is drawn and shown."""
        try:
            answer = self._call(self.design_message, action, self._ctx.service.build_exercise,
                                patient_id, spec, preview=preview)
            with self._lock:
                if answer is None:
                    return
                if patient_id != self.patient_id:  # another patient was picked meanwhile
                    self._say(self.design_message, "")
                    return
                self.built = answer
                text = words.build_text(float(answer["t_min"]), float(answer["fit_error_mm"]),
                                        float(answer["period"]))
                if preview:
                    self.preview.show(answer["path"], label=f"preview: {spec.name}")
                    self._say(self.design_message,
                              f"Preview of **{words.escape_markdown(spec.name)}** (dashed purple in the 3D view, "
                              f"not saved). {text}")
                else:
                    self.preview.hide()
                    self._say(self.design_message,
                              f"Saved **{words.escape_markdown(spec.name)}** to the patient. {text}")
                    self._select_saved = spec.name
        finally:
            with self._lock:
                self._building = False
            if self._view is not None:
                self.sync(self._view)

    def saved_name(self) -> str:
        """The motion name of the saved exercise picked ("" when none is saved)."""
        return self._saved_names.get(self.saved.value, "")

    def _on_saved(self, event: viser.GuiEvent) -> None:
        if not self._mine(event):
            return
        with self._lock:
            self._fill_play_period()

    def _fill_play_period(self) -> None:
        view, patient = self._view, None
        if view is not None:
            patient = view.patient(self.patient_id)
        exercise = next((e for e in (patient or {}).get("exercises", [])
                         if e["name"] == self.saved_name()), None)
        if exercise is not None and exercise.get("period"):
            text = format_period(float(exercise["period"]))
            if self.play_period.value != text:
                self.play_period.value = text

    def _on_play(self, event: viser.GuiEvent) -> None:
        if not self._mine(event):
            return
        name = self.saved_name()
        action = f"play {words.display_name(name)}"
        handle = self.session_message
        if not self._has_control(handle, action, "command"):
            return
        if not name:
            self._refuse(handle, action, "command", 422, "save an exercise to the patient first",
                         {"motion": None})
            return
        view = self._view
        if view is not None and name not in view.playable:
            self._refuse(handle, action, "command", 409, "this exercise is loaded when the "
                         "patient's session starts: start the session first", {"motion": name})
            return
        period = parse_period(self.play_period.value)
        if period is None:
            self._refuse(handle, action, "command", 422, "the period must be a number of "
                         f"seconds, e.g. 8; {self.play_period.value.strip()!r} is not",
                         {"motion": name, "period": self.play_period.value})
            return
        self._unless_program(action, lambda: self._play(handle, action, name, period))

    def _play(self, handle: Any, action: str, name: str, period: float) -> None:
        c = self._ctx.controller
        if not self._inside_limits(handle, action, "command", {"motion": name}):
            return
        if self._call(handle, action, c.command, motion=name, period=period) is None:
            return
        if as_mapping(c.state()).get("held"):  # after a session starts the arm waits: go on
            if self._call(handle, action, c.resume) is None:
                return
        self._say(handle, f"Playing **{words.escape_markdown(words.display_name(name))}** at {period:g} s.")

    def _unless_program(self, action: str, go: Callable[[], Any]) -> None:
        """Run `go` now, or, while a program runs (the rehabilitation program or a session's
        sets), once the user says Yes to ending it (as the library controls ask)."""
        status = as_mapping(self._ctx.controller.program_status())
        if status.get("state") not in ("running", "paused"):
            go()
            return
        with self._lock:
            ask_to_end_program(self._client, action, go=go, keep=self._ctx.on_command,
                               mine=self._mine, slot=self._modal)

    def _inside_limits(self, handle: Any, action: str, kind: str, request: dict) -> bool:
        """Wait (in viser's callback thread, at most LIMITS_WAIT_S) while the arm moves inside
        new limits, as it does for a few seconds after a session starts: the service refuses
        motion until it is there. False (the refusal shown and recorded) if it is not by then."""
        state = as_mapping(self._ctx.controller.state())
        if not state.get("limits_pending"):
            return True
        self._say(handle, "The arm is moving into the patient's range first; it plays as soon as "
                          "it is there (a few seconds).")
        deadline = time.monotonic() + LIMITS_WAIT_S
        while time.monotonic() < deadline:
            time.sleep(0.1)
            if not as_mapping(self._ctx.controller.state()).get("limits_pending"):
                return True
        self._refuse(handle, action, kind, 409, f"the arm was not inside the patient's range "
                     f"after {LIMITS_WAIT_S:g} s; press Stop, then try again", request)
        return False

    def _on_sets(self, event: viser.GuiEvent) -> None:
        """Play the saved exercise picked as sets: N sets of R repetitions, a rest between."""
        if not self._mine(event):
            return
        from server.records import ExerciseSet

        name = self.saved_name()
        action = f"play {words.display_name(name)} as sets"
        handle = self.session_message
        if not self._has_control(handle, action, "program"):
            return
        if not name:
            self._refuse(handle, action, "program", 422, "save an exercise to the patient first",
                         {"motion": None})
            return
        view = self._view
        session = view.session if view is not None else None
        if session is None:
            self._refuse(handle, action, "program", 409, "sets are played in a session: start "
                         "the session first", {"motion": name})
            return
        try:
            period = parse_number(self.play_period.value, words.PLAY_PERIOD_LABEL, "s")
            count = _whole(self.sets_count.value, words.SETS_COUNT_LABEL, 1, 100)
            repetitions = _whole(self.sets_repetitions.value, words.SETS_REPETITIONS_LABEL, 1, 10000)
            rest = parse_number(self.sets_rest.value, words.SETS_REST_LABEL, "s")
            if not 0 <= rest <= 3600:
                raise FormError(words.SETS_REST_LABEL, f"must be 0 to 3600 s, got {rest:g}")
            sets = [ExerciseSet(exercise=name, period=period, repetitions=repetitions)] * count
        except FormError as exc:
            self._refuse(handle, action, "program", 422, exc.message, {"field": exc.field})
            return
        except ValueError as exc:  # the set's own checks (pydantic)
            self._refuse(handle, action, "program", 422, " ".join(str(exc).split())[:300],
                         {"motion": name})
            return
        def go() -> None:
            if not self._inside_limits(handle, action, "program", {"motion": name}):
                return
            result = self._call(handle, action, self._ctx.service.run_sets, int(session["id"]),
                                sets, rest_s=rest)
            if result is not None:
                self._say(handle, f"Playing **{words.escape_markdown(words.display_name(name))}**: "
                                  f"{count} set{'s' if count != 1 else ''} of {repetitions} "
                                  f"repetitions at {period:g} s, {rest:g} s rest between.")

        self._unless_program(action, go)

    # ---------------------------------------------------------------- records -> page
    def sync(self, view: TherapyView) -> None:
        """Show the records (and the lock) in this tab's inputs; no action is taken."""
        with self._lock:
            self._view = view
            self._sync_patient(view)
            self._sync_session(view)

    def _sync_patient(self, view: TherapyView, force: bool = False) -> None:
        holds = self._ctx.lock.holds(self.tab)
        if not view.started and view.waiting_s > START_PATIENCE_S:
            status = ("**The patient records did not start** (the service's log says why); the "
                      "rest of the console works.")
        elif not view.started:
            status = "The patient records are starting…"
        elif view.error:
            status = f"**The patient records cannot be read now:** {words.escape_markdown(view.error)}"
        elif not view.patients:
            status = "No patient yet: press **New patient**."
        else:
            status = ""
        self._say(self.patient_status, status)
        running = view.session
        if self.patient_id is None and running is not None:
            self.patient_id = int(running["patient"])  # a session runs: show its patient
        by_display = {_patient_display(p): int(p["id"]) for p in view.patients}
        if self.patient_id not in by_display.values():
            self.patient_id = None
        options = (words.NO_PATIENT, *by_display)
        if tuple(self.patient.options) != options:
            self.patient.options = options
        self._by_display = by_display
        shown = next((d for d, i in by_display.items() if i == self.patient_id), words.NO_PATIENT)
        if self.patient.value != shown:
            self.patient.value = shown
        patient = view.patient(self.patient_id)
        if patient is None:
            set_if_changed(self.patient_text, "visible", False)
        else:
            text = _patient_text(patient, self._ctx.joint_labels)
            if self.patient_text.content != text:
                self.patient_text.content = text
            set_if_changed(self.patient_text, "visible", True)
        ready = view.started and not view.error
        set_if_changed(self.patient, "disabled", not ready)
        set_if_changed(self.new_button, "disabled", not (ready and holds))
        set_if_changed(self.edit_button, "disabled", not (ready and holds and patient is not None))
        building = self._building
        set_if_changed(self.preview_button, "disabled", not (ready and patient is not None) or building)
        set_if_changed(self.save_button, "disabled", not (ready and holds and patient is not None) or building)
        exercises = [e["name"] for e in (patient or {}).get("exercises", [])]
        options = tuple(words.display_name(n) for n in exercises) or (words.NONE_SAVED,)
        if tuple(self.saved.options) != options:
            self.saved.options = options
            force = True
        self._saved_names = {words.display_name(n): n for n in exercises}
        if self._select_saved in exercises:
            if self.saved_name() != self._select_saved:
                self.saved.value = words.display_name(self._select_saved)
                force = True
            self._select_saved = None
        if force:
            self._fill_play_period()
        set_if_changed(self.saved, "disabled", not exercises)
        set_if_changed(self.play_period, "disabled", not (exercises and holds))
        set_if_changed(self.play_button, "disabled", not (exercises and holds))
        if self.sets_folder is not None:
            set_if_changed(self.sets_button, "disabled",
                 not (exercises and holds and view.session is not None))
        self._show_shape_fields()

    def _sync_session(self, view: TherapyView) -> None:
        holds = self._ctx.lock.holds(self.tab)
        session = view.session
        if session is not None:
            patient = view.patient(int(session["patient"]))
            code = words.escape_markdown(patient["code"]) if patient else str(session["patient"])
            elapsed = words.elapsed_text(time.time() - float(session["started"]))
            text = (f"**Session {session['id']} running** for patient **{code}**: {elapsed} "
                    f"(min:s) so far.")
        elif not view.started:
            text = "The session records are starting…"
        else:
            text = "No session is running."
        if self.session_text.content != text:
            self.session_text.content = text
        set_if_changed(self.start_button, "visible", session is None)
        set_if_changed(self.end_button, "visible", session is not None)
        set_if_changed(self.start_button, "disabled",
             not (view.started and holds and self.patient_id is not None))
        set_if_changed(self.end_button, "disabled", not holds)
        self._show_links()

    def close(self) -> None:
        """Forget a window still open (the tab went away)."""
        self._modal.modal = None


# ==================================================================== reports
def report_page(service: Any, kind: str, ident: int, command_error: type[Exception]) -> ReportPage:
    """A report page for the console's gate (`web.auth.ReportPage`): kind "session" (the
    session's report, figures inline), "recording" (its CSV file) or "patient" (the patient's
    progress). Links inside point to the console's own report paths. A refusal of the service
    is its status with the message as a short page; 503 while the service starts."""
    if service is None or not getattr(service, "started", False):
        return _message_page(503, "The patient records are starting",
                             "The patient records are starting; this page reloads by itself.",
                             refresh=True)
    try:
        if kind == "session":
            status, page = service.report_html(ident, inline=True)
            page = page.replace('href="recording.csv"',
                                f'href="/icpg/report/session/{ident}/recording.csv"')
            return ReportPage(status, page.encode("utf-8"))
        if kind == "patient":
            page = service.patient_report(ident, inline=True)
            page = re.sub(r'href="\.\./\.\./sessions/([0-9]+)/report"',
                          r'href="/icpg/report/session/\1"', page)
            return ReportPage(200, page.encode("utf-8"))
        if kind == "recording":
            path, size = service.recording_file(ident)
            if size > MAX_CSV_BYTES:
                return _message_page(409, "Recording too large", (
                    f"The recording of session {ident} is {size / 1e6:.0f} MB, more than the "
                    f"console serves ({MAX_CSV_BYTES / 1e6:.0f} MB): download it from the REST API, "
                    f"GET /api/sessions/{ident}/recording.csv with the token."))
            with open(path, "rb") as handle:
                body = handle.read(size)
            return ReportPage(200, body, "text/csv; charset=utf-8",
                              file_name=f"session-{ident}-recording.csv")
    except command_error as exc:
        status = int(getattr(exc, "status_code", 404))
        return _message_page(status, "Not available", getattr(exc, "message", str(exc)))
    return _message_page(404, "Not found", f"no report of kind {kind!r}")


def _message_page(status: int, title: str, text: str, refresh: bool = False) -> ReportPage:
    meta = '<meta http-equiv="refresh" content="2">' if refresh else ""
    page = (f'<!doctype html><html lang="en"><head><meta charset="utf-8">{meta}'
            f"<title>{html.escape(title)}</title></head><body><p>{html.escape(text)}</p>"
            "</body></html>")
    return ReportPage(status, page.encode("utf-8"))


# ==================================================================== words
def _whole(text: str, field: str, low: int, high: int) -> int:
    """A whole number typed into `field`, from `low` to `high`; FormError otherwise."""
    value = parse_number(text, field)
    if value != int(value) or not low <= value <= high:
        raise FormError(field, f"must be a whole number from {low} to {high}, got {str(text).strip()!r}")
    return int(value)


def _patient_display(patient: dict) -> str:
    return str(patient["code"])


def _patient_text(patient: dict, labels: list[str]) -> str:
    """The patient picked, in short: notes, range per joint (deg), top speed, exercises."""
    ranges, speed = limits_text(patient["limits"])
    rows = ", ".join(f"{label} {text}" for label, text in zip(labels, ranges))
    notes = f"{words.escape_markdown(patient['notes'])}<br/>" if patient.get("notes") else ""
    count = len(patient.get("exercises") or [])
    running = f"<br/>Session {patient['session']} running." if patient.get("session") else ""
    return (f"{notes}<small>Range (deg): {rows}; top speed {speed} deg/s. {count} saved "
            f"exercise{'s' if count != 1 else ''}.</small>{running}")


def _link(kind: str, ident: int, text: str) -> str:
    href = REPORT_LINK_PATTERN.format(kind=kind, id=int(ident))
    return (f'<a href="{href}" target="_blank" rel="noopener" '
            f'data-icpg-link="{kind}">{html.escape(text)}</a>')


def _not_done(action: str, message: str) -> str:
    return f"**Not done: {action}.** {words.escape_markdown(message)}"


__all__ = ["TherapyContext", "TherapyHub", "TherapyPanel", "TherapyView", "report_page"]
