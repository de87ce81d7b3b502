"""A patient's reach over REST against a real server (uvicorn in a thread, the real runtime and
build worker processes): the joint limits derived from the reach and returned, the engineer's
joint ranges beside it, exercises refused outside the reach and too fast for it in cm and plain
words, and a session of a reach patient whose exercise keeps the hand in the region."""

from __future__ import annotations

import time

import httpx
import numpy as np
import pytest

from tests.server_support import ServerThread

TOKEN = "reach-test-token"
AUTH = {"Authorization": f"Bearer {TOKEN}"}
REACH = {"start_cm": [50, 0, 40], "forward_cm": 10, "back_cm": 5, "left_cm": 10, "right_cm": 10,
         "up_cm": 12, "down_cm": 5, "top_speed_cm_s": 20}
#: a vertical circle of radius 6 cm centred 4 cm above the start point: inside the reach
CIRCLE = {"name": "reach_circle", "shape": "circle", "radius": 0.06, "centre": [0.5, 0.0, 0.44],
          "plane": "vertical", "period": 8}


@pytest.fixture(scope="module")
def api(tmp_path_factory):
    """A client of a service of its own (its own history), with the token."""
    srv = ServerThread(history_path=tmp_path_factory.mktemp("reach") / "h.sqlite3",
                       token=TOKEN, record_seconds=30.0).start()
    try:
        with httpx.Client(base_url=srv.base_url, headers=AUTH, timeout=180.0) as client:
            yield client
    finally:
        srv.stop()


@pytest.fixture(scope="module")
def robot(api):
    return api.get("/api/robot").json()


def test_a_patient_given_a_reach_gets_derived_limits_returned_and_kept(api, robot):
    began = time.perf_counter()
    r = api.post("/api/patients", json={"code": "P-reach", "reach": REACH})
    took = time.perf_counter() - began
    assert r.status_code == 201, r.text
    patient = r.json()
    print(f"POST /api/patients with a reach: {took * 1e3:.0f} ms")
    assert patient["reach"] == REACH
    limits = patient["limits"]
    lower, upper = np.array(limits["lower"]), np.array(limits["upper"])
    assert np.all(lower >= robot["limits"]["lower"]) and np.all(upper <= robot["limits"]["upper"])
    assert np.all(upper - lower < np.array(robot["limits"]["upper"]) - robot["limits"]["lower"])
    assert np.all(np.array(limits["max_velocity"]) <= robot["limits"]["max_velocity"])
    assert api.get(f"/api/patients/{patient['id']}").json() == patient
    # the engineer's way beside it: joint ranges given with the reach are the ones kept
    wider = {"lower": list(lower - 0.1), "upper": list(upper + 0.1),
             "max_velocity": limits["max_velocity"]}
    wider["lower"] = [max(a, b) for a, b in zip(wider["lower"], robot["limits"]["lower"])]
    wider["upper"] = [min(a, b) for a, b in zip(wider["upper"], robot["limits"]["upper"])]
    both = api.post("/api/patients", json={"code": "P-both", "reach": REACH, "limits": wider})
    assert both.status_code == 201, both.text
    np.testing.assert_allclose(both.json()["limits"]["lower"], wider["lower"])
    assert both.json()["reach"] == REACH
    # an update: a new reach derives new limits; limits alone keep the reach; null forgets it
    pid = patient["id"]
    taller = dict(REACH, up_cm=20)
    changed = api.put(f"/api/patients/{pid}", json={"reach": taller}).json()
    assert changed["reach"] == taller and changed["limits"] != limits
    kept = api.put(f"/api/patients/{pid}", json={"limits": wider}).json()
    assert kept["reach"] == taller and kept["limits"]["lower"] == pytest.approx(wider["lower"])
    assert api.put(f"/api/patients/{pid}", json={"notes": "n"}).json()["reach"] == taller
    gone = api.put(f"/api/patients/{pid}", json={"reach": None}).json()
    assert gone["reach"] is None and gone["limits"] == kept["limits"]
    for code in ("P-reach", "P-both"):
        [p] = [p for p in api.get("/api/patients").json() if p["code"] == code]
        assert api.delete(f"/api/patients/{p['id']}").status_code == 200


def test_a_bad_or_unreachable_reach_is_a_422_naming_it_and_changes_nothing(api):
    before = api.get("/api/patients").json()
    cases = [
        (dict(REACH, forward_cm=-1), "reach.forward_cm"),
        (dict(REACH, up_cm=80), "reach.up_cm"),
        (dict(REACH, top_speed_cm_s=0), "reach.top_speed_cm_s"),
        (dict(REACH, start_cm=[50, 0]), "reach.start_cm"),
        (dict(REACH, back_cm="5"), "reach.back_cm"),
        (dict(REACH, sideways_cm=3), "reach.sideways_cm"),
    ]
    for reach, field in cases:
        r = api.post("/api/patients", json={"code": "P-bad", "reach": reach})
        assert r.status_code == 422, (reach, r.text)
        assert r.json()["field"].startswith(field), r.json()
    r = api.post("/api/patients", json={"code": "P-bad"})
    assert r.status_code == 422 and "reach" in r.json()["detail"] and "limits" in r.json()["detail"]
    far = dict(REACH, start_cm=[150, 0, 40])
    r = api.post("/api/patients", json={"code": "P-far", "reach": far})
    assert r.status_code == 422, r.text
    body = r.json()
    assert body["key"] == "reach" and body["position_cm"] == [150, 0, 40]
    assert body["detail"].startswith("reach: the start point, (150, 0, 40) cm, is out of the arm's "
                                     "reach"), body
    low = dict(REACH, start_cm=[40, 0, 40], back_cm=20, down_cm=15)
    r = api.post("/api/patients", json={"code": "P-low", "reach": low})
    assert r.status_code == 422 and "past its own limit" in r.json()["detail"], r.text
    assert api.get("/api/patients").json() == before
    pid = api.post("/api/patients", json={"code": "P-keep", "reach": REACH}).json()["id"]
    r = api.put(f"/api/patients/{pid}", json={"reach": far})
    assert r.status_code == 422 and r.json()["key"] == "reach"
    assert api.get(f"/api/patients/{pid}").json()["reach"] == REACH
    assert api.delete(f"/api/patients/{pid}").status_code == 200


def test_exercises_outside_the_reach_or_too_fast_for_it_are_refused_in_cm(api):
    pid = api.post("/api/patients", json={"code": "P-ex", "reach": REACH}).json()["id"]
    too_tall = dict(CIRCLE, patient=pid, name="too_tall", radius=0.11)    # its top 15 cm up
    for route in ("/api/exercises/preview", "/api/exercises"):
        r = api.post(route, json=too_tall)
        assert r.status_code == 422, r.text
        body = r.json()
        assert body["reason"] == "outside_reach" and body["key"] == "reach"
        assert body["detail"].startswith("exercise 'too_tall': the circle's top 3 cm, ")
        assert ("outside this patient's reach (up to 12 cm above, 5 cm below, 10 cm to the left "
                "and 10 cm to the right of the start point)") in body["detail"]
    print(body["detail"])
    fast = dict(CIRCLE, patient=pid, name="fast", period=1.5)           # 25.1 cm/s
    r = api.post("/api/exercises/preview", json=fast)
    assert r.status_code == 422, r.text
    body = r.json()
    assert body["key"] == "period" and body["shortest_period_s"] >= 1.9
    assert body["detail"].startswith("exercise 'fast': at 1.5 s per repetition "), body
    print(body["detail"])
    assert "this patient's top speed is 20 cm/s: choose" in body["detail"] or \
        "the arm's joints would turn faster" in body["detail"]
    good = api.post("/api/exercises/preview", json=dict(fast, period=body["shortest_period_s"]))
    assert good.status_code == 200, good.text
    r = api.post("/api/exercises", json=dict(CIRCLE, patient=pid))
    assert r.status_code == 201, r.text
    assert "reach_circle" in [m["name"] for m in api.get("/api/motions").json()]
    assert "too_tall" not in [m["name"] for m in api.get("/api/motions").json()]


@pytest.mark.slow
def test_a_reach_patients_session_keeps_the_hand_in_the_region(api):
    [patient] = [p for p in api.get("/api/patients").json() if p["code"] == "P-ex"]
    limits_id = api.get("/api/state").json()["limits_id"]
    r = api.post("/api/sessions", json={"patient": patient["id"]})
    assert r.status_code == 201, r.text
    sid = r.json()["id"]
    assert r.json()["limits"] == patient["limits"]
    deadline = time.monotonic() + 30
    while not ((s := api.get("/api/state").json())["limits_id"] > limits_id
               and not s["limits_pending"]):
        assert time.monotonic() < deadline, s
        time.sleep(0.1)
    assert api.post("/api/command", json={"motion": "reach_circle"}).status_code == 200
    low = np.array(REACH["start_cm"]) - [REACH["back_cm"], REACH["right_cm"], REACH["down_cm"]]
    high = np.array(REACH["start_cm"]) + [REACH["forward_cm"], REACH["left_cm"], REACH["up_cm"]]
    samples, on_path, q = [], [], []
    end = time.monotonic() + 12.0                # the move onto the circle and a lap of it
    while time.monotonic() < end:
        state = api.get("/api/state").json()
        samples.append(100 * np.array(state["ee"]))
        on_path.append(bool(state["converged"]))
        q.append(state["q"])
        time.sleep(0.05)
    ee, on_path, q = np.array(samples), np.array(on_path), np.array(q)
    past = np.maximum(low - ee, ee - high).max(axis=1)
    print(f"reach session: {len(ee)} samples, the hand at most {max(past.max(), 0):.2f} cm past "
          f"the region ({max(past[on_path].max(initial=0), 0):.2f} cm once on the circle)")
    # every sample inside the joint ranges worked out from the reach; on the circle, the hand
    # inside the region up to the joint margins (about a centimetre). The move onto the circle
    # is bounded in joints, not in the box: it may cross the box's edge by a few cm
    lower, upper = np.array(patient["limits"]["lower"]), np.array(patient["limits"]["upper"])
    assert np.all((q > lower) & (q < upper))
    assert on_path.sum() > 20 and past[on_path].max() < 1.0, past[on_path].max()
    assert api.post(f"/api/sessions/{sid}/end").status_code == 200
