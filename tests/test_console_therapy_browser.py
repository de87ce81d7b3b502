"""The therapy flows of the console driven in Chromium: `icpg serve` with a token (real uvicorn,
controller, runtime process, exercise build worker process and viser console on loopback ports)
and Debian's Chromium, headless, driven by Playwright, as a therapist uses the page: sign in,
take control, create a patient with a narrow range of motion, design a 7 cm circle in a tilted
plane, preview it (drawn dashed purple in the 3D view), save it, start a session, play the
exercise, end the session, open its report and the patient's progress from the links. The
history must show every step with the console's client name. Then a patient's reach: the start
point taken from where the hand is, the region in cm, an exercise leaving it refused in cm.
Screenshots go to artifacts/.

Skipped only when /usr/bin/chromium is absent (`.ci/run` installs it); under CI (CI set in the
environment) a missing Chromium fails the tests instead.
"""

from __future__ import annotations

import math
import os
import re
import shutil
import time
from collections.abc import Iterator

import httpx
import pytest
from playwright import sync_api as playwright_sync

from tests.console_support import (ARTIFACTS, BROWSER_MARKS, REPO, ConsoleService, chromium_browser, signed_in_tab,
                                   count_colour, wait_for)
from web import words
from web.scene import CURRENT_PATH_RGB, PREVIEW_RGB

pytestmark = [
    *BROWSER_MARKS,
    pytest.mark.long,       # whole flows in real time: `make test-long`
    pytest.mark.timeout(240),
]

expect = playwright_sync.expect

TOKEN = "therapy-console-5"
#: Playwright waits this long (ms) for the page to show a value pushed by the service.
PAGE_TIMEOUT_MS = 10000
#: A build waits for the exercise worker process, which starts with the service (s).
BUILD_TIMEOUT_MS = 60000
#: The patient's range of motion per joint (deg) and top speed (deg/s): narrow, yet the 7 cm
#: circle tilted by 30 deg at (60, 0, 50) cm fits (it uses about +-6, 27..39, +-1, -92..-61,
#: +-0.5, 62..80, +-7 deg).
RANGES = ("-20 to 20", "10 to 55", "-15 to 15", "-110 to -45", "-15 to 15", "45 to 95",
          "-20 to 20")
SPEED = "25"
NAME = "Tess"


@pytest.fixture(scope="module")
def service(tmp_path_factory: pytest.TempPathFactory) -> Iterator[ConsoleService]:
    running = ConsoleService(tmp_path_factory.mktemp("console-therapy"), token=TOKEN).start()
    try:
        yield running
    finally:
        running.stop()


@pytest.fixture(scope="module")
def page(service: ConsoleService) -> Iterator[playwright_sync.Page]:
    with chromium_browser() as browser:
        yield signed_in_tab(browser, service.console_url, NAME, TOKEN)


def scene_box(page: playwright_sync.Page) -> dict:
    """The bounding box of the three.js canvas (the largest <canvas>)."""
    canvases = page.locator("canvas")
    boxes = [canvases.nth(i).bounding_box() or {"x": 0, "y": 0, "width": 0, "height": 0}
             for i in range(canvases.count())]
    return max(boxes, key=lambda b: b["width"] * b["height"])


def crop(png: bytes, box: dict) -> bytes:
    import io

    import matplotlib.image
    import numpy as np

    rgb = np.asarray(matplotlib.image.imread(io.BytesIO(png), format="png"))
    x0, y0 = int(box["x"]), int(box["y"])
    part = np.ascontiguousarray(rgb[y0:y0 + int(box["height"]), x0:x0 + int(box["width"]), :3])
    out = io.BytesIO()
    matplotlib.image.imsave(out, part, format="png")
    return out.getvalue()


def console_events(service: ConsoleService, since: int) -> list[dict]:
    return [e for e in service.history(since)[1]
            if str(e["client"]).startswith(f"console {NAME} from 127.0.0.1:")]


def test_patient_exercise_session_and_report_from_the_console(page: playwright_sync.Page,
                                                              service: ConsoleService) -> None:
    ARTIFACTS.mkdir(exist_ok=True)
    started = time.monotonic()

    def stage(what: str) -> None:
        print(f"{time.monotonic() - started:5.1f} s  {what}")

    since, _ = service.history()
    page.get_by_role("button", name=words.TAKE_CONTROL_LABEL, exact=True).click()
    expect(page.get_by_text("You have control.", exact=False)).to_be_visible(timeout=PAGE_TIMEOUT_MS)
    # the therapy records start with the API, a moment after the console
    expect(page.get_by_text("No patient yet", exact=False)).to_be_visible(timeout=30000)

    stage("service ready")
    # -- a patient with a narrow range of motion, typed in degrees
    page.get_by_role("button", name=words.NEW_PATIENT_LABEL, exact=True).click()
    page.get_by_label(words.CODE_LABEL, exact=True).fill("P-014")
    page.get_by_label(words.NOTES_LABEL, exact=True).fill("left arm, week 3")
    page.get_by_text(words.ENGINEER_RANGES_FOLDER, exact=True).click()    # folded at first
    for j, text in enumerate(RANGES):
        page.get_by_label(f"joint {j + 1}{words.RANGE_SUFFIX}", exact=True).fill(text)
    page.get_by_label(words.SPEED_LABEL, exact=True).fill(SPEED)
    page.get_by_role("button", name=words.SAVE_PATIENT_LABEL, exact=True).click()
    expect(page.get_by_text("Saved: patient", exact=False)).to_be_visible(timeout=PAGE_TIMEOUT_MS)
    expect(page.get_by_label(words.PATIENT_LABEL, exact=True)).to_have_value("P-014")
    patient = next(p for p in service.get("/api/patients") if p["code"] == "P-014")
    assert patient["notes"] == "left arm, week 3"
    assert patient["limits"]["lower"][3] == pytest.approx(math.radians(-110))
    assert patient["limits"]["upper"][5] == pytest.approx(math.radians(95))
    assert patient["limits"]["max_velocity"] == pytest.approx([math.radians(25)] * 7)
    # edited: new notes; the ranges shown in degrees are not sent again when left as they are
    page.get_by_role("button", name=words.EDIT_PATIENT_LABEL, exact=True).click()
    page.get_by_text(words.ENGINEER_RANGES_FOLDER, exact=True).click()
    expect(page.get_by_label("joint 4" + words.RANGE_SUFFIX, exact=True)).to_have_value("-110 to -45")
    page.get_by_label(words.NOTES_LABEL, exact=True).fill("left arm, week 4")
    page.get_by_role("button", name=words.SAVE_PATIENT_LABEL, exact=True).click()
    wait_for(lambda: service.get(f"/api/patients/{patient['id']}")["notes"] == "left arm, week 4",
             10.0, "the notes edited")
    assert service.get(f"/api/patients/{patient['id']}")["limits"] == patient["limits"]

    stage("patient created and edited")
    # -- design (a folder folded at first): a 15 cm circle leaves the patient's range: refused
    # naming the joint; then the form's first values, a 7 cm circle tilted by 30 deg at
    # (60, 0, 50) cm
    page.get_by_text(words.DESIGN_FOLDER, exact=True).click()
    page.get_by_label(words.SIZE_LABEL, exact=True).fill("15")
    page.get_by_role("button", name=words.PREVIEW_LABEL, exact=True).click()
    refusal = page.locator("p", has_text="Not done: preview the exercise.")
    expect(refusal).to_be_visible(timeout=BUILD_TIMEOUT_MS)
    expect(refusal).to_contain_text(re.compile(r"the circle's \w+, at \([-\d., ]+\) cm, needs joint 4 .* above its "
                                               r"allowed upper limit -45.0 deg"))
    stage("refusal shown")
    page.get_by_label(words.SIZE_LABEL, exact=True).fill("7")
    page.get_by_label(words.NAME_LABEL, exact=True).fill("Circle 7 cm")
    page.get_by_role("button", name=words.PREVIEW_LABEL, exact=True).click()
    expect(page.get_by_text("Preview of", exact=False)).to_be_visible(timeout=BUILD_TIMEOUT_MS)
    expect(page.get_by_text("Fastest safe period for this patient", exact=False)).to_be_visible()
    expect(page.get_by_text("within", exact=False).first).to_be_visible()
    assert "circle_7_cm" not in [m["name"] for m in service.get("/api/motions")]  # not saved
    box = scene_box(page)
    purple, shot = 0, b""
    deadline = time.monotonic() + 15.0
    while purple <= 30 and time.monotonic() < deadline:  # software WebGL: a frame now and then
        shot = page.screenshot()
        purple = count_colour(crop(shot, box), PREVIEW_RGB, tolerance=30.0)
    (ARTIFACTS / "console-therapy-preview.png").write_bytes(shot)
    assert purple > 30, f"preview pixels (dashed purple) in the 3D view: {purple}"
    # a second user watching: the patient is listed, nothing can be changed, and the preview
    # is a draft of the tab that made it (not drawn in theirs)
    watcher = page.context.browser.new_context(viewport={"width": 760, "height": 560}).new_page()
    try:
        watcher.goto(service.console_url)
        watcher.locator("#name").fill("Wes")
        watcher.locator("#token").fill(TOKEN)
        watcher.get_by_role("button", name="Sign in").click()
        expect(watcher.get_by_label(words.PATIENT_LABEL, exact=True)).to_have_value(
            words.NO_PATIENT, timeout=30000)
        watcher.get_by_label(words.PATIENT_LABEL, exact=True).click()
        watcher.get_by_role("option", name="P-014", exact=True).click()
        expect(watcher.get_by_text("left arm, week 4", exact=False)).to_be_visible(
            timeout=PAGE_TIMEOUT_MS)
        for button in (words.NEW_PATIENT_LABEL, words.EDIT_PATIENT_LABEL, words.START_SESSION_LABEL):
            expect(watcher.get_by_role("button", name=button, exact=True)).to_be_disabled()
        # their scene is drawn (the current path's green), without the purple preview
        green, shot_b = 0, b""
        deadline = time.monotonic() + 15.0
        while green <= 30 and time.monotonic() < deadline:
            shot_b = watcher.screenshot()
            green = count_colour(crop(shot_b, scene_box(watcher)), CURRENT_PATH_RGB)
        (ARTIFACTS / "console-therapy-watcher.png").write_bytes(shot_b)
        theirs = count_colour(crop(shot_b, scene_box(watcher)), PREVIEW_RGB, tolerance=30.0)
        assert green > 30 and theirs < 5, (f"watcher's scene: {green} green path pixels, "
                                           f"{theirs} purple preview pixels (none expected)")
    finally:
        watcher.context.close()
    stage("watcher checked")

    stage("preview seen")
    page.get_by_role("button", name=words.SAVE_EXERCISE_LABEL, exact=True).click()
    expect(page.get_by_text("Saved circle_7_cm to the patient", exact=False)).to_be_visible(
        timeout=BUILD_TIMEOUT_MS)
    motions = {m["name"]: m for m in service.get("/api/motions")}
    assert motions["circle_7_cm"]["nominal_period"] == 8.0
    # the new motion joins the tab's motion list
    page.get_by_label(words.MOTION_LABEL, exact=True).click()
    expect(page.get_by_role("option", name="circle 7 cm", exact=True)).to_be_visible(
        timeout=PAGE_TIMEOUT_MS)
    page.get_by_label(words.MOTION_LABEL, exact=True).click()  # closed again (Escape stops the arm)

    stage("saved")
    # -- session: start, play the saved exercise, end
    page.get_by_role("button", name=words.START_SESSION_LABEL, exact=True).click()
    expect(page.get_by_text(re.compile(r"^Session \d+ running$"))).to_be_visible(timeout=PAGE_TIMEOUT_MS)
    session = next(s for s in service.get("/api/sessions") if s["state"] == "running")
    assert session["patient"] == patient["id"]
    expect(page.get_by_label(words.SAVED_LABEL, exact=True)).to_have_value("circle 7 cm")
    expect(page.get_by_label(words.PLAY_PERIOD_LABEL, exact=True)).to_have_value("8")
    page.get_by_role("button", name=words.PLAY_LABEL, exact=True).click()
    wait_for(lambda: (s := service.state())["motion"] == "circle_7_cm" and not s["held"], 20.0,
             "the exercise playing")
    expect(page.get_by_text("Playing circle 7 cm", exact=False)).to_be_visible(timeout=PAGE_TIMEOUT_MS)
    time.sleep(1.5)
    page.screenshot(path=str(ARTIFACTS / "console-therapy-session.png"))
    if os.environ.get("ICPG_UPDATE_FIGURES"):     # the README's picture: a session running
        shutil.copy(ARTIFACTS / "console-therapy-session.png", REPO / "docs" / "figures" / "console.png")
    stage("playing")
    # then as sets: one set of five repetitions (40 s: still running through the clicks below on
    # a loaded host; one repetition ended before them there), no rest
    page.get_by_text(words.SETS_FOLDER, exact=True).click()
    page.get_by_label(words.SETS_COUNT_LABEL, exact=True).fill("1")
    page.get_by_label(words.SETS_REPETITIONS_LABEL, exact=True).fill("5")
    page.get_by_label(words.SETS_REST_LABEL, exact=True).fill("0")
    page.get_by_role("button", name=words.SETS_LABEL, exact=True).click()
    expect(page.get_by_text("1 set of 5 repetitions", exact=False)).to_be_visible(
        timeout=PAGE_TIMEOUT_MS)
    program = wait_for(lambda: (p := service.get("/api/program"))["state"] == "running" and p,
                       10.0, "the sets running")
    assert program["entries"][0]["motion"] == "circle_7_cm"
    # Play while the sets run asks first, as the library controls do; No keeps the sets
    page.get_by_role("button", name=words.PLAY_LABEL, exact=True).click()
    page.get_by_role("button", name=words.KEEP_LABEL, exact=True).click()
    expect(page.get_by_role("button", name=words.KEEP_LABEL, exact=True)).to_have_count(0)
    assert service.get("/api/program")["state"] == "running"
    page.get_by_role("button", name=words.END_SESSION_LABEL, exact=True).click()
    link = page.get_by_role("link", name=words.REPORT_LINK, exact=True)
    expect(link).to_be_visible(timeout=PAGE_TIMEOUT_MS)
    assert link.get_attribute("target") == "_blank"
    url = f"{service.console_url.rstrip('/')}/icpg/report/session/{session['id']}"

    stage("session ended")
    # -- the report opens in a new tab, with the login cookie; its figures are inline
    with page.context.expect_page() as opened:
        link.click()
    report = opened.value
    deadline = time.monotonic() + 90.0
    while True:  # a 202 page reloads itself while the report is made
        report.wait_for_load_state()
        try:
            if report.locator("img").count() > 0:
                break
        except playwright_sync.Error:  # the page reloaded under us
            pass
        assert time.monotonic() < deadline, f"no report after 90 s: {report.content()[:500]}"
        time.sleep(1.0)
    assert report.url == url
    sources = [report.locator("img").nth(k).get_attribute("src")
               for k in range(report.locator("img").count())]
    assert sources and all(s.startswith("data:image/png;base64,") for s in sources), sources[:1]
    assert report.locator("img").first.evaluate("img => img.naturalWidth") > 100
    expect(report.get_by_text("circle 7 cm", exact=False).first).to_be_visible()
    report.screenshot(path=str(ARTIFACTS / "console-therapy-report.png"), full_page=True)
    csv_href = report.get_by_role("link", name="Download the recording (CSV)").get_attribute("href")
    assert csv_href == f"/icpg/report/session/{session['id']}/recording.csv"
    report.close()
    stage("report shown")
    # the same address without the login cookie: 401; an unknown id: 404
    assert httpx.get(url, timeout=10.0).status_code == 401
    cookie = service.login_cookie("script")
    assert httpx.get(url, headers={"Cookie": cookie}, timeout=30.0).status_code == 200
    recording = httpx.get(service.console_url.rstrip("/") + csv_href, headers={"Cookie": cookie},
                          timeout=30.0)
    assert recording.status_code == 200 and recording.headers["content-type"].startswith("text/csv")
    assert recording.text.splitlines()[0].split(",")[:1] == ["t"] and len(recording.text.splitlines()) > 100
    missing = f"{service.console_url.rstrip('/')}/icpg/report/session/999999"
    assert httpx.get(missing, headers={"Cookie": cookie}, timeout=10.0).status_code == 404
    assert httpx.get(f"{service.console_url.rstrip('/')}/icpg/report/session/x1",
                     headers={"Cookie": cookie}, timeout=10.0).status_code == 404

    with page.context.expect_page() as opened:
        page.get_by_role("link", name=words.PROGRESS_LINK, exact=True).click()
    progress = opened.value
    progress.wait_for_load_state()
    expect(progress.locator("img").first).to_be_attached(timeout=PAGE_TIMEOUT_MS)
    assert progress.locator("img").first.get_attribute("src").startswith("data:image/png")
    assert progress.locator(f'a[href="/icpg/report/session/{session["id"]}"]').count() == 1
    progress.close()

    stage("progress shown")
    # -- the history recorded every step as done by the console, with its client name
    events = console_events(service, since)
    kinds = {(e["kind"], e["accepted"]) for e in events}
    for kind in ("patient", "exercise", "session", "command"):
        assert (kind, True) in kinds, (kind, sorted(kinds))
    messages = " | ".join(e["message"] for e in events)
    assert f"patient {patient['id']} (P-014) created" in messages, messages
    assert "exercise 'circle_7_cm' built" in messages, messages
    assert f"session {session['id']} ended" in messages, messages
    played = [e for e in events if e["kind"] == "command" and e["accepted"]]
    assert any(e["request"].get("motion") == "circle_7_cm" for e in played), played


def test_a_patients_reach_from_the_console_and_an_exercise_refused_in_cm(
        page: playwright_sync.Page, service: ConsoleService) -> None:
    """The therapist's way: the start point taken from where the hand is, the region in cm,
    the joint ranges worked out by the service (shown under Engineer); a circle leaving the
    region is refused in cm, naming its sides."""
    if not page.get_by_text("You have control.", exact=False).is_visible():
        page.get_by_role("button", name=words.TAKE_CONTROL_LABEL, exact=True).click()
        expect(page.get_by_text("You have control.", exact=False)).to_be_visible(timeout=PAGE_TIMEOUT_MS)
    new_patient = page.get_by_role("button", name=words.NEW_PATIENT_LABEL, exact=True)
    expect(new_patient).to_be_enabled(timeout=30000)        # the records start after the console
    new_patient.click()
    page.get_by_label(words.CODE_LABEL, exact=True).fill("P-reach")
    start = page.get_by_label(words.START_LABEL, exact=True)
    expect(start).to_have_value("")
    assert service.post("/api/hold", name="test").status_code == 200   # the hand still
    seen: list[list[float]] = []

    def still() -> bool:
        seen.append([100 * v for v in service.state()["ee"]])
        return len(seen) > 1 and max(abs(a - b) for a, b in zip(*seen[-2:])) < 0.01

    wait_for(lambda: time.sleep(0.3) or still(), 30.0, "the hand held still")
    ee = seen[-1]
    page.get_by_role("button", name=words.SET_START_LABEL, exact=True).click()
    expect(start).not_to_have_value("", timeout=PAGE_TIMEOUT_MS)
    hand = [float(v) for v in start.input_value().split(",")]
    assert max(abs(a - b) for a, b in zip(hand, ee)) < 0.2, (hand, ee)
    start.fill("60, 0, 50")                                  # typed: a place the circle knows
    for side in ("forward", "back", "left", "right", "up", "down"):
        page.get_by_label(words.EXTENT_LABELS[side], exact=True).fill("5")
    page.get_by_label(words.HAND_SPEED_LABEL, exact=True).fill("15")
    (ARTIFACTS / "console-therapy-reach-form.png").write_bytes(page.screenshot())
    page.get_by_role("button", name=words.SAVE_PATIENT_LABEL, exact=True).click()
    expect(page.get_by_label(words.PATIENT_LABEL, exact=True)).to_have_value(
        "P-reach", timeout=PAGE_TIMEOUT_MS)
    patient = next(p for p in service.get("/api/patients") if p["code"] == "P-reach")
    assert patient["reach"] == {"start_cm": [60, 0, 50], "forward_cm": 5, "back_cm": 5,
                                "left_cm": 5, "right_cm": 5, "up_cm": 5, "down_cm": 5,
                                "top_speed_cm_s": 15}
    robot = service.get("/api/robot")["limits"]
    assert all(hi - lo < rhi - rlo for lo, hi, rlo, rhi in zip(
        patient["limits"]["lower"], patient["limits"]["upper"], robot["lower"], robot["upper"]))
    expect(page.get_by_text("Reach: 5 cm forward", exact=False)).to_be_visible(timeout=PAGE_TIMEOUT_MS)
    # a 7 cm circle there leaves the 5 cm region: refused in cm, no sample index
    if not page.get_by_label(words.SIZE_LABEL, exact=True).is_visible():
        page.get_by_text(words.DESIGN_FOLDER, exact=True).click()
    page.get_by_label(words.SIZE_LABEL, exact=True).fill("7")
    page.get_by_label(words.CENTRE_LABEL, exact=True).fill("60, 0, 50")
    page.get_by_role("button", name=words.PREVIEW_LABEL, exact=True).click()
    refusal = page.locator("p", has_text="Not done: preview the exercise.")
    expect(refusal).to_contain_text(re.compile(r"the circle's \w+ [\d.]+ cm.* outside this "
                                               r"patient's reach \(up to 5 cm"),
                                    timeout=BUILD_TIMEOUT_MS)
    (ARTIFACTS / "console-therapy-reach.png").write_bytes(page.screenshot())
