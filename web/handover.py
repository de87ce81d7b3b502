"""Handing control of the console over: each tab's Control folder and the console's side of the
lock (`web.control_lock.ControlLock` decides; this module shows and records).

`ControlPanel` (one per tab, `client.gui`): who has control, *Ask for control*, *Take control
without asking* (a supervisor's override, behind a confirmation), and the holder's prompt
"<who> asks for control" with *Accept* and *Decline*. `Handovers` (one per console) runs each
click against the lock, tells the tabs concerned (a line in their Control folder and a
notification), writes the feed line, and records an override in the service's history.
`Heartbeat` pings the holder's websocket so that a lost tab (no answer for
`ControlLock.lost_after_s`) stops blocking a request; a closed tab is known from viser's
disconnect (`Handovers.closed`).
"""

from __future__ import annotations

import asyncio
import concurrent.futures
import logging
import time
from collections.abc import Callable
from typing import TYPE_CHECKING

import viser
from websockets.asyncio.server import ServerConnection

from web import words
from web.control_lock import Answer, Asked, ControlLock, Handover, How, Request, Tab
from web.feed import Feed, FeedItem
from web.viser_hooks import live_connections
from web.widgets import ModalSlot, set_if_changed

if TYPE_CHECKING:
    from server.controller import Controller

log = logging.getLogger(__name__)

#: The holder's websocket is pinged this often, s; a pong later than PING_TIMEOUT_S is no pong
#: (a late pong still shows the tab is there: its time is when it came, not when it was asked).
PING_INTERVAL_S = 1.0
PING_TIMEOUT_S = 10.0
#: A tab's handover notifications close on their own after this long, s.
NOTIFY_S = 8.0


class ControlPanel:
    """One tab's Control folder (built inside the folder by `TabControls`)."""

    def __init__(self, client: viser.ClientHandle, tab: Tab, handovers: "Handovers") -> None:
        self.tab = tab
        self._client = client
        self._handovers = handovers
        gui = client.gui
        self.status = gui.add_markdown("")
        self.note = gui.add_markdown("", visible=False)
        self.ask_button = gui.add_button(words.ASK_CONTROL_LABEL, hint=words.ASK_CONTROL_HINT)
        self.force_button = gui.add_button(words.FORCE_CONTROL_LABEL, color="orange",
                                           hint=words.FORCE_CONTROL_HINT, visible=False)
        self._prompt = ModalSlot()   # the holder's "<who> asks for control"
        self._confirm = ModalSlot()  # "Take control from <who> without asking?"
        self.ask_button.on_click(self._on_ask)
        self.force_button.on_click(self._on_force)

    def _mine(self, event: viser.GuiEvent) -> bool:
        return event.client is not None and event.client_id == self.tab.client_id

    def _on_ask(self, event: viser.GuiEvent) -> None:
        if self._mine(event):
            self._handovers.ask(self.tab)

    def _on_force(self, event: viser.GuiEvent) -> None:
        """Open the confirmation; only a Yes in it overrides."""
        if not self._mine(event):
            return
        holder = self._handovers.lock.holder
        if holder is None or holder.client_id == self.tab.client_id:
            self._handovers.ask(self.tab)  # nothing to override: asking is enough
            return
        name = words.who(holder.client)
        gui = self._client.gui
        modal = self._confirm.open(lambda: gui.add_modal(words.force_title(name)))
        with modal:
            gui.add_markdown(words.force_text(name))
            yes = gui.add_button(words.FORCE_CONFIRM_LABEL, color="red")
            no = gui.add_button(words.FORCE_KEEP_LABEL)

        def answer(event: viser.GuiEvent, force: bool) -> None:
            if not self._mine(event):
                return
            self._confirm.close(modal)
            if force:
                self._handovers.force(self.tab, holder)

        yes.on_click(lambda e: answer(e, True))
        no.on_click(lambda e: answer(e, False))

    def show_request(self, request: Request) -> None:
        """The holder's prompt: who asks, Accept, Decline."""
        asker = words.who(request.asker.client)
        gui = self._client.gui
        modal = self._prompt.open(lambda: gui.add_modal(words.request_title(asker)))
        with modal:
            gui.add_markdown(words.request_text(asker))
            accept = gui.add_button(words.ACCEPT_CONTROL_LABEL, color="green")
            decline = gui.add_button(words.DECLINE_CONTROL_LABEL)

        def answer(event: viser.GuiEvent, yes: bool) -> None:
            if not self._mine(event):
                return
            self._prompt.close(modal)
            if yes:
                self._handovers.accept(self.tab)
            else:
                self._handovers.decline(self.tab)

        accept.on_click(lambda e: answer(e, True))
        decline.on_click(lambda e: answer(e, False))

    def close_windows(self) -> None:
        """Close the prompt and the confirmation (control moved: what they ask is moot)."""
        self._prompt.close_shown()
        self._confirm.close_shown()

    def tell(self, text: str) -> None:
        """Say `text` in the Control folder (until the next ask) and as a notification."""
        set_if_changed(self.note, "content", words.escape_markdown(text))
        set_if_changed(self.note, "visible", True)
        try:
            self._client.add_notification("Control", text, auto_close_seconds=NOTIFY_S)
        except Exception:  # noqa: BLE001 - the line in the folder is enough
            log.debug("console: notification to tab %d failed", self.tab.client_id, exc_info=True)

    def clear_note(self) -> None:
        set_if_changed(self.note, "visible", False)

    def sync(self) -> None:
        """Show the lock as it is: who holds it, who asks, which buttons apply."""
        lock = self._handovers.lock
        holder, request = lock.holder, lock.request
        me = self.tab.client_id
        holds = holder is not None and holder.client_id == me
        waiting = request is not None and request.asker.client_id == me
        other = request.asker.name if request is not None and not waiting else None
        text = words.control_status(holds, holder.name if holder else None,
                                    holder.name if waiting and holder else None, other)
        set_if_changed(self.status, "content", text)
        set_if_changed(self.ask_button, "visible", not holds and not waiting)
        set_if_changed(self.force_button, "visible", holder is not None and not holds)

    def close(self) -> None:
        """Forget the windows (the tab went away; viser drops them with it)."""
        self._prompt.modal = None
        self._confirm.modal = None


class Handovers:
    """The console's side of the control lock: asks, answers, overrides and closed or lost
    tabs, told to the tabs concerned, in the feed, and (an override) in the history.

    Args:
        lock: the console's ControlLock.
        feed: the console's event feed.
        controller: the service's Controller (its `history` records an override).
        panel_of: the ControlPanel of an open tab by client id (None once it closed).
        on_change: called after every change (the console re-syncs the tabs soon).
    """

    def __init__(self, lock: ControlLock, feed: Feed, controller: Controller,
                 panel_of: Callable[[int], ControlPanel | None],
                 on_change: Callable[[], None]) -> None:
        self.lock = lock
        self._feed = feed
        self._controller = controller
        self._panel_of = panel_of
        self._on_change = on_change

    def _panel(self, tab: Tab | None) -> ControlPanel | None:
        return self._panel_of(tab.client_id) if tab is not None else None

    def _say(self, who: str, what: str) -> None:
        log.info("console: %s %s", who, what)
        self._feed.add(FeedItem(ts=time.time(), who=who, what=what, accepted=True))

    # -- what the tabs do ------------------------------------------------------------------
    def ask(self, tab: Tab) -> Answer:
        """`tab` pressed Ask for control."""
        panel = self._panel(tab)
        if panel is not None:
            panel.clear_note()
        answer = self.lock.ask(tab)
        if answer.outcome is Asked.GRANTED and answer.handover is not None:
            self._moved(answer.handover)
            return answer
        request = answer.request
        if answer.outcome is Asked.PENDING and request is not None:
            holder = self._panel(request.holder)
            if holder is not None:
                holder.show_request(request)
            self._say(words.who(tab.client), f"asked {words.who(request.holder.client)} for control")
        elif answer.outcome is Asked.BUSY and request is not None and panel is not None:
            panel.tell(words.busy_text(words.who(request.asker.client),
                                       words.who(request.holder.client)))
        self._on_change()
        return answer

    def accept(self, holder: Tab) -> Handover | None:
        """The holder pressed Accept."""
        handover = self.lock.accept(holder)
        if handover is not None:
            self._moved(handover)
        return handover

    def decline(self, holder: Tab) -> Request | None:
        """The holder pressed Decline: it keeps control, the asker is told."""
        request = self.lock.decline(holder)
        if request is None:
            return None
        asker = self._panel(request.asker)
        if asker is not None:
            asker.tell(words.declined_text(words.who(holder.client)))
        self._say(words.who(holder.client),
                  f"declined the request for control of {words.who(request.asker.client)}")
        self._on_change()
        return request

    def force(self, tab: Tab, expected: Tab | None = None) -> Handover | None:
        """`tab` confirmed taking control from `expected` without asking."""
        handover = self.lock.force(tab, expected)
        if handover is not None:
            self._moved(handover)
        else:
            panel = self._panel(tab)
            if panel is not None and not self.lock.holds(tab):
                panel.tell(words.force_moot_text())
            self._on_change()
        return handover

    def closed(self, tab: Tab) -> None:
        """`tab` closed (viser's disconnect): its control or its request goes with it."""
        released = self.lock.release(tab)
        if released.handover is not None:
            self._moved(released.handover)
        elif released.held:
            self._say(words.who(tab.client), "closed the tab; nobody has control")
        if released.withdrawn is not None:
            holder = self._panel(released.withdrawn.holder)
            if holder is not None:
                holder.close_windows()
                holder.tell(words.withdrawn_text(words.who(tab.client)))
        self._on_change()

    def tick(self) -> None:
        """A request waiting for a lost holder is granted (the console thread calls it often)."""
        handover = self.lock.expire()
        if handover is not None:
            self._moved(handover)

    # -- control moved ---------------------------------------------------------------------
    def _moved(self, handover: Handover) -> None:
        to = words.who(handover.to.client)
        previous = words.who(handover.previous.client) if handover.previous else None
        self._say(*words.handover_feed(handover.how.value, to, previous))
        if handover.how is How.FORCED and handover.previous is not None:
            self._record_override(handover.to, handover.previous)
        panel = self._panel(handover.to)
        if panel is not None:
            panel.close_windows()
            panel.clear_note()
            if handover.how in (How.ACCEPTED, How.RELEASED, How.LOST):
                panel.tell(words.granted_text(handover.how.value, previous))
        old = self._panel(handover.previous)
        if old is not None:
            old.close_windows()
            if handover.how in (How.FORCED, How.LOST):
                old.tell(words.taken_text(handover.how.value, to))
        dropped = self._panel(handover.dropped)
        if dropped is not None:
            dropped.tell(words.taken_text(handover.how.value, to))
        self._on_change()

    def _record_override(self, to: Tab, previous: Tab) -> None:
        """An override in the service's history (and every tab's feed), with both names."""
        self._controller.note("control", client=to.client,
                              message=words.force_history(to.client, previous.client),
                              request={"action": "take control without asking",
                                       "from": previous.client, "to": to.client},
                              tell_listeners=False)       # the feed has its own line


class Heartbeat:
    """Pings the holder's websocket every `interval_s`; each pong is a `lock.seen(holder)`.

    A browser answers a websocket ping from its network stack, even with the page busy or in
    the background, so no pong for `lock.lost_after_s` means the link is gone. viser notices
    this itself only through the websockets keepalive (20 s ping + 20 s timeout).
    """

    def __init__(self, server: viser.ViserServer, lock: ControlLock,
                 interval_s: float = PING_INTERVAL_S, timeout_s: float = PING_TIMEOUT_S) -> None:
        self._server = server
        self._lock = lock
        self._interval = float(interval_s)
        self._timeout = float(timeout_s)
        self._next = 0.0

    def beat(self, now: float) -> None:
        """Ping the holder if `interval_s` passed since the last ping (`now`: monotonic s)."""
        if now < self._next:
            return
        self._next = now + self._interval
        holder = self._lock.holder
        if holder is None:
            return
        live = live_connections(self._server)
        if live is None:  # viser keeps them elsewhere: trust its client list (slower to see a loss)
            if holder.client_id in self._server.get_clients():
                self._lock.seen(holder)
            return
        connection = live.get(holder.client_id)
        if connection is None:
            return  # gone: its disconnect releases it
        try:
            future = asyncio.run_coroutine_threadsafe(_pong(connection, self._timeout),
                                                      self._server.get_event_loop())
        except RuntimeError:  # the server's loop is closing
            return
        future.add_done_callback(lambda done: self._answered(done, holder))

    def _answered(self, future: concurrent.futures.Future[bool], holder: Tab) -> None:
        if not future.cancelled() and future.exception() is None and future.result():
            self._lock.seen(holder)


async def _pong(connection: ServerConnection, timeout: float) -> bool:
    """True when `connection` (a tab's websocket) answers a ping within `timeout` s."""
    try:
        waiter = await connection.ping()
        await asyncio.wait_for(waiter, timeout)
        return True
    except Exception:  # noqa: BLE001 - closed, timed out: no pong
        return False
