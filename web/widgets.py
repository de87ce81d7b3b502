"""Small helpers for viser GUI handles, shared by the console's panels."""

from __future__ import annotations

from collections.abc import Callable
from typing import Any


class ModalSlot:
    """The one modal window a tab shows at a time: opening one closes the one before."""

    def __init__(self) -> None:
        self.modal: Any = None

    def open(self, make: Callable[[], Any]) -> Any:
        """Close the modal shown (if any), then make, remember and return a new one."""
        if self.modal is not None:
            self.modal.close()
        self.modal = make()
        return self.modal

    def close(self, modal: Any) -> None:
        """Close `modal` (unless it is closed already); forget it if it is the one shown."""
        if not getattr(modal, "closed", False):
            modal.close()
        if self.modal is modal:
            self.modal = None

    def close_shown(self) -> None:
        """Close the modal shown, if any."""
        if self.modal is not None:
            self.close(self.modal)


def set_if_changed(handle: Any, prop: str, value: Any) -> None:
    """Write a handle property only when it changes (each write is a message to the tab)."""
    if getattr(handle, prop) != value:
        setattr(handle, prop, value)
