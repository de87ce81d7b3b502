"""Who steers the arm from the console: one tab at a time, and control is handed over, not taken.

A tab asks (`ControlLock.ask`): with nobody in control it gets control at once; otherwise the
holder is asked and answers (`accept`, `decline`). One request waits at a time: a second asker
is told who is already asking (`Asked.BUSY`) rather than queued, so the holder answers one
person, and the waiting tab always knows who it waits for. The holder's answer is not needed
when its tab is gone: closed (`release`, on the websocket's disconnect) or lost (no heartbeat,
`seen`, for more than `lost_after_s` s: `expire`, and `ask` itself). A supervisor may `force`
a handover; the result names both tabs so that the console records both.

Pure logic, no GUI, thread-safe (viser calls each tab's callbacks from its own worker threads);
times come from `clock` (monotonic s), so the tests need no sleeps.
"""

from __future__ import annotations

import threading
import time
from collections.abc import Callable
from dataclasses import dataclass
from enum import Enum

#: The holder's tab counts as lost after this long without a heartbeat, s.
LOST_AFTER_S = 5.0


@dataclass(frozen=True)
class Tab:
    """One connected browser tab: viser's client id, the user's name, ip:port."""

    client_id: int
    name: str
    address: str

    @property
    def client(self) -> str:
        """Who and from where, as the controller records it."""
        return f"console {self.name} from {self.address}"


class How(str, Enum):
    """Why control moved."""

    FREE = "free"            # nobody held control
    ACCEPTED = "accepted"    # the holder accepted the request
    RELEASED = "released"    # the holder closed its tab while asked
    LOST = "lost"            # the holder's tab sent no heartbeat for lost_after_s
    FORCED = "forced"        # a supervisor's override, confirmed on the page


@dataclass(frozen=True)
class Handover:
    """Control moved to `to` from `previous` (None: nobody held it). `dropped`: a tab whose
    pending request ended without control (a force by another tab), to be told so."""

    to: Tab
    previous: Tab | None
    how: How
    dropped: Tab | None = None


@dataclass(frozen=True)
class Request:
    """`asker` waits for `holder`'s answer since `since` (clock s)."""

    asker: Tab
    holder: Tab
    since: float


class Asked(str, Enum):
    """What came of a tab's ask."""

    GRANTED = "granted"      # the tab has control now (see Answer.handover)
    PENDING = "pending"      # the holder is asked now
    WAITING = "waiting"      # the tab's own request already waits (asked twice)
    HOLDS = "holds"          # the tab already had control
    BUSY = "busy"            # another tab is already asking (Answer.request names it)


@dataclass(frozen=True)
class Answer:
    """The outcome of `ask`: `handover` when GRANTED, `request` when PENDING, WAITING or BUSY."""

    outcome: Asked
    handover: Handover | None = None
    request: Request | None = None


@dataclass(frozen=True)
class Released:
    """What a tab closing changed: `held` when it had control; `handover` when control passed
    to the tab that was asking; `withdrawn` when the tab's own request was waiting (the
    holder's prompt is then moot)."""

    held: bool = False
    handover: Handover | None = None
    withdrawn: Request | None = None


class ControlLock:
    """Which tab steers the arm: at most one at a time, handed over on request (thread-safe).

    Args:
        lost_after_s: the holder counts as lost after this long without `seen`, s.
        clock: monotonic time, s (tests pass a fake one).
    """

    def __init__(self, lost_after_s: float = LOST_AFTER_S,
                 clock: Callable[[], float] = time.monotonic) -> None:
        if lost_after_s <= 0:
            raise ValueError(f"lost_after_s must be > 0, got {lost_after_s!r}")
        self.lost_after_s = float(lost_after_s)
        self._clock = clock
        self._lock = threading.Lock()
        self._holder: Tab | None = None
        self._holder_seen = 0.0
        self._request: Request | None = None

    # -- reading -----------------------------------------------------------------------------
    @property
    def holder(self) -> Tab | None:
        with self._lock:
            return self._holder

    @property
    def request(self) -> Request | None:
        """The request waiting for the holder's answer, if any."""
        with self._lock:
            return self._request

    def holds(self, tab: Tab) -> bool:
        with self._lock:
            return _same(self._holder, tab)

    def holder_lost(self) -> bool:
        """True when a tab holds control and sent no heartbeat for more than lost_after_s."""
        with self._lock:
            return self._lost()

    # -- changing ----------------------------------------------------------------------------
    def seen(self, tab: Tab) -> None:
        """A heartbeat from `tab` (its websocket answered): the holder is not lost."""
        with self._lock:
            if _same(self._holder, tab):
                self._holder_seen = self._clock()

    def ask(self, tab: Tab) -> Answer:
        """`tab` asks for control: granted when nobody holds it, or when the holder is lost
        and no other tab asked first; otherwise a request waits for the holder (or another
        tab's request already does: BUSY)."""
        with self._lock:
            holder = self._holder
            if _same(holder, tab):
                return Answer(Asked.HOLDS)
            request = self._request
            first = request is None or _same(request.asker, tab)  # no one asked before it
            if holder is None or (self._lost() and first):
                how = How.FREE if holder is None else How.LOST
                return Answer(Asked.GRANTED, handover=self._give(tab, how))
            if request is not None and not _same(request.asker, tab):
                return Answer(Asked.BUSY, request=request)
            if request is not None:
                return Answer(Asked.WAITING, request=request)
            request = self._request = Request(asker=tab, holder=holder, since=self._clock())
            return Answer(Asked.PENDING, request=request)

    def accept(self, holder: Tab) -> Handover | None:
        """The holder accepts the waiting request: the asker has control. None when `holder`
        does not hold control or no request waits (answered, withdrawn or overridden)."""
        with self._lock:
            request = self._request
            if request is None or not _same(self._holder, holder):
                return None
            return self._give(request.asker, How.ACCEPTED)

    def decline(self, holder: Tab) -> Request | None:
        """The holder declines the waiting request (it keeps control); the declined request,
        or None when there was none to answer."""
        with self._lock:
            request = self._request
            if request is None or not _same(self._holder, holder):
                return None
            self._request = None
            return request

    def force(self, tab: Tab, expected: Tab | None = None) -> Handover | None:
        """A supervisor's override (confirmed on the page): `tab` takes control without
        asking; a request by another tab is dropped. None when `tab` already had control, or
        when `expected` (the holder named in the confirmation) no longer holds it: the user
        confirmed taking it from someone else."""
        with self._lock:
            if _same(self._holder, tab) or \
                    (expected is not None and not _same(self._holder, expected)):
                return None
            return self._give(tab, How.FORCED)

    def release(self, tab: Tab) -> Released:
        """`tab` went away (its tab closed): it gives up control, passed to the tab that was
        asking if any, and its own request is withdrawn."""
        with self._lock:
            request = self._request
            if _same(self._holder, tab):
                if request is not None:
                    return Released(held=True, handover=self._give(request.asker, How.RELEASED))
                self._holder = None
                return Released(held=True)
            if request is not None and _same(request.asker, tab):
                self._request = None
                return Released(withdrawn=request)
            return Released()

    def expire(self) -> Handover | None:
        """A request waits and the holder is lost: the asker gets control (call it often)."""
        with self._lock:
            if self._request is None or not self._lost():
                return None
            return self._give(self._request.asker, How.LOST)

    # -- inside the lock ---------------------------------------------------------------------
    def _lost(self) -> bool:
        return self._holder is not None and \
            self._clock() - self._holder_seen > self.lost_after_s

    def _give(self, tab: Tab, how: How) -> Handover:
        request = self._request
        dropped = request.asker if request is not None and not _same(request.asker, tab) else None
        previous, self._holder = self._holder, tab
        self._holder_seen = self._clock()  # a new holder starts with a fresh heartbeat
        self._request = None
        return Handover(to=tab, previous=previous, how=how, dropped=dropped)


def _same(a: Tab | None, b: Tab | None) -> bool:
    return a is not None and b is not None and a.client_id == b.client_id
