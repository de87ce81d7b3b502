"""Therapy sessions over REST against a real server (uvicorn in a thread, the real runtime
process, the real exercise build worker process): patients and their limits, exercises designed
live, sessions, reports. The narrow-limits test checks every frame of a 30 s stream, and the
session recording of every exercise sample by sample."""

from __future__ import annotations

import csv
import io
import json
import math
import re
import threading
import time

import httpx
import numpy as np
import pytest
from websockets.sync.client import connect

from tests.pg_support import pg_cluster  # noqa: F401 - the session fixture
from tests.server_support import ServerThread

TOKEN = "therapy-test-token"
AUTH = {"Authorization": f"Bearer {TOKEN}"}
CENTRE = [0.6, 0.0, 0.5]
DEG = math.pi / 180


@pytest.fixture(scope="module")
def server(tmp_path_factory):
    # converged: the Lyapunov value below 1e-7 (the default 1e-4 is reached while the hand
    # is still millimetres from a new motion's path)
    srv = ServerThread(history_path=tmp_path_factory.mktemp("therapy") / "h.sqlite3",
                       token=TOKEN, record_seconds=60.0, converged_threshold=1e-7).start()
    yield srv
    srv.stop()


@pytest.fixture(scope="module")
def api(server):
    with httpx.Client(base_url=server.base_url, headers=AUTH, timeout=180.0) as client:
        yield client


@pytest.fixture(scope="module")
def robot(api):
    return api.get("/api/robot").json()


def narrow_limits() -> dict:
    """A narrow range of motion (rad, rad/s): joints 1, 3, 5, 7 within +-5 deg, speed 20 deg/s."""
    return {"lower": [v * DEG for v in (-5, 15, -5, -100, -5, 55, -5)],
            "upper": [v * DEG for v in (5, 50, 5, -48, 5, 86, 5)],
            "max_velocity": [20 * DEG] * 7}


def wide_limits(robot: dict) -> dict:
    lim = robot["limits"]
    return {"lower": [v + 5 * DEG for v in lim["lower"]],
            "upper": [v - 5 * DEG for v in lim["upper"]],
            "max_velocity": list(lim["max_velocity"])}


def state(api: httpx.Client) -> dict:
    return api.get("/api/state").json()


def wait_limits_applied(api: httpx.Client, limits_id: int, timeout: float = 30.0) -> dict:
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        s = state(api)
        if s["limits_id"] >= limits_id and not s["limits_pending"]:
            return s
        time.sleep(0.1)
    raise AssertionError(f"limits {limits_id} not applied after {timeout} s: {state(api)}")


def wait_report(api: httpx.Client, session_id: int, timeout: float = 120.0) -> dict:
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        s = api.get(f"/api/sessions/{session_id}").json()
        if s["state"] not in ("running", "reporting"):
            return s
        time.sleep(0.3)
    raise AssertionError(f"no report for session {session_id} after {timeout} s")


def snapshot(api: httpx.Client) -> tuple:
    """What bad input must not change: patients, sessions, motions, the bounds in force."""
    return (api.get("/api/patients").json(), api.get("/api/sessions").json(),
            [m["name"] for m in api.get("/api/motions").json()], state(api)["limits_id"])


def csv_rows(text: str) -> tuple[list[str], list[list[str]]]:
    rows = list(csv.reader(io.StringIO(text)))
    return rows[0], [r for r in rows[1:] if r]


def runs(header: list[str], rows: list[list[str]]) -> list[tuple[str, list[list[str]]]]:
    """Consecutive samples of one periodic motion (holds left out), as the report's exercises."""
    m, p = header.index("motion"), header.index("period")
    out: list[tuple[str, list[list[str]]]] = []
    for row in rows:
        key = row[m] if row[p] != "" else None
        if out and out[-1][0] == key:
            out[-1][1].append(row)
        else:
            out.append((key, [row]))
    return [(k, r) for k, r in out if k is not None and len(r) > 1]


def png_ok(content: bytes) -> None:
    """A PNG that decodes and is not blank (many colours, real contrast)."""
    from matplotlib import image

    assert content[:8] == b"\x89PNG\r\n\x1a\n"
    img = image.imread(io.BytesIO(content), format="png")
    assert img.shape[0] > 100 and img.shape[1] > 100
    rgb = img[..., :3].reshape(-1, 3)
    assert float(rgb.std()) > 0.05, "the figure is blank"
    assert len(np.unique((rgb * 255).astype(np.uint8), axis=0)) > 20, "the figure has almost no content"


# ------------------------------------------------------------------------------- auth
def test_every_therapy_call_needs_the_token(server):
    with httpx.Client(base_url=server.base_url, timeout=30.0) as anon:
        for method, path, body in (("GET", "/api/patients", None), ("GET", "/api/sessions", None),
                                   ("POST", "/api/patients", {"code": "X", "limits": narrow_limits()}),
                                   ("POST", "/api/sessions", {"patient": 1}),
                                   ("POST", "/api/exercises", {"patient": 1}),
                                   ("GET", "/api/patients/1/report", None),
                                   ("GET", "/api/sessions/1/report", None),
                                   ("GET", "/api/sessions/1/recording.csv", None)):
            r = anon.request(method, path, json=body)
            assert r.status_code == 401, (method, path, r.text)


# ------------------------------------------------------------------------------- patients
def test_patients_crud_and_bad_input_gets_422_naming_the_field_and_changes_nothing(api, robot):
    r = api.post("/api/patients", json={"code": "P-crud", "notes": "right arm",
                                        "limits": narrow_limits()})
    assert r.status_code == 201, r.text
    patient = r.json()
    pid = patient["id"]
    assert patient["code"] == "P-crud" and patient["notes"] == "right arm"
    np.testing.assert_allclose(patient["limits"]["lower"], narrow_limits()["lower"])
    assert patient["exercises"] == [] and patient["session"] is None
    assert api.get(f"/api/patients/{pid}").json()["code"] == "P-crud"
    assert any(p["id"] == pid for p in api.get("/api/patients").json())

    before = snapshot(api)
    good = narrow_limits()
    wrong_len = dict(good, lower=good["lower"][:6])
    above = json.loads(json.dumps(good))
    above["upper"][1] = robot["limits"]["upper"][1] + 0.1
    crossed = json.loads(json.dumps(good))
    crossed["lower"][3], crossed["upper"][3] = -1.0, -1.2
    slow = dict(good, max_velocity=[0.0] * 7)
    as_text = dict(good, lower=[str(v) for v in good["lower"]])
    cases = [
        ({"notes": "", "limits": good}, "code"),
        ({"code": "has space", "limits": good}, "code"),
        ({"code": "P-x"}, "limits"),
        ({"code": "P-x", "limits": wrong_len}, "limits.lower"),
        ({"code": "P-x", "limits": above}, "limits.upper"),
        ({"code": "P-x", "limits": crossed}, "limits.lower"),
        ({"code": "P-x", "limits": slow}, "limits.max_velocity"),
        ({"code": "P-x", "limits": as_text}, "lower"),
        ({"code": "P-x", "limits": good, "name": "Jane Doe"}, "name"),
    ]
    for body, field in cases:
        r = api.post("/api/patients", json=body)
        assert r.status_code == 422, (body, r.text)
        text = r.text
        assert field in text, (field, text)
    r = api.post("/api/patients", json={"code": "P-x", "limits": above})
    assert r.json()["joint"] == robot["joints"][1] and r.json()["key"] == "limits.upper"
    r = api.post("/api/patients", json={"code": "P-crud", "limits": good})
    assert r.status_code == 409 and "P-crud" in r.json()["detail"]
    # updates: bad ones change nothing, a good one changes only what it names
    assert api.put(f"/api/patients/{pid}", json={"limits": above}).status_code == 422
    assert api.put(f"/api/patients/{pid}", json={"code": ""}).status_code == 422
    assert api.put("/api/patients/999999", json={"notes": "x"}).status_code == 404
    assert api.get("/api/patients/999999").status_code == 404
    assert api.get("/api/patients/0").status_code == 422
    # sessions and exercises: unknown patient, wrong types, bad forms
    for body in ({}, {"patient": 999999}, {"patient": "1"}, {"patient": True}, {"patient": -1}):
        r = api.post("/api/sessions", json=body)
        assert r.status_code == 422 and "patient" in r.text, (body, r.text)
    circle = {"patient": pid, "name": "c_bad", "shape": "circle", "radius": 0.07, "centre": CENTRE,
              "plane": "horizontal", "period": 8}
    bad_forms = [
        ({k: v for k, v in circle.items() if k != "patient"}, "patient"),
        (dict(circle, patient=999999), "patient"),
        (dict(circle, patient="one"), "patient"),
        (dict(circle, radius=-0.07), "radius"),
        (dict(circle, radius="big"), "radius"),
        (dict(circle, shape="square"), "shape"),
        (dict(circle, plane="tilted"), "tilt_deg"),
        (dict(circle, name="Bad Name"), "name"),
        (dict(circle, centre=[0.6, 0.0]), "centre"),
        (dict(circle, period=0), "period"),
        (dict(circle, colour="red"), "colour"),
    ]
    for body, field in bad_forms:
        r = api.post("/api/exercises", json=body)
        assert r.status_code == 422, (body, r.text)
        assert field in r.text, (field, r.text)
    assert api.post("/api/sessions/999999/end").status_code == 404
    assert api.get("/api/sessions/999999").status_code == 404
    assert api.get("/api/sessions/999999/report").status_code == 404
    assert api.get("/api/sessions/999999/recording.csv").status_code == 404
    assert api.get("/api/patients/999999/report").status_code == 404
    assert snapshot(api) == before

    assert api.put(f"/api/patients/{pid}", json={"notes": "left arm"}).json()["notes"] == "left arm"
    page = api.get(f"/api/patients/{pid}/report")
    assert page.status_code == 200 and "No session report yet" in page.text
    r = api.delete(f"/api/patients/{pid}")
    assert r.status_code == 200 and r.json()["deleted"] is True
    assert api.get(f"/api/patients/{pid}").status_code == 404
    assert api.delete(f"/api/patients/{pid}").status_code == 404


# ------------------------------------------------------------------------------- narrow limits
def test_an_empty_session_has_a_report_and_the_patients_progress_page_opens(api, robot):
    """A session ended before any exercise: its report and the patient's progress page render
    (200, the missing measures as "-"), also beside a second session, instead of a 500."""
    pid = api.post("/api/patients", json={"code": "P-empty", "limits": wide_limits(robot)}).json()["id"]
    for _ in range(2):
        sid = api.post("/api/sessions", json={"patient": pid}).json()["id"]
        assert api.post(f"/api/sessions/{sid}/end").status_code == 200
        session = wait_report(api, sid)
        assert session["state"] == "reported", session
        r = api.get(f"/api/sessions/{sid}/report", params={"inline": "false"})
        assert r.status_code == 200 and "nan" not in r.text.lower(), r.text[:500]
        page = api.get(f"/api/patients/{pid}/report", params={"inline": "false"})
        assert page.status_code == 200, page.text[:500]
        assert "<td>-</td>" in page.text and "nan" not in page.text.lower()
    assert page.text.count("<tr><td>") == 2
    assert api.delete(f"/api/patients/{pid}").status_code == 200


def test_every_422_has_the_shape_of_the_services_own_refusals(api, robot):
    """A request the routes cannot read answers like every other refusal: one line in `detail`
    naming the field and what is allowed, the field in `field`, pydantic's errors in `errors`
    (body, query and the exercise form alike), as the OpenAPI's InvalidRequest says."""
    patient = api.post("/api/patients", json={"code": "P-422", "limits": wide_limits(robot)}).json()["id"]
    cases = [
        (api.put("/api/mode", json={"gamma": "fast"}), "gamma"),
        (api.post("/api/exercises/preview", json={"patient": patient, "name": "big", "shape": "circle", "radius": 10,
                                                  "centre": CENTRE, "plane": "horizontal",
                                                  "period": 8}), "radius"),
        (api.get("/api/history", params={"limit": "many"}), "limit"),
        (api.post("/api/sessions/1/sets", json={"sets": [{"exercise": "x", "repetitions": 0}]}),
         "sets.0.repetitions"),
    ]
    for r, field in cases:
        assert r.status_code == 422, r.text
        body = r.json()
        assert isinstance(body["detail"], str) and body["detail"].startswith(f"{field}: "), body
        assert body["field"] == field and body["errors"], body
        assert {"type", "loc", "msg"} <= set(body["errors"][0])
    # the OpenAPI: a route's 422 is a refusal (Error: `detail` a string, facts beside it) or,
    # where the route names none of its own, the InvalidRequest above
    schema = api.get("/openapi.json").json()
    components = schema["components"]["schemas"]
    assert components["Error"]["properties"]["detail"]["type"] == "string"
    assert {"field", "errors"} <= set(components["InvalidRequest"]["required"])
    assert "HTTPValidationError" not in components
    for path, operations in schema["paths"].items():
        for method, operation in operations.items():
            answer = operation["responses"].get("422")
            if answer is not None:
                ref = answer["content"]["application/json"]["schema"]["$ref"]
                assert ref.rsplit("/", 1)[1] in ("Error", "InvalidRequest"), (method, path, ref)
    assert api.delete(f"/api/patients/{patient}").status_code == 200


@pytest.mark.slow
@pytest.mark.long
def test_narrow_patient_session_refuses_outside_plays_inside_and_reports_two_exercises(api, server, robot):
    limits = narrow_limits()
    lower, upper = np.array(limits["lower"]), np.array(limits["upper"])
    vmax = np.array(limits["max_velocity"])
    pid = api.post("/api/patients", json={"code": "P-narrow", "limits": limits}).json()["id"]
    limits_id = state(api)["limits_id"]
    r = api.post("/api/sessions", json={"patient": pid})
    assert r.status_code == 201, r.text
    sid = r.json()["id"]
    assert r.json()["state"] == "running"
    wait_limits_applied(api, limits_id + 1)
    np.testing.assert_allclose(server.controller.limits.lower, lower)
    assert api.get(f"/api/patients/{pid}").json()["session"] == sid
    assert api.post("/api/sessions", json={"patient": pid}).status_code == 409   # one at a time
    assert api.delete(f"/api/patients/{pid}").status_code == 409                 # while it runs

    # outside the patient's range: refused naming the joint, nothing changes
    before = state(api)
    r = api.post("/api/command", json={"motion": "horizontal_circle"})
    assert r.status_code == 422 and r.json()["joint"] in (0, 6), r.text
    r = api.post("/api/exercises", json={"patient": pid, "name": "wide_circle", "shape": "circle",
                                         "radius": 0.07, "centre": CENTRE, "plane": "horizontal",
                                         "period": 10})
    assert r.status_code == 422, r.text
    refusal = r.json()
    assert refusal["reason"] == "position_limit" and refusal["joint"] in robot["joints"]
    j = refusal["joint_index"]
    assert refusal["limit"] in ("lower", "upper")
    assert refusal["bound"] == pytest.approx((lower if refusal["limit"] == "lower" else upper)[j])
    assert refusal["point"] is not None and len(refusal["position"]) == 3
    assert refusal["joint"] in refusal["detail"] and "allowed" in refusal["detail"]
    assert "wide_circle" not in [m["name"] for m in api.get("/api/motions").json()]
    assert state(api)["motion"] == before["motion"] and state(api)["limits_id"] == before["limits_id"]

    # a second exercise designed live inside the range: a vertical reach, to be played as a
    # program of sets; every set is checked first (422 naming the set)
    r = api.post("/api/exercises", json={"patient": pid, "name": "reach_up", "shape": "line",
                                         "length": 0.08, "centre": CENTRE, "direction": [0, 0, 1],
                                         "period": 8, "samples": 128})
    assert r.status_code == 201, r.text
    built = r.json()
    assert built["name"] == "reach_up" and 0 < built["t_min"] < 8 and built["fit_error_mm"] < 0.06
    assert len(built["path"]) == 128
    for bad, words in (({"sets": [{"exercise": "nope", "repetitions": 2}]}, "reach_up"),
                       ({"sets": [{"exercise": "reach_up", "repetitions": 0}]}, "repetitions"),
                       ({"sets": [{"exercise": "reach_up", "repetitions": 2, "minutes": 1}]},
                        "exactly one"),
                       ({"sets": [{"exercise": "centre", "minutes": 1}]}, "posture"),
                       ({"sets": [{"exercise": "reach_up", "period": 0.5, "repetitions": 2}]},
                        "T_min"),
                       ({"sets": [], "rest_s": 1}, "sets"),
                       ({"sets": [{"exercise": "reach_up", "minutes": 1}], "rest_s": -1}, "rest_s")):
        r = api.post(f"/api/sessions/{sid}/sets", json=bad)
        assert r.status_code == 422 and words in r.text, (bad, r.text)
    assert api.get("/api/program").json()["state"] != "running"
    assert api.post("/api/sessions/999999/sets", json={
        "sets": [{"exercise": "reach_up", "repetitions": 2}]}).status_code == 404

    # inside: played, every frame of the stream inside the patient's limits: the forward line
    # for two periods and a few seconds (the arm joins it first, a few seconds that count no
    # repetition), then (sent from another thread while the stream is read) the sets: 2
    # repetitions of the reach and a rest
    motions = {m["name"]: m for m in api.get("/api/motions").json()}
    period = max(8.0, 1.2 * motions["forward_line"]["t_min"])
    assert motions["forward_line"]["t_min"] > 3.4 * 1.9          # T_min is the patient's (20 deg/s)
    # the arm is still inside the new limits after the session starts: Play plays at once
    assert api.post("/api/command", json={"motion": "forward_line", "period": period}).status_code == 200
    assert state(api)["station"] == "moving"
    answers: list = []
    line_s = 2.0 * period + 4.0

    def play_sets() -> None:
        time.sleep(line_s)
        with httpx.Client(base_url=server.base_url, headers=AUTH, timeout=30.0) as other:
            answers.append(other.post(f"/api/sessions/{sid}/sets", json={
                "sets": [{"exercise": "reach_up", "period": 8, "repetitions": 2}], "rest_s": 1}))

    sender = threading.Thread(target=play_sets, daemon=True)
    frames, seen = 0, set()
    deadline = time.monotonic() + line_s + 18.0
    with connect(f"{server.ws_url}/ws/reference?rate=1000",
                 additional_headers=AUTH) as ws:
        sender.start()
        while time.monotonic() < deadline:
            f = json.loads(ws.recv(timeout=5.0))
            q, dq = np.array(f["q"]), np.array(f["dq"])
            assert np.all(q > lower) and np.all(q < upper), f
            assert np.all(np.abs(dq) <= vmax * (1 + 1e-9)), f
            frames += 1
            seen.add(f["motion"])
    sender.join(30.0)
    assert frames > (line_s + 18.0) * 50 and {"forward_line", "reach_up"} <= seen, (frames, seen)
    print(f"narrow limits: {frames} stream frames over {line_s + 18.0:.0f} s "
          f"({', '.join(sorted(seen))}), all "
          "inside the patient's limits")
    [r] = answers
    assert r.status_code == 200, r.text
    assert [e["motion"] for e in r.json()["program"]["entries"]] == ["reach_up", "rest"]
    deadline = time.monotonic() + 60.0
    while api.get("/api/program").json()["state"] != "finished":
        assert time.monotonic() < deadline, api.get("/api/program").json()
        time.sleep(0.2)
    s = state(api)
    # resting after the last set: the station is still (the next Play plays at once)
    assert s["motion"] == "hold" and s["held"] and s["station"] == "still"
    saved = api.get(f"/api/patients/{pid}").json()
    assert [e["name"] for e in saved["exercises"]] == ["reach_up"]
    assert saved["last_exercise"]["shape"] == "line"

    limits_id = state(api)["limits_id"]
    r = api.post(f"/api/sessions/{sid}/end")
    assert r.status_code == 200 and r.json()["state"] in ("reporting", "reported"), r.text
    wait_limits_applied(api, limits_id + 1)
    np.testing.assert_allclose(server.controller.limits.lower, robot["limits"]["lower"])
    assert api.post(f"/api/sessions/{sid}/end").status_code == 409
    # her exercise plays only in her session, inside her limits: not under the robot's
    r = api.post("/api/command", json={"motion": "reach_up"})
    assert r.status_code == 409 and "only in their session" in r.json()["detail"], r.text
    r = api.post("/api/program", json={"entries": [{"t": 0, "motion": "reach_up"}]})
    assert r.status_code == 409, r.text
    session = wait_report(api, sid)
    assert session["state"] == "reported", session
    assert session["lost"] == 0 and session["rows"] > 20 * 100 * 0.8

    # the recording: every sample of the two exercises inside the patient's range; the report's
    # repetitions are the phase each exercise travelled
    header, rows = csv_rows(api.get(f"/api/sessions/{sid}/recording.csv").text)
    assert len(rows) == session["rows"]
    qcols = [header.index(f"q_{j}") for j in robot["joints"]]
    played = [(name, seg) for name, seg in runs(header, rows) if name in ("forward_line", "reach_up")]
    assert [name for name, _ in played] == ["forward_line", "reach_up"]
    exercises = session["exercises"]
    assert [e["motion"] for e in exercises][-2:] == ["forward_line", "reach_up"]
    for (name, seg), ex in zip(played, exercises[-2:]):
        q = np.array([[float(r[c]) for c in qcols] for r in seg])
        assert np.all(q > lower) and np.all(q < upper), name
        # the phase travelled with the hand on the path (the recording's settled rows): joining
        # the motion counts nothing, as the runtime counts a set's repetitions
        before = rows[rows.index(seg[0]) - 1]
        column = {c: np.array([float(r[header.index(c)]) for r in seg])
                  for c in ("period", "t", "settled", "set", "reps")}
        phase = np.array([float(r[header.index("phase")]) for r in [before, *seg]])
        per, t = column["period"], column["t"]
        step = np.diff(phase)
        moving = (step >= 0) & (step < per / 2)          # a resume re-anchors the phase: not travel
        on_path = moving & (column["settled"] > 0.5)
        travelled = float(np.sum(step[on_path] / per[on_path]))
        assert ex["cycles"] == pytest.approx(travelled, abs=0.02), (name, ex)
        assert ex["settling_s"] > 0, ex                  # it joined the motion first
        if column["set"][-1] > 0:
            # a set: the runtime's own count, its last value within a recording interval of it
            assert ex["repetitions"] == math.floor(column["reps"][-1] + 1.5 * 0.01 / per[-1]
                                                   + 1e-9), (name, ex)
        else:
            # by hand: whole cycles, the last counted when it ends within one 10 ms sample, plus
            # one sample for each step where the phase re-anchored
            slack = 1.01 + int(np.sum(~moving))
            assert ex["repetitions"] == math.floor(travelled + slack * 0.01 / float(per[-1])
                                                   + 1e-9), (name, ex)
        assert ex["repetitions"] >= 1
        # and the phase ran at rate 1: cycles = time on the path / period, within one
        on_path_s = float(np.sum(column["settled"] > 0.5)) * 0.01
        assert abs(ex["cycles"] - on_path_s / float(np.median(per))) < 1.0, (name, ex)
    assert exercises[-1]["repetitions"] == 2 and exercises[-1]["cycles"] == pytest.approx(2.0, abs=0.01)
    assert session["summary"]["repetitions"] == sum(e["repetitions"] for e in exercises)
    print("session report: " + ", ".join(f"{e['motion']} {e['repetitions']} repetitions "
                                         f"({e['cycles']:.3f} cycles)" for e in exercises))

    page = api.get(f"/api/sessions/{sid}/report", params={"inline": "false"})
    assert page.status_code == 200 and page.headers["content-type"].startswith("text/html")
    assert "P-narrow" in page.text and "reach_up" in page.text
    assert "img-src 'self' data:" in page.headers["content-security-policy"]
    assert page.headers["x-content-type-options"] == "nosniff"
    sources = re.findall(r'<img src="([^"]+)"', page.text)
    assert len(sources) == 3 * len(exercises) and all(s.startswith("figures/") for s in sources)
    for src in sources:
        fig = api.get(f"/api/sessions/{sid}/{src}")
        assert fig.status_code == 200 and fig.headers["content-type"] == "image/png"
        png_ok(fig.content)
    assert 'href="recording.csv"' in page.text
    # what happened: the commands and the program's steps, and no fault
    assert "What happened" in page.text and "program step" in page.text and "refused" in page.text
    assert re.search(r'<div class="v">0</div><div class="k">faults</div>', page.text)
    # by default the figures are in the page: `curl .../report > report.html` keeps them
    saved = api.get(f"/api/sessions/{sid}/report")
    assert saved.text.count('src="data:image/png;base64,') == len(sources)
    assert "default-src 'none'; img-src data:;" in saved.headers["content-security-policy"]
    for bad in ("..%2Fh.sqlite3", "nope.png", "ex1_path.txt"):
        assert api.get(f"/api/sessions/{sid}/figures/{bad}").status_code == 404
    trend = api.get(f"/api/patients/{pid}/report", params={"inline": "false"})
    assert trend.status_code == 200 and f"../../sessions/{sid}/report" in trend.text
    assert api.get(f"/api/patients/{pid}/report").text.count('src="data:image/png;base64,') == 1
    png_ok(api.get(f"/api/patients/{pid}/figures/trend.png").content)


# ------------------------------------------------------------------------------- tilted circle
@pytest.mark.slow
def test_tilted_7cm_circle_built_previewed_played_and_followed_within_1mm(api, robot):
    pid = api.post("/api/patients", json={"code": "P-wide", "limits": wide_limits(robot)}).json()["id"]
    sid = api.post("/api/sessions", json={"patient": pid}).json()["id"]
    form = {"patient": pid, "name": "tilted7", "shape": "circle", "radius": 0.07,
            "centre": CENTRE, "plane": "tilted", "tilt_deg": 30, "period": 8}
    names = [m["name"] for m in api.get("/api/motions").json()]
    preview = api.post("/api/exercises/preview", json=form)           # drawn while designing
    assert preview.status_code == 200 and len(preview.json()["path"]) == 256, preview.text
    assert [m["name"] for m in api.get("/api/motions").json()] == names
    assert api.get(f"/api/patients/{pid}").json()["exercises"] == []
    r = api.post("/api/exercises", json=form)
    assert r.status_code == 201, r.text
    built = r.json()
    assert set(built) >= {"name", "t_min", "fit_error_mm", "path"}
    assert 0 < built["t_min"] < 8 and built["fit_error_mm"] < 0.05 + 1e-9
    assert built["path"] == preview.json()["path"] and built["t_min"] == preview.json()["t_min"]
    path = np.array(built["path"])
    t = 30 * DEG
    n = np.array([-math.sin(t), 0.0, math.cos(t)])               # the tilted plane's normal
    d = path - np.array(CENTRE)
    np.testing.assert_allclose(np.linalg.norm(d, axis=1), 0.07, atol=1e-9)
    np.testing.assert_allclose(d @ n, 0.0, atol=1e-9)
    motions = {m["name"]: m for m in api.get("/api/motions").json()}
    assert motions["tilted7"]["kind"] == "periodic" and motions["tilted7"]["nominal_period"] == 8
    wait_limits_applied(api, state(api)["limits_id"])
    assert api.post("/api/command", json={"motion": "tilted7"}).status_code == 200
    assert state(api)["station"] == "moving"        # still after the session start: it plays

    def distance(s: dict) -> float:
        """The end effector's distance to the designed circle, m."""
        ee = np.array(s["ee"]) - np.array(CENTRE)
        h = ee @ n
        return math.hypot(h, np.linalg.norm(ee - h * n) - 0.07)

    # once converged (the Lyapunov value below the fixture's threshold), the hand stays within
    # 1 mm of the circle for a whole period
    deadline = time.monotonic() + 90.0
    while not ((s := state(api))["converged"] and s["motion"] == "tilted7"):
        assert time.monotonic() < deadline, f"not converged on the circle: {s}"
        time.sleep(0.1)
    distances = []
    end = time.monotonic() + 8.0                                  # one period
    while time.monotonic() < end:
        distances.append(distance(state(api)))
        time.sleep(0.05)
    assert len(distances) > 40
    assert max(distances) < 1e-3, (f"end effector {max(distances) * 1e3:.3f} mm from the circle",
                                   [round(d * 1e3, 3) for d in distances])
    print(f"tilted 7 cm circle: {len(distances)} samples over a period, end effector at most "
          f"{max(distances) * 1e3:.3f} mm from it; t_min {built['t_min']:.2f} s, fit "
          f"{built['fit_error_mm']:.4f} mm")

    assert api.post(f"/api/sessions/{sid}/end").status_code == 200
    session = wait_report(api, sid)
    assert session["state"] == "reported", session
    circle = [e for e in session["exercises"] if e["motion"] == "tilted7"]
    assert len(circle) == 1 and circle[0]["path_error_mean_mm"] < 5.0


# ------------------------------------------------------------------------------- restart
@pytest.mark.slow
@pytest.mark.long           # after the narrow patient's session (its saved exercise)
def test_after_a_restart_a_session_adds_the_patients_saved_exercises_again(server, api, tmp_path):
    """Runs last: stops the module's server and starts a new one on the same database."""
    pid = next(p["id"] for p in api.get("/api/patients").json() if p["code"] == "P-narrow")
    history_path = server.settings.history_path
    server.stop()
    again = ServerThread(history_path=history_path, token=TOKEN, record_seconds=60.0).start()
    try:
        with httpx.Client(base_url=again.base_url, headers=AUTH, timeout=120.0) as http:
            assert "reach_up" not in [m["name"] for m in http.get("/api/motions").json()]
            patient = http.get(f"/api/patients/{pid}").json()
            assert [e["name"] for e in patient["exercises"]] == ["reach_up"]
            saved = http.get(f"/api/patients/{pid}/exercises").json()
            assert saved[0]["playable"] is False and len(saved[0]["path"]) == 128
            r = http.post("/api/sessions", json={"patient": pid})
            assert r.status_code == 201 and r.json()["exercises_skipped"] == [], r.text
            motions = {m["name"]: m for m in http.get("/api/motions").json()}
            assert motions["reach_up"]["t_min"] == pytest.approx(saved[0]["t_min"], rel=1e-6)
            assert http.get(f"/api/patients/{pid}/exercises").json()[0]["playable"] is True
            sid = r.json()["id"]
            wait_limits_applied(http, state(http)["limits_id"])
            assert http.post("/api/command", json={"motion": "reach_up"}).status_code == 200
            assert state(http)["station"] == "moving"
            time.sleep(1.0)
            assert http.post(f"/api/sessions/{sid}/end").status_code == 200
            assert wait_report(http, sid)["state"] in ("reported", "failed")
            # the earlier sessions' reports are still served
            assert len(http.get("/api/sessions", params={"patient": pid}).json()) == 2
    finally:
        again.stop()


# ------------------------------------------------------------------------------- PostgreSQL
def test_patient_and_session_stores_on_postgresql(pg_cluster):  # noqa: F811 - the fixture
    """The therapy tables through migration 0003 on PostgreSQL: unique codes and exercise
    names, a patient's sessions and exercises deleted with them, other stations' rows shared."""
    from server.config import Settings
    from server.storage import History
    from server.storage.therapy import Conflict, PatientStore, SessionStore

    url = pg_cluster.create_database("therapy")
    one = History.from_settings(Settings(console=False, database_url=url, station="robot-1"))
    two = History.from_settings(Settings(console=False, database_url=url, station="robot-2"))
    try:
        patients, sessions = PatientStore(one), SessionStore(one)
        lim = narrow_limits()
        pid = patients.create(code="P-pg", notes="Ärztin ✓", limits=lim)
        with pytest.raises(Conflict):
            PatientStore(two).create(code="P-pg", notes="", limits=lim)
        patients.add_exercise(pid, name="c7", description="circle", spec={"shape": "circle"},
                              record={"name": "c7"}, path=[[0.6, 0.0, 0.5]], t_min=2.4,
                              fit_error_mm=0.02)
        with pytest.raises(Conflict):
            patients.add_exercise(pid, name="c7", description="", spec={}, record={}, path=[],
                                  t_min=1.0, fit_error_mm=0.0)
        sid = sessions.create(pid, limits=lim, started=time.time())
        sessions.update(sid, state="reported", summary={"repetitions": 3}, rows=10)
        other = SessionStore(two).create(pid, limits=lim, started=time.time())
        got = PatientStore(two).get(pid)
        assert got.notes == "Ärztin ✓" and got.last_exercise == {"shape": "circle"}
        np.testing.assert_allclose(got.limits["upper"], lim["upper"])
        assert [s.id for s in SessionStore(two).list(patient_id=pid)] == [sid, other]
        assert [s.id for s in SessionStore(two).list(station_only=True)] == [other]
        assert sessions.get(sid).summary == {"repetitions": 3}
        assert patients.delete(pid) is True
        assert sessions.get(sid) is None and sessions.get(other) is None
        assert patients.exercises(pid) == [] and patients.count() == 0
        # a session report's "what happened": this station's events in a time window, oldest first
        from server.storage import Event
        t0 = time.time() + 1000.0
        for k, (history, kind) in enumerate(((one, "command"), (two, "command"), (one, "fault"),
                                             (one, "hold"))):
            history.record(Event(kind=kind, accepted=kind != "fault", client="test",
                                 message=f"event {k}", ts=t0 + k))
        assert [(e["kind"], e["message"]) for e in one.between(t0, t0 + 2.5)] == [
            ("command", "event 0"), ("fault", "event 2")]
        assert [e["message"] for e in one.between(t0, t0 + 10, limit=1)] == ["event 0"]
    finally:
        one.close()
        two.close()

