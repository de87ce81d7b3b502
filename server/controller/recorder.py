"""The recorder: history rows for what is not a command sent to the runtime, and refusals.

Service start and stop, what the runtime did by itself, notes (a session started, control taken
in the console), stops (applied first, recorded afterwards) and every refusal are written here
and told to the listeners. Losing one of these rows would not change the robot, so a history
failure is logged (and, for stops, counted in health), never raised. The command path's own
row is written by `server.controller.executor`, durably before anything is sent.
"""

from __future__ import annotations

import logging

from server.controller.bus import EventBus
from server.controller.readmodel import ReadModel
from server.storage import Event, History, StorageError
from server.validation import CommandError

__all__ = ["Recorder", "RequestBody"]

log = logging.getLogger(__name__)

#: what a client asked for, as the history keeps it (storage cleans any value to JSON)
RequestBody = dict[str, object]


class Recorder:
    """Writes to `history` (set once it is open; None before) and tells `bus`; `read` gives
    the setpoint each row records as `previous`."""

    def __init__(self, bus: EventBus, read: ReadModel, history: History | None) -> None:
        self.bus = bus
        self.read = read
        self.history = history

    def tell(self, event: Event) -> None:
        """Tell the listeners only (the row is written already)."""
        self.bus.publish(event)

    def quietly(self, event: Event, *, tell_listeners: bool = True) -> None:
        """Record an event whose loss would not change the robot (start, stop, runtime events,
        refusals, notes) and tell the listeners unless told not to: a history failure is
        logged, not raised."""
        try:
            if self.history is None:
                raise StorageError("the history is not open yet")
            self.history.record(event)
        except StorageError as exc:
            log.error("history: %s event not recorded: %s", event.kind, exc)
        if tell_listeners:
            self.bus.publish(event)

    def note(self, kind: str, *, client: str, message: str, request: RequestBody | None = None,
             tell_listeners: bool = True) -> None:
        """Record something a client did that does not move the arm."""
        self.quietly(Event(kind=kind, accepted=True, client=client, message=message,
                           request=dict(request or {}),
                           previous=self.read.setpoint().model_dump()),
                     tell_listeners=tell_listeners)

    def refuse(self, kind: str, *, client: str, status_code: int, message: str,
               request: RequestBody | None = None) -> None:
        """A refusal that happened before the command path (bad auth, a malformed or oversize
        body, a foreign Host or Origin): counted and sampled, not stored one row each
        (`History.record_refusal`), so a flood cannot fill the disk; listeners hear every one."""
        event = Event(kind=kind, accepted=False, client=client, status_code=status_code,
                      message=message, request=dict(request or {}),
                      previous=self.read.setpoint().model_dump())
        if self.history is not None:
            try:
                self.history.record_refusal(event)
            except StorageError as exc:
                log.error("history: refusal not recorded: %s", exc)
        self.bus.publish(event)

    def refused(self, kind: str, client: str, request: RequestBody, exc: CommandError) -> None:
        """A command refused before its row was written (one row each)."""
        self.quietly(Event(kind=kind, accepted=False, client=client,
                           status_code=exc.status_code, message=exc.message,
                           request=request, previous=self.read.setpoint().model_dump()))

    def refused_after_record(self, row: int, kind: str, client: str, request: RequestBody,
                             exc: CommandError) -> None:
        """The row written before the command was sent becomes the refusal it turned into."""
        self.history.mark_refused(row, exc.status_code, exc.message)
        self.bus.publish(Event(kind=kind, accepted=False, client=client,
                               status_code=exc.status_code, message=exc.message,
                               request=request, previous=self.read.setpoint().model_dump()))

    def stop(self, event: Event, seq: int, t: float) -> bool:
        """Record an applied stop (at loop sequence number `seq`, CPG time `t` s); False
        (counted in `read.stops`, logged once per outage) when the history cannot take it."""
        tally = self.read.stops
        try:
            if self.history is None:
                raise StorageError("the history is not open yet")
            row = self.history.record(event)
        except StorageError as exc:
            tally.unrecorded += 1
            if not tally.failing:
                log.error("history: a stop was applied but not recorded (%s); later ones are "
                          "counted in /api/health until the history can be written", exc)
            tally.failing = True
            return False
        tally.failing = False
        self.history.mark_applied(row, seq, t)
        return True
