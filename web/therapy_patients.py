"""A tab's Patient folder: pick a patient, create one or edit the one picked.

The window of a new or edited patient has the code, notes, the patient's reach (a start point
set where the hand is, how far the hand may go each way in cm, a top hand speed in cm/s) and,
folded under "Engineer: joint ranges", one range per joint in degrees and a top speed in deg/s
(read by `web.therapy_form`). Saving calls the therapy service's `create_patient` or
`update_patient` (which needs the control lock) with what changed: a new reach (the service
derives the joint ranges from it), joint ranges typed (kept as typed), or both.
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Callable
from dataclasses import dataclass

import viser

from server.therapy.reach import SIDES, reach_text
from web import words
from web.therapy_form import (FormError, ReachForm, clean_code, clean_notes, limits_from_form,
                              limits_text, point_text_cm, reach_form, reach_from_form,
                              robot_range_text)
from web.therapy_hub import TherapyView
from web.therapy_tab import TherapyTab, not_done
from web.widgets import set_if_changed

#: After this long without the service started, the panel says it did not start (s).
START_PATIENCE_S = 60.0


@dataclass(frozen=True)
class ReachInputs:
    """The reach's inputs of the patient form: the start point and its button, how far each
    way (one per side of `server.therapy.reach.SIDES`), the top hand speed."""

    start: viser.GuiTextHandle
    set_start: viser.GuiButtonHandle
    extents: tuple[viser.GuiTextHandle, ...]
    speed: viser.GuiTextHandle

    @classmethod
    def add(cls, gui: viser.GuiApi, shown: ReachForm) -> ReachInputs:
        """Add them to the open GUI container, showing `shown`."""
        start = gui.add_text(words.START_LABEL, shown.start_cm, hint=words.START_HINT)
        button = gui.add_button(words.SET_START_LABEL, hint=words.SET_START_HINT)
        extents = tuple(gui.add_text(words.EXTENT_LABELS[side], text, hint=words.EXTENT_HINT)
                        for side, text in zip(SIDES, shown.extents_cm))
        speed = gui.add_text(words.HAND_SPEED_LABEL, shown.top_speed_cm_s,
                             hint=words.HAND_SPEED_HINT)
        return cls(start, button, extents, speed)

    def typed(self) -> ReachForm:
        return ReachForm(self.start.value, tuple(e.value for e in self.extents), self.speed.value)


class PatientFolder:
    """The Patient folder of one tab (built inside the open GUI folder).

    Args:
        t: the tab's shared state. on_pick: called (under `t.lock`) once the user picked another
            patient. on_saved: called (under `t.lock`) once a patient saved here is in `t.view`.
    """

    def __init__(self, t: TherapyTab, on_pick: Callable[[], None],
                 on_saved: Callable[[], None]) -> None:
        self._t = t
        self._on_pick = on_pick
        self._on_saved = on_saved
        self._by_display: dict[str, int] = {}
        gui = t.client.gui
        self.patient_status = gui.add_markdown("The patient records are starting…")
        self.patient = gui.add_dropdown(words.PATIENT_LABEL, (words.NO_PATIENT,),
                                        initial_value=words.NO_PATIENT, hint=words.PATIENT_HINT)
        self.patient_text = gui.add_markdown("", visible=False)
        self.new_button = gui.add_button(words.NEW_PATIENT_LABEL)
        self.edit_button = gui.add_button(words.EDIT_PATIENT_LABEL, disabled=True)
        self.patient_message = gui.add_markdown("", visible=False)
        self.patient.on_update(self._on_patient)
        self.new_button.on_click(lambda e: self._open_form(e, new=True))
        self.edit_button.on_click(lambda e: self._open_form(e, new=False))

    def _on_patient(self, event: viser.GuiEvent) -> None:
        t = self._t
        if not t.mine(event):
            return
        with t.lock:
            t.patient_id = self._by_display.get(self.patient.value)
            t.say(self.patient_message, "")
            self._on_pick()

    def _open_form(self, event: viser.GuiEvent, *, new: bool) -> None:
        t = self._t
        if not t.mine(event):
            return
        action = "create a patient" if new else "edit the patient"
        if not t.ready(self.patient_message, action) or \
                not t.has_control(self.patient_message, action, "patient"):
            return
        view = t.view
        patient = None if new or view is None else view.patient(t.patient_id)
        if not new and patient is None:
            t.say(self.patient_message, not_done(action, "choose a patient first"))
            return
        gui = t.client.gui
        lim = t.ctx.robot_limits
        if patient is None:
            ranges = [robot_range_text(lo, hi) for lo, hi in zip(lim.lower, lim.upper)]
            speed = words.degrees_text(math.degrees(min(float(v) for v in lim.max_velocity)))
        else:
            ranges, speed = limits_text(patient["limits"])
        shown = (list(ranges), speed)
        shown_reach = reach_form(None if patient is None else patient.get("reach"))
        modal = t.modal.open(
            lambda: gui.add_modal("New patient" if new else f"Edit patient {patient['code']}"))
        with modal:
            code = gui.add_text(words.CODE_LABEL, "" if new else patient["code"], hint=words.CODE_HINT)
            notes = gui.add_text(words.NOTES_LABEL, "" if new else patient["notes"],
                                 multiline=True, hint=words.NOTES_HINT)
            gui.add_markdown(words.REACH_INTRO)
            reach_inputs = ReachInputs.add(gui, shown_reach)
            with gui.add_folder(words.ENGINEER_RANGES_FOLDER, expand_by_default=False):
                range_inputs = [gui.add_text(f"{label}{words.RANGE_SUFFIX}", text,
                                             hint=words.RANGE_HINT)
                                for label, text in zip(t.ctx.joint_labels, ranges)]
                speed_input = gui.add_text(words.SPEED_LABEL, speed, hint=words.SPEED_HINT)
            message = gui.add_markdown("", visible=False)
            save = gui.add_button(words.SAVE_PATIENT_LABEL, color="green")
            cancel = gui.add_button(words.CANCEL_LABEL)

        def on_set_start(e: viser.GuiEvent) -> None:
            if not t.mine(e):
                return
            frame = t.ctx.controller.latest()
            if frame is None or frame.status == "dead":
                t.say(message, not_done("set the start point", "the arm's position is not "
                                                               "known now; try again in a moment"))
                return
            reach_inputs.start.value = point_text_cm(frame.ee)
            t.say(message, "")

        def on_save(e: viser.GuiEvent) -> None:
            if not t.mine(e):
                return
            if not t.has_control(message, action, "patient"):
                return
            typed = ([r.value for r in range_inputs], speed_input.value)
            typed_reach = reach_inputs.typed()
            try:
                code_text = clean_code(code.value)
                notes_text = clean_notes(notes.value)
                reach = reach_from_form(typed_reach) if new or typed_reach != shown_reach else None
                drop_reach = not new and reach is None and typed_reach != shown_reach
                limits = None
                if typed != shown or (new and reach is None):
                    limits = limits_from_form(typed[0], typed[1], lim, t.ctx.joint_labels)
            except FormError as exc:
                t.refuse(message, action, "patient", 422, exc.message, {"field": exc.field})
                return
            if new:
                result = t.call(message, action, t.ctx.service.create_patient,
                                code_text, notes_text, limits, reach=reach)
            else:
                result = t.call(message, action, t.ctx.service.update_patient,
                                patient["id"], code=code_text if code_text != patient["code"] else None,
                                notes=notes_text if notes_text != patient["notes"] else None,
                                limits=limits, reach=reach,
                                drop_reach=drop_reach and patient.get("reach") is not None)
            if result is None:
                return
            with t.lock:
                t.modal.close(modal)
                t.patient_id = int(result["id"])
                t.say(self.patient_message, f"Saved: patient **{words.escape_markdown(result['code'])}**.")
                # show it now, before the hub's next read
                patients = [p for p in (t.view.patients if t.view else ())
                            if p["id"] != result["id"]] + [result]
                if t.view is not None:
                    t.view = dataclasses.replace(t.view, patients=tuple(patients))
                    self._on_saved()

        def on_cancel(e: viser.GuiEvent) -> None:
            if not t.mine(e):
                return
            t.modal.close(modal)

        reach_inputs.set_start.on_click(on_set_start)
        save.on_click(on_save)
        cancel.on_click(on_cancel)

    def sync(self, view: TherapyView, holds: bool) -> dict | None:
        """Show the records' patients and the one picked (`holds`: this tab has control);
        returns the patient picked (None for none)."""
        t = self._t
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
        t.say(self.patient_status, status)
        running = view.session
        if t.patient_id is None and running is not None:
            t.patient_id = int(running["patient"])  # a session runs: show its patient
        by_display = {str(p["code"]): int(p["id"]) for p in view.patients}
        if t.patient_id not in by_display.values():
            t.patient_id = None
        options = (words.NO_PATIENT, *by_display)
        if tuple(self.patient.options) != options:
            self.patient.options = options
        self._by_display = by_display
        shown = next((d for d, i in by_display.items() if i == t.patient_id), words.NO_PATIENT)
        if self.patient.value != shown:
            self.patient.value = shown
        patient = view.patient(t.patient_id)
        if patient is None:
            set_if_changed(self.patient_text, "visible", False)
        else:
            text = patient_text(patient, t.ctx.joint_labels)
            if self.patient_text.content != text:
                self.patient_text.content = text
            set_if_changed(self.patient_text, "visible", True)
        ready = view.started and not view.error
        set_if_changed(self.patient, "disabled", not ready)
        set_if_changed(self.new_button, "disabled", not (ready and holds))
        set_if_changed(self.edit_button, "disabled", not (ready and holds and patient is not None))
        return patient


def patient_text(patient: dict, labels: list[str]) -> str:
    """The patient picked, in short: notes, reach (cm, cm/s) when set, range per joint (deg),
    top speed, exercises."""
    ranges, speed = limits_text(patient["limits"])
    rows = ", ".join(f"{label} {text}" for label, text in zip(labels, ranges))
    notes = f"{words.escape_markdown(patient['notes'])}<br/>" if patient.get("notes") else ""
    reach = patient.get("reach")
    where = f"Reach: {reach_text(reach)}.<br/>" if reach is not None else ""
    count = len(patient.get("exercises") or [])
    running = f"<br/>Session {patient['session']} running." if patient.get("session") else ""
    return (f"{notes}{where}<small>Joint ranges (deg): {rows}; top speed {speed} deg/s. {count} "
            f"saved exercise{'s' if count != 1 else ''}.</small>{running}")
