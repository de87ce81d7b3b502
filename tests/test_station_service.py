"""The station's safety contract with real processes: `icpg serve` comes up still; a stop is
applied and answered 200 with the history on a full disk and with PostgreSQL stopped; kill -9
of the runtime and of the API mid-set, then Resume, completes every set and repetition with
seq and recording time never going back; bad limits are refused before anything changes."""

from __future__ import annotations

import csv
import io
import json
import os
import signal
import subprocess
import time
from pathlib import Path

import httpx
import numpy as np
import pytest
from websockets.sync.client import connect

from tests.console_support import wait_for
from tests.pg_support import PostgresCluster, require_pg_bindir
from tests.server_support import ServerProcess, ServerThread
from server.runtime.apply import SETTLE_MAX_PERIODS

# real processes killed mid-set, a PostgreSQL stopped, a full disk: CI runs these, `make test-fast`
# does not
pytestmark = pytest.mark.slow

DEG = np.pi / 180


def state(http: httpx.Client) -> dict:
    return http.get("/api/state").json()


def recording(http: httpx.Client, seconds: float) -> tuple[list[str], np.ndarray, list[str]]:
    rows = list(csv.reader(io.StringIO(http.get("/api/recording.csv",
                                                params={"seconds": seconds}).text)))
    header, body = rows[0], [r for r in rows[1:] if r]
    m = header.index("motion")
    numbers = np.array([[float(v) if i != m and v != "" else np.nan for i, v in enumerate(r)]
                        for r in body])
    return header, numbers, [r[m] for r in body]


# ------------------------------------------------------------------- power-up and crashes
@pytest.mark.long
def test_power_up_is_still_and_a_crash_of_either_process_mid_set_loses_nothing(tmp_path):
    history = tmp_path / "h.sqlite3"
    server = ServerProcess("--history", str(history), "--record-seconds", "60",
                           unset=("ICPG_START_MOVING",)).start()
    try:
        http = httpx.Client(base_url=server.base_url, timeout=60.0)
        # 1. still at power-up: no recorded sample moves for 5 s, and the stream says so
        time.sleep(5.0)
        s = state(http)
        assert s["station"] == "still" and s["held"] and s["program"]["state"] == "none"
        header, rows, motions = recording(http, 5.0)
        q = rows[:, [i for i, h in enumerate(header) if h.startswith("q_")]]
        assert len(rows) >= 400 and set(motions) == {"hold"}
        assert np.ptp(q, axis=0).max() == 0.0, "the arm moved by itself at power-up"
        with connect(f"{server.ws_url}/ws/reference?rate=100") as ws:   # the stream says so
            frames = [json.loads(ws.recv(timeout=5.0)) for _ in range(20)]
        assert {(f["station"], f["status"]) for f in frames} == {("still", "held")}

        # 2. a session with 3 sets of 2 repetitions, 1 s rests
        lim = http.get("/api/robot").json()["limits"]
        limits = {"lower": [v + 5 * DEG for v in lim["lower"]],
                  "upper": [v - 5 * DEG for v in lim["upper"]],
                  "max_velocity": list(lim["max_velocity"])}
        pid = http.post("/api/patients", json={"code": "P-crash", "limits": limits}).json()["id"]
        sid = http.post("/api/sessions", json={"patient": pid}).json()["id"]
        wait_for(lambda: state(http)["station"] == "still" and not state(http)["limits_pending"],
                 60, "the patient's limits")
        # every transition is in the history: the command's row and the runtime's own
        command = http.get("/api/history", params={"kind": "limits"}).json()["items"][-1]
        assert command["client"] != "runtime" and command["previous"]["station"] == "still"
        assert command["new"]["station"] in ("settling", "still")    # inside already: at once
        settled = wait_for(lambda: [r for r in http.get("/api/history", params={
            "kind": "limits"}).json()["items"] if r["client"] == "runtime"], 10, "settled row")
        assert (settled[0]["previous"]["station"], settled[0]["new"]["station"]) == \
            ("settling", "still")
        t_min = {m["name"]: m["t_min"] for m in http.get("/api/motions").json()}
        period = round(1.15 * t_min["vertical_circle"] + 0.05, 2)
        r = http.post(f"/api/sessions/{sid}/sets", json={
            "sets": [{"exercise": "vertical_circle", "period": period, "repetitions": 2}] * 3,
            "rest_s": 1.0})
        assert r.status_code == 200, r.text

        # 3. kill -9 of the runtime in the middle of set 1
        time.sleep(1.2 * period)
        before = state(http)
        runtime = http.get("/api/health").json()["runtime"]
        os.kill(runtime["pid"], signal.SIGKILL)
        wait_for(lambda: http.get("/api/health").json()["runtime"]["generation"]
                 == runtime["generation"] + 1 and state(http)["status"] != "dead", 90,
                 "a new runtime")
        after = state(http)
        assert after["station"] == "still" and after["held"]
        assert after["program"]["state"] == "paused"
        assert after["program"]["next_index"] == before["program"]["next_index"]
        assert after["seq"] > before["seq"] and after["time"] >= before["time"]
        # it was moving when the runtime died: the new one decelerates smoothly and holds
        time.sleep(3.0)
        q = state(http)["q"]
        time.sleep(0.5)
        s = state(http)
        assert np.abs(np.subtract(s["q"], q)).max() < 2e-3 and np.abs(s["dq"]).max() < 5e-3
        assert http.post("/api/resume").status_code == 200

        # 4. kill -9 of the API (its runtime follows) in the middle of set 3, and start again
        # the rest after set 2 is applied: set 3 comes next (entries: set, rest, set, rest, ...)
        # each set: its repetitions once settled, and at most SETTLE_MAX_PERIODS of settling
        # after each start (a Resume re-settles)
        per_set = (2 + 2 * SETTLE_MAX_PERIODS) * period + 1.0
        wait_for(lambda: state(http)["program"]["next_index"] >= 4, 2 * per_set, "set 3")
        time.sleep(0.8 * period)
        before = state(http)
        runtime = http.get("/api/health").json()["runtime"]
        server.process.send_signal(signal.SIGKILL)
        server.process.wait(10)
        wait_for(lambda: not Path(f"/proc/{runtime['pid']}").exists(), 10, "the runtime's exit")
        server = ServerProcess("--history", str(history), "--record-seconds", "60",
                               port=server.port, unset=("ICPG_START_MOVING",)).start()
        after = state(http)
        assert after["station"] == "still" and after["held"]
        assert after["program"]["state"] == "paused"
        assert after["program"]["next_index"] == before["program"]["next_index"]
        assert after["seq"] > before["seq"] and after["time"] > before["time"]
        session = http.get(f"/api/sessions/{sid}").json()
        assert session["state"] == "running" and session["rows"] > 0
        assert http.post("/api/resume").status_code == 200
        wait_for(lambda: state(http)["program"]["state"] == "finished", 2 * per_set + 30,
                 "the end of the sets")
        assert state(http)["station"] == "still"
        assert http.post(f"/api/sessions/{sid}/end").status_code == 200
        report = wait_for(lambda: (lambda s: s if s["state"] not in ("running", "reporting")
                                   else None)(http.get(f"/api/sessions/{sid}").json()),
                          120, "the report")
        assert report["state"] == "reported", report
        reps = [e["repetitions"] for e in report["exercises"]]
        assert reps == [2, 2, 2], reps                          # every set, every repetition
        text = http.get(f"/api/sessions/{sid}/recording.csv").text
        t = np.array([float(line.split(",", 1)[0]) for line in text.splitlines()[1:] if line])
        assert np.all(np.diff(t) > 0), "the recording's time went back"
        http.close()
    finally:
        server.stop()


# ------------------------------------------------------------------- stops that cannot be recorded
def assert_stop_wins(server: ServerThread, break_history, restore_history) -> None:
    """Moving, break the history, stop: 200 recorded false, held within a period; a command
    that starts motion is refused; health degraded naming the history."""
    with httpx.Client(base_url=server.base_url, timeout=30.0) as http:
        assert http.post("/api/command", json={"motion": "horizontal_circle"}).status_code == 200
        assert state(http)["station"] == "moving"
        break_history()
        for _ in range(3):
            r = http.post("/api/hold")
            assert r.status_code == 200, r.text
            assert r.json()["recorded"] is False
        s = state(http)
        assert s["station"] == "stopped" and s["held"] and s["seq"] >= r.json()["seq"]
        time.sleep(3.0)                 # the hold decelerates the arm smoothly, then keeps it
        q = state(http)["q"]
        time.sleep(0.5)
        s = state(http)
        assert np.abs(np.subtract(s["q"], q)).max() < 2e-3 and np.abs(s["dq"]).max() < 5e-3
        assert http.post("/api/command", json={"motion": "vertical_circle"}).status_code == 503
        health = http.get("/api/health").json()
        assert health["status"] == "degraded" and health["stops_unrecorded"] >= 3
        assert any("history" in reason for reason in health["reasons"]), health
        restore_history()


@pytest.mark.skipif(os.geteuid() != 0, reason="mounting a small tmpfs needs root")
def test_stop_on_a_full_disk_is_applied_and_answered_recorded_false(tmp_path):
    disk = tmp_path / "disk"
    disk.mkdir()
    subprocess.run(["mount", "-t", "tmpfs", "-o", "size=4m", "tmpfs", str(disk)], check=True)
    server = None
    try:
        server = ServerThread(history_path=disk / "h.sqlite3").start()
        filler = disk / "filler"

        def fill() -> None:
            with open(filler, "wb") as handle:
                try:
                    while True:
                        handle.write(b"\0" * 65536)
                        handle.flush()
                except OSError:
                    pass

        assert_stop_wins(server, fill, lambda: filler.unlink())
    finally:
        if server is not None:
            server.stop()
        subprocess.run(["umount", "-l", str(disk)], check=False)


def test_stop_with_postgresql_stopped_is_applied_and_answered_recorded_false():
    cluster = PostgresCluster(require_pg_bindir()).init().start()
    server = None
    try:
        url = cluster.create_database("station")
        server = ServerThread(database_url=url, storage_timeout_s=2.0).start()
        assert_stop_wins(server, cluster.stop_immediate, cluster.start)
    finally:
        if server is not None:
            server.stop()
        cluster.teardown()


# ------------------------------------------------------------------- limits checked first
def test_bad_limits_are_refused_naming_the_joint_before_anything_changes(tmp_path):
    with ServerThread(history_path=tmp_path / "h.sqlite3").start() as server, \
            httpx.Client(base_url=server.base_url, timeout=30.0) as http:
        lim = http.get("/api/robot").json()["limits"]
        before = (state(http), http.get("/api/patients").json())
        for key, index, value, words in (("max_velocity", 3, 5e-324, "max_velocity of joint 4"),
                                         ("max_velocity", 0, 0.0, "max_velocity of joint 1"),
                                         ("max_velocity", 6, 1e-3, "max_velocity of joint 7"),
                                         ("upper", 2, None, "at least 0.02 rad wide")):
            bad = {k: list(v) for k, v in lim.items()}
            if value is None:                    # a range 0.01 rad wide
                bad["upper"][index] = bad["lower"][index] + 0.01
            else:
                bad[key][index] = value
            r = http.post("/api/patients", json={"code": f"P-bad-{key}-{index}", "limits": bad})
            assert r.status_code == 422, r.text
            assert words in r.json()["detail"] and r.json()["joint"], r.text
        after = (state(http), http.get("/api/patients").json())
        assert after[0]["limits_id"] == before[0]["limits_id"] and after[1] == before[1]
        assert not after[0]["limits_pending"] and http.get("/api/health").json()["faults"] == 0
