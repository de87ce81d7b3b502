"""The console's therapy parts without a browser: the forms as a therapist types them (degrees,
centimetres, seconds) read into what the therapy service takes (rad, rad/s, m), the dashed
preview's geometry, the words, and a real console with a real controller and therapy service:
the motion list follows an exercise added while it runs and the T_min of new bounds, and the
report paths answer behind the login (401 without it, 404 for what does not exist)."""

from __future__ import annotations

import math
import time
from collections.abc import Iterator
from pathlib import Path

import httpx
import numpy as np
import pytest

import cpg
from tests.console_support import wait_for
from web import words
from web.scene import closed_path_segments, dashed_segments
from web.therapy_form import (DISPLAY_SLACK_DEG, ExerciseForm, FormError, clean_code,
                              exercise_body, format_range_deg, limits_from_form, limits_text,
                              motion_name, parse_centre_cm, parse_exercise_form, parse_number,
                              parse_range_deg, robot_range_text)

D = math.pi / 180
LABELS = [f"joint {j + 1}" for j in range(7)]


class _Limits:
    """The iiwa's limits as the service holds them (rad, rad/s)."""

    lower = np.array([-170, -120, -170, -120, -170, -120, -175]) * D
    upper = -lower
    max_velocity = np.array([40, 40, 40, 40, 40, 40, 30]) * D


# ---------------------------------------------------------------- numbers and ranges
@pytest.mark.parametrize("text, value", [("7.5", 7.5), ("7,5", 7.5), (" -3 ", -3.0),
                                         ("\u22123", -3.0), ("1e1", 10.0), ("8 s", 8.0)])
def test_numbers_are_read_as_typed(text: str, value: float) -> None:
    assert parse_number(text, "Period", "s") == value


@pytest.mark.parametrize("text", ["", "abc", "nan", "inf", "1..2"])
def test_a_number_that_is_not_one_names_the_field(text: str) -> None:
    with pytest.raises(FormError, match=r"^Size \(cm\): ") as err:
        parse_number(text, words.SIZE_LABEL)
    assert err.value.field == words.SIZE_LABEL


@pytest.mark.parametrize("text, expected", [
    ("-20 to 20", (-20.0, 20.0)), ("-20..20", (-20.0, 20.0)), ("-20; 20", (-20.0, 20.0)),
    ("-20, 20", (-20.0, 20.0)), ("-20 20", (-20.0, 20.0)), ("-7,5 to 12,5", (-7.5, 12.5)),
    ("\u221220° to 20°", (-20.0, 20.0)), ("-110 to -45", (-110.0, -45.0))])
def test_ranges_in_degrees(text: str, expected: tuple[float, float]) -> None:
    assert parse_range_deg(text, "joint 1 range (deg)") == expected


@pytest.mark.parametrize("text, why", [("20 to -20", "must be below"), ("5 to 5", "must be below"),
                                       ("20", "lowest and the highest"),
                                       ("1 to 2 to 3", "lowest and the highest"),
                                       ("a to b", "not a number")])
def test_bad_ranges_are_refused_naming_the_joint(text: str, why: str) -> None:
    with pytest.raises(FormError, match=why) as err:
        parse_range_deg(text, "joint 4 range (deg)")
    assert err.value.message.startswith("joint 4 range (deg): ")


def test_patient_limits_from_degrees_to_radians() -> None:
    ranges = ["-20 to 20", "10 to 55", "-15 to 15", "-110 to -45", "-15 to 15", "45 to 95",
              "-20 to 20"]
    limits = limits_from_form(ranges, "25", _Limits, LABELS)
    np.testing.assert_allclose(limits.lower, np.array([-20, 10, -15, -110, -15, 45, -20]) * D)
    np.testing.assert_allclose(limits.upper, np.array([20, 55, 15, -45, 15, 95, 20]) * D)
    # one top speed for every joint, a joint whose own is lower keeps its own
    np.testing.assert_allclose(limits_from_form(ranges, "35", _Limits, LABELS).max_velocity,
                               np.array([35, 35, 35, 35, 35, 35, 30]) * D)
    np.testing.assert_allclose(limits.max_velocity, [25 * D] * 7)


def test_patient_limits_beyond_the_robot_are_refused_in_degrees() -> None:
    ranges = [robot_range_text(lo, hi) for lo, hi in zip(_Limits.lower, _Limits.upper)]
    assert ranges[0] == "-170 to 170" and ranges[6] == "-175 to 175"
    # the robot's own range, as shown, is accepted and is exactly the robot's
    limits = limits_from_form(ranges, "40", _Limits, LABELS)
    np.testing.assert_allclose(limits.lower, _Limits.lower)
    wide = list(ranges)
    wide[2] = "-171 to 20"
    with pytest.raises(FormError, match=r"^joint 3 range \(deg\): -171 to 20 goes beyond the "
                                        r"robot's own range \(-170 to 170\)"):
        limits_from_form(wide, "40", _Limits, LABELS)
    # within the display's rounding of the robot's limit: the robot's limit
    slack = list(ranges)
    slack[0] = f"{-170 - DISPLAY_SLACK_DEG / 2} to 0"
    assert limits_from_form(slack, "40", _Limits, LABELS).lower[0] == pytest.approx(_Limits.lower[0])
    for speed in ("0", "-5", "fast"):
        with pytest.raises(FormError, match=r"^Top speed \(deg/s\)"):
            limits_from_form(ranges, speed, _Limits, LABELS)


def test_limits_shown_in_degrees_read_back_to_the_same_radians() -> None:
    patient = {"lower": list(np.array([-20, 10, -15, -110, -15, 45, -20.5]) * D),
               "upper": list(np.array([20, 55, 15, -45, 15, 95, 20]) * D),
               "max_velocity": [25 * D] * 7}
    ranges, speed = limits_text(patient)
    assert ranges[3] == "-110 to -45" and ranges[6] == "-20.5 to 20" and speed == "25"
    again = limits_from_form(ranges, speed, _Limits, LABELS)
    np.testing.assert_allclose(again.lower, patient["lower"])
    np.testing.assert_allclose(again.upper, patient["upper"])
    np.testing.assert_allclose(again.max_velocity, patient["max_velocity"])
    assert format_range_deg(-0.5 * D, 12.34 * D) == "-0.5 to 12.3"


def test_patient_code_is_required() -> None:
    assert clean_code("  P-014 ") == "P-014"
    with pytest.raises(FormError, match="Patient code"):
        clean_code("   ")
    with pytest.raises(FormError, match="at most 64"):
        clean_code("x" * 65)


# ---------------------------------------------------------------- the exercise form
FORM = ExerciseForm(shape="circle", size_cm="7", centre_cm="60, 0, 50", plane="tilted",
                    tilt_deg="30", direction="side to side", period_s="8", name="")


def test_circle_form_in_cm_is_the_service_body_in_m() -> None:
    body = exercise_body(FORM)
    assert body == {"name": "circle_7cm", "shape": "circle", "centre": [0.6, 0.0, 0.5],
                    "period": 8.0, "plane": "tilted", "tilt_deg": 30.0, "radius": 0.07}
    spec = parse_exercise_form(FORM)
    assert spec.radius == pytest.approx(0.07) and spec.centre == pytest.approx((0.6, 0.0, 0.5))
    assert spec.plane == "tilted" and spec.tilt_deg == 30.0 and spec.period == 8.0


def test_line_and_figure_eight_forms() -> None:
    line = exercise_body(ExerciseForm(**{**FORM.__dict__, "shape": "line", "size_cm": "8",
                                         "direction": "up and down", "name": "Reach up"}))
    assert line == {"name": "reach_up", "shape": "line", "centre": [0.6, 0.0, 0.5],
                    "period": 8.0, "length": 0.08, "direction": [0.0, 0.0, 1.0]}
    eight = parse_exercise_form(ExerciseForm(**{**FORM.__dict__, "shape": "figure-eight",
                                                "size_cm": "12.5", "plane": "vertical"}))
    assert eight.shape == "figure_eight" and eight.size == pytest.approx(0.125)
    assert eight.plane == "vertical" and eight.tilt_deg is None and eight.name == "figure_eight_12_5cm"


@pytest.mark.parametrize("change, field", [
    ({"size_cm": "0"}, words.SIZE_LABEL), ({"size_cm": "51"}, words.SIZE_LABEL),
    ({"size_cm": "big"}, words.SIZE_LABEL), ({"centre_cm": "60, 0"}, words.CENTRE_LABEL),
    ({"centre_cm": "60, x, 50"}, words.CENTRE_LABEL), ({"period_s": "0"}, words.DESIGN_PERIOD_LABEL),
    ({"period_s": "601"}, words.DESIGN_PERIOD_LABEL), ({"tilt_deg": "91"}, words.TILT_LABEL),
    ({"tilt_deg": ""}, words.TILT_LABEL), ({"shape": "square"}, words.SHAPE_LABEL),
    ({"plane": "sideways"}, words.PLANE_LABEL), ({"name": "!!!"}, words.NAME_LABEL),
    ({"shape": "line", "direction": "diagonal"}, words.DIRECTION_LABEL)])
def test_bad_exercise_forms_name_the_field(change: dict, field: str) -> None:
    with pytest.raises(FormError) as err:
        parse_exercise_form(ExerciseForm(**{**FORM.__dict__, **change}))
    assert err.value.field == field, err.value.message


def test_a_tilt_is_ignored_unless_the_plane_is_tilted() -> None:
    body = exercise_body(ExerciseForm(**{**FORM.__dict__, "plane": "horizontal", "tilt_deg": "x"}))
    assert "tilt_deg" not in body and body["plane"] == "horizontal"


@pytest.mark.parametrize("typed, shape, size, name", [
    ("Circle 7 cm!", "circle", 7.0, "circle_7_cm"), ("", "circle", 7.0, "circle_7cm"),
    ("", "line", 7.5, "line_7_5cm"), ("7 up", "line", 3.0, "ex_7_up"),
    ("Große Runde", "circle", 5.0, "gro_e_runde"), ("a" * 80, "circle", 5.0, "a" * 64)])
def test_motion_names_from_what_was_typed(typed: str, shape: str, size: float, name: str) -> None:
    assert motion_name(typed, shape, size) == name


def test_centre_in_cm_to_m() -> None:
    assert parse_centre_cm("(60; -5 50)") == pytest.approx((0.6, -0.05, 0.5))


# ---------------------------------------------------------------- the preview and the words
def test_preview_is_dashed_along_the_closed_path() -> None:
    theta = np.linspace(0, 2 * np.pi, 70, endpoint=False)
    points = np.stack([np.cos(theta), np.sin(theta), np.zeros_like(theta)], axis=1)
    dashes = dashed_segments(points, on=4, off=3)
    assert dashes.shape == (40, 2, 3)  # 10 dashes of 4 segments out of 70
    full = closed_path_segments(points)
    np.testing.assert_array_equal(dashes[:4], full[:4])
    np.testing.assert_array_equal(dashes[4], full[7])
    assert dashed_segments(points[:5]).shape == (5, 2, 3)  # too short to dash
    with pytest.raises(ValueError):
        dashed_segments(points, on=0)


def test_therapy_words() -> None:
    assert words.elapsed_text(0) == "0:00" and words.elapsed_text(125.9) == "2:05"
    assert words.elapsed_text(3723) == "1:02:03"
    assert words.degrees_text(-20.0) == "-20" and words.degrees_text(12.54) == "12.5"
    text = words.build_text(3.8939, 0.0201, 8.0)
    assert "**3.9 s**" in text and "within 0.02 mm" in text and "3.89 s" in text


# ---------------------------------------------------------------- a real console and service
TOKEN = "console-therapy-unit"


@pytest.fixture()
def running(tmp_path: Path) -> Iterator[tuple]:
    from server.config import Settings
    from server.controller import Controller
    from server.therapy.service import TherapyService
    from web.console import Console

    ctl = Controller(Settings(history_path=tmp_path / "history.sqlite3", console=False,
                              simulate=False, token=TOKEN))
    ctl.start()
    service = TherapyService(ctl)
    console = Console(ctl, port=0, token=TOKEN, therapy=service)
    try:
        console.start()
        service.start()
        yield ctl, service, console
    finally:
        console.stop()
        service.stop()
        ctl.stop()


def test_motion_list_follows_added_exercises_and_the_bounds(running: tuple) -> None:
    import cpg

    ctl, _, console = running
    library = {m.name: m for m in console._context.motions}
    circle = ctl.motions["horizontal_circle"].motion
    copy = cpg.FourierMotion(circle.offset, circle.cos, circle.sin, circle.period,
                             name="copied_circle")
    ctl.add_motion(copy, description="the horizontal circle again", client="test")
    added = wait_for(lambda: {m.name: m for m in console._context.motions}.get("copied_circle"),
                     5.0, "the added motion in the console's list")
    assert added.periodic and added.t_min == pytest.approx(library["horizontal_circle"].t_min)
    # its desired path is the end effector of its joint motion: the library circle's path
    assert added.path_m == pytest.approx(library["horizontal_circle"].path_m, rel=1e-3)
    drawn = console._task_path("copied_circle", None)
    designed = console._task_path("horizontal_circle", None)
    gap = np.linalg.norm(drawn[:, None, :] - designed[None, :, :], axis=2).min(axis=1)
    assert gap.max() < 2e-3, f"copied path {gap.max() * 1e3:.2f} mm from the library's"
    # narrower speed limits: T_min grows for every motion, in the console's list too
    lim = ctl.robot_limits
    ctl.set_limits(lim.lower.tolist(), lim.upper.tolist(), (lim.max_velocity / 2).tolist(),
                   client="test")
    doubled = wait_for(lambda: (m := {x.name: x for x in console._context.motions})[
        "copied_circle"].t_min > 1.5 * added.t_min and m, 5.0, "T_min under the new bounds")
    assert doubled["copied_circle"].t_min == pytest.approx(2 * added.t_min, rel=1e-6)
    assert doubled["horizontal_circle"].t_min == pytest.approx(
        2 * library["horizontal_circle"].t_min, rel=1e-6)


def test_report_paths_need_the_login_and_existing_ids(running: tuple) -> None:
    ctl, service, console = running
    base = console.url.rstrip("/")
    wait_for(lambda: service.started, 10.0, "therapy service started")
    patient = service.create_patient("P-7", "", _patient_limits(ctl.robot_limits),
                                     client="test")
    login = httpx.get(f"{base}/icpg/login", headers={"Authorization": f"Bearer {TOKEN}",
                                                     "X-Icpg-Name": "unit"}, timeout=5.0)
    cookie = {"Cookie": login.headers["set-cookie"].split(";")[0]}
    page = f"{base}/icpg/report/patient/{patient['id']}"
    # without the cookie: 401, recorded as a refusal
    assert httpx.get(page, timeout=5.0).status_code == 401
    refused = wait_for(lambda: [e for e in ctl.history.page(limit=20, accepted=False)["items"]
                                if "report without a login" in e["message"]], 5.0,
                       "the refusal in the history")
    assert refused[0]["status_code"] == 401
    answer = httpx.get(page, headers=cookie, timeout=30.0)
    assert answer.status_code == 200 and "P-7" in answer.text
    assert answer.headers["content-type"].startswith("text/html")
    assert "img-src data:" in answer.headers["content-security-policy"]
    for path, status in (("/icpg/report/patient/999999", 404), ("/icpg/report/session/999999", 404),
                         ("/icpg/report/session/999999/recording.csv", 404),
                         ("/icpg/report/session/1234567890123", 404),  # 13 digits
                         ("/icpg/report/session/-1", 404), ("/icpg/report/session/1e3", 404),
                         ("/icpg/report/other/1", 404), ("/icpg/report/", 404)):
        got = httpx.get(f"{base}{path}", headers=cookie, timeout=10.0)
        assert got.status_code == status, (path, got.status_code, got.text[:200])


def test_hub_reads_the_records_and_waits_for_the_service(running: tuple) -> None:
    from server.controller import CommandError
    from server.therapy.service import TherapyService
    from web.control_lock import ControlLock
    from web.therapy_hub import TherapyContext, TherapyHub
    from web.therapy_reports import report_page

    ctl, service, _ = running
    not_yet = TherapyService(ctl)  # a real service before its start()
    page = report_page(not_yet, "session", 1, CommandError)
    assert page.status == 503 and b'http-equiv="refresh"' in page.body
    assert report_page(None, "patient", 1, CommandError).status == 503

    def hub(svc: object) -> TherapyHub:
        return TherapyHub(TherapyContext(service=svc, controller=ctl, lock=ControlLock(),
                                         command_error=CommandError, joint_labels=LABELS,
                                         robot_limits=ctl.robot_limits, on_command=lambda: None))

    waiting = hub(not_yet).read()
    assert not waiting.started and waiting.patients == () and waiting.waiting_s >= 0
    wait_for(lambda: service.started, 10.0, "therapy service started")
    created = service.create_patient("P-9", "notes", _patient_limits(ctl.robot_limits),
                                     client="test")
    view = hub(service).read()
    assert view.started and not view.error and view.session is None
    assert view.patient(created["id"])["code"] == "P-9"
    assert {"horizontal_circle", "vertical_circle"} <= view.playable
    assert view.patient(created["id"] + 1000) is None
    # the latest ended session of a picked patient: every tab's report link, not only the
    # tab that ended it
    assert hub(service).read(picked={created["id"]}).last_session == {}
    first = service.start_session(created["id"], client="test")["id"]
    assert hub(service).read(picked={created["id"]}).last_session == {}      # still running
    service.end_session(first, client="test")
    assert hub(service).read(picked={created["id"]}).last_session == {created["id"]: first}
    assert hub(service).read(picked=set()).last_session == {}


def _patient_limits(robot: cpg.JointLimits) -> cpg.JointLimits:
    """The robot's limits 0.1 rad narrower at each end (what the console's form gives)."""
    return cpg.JointLimits(robot.lower + 0.1, robot.upper - 0.1, robot.max_velocity)


def test_a_patient_deleted_while_its_page_is_drawn_is_404_and_leaves_no_figure(
        running: tuple, monkeypatch: pytest.MonkeyPatch) -> None:
    """The delete lands between reading the patient and drawing the trend (the drawing makes the
    figures folder again): the page answers 404, not 500, and no figure of the deleted patient
    stays on disk."""
    import server.therapy.report as report
    from server.validation import CommandError

    ctl, service, _ = running
    pid = service.create_patient("P-gone", "", ctl.limits, client="test")["id"]
    sid = service.start_session(pid, client="test")["id"]
    time.sleep(0.3)       # a report needs 2 samples (100 Hz of CPG time): end it after a few
    service.end_session(sid, client="test")
    wait_for(lambda: service.get_session(sid)["state"] == "reported", 60.0, "the report")
    assert "P-gone" in service.patient_report(pid)
    folder = ctl.data_dir / f"patient-{pid}"          # server.therapy.context.patient_dir
    draw = report.render_patient_trend

    def deleted_meanwhile(*args, **kwargs):  # noqa: ANN002, ANN003 - render_patient_trend's
        service.delete_patient(pid, client="other tab")
        return draw(*args, **kwargs)

    monkeypatch.setattr(report, "render_patient_trend", deleted_meanwhile)
    with pytest.raises(CommandError) as refused:
        service.patient_report(pid)
    assert refused.value.status_code == 404
    assert not folder.exists()
