"""The console's control lock without a browser: control is handed over, not taken.

Every case of `web.control_lock.ControlLock` (ask when free or held, accept, decline, the holder
closed or lost, an override, a second asker, threads), and `web.handover.Handovers` with stand-in
tabs: who is told what, the feed lines, and the override's history record with both names.
"""

from __future__ import annotations

import threading
from typing import Any

import pytest

from web import words
from web.control_lock import Asked, ControlLock, How, Released, Tab
from web.feed import Feed
from web.handover import Handovers

ANN, BOB, CAT = (Tab(1, "Ann", "127.0.0.1:1"), Tab(2, "Bob", "127.0.0.1:2"),
                 Tab(3, "Cat", "127.0.0.1:3"))


class Clock:
    """A monotonic clock the test moves by hand, s."""

    def __init__(self) -> None:
        self.now = 100.0

    def __call__(self) -> float:
        return self.now


@pytest.fixture()
def clock() -> Clock:
    return Clock()


@pytest.fixture()
def lock(clock: Clock) -> ControlLock:
    return ControlLock(lost_after_s=5.0, clock=clock)


def held_by_ann(lock: ControlLock) -> ControlLock:
    assert lock.ask(ANN).outcome is Asked.GRANTED
    return lock


# ---------------------------------------------------------------- the lock
def test_ask_when_free_is_granted_at_once(lock: ControlLock) -> None:
    answer = lock.ask(ANN)
    assert answer.outcome is Asked.GRANTED and answer.handover is not None
    assert (answer.handover.to, answer.handover.previous, answer.handover.how) == (ANN, None, How.FREE)
    assert lock.holds(ANN) and lock.holder == ANN and lock.request is None
    assert lock.ask(ANN).outcome is Asked.HOLDS


def test_ask_when_held_waits_for_the_holder(lock: ControlLock, clock: Clock) -> None:
    held_by_ann(lock)
    answer = lock.ask(BOB)
    assert answer.outcome is Asked.PENDING and answer.handover is None
    assert answer.request is not None and (answer.request.asker, answer.request.holder) == (BOB, ANN)
    assert lock.holds(ANN) and not lock.holds(BOB) and lock.request == answer.request
    assert lock.ask(BOB).outcome is Asked.WAITING  # asking twice is one request
    clock.now += 60.0  # an unanswered request with a live holder never grants itself
    lock.seen(ANN)
    assert lock.expire() is None and lock.holds(ANN)


def test_accept_hands_control_to_the_asker(lock: ControlLock) -> None:
    held_by_ann(lock)
    lock.ask(BOB)
    assert lock.accept(BOB) is None  # only the holder answers
    handover = lock.accept(ANN)
    assert handover is not None and (handover.to, handover.previous, handover.how) == (
        BOB, ANN, How.ACCEPTED)
    assert lock.holds(BOB) and not lock.holds(ANN) and lock.request is None
    assert lock.accept(BOB) is None and lock.decline(BOB) is None  # nothing left to answer


def test_decline_keeps_control_and_names_the_asker(lock: ControlLock) -> None:
    held_by_ann(lock)
    lock.ask(BOB)
    assert lock.decline(BOB) is None  # the asker cannot answer its own request
    request = lock.decline(ANN)
    assert request is not None and request.asker == BOB and request.holder == ANN
    assert lock.holds(ANN) and lock.request is None
    assert lock.ask(BOB).outcome is Asked.PENDING  # asking again is a new request


def test_holder_gone_grants_the_request(lock: ControlLock) -> None:
    held_by_ann(lock)
    lock.ask(BOB)
    released = lock.release(ANN)
    assert released.held and released.handover is not None
    assert (released.handover.to, released.handover.previous, released.handover.how) == (
        BOB, ANN, How.RELEASED)
    assert lock.holds(BOB) and lock.request is None
    # gone with nobody asking: control is free, and the next ask takes it at once
    assert lock.release(BOB).held and lock.holder is None
    assert lock.ask(ANN).outcome is Asked.GRANTED
    assert lock.release(CAT) == Released()  # a watcher closing changes nothing


def test_asker_gone_withdraws_its_request(lock: ControlLock) -> None:
    held_by_ann(lock)
    lock.ask(BOB)
    released = lock.release(BOB)
    assert not released.held and released.handover is None
    assert released.withdrawn is not None and released.withdrawn.holder == ANN
    assert lock.request is None and lock.holds(ANN)


def test_holder_lost_for_more_than_n_s_grants_the_request(lock: ControlLock, clock: Clock) -> None:
    held_by_ann(lock)
    lock.ask(BOB)
    clock.now += 4.0
    lock.seen(BOB)  # a heartbeat from anyone but the holder does not count
    clock.now += 0.9
    assert not lock.holder_lost() and lock.expire() is None  # 4.9 s: not yet
    lock.seen(ANN)  # the holder answers: the silence starts again
    clock.now += 5.0
    assert lock.expire() is None
    clock.now += 0.2
    assert lock.holder_lost()
    handover = lock.expire()
    assert handover is not None and (handover.to, handover.previous, handover.how) == (
        BOB, ANN, How.LOST)
    assert lock.holds(BOB) and not lock.holder_lost()  # a new holder starts fresh


def test_ask_of_a_lost_holder_is_granted_at_once(lock: ControlLock, clock: Clock) -> None:
    held_by_ann(lock)
    clock.now += 5.5
    answer = lock.ask(BOB)
    assert answer.outcome is Asked.GRANTED and answer.handover.how is How.LOST
    assert answer.handover.previous == ANN and lock.holds(BOB)


def test_force_takes_control_and_names_both(lock: ControlLock) -> None:
    held_by_ann(lock)
    lock.ask(CAT)
    assert lock.force(BOB, expected=CAT) is None and lock.holds(ANN)  # confirmed against Cat
    handover = lock.force(BOB, expected=ANN)
    assert handover is not None and handover.how is How.FORCED
    assert (handover.to, handover.previous, handover.dropped) == (BOB, ANN, CAT)
    assert lock.holds(BOB) and lock.request is None  # Cat's request ended with the override
    assert lock.force(BOB) is None  # already has it
    free = ControlLock()
    assert free.force(ANN).previous is None and free.holds(ANN)


def test_a_second_asker_while_one_waits_is_told_who_asks(lock: ControlLock, clock: Clock) -> None:
    held_by_ann(lock)
    lock.ask(BOB)
    answer = lock.ask(CAT)
    assert answer.outcome is Asked.BUSY and answer.request.asker == BOB
    assert lock.request.asker == BOB  # not queued, not replaced
    # a lost holder's control goes to the one who asked first, not to a later asker
    clock.now += 6.0
    assert lock.ask(CAT).outcome is Asked.BUSY
    assert lock.expire().to == BOB


def test_one_request_wins_among_threads() -> None:
    lock = ControlLock()
    lock.ask(ANN)
    tabs = [Tab(10 + k, f"t{k}", f"127.0.0.1:{10 + k}") for k in range(16)]
    outcomes: list[Asked] = []
    barrier = threading.Barrier(len(tabs))

    def ask(tab: Tab) -> None:
        barrier.wait()
        outcomes.append(lock.ask(tab).outcome)

    threads = [threading.Thread(target=ask, args=(t,)) for t in tabs]
    for t in threads:
        t.start()
    for t in threads:
        t.join()
    assert outcomes.count(Asked.PENDING) == 1 and outcomes.count(Asked.BUSY) == 15
    assert lock.holds(ANN)


def test_lost_after_must_be_positive() -> None:
    with pytest.raises(ValueError):
        ControlLock(lost_after_s=0.0)


# ---------------------------------------------------------------- the console's side
class FakePanel:
    """What Handovers tells a tab (the real one is web.handover.ControlPanel)."""

    def __init__(self) -> None:
        self.told: list[str] = []
        self.prompts: list[Any] = []
        self.closed_windows = 0

    def show_request(self, request: Any) -> None:
        self.prompts.append(request)

    def tell(self, text: str) -> None:
        self.told.append(text)

    def clear_note(self) -> None:
        pass

    def close_windows(self) -> None:
        self.closed_windows += 1


class FakeHistory:
    """What the console records through `Controller.note` (the real one writes the history)."""

    def __init__(self) -> None:
        self.events: list[Any] = []

    def note(self, kind: str, *, client: str, message: str, request: dict | None = None,
             tell_listeners: bool = True) -> None:
        from server.storage import Event

        assert not tell_listeners              # the console's feed line is its own
        self.events.append(Event(kind=kind, accepted=True, client=client, message=message,
                                 request=dict(request or {})))


@pytest.fixture()
def console() -> tuple[Handovers, dict[int, FakePanel], Feed, FakeHistory]:
    panels = {tab.client_id: FakePanel() for tab in (ANN, BOB, CAT)}
    feed, history = Feed(size=20), FakeHistory()
    controller = history
    changes: list[int] = []
    handovers = Handovers(ControlLock(), feed, controller, panels.get, lambda: changes.append(1))
    return handovers, panels, feed, history


def lines(feed: Feed) -> list[tuple[str, str]]:
    return [(item.who, item.what) for item in reversed(feed.items())]


def test_handovers_ask_prompts_the_holder_and_tells_the_asker(console: tuple) -> None:
    handovers, panels, feed, history = console
    handovers.ask(ANN)
    handovers.ask(BOB)
    assert [r.asker for r in panels[ANN.client_id].prompts] == [BOB]
    handovers.ask(CAT)
    assert panels[CAT.client_id].told == [words.busy_text(words.who(BOB.client),
                                                          words.who(ANN.client))]
    handovers.decline(ANN)
    assert panels[BOB.client_id].told == [words.declined_text("Ann (console, 127.0.0.1)")]
    handovers.ask(BOB)
    handovers.accept(ANN)
    assert handovers.lock.holds(BOB)
    assert "Ann (console, 127.0.0.1) accepted" in panels[BOB.client_id].told[-1]
    assert lines(feed) == [
        ("Ann (console, 127.0.0.1)", "took control"),
        ("Bob (console, 127.0.0.1)", "asked Ann (console, 127.0.0.1) for control"),
        ("Ann (console, 127.0.0.1)", "declined the request for control of Bob (console, 127.0.0.1)"),
        ("Bob (console, 127.0.0.1)", "asked Ann (console, 127.0.0.1) for control"),
        ("Ann (console, 127.0.0.1)", "handed control to Bob (console, 127.0.0.1)"),
    ]
    assert history.events == []  # a handover by consent is in the feed only
    # the holder closes: control is free, said in the feed
    handovers.closed(BOB)
    assert handovers.lock.holder is None
    assert lines(feed)[-1] == ("Bob (console, 127.0.0.1)", "closed the tab; nobody has control")


def test_handovers_force_records_both_names(console: tuple) -> None:
    handovers, panels, feed, history = console
    handovers.ask(ANN)
    handovers.ask(CAT)
    handover = handovers.force(BOB, ANN)
    assert handover is not None and handovers.lock.holds(BOB)
    who, what = lines(feed)[-1]
    assert who == "Bob (console, 127.0.0.1)"
    assert what == "took control from Ann (console, 127.0.0.1) without asking (override)"
    (event,) = history.events
    assert event.kind == "control" and event.accepted and event.client == BOB.client
    assert ANN.client in event.message and BOB.client in event.message
    assert event.request == {"action": "take control without asking", "from": ANN.client,
                             "to": BOB.client}
    # Ann is told who took it; Cat's request ended; Ann's prompt for Cat is closed
    assert "Bob (console, 127.0.0.1) took control without asking" in panels[ANN.client_id].told[-1]
    assert panels[CAT.client_id].told and panels[ANN.client_id].closed_windows >= 1
    # confirming against a holder who is gone meanwhile takes nothing
    assert handovers.force(CAT, ANN) is None and handovers.lock.holds(BOB)
    assert panels[CAT.client_id].told[-1] == words.force_moot_text() and len(history.events) == 1


def test_handovers_closed_holder_grants_and_lost_holder_expires(console: tuple) -> None:
    handovers, panels, feed, _ = console
    handovers.ask(ANN)
    handovers.ask(BOB)
    handovers.closed(ANN)
    assert handovers.lock.holds(BOB)
    assert lines(feed)[-1] == ("Ann (console, 127.0.0.1)",
                               "closed the tab; Bob (console, 127.0.0.1), who was asking, has control")
    # the asker closing instead: the holder's prompt closes and the holder is told
    handovers.ask(CAT)
    handovers.closed(CAT)
    assert handovers.lock.request is None and panels[BOB.client_id].closed_windows >= 1
    assert "Cat (console, 127.0.0.1) closed their tab" in panels[BOB.client_id].told[-1]
    # a lost holder: tick grants the waiting request
    clock = Clock()
    lost = Handovers(ControlLock(lost_after_s=5.0, clock=clock), feed, object(), panels.get,
                     lambda: None)
    lost.ask(ANN)
    lost.ask(BOB)
    lost.tick()
    assert lost.lock.holds(ANN)
    clock.now += 5.5
    lost.tick()  # no history on this controller: a lost holder is no override, nothing to record
    assert lost.lock.holds(BOB)
    assert lines(feed)[-1] == ("Bob (console, 127.0.0.1)",
                               "took control: Ann (console, 127.0.0.1)'s tab lost its connection")


def test_words_of_control() -> None:
    assert words.control_status(True, "Ann") == "**You have control.** The other tabs watch."
    assert words.control_status(False, "Ann") == "**Ann** has control; you are watching."
    assert "Waiting for **Ann**" in words.control_status(False, "Ann", waiting_for="Ann")
    assert "**Bob** is asking" in words.control_status(True, "Ann", other_asker="Bob")
    assert words.control_status(False, None) == "Nobody has control; you are watching."
    assert words.control_status(False, "a*b") == "**a\\*b** has control; you are watching."
    assert words.needs_control_text("Ann") == "Ann has control: press Ask for control first"
    assert words.force_title("Ann (console, 127.0.0.1)") == (
        "Take control from Ann (console, 127.0.0.1) without asking?")
