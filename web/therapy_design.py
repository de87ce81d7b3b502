"""A tab's "Design an exercise" folder: an exercise worked out live for the patient picked.

Shape, size (cm), centre (cm), plane and tilt (deg), line direction, period (s), name; "Preview"
builds it for the patient without saving and draws the path in this tab's 3D view
(`web.scene.PreviewPath`); "Save the exercise" builds it for real (the service saves it to the
patient and adds it to the motions), which needs the control lock. A build runs in its own thread
(the build itself in the service's worker process), never in viser's event loop or the console
thread.
"""

from __future__ import annotations

import threading
from collections.abc import Callable
from typing import TYPE_CHECKING

import viser

from web import words
from web.scene import PreviewPath
from web.therapy_form import ExerciseForm, FormError, parse_exercise_form
from web.therapy_tab import TherapyTab
from web.widgets import set_if_changed

if TYPE_CHECKING:
    from motions.exercises import Exercise

#: The design form's first values: a 7 cm circle in a plane tilted by 30 deg, 8 s a lap.
DEFAULT_FORM = ExerciseForm(shape="circle", size_cm="7", centre_cm="60, 0, 50", plane="tilted",
                            tilt_deg="30", direction="side to side", period_s="8", name="")


class DesignFolder:
    """The design folder of one tab (built inside the open GUI folder).

    Args:
        t: the tab's shared state. on_saved: called with the exercise's name once the service
            saved it (under `t.lock`). on_built: called after every build, saved or not.
    """

    def __init__(self, t: TherapyTab, on_saved: Callable[[str], None],
                 on_built: Callable[[], None]) -> None:
        self._t = t
        self._on_saved = on_saved
        self._on_built = on_built
        self.building = False
        self.built: dict | None = None  # the service's answer for the last exercise built here
        self.preview = PreviewPath(t.client.scene, others=t.ctx.scene_labels)
        gui = t.client.gui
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
        self.shape.on_update(self._on_shape)
        self.plane.on_update(self._on_shape)
        self.preview_button.on_click(lambda e: self._on_build(e, preview=True))
        self.save_button.on_click(lambda e: self._on_build(e, preview=False))

    def forget(self) -> None:
        """Another patient was picked: no preview, nothing built, no message."""
        self.preview.hide()
        self.built = None
        self._t.say(self.design_message, "")

    def _on_shape(self, event: viser.GuiEvent) -> None:
        if not self._t.mine(event):
            return
        with self._t.lock:
            self.show_shape_fields()

    def show_shape_fields(self) -> None:
        """The fields of the shape picked: a line has a direction, a curve a plane (and tilt)."""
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

    def sync(self, ready: bool, patient: dict | None, holds: bool) -> None:
        """Preview needs a patient picked, Save also control; neither while a build runs."""
        building = self.building
        set_if_changed(self.preview_button, "disabled", not (ready and patient is not None) or building)
        set_if_changed(self.save_button, "disabled", not (ready and holds and patient is not None) or building)

    def _on_build(self, event: viser.GuiEvent, *, preview: bool) -> None:
        t = self._t
        if not t.mine(event):
            return
        action = "preview the exercise" if preview else "save the exercise"
        handle = self.design_message
        if not t.ready(handle, action):
            return
        if not preview and not t.has_control(handle, action, "exercise"):
            return
        if t.patient_id is None:
            t.refuse(handle, action, "exercise", 422, "choose a patient first: the exercise "
                     "is worked out for their range of motion", {"patient": None})
            return
        try:
            spec = parse_exercise_form(self.form())
        except FormError as exc:
            t.refuse(handle, action, "exercise", 422, exc.message, {"field": exc.field})
            return
        with t.lock:
            if self.building:
                t.say(handle, "Still working out the last one…")
                return
            self.building = True
            set_if_changed(self.preview_button, "disabled", True)
            set_if_changed(self.save_button, "disabled", True)
        t.say(handle, f"Working out **{words.escape_markdown(spec.name)}** for this patient…")
        patient_id = t.patient_id
        threading.Thread(target=self._build, args=(action, patient_id, spec, preview),
                         name=f"icpg-console-build-{t.tab.client_id}", daemon=True).start()

    def _build(self, action: str, patient_id: int, spec: Exercise, preview: bool) -> None:
        """Build thread: the service builds in its worker; the answer is drawn and shown."""
        t = self._t
        try:
            answer = t.call(self.design_message, action, t.ctx.service.build_exercise,
                            patient_id, spec, preview=preview, changes=not preview)
            with t.lock:
                if answer is None:
                    return
                if patient_id != t.patient_id:  # another patient was picked meanwhile
                    t.say(self.design_message, "")
                    return
                self.built = answer
                text = words.build_text(float(answer["t_min"]), float(answer["fit_error_mm"]),
                                        float(answer["period"]))
                if preview:  # the path and its line at once, sent now (not at viser's next window)
                    with t.client.atomic():
                        self.preview.show(answer["path"], label=f"preview: {spec.name}")
                        t.say(self.design_message,
                              f"Preview of **{words.escape_markdown(spec.name)}** (dashed purple in the 3D "
                              f"view, not saved). {text}")
                    t.client.flush()
                else:
                    self.preview.hide()
                    t.say(self.design_message,
                          f"Saved **{words.escape_markdown(spec.name)}** to the patient. {text}")
                    self._on_saved(spec.name)
        finally:
            with t.lock:
                self.building = False
            self._on_built()
