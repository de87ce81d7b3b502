"""A tab's Session folder: start and end the picked patient's session, play their saved exercises.

A session is started for the patient picked, with the goal typed beside Start (optional, one
line: shown in the running session's line and on top of its report), and ended (its id, running
time and goal are shown); then
"Open the report" and "Patient's progress" open the pages the console serves itself
(`web.therapy_reports`). "Play" plays a saved exercise at the period typed; "Sets" (when the
service has `run_sets`) plays it as N sets of R repetitions with a rest between, in the session.
"""

from __future__ import annotations

import time

import viser

from web import words
from web.periods import format_period, parse_period
from web.state_view import as_mapping
from web.therapy_form import FormError, goal_from_form, parse_number
from web.therapy_hub import TherapyView
from web.therapy_reports import report_links
from web.therapy_tab import TherapyTab
from web.widgets import set_if_changed


class SessionFolder:
    """The Session folder of one tab (built inside the open GUI folder)."""

    def __init__(self, t: TherapyTab) -> None:
        self._t = t
        self.ended: tuple[int, int] | None = None  # (session id, patient id) ended in this tab
        self.select_saved: str | None = None  # a saved exercise to pick once it is listed
        self._saved_names: dict[str, str] = {}  # shown name -> motion name
        gui = t.client.gui
        self.session_text = gui.add_markdown("No session is running.")
        self.goal = gui.add_text(words.GOAL_LABEL, "", hint=words.GOAL_HINT)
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
        self.sets_folder: viser.GuiFolderHandle | None = None
        if callable(getattr(t.ctx.service, "run_sets", None)):
            with gui.add_folder(words.SETS_FOLDER, expand_by_default=False) as self.sets_folder:
                self.sets_count = gui.add_text(words.SETS_COUNT_LABEL, "3")
                self.sets_repetitions = gui.add_text(words.SETS_REPETITIONS_LABEL, "10")
                self.sets_rest = gui.add_text(words.SETS_REST_LABEL, "20",
                                              hint=words.SETS_REST_HINT)
                self.sets_button = gui.add_button(words.SETS_LABEL, color="green",
                                                  hint=words.SETS_HINT, disabled=True)
        self.session_message = gui.add_markdown("", visible=False)
        self.links = gui.add_html("", visible=False)
        self.start_button.on_click(self._on_start)
        self.end_button.on_click(self._on_end)
        self.saved.on_update(self._on_saved)
        self.play_button.on_click(self._on_play)
        if self.sets_folder is not None:
            self.sets_button.on_click(self._on_sets)

    # ---------------------------------------------------------------- sessions
    def _on_start(self, event: viser.GuiEvent) -> None:
        t = self._t
        if not t.mine(event):
            return
        action = "start the session"
        if not t.ready(self.session_message, action) or \
                not t.has_control(self.session_message, action, "session"):
            return
        if t.patient_id is None:
            t.refuse(self.session_message, action, "session", 422, "choose a patient first",
                     {"patient": None})
            return
        try:
            goal = goal_from_form(self.goal.value)
        except FormError as exc:
            t.refuse(self.session_message, action, "session", 422, exc.message,
                     {"field": exc.field})
            return
        result = t.call(self.session_message, action, t.ctx.service.start_session, t.patient_id,
                        goal=goal)
        if result is not None:
            self.goal.value = ""            # the next session's goal is typed afresh
            skipped = result.get("exercises_skipped") or []
            extra = ("" if not skipped else " Not loaded: " + "; ".join(
                f"{words.escape_markdown(s['name'])} ({words.escape_markdown(s['reason'])})" for s in skipped) + ".")
            t.say(self.session_message,
                  f"Session {result['id']} started. The arm moves to a still posture inside "
                  f"the patient's range and waits: play an exercise to begin.{extra}")
            with t.lock:
                self.ended = None
                self.show_links()

    def _on_end(self, event: viser.GuiEvent) -> None:
        t = self._t
        if not t.mine(event):
            return
        action = "end the session"
        view = t.view
        session = view.session if view is not None else None
        if not t.has_control(self.session_message, action, "session"):
            return
        if session is None:
            t.refuse(self.session_message, action, "session", 409, "no session is running", {})
            return
        result = t.call(self.session_message, action, t.ctx.service.end_session,
                        int(session["id"]))
        if result is not None:
            with t.lock:
                self.ended = (int(result["id"]), int(result["patient"]))
                t.say(self.session_message, f"Session {result['id']} ended; its report is "
                                            "being made (the link opens it when ready).")
                self.show_links()

    def show_links(self) -> None:
        """The report of the picked patient's latest session (the one ended in this tab, or
        in any tab or over REST as the hub last read) and their progress page (which links
        every report of theirs)."""
        t = self._t
        links: list[tuple[str, int, str]] = []
        latest = None
        if self.ended is not None and self.ended[1] == t.patient_id:
            latest = self.ended[0]
        elif t.view is not None and t.patient_id is not None:
            latest = t.view.last_session.get(t.patient_id)
        if latest is not None:
            links.append(("session", latest, words.REPORT_LINK))
        if t.patient_id is not None:
            links.append(("patient", t.patient_id, words.PROGRESS_LINK))
        if not links:
            set_if_changed(self.links, "visible", False)
            return
        content = report_links(links)
        if self.links.content != content:
            self.links.content = content
        set_if_changed(self.links, "visible", True)

    # ---------------------------------------------------------------- saved exercises
    def saved_name(self) -> str:
        """The motion name of the saved exercise picked ("" when none is saved)."""
        return self._saved_names.get(self.saved.value, "")

    def _on_saved(self, event: viser.GuiEvent) -> None:
        if not self._t.mine(event):
            return
        with self._t.lock:
            self._fill_play_period()

    def _fill_play_period(self) -> None:
        t = self._t
        patient = t.view.patient(t.patient_id) if t.view is not None else None
        exercise = next((e for e in (patient or {}).get("exercises", [])
                         if e["name"] == self.saved_name()), None)
        if exercise is not None and exercise.get("period"):
            text = format_period(float(exercise["period"]))
            if self.play_period.value != text:
                self.play_period.value = text

    def _can_play(self, name: str, action: str, kind: str) -> bool:
        """This tab holds control and a saved exercise (`name`) is picked; else the refusal is
        shown and recorded as a `kind` request."""
        t, handle = self._t, self.session_message
        if not t.has_control(handle, action, kind):
            return False
        if not name:
            t.refuse(handle, action, kind, 422, "save an exercise to the patient first",
                     {"motion": None})
            return False
        return True

    def _on_play(self, event: viser.GuiEvent) -> None:
        t = self._t
        if not t.mine(event):
            return
        name = self.saved_name()
        action = f"play {words.display_name(name)}"
        handle = self.session_message
        if not self._can_play(name, action, "command"):
            return
        view = t.view
        if view is not None and name not in view.playable:
            t.refuse(handle, action, "command", 409, "this exercise is loaded when the "
                     "patient's session starts: start the session first", {"motion": name})
            return
        period = parse_period(self.play_period.value)
        if period is None:
            t.refuse(handle, action, "command", 422, "the period must be a number of "
                     f"seconds, e.g. 8; {self.play_period.value.strip()!r} is not",
                     {"motion": name, "period": self.play_period.value})
            return
        t.unless_program(action, lambda: self._play(action, name, period))

    def _play(self, action: str, name: str, period: float) -> None:
        t, handle = self._t, self.session_message
        c = t.ctx.controller
        if not t.inside_limits(handle, action, "command", {"motion": name}):
            return
        if t.call(handle, action, c.command, motion=name, period=period) is None:
            return
        if as_mapping(c.state()).get("held"):  # after a session starts the arm waits: go on
            if t.call(handle, action, c.resume) is None:
                return
        t.say(handle, f"Playing **{words.escape_markdown(words.display_name(name))}** at {period:g} s.")

    def _on_sets(self, event: viser.GuiEvent) -> None:
        """Play the saved exercise picked as sets: N sets of R repetitions, a rest between."""
        t = self._t
        if not t.mine(event):
            return
        from server.records import ExerciseSet

        name = self.saved_name()
        action = f"play {words.display_name(name)} as sets"
        handle = self.session_message
        if not self._can_play(name, action, "program"):
            return
        view = t.view
        session = view.session if view is not None else None
        if session is None:
            t.refuse(handle, action, "program", 409, "sets are played in a session: start "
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
            t.refuse(handle, action, "program", 422, exc.message, {"field": exc.field})
            return
        except ValueError as exc:  # the set's own checks (pydantic)
            t.refuse(handle, action, "program", 422, " ".join(str(exc).split())[:300],
                     {"motion": name})
            return

        def go() -> None:
            if not t.inside_limits(handle, action, "program", {"motion": name}):
                return
            result = t.call(handle, action, t.ctx.service.run_sets, int(session["id"]),
                            sets, rest_s=rest)
            if result is not None:
                t.say(handle, f"Started **{words.escape_markdown(words.display_name(name))}**: "
                              f"{count} set{'s' if count != 1 else ''} of {repetitions} "
                              f"repetitions at {period:g} s, {rest:g} s rest between.")

        t.unless_program(action, go)

    # ---------------------------------------------------------------- records -> page
    def sync_saved(self, view: TherapyView, patient: dict | None, holds: bool,
                   force: bool) -> None:
        """The picked patient's saved exercises in the list (`force`: fill in the period of the
        one picked even if the list did not change); Play with control, Sets in a session too."""
        exercises = [e["name"] for e in (patient or {}).get("exercises", [])]
        options = tuple(words.display_name(n) for n in exercises) or (words.NONE_SAVED,)
        if tuple(self.saved.options) != options:
            self.saved.options = options
            force = True
        self._saved_names = {words.display_name(n): n for n in exercises}
        if self.select_saved in exercises:
            if self.saved_name() != self.select_saved:
                self.saved.value = words.display_name(self.select_saved)
                force = True
            self.select_saved = None
        if force:
            self._fill_play_period()
        set_if_changed(self.saved, "disabled", not exercises)
        set_if_changed(self.play_period, "disabled", not (exercises and holds))
        set_if_changed(self.play_button, "disabled", not (exercises and holds))
        if self.sets_folder is not None:
            set_if_changed(self.sets_button, "disabled",
                           not (exercises and holds and view.session is not None))

    def sync(self, view: TherapyView) -> None:
        """Show the running session (its patient, time so far and goal) and the buttons (and the
        goal field, which goes with Start) that apply."""
        t = self._t
        holds = t.ctx.lock.holds(t.tab)
        session = view.session
        if session is not None:
            patient = view.patient(int(session["patient"]))
            code = words.escape_markdown(patient["code"]) if patient else str(session["patient"])
            progress = as_mapping(t.ctx.controller.program_status()).get("progress")
            # where the sets are, live (the runtime's count): also after a Stop
            where = str(progress["text"]) if isinstance(progress, dict) and progress.get("text") \
                else ""
            text = running_text(int(session["id"]), code,
                                time.time() - float(session["started"]), session.get("goal"),
                                where)
        elif not view.started:
            text = "The session records are starting…"
        else:
            text = "No session is running."
        if self.session_text.content != text:
            self.session_text.content = text
        can_start = view.started and holds and t.patient_id is not None
        for handle in (self.goal, self.start_button):     # the goal goes with the start
            set_if_changed(handle, "visible", session is None)
            set_if_changed(handle, "disabled", not can_start)
        set_if_changed(self.end_button, "visible", session is not None)
        set_if_changed(self.end_button, "disabled", not holds)
        self.show_links()


def running_text(session_id: int, code: str, elapsed_s: float, goal: str | None = None,
                 progress: str = "") -> str:
    """The running session's line (markdown): its id, the patient's `code` (markdown-escaped
    already), its time so far (`elapsed_s`, s, as min:s), its goal (when it has one) and where
    the sets are (`progress`, "" for none), each on a line of its own."""
    text = (f"**Session {session_id} running** for patient **{code}**: "
            f"{words.elapsed_text(elapsed_s)} (min:s) so far.")
    if goal:
        text += f"  \n{words.GOAL_SHOWN}: *{words.escape_markdown(goal)}*"
    if progress:
        text += f"  \n**{words.escape_markdown(progress)}**"
    return text


def _whole(text: str, field: str, low: int, high: int) -> int:
    """A whole number typed into `field`, from `low` to `high`; FormError otherwise."""
    value = parse_number(text, field)
    if value != int(value) or not low <= value <= high:
        raise FormError(field, f"must be a whole number from {low} to {high}, got {str(text).strip()!r}")
    return int(value)
