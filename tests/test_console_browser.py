"""End-to-end tests of the therapist console: `icpg serve` (real uvicorn, controller and viser
console on loopback ports) and Debian's Chromium, headless, driven by Playwright, used the way a
therapist uses the page. Screenshots go to artifacts/ (git-ignored).

Skipped only when /usr/bin/chromium is absent (`.ci/run` installs it); under CI (CI set in the
environment) a missing Chromium fails the tests instead.
"""

from __future__ import annotations

import os
import time
from collections.abc import Iterator

import pytest
from playwright import sync_api as playwright_sync

from tests.console_support import (ARTIFACTS, CHROMIUM, CHROMIUM_FLAGS, ConsoleService,
                                   changed_fraction, count_colour, pixel_std, wait_for)
from web.scene import CURRENT_PATH_RGB, PREVIOUS_PATH_RGB

pytestmark = [
    pytest.mark.browser,
    pytest.mark.skipif(not CHROMIUM.exists() and not os.environ.get("CI"),
                       reason=f"{CHROMIUM} is not installed (apt-get install chromium)"),
    pytest.mark.timeout(120),
]

expect = playwright_sync.expect

#: Playwright waits this long (ms) for the page to show a value pushed by the service.
PAGE_TIMEOUT_MS = 5000


@pytest.fixture(scope="module")
def service(tmp_path_factory: pytest.TempPathFactory) -> Iterator[ConsoleService]:
    running = ConsoleService(tmp_path_factory.mktemp("console")).start()
    try:
        yield running
    finally:
        running.stop()


@pytest.fixture(scope="module")
def browser() -> Iterator[object]:
    with playwright_sync.sync_playwright() as p:
        chromium = p.chromium.launch(executable_path=str(CHROMIUM), args=list(CHROMIUM_FLAGS))
        try:
            yield chromium
        finally:
            chromium.close()


def open_console(browser: object, url: str, width: int = 1400, height: int = 900) -> object:
    """A new tab on the console, with the GUI connected and the WebGL notice dismissed."""
    page = browser.new_page(viewport={"width": width, "height": height})
    page.goto(url)
    page.get_by_label("Motion", exact=True).wait_for(timeout=30000)
    # viser tells the user when WebGL runs in software (swiftshader); close it so it hides nothing
    close = page.locator(".mantine-Notification-closeButton")
    try:
        close.first.click(timeout=3000)
    except playwright_sync.TimeoutError:
        pass
    return page


@pytest.fixture(scope="module")
def page(browser: object, service: ConsoleService) -> Iterator[object]:
    tab = open_console(browser, service.console_url)
    try:
        yield tab
    finally:
        tab.close()


def command(service: ConsoleService, **body: object) -> dict:
    """POST /api/command (the REST path), asserting it is accepted."""
    response = service.post("/api/command", body)
    assert response.status_code == 200, response.text
    return response.json()


def scene_canvas(page: object) -> object:
    """The three.js canvas (the largest <canvas>; uPlot charts are canvases too)."""
    canvases = page.locator("canvas")
    boxes = [(canvases.nth(i).bounding_box() or {"width": 0, "height": 0}) for i in range(canvases.count())]
    areas = [box["width"] * box["height"] for box in boxes]
    assert areas and max(areas) > 0, "no visible canvas on the page"
    return canvases.nth(areas.index(max(areas)))


def select_option(page: object, label: str, option: str) -> None:
    """Pick `option` in the viser dropdown labelled `label` (a Mantine Select, notes/stack.md)."""
    page.get_by_label(label, exact=True).click()
    page.get_by_role("option", name=option, exact=True).click()


def test_scene_renders_and_moves(page: object, service: ConsoleService) -> None:
    command(service, motion="horizontal_circle", period=7.0)
    time.sleep(4.0)  # part of a lap of trace
    command(service, motion="vertical_circle", period=10.0)  # the previous path stays a cycle
    time.sleep(1.5)
    canvas = scene_canvas(page)
    during = canvas.screenshot()
    ARTIFACTS.mkdir(exist_ok=True)
    page.screenshot(path=str(ARTIFACTS / "console.png"))
    time.sleep(1.0)
    later = canvas.screenshot()
    (ARTIFACTS / "console-canvas.png").write_bytes(later)
    # a blank or failed WebGL canvas is one flat colour: std 0; the robot, grid and paths are not
    assert pixel_std(during) > 0.03, f"canvas looks blank (grey-level std {pixel_std(during):.4f})"
    # the current desired path (green) and, during the transition, the previous one (orange)
    green, orange = count_colour(during, CURRENT_PATH_RGB), count_colour(during, PREVIOUS_PATH_RGB)
    assert green > 30 and orange > 30, f"path pixels: green {green}, orange {orange}"
    # only the robot and its trace move: the picture must change within a second
    moved = changed_fraction(during, later)
    assert moved > 1e-4, f"scene did not change in 1 s (changed pixels {moved:.2e})"


def test_pick_motion_reaches_state(page: object, service: ConsoleService) -> None:
    command(service, motion="horizontal_circle")
    expect(page.get_by_label("Motion", exact=True)).to_have_value("horizontal circle",
                                                                  timeout=PAGE_TIMEOUT_MS)
    select_option(page, "Motion", "vertical circle")
    picked = time.monotonic()
    state = wait_for(lambda: (s := service.state())["motion"] == "vertical_circle" and s, 1.0,
                     "GET /api/state shows vertical_circle")
    assert time.monotonic() - picked < 1.0
    assert state["period"] == pytest.approx(10.0)  # the nominal period


def test_period_below_t_min_is_refused_on_the_page(page: object, service: ConsoleService) -> None:
    command(service, motion="horizontal_circle", period=10.0)
    period_input = page.get_by_label("Period (s)", exact=True)
    expect(period_input).to_have_value("10", timeout=PAGE_TIMEOUT_MS)
    t_min = next(m["t_min"] for m in service.get("/api/motions") if m["name"] == "horizontal_circle")
    expect(page.get_by_text(f"{t_min:.2f} s", exact=False).first).to_be_visible()  # T_min shown
    period_input.fill("2")
    period_input.press("Enter")
    refusal = page.get_by_text("Refused (422)", exact=False)
    expect(refusal).to_be_visible(timeout=PAGE_TIMEOUT_MS)
    expect(page.get_by_text("T_min", exact=False).first).to_be_visible()
    state = service.state()
    assert state["motion"] == "horizontal_circle"
    assert state["period"] == pytest.approx(10.0)
    # the input goes back to the period the service holds
    expect(period_input).to_have_value("10", timeout=PAGE_TIMEOUT_MS)
    # the next accepted command from the page clears the message
    period_input.fill("8")
    period_input.press("Enter")
    wait_for(lambda: service.state()["period"] == pytest.approx(8.0), 5.0, "period 8 s accepted")
    expect(refusal).to_be_hidden(timeout=PAGE_TIMEOUT_MS)


def test_period_is_sent_once_when_committed(page: object, service: ConsoleService) -> None:
    """Typing "12" key by key sends nothing (no refused "1"); Enter sends 12 once."""
    command(service, motion="horizontal_circle", period=10.0)
    period_input = page.get_by_label("Period (s)", exact=True)
    expect(period_input).to_have_value("10", timeout=PAGE_TIMEOUT_MS)
    before = service.get("/api/history?limit=1")["total"]
    period_input.click()
    period_input.press("Control+a")
    period_input.press_sequentially("12", delay=150)
    time.sleep(0.5)
    assert service.state()["period"] == pytest.approx(10.0)
    expect(period_input).to_have_value("12")  # the draft is not overwritten by the state sync
    period_input.press("Enter")
    wait_for(lambda: service.state()["period"] == pytest.approx(12.0), 5.0, "period 12 s")
    total = service.get("/api/history?limit=1")["total"]
    new = service.get(f"/api/history?limit={total - before}")["items"]  # newest first
    periods = [e["request"].get("period") for e in new if e["kind"] == "command"]
    assert periods == [12.0], new


def test_slider_sets_the_period(page: object, service: ConsoleService) -> None:
    command(service, motion="horizontal_circle", period=10.0)
    slider = page.get_by_role("slider")
    expect(slider).to_have_attribute("aria-valuenow", "10", timeout=PAGE_TIMEOUT_MS)
    slider.focus()
    slider.press("ArrowRight")
    slider.press("ArrowRight")
    wait_for(lambda: service.state()["period"] == pytest.approx(10.2), 5.0, "slider period 10.2 s")
    expect(page.get_by_label("Period (s)", exact=True)).to_have_value("10.2", timeout=PAGE_TIMEOUT_MS)
    # the slider cannot go below T_min: Home puts it at its lowest value, just above T_min
    slider.press("Home")
    t_min = next(m["t_min"] for m in service.get("/api/motions") if m["name"] == "horizontal_circle")
    state = wait_for(lambda: (s := service.state())["period"] < 10.0 and s, 5.0, "slider at its minimum")
    assert t_min < state["period"] <= t_min + 0.1 + 1e-9


def test_rest_command_shows_in_the_controls(page: object, service: ConsoleService) -> None:
    command(service, motion="rounded_square", period=13.5)
    expect(page.get_by_label("Motion", exact=True)).to_have_value("rounded square",
                                                                  timeout=PAGE_TIMEOUT_MS)
    expect(page.get_by_label("Period (s)", exact=True)).to_have_value("13.5", timeout=PAGE_TIMEOUT_MS)
    response = service.put("/api/mode", {"gamma": 0.0})
    assert response.status_code == 200, response.text
    expect(page.get_by_label("Mode", exact=True)).to_have_value("AS (tracking)", timeout=PAGE_TIMEOUT_MS)
    assert service.put("/api/mode", {"gamma": 10.0}).status_code == 200
    expect(page.get_by_label("Mode", exact=True)).to_have_value("AOS (orbital)", timeout=PAGE_TIMEOUT_MS)


def test_two_tabs_see_the_same_robot(page: object, browser: object, service: ConsoleService) -> None:
    command(service, motion="horizontal_circle", period=9.0)
    other = open_console(browser, service.console_url, 1000, 700)  # smaller: less to render
    try:
        for tab in (page, other):
            expect(tab.get_by_label("Period (s)", exact=True)).to_have_value("9", timeout=PAGE_TIMEOUT_MS)
        other_period = other.get_by_label("Period (s)", exact=True)
        other_period.fill("11")
        other_period.press("Enter")
        wait_for(lambda: service.state()["period"] == pytest.approx(11.0), 5.0,
                 "period set in the second tab reaches GET /api/state")
        expect(page.get_by_label("Period (s)", exact=True)).to_have_value("11", timeout=PAGE_TIMEOUT_MS)
    finally:
        other.close()


def test_mode_hold_and_resume_from_the_page(page: object, service: ConsoleService) -> None:
    command(service, motion="horizontal_circle", period=10.0)
    select_option(page, "Mode", "AS (tracking)")
    wait_for(lambda: service.state()["gamma"] == 0.0, 5.0, "AS mode (gamma 0) in GET /api/state")
    assert service.state()["mode"] == "AS"
    select_option(page, "Mode", "AOS (orbital)")
    wait_for(lambda: service.state()["gamma"] == 10.0, 5.0, "AOS mode (gamma 10) in GET /api/state")

    page.get_by_role("button", name="Hold", exact=True).click()
    wait_for(lambda: service.state()["held"], 5.0, "held in GET /api/state")
    expect(page.get_by_role("button", name="Resume", exact=True)).to_be_enabled(timeout=PAGE_TIMEOUT_MS)
    # while held the controls still show the motion that resume returns to
    expect(page.get_by_label("Motion", exact=True)).to_have_value("horizontal circle")
    page.get_by_role("button", name="Resume", exact=True).click()
    state = wait_for(lambda: (s := service.state())["held"] is False and s, 5.0,
                     "resumed in GET /api/state")
    assert state["motion"] == "horizontal_circle" and state["period"] == pytest.approx(10.0)
    expect(page.get_by_role("button", name="Resume", exact=True)).to_be_disabled(timeout=PAGE_TIMEOUT_MS)


def test_rehabilitation_program_runs_with_progress(page: object, service: ConsoleService) -> None:
    command(service, motion="vertical_circle", period=8.0)
    page.get_by_role("button", name="Run rehabilitation program", exact=True).click()
    status = wait_for(lambda: (s := service.get("/api/program"))["state"] == "running" and s, 5.0,
                      "program running in GET /api/program")
    assert [(e["t"], e["motion"], e["period"]) for e in status["entries"]] == [
        (0.0, "horizontal_circle", 10.0), (26.0, "horizontal_circle", 7.0),
        (48.0, "vertical_circle", 7.0), (72.0, "horizontal_circle", 15.0), (100.0, "centre", None)]
    expect(page.get_by_text("Program step 1 of 5", exact=False)).to_be_visible(timeout=PAGE_TIMEOUT_MS)
    expect(page.get_by_role("progressbar")).to_be_visible()
    state = service.state()
    assert state["motion"] == "horizontal_circle" and state["period"] == pytest.approx(10.0)
    page.get_by_role("button", name="Cancel program", exact=True).click()
    wait_for(lambda: service.get("/api/program")["state"] == "cancelled", 5.0, "program cancelled")
    expect(page.get_by_text("Program cancelled", exact=False)).to_be_visible(timeout=PAGE_TIMEOUT_MS)


def test_live_panels_are_shown(page: object, service: ConsoleService) -> None:
    for title in ("Joint positions / position limit", "Joint velocities / velocity limit", "Phase"):
        expect(page.get_by_text(title, exact=True)).to_be_attached()
    expect(page.get_by_text("Lyapunov V =", exact=False)).to_be_visible()
    expect(page.get_by_text("Loop:", exact=False)).to_be_visible()
    expect(page.get_by_text("updates/s", exact=False)).to_be_visible()
    # the charts are drawn: uPlot canvases besides the scene's
    assert page.locator(".uplot canvas").count() >= 3
