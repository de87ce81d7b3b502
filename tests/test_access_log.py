"""The access log of a real `icpg serve`: a client polling the state and health does not write a
line per poll, while every other request, and a refused poll, still gets its line."""

from __future__ import annotations

import logging

import httpx

from server.security.floods import QuietReadsFilter
from tests.server_support import ServerProcess


def _access_record(method: str, path: str, status: int) -> logging.LogRecord:
    return logging.LogRecord("uvicorn.access", logging.INFO, __file__, 1, '%s - "%s %s HTTP/%s" %d',
                             ("127.0.0.1:5000", method, path, "1.1", status), None)


def test_the_filter_drops_only_successful_polls_of_the_quiet_reads():
    quiet = QuietReadsFilter()
    assert not quiet.filter(_access_record("GET", "/api/state", 200))
    assert not quiet.filter(_access_record("GET", "/api/health?x=1", 200))
    assert quiet.filter(_access_record("GET", "/api/state", 401))
    assert quiet.filter(_access_record("POST", "/api/state", 405))
    assert quiet.filter(_access_record("GET", "/api/motions", 200))


def test_a_polling_client_leaves_no_line_per_poll_in_the_servers_log(tmp_path):
    srv = ServerProcess("--history", str(tmp_path / "h.sqlite3"), "--log-level", "info",
                        unset=("ICPG_START_MOVING",)).start()
    try:
        with httpx.Client(base_url=srv.base_url, timeout=30) as http:
            for _ in range(20):
                assert http.get("/api/state").status_code == 200
            assert http.get("/api/motions").status_code == 200
            assert http.get("/api/state?rate=x").status_code == 200
    finally:
        srv.stop()
    lines = srv.output.splitlines()
    assert not [line for line in lines if '"GET /api/state' in line], lines[-20:]
    assert [line for line in lines if '"GET /api/motions HTTP/1.1" 200' in line], lines[-20:]
