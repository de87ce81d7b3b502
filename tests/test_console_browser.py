"""End-to-end tests of the therapist console: `icpg serve` with a token (real uvicorn, controller,
runtime and viser console on loopback ports) and Debian's Chromium, headless, driven by
Playwright, used the way therapists use the page: two people in two browser sessions, REST beside
them. One service and one browser are shared by the tests of this module (they run in order);
the banner test stops a service of its own. Screenshots go to artifacts/ (git-ignored).

Skipped only when /usr/bin/chromium is absent (`.ci/run` installs it); under CI (CI set in the
environment) a missing Chromium fails the tests instead.
"""

from __future__ import annotations

import time
from collections.abc import Iterator

import pytest
import websockets
from playwright import sync_api as playwright_sync

from tests.console_support import (ARTIFACTS, BROWSER_MARKS, ConsoleService,
                                   chromium_browser,
                                   changed_fraction, count_colour, pixel_std, wait_for)
from web import words
from web.scene import CURRENT_PATH_RGB, PREVIOUS_PATH_RGB

pytestmark = [
    *BROWSER_MARKS,
    pytest.mark.timeout(180),
]

expect = playwright_sync.expect

#: Playwright waits this long (ms) for the page to show a value pushed by the service.
PAGE_TIMEOUT_MS = 8000
TOKEN = "therapy-room-7"


@pytest.fixture(scope="module")
def service(tmp_path_factory: pytest.TempPathFactory) -> Iterator[ConsoleService]:
    running = ConsoleService(tmp_path_factory.mktemp("console"), token=TOKEN).start()
    try:
        yield running
    finally:
        running.stop()


@pytest.fixture(scope="module")
def browser() -> Iterator[playwright_sync.Browser]:
    with chromium_browser() as chromium:
        yield chromium


def dismiss_webgl_notice(page: playwright_sync.Page) -> None:
    """viser tells the user when WebGL runs in software (swiftshader); close it."""
    try:
        page.locator(".mantine-Notification-closeButton").first.click(timeout=3000)
    except playwright_sync.TimeoutError:
        pass


def sign_in(page: playwright_sync.Page, name: str, token: str = TOKEN) -> None:
    page.locator("#name").fill(name)
    page.locator("#token").fill(token)
    page.get_by_role("button", name="Sign in").click()


def open_tab(browser: playwright_sync.Browser, service: ConsoleService, name: str,
             width: int = 1400, height: int = 900) -> playwright_sync.Page:
    """A new browser session (its own cookies) signed in as `name`, with the controls shown."""
    context = browser.new_context(viewport={"width": width, "height": height})
    page = context.new_page()
    page.goto(service.console_url)
    sign_in(page, name)
    page.get_by_label(words.MOTION_LABEL, exact=True).wait_for(timeout=30000)
    dismiss_webgl_notice(page)
    return page


@pytest.fixture(scope="module")
def tab_a(browser: playwright_sync.Browser, service: ConsoleService) -> Iterator[playwright_sync.Page]:
    page = open_tab(browser, service, "Ann", 1280, 800)
    try:
        yield page
    finally:
        page.context.close()


@pytest.fixture()
def tab_b(browser: playwright_sync.Browser, service: ConsoleService) -> Iterator[playwright_sync.Page]:
    """A second user, for one test (every open tab renders the scene: CPU on a 2-core runner)."""
    page = open_tab(browser, service, "Bob", 900, 650)  # smaller: less to render
    try:
        yield page
    finally:
        page.context.close()


def command(service: ConsoleService, **body: object) -> dict:
    """POST /api/command (the REST path, with the token), asserting it is accepted."""
    response = service.post("/api/command", body)
    assert response.status_code == 200, response.text
    return response.json()


def ask_for_control(page: playwright_sync.Page) -> None:
    page.get_by_role("button", name=words.ASK_CONTROL_LABEL, exact=True).click()


def take_control(page: playwright_sync.Page) -> None:
    """Ask for control where nobody else holds it (granted at once), and see it granted."""
    button = page.get_by_role("button", name=words.ASK_CONTROL_LABEL, exact=True)
    if button.is_visible():
        button.click()
    expect(page.get_by_text("You have control.", exact=False)).to_be_visible(timeout=PAGE_TIMEOUT_MS)


def crop_png(png: bytes, box: dict) -> bytes:
    """The part of a PNG screenshot inside a Playwright bounding box, as PNG bytes."""
    import io

    import matplotlib.image
    import numpy as np

    rgb = np.asarray(matplotlib.image.imread(io.BytesIO(png), format="png"))
    x0, y0 = int(box["x"]), int(box["y"])
    part = np.ascontiguousarray(rgb[y0:y0 + int(box["height"]), x0:x0 + int(box["width"]), :3])
    out = io.BytesIO()
    matplotlib.image.imsave(out, part, format="png")
    return out.getvalue()


def blur(page: playwright_sync.Page) -> None:
    """Take the keyboard focus off any input (as a click on the 3D view would)."""
    page.evaluate("document.activeElement && document.activeElement.blur()")


def period_field(page: playwright_sync.Page) -> playwright_sync.Locator:
    return page.get_by_label(words.PERIOD_LABEL, exact=True)


def select_option(page: playwright_sync.Page, label: str, option: str) -> None:
    """Pick `option` in the viser dropdown labelled `label` (a Mantine Select)."""
    page.get_by_label(label, exact=True).click()
    page.get_by_role("option", name=option, exact=True).click()


def scene_canvas(page: playwright_sync.Page) -> playwright_sync.Locator:
    """The three.js canvas (the largest <canvas>; uPlot charts are canvases too)."""
    canvases = page.locator("canvas")
    boxes = [(canvases.nth(i).bounding_box() or {"width": 0, "height": 0})
             for i in range(canvases.count())]
    areas = [box["width"] * box["height"] for box in boxes]
    assert areas and max(areas) > 0, "no visible canvas on the page"
    return canvases.nth(areas.index(max(areas)))


def open_websocket(url: str, origin: str, cookie: str | None) -> str:
    """Open the console's websocket as a script would; "open" or the refusal's HTTP status.
    (The sync client: Playwright's sync API already runs an event loop in this thread.)"""
    import viser
    from websockets.sync.client import connect

    headers = {"Cookie": cookie} if cookie else {}
    try:
        with connect(url.replace("http://", "ws://"), origin=origin, additional_headers=headers,
                     subprotocols=[f"viser-v{viser.__version__}"], open_timeout=10):
            return "open"
    except websockets.InvalidStatus as exc:
        return str(exc.response.status_code)


# ------------------------------------------------------------------------------ the door
def test_no_control_before_the_token(browser: playwright_sync.Browser,
                                     service: ConsoleService) -> None:
    context = browser.new_context(viewport={"width": 1000, "height": 700})
    page = context.new_page()
    try:
        page.goto(service.console_url)
        expect(page).to_have_title("icpg console")
        expect(page.locator("#token")).to_be_visible()
        time.sleep(1.0)  # give a page every chance to connect
        assert page.get_by_label(words.MOTION_LABEL, exact=True).count() == 0
        assert page.get_by_role("button").count() == 1  # only "Sign in"
        # the websocket itself is refused without the login (a page cannot skip the form)
        assert open_websocket(service.console_url, service.console_url.rstrip("/"), None) == "401"
        total, _ = service.history()
        sign_in(page, "Eve", token="guess")
        expect(page.get_by_text("Wrong access token.")).to_be_visible(timeout=PAGE_TIMEOUT_MS)
        wait_for(lambda: any(e["status_code"] == 401 and not e["accepted"]
                             for e in service.history(total)[1]), 5.0, "login refusal recorded")
        assert page.get_by_label(words.MOTION_LABEL, exact=True).count() == 0
        sign_in(page, "Eve")
        expect(page.get_by_label(words.MOTION_LABEL, exact=True)).to_be_visible(timeout=30000)
        ARTIFACTS.mkdir(exist_ok=True)
    finally:
        context.close()


def test_forged_origin_websocket_is_refused(service: ConsoleService) -> None:
    cookie = service.login_cookie("script")
    own = service.console_url.rstrip("/")
    total, _ = service.history()
    assert open_websocket(service.console_url, "http://evil.example", cookie) == "403"
    assert open_websocket(service.console_url, "http://127.0.0.1:1", cookie) == "403"
    # the same cookie from the console's own page is let in: the refusal is the Origin's
    assert open_websocket(service.console_url, own, cookie) == "open"
    events = wait_for(lambda: [e for e in service.history(total)[1] if not e["accepted"]],
                      5.0, "refusals in the history")
    assert any("origin http://evil.example" in e["message"] and e["status_code"] == 403
               for e in events), events


# ------------------------------------------------------------------------------ two tabs
def test_drafts_stay_in_their_tab_and_only_the_holder_changes(
        tab_a: playwright_sync.Page, tab_b: playwright_sync.Page, service: ConsoleService) -> None:
    command(service, motion="horizontal_circle", period=10.0)
    take_control(tab_a)
    expect(tab_b.get_by_text("Ann has control", exact=False)).to_be_visible(timeout=PAGE_TIMEOUT_MS)
    for tab in (tab_a, tab_b):
        expect(period_field(tab)).to_have_value("10", timeout=PAGE_TIMEOUT_MS)
    # the watcher can change nothing: every input is disabled
    for label in (words.MOTION_LABEL, words.PERIOD_LABEL, words.MODE_LABEL):
        expect(tab_b.get_by_label(label, exact=True)).to_be_disabled()
    for name in (words.RESUME_LABEL, words.START_PROGRAM_LABEL, words.APPLY_PERIOD_LABEL):
        expect(tab_b.get_by_role("button", name=name, exact=True)).to_be_disabled()
    # a draft in A: marked in A, absent from B, not sent
    field = period_field(tab_a)
    field.click()
    field.press("Control+a")
    field.press_sequentially("12", delay=80)
    expect(tab_a.get_by_text("Not applied yet", exact=False)).to_be_visible(timeout=PAGE_TIMEOUT_MS)
    time.sleep(0.8)
    expect(period_field(tab_b)).to_have_value("10")
    expect(tab_b.get_by_text("Not applied yet", exact=False)).to_have_count(0)
    assert service.state()["period"] == pytest.approx(10.0)
    total, _ = service.history()
    field.press("Enter")
    wait_for(lambda: service.state()["period"] == pytest.approx(12.0), 5.0, "period 12 s")
    expect(period_field(tab_b)).to_have_value("12", timeout=PAGE_TIMEOUT_MS)
    expect(tab_a.get_by_text("Not applied yet", exact=False)).to_be_hidden(timeout=PAGE_TIMEOUT_MS)
    new = [e for e in service.history(total)[1] if e["kind"] == "command"]
    assert len(new) == 1 and new[0]["request"]["period"] == 12.0
    assert new[0]["client"].startswith("console Ann from 127.0.0.1:"), new[0]
    # a REST refusal appears in both feeds, with who
    response = service.post("/api/command", {"period": 1.0}, name="bedside tablet")
    assert response.status_code == 422
    for tab in (tab_a, tab_b):
        expect(tab.get_by_text("bedside tablet (REST, 127.0.0.1)", exact=False).first
               ).to_be_visible(timeout=PAGE_TIMEOUT_MS)
    # Bob asks for control and Ann accepts: now Ann watches
    ask_for_control(tab_b)
    tab_a.get_by_role("button", name=words.ACCEPT_CONTROL_LABEL, exact=True).click()
    expect(tab_b.get_by_text("You have control.", exact=False)).to_be_visible(timeout=PAGE_TIMEOUT_MS)
    expect(tab_a.get_by_text("Bob has control", exact=False)).to_be_visible(timeout=PAGE_TIMEOUT_MS)
    expect(period_field(tab_a)).to_be_disabled()
    expect(tab_a.get_by_text("Bob (console, 127.0.0.1)", exact=False).first).to_be_visible()
    ARTIFACTS.mkdir(exist_ok=True)
    tab_a.screenshot(path=str(ARTIFACTS / "console-two-tabs-a.png"))
    tab_b.screenshot(path=str(ARTIFACTS / "console-two-tabs-b.png"))


def test_out_of_range_is_refused_not_rewritten(tab_a: playwright_sync.Page,
                                               service: ConsoleService) -> None:
    command(service, motion="horizontal_circle", period=10.0)
    take_control(tab_a)
    field = period_field(tab_a)
    expect(field).to_have_value("10", timeout=PAGE_TIMEOUT_MS)
    for typed in ("1e3", "2", "abc"):
        field.fill(typed)
        field.press("Enter")
        expect(tab_a.get_by_text("Not done:", exact=False)).to_be_visible(timeout=PAGE_TIMEOUT_MS)
        expect(field).to_have_value("10", timeout=PAGE_TIMEOUT_MS)  # back to the service's value
        assert service.state()["period"] == pytest.approx(10.0), typed
    refusals = [e for e in service.get("/api/history?limit=10&accepted=false")["items"]
                if e["client"].startswith("console Ann")]
    assert {str(e["request"].get("period")) for e in refusals} >= {"1000.0", "2.0", "abc"}


def test_slider_drag_sends_one_command(tab_a: playwright_sync.Page, service: ConsoleService) -> None:
    command(service, motion="horizontal_circle", period=19.0)
    take_control(tab_a)
    expect(period_field(tab_a)).to_have_value("19", timeout=PAGE_TIMEOUT_MS)
    thumb = tab_a.get_by_role("slider")
    track = tab_a.locator(".mantine-Slider-root").first.bounding_box()
    box = thumb.bounding_box()
    assert track and box
    total, _ = service.history()
    start_x, y = box["x"] + box["width"] / 2, box["y"] + box["height"] / 2
    tab_a.mouse.move(start_x, y)
    tab_a.mouse.down()
    for k in range(1, 16):  # a slow drag to the left end, through many values
        tab_a.mouse.move(start_x - (start_x - track["x"]) * k / 15, y)
        time.sleep(0.05)
    expect(tab_a.get_by_text("Not applied yet", exact=False)).to_be_visible(timeout=PAGE_TIMEOUT_MS)
    assert service.state()["period"] == pytest.approx(19.0)  # nothing sent while dragging
    tab_a.mouse.up()
    state = wait_for(lambda: (s := service.state())["period"] < 19.0 and s, 5.0, "slider period")
    t_min = next(m["t_min"] for m in service.get("/api/motions") if m["name"] == "horizontal_circle")
    assert t_min < state["period"] <= t_min + 0.1 + 1e-9
    time.sleep(1.0)
    sent = [e for e in service.history(total)[1] if e["kind"] == "command"]
    assert len(sent) == 1, sent
    expect(period_field(tab_a)).to_have_value(f"{state['period']:g}", timeout=PAGE_TIMEOUT_MS)
    # a period set elsewhere beyond the slider's range moves the slider's end, not the value
    command(service, period=45.0)
    expect(period_field(tab_a)).to_have_value("45", timeout=PAGE_TIMEOUT_MS)
    expect(thumb).to_have_attribute("aria-valuenow", "45", timeout=PAGE_TIMEOUT_MS)


# ------------------------------------------------------------------------------ stop, program
def test_stop_by_key_and_resume_keeps_the_program(tab_a: playwright_sync.Page,
                                                  service: ConsoleService) -> None:
    command(service, motion="vertical_circle", period=8.0)
    take_control(tab_a)
    tab_a.get_by_role("button", name=words.START_PROGRAM_LABEL, exact=True).click()
    wait_for(lambda: service.get("/api/program")["state"] == "running", 5.0, "program running")
    expect(tab_a.get_by_text("Program step 1 of 5", exact=False)).to_be_visible(timeout=PAGE_TIMEOUT_MS)
    blur(tab_a)  # focus off the inputs
    tab_a.keyboard.press("Escape")
    wait_for(lambda: service.state()["held"], 5.0, "held after Escape")
    expect(tab_a.get_by_role("heading", name="STOPPED")).to_be_visible(timeout=PAGE_TIMEOUT_MS)
    assert service.get("/api/program")["state"] == "paused"  # stopped, not ended
    tab_a.screenshot(path=str(ARTIFACTS / "console-stopped.png"))
    tab_a.get_by_role("button", name=words.RESUME_LABEL, exact=True).click()
    wait_for(lambda: not service.state()["held"], 5.0, "resumed")
    program = service.get("/api/program")
    assert program["state"] == "running" and len(program["entries"]) == 5
    expect(tab_a.get_by_role("heading", name="STOPPED")).to_have_count(0, timeout=PAGE_TIMEOUT_MS)
    # Space stops too (focus not in a text field)
    blur(tab_a)
    tab_a.keyboard.press("Space")
    wait_for(lambda: service.state()["held"], 5.0, "held after Space")
    tab_a.get_by_role("button", name=words.RESUME_LABEL, exact=True).click()
    wait_for(lambda: not service.state()["held"], 5.0, "resumed")


def test_ending_a_program_asks_first(tab_a: playwright_sync.Page, service: ConsoleService) -> None:
    take_control(tab_a)
    if service.get("/api/program")["state"] not in ("running", "paused"):
        tab_a.get_by_role("button", name=words.START_PROGRAM_LABEL, exact=True).click()
        wait_for(lambda: service.get("/api/program")["state"] == "running", 5.0, "program running")
    select_option(tab_a, words.MOTION_LABEL, "rounded square")
    expect(tab_a.get_by_text("End the program?", exact=True)).to_be_visible(timeout=PAGE_TIMEOUT_MS)
    tab_a.get_by_role("button", name=words.KEEP_LABEL, exact=True).click()
    time.sleep(0.5)
    assert service.get("/api/program")["state"] == "running"
    expect(tab_a.get_by_label(words.MOTION_LABEL, exact=True)).not_to_have_value(
        "rounded square", timeout=PAGE_TIMEOUT_MS)
    tab_a.get_by_role("button", name=words.END_PROGRAM_LABEL, exact=True).click()
    tab_a.get_by_role("button", name=words.CONFIRM_LABEL, exact=True).click()
    wait_for(lambda: service.get("/api/program")["state"] == "cancelled", 5.0, "program ended")
    expect(tab_a.get_by_text("Program cancelled", exact=False)).to_be_visible(timeout=PAGE_TIMEOUT_MS)


# ------------------------------------------------------------------------------ the page itself
def test_scene_words_and_screenshot(tab_a: playwright_sync.Page, service: ConsoleService) -> None:
    take_control(tab_a)
    command(service, motion="horizontal_circle", period=7.0)
    time.sleep(4.0)  # part of a lap of trace
    command(service, motion="vertical_circle", period=10.0)  # the previous path stays a cycle
    switched = time.monotonic()
    time.sleep(1.5)
    canvas = scene_canvas(tab_a)
    box = canvas.bounding_box()
    assert box is not None
    ARTIFACTS.mkdir(exist_ok=True)
    # the moving arm can hide a path for a moment, and software WebGL on a busy machine renders a
    # frame every few seconds: look at page screenshots (one capture each) while the previous path
    # is still due on screen (one cycle, 10 s), keep the clearest
    shots = []
    while not shots or (time.monotonic() - switched < 8.0 and len(shots) < 4):
        page_shot = tab_a.screenshot()
        scene = crop_png(page_shot, box)
        shots.append((min(count_colour(scene, CURRENT_PATH_RGB),
                          count_colour(scene, PREVIOUS_PATH_RGB)), scene, page_shot))
        if shots[-1][0] > 30:
            break
    _, during, page_shot = max(shots, key=lambda shot: shot[0])
    (ARTIFACTS / "console.png").write_bytes(page_shot)
    time.sleep(1.0)
    later = crop_png(tab_a.screenshot(), box)
    assert pixel_std(during) > 0.03, f"canvas looks blank (grey-level std {pixel_std(during):.4f})"
    green, orange = count_colour(during, CURRENT_PATH_RGB), count_colour(during, PREVIOUS_PATH_RGB)
    assert green > 30 and orange > 30, f"path pixels: green {green}, orange {orange}"
    assert changed_fraction(during, later) > 1e-4, "scene did not move in 1 s"
    # plain words, the terms as hints; the joints by their URDF names
    expect(tab_a).to_have_title("icpg console")
    for text in ("Fastest safe period", "follow the shape", "settled on the path", "joint 1"):
        expect(tab_a.get_by_text(text, exact=False).first).to_be_attached()
    for jargon in ("Converged", "AOS (orbital)", "q1", "Refused ("):
        assert tab_a.get_by_text(jargon, exact=True).count() == 0, jargon
    # loop timing sits in the folded engineer panel; viser's developer settings are hidden
    expect(tab_a.get_by_text("Loop timing", exact=False)).to_be_hidden()
    assert tab_a.locator("svg.tabler-icon-adjustments").locator("visible=true").count() == 0
    # the big Stop is in view even with the panel scrolled to its end
    tab_a.locator(".mantine-ScrollArea-viewport").first.evaluate("el => el.scrollTo(0, 1e6)")
    expect(tab_a.locator("#icpg-stop")).to_be_in_viewport()
    tab_a.set_viewport_size({"width": 800, "height": 800})
    time.sleep(1.0)
    tab_a.screenshot(path=str(ARTIFACTS / "console-800.png"))
    tab_a.set_viewport_size({"width": 1280, "height": 800})


def test_losing_the_server_shows_a_banner(tab_a: playwright_sync.Page,
                                          service: ConsoleService) -> None:
    """Last in this module: it stops the shared service."""
    page = tab_a
    expect(page.locator("#icpg-lost")).to_be_hidden()
    expect(page.locator("#icpg-stop")).to_be_enabled(timeout=PAGE_TIMEOUT_MS)
    assert service.stop() == 0
    banner = page.locator("#icpg-lost")
    expect(banner).to_be_visible(timeout=PAGE_TIMEOUT_MS)
    expect(banner).to_contain_text("Connection to the service lost")
    expect(page.locator("#icpg-stop")).to_be_disabled()
    assert page.locator("#root").get_attribute("inert") is not None  # controls disabled
    ARTIFACTS.mkdir(exist_ok=True)
    page.screenshot(path=str(ARTIFACTS / "console-lost.png"))
