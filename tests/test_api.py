"""Every REST endpoint against a real uvicorn server on a free loopback port (auth off)."""

from __future__ import annotations

import csv
import io
import math

import httpx
import pytest

from tests.server_support import ServerThread, assert_healthy_but_for_the_host


@pytest.fixture(scope="module")
def server(tmp_path_factory):
    srv = ServerThread(history_path=tmp_path_factory.mktemp("api") / "history.sqlite3").start()
    yield srv
    srv.stop()


@pytest.fixture()
def http(server):
    with httpx.Client(base_url=server.base_url, timeout=10.0, headers={"X-ICPG-Client": "pytest"}) as client:
        yield client


@pytest.fixture(scope="module")
def motions(server):
    return {m["name"]: m for m in httpx.get(f"{server.base_url}/api/motions").json()}


def periodic(motions) -> list[str]:
    return [n for n, m in motions.items() if m["kind"] == "periodic"]


def test_health_robot_motions(http, motions):
    health = http.get("/api/health").json()
    assert_healthy_but_for_the_host(health)
    robot = http.get("/api/robot").json()
    assert robot["name"] == "iiwa" and robot["n"] == 7 and len(robot["joints"]) == 7
    lim = robot["limits"]
    assert all(lo < hi for lo, hi in zip(lim["lower"], lim["upper"]))
    assert lim["max_velocity"] == pytest.approx([math.radians(40)] * 7)
    assert robot["gains"]["B"] == [15.0] * 7 and robot["loop_rate"] == 1000.0
    for m in motions.values():
        assert set(m) == {"name", "kind", "nominal_period", "t_min", "description"}
        if m["kind"] == "periodic":
            assert 0 < m["t_min"] < m["nominal_period"]
        else:
            assert m["nominal_period"] is None and m["t_min"] == 0


def test_state_has_everything(http):
    state = http.get("/api/state").json()
    for key in ("time", "phase", "motion", "period", "gamma", "q", "dq", "ddq", "ee", "mq", "mdq",
                "lyapunov", "converged", "loop"):
        assert key in state
    assert len(state["q"]) == 7 and len(state["ee"]) == 3
    assert state["converged"] == (state["lyapunov"] < state["converged_threshold"])
    loop = state["loop"]
    assert loop["target_rate_hz"] == 1000.0 and loop["ticks"] > 0
    for key in ("rate_hz", "mean_period_ms", "p99_period_ms", "overruns"):
        assert key in loop


def test_command_switches_motion_and_period(http, motions):
    name = periodic(motions)[1]
    r = http.post("/api/command", json={"motion": name, "period": 7.5})
    assert r.status_code == 200, r.text
    body = r.json()
    assert body["new"]["motion"] == name and body["new"]["period"] == 7.5
    assert set(body["changed"]) <= {"motion", "period"}
    r = http.post("/api/command", json={"period": 9.0})
    assert r.json()["new"] == {**body["new"], "period": 9.0}
    state = http.get("/api/state").json()
    assert state["motion"] == name and state["period"] == 9.0


def test_unknown_motion_is_422_listing_valid_names(http, motions):
    r = http.post("/api/command", json={"motion": "moonwalk"})
    assert r.status_code == 422
    body = r.json()
    assert body["valid"] == list(motions)
    assert all(name in body["detail"] for name in motions)


def test_period_below_t_min_is_422_stating_t_min(http, motions):
    name = periodic(motions)[0]
    r = http.post("/api/command", json={"motion": name, "period": motions[name]["t_min"] / 2})
    assert r.status_code == 422
    assert r.json()["t_min"] == pytest.approx(motions[name]["t_min"])
    assert "T_min" in r.json()["detail"]


@pytest.mark.parametrize("raw", [
    '{"period": NaN}', '{"period": Infinity}', '{"period": -Infinity}', '{"period": 1e999}',
    '{"period": "7"}', '{"period": true}', '{"period": -3}', '{"period": 0}', '{"motion": 5}',
    '{"motion": "x", "extra": 1}', '{"period": 7', 'not json', '[]', '{}', '{"motion": null}'])
def test_malformed_commands_are_422(http, raw):
    r = http.post("/api/command", content=raw, headers={"content-type": "application/json"})
    assert r.status_code == 422, r.text
    assert "detail" in r.json()


@pytest.mark.parametrize("raw", ['{"gamma": NaN}', '{"gamma": -1}', '{"gamma": 1e999}',
                                 '{"gamma": "10"}', '{"gamma": 1000000}', '{}'])
def test_bad_mode_is_422(http, raw):
    r = http.put("/api/mode", content=raw, headers={"content-type": "application/json"})
    assert r.status_code == 422, r.text


def test_mode_hold_resume(http, motions):
    name = periodic(motions)[0]
    http.post("/api/command", json={"motion": name})
    r = http.put("/api/mode", json={"gamma": 0})
    assert r.status_code == 200 and r.json()["new"]["gamma"] == 0
    assert http.get("/api/state").json()["mode"] == "AS"
    http.put("/api/mode", json={"gamma": 10})
    r = http.post("/api/hold")
    assert r.status_code == 200 and r.json()["new"]["held"]
    state = http.get("/api/state").json()
    assert state["held"] and state["resume_motion"] == name
    r = http.post("/api/resume")
    assert r.status_code == 200 and r.json()["new"]["motion"] == name
    r = http.post("/api/resume")
    assert r.status_code == 409 and "nothing to resume" in r.json()["detail"]


def test_program_start_status_cancel(http, motions):
    names = periodic(motions)
    r = http.post("/api/program", json={"entries": [
        {"t": 0, "motion": names[0], "period": 10}, {"t": 30, "period": 7},
        {"t": 60, "motion": names[1], "period": 8}]})
    assert r.status_code == 200, r.text
    assert r.json()["program"]["state"] == "running"
    status = http.get("/api/program").json()
    assert status["state"] == "running" and status["next_index"] == 1 and status["next_t"] == 30
    assert [e["motion"] for e in status["entries"]] == [names[0], names[0], names[1]]
    assert http.get("/api/state").json()["program"]["state"] == "running"
    r = http.delete("/api/program")
    assert r.status_code == 200 and r.json()["program"]["state"] == "cancelled"
    assert http.delete("/api/program").status_code == 409


@pytest.mark.parametrize("body", [
    {"entries": []}, {"entries": [{"t": -1, "motion": "x"}]}, {"entries": [{"t": 0}]},
    {"entries": [{"t": 0, "motion": "bogus"}]}, {"entries": [{"t": 2, "period": 9}, {"t": 1, "period": 9}]},
    {"entries": [{"t": 0, "period": 0.01}]}, {"t": 0}, [{"t": 0, "period": 9}]])
def test_bad_programs_are_422(http, body):
    r = http.post("/api/program", json=body)
    assert r.status_code == 422, r.text


def test_recording_csv(http):
    r = http.get("/api/recording.csv", params={"seconds": 0.5})
    assert r.status_code == 200 and r.headers["content-type"].startswith("text/csv")
    rows = list(csv.DictReader(io.StringIO(r.text)))
    assert 20 <= len(rows) <= 60                      # 100 Hz for 0.5 s
    assert {"t", "phase", "motion", "period", "q_lbr_iiwa_joint_1", "mq_lbr_iiwa_joint_7",
            "ee_z"} <= set(rows[0])
    ts = [float(row["t"]) for row in rows]
    assert ts == sorted(ts) and ts[-1] - ts[0] <= 0.5 + 1e-9
    assert http.get("/api/recording.csv", params={"seconds": -1}).status_code == 422
    full = http.get("/api/recording.csv", timeout=60.0).text.count("\n")   # the whole window
    assert full >= len(rows)


def test_history_pages_through_accepted_and_refused(http):
    http.post("/api/command", json={"period": 9.9})
    http.post("/api/command", json={"motion": "no_such"})
    page = http.get("/api/history", params={"limit": 2}).json()
    assert page["total"] >= 2 and len(page["items"]) == 2
    newest, before = page["items"]
    assert not newest["accepted"] and newest["status_code"] == 422
    assert newest["client"].endswith("(pytest)")
    assert before["accepted"] and before["new"]["period"] == 9.9 and "period" in before["changed"]
    assert before["previous"]["period"] != 9.9
    second = http.get("/api/history", params={"limit": 2, "offset": 2}).json()
    assert [i["id"] for i in second["items"]] < [i["id"] for i in page["items"]]
    refused = http.get("/api/history", params={"accepted": "false", "limit": 1000}).json()
    assert refused["total"] >= 1 and all(not i["accepted"] for i in refused["items"])
    assert http.get("/api/history", params={"limit": 0}).status_code == 422


def test_malformed_bodies_are_recorded_as_refusals(http):
    http.post("/api/command", content='{"period": NaN}', headers={"content-type": "application/json"})
    item = http.get("/api/history", params={"limit": 1}).json()["items"][0]
    assert item["kind"] == "command" and not item["accepted"] and item["status_code"] == 422


def test_openapi_and_docs(http):
    schema = http.get("/openapi.json").json()
    paths = set(schema["paths"])
    assert {"/api/health", "/api/robot", "/api/motions", "/api/state", "/api/command",
            "/api/mode", "/api/hold", "/api/resume", "/api/program", "/api/recording.csv",
            "/api/history"} <= paths
    assert http.get("/docs").status_code == 200


def test_cors_is_off_by_default(http):
    r = http.options("/api/command", headers={"Origin": "http://evil.example",
                                              "Access-Control-Request-Method": "POST"})
    assert "access-control-allow-origin" not in r.headers
