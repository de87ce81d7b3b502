"""The therapist's inputs: motion, period, mode, hold/resume, the rehabilitation program, errors.

Every input calls one `Controller` method; a refusal (`CommandError`) is shown in the error panel
and the input goes back to the value the service holds. Inputs are created on the viser server (not
per client), so every tab shows the same values; `sync(view)` writes the service's state into them.
"""

from __future__ import annotations

import logging
import math
import threading
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import viser

from web.state_view import StateView

log = logging.getLogger(__name__)

#: Labels the page shows; the browser tests find the inputs by these.
MOTION_LABEL = "Motion"
PERIOD_LABEL = "Period (s)"
PERIOD_SLIDER_LABEL = "Period slider"
MODE_LABEL = "Mode"
MODE_AOS = "AOS (orbital)"
MODE_AS = "AS (tracking)"
#: Periods are entered to this step (s); the slider starts at T_min rounded up to it.
PERIOD_STEP = 0.1


def display_name(name: str) -> str:
    """How a library motion name is shown in the dropdown: `vertical_circle` -> `vertical circle`."""
    return name.replace("_", " ")


def slider_bounds(t_min: float, nominal: float | None) -> tuple[float, float]:
    """(lowest, highest) period the slider offers, s.

    The lowest is T_min rounded up to the next multiple of PERIOD_STEP, strictly above T_min
    (a period equal to T_min reaches the velocity limit, which the CPG does not allow); the
    highest is 3 nominal periods, at least 30 s. Longer periods can still be typed in the number.
    """
    low = (math.floor(t_min / PERIOD_STEP + 1e-9) + 1) * PERIOD_STEP
    high = max(30.0, 3.0 * (nominal or 10.0))
    return round(low, 6), round(max(high, low + PERIOD_STEP), 6)


@dataclass(frozen=True)
class MotionInfo:
    """What the controls need to know about one library motion. Times in s."""

    name: str
    periodic: bool
    t_min: float
    nominal_period: float | None


class ErrorPanel:
    """A markdown panel that shows the last refusal, hidden while there is none."""

    def __init__(self, gui: viser.GuiApi) -> None:
        self._panel = gui.add_markdown("", visible=False)
        self.text = ""

    def show(self, action: str, status_code: int | None, message: str, detail: Any = None) -> None:
        """Show that `action` was refused with `message` (and the HTTP-style status code)."""
        code = f" ({status_code})" if status_code is not None else ""
        lines = [f"**Refused{code}: {action}**", "", message]
        if isinstance(detail, dict) and detail:
            shown = ", ".join(f"{k} = {v}" for k, v in detail.items() if k != "message")
            if shown:
                lines += ["", f"<small>{shown}</small>"]
        self.text = "\n".join(lines)
        self._panel.content = self.text
        self._panel.visible = True

    def clear(self) -> None:
        """Hide the panel (after a command from the page was accepted)."""
        if self.text:
            self.text = ""
            self._panel.visible = False
            self._panel.content = ""


class ControlPanel:
    """Builds the inputs and routes them to the controller.

    Args:
        gui: the viser server's GUI (shared by every tab).
        controller: a `server.controller.Controller`.
        motions: the library's motions, in library order.
        aos_gamma: the gamma that "AOS" sets (the robot's default phase gain, > 0).
        command_error: the `CommandError` class whose instances are refusals.
        program: the entries "Run rehabilitation program" starts (`start_program`'s format).
        on_accepted: called after any accepted command from the page (the console re-syncs).
    """

    def __init__(self, gui: viser.GuiApi, controller: Any, motions: list[MotionInfo], *,
                 aos_gamma: float, command_error: type[Exception],
                 program: list[dict], on_accepted: Callable[[], None]) -> None:
        if not motions:
            raise ValueError("the motion library is empty; the console needs at least one motion")
        self._controller = controller
        self._motions = {m.name: m for m in motions}
        self._by_display = {display_name(m.name): m.name for m in motions}
        self._aos_gamma = float(aos_gamma)
        self._command_error = command_error
        self._program = program
        self._on_accepted = on_accepted
        self._lock = threading.Lock()  # one page command at a time, then a sync
        self._last_view: StateView | None = None

        self.errors = ErrorPanel(gui)
        with gui.add_folder("Therapy"):
            first = motions[0]
            self.motion = gui.add_dropdown(MOTION_LABEL, tuple(self._by_display),
                                           initial_value=display_name(first.name))
            self.t_min_text = gui.add_markdown("")
            low, high = slider_bounds(first.t_min, first.nominal_period)
            initial = first.nominal_period or low
            # No `min` on the number: a period below T_min goes to the controller, which refuses
            # it with its reason, so the page shows the same refusal REST would get.
            self.period = gui.add_number(PERIOD_LABEL, initial_value=float(initial),
                                         step=PERIOD_STEP)
            self.period_slider = gui.add_slider(PERIOD_SLIDER_LABEL, min=low, max=high,
                                                step=PERIOD_STEP,
                                                initial_value=min(max(initial, low), high))
            self.mode = gui.add_dropdown(MODE_LABEL, (MODE_AOS, MODE_AS), initial_value=MODE_AOS)
        with gui.add_folder("Run"):
            self.status_text = gui.add_markdown("")
            self.hold_button = gui.add_button("Hold", color="orange")
            self.resume_button = gui.add_button("Resume", color="green")
            self.program_button = gui.add_button("Run rehabilitation program")
            self.cancel_button = gui.add_button("Cancel program", visible=False)
            self.program_progress = gui.add_progress_bar(0.0, visible=False)
            self.program_text = gui.add_markdown("", visible=False)

        self.motion.on_update(self._on_motion)
        self.period.on_update(self._on_period_number)
        self.period_slider.on_update(self._on_period_slider)
        self.mode.on_update(self._on_mode)
        self.hold_button.on_click(lambda event: self._run("hold", event, self._controller.hold))
        self.resume_button.on_click(
            lambda event: self._run("resume", event, self._controller.resume))
        self.program_button.on_click(
            lambda event: self._run("run the rehabilitation program", event,
                                    self._controller.start_program, list(self._program)))
        self.cancel_button.on_click(
            lambda event: self._run("cancel the program", event, self._controller.cancel_program))

    # -- page -> controller --------------------------------------------------------------
    @staticmethod
    def _client(event: viser.GuiEvent) -> str:
        return f"console/{event.client_id}"

    def _run(self, action: str, event: viser.GuiEvent, method: Callable[..., Any],
             *args: Any, **kwargs: Any) -> bool:
        """Call a controller method for a page event; show a refusal; re-sync. True if accepted.

        Events with no client come from the console itself writing an input (`sync`): ignored.
        """
        if event.client is None:
            return False
        with self._lock:
            try:
                method(*args, client=self._client(event), **kwargs)
            except self._command_error as exc:
                self.errors.show(action, getattr(exc, "status_code", None),
                                 getattr(exc, "message", str(exc)), getattr(exc, "detail", None))
                accepted = False
            else:
                self.errors.clear()
                accepted = True
        self._on_accepted()  # also after a refusal: puts the inputs back to the service's values
        return accepted

    def _on_motion(self, event: viser.GuiEvent) -> None:
        name = self._by_display.get(self.motion.value, self.motion.value)
        self._run(f"switch to {self.motion.value}", event, self._controller.command, motion=name)

    def _on_period_number(self, event: viser.GuiEvent) -> None:
        self._set_period(event, float(self.period.value))

    def _on_period_slider(self, event: viser.GuiEvent) -> None:
        self._set_period(event, float(self.period_slider.value))

    def _set_period(self, event: viser.GuiEvent, period: float) -> None:
        self._run(f"set the period to {period:g} s", event, self._controller.command,
                  period=period)

    def _on_mode(self, event: viser.GuiEvent) -> None:
        gamma = 0.0 if self.mode.value == MODE_AS else self._aos_gamma
        self._run(f"set the mode to {self.mode.value} (gamma = {gamma:g})", event,
                  self._controller.set_mode, gamma)

    # -- controller -> page ----------------------------------------------------------------
    def sync(self, view: StateView) -> None:
        """Write the service's state into the inputs (no command is sent)."""
        self._last_view = view
        info = self._motions.get(view.motion)
        shown = display_name(view.motion)
        if shown in self._by_display and self.motion.value != shown:
            self.motion.value = shown
        if info is not None:
            low, high = slider_bounds(info.t_min, info.nominal_period)
            if info.periodic:
                self.t_min_text.content = (
                    f"T<sub>min</sub> = **{info.t_min:.2f} s** (shortest period within the "
                    f"velocity limits); nominal {info.nominal_period:g} s")
            else:
                self.t_min_text.content = "A constant posture: no period."
            if (self.period_slider.min, self.period_slider.max) != (low, high):
                self.period_slider.min = low
                self.period_slider.max = high
            self.period.disabled = not info.periodic
            self.period_slider.disabled = not info.periodic
        if view.period is not None:
            if self.period.value != round(view.period, 6):
                self.period.value = round(view.period, 6)
            on_slider = min(max(view.period, self.period_slider.min), self.period_slider.max)
            if abs(self.period_slider.value - on_slider) > 1e-9:
                self.period_slider.value = on_slider
        mode = MODE_AS if view.gamma == 0 else MODE_AOS
        if self.mode.value != mode:
            self.mode.value = mode
        self.hold_button.disabled = view.held
        self.resume_button.disabled = not view.held
        self.status_text.content = self._status_markdown(view)
        self._sync_program(view)

    @staticmethod
    def _status_markdown(view: StateView) -> str:
        run = "**held** (posture kept)" if view.held else "running"
        period = f"{view.period:.2f} s" if view.period is not None else "-"
        return (f"{display_name(view.motion)} · period {period} · gamma {view.gamma:g} · {run}")

    def _sync_program(self, view: StateView) -> None:
        program = view.program
        active = program["active"]
        self.program_button.visible = not active
        self.cancel_button.visible = active
        self.program_progress.visible = active
        if active:
            self.program_progress.value = round(100.0 * program["fraction"], 1)
        self.program_text.content = program["text"]
        self.program_text.visible = bool(program["text"])


def paper_rehabilitation_program(horizontal: str, vertical: str, centre: str) -> list[dict]:
    """The paper's rehabilitation timeline (scenarios.md, A) as program entries.

    Each entry is what `Controller.start_program` takes: {"t": s from the start, "motion": name,
    "period": s, or None for the posture}.
    """
    return [
        {"t": 0.0, "motion": horizontal, "period": 10.0},
        {"t": 26.0, "motion": horizontal, "period": 7.0},
        {"t": 48.0, "motion": vertical, "period": 7.0},
        {"t": 72.0, "motion": horizontal, "period": 15.0},
        {"t": 100.0, "motion": centre, "period": None},
    ]
