"""The command executor: one validated command, from the station's table to the runtime's answer.

For each command it checks the station's table (`server.station`), writes the history row and
waits until it is durable (refused with 503, nothing changed, when it cannot be written:
fail-closed), sends the typed command to the runtime, waits for its acknowledgement, marks the
row applied or refused, tells the listeners and answers a `CommandResult`. Callers serialise
the command path with `lock`. The stop takes its own path (`hold`): no lock, no row before it.
"""

from __future__ import annotations

import dataclasses
import threading
from collections.abc import Callable, Iterator
from contextlib import contextmanager

from server.controller.readmodel import ReadModel
from server.controller.recorder import Recorder, RequestBody
from server.records import CommandResult
from server.runtime.commands import Command
from server.runtime.supervisor import RuntimeUnavailable
from server.station import Refusal, next_state
from server.station import Event as StationEvent
from server.storage import Event, StorageError
from server.validation import CommandError

__all__ = ["CommandExecutor"]


class CommandExecutor:
    """Sends commands to `read.supervisor`'s runtime; `recorder` keeps the refusals.

    Args:
        read: the read model (the station, the setpoint, the runtime's supervisor).
        recorder: the history (`recorder.history`) and the refusals.
        dt: the loop period, s (dates a stop).
    """

    def __init__(self, read: ReadModel, recorder: Recorder, dt: float) -> None:
        self.read = read
        self.recorder = recorder
        self.dt = dt
        #: serialises the command path (validation, the row, the send, the answer)
        self.lock = threading.RLock()

    @contextmanager
    def refusals(self, kind: str, client: str, request: RequestBody) -> Iterator[None]:
        """Record a `CommandError` raised inside (a request refused before its row) and let it
        go on."""
        try:
            yield
        except CommandError as exc:
            self.recorder.refused(kind, client, request, exc)
            raise

    def check_station(self, event: StationEvent, kind: str, client: str,
                      request: RequestBody) -> None:
        """Refuse (recorded, nothing written first) what the station's table forbids now."""
        state = self.read.station()
        outcome = next_state(state, event)
        if isinstance(outcome, Refusal):
            exc = CommandError(outcome.status, outcome.reason, {"station": state.value})
            self.recorder.refused(kind, client, request, exc)
            raise exc

    def execute(self, kind: str, client: str, request: RequestBody,
                make: Callable[[int], Command], event: StationEvent) -> CommandResult:
        """Check the station's table, record durably, send `make(id)` to the runtime, wait for
        its acknowledgement (lock held). The runtime checks the table again when it applies the
        command, so a stop that comes in between wins."""
        self.check_station(event, kind, client, request)
        read, recorder = self.read, self.recorder
        supervisor = read.supervisor
        if supervisor is None or not supervisor.alive:
            reason = supervisor.down_reason() if supervisor else "the runtime has not started"
            exc = CommandError(503, f"not applied: {reason}; try again in a few seconds",
                               {"runtime": "down"})
            recorder.refused(kind, client, request, exc)
            raise exc
        previous = read.setpoint()
        epoch = supervisor.stop_epoch()           # a stop from now on beats this command
        row_event = Event(kind=kind, accepted=True, client=client, message=f"{kind} requested",
                          request=request, previous=previous.model_dump())
        try:
            row = recorder.history.record(row_event)      # durable before anything changes
        except StorageError as exc:
            raise CommandError(503, f"not applied: the history cannot be written ({exc}); "
                                    "nothing was changed", {"history": "unwritable"}) from None
        try:
            command = make(supervisor.next_id())
            if hasattr(command, "stop_epoch"):
                command = dataclasses.replace(command, stop_epoch=epoch)
            if hasattr(command, "history_id"):        # what the recording names it by
                command = dataclasses.replace(command, history_id=row)
            ack = supervisor.submit(command)
        except RuntimeUnavailable as exc:
            error = CommandError(503, f"not applied: {exc}", {"runtime": "down"})
            recorder.refused_after_record(row, kind, client, request, error)
            raise error from None
        new = read.runtime_setpoint(ack.new, read.station().value) or previous
        before = read.runtime_setpoint(ack.previous, previous.station) or previous
        if not ack.accepted:
            error = CommandError(ack.status_code, ack.message, {})
            recorder.refused_after_record(row, kind, client, request, error)
            raise error
        b, a = before.model_dump(), new.model_dump()
        changed = [k for k in b if b[k] != a[k]]
        recorder.history.mark_applied(row, ack.seq, ack.t, message=ack.message, new=a,
                                      changed=changed)
        recorder.tell(Event(kind=kind, accepted=True, client=client, message=ack.message,
                            request=request, changed=changed, previous=b, new=a))
        return CommandResult(accepted=True, kind=kind, message=ack.message, changed=changed,
                             previous=before, new=new, t=ack.t, seq=ack.seq)

    def hold(self, client: str) -> CommandResult:
        """The stop: through the shared-memory stop channel (`RuntimeSupervisor.stop_now`),
        first, whatever else fails (see `Controller.hold`); recorded afterwards when the
        history can take it (`recorded` False when not). 503 when the runtime is down."""
        read = self.read
        supervisor = read.supervisor
        previous = read.setpoint()
        try:
            if supervisor is None:
                raise RuntimeUnavailable("the runtime has not started")
            seq = supervisor.stop_now()
        except RuntimeUnavailable as exc:
            error = CommandError(503, f"the loop could not take the stop: {exc}; nothing moves "
                                      "while the runtime is down, and its restart comes up "
                                      "still", {"runtime": "down"})
            self.recorder.refused("hold", client, {}, error)
            raise error from None
        snapshot = read.snapshot()
        new = read.setpoint()
        t = snapshot.frame.t - (snapshot.frame.seq - seq) * self.dt if snapshot else 0.0
        was = previous.station
        message = ("stopped: holding the posture" if was in ("moving", "settling")
                   else f"already {was}: holding the posture")
        if was == "moving" and read.program_status().state == "paused":
            message += "; program paused"
        b, a = previous.model_dump(), new.model_dump()
        changed = [k for k in b if b[k] != a[k]]
        event = Event(kind="hold", accepted=True, client=client, message=message, request={},
                      changed=changed, previous=b, new=a)
        recorded = self.recorder.stop(event, seq, t)
        self.recorder.tell(event)
        return CommandResult(accepted=True, kind="hold", message=message, changed=changed,
                             previous=previous, new=new, t=t, seq=seq, recorded=recorded)
