"""The therapist's inputs: motion, period, mode, hold/resume, the rehabilitation program, errors.

Every input calls one `Controller` method; a refusal (`CommandError`) is shown in the error panel
and the input goes back to the value the service holds. Inputs are created on the viser server (not
per client), so every tab shows the same values; `sync(view)` writes the service's state into them.

The period number is a draft until it is committed (Enter, or the "Set period" button): viser
sends every keystroke, and "12" must not be sent as "1" first. The slider sends its value once a
drag has rested for SLIDER_SETTLE_S. `sync` writes an input only when the service's value changed
(or right after a command from the page), so it never overwrites a draft being typed.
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
SET_PERIOD_LABEL = "Set period"
#: Periods are entered to this step (s); the slider starts at T_min rounded up to it.
PERIOD_STEP = 0.1
#: A slider drag is sent once it has rested this long (s), not at every intermediate value.
SLIDER_SETTLE_S = 0.25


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
        on_command: called after every command from the page, accepted or refused (re-sync).
    """

    def __init__(self, gui: viser.GuiApi, controller: Any, motions: list[MotionInfo], *,
                 aos_gamma: float, command_error: type[Exception],
                 program: list[dict], on_command: Callable[[], None]) -> None:
        if not motions:
            raise ValueError("the motion library is empty; the console needs at least one motion")
        self._controller = controller
        self._motions = {m.name: m for m in motions}
        self._by_display = {display_name(m.name): m.name for m in motions}
        self._aos_gamma = float(aos_gamma)
        self._command_error = command_error
        self._program = program
        self._on_command = on_command
        self._lock = threading.Lock()  # one page command at a time, then a sync
        self._last_view: StateView | None = None
        self._force_sync = True  # write every input at the next sync
        self._slider_lock = threading.Lock()
        self._slider_pending: tuple[viser.GuiEvent, float] | None = None
        self._slider_timer: threading.Timer | None = None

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
            with gui.add_form(None) as self.period_form:
                self.period = gui.add_number(PERIOD_LABEL, initial_value=float(initial),
                                             step=PERIOD_STEP)
                self.set_period_button = gui.add_button(SET_PERIOD_LABEL)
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
        self.period_form.on_submit(self._on_period_number)  # Enter in the number
        self.set_period_button.on_click(self._on_period_number)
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
            except Exception as exc:  # noqa: BLE001 - a bug must still show on the page
                log.exception("console command %r failed", action)
                self.errors.show(action, None, f"the service failed: {exc!r}")
                accepted = False
            else:
                self.errors.clear()
                accepted = True
            self._force_sync = True  # also after a refusal: inputs go back to the service's values
        self._on_command()
        return accepted

    def _on_motion(self, event: viser.GuiEvent) -> None:
        name = self._by_display.get(self.motion.value, self.motion.value)
        self._run(f"switch to {self.motion.value}", event, self._controller.command, motion=name)

    def _on_period_number(self, event: viser.GuiEvent) -> None:
        self._set_period(event, float(self.period.value))

    def _on_period_slider(self, event: viser.GuiEvent) -> None:
        if event.client is None:
            return
        with self._slider_lock:
            self._slider_pending = (event, float(self.period_slider.value))
            if self._slider_timer is not None:
                self._slider_timer.cancel()
            self._slider_timer = threading.Timer(SLIDER_SETTLE_S, self._commit_slider)
            self._slider_timer.daemon = True
            self._slider_timer.start()

    def _commit_slider(self) -> None:
        with self._slider_lock:
            pending, self._slider_pending, self._slider_timer = self._slider_pending, None, None
        if pending is not None:
            self._set_period(*pending)

    def close(self) -> None:
        """Drop a slider value not yet sent."""
        with self._slider_lock:
            if self._slider_timer is not None:
                self._slider_timer.cancel()
            self._slider_pending, self._slider_timer = None, None

    def _set_period(self, event: viser.GuiEvent, period: float) -> None:
        self._run(f"set the period to {period:g} s", event, self._controller.command,
                  period=period)

    def _on_mode(self, event: viser.GuiEvent) -> None:
        gamma = 0.0 if self.mode.value == MODE_AS else self._aos_gamma
        self._run(f"set the mode to {self.mode.value} (gamma = {gamma:g})", event,
                  self._controller.set_mode, gamma)

    # -- controller -> page ----------------------------------------------------------------
    def sync(self, view: StateView) -> None:
        """Write the service's state into the inputs (no command is sent).

        An input is written when the service's value changed since the last sync, or after a
        command from the page (so a refused value goes back), never just because it differs:
        that would overwrite a period being typed.
        """
        last, self._last_view = self._last_view, view
        force, self._force_sync = self._force_sync or last is None, False
        info = self._motions.get(view.motion)
        shown = display_name(view.motion)
        if (force or view.motion != last.motion) and shown in self._by_display:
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
            for handle in (self.period, self.set_period_button, self.period_slider):
                handle.disabled = not info.periodic
        if view.period is not None and (force or view.period != last.period
                                        or view.motion != last.motion):
            self.period.value = round(view.period, 6)
            with self._slider_lock:
                dragging = self._slider_pending is not None
            if not dragging:
                self.period_slider.value = min(max(round(view.period, 6), self.period_slider.min),
                                               self.period_slider.max)
        if force or view.gamma != last.gamma:
            self.mode.value = MODE_AS if view.gamma == 0 else MODE_AOS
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
