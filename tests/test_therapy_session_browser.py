"""A therapist's whole session in Chromium, as issue 21 tried it: `icpg serve` with a token (real
uvicorn, runtime process, exercise worker, viser console on loopback) and Debian's Chromium
driven by Playwright. A patient whose range is a reach region in cm, two designed exercises (a
10 cm vertical circle and one tilted by 45 deg), 3 sets of 5 repetitions with a rest, a Stop
(Escape) in the middle of set 2 and Resume, the end of the session, its report and the
patient's progress page; then an empty session, whose progress page must open too.

Asserted: the progress beside STOP names the set and the repetition; the report says 15
repetitions in 3 sets of 5, one section per set named as planned; each set's path error after
settling is at most 1 mm; the report prints (`page.pdf()`) on at most 4 A4 pages.
"""

from __future__ import annotations

import re
import time
from collections.abc import Iterator

import pytest
from playwright import sync_api as playwright_sync

from tests.console_support import (ARTIFACTS, BROWSER_MARKS, ConsoleService, chromium_browser,
                                   signed_in_tab, wait_for)
from web import words

pytestmark = [*BROWSER_MARKS, pytest.mark.slow, pytest.mark.long, pytest.mark.timeout(600)]

expect = playwright_sync.expect

TOKEN = "a-whole-session-21"
NAME = "Ann"
PAGE_TIMEOUT_MS = 15000
BUILD_TIMEOUT_MS = 90000
#: the sets: 3 of 5 repetitions at PERIOD s, REST_S s between
SETS, REPETITIONS, PERIOD, REST_S = 3, 5, 4.0, 3.0


@pytest.fixture(scope="module")
def service(tmp_path_factory: pytest.TempPathFactory) -> Iterator[ConsoleService]:
    running = ConsoleService(tmp_path_factory.mktemp("whole-session"), token=TOKEN).start()
    try:
        yield running
    finally:
        running.stop()


@pytest.fixture(scope="module")
def page(service: ConsoleService) -> Iterator[playwright_sync.Page]:
    with chromium_browser() as browser:
        yield signed_in_tab(browser, service.console_url, NAME, TOKEN, (1280, 900))


def pick(page: playwright_sync.Page, label: str, option: str) -> None:
    page.get_by_label(label, exact=True).click()
    page.get_by_role("option", name=option, exact=True).click()


def design(page: playwright_sync.Page, name: str, plane: str, tilt: str | None) -> None:
    """Preview and save a 10 cm circle at (60, 0, 50) cm in `plane` as `name`."""
    pick(page, words.SHAPE_LABEL, "circle")
    page.get_by_label(words.SIZE_LABEL, exact=True).fill("10")
    page.get_by_label(words.CENTRE_LABEL, exact=True).fill("60, 0, 50")
    pick(page, words.PLANE_LABEL, plane)
    if tilt is not None:
        page.get_by_label(words.TILT_LABEL, exact=True).fill(tilt)
    page.get_by_label(words.DESIGN_PERIOD_LABEL, exact=True).fill("6")
    page.get_by_label(words.NAME_LABEL, exact=True).fill(name)
    page.get_by_role("button", name=words.PREVIEW_LABEL, exact=True).click()
    expect(page.get_by_text("Preview of", exact=False)).to_be_visible(timeout=BUILD_TIMEOUT_MS)
    page.get_by_role("button", name=words.SAVE_EXERCISE_LABEL, exact=True).click()
    expect(page.get_by_text("to the patient", exact=False).first).to_be_visible(
        timeout=BUILD_TIMEOUT_MS)


def open_report(page: playwright_sync.Page) -> playwright_sync.Page:
    """The report of the session just ended, from the console's link (a 202 page reloads itself
    while the report is made)."""
    link = page.get_by_role("link", name=words.REPORT_LINK, exact=True)
    expect(link).to_be_visible(timeout=PAGE_TIMEOUT_MS)
    with page.context.expect_page() as opened:
        link.click()
    report = opened.value
    deadline = time.monotonic() + 120.0
    while True:
        report.wait_for_load_state()
        try:
            if report.locator("section h2").count() > 0:
                return report
        except playwright_sync.Error:       # the page reloaded under us
            pass
        assert time.monotonic() < deadline, f"no report after 120 s: {report.content()[:400]}"
        time.sleep(1.0)


def test_a_whole_session_of_sets_with_a_stop_reports_every_repetition(
        page: playwright_sync.Page, service: ConsoleService) -> None:
    started = time.monotonic()

    def stage(what: str) -> None:
        print(f"{time.monotonic() - started:6.1f} s  {what}")

    page.get_by_role("button", name=words.TAKE_CONTROL_LABEL, exact=True).click()
    expect(page.get_by_text("You have control.", exact=False)).to_be_visible(timeout=PAGE_TIMEOUT_MS)
    new_patient = page.get_by_role("button", name=words.NEW_PATIENT_LABEL, exact=True)
    expect(new_patient).to_be_enabled(timeout=30000)
    # -- a patient with a reach region: 12 cm every way around (60, 0, 50) cm, 30 cm/s
    new_patient.click()
    page.get_by_label(words.CODE_LABEL, exact=True).fill("P-021")
    page.get_by_label(words.START_LABEL, exact=True).fill("60, 0, 50")
    for side in ("forward", "back", "left", "right", "up", "down"):
        page.get_by_label(words.EXTENT_LABELS[side], exact=True).fill("12")
    page.get_by_label(words.HAND_SPEED_LABEL, exact=True).fill("30")
    page.get_by_role("button", name=words.SAVE_PATIENT_LABEL, exact=True).click()
    expect(page.get_by_label(words.PATIENT_LABEL, exact=True)).to_have_value(
        "P-021", timeout=PAGE_TIMEOUT_MS)
    patient = next(p for p in service.get("/api/patients") if p["code"] == "P-021")
    assert patient["reach"]["up_cm"] == 12
    stage("patient with a reach")

    # -- two exercises, designed and saved
    page.get_by_text(words.DESIGN_FOLDER, exact=True).click()
    design(page, "vertical circle 10 cm", "vertical", None)
    design(page, "tilted circle 10 cm", "tilted", "45")
    saved = [e["name"] for e in service.get(f"/api/patients/{patient['id']}")["exercises"]]
    assert saved == ["vertical_circle_10_cm", "tilted_circle_10_cm"], saved
    stage("two exercises saved")

    # -- the session: 3 sets of 5 of the vertical circle, a rest between
    page.get_by_role("button", name=words.START_SESSION_LABEL, exact=True).click()
    expect(page.get_by_text(re.compile(r"^Session \d+ running$"))).to_be_visible(timeout=PAGE_TIMEOUT_MS)
    session = next(s for s in service.get("/api/sessions") if s["state"] == "running")
    pick(page, words.SAVED_LABEL, "vertical circle 10 cm")
    page.get_by_label(words.PLAY_PERIOD_LABEL, exact=True).fill(f"{PERIOD:g}")
    page.get_by_text(words.SETS_FOLDER, exact=True).click()
    page.get_by_label(words.SETS_COUNT_LABEL, exact=True).fill(str(SETS))
    page.get_by_label(words.SETS_REPETITIONS_LABEL, exact=True).fill(str(REPETITIONS))
    page.get_by_label(words.SETS_REST_LABEL, exact=True).fill(f"{REST_S:g}")
    page.get_by_role("button", name=words.SETS_LABEL, exact=True).click()
    beside_stop = page.locator("#icpg-state-text")
    expect(beside_stop).to_contain_text(re.compile(r"Set 1 of 3 · (repetition \d of 5|.*settling)"),
                                        timeout=PAGE_TIMEOUT_MS)
    stage("sets started")

    # -- Stop (Escape) in the middle of set 2, then Resume beside STOP
    expect(beside_stop).to_contain_text(re.compile(r"Set 2 of 3 · repetition [23] of 5"),
                                        timeout=int(2 * (REPETITIONS + 4) * PERIOD * 1000))
    page.keyboard.press("Escape")
    expect(beside_stop).to_contain_text("STOPPED", timeout=PAGE_TIMEOUT_MS)
    expect(beside_stop).to_contain_text(re.compile(r"Set 2 of 3 · repetition \d of 5"))
    progress = service.get("/api/program")["progress"]
    assert progress["phase"] == "stopped" and progress["set"] == 2, progress
    page.screenshot(path=str(ARTIFACTS / "whole-session-stopped.png"))
    time.sleep(2.0)
    page.locator("#icpg-resume").click()
    expect(beside_stop).not_to_contain_text("STOPPED", timeout=PAGE_TIMEOUT_MS)
    stage("stopped and resumed in set 2")
    wait_for(lambda: service.get("/api/program")["state"] == "finished",
             2 * SETS * (REPETITIONS + 4) * PERIOD + 60, "the end of the sets")
    stage("sets finished")

    # -- the end, the report: 15 repetitions in 3 sets of 5, each set's path error <= 1 mm
    page.get_by_role("button", name=words.END_SESSION_LABEL, exact=True).click()
    report = open_report(page)
    stage("report shown")
    ended = service.get(f"/api/sessions/{session['id']}")
    exercises = ended["exercises"]
    assert [e["repetitions"] for e in exercises] == [REPETITIONS] * SETS, exercises
    assert ended["summary"]["repetitions"] == SETS * REPETITIONS
    for e in exercises:
        assert e["path_error_mean_mm"] <= 1.0, e
        assert e["settling_s"] > 0, e                     # the joining was kept out
    assert exercises[1]["stops"] == 1, exercises[1]
    headings = [report.locator("section h2").nth(k).inner_text()
                for k in range(report.locator("section h2").count())]
    for k in range(1, SETS + 1):
        assert any(h.startswith(f"{k}. Set {k} of {SETS}: vertical circle 10 cm, 5 repetitions at 4 s")
                   for h in headings), headings
    cards = report.locator(".cards").first.inner_text()
    assert re.search(rf"\b{SETS * REPETITIONS}\s+repetitions", cards), cards
    report.screenshot(path=str(ARTIFACTS / "whole-session-report.png"), full_page=True)
    pdf = report.pdf(format="A4")
    (ARTIFACTS / "whole-session-report.pdf").write_bytes(pdf)
    pages = len(re.findall(rb"/Type\s*/Page[^s]", pdf))
    assert 1 <= pages <= 4, f"{pages} A4 pages for a session of 3 sets"
    report.close()

    # -- an empty session: started and ended at once; the patient's progress page opens
    page.get_by_role("button", name=words.START_SESSION_LABEL, exact=True).click()
    expect(page.get_by_text(re.compile(r"^Session \d+ running$"))).to_be_visible(timeout=PAGE_TIMEOUT_MS)
    page.get_by_role("button", name=words.END_SESSION_LABEL, exact=True).click()
    expect(page.get_by_role("link", name=words.PROGRESS_LINK, exact=True)).to_be_visible(
        timeout=PAGE_TIMEOUT_MS)
    wait_for(lambda: all(s["state"] not in ("running", "reporting")
                         for s in service.get("/api/sessions")), 60.0, "the reports made")
    with page.context.expect_page() as opened:
        page.get_by_role("link", name=words.PROGRESS_LINK, exact=True).click()
    trend = opened.value
    trend.wait_for_load_state()
    expect(trend.get_by_text("P-021", exact=False).first).to_be_visible(timeout=PAGE_TIMEOUT_MS)
    assert trend.locator(f'a[href="/icpg/report/session/{session["id"]}"]').count() == 1
    trend.close()
    stage("empty session, progress page")
