"""Control of the console is handed over, not taken: two people on one console in Chromium
(headless, Playwright; the real `icpg serve` with a token). Ann takes control of a free console;
Bob asks, Ann declines (Bob is told, and still watches), Bob stops the arm anyway (Stop never
needs control), asks again, Ann accepts; Bob's tab closes and Ann's ask is granted at once.
The holder's prompt is saved as artifacts/console-handover-request.png.

Skipped only when /usr/bin/chromium is absent; under CI a missing Chromium fails instead.
"""

from __future__ import annotations

from collections.abc import Iterator

import pytest
from playwright import sync_api as playwright_sync

from tests.console_support import ARTIFACTS, BROWSER_MARKS, ConsoleService, chromium_browser, wait_for
from tests.test_console_browser import ask_for_control, blur, command, open_tab, take_control
from web import words

pytestmark = [
    *BROWSER_MARKS,
    pytest.mark.long,       # whole flows in real time: `make test-long`
    pytest.mark.timeout(180),
]

expect = playwright_sync.expect

PAGE_TIMEOUT_MS = 8000
TOKEN = "therapy-room-7"  # the token open_tab signs in with
ANN, BOB = "Ann (console, 127.0.0.1)", "Bob (console, 127.0.0.1)"  # as the feed names them


@pytest.fixture(scope="module")
def service(tmp_path_factory: pytest.TempPathFactory) -> Iterator[ConsoleService]:
    running = ConsoleService(tmp_path_factory.mktemp("handover"), token=TOKEN).start()
    try:
        yield running
    finally:
        running.stop()


@pytest.fixture(scope="module")
def browser() -> Iterator[playwright_sync.Browser]:
    with chromium_browser() as chromium:
        yield chromium


def shows(page: playwright_sync.Page, text: str) -> None:
    expect(page.get_by_text(text, exact=False).first).to_be_visible(timeout=PAGE_TIMEOUT_MS)


def held_by_bob(service: ConsoleService, since: int) -> bool:
    return any(e["kind"] == "hold" and e["accepted"] and e["client"].startswith("console Bob ")
               for e in service.history(since)[1])


def test_control_is_asked_for_and_handed_over(browser: playwright_sync.Browser,
                                             service: ConsoleService) -> None:
    ann = open_tab(browser, service, "Ann", 1100, 750)
    bob = open_tab(browser, service, "Bob", 900, 650)  # small: every tab renders the scene
    try:
        take_control(ann)  # nobody had it: granted at once
        shows(bob, "Ann has control")
        # Bob asks: Ann sees who asks; Bob waits for her
        ask_for_control(bob)
        shows(bob, "Waiting for Ann")
        expect(ann.get_by_text(words.request_title(BOB), exact=True)).to_be_visible(
            timeout=PAGE_TIMEOUT_MS)
        ARTIFACTS.mkdir(exist_ok=True)
        ann.screenshot(path=str(ARTIFACTS / "console-handover-request.png"))
        ann.get_by_role("button", name=words.DECLINE_CONTROL_LABEL, exact=True).click()
        shows(bob, words.declined_text(ANN))
        shows(bob, "Ann has control")
        expect(bob.get_by_label(words.MOTION_LABEL, exact=True)).to_be_disabled()
        shows(ann, "You have control.")
        # Stop needs no control: the watcher stops the arm, by key and by the button
        command(service, motion="horizontal_circle", period=10.0)
        for stop in (lambda: bob.keyboard.press("Escape"), bob.locator("#icpg-stop").click):
            wait_for(lambda: not service.state()["held"], 5.0, "moving")
            since, _ = service.history()
            blur(bob)
            stop()
            wait_for(lambda: service.state()["held"], 5.0, "held after Bob's stop")
            wait_for(lambda: held_by_bob(service, since), 5.0, "Bob's hold in the history")
            assert service.post("/api/resume").status_code == 200
        # Bob asks again and Ann accepts
        ask_for_control(bob)
        ann.get_by_role("button", name=words.ACCEPT_CONTROL_LABEL, exact=True).click()
        shows(bob, "You have control.")
        shows(ann, "Bob has control")
        expect(ann.get_by_label(words.MOTION_LABEL, exact=True)).to_be_disabled()
        # Bob's tab closes: nobody has control, and Ann's ask is granted at once
        bob.context.close()
        shows(ann, "Nobody has control")
        take_control(ann)
        expect(ann.get_by_text("Waiting for", exact=False)).to_have_count(0)
        shows(ann, f"{BOB}: closed the tab; nobody has control")
    finally:
        for page in (ann, bob):
            page.context.close()
