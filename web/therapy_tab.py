"""What one tab's therapy folders share, and how each of their actions is done.

`TherapyTab` holds the tab, its lock, the records last shown and the patient picked, and does an
action the way every folder does: only this tab's user answers (`mine`); what changes the arm or
the records needs the control lock (`has_control`); the service's or the controller's method is
called with `client="console <name> from <ip:port>"` (`call`); a refusal is shown in the folder's
message line and, when the console refuses by itself, recorded in the history (`refuse`).
"""

from __future__ import annotations

import logging
import threading
import time
from collections.abc import Callable
from typing import TypeVar

import viser

from web import words
from web.control_lock import Tab
from web.state_view import as_mapping
from web.therapy_hub import TherapyContext, TherapyHub, TherapyView
from web.widgets import ModalSlot, ask_to_end_program, set_if_changed

log = logging.getLogger(__name__)

#: Play and Sets wait at most this long (s) for the arm to be inside new limits (a session's start)
LIMITS_WAIT_S = 30.0

Result = TypeVar("Result")


def not_done(action: str, message: str) -> str:
    """The line a folder shows when `action` was not done, and why."""
    return f"**Not done: {action}.** {words.escape_markdown(message)}"


class TherapyTab:
    """The state and the ways of acting that one tab's Patient, Session and Design folders share.

    Attributes:
        tab, client: the tab and its viser client. ctx, hub: the console's therapy context and
            hub. lock: one action or sync of this tab's folders at a time. view: the records
            last shown (None before the first sync). patient_id: the patient picked here.
        modal: the one window (patient form, "End the program?") the folders show.
    """

    def __init__(self, client: viser.ClientHandle, tab: Tab, ctx: TherapyContext,
                 hub: TherapyHub) -> None:
        self.tab = tab
        self.client = client
        self.ctx = ctx
        self.hub = hub
        self.lock = threading.RLock()
        self.view: TherapyView | None = None
        self.patient_id: int | None = None
        self.modal = ModalSlot()

    def mine(self, event: viser.GuiEvent | None) -> bool:
        """An event from this tab's user (not from the console writing an input)."""
        return event is not None and event.client is not None and \
            event.client_id == self.tab.client_id

    @staticmethod
    def say(handle: viser.GuiMarkdownHandle, text: str) -> None:
        """Write a line into a folder's message ("" hides it)."""
        if handle.content != text:
            handle.content = text
        set_if_changed(handle, "visible", bool(text))

    def refuse(self, handle: viser.GuiMarkdownHandle, action: str, kind: str, status: int,
               message: str, request: dict[str, object]) -> None:
        """A refusal made by the console itself: shown here and recorded in the history."""
        try:
            self.ctx.controller.refuse(kind, client=self.tab.client, status_code=status,
                                       message=message, request=request)
        except Exception:  # noqa: BLE001
            log.exception("could not record a console refusal")
        self.say(handle, not_done(action, message))
        self.ctx.on_command()

    def has_control(self, handle: viser.GuiMarkdownHandle, action: str, kind: str) -> bool:
        """True when this tab holds control; otherwise the refusal is shown and recorded."""
        if self.ctx.lock.holds(self.tab):
            return True
        holder = self.ctx.lock.holder
        message = words.needs_control_text(holder.name if holder else None)
        self.refuse(handle, action, kind, 409, message, {"action": action})
        return False

    def call(self, handle: viser.GuiMarkdownHandle, action: str,
             method: Callable[..., Result], *args: object, changes: bool = True,
             **kwargs: object) -> Result | None:
        """Call a service or controller method for this tab; show a refusal. None if refused.

        Then the hub re-reads the records and the console the state, unless `changes` is False
        (a call that changes nothing, as a preview) and the call was not refused (a refusal is
        in the history)."""
        result: Result | None
        try:
            result = method(*args, client=self.tab.client, **kwargs)
        except self.ctx.command_error as exc:
            self.say(handle, not_done(action, getattr(exc, "message", str(exc))))
            result = None
        except Exception as exc:  # noqa: BLE001 - a bug must still show on the page
            log.exception("console therapy action %r failed", action)
            self.say(handle, not_done(action, f"the service failed: {exc!r}"))
            result = None
        if changes or result is None:
            self.hub.poke()
            self.ctx.on_command()
        return result

    def ready(self, handle: viser.GuiMarkdownHandle, action: str) -> bool:
        """True once the records were read; otherwise the folder says they are starting."""
        view = self.view
        if view is None or not view.started:
            self.say(handle, not_done(action, "the patient records are still starting; try "
                                              "again in a moment"))
            return False
        return True

    def unless_program(self, action: str, go: Callable[[], object]) -> None:
        """Run `go` now, or, while a program runs (the rehabilitation program or a session's
        sets), once the user says Yes to ending it (as the library controls ask)."""
        status = as_mapping(self.ctx.controller.program_status())
        if status.get("state") not in ("running", "paused"):
            go()
            return
        with self.lock:
            ask_to_end_program(self.client, action, go=go, keep=self.ctx.on_command,
                               mine=self.mine, slot=self.modal)

    def inside_limits(self, handle: viser.GuiMarkdownHandle, action: str, kind: str,
                      request: dict[str, object]) -> bool:
        """Wait (in viser's callback thread, at most LIMITS_WAIT_S) while the arm moves inside
        new limits, as it does for a few seconds after a session starts: the service refuses
        motion until it is there. False (the refusal shown and recorded) if it is not by then."""
        state = as_mapping(self.ctx.controller.state())
        if not state.get("limits_pending"):
            return True
        self.say(handle, "The arm is moving into the patient's range first; it plays as soon as "
                         "it is there (a few seconds).")
        deadline = time.monotonic() + LIMITS_WAIT_S
        while time.monotonic() < deadline:
            time.sleep(0.1)
            if not as_mapping(self.ctx.controller.state()).get("limits_pending"):
                return True
        self.refuse(handle, action, kind, 409, f"the arm was not inside the patient's range "
                    f"after {LIMITS_WAIT_S:g} s; press Stop, then try again", request)
        return False
