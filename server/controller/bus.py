"""The listener bus: every accepted command and every refusal, from any client, to every listener.

Events are queued by whoever records them and delivered by one thread of their own (the event
thread), so a slow listener never delays a request and a listener that raises never stops the
others.
"""

from __future__ import annotations

import logging
import queue
import threading
from collections.abc import Callable

from server.storage import Event

__all__ = ["EventBus", "Listener"]

log = logging.getLogger(__name__)

#: called with an event as a dict: kind, accepted, status_code, client, message, request,
#: changed, previous, new, ts (see `server.storage.Event`)
Listener = Callable[[dict[str, object]], None]


class EventBus:
    """Listeners and the event thread that calls them (`start`, `stop`)."""

    def __init__(self) -> None:
        self._listeners: list[Listener] = []
        self._events: queue.SimpleQueue[dict[str, object] | None] = queue.SimpleQueue()
        self._thread: threading.Thread | None = None

    def start(self) -> None:
        """Start the event thread."""
        self._thread = threading.Thread(target=self._dispatch, name="icpg-events", daemon=True)
        self._thread.start()

    def stop(self, timeout: float = 2.0) -> None:
        """Deliver what is queued, then end the event thread (waiting at most `timeout` s)."""
        self._events.put(None)
        if self._thread is not None:
            self._thread.join(timeout)

    def add(self, listener: Listener) -> None:
        self._listeners.append(listener)

    def remove(self, listener: Listener) -> None:
        try:
            self._listeners.remove(listener)
        except ValueError:
            pass

    def publish(self, event: Event) -> None:
        """Queue `event` for every listener (returns at once)."""
        self._events.put(event.as_dict())

    def _dispatch(self) -> None:
        while True:
            event = self._events.get()
            if event is None:
                return
            for listener in list(self._listeners):
                try:
                    listener(event)
                except Exception:  # noqa: BLE001 - a listener must not break the others
                    log.exception("event listener %r raised", listener)
