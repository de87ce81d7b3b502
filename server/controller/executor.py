"""The command executor: one validated command, from the station's table to the runtime's answer.

For each command it checks the station's table (`server.station`), writes the history row and
waits until it is durable (refused with 503, nothing changed, when it cannot be written:
fail-closed), sends the typed command to the runtime, waits for its acknowledgement, marks the
row applied or refused, tells the listeners and answers a `CommandResult`. The stop takes its
own path (`hold`): no lock, no row before it.

Commands are pipelined. Under `lock` (held by the caller) a command is checked and takes its
place in line (`begin`: its row queued in the history's group commit); then, without the lock,
it waits until its row is durable, is sent when every command before it has been, and waits
for its answer (`finish`). So commands arriving together share one transaction (one fsync),
are sent in the order of their rows and applied in that order, and each is acknowledged only
after its row is durable and its change is visible. At most MAX_IN_FLIGHT commands may be
admitted at once (`admitted`); the next is refused with 429 rather than queued without bound.
"""

from __future__ import annotations

import dataclasses
import threading
from collections.abc import Callable, Iterator
from concurrent.futures import Future
from contextlib import contextmanager
from dataclasses import dataclass

from server.controller.readmodel import ReadModel
from server.controller.recorder import Recorder, RequestBody
from server.records import CommandResult, Setpoint
from server.runtime.commands import Ack, Command
from server.runtime.supervisor import RuntimeSupervisor, RuntimeUnavailable
from server.station import Refusal, next_state
from server.station import Event as StationEvent
from server.storage import Event, StorageError
from server.storage.group_commit import PendingRow
from server.validation import CommandError

__all__ = ["MAX_IN_FLIGHT", "CommandExecutor", "Ticket"]

#: commands admitted at once (waiting for the lock, their row or their answer); more: 429
MAX_IN_FLIGHT = 32


@dataclass
class Ticket:
    """A command with its place in line (`CommandExecutor.begin`), to `finish`."""

    order: int
    kind: str
    client: str
    request: RequestBody
    make: Callable[[int], Command]
    previous: Setpoint
    epoch: int
    supervisor: RuntimeSupervisor
    pending: PendingRow
    #: the command may change what plays (the motion a period alone applies to, what Resume
    #: resumes, the program): commands that read that wait for it (`CommandExecutor.wait_for`)
    changes_play: bool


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
        #: serialises the checks and the order of commands (`begin`), held by the caller
        self.lock = threading.RLock()
        self._line = threading.Condition()       # guards the counters below
        self._next_order = 0                     # the next place in line
        self._next_send = 0                      # the place whose turn it is to be sent
        self._in_flight = 0
        self._unanswered = 0                     # begun, not yet answered
        self._play_changes = 0                   # of those, the ones that may change what plays

    @contextmanager
    def admitted(self, kind: str, client: str, request: RequestBody) -> Iterator[None]:
        """Count a request while it is handled; refuse it (429, recorded) when MAX_IN_FLIGHT
        are already: a burst is turned away, never queued without bound."""
        with self._line:
            busy = self._in_flight >= MAX_IN_FLIGHT
            if not busy:
                self._in_flight += 1
        if busy:                         # counted and sampled: a burst never waits for storage
            exc = CommandError(429, f"busy: {MAX_IN_FLIGHT} commands are being applied; try "
                                    "again in a moment", {"in_flight": MAX_IN_FLIGHT})
            self.recorder.refuse(kind, client=client, status_code=429, message=exc.message,
                                 request=request)
            raise exc
        try:
            yield
        finally:
            with self._line:
                self._in_flight -= 1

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
        """Wait for the commands in line, then `begin` and `finish` (the caller holds `lock`
        throughout: nothing else is checked or sent in between)."""
        self.wait_for(everything=True)
        return self.finish(self.begin(kind, client, request, make, event, changes_play=True))

    def wait_for(self, *, everything: bool) -> None:
        """Wait (with `lock` held, so nobody joins the line) until the commands in line are
        answered: every one (`everything`), or those that may change what plays. A request
        checked against what plays now (a period alone, Resume, a program) calls it first."""
        with self._line:
            self._line.wait_for(lambda: (self._unanswered if everything
                                         else self._play_changes) == 0)

    def begin(self, kind: str, client: str, request: RequestBody,
              make: Callable[[int], Command], event: StationEvent, *,
              changes_play: bool) -> Ticket:
        """Check the station's table and the runtime, and queue the command's row: its place in
        line (`lock` held by the caller). The runtime checks the table again when it applies
        the command, so a stop that comes in between wins."""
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
        pending = recorder.history.queue(row_event)
        with self._line:
            order = self._next_order
            self._next_order += 1
            self._unanswered += 1
            self._play_changes += changes_play
        return Ticket(order, kind, client, request, make, previous, epoch, supervisor, pending,
                      changes_play)

    def finish(self, ticket: Ticket) -> CommandResult:
        """Wait until the ticket's row is durable (503, nothing changed, when it cannot be
        written), send the command once every command before it is sent, wait for the
        runtime's answer and record it."""
        try:
            return self._finish(ticket)
        finally:
            with self._line:
                self._unanswered -= 1
                self._play_changes -= ticket.changes_play
                self._line.notify_all()

    def _finish(self, ticket: Ticket) -> CommandResult:
        recorder, kind, client, request = self.recorder, ticket.kind, ticket.client, ticket.request
        try:
            try:
                row = recorder.history.committed(ticket.pending)  # durable before anything changes
            except StorageError as exc:
                raise CommandError(503, f"not applied: the history cannot be written ({exc}); "
                                        "nothing was changed", {"history": "unwritable"}) from None
            command, sent = self._send_in_turn(ticket, row)
        finally:
            self._turn_done(ticket)
        try:
            if isinstance(sent, RuntimeUnavailable):
                raise sent
            ack = ticket.supervisor.answer(command, sent)
        except RuntimeUnavailable as exc:
            error = CommandError(503, f"not applied: {exc}", {"runtime": "down"})
            recorder.refused_after_record(row, kind, client, request, error)
            raise error from None
        return self._answered(ticket, row, ack)

    def _send_in_turn(self, ticket: Ticket, row: int
                      ) -> tuple[Command, Future[Ack] | RuntimeUnavailable]:
        """Wait for the ticket's turn, then send its command (the send's error, if any, is
        returned: the turn must pass on whatever happens)."""
        with self._line:
            self._line.wait_for(lambda: self._next_send == ticket.order)
        command = ticket.make(ticket.supervisor.next_id())
        if hasattr(command, "stop_epoch"):
            command = dataclasses.replace(command, stop_epoch=ticket.epoch)
        if hasattr(command, "history_id"):        # what the recording names it by
            command = dataclasses.replace(command, history_id=row)
        try:
            return command, ticket.supervisor.send(command)
        except RuntimeUnavailable as exc:
            return command, exc

    def _turn_done(self, ticket: Ticket) -> None:
        """The next command in line may be sent (called once per ticket, sent or not)."""
        with self._line:
            self._line.wait_for(lambda: self._next_send == ticket.order)
            self._next_send += 1
            self._line.notify_all()

    def _answered(self, ticket: Ticket, row: int, ack: Ack) -> CommandResult:
        read, recorder, kind, client = self.read, self.recorder, ticket.kind, ticket.client
        previous = ticket.previous
        new = read.runtime_setpoint(ack.new, read.station().value) or previous
        before = read.runtime_setpoint(ack.previous, previous.station) or previous
        if not ack.accepted:
            error = CommandError(ack.status_code, ack.message, {})
            recorder.refused_after_record(row, kind, client, ticket.request, error)
            raise error
        b, a = before.model_dump(), new.model_dump()
        changed = [k for k in b if b[k] != a[k]]
        recorder.history.mark_applied(row, ack.seq, ack.t, message=ack.message, new=a,
                                      changed=changed)
        recorder.tell(Event(kind=kind, accepted=True, client=client, message=ack.message,
                            request=ticket.request, changed=changed, previous=b, new=a))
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
