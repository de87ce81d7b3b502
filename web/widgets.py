"""Small helpers for viser GUI handles, shared by the console's panels: the one modal window a
tab shows, writing a property only when it changes, and the "End the program?" question."""

from __future__ import annotations

from collections.abc import Callable
from typing import Protocol, TypeVar

import viser

from web import words


class Closable(Protocol):
    """A window that closes (what `viser.GuiApi.add_modal` returns)."""

    def close(self) -> None: ...


ModalT = TypeVar("ModalT", bound=Closable)


class ModalSlot:
    """The one modal window a tab shows at a time: opening one closes the one before."""

    def __init__(self) -> None:
        self.modal: Closable | None = None

    def open(self, make: Callable[[], ModalT]) -> ModalT:
        """Close the modal shown (if any), then make, remember and return a new one."""
        if self.modal is not None:
            self.modal.close()
        modal = make()
        self.modal = modal
        return modal

    def close(self, modal: Closable) -> None:
        """Close `modal` (unless it is closed already); forget it if it is the one shown."""
        if not getattr(modal, "closed", False):
            modal.close()
        if self.modal is modal:
            self.modal = None

    def close_shown(self) -> None:
        """Close the modal shown, if any."""
        if self.modal is not None:
            self.close(self.modal)


def set_if_changed(handle: object, prop: str, value: object) -> None:
    """Write a handle property only when it changes (each write is a message to the tab)."""
    if getattr(handle, prop) != value:
        setattr(handle, prop, value)


def ask_to_end_program(client: viser.ClientHandle, action: str, *, go: Callable[[], object],
                       keep: Callable[[], object], mine: Callable[[viser.GuiEvent], bool],
                       slot: ModalSlot) -> Closable:
    """Open, in `slot`, the tab's modal "<action> ends the program ... End it?" and return it:
    Yes closes it and calls `go()`, No closes it and calls `keep()`. Only events for which
    `mine(event)` holds (this tab's user) answer it."""
    modal = slot.open(lambda: client.gui.add_modal("End the program?"))
    with modal:
        client.gui.add_markdown(
            f"**{action[0].upper() + action[1:]}** ends the program that is running now (the "
            "rehabilitation program, or the session's sets). Stop (or Resume) would keep it.")
        yes = client.gui.add_button(words.CONFIRM_LABEL, color="red")
        no = client.gui.add_button(words.KEEP_LABEL)

    def answer(event: viser.GuiEvent, run: bool) -> None:
        if not mine(event):
            return
        slot.close(modal)
        if run:
            go()
        else:
            keep()

    yes.on_click(lambda e: answer(e, True))
    no.on_click(lambda e: answer(e, False))
    return modal
