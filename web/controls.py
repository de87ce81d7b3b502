"""One tab's controls: exercise, period (field and slider), follow mode, Stop/Resume, the program.

Every tab gets its own inputs (viser per-client GUI handles), so what one tab types is a draft
of that tab only, marked "not applied yet" until it is sent; what the inputs show otherwise is the
service's state (`sync`). One tab at a time holds control (`web.control_lock.ControlLock`,
handed over on request: `web.handover`): only it can change anything; every tab can press Stop
(a smooth hold: stopping must never wait for a lock, nor for a handover). Every
input calls one `Controller` method with `client="console <name> from <ip:port>"`; a refusal is
shown on the tab and, through the controller's event listeners, in every tab's feed. Anything that
would end a running or paused program asks first. Periods are typed as text (`web.periods`).
"""

from __future__ import annotations

import logging
import threading
from collections.abc import Callable
from dataclasses import dataclass
from typing import TYPE_CHECKING

import viser

from web import words
from web.control_lock import ControlLock, Tab
from web.handover import ControlPanel, Handovers
from web.library_view import MotionInfo
from web.periods import PERIOD_STEP, format_period, parse_period, slider_bounds
from web.state_view import StateView
from web.widgets import ModalSlot, ask_to_end_program, set_if_changed
from web.words import display_name

if TYPE_CHECKING:
    from server.controller import Controller
    from web.library_view import ProgramStep

log = logging.getLogger(__name__)

#: GUI order of the parts of a tab (smaller is higher on the panel).
ORDER_STOP, ORDER_STATUS, ORDER_LOCK, ORDER_ERRORS, ORDER_CONTROLS = 0.0, 1.0, 2.0, 3.0, 4.0
#: What the console records of a request it refuses itself: JSON scalars by field.
RecordedRequest = dict[str, str | int | float | bool | None]


@dataclass
class ControlsContext:
    """What every tab's controls share.

    controller: the service's Controller. motions: the library's motions, in library order.
    aos_gamma: the gamma "follow the shape" sets (> 0). command_error: the refusal classes (CommandError, StorageError).
    program: the entries "Start the rehabilitation program" sends. lock: the control lock.
    on_command: called after every command from a tab, accepted or refused (re-sync soon).
    handovers: asks, answers and overrides of control (`web.handover.Handovers`).
    """

    controller: Controller
    motions: list[MotionInfo]
    aos_gamma: float
    command_error: tuple[type[Exception], ...]
    program: list[ProgramStep]
    lock: ControlLock
    on_command: Callable[[], None]
    handovers: Handovers


class TabControls:
    """The inputs of one tab, created with `client.gui` (seen by that tab only)."""

    def __init__(self, client: viser.ClientHandle, tab: Tab, ctx: ControlsContext) -> None:
        if not ctx.motions:
            raise ValueError("the motion library is empty; the console needs at least one motion")
        self.tab = tab
        self._client = client
        self._ctx = ctx
        self._motions = {m.name: m for m in ctx.motions}
        self._by_display = {display_name(m.name): m.name for m in ctx.motions}
        self._lock = threading.RLock()  # one command or sync of this tab at a time
        self._last: StateView | None = None
        self._force = True
        self.period_draft: str | None = None  # text typed or slid, not sent yet
        self._modal = ModalSlot()
        self.error_text = ""
        gui = client.gui

        self.stop_button = gui.add_button(words.STOP_LABEL, color="red", hint=words.STOP_HINT,
                                          order=ORDER_STOP)
        with gui.add_folder("Control", order=ORDER_LOCK):
            self.control = ControlPanel(client, tab, ctx.handovers)
        self.errors = gui.add_markdown("", visible=False, order=ORDER_ERRORS)
        first = ctx.motions[0]
        with gui.add_folder("Exercise", order=ORDER_CONTROLS):
            self.motion = gui.add_dropdown(words.MOTION_LABEL, tuple(self._by_display),
                                           initial_value=display_name(first.name),
                                           hint=words.MOTION_HINT)
            with gui.add_form(None) as self.period_form:
                self.period = gui.add_text(words.PERIOD_LABEL,
                                           format_period(first.nominal_period),
                                           hint=words.PERIOD_HINT)
                self.apply_button = gui.add_button(words.APPLY_PERIOD_LABEL)
            self.draft_text = gui.add_markdown("", visible=False)
            low, high = slider_bounds(first.t_min, first.nominal_period)
            initial = min(max(first.nominal_period or low, low), high)
            self.period_slider = gui.add_slider(words.PERIOD_SLIDER_LABEL, min=low, max=high,
                                                step=PERIOD_STEP, initial_value=float(initial),
                                                hint=words.PERIOD_SLIDER_HINT)
            self.apply_slider_button = gui.add_button(words.APPLY_SLIDER_LABEL)
            self.t_min_text = gui.add_markdown("")
            self.mode = gui.add_dropdown(words.MODE_LABEL, (words.FOLLOW_SHAPE, words.FOLLOW_TIMING),
                                         initial_value=words.FOLLOW_SHAPE, hint=words.MODE_HINT)
            self.resume_button = gui.add_button(words.RESUME_LABEL, color="green",
                                                hint=words.RESUME_HINT)
        with gui.add_folder("Program", order=ORDER_CONTROLS + 0.5):
            self.program_button = gui.add_button(words.START_PROGRAM_LABEL)
            self.cancel_button = gui.add_button(words.END_PROGRAM_LABEL, visible=False)
            self.program_progress = gui.add_progress_bar(0.0, visible=False)
            self.program_text = gui.add_markdown("", visible=False)

        c = ctx.controller
        # Stop never needs control: any tab stops the arm, whoever steers it
        self.stop_button.on_click(lambda e: self._run("stop", e, c.hold, needs_control=False))
        self.motion.on_update(self._on_motion)
        self.period.on_update(self._on_period_typed)
        self.period_form.on_submit(self._on_period_apply)
        self.apply_button.on_click(self._on_period_apply)
        self.period_slider.on_update(self._on_slider_moved)
        self.apply_slider_button.on_click(self._on_slider_apply)
        self.mode.on_update(self._on_mode)
        self.resume_button.on_click(lambda e: self._run("resume", e, c.resume))
        self.program_button.on_click(
            lambda e: self._run("start the rehabilitation program", e, c.start_program,
                                list(ctx.program), ends_program=True))
        self.cancel_button.on_click(
            lambda e: self._run("end the program", e, c.cancel_program, ends_program=True))

    # -- page -> controller ----------------------------------------------------------------
    def _mine(self, event: viser.GuiEvent) -> bool:
        """An event from this tab's user (not from the console writing an input)."""
        return event.client is not None and event.client_id == self.tab.client_id

    def _run(self, action: str, event: viser.GuiEvent | None, method: Callable[..., object],
             *args: object, needs_control: bool = True, ends_program: bool = False,
             confirmed: bool = False, **kwargs: object) -> bool:
        """Call a controller method for this tab; show a refusal; re-sync. True if accepted."""
        if event is not None and not self._mine(event):
            return False
        ctx = self._ctx
        if needs_control and not ctx.lock.holds(self.tab):
            holder = ctx.lock.holder
            self._record_refusal(action, 409, words.needs_control_text(
                holder.name if holder else None), kwargs)
            return False
        if ends_program and not confirmed and self._program_active():
            self._ask_end_program(action, lambda: self._run(
                action, None, method, *args, needs_control=needs_control, ends_program=True,
                confirmed=True, **kwargs))
            return False
        with self._lock:
            try:
                method(*args, client=self.tab.client, **kwargs)
            except ctx.command_error as exc:
                self._show_error(action, getattr(exc, "message", str(exc)))
                accepted = False
            except Exception as exc:  # noqa: BLE001 - a bug must still show on the page
                log.exception("console command %r failed", action)
                self._show_error(action, f"the service failed: {exc!r}")
                accepted = False
            else:
                self._clear_error()
                accepted = True
            self.period_draft = None
            self._force = True  # inputs go back to the service's values, after a refusal too
        ctx.on_command()
        return accepted

    def _record_refusal(self, action: str, status: int, message: str,
                        request: dict[str, object]) -> None:
        """A refusal made by the console itself: shown here, recorded in the history and feed."""
        kind = {"stop": "hold", "resume": "resume", "set the follow mode": "mode"}.get(action, "command")
        try:
            self._ctx.controller.refuse(kind, client=self.tab.client, status_code=status,
                                        message=message, request=_jsonable(request))
        except Exception:  # noqa: BLE001
            log.exception("could not record a console refusal")
        with self._lock:
            self._show_error(action, message)
            self.period_draft = None
            self._force = True
        self._ctx.on_command()

    def _show_error(self, action: str, message: str) -> None:
        self.error_text = f"**Not done: {action}.** {message}"
        self.errors.content = self.error_text
        self.errors.visible = True

    def _clear_error(self) -> None:
        if self.error_text:
            self.error_text = ""
            self.errors.visible = False

    def _program_active(self) -> bool:
        return self._last is not None and bool(self._last.program.get("active"))

    def _ask_end_program(self, action: str, go: Callable[[], object]) -> None:
        """A modal: "<action> ends the program. End it?" Yes runs `go`, No keeps everything."""

        def keep() -> None:
            with self._lock:
                self.period_draft = None
                self._force = True
            self._ctx.on_command()

        ask_to_end_program(self._client, action, go=go, keep=keep, mine=self._mine,
                           slot=self._modal)

    def _on_motion(self, event: viser.GuiEvent) -> None:
        if not self._mine(event):
            return
        shown = self.motion.value
        name = self._by_display.get(shown, shown)
        if self._last is not None and name == self._last.motion:
            return
        self._run(f"switch to {shown}", event, self._ctx.controller.command, motion=name,
                  ends_program=True)

    def _on_period_typed(self, event: viser.GuiEvent) -> None:
        if not self._mine(event):
            return
        text = self.period.value
        with self._lock:
            shown = format_period(self._last.period) if self._last else ""
            self.period_draft = None if text.strip() == shown else text
            value = parse_period(text)
            slider = self.period_slider
            if value is not None and slider.min <= value <= slider.max:
                slider.value = round(round(value / PERIOD_STEP) * PERIOD_STEP, 6)
            self._show_draft()

    def _on_period_apply(self, event: viser.GuiEvent) -> None:
        if not self._mine(event):
            return
        self._send_period(event, self.period.value)

    def _on_slider_moved(self, event: viser.GuiEvent) -> None:
        if not self._mine(event):
            return
        with self._lock:
            text = format_period(float(self.period_slider.value))
            self.period.value = text
            shown = format_period(self._last.period) if self._last else ""
            self.period_draft = None if text == shown else text
            self._show_draft()

    def _on_slider_apply(self, event: viser.GuiEvent) -> None:
        """console.js clicks this when a slider drag (or a key on it) is released."""
        if not self._mine(event):
            return
        with self._lock:
            value = float(self.period_slider.value)
            unchanged = self._last is not None and self._last.period is not None and \
                abs(self._last.period - value) < 1e-9
        if not unchanged:
            self._send_period(event, format_period(value))

    def _send_period(self, event: viser.GuiEvent, text: str) -> None:
        value = parse_period(text)
        action = f"set the period to {text.strip() or '(empty)'}"
        if value is None:
            if not self._ctx.lock.holds(self.tab):
                self._run(action, event, self._ctx.controller.command)  # refused: no control
                return
            self._record_refusal(action, 422, f"the period must be a number of seconds, "
                                 f"e.g. 7.5; {text.strip()!r} is not", {"period": text})
            return
        if self._last is not None and self._last.period is not None \
                and value == self._last.period and not self._last.held:
            with self._lock:
                self.period_draft = None
                self._force = True
            self._ctx.on_command()
            return
        self._run(action, event, self._ctx.controller.command, period=value, ends_program=True)

    def _on_mode(self, event: viser.GuiEvent) -> None:
        if not self._mine(event):
            return
        gamma = 0.0 if self.mode.value == words.FOLLOW_TIMING else self._ctx.aos_gamma
        if self._last is not None and gamma == self._last.gamma:
            return
        self._run("set the follow mode", event, self._ctx.controller.set_mode, gamma)

    def _show_draft(self) -> None:
        if self.period_draft is None:
            self.draft_text.visible = False
            return
        service = format_period(self._last.period) if self._last else "?"
        self.draft_text.content = (f"&#x270E; **Not applied yet:** {self.period_draft} s "
                                   f"(the arm plays {service} s). Press Enter or Apply; "
                                   "a slider is sent when you let go.")
        self.draft_text.visible = True

    # -- controller -> page -----------------------------------------------------------------
    def set_motions(self, motions: list[MotionInfo]) -> None:
        """The motions the service plays now (exercises added, T_min under new bounds): the
        motion list and the period bounds follow at the next `sync`."""
        if not motions:
            return
        with self._lock:
            self._motions = {m.name: m for m in motions}
            self._by_display = {display_name(m.name): m.name for m in motions}
            options = tuple(self._by_display)
            if tuple(self.motion.options) != options:
                self.motion.options = options
            self._force = True

    def sync(self, view: StateView) -> None:
        """Show the service's state in this tab's inputs (no command is sent).

        An input is written when the service's value changed since the last sync, or after a
        command from this tab; a period draft is kept (marked "not applied yet") until it is sent.
        """
        with self._lock:
            last, self._last = self._last, view
            force, self._force = self._force or last is None, False
            holds = self._ctx.lock.holds(self.tab)
            info = self._motions.get(view.motion)
            if force or view.motion != last.motion:
                shown = display_name(view.motion)
                if shown in self._by_display and self.motion.value != shown:
                    self.motion.value = shown
            periodic = info is not None and info.periodic
            if info is not None:
                low, high = slider_bounds(info.t_min, info.nominal_period, view.period)
                if (self.period_slider.min, self.period_slider.max) != (low, high):
                    self.period_slider.min, self.period_slider.max = low, high
                text = (words.fastest_safe_text(info.t_min, info.path_m) if periodic
                        else "A still posture: no period.")
                if self.t_min_text.content != text:
                    self.t_min_text.content = text
            changed_period = force or last is None or view.period != last.period \
                or view.motion != last.motion
            if changed_period and self.period_draft is None:
                text = format_period(view.period)
                if self.period.value != text:
                    self.period.value = text
                if view.period is not None:
                    slider = self.period_slider
                    value = min(max(round(view.period, 6), slider.min), slider.max)
                    if slider.value != value:
                        slider.value = value
            if force or last is None or view.gamma != last.gamma:
                mode = words.mode_text(view.gamma)
                if self.mode.value != mode:
                    self.mode.value = mode
            self._show_draft()
            for handle in (self.motion, self.mode):
                set_if_changed(handle, "disabled", not holds)
            for handle in (self.period, self.apply_button, self.period_slider,
                           self.apply_slider_button):
                set_if_changed(handle, "disabled", not (holds and periodic))
            set_if_changed(self.resume_button, "disabled", not (holds and view.held))
            self.control.sync()
            self._sync_program(view, holds)

    def _sync_program(self, view: StateView, holds: bool) -> None:
        program = view.program
        active = bool(program.get("active"))
        set_if_changed(self.program_button, "visible", not active)
        set_if_changed(self.cancel_button, "visible", active)
        set_if_changed(self.program_button, "disabled", not holds)
        set_if_changed(self.cancel_button, "disabled", not holds)
        set_if_changed(self.program_progress, "visible", active)
        if active:
            fraction = round(100.0 * float(program.get("fraction", 0.0)), 1)
            if self.program_progress.value != fraction:
                self.program_progress.value = fraction
        text = str(program.get("text", ""))
        if self.program_text.content != text:
            self.program_text.content = text
        set_if_changed(self.program_text, "visible", bool(text))

    def close(self) -> None:
        """Forget the modals still open (the tab went away)."""
        self._modal.modal = None
        self.control.close()



def _jsonable(request: dict[str, object]) -> RecordedRequest:
    """A request as the history records it: JSON scalars kept, anything else as its repr."""
    return {k: (v if isinstance(v, (str, int, float, bool, type(None))) else repr(v))
            for k, v in request.items()}
