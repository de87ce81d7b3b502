"""Commands that arrive together, against a real `icpg serve`: they wait together for their rows
(one group commit), are applied in the order of their rows, and a burst beyond MAX_IN_FLIGHT is
refused with 429 instead of queued without bound. The history file is held by a second SQLite
connection while the burst arrives, so which requests are in flight does not depend on timing."""

from __future__ import annotations

import sqlite3
import threading
import time
from pathlib import Path

import httpx
import pytest

from server.controller.executor import MAX_IN_FLIGHT
from tests.server_support import ServerProcess

TOKEN = "pipeline-token-0123456789"
AUTH = {"Authorization": f"Bearer {TOKEN}"}


@pytest.fixture(scope="module")
def served(tmp_path_factory):
    folder = tmp_path_factory.mktemp("pipeline")
    path = folder / "history.sqlite3"
    srv = ServerProcess("--token", TOKEN, "--history", str(path), "--storage-timeout-s", "60",
                        unset=("ICPG_START_MOVING",)).start()
    yield srv, path
    srv.stop()


def test_a_burst_is_applied_in_the_order_of_its_rows_and_the_excess_refused(served):
    srv, path = served
    with httpx.Client(base_url=srv.base_url, headers=AUTH, timeout=120) as http:
        motions = {m["name"]: m for m in http.get("/api/motions").json()}
        circle = motions["horizontal_circle"]
        assert http.post("/api/command", json={"motion": "horizontal_circle",
                                               "period": 10.0}).status_code == 200
        periods = [round(circle["t_min"] * 1.5 + 0.01 * k, 3) for k in range(MAX_IN_FLIGHT + 8)]
        answers: dict[float, httpx.Response] = {}
        lock = threading.Lock()

        def send(period: float) -> None:
            with httpx.Client(base_url=srv.base_url, headers=AUTH, timeout=120) as own:
                response = own.post("/api/command", json={"period": period})
            with lock:
                answers[period] = response

        held = sqlite3.connect(path, timeout=5.0, isolation_level=None)
        held.execute("BEGIN IMMEDIATE")          # no row can be committed until rollback
        threads = [threading.Thread(target=send, args=(p,)) for p in periods]
        try:
            for t in threads:
                t.start()
            deadline = time.monotonic() + 60
            while True:                          # the excess is answered at once: 429
                with lock:
                    refused = [r for r in answers.values() if r.status_code == 429]
                if len(refused) >= len(periods) - MAX_IN_FLIGHT:
                    break
                assert time.monotonic() < deadline, sorted(
                    (r.status_code, r.text[:100]) for r in answers.values())
                time.sleep(0.01)
        finally:
            held.rollback()
            held.close()
        for t in threads:
            t.join(120)
        codes = sorted(r.status_code for r in answers.values())
        assert codes == [200] * MAX_IN_FLIGHT + [429] * (len(periods) - MAX_IN_FLIGHT), codes
        assert all(r.json()["detail"].startswith(f"busy: {MAX_IN_FLIGHT} commands")
                   for r in refused)
        applied = [p for p, r in answers.items() if r.status_code == 200]
        page = http.get("/api/history", params={"limit": 200, "kind": "command"}).json()
        rows = sorted((i for i in page["items"] if i["accepted"] and i["request"].get("motion") is None
                       and i["request"].get("period") in applied), key=lambda i: i["id"])
        assert sorted(r["request"]["period"] for r in rows) == sorted(applied)
        seqs = [r["seq"] for r in rows]
        assert None not in seqs and seqs == sorted(seqs)   # applied in the order of the rows
        last = rows[-1]["request"]["period"]
        assert http.get("/api/state").json()["period"] == pytest.approx(last)
