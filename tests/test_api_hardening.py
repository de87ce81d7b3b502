"""The API under hostile or careless input, against a real uvicorn on loopback: any bytes get a
4xx (never a 5xx), oversize bodies a 413 before they are read whole, idle connections are capped
and timed out, foreign Origins and Hosts are refused, an empty token is an error and an exposed
bind says so. After each, `/api/history` still pages and the database passes integrity_check.
"""

from __future__ import annotations

import json
import logging
import os
import selectors
import socket
import sqlite3
import subprocess
import sys
import time
from pathlib import Path

import httpx
import pytest

from tests.server_support import REPO, ServerProcess, ServerThread, free_port

TOKEN = "hardening-test-token"
AUTH = {"Authorization": f"Bearer {TOKEN}"}
MB = 2**20


# ------------------------------------------------------------------------------ helpers

def assert_history_sound(srv: ServerThread, headers: dict | None = None) -> int:
    """Every page of /api/history answers 200 with JSON; the SQLite file passes
    `PRAGMA integrity_check`. Returns the number of events."""
    total, offset = None, 0
    while total is None or offset < min(total, 2000):
        r = httpx.get(f"{srv.base_url}/api/history", params={"limit": 200, "offset": offset},
                      headers=headers or {}, timeout=10.0)
        assert r.status_code == 200, r.text[:500]
        page = r.json()
        total = page["total"]
        assert len(json.dumps(page)) < 200 * 4096, "a history page should hold only short rows"
        offset += 200
    with sqlite3.connect(f"file:{srv.settings.history_path}?mode=ro", uri=True) as db:
        assert db.execute("PRAGMA integrity_check").fetchall() == [("ok",)]
    return total


def raw_exchange(port: int, head: bytes, body: bytes = b"", timeout: float = 10.0) -> bytes:
    """Send `head` + `body` on a fresh connection; what the server answered until it closed
    (or `timeout` s passed)."""
    with socket.create_connection(("127.0.0.1", port), timeout=timeout) as sock:
        sock.sendall(head + body)
        chunks = []
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline:
            try:
                chunk = sock.recv(65536)
            except (TimeoutError, ConnectionResetError):
                break
            if not chunk:
                break
            chunks.append(chunk)
            if b"\r\n\r\n" in b"".join(chunks) and _complete(b"".join(chunks)):
                break
        return b"".join(chunks)


def _complete(data: bytes) -> bool:
    head, _, body = data.partition(b"\r\n\r\n")
    for line in head.split(b"\r\n"):
        if line.lower().startswith(b"content-length:"):
            return len(body) >= int(line.split(b":", 1)[1])
    return False


def status_of(response: bytes) -> int:
    assert response.startswith(b"HTTP/1.1 "), response[:200]
    return int(response.split(b" ", 2)[1])


def post_raw(srv: ServerThread, path: str, body: bytes, headers: dict | None = None) -> httpx.Response:
    return httpx.post(srv.base_url + path, content=body, timeout=10.0,
                      headers={"content-type": "application/json", **(headers or {})})


def held(srv: ServerThread) -> bool:
    return httpx.get(f"{srv.base_url}/api/state").json()["held"]


@pytest.fixture(scope="module")
def server(tmp_path_factory):
    srv = ServerThread(history_path=tmp_path_factory.mktemp("hard") / "h.sqlite3",
                       keep_alive_timeout_s=1.0).start()
    yield srv
    srv.stop()


@pytest.fixture(scope="module")
def token_server(tmp_path_factory):
    srv = ServerThread(history_path=tmp_path_factory.mktemp("hardtok") / "h.sqlite3",
                       token=TOKEN).start()
    yield srv
    srv.stop()


# ------------------------------------------------------------------------------ any bytes

ODD_BODIES = [
    ("/api/command", b'{"motion": "\\ud800"}'),                 # the lone surrogate of the issue
    ("/api/command", b'{"motion": "ok \\udfff"}'),
    ("/api/command", b'{"\\ud800": 1}'),                        # in a key
    ("/api/program", b'{"entries": [{"t": 0, "motion": "\\ud83d"}]}'),
    ("/api/command", b'{"motion": "a\\u0000b"}'),               # NUL, escaped
    ("/api/command", b'{"motion": "a\x00b"}'),                  # NUL, raw
    ("/api/command", b'\x00\x00\x00\x00'),
    ("/api/command", b'{"motion": "\xff\xfe"}'),                # not UTF-8
    ("/api/command", b'{"motion": "\xed\xa0\x80"}'),            # a surrogate encoded as UTF-8
    ("/api/command", b'\xef\xbb\xbf{"motion": "x"}'),           # a BOM
    ("/api/command", '{"motion": "x"}'.encode("utf-16-le")),    # UTF-16 (json.loads would take it)
    ("/api/command", '{"motion": "\ud800"}'.encode("utf-16-le", "surrogatepass")),
    ("/api/mode", b'{"gamma": 1e99999999}'),
    ("/api/command", b"[" * 100_000),                           # deep nesting
    ("/api/command", b'{"a":' * 50 + b'1' + b'}' * 50),
    ("/api/command", json.dumps({"motion": "m" * 500_000}).encode()),   # long, under the limit
]


@pytest.mark.parametrize(("path", "body"), ODD_BODIES)
def test_any_body_gets_a_clear_4xx_and_the_history_still_pages(server, path, body):
    r = post_raw(server, path, body)
    assert 400 <= r.status_code < 500, (r.status_code, r.text[:300])
    detail = r.json()["detail"]
    assert detail and len(r.content) < 8192, "the refusal names the problem, briefly"
    assert_history_sound(server)


def test_the_lone_surrogate_names_the_problem_and_is_not_stored(tmp_path):
    # a server of its own: refusals of one kind are sampled (the first few a minute are rows),
    # and this one must be among them
    with ServerThread(history_path=tmp_path / "h.sqlite3").start() as server:
        _lone_surrogate_refused_and_stored_clean(server)


def _lone_surrogate_refused_and_stored_clean(server) -> None:
    r = post_raw(server, "/api/command", b'{"motion": "\\ud800"}', {"X-ICPG-Client": "surrogate"})
    assert r.status_code == 422
    assert "surrogate" in r.json()["detail"] and "body.motion" in r.json()["detail"]
    item = httpx.get(f"{server.base_url}/api/history", params={"limit": 1}).json()["items"][0]
    assert item["kind"] == "command" and item["status_code"] == 422 and not item["accepted"]
    assert item["client"].endswith("(surrogate)")
    json.dumps(item).encode("utf-8")        # no lone surrogate made it into the record
    assert_history_sound(server)


def test_odd_queries_headers_and_paths_are_never_5xx(server):
    for target in ["/api/history?kind=%ED%A0%80", "/api/history?kind=%FF%FE", "/api/history?kind=a%00",
                   "/api/recording.csv?seconds=%00", "/api/history?limit=" + "9" * 100,
                   "/api/%ff%fe", "/api/history?kind=" + "k" * 5000]:
        r = httpx.get(server.base_url + target, timeout=10.0)
        assert r.status_code < 500, (target, r.status_code)
        assert len(r.content) < 8192
    r = httpx.post(f"{server.base_url}/api/hold", headers={"X-ICPG-Client": b"\xff\xfe\xed\xa0\x80 robot"})
    assert r.status_code == 200
    resume = httpx.post(f"{server.base_url}/api/resume")
    assert resume.status_code == 200
    # a request target and headers over the limit: 431 (or 400 from the parser), not a 5xx
    port = server.settings.port
    answer = raw_exchange(port, b"GET /api/health HTTP/1.1\r\nHost: 127.0.0.1\r\nX-Big: "
                          + b"a" * 100_000 + b"\r\n\r\n")
    assert status_of(answer) in (400, 431)
    answer = raw_exchange(port, b"GET /api/health HTTP/1.1\r\nHost: 127.0.0.1\r\n"
                          + b"".join(b"X-%d: %s\r\n" % (i, b"b" * 1000) for i in range(20)) + b"\r\n")
    assert status_of(answer) == 431
    assert_history_sound(server)


def test_echoed_values_are_cut_to_a_documented_size(server):
    from server.security import ECHO_CHARS

    r = httpx.put(f"{server.base_url}/api/mode", content=json.dumps({"gamma": "g" * 100_000}),
                  headers={"content-type": "application/json"})
    assert r.status_code == 422
    echoed = r.json()["errors"][0]["input"]
    assert len(echoed) < ECHO_CHARS + 40 and "more characters" in echoed
    assert len(r.content) < 4096
    item = httpx.get(f"{server.base_url}/api/history", params={"limit": 1}).json()["items"][0]
    assert len(json.dumps(item)) < 4096
    assert_history_sound(server)


# ------------------------------------------------------------------------------ oversize

def _head(srv: ServerThread, extra: str) -> bytes:
    return (f"POST /api/command HTTP/1.1\r\nHost: 127.0.0.1:{srv.settings.port}\r\n"
            f"Content-Type: application/json\r\n{extra}\r\n").encode()


def _stream_until_answered(srv: ServerThread, head: bytes, total: int) -> tuple[bytes, int]:
    """Send a chunked body of `total` bytes in 64 KiB chunks, stopping as soon as the server
    answers; returns (answer, bytes sent)."""
    sent = 0
    chunk = b"1" * 65536
    frame = b"%x\r\n" % len(chunk) + chunk + b"\r\n"
    with socket.create_connection(("127.0.0.1", srv.settings.port), timeout=10.0) as sock:
        sock.sendall(head)
        sel = selectors.DefaultSelector()
        sel.register(sock, selectors.EVENT_READ)
        while sent < total:
            if sel.select(timeout=0):
                break
            try:
                sock.sendall(frame)
            except (BrokenPipeError, ConnectionResetError):
                break
            sent += len(chunk)
        data = b""
        deadline = time.monotonic() + 10.0
        while time.monotonic() < deadline and not (b"\r\n\r\n" in data and _complete(data)):
            try:
                part = sock.recv(65536)
            except ConnectionResetError:
                break
            if not part:
                break
            data += part
        sel.close()
    return data, sent


@pytest.mark.parametrize("who", ["no token set", "token set, none sent", "token set and sent"])
def test_a_50_mb_body_is_refused_with_413_before_it_is_read(server, token_server, who):
    srv = server if who == "no token set" else token_server
    auth = "" if who != "token set and sent" else f"Authorization: Bearer {TOKEN}\r\n"
    headers = AUTH if srv is token_server else None
    before = assert_history_sound(srv, headers)
    size_before = Path(srv.settings.history_path).stat().st_size
    # announced: answered from Content-Length alone, none of the body needs to be sent
    t0 = time.monotonic()
    answer = raw_exchange(srv.settings.port, _head(srv, f"{auth}Content-Length: {50 * MB}\r\n"))
    assert status_of(answer) == 413, answer[:300]
    assert b"ICPG_MAX_BODY_BYTES" in answer
    assert time.monotonic() - t0 < 10.0
    # streamed without a length: refused once past the limit, long before 50 MB arrive
    answer, sent = _stream_until_answered(srv, _head(srv, f"{auth}Transfer-Encoding: chunked\r\n"),
                                          50 * MB)
    assert status_of(answer) == 413, answer[:300]
    assert sent < 16 * MB, f"the server let {sent} bytes in before refusing"
    # nothing stored whole: two short refusals (none for a caller without the token: such
    # refusals are the history's to sample), and the file did not grow by the body
    after = assert_history_sound(srv, headers)
    if who == "token set, none sent":
        assert after == before
    else:
        assert after == before + 2
        items = httpx.get(f"{srv.base_url}/api/history", params={"limit": 2},
                          headers=headers or {}).json()["items"]
        assert [i["status_code"] for i in items] == [413, 413]
        assert all(len(json.dumps(i)) < 2048 for i in items)
    assert Path(srv.settings.history_path).stat().st_size < size_before + MB


def test_a_body_at_the_limit_is_read_and_judged(server):
    body = json.dumps({"motion": "x" * (MB - 100)}).encode()
    assert len(body) <= MB
    r = post_raw(server, "/api/command", body)
    assert r.status_code == 422                     # judged: too long a name, not too big
    assert_history_sound(server)


# ------------------------------------------------------------------------------ connections

def _open_idle(port: int, n: int, first: bytes = b"") -> list[socket.socket]:
    socks = []
    for _ in range(n):
        s = socket.create_connection(("127.0.0.1", port), timeout=10.0)
        if first:
            s.sendall(first)
        socks.append(s)
    return socks


def _closed_by_server(socks: list[socket.socket], wait: float) -> int:
    """How many of `socks` the server has closed (EOF or reset) within `wait` s."""
    sel = selectors.DefaultSelector()
    for s in socks:
        s.setblocking(False)
        sel.register(s, selectors.EVENT_READ)
    closed: set[int] = set()
    deadline = time.monotonic() + wait
    while time.monotonic() < deadline and len(closed) < len(socks):
        for key, _ in sel.select(timeout=0.2):
            try:
                data = key.fileobj.recv(4096)
            except (ConnectionResetError, BlockingIOError):
                data = b""
            if not data:
                closed.add(key.fileobj.fileno())
                sel.unregister(key.fileobj)
    sel.close()
    return len(closed)


@pytest.mark.slow
def test_2000_idle_connections_against_a_low_cap_and_the_api_still_answers(tmp_path, caplog):
    caplog.set_level(logging.WARNING, logger="icpg.security")
    cap = 50
    srv = ServerThread(history_path=tmp_path / "h.sqlite3", max_connections=cap,
                       keep_alive_timeout_s=120.0).start()
    socks: list[socket.socket] = []
    try:
        socks = _open_idle(srv.settings.port, 1900)
        # slowloris: half a request line, then nothing
        socks += _open_idle(srv.settings.port, 100, b"GET /api/health HTTP/1.1\r\nHost: 127.0")
        with httpx.Client(base_url=srv.base_url, timeout=10.0) as http:
            assert http.get("/api/health").status_code == 200
            assert http.post("/api/command", json={"period": 9.5}).status_code == 200
            assert http.get("/api/state").json()["period"] == 9.5
        connections = srv._server.server_state.connections
        assert len(connections) <= cap
        assert _closed_by_server(socks, 10.0) >= len(socks) - cap
        # about 1,950 evictions, logged at most once per 10 s
        cap_lines = [r for r in caplog.records if r.name == "icpg.security"]
        assert len(cap_lines) <= 3, [r.getMessage() for r in cap_lines]
        assert_history_sound(srv)
    finally:
        for s in socks:
            s.close()
        srv.stop()


@pytest.mark.slow
def test_when_every_connection_is_busy_a_new_one_gets_503(tmp_path):
    from websockets.sync.client import connect

    srv = ServerThread(history_path=tmp_path / "h.sqlite3", max_connections=3).start()
    streams = []
    try:
        for _ in range(3):                      # websocket streams are busy, never evicted
            ws = connect(f"{srv.ws_url}/ws/reference?rate=10", open_timeout=10)
            ws.recv(timeout=10)
            streams.append(ws)
        answer = raw_exchange(srv.settings.port, b"GET /api/health HTTP/1.1\r\nHost: 127.0.0.1\r\n\r\n")
        assert status_of(answer) == 503
        assert "too many connections" in json.loads(answer.partition(b"\r\n\r\n")[2])["detail"]
        streams.pop().close()
        time.sleep(0.5)
        assert httpx.get(f"{srv.base_url}/api/health", timeout=10.0).status_code == 200
        assert_history_sound(srv)
    finally:
        for ws in streams:
            ws.close()
        srv.stop()


def test_a_connection_that_sends_nothing_is_closed_after_the_idle_timeout(server):
    socks = _open_idle(server.settings.port, 5)
    socks += _open_idle(server.settings.port, 5, b"POST /api/hold HTTP/1.1\r\n")
    try:
        assert _closed_by_server(socks, 8.0) == 10         # keep_alive_timeout_s = 1
    finally:
        for s in socks:
            s.close()
    assert httpx.get(f"{server.base_url}/api/health").status_code == 200
    assert_history_sound(server)


# ------------------------------------------------------------------------------ origins, hosts

@pytest.fixture(scope="module")
def listed_server(tmp_path_factory):
    srv = ServerThread(history_path=tmp_path_factory.mktemp("orig") / "h.sqlite3",
                       cors_origins=["http://console.example"], allowed_hosts=["robot.lab"]).start()
    yield srv
    srv.stop()


def test_the_cross_site_text_plain_hold_is_refused(server):
    assert not held(server)
    evil = {"Origin": "http://evil.example"}
    r = httpx.post(f"{server.base_url}/api/hold", content=b"",
                   headers={**evil, "Content-Type": "text/plain"})
    assert r.status_code == 403 and "ICPG_CORS_ORIGINS" in r.json()["detail"]
    r = httpx.post(f"{server.base_url}/api/hold", headers=evil)                 # no body at all
    assert r.status_code == 403
    r = httpx.post(f"{server.base_url}/api/hold", content=b"x", headers={"Content-Type": "text/plain"})
    assert r.status_code == 415 and "application/json" in r.json()["detail"]
    r = httpx.post(f"{server.base_url}/api/command", content=b"motion=x",
                   headers={"Content-Type": "application/x-www-form-urlencoded"})
    assert r.status_code == 415
    assert not held(server)
    item = httpx.get(f"{server.base_url}/api/history", params={"limit": 4}).json()["items"]
    assert [i["status_code"] for i in item] == [415, 415, 403, 403]
    assert [i["kind"] for i in item] == ["command", "hold", "hold", "hold"]
    # the API's own pages (/docs) are same-origin: allowed
    own = {"Origin": server.base_url}
    assert httpx.post(f"{server.base_url}/api/hold", headers=own).status_code == 200
    assert httpx.post(f"{server.base_url}/api/resume", headers=own).status_code == 200
    assert_history_sound(server)


def test_listed_origins_may_call_and_stream_others_may_not(listed_server):
    from websockets.exceptions import InvalidStatus
    from websockets.sync.client import connect

    srv = listed_server
    ok = httpx.post(f"{srv.base_url}/api/hold", headers={"Origin": "http://console.example"})
    assert ok.status_code == 200 and ok.headers["access-control-allow-origin"] == "http://console.example"
    assert httpx.post(f"{srv.base_url}/api/resume").status_code == 200
    url = f"{srv.ws_url}/ws/reference?rate=10"
    with pytest.raises(InvalidStatus) as refused:
        connect(url, origin="http://evil.example", open_timeout=10)
    assert refused.value.response.status_code == 403
    for origin in ("http://console.example", None):
        with connect(url, origin=origin, open_timeout=10) as ws:
            assert json.loads(ws.recv(timeout=10))["seq"] >= 0
    assert_history_sound(srv)


def test_a_wrong_host_is_refused(server, listed_server):
    from websockets.exceptions import InvalidStatus
    from websockets.sync.client import connect

    rebound = {"Host": "evil.example"}
    r = httpx.get(f"{server.base_url}/api/state", headers=rebound)
    assert r.status_code == 400 and "ICPG_ALLOWED_HOSTS" in r.json()["detail"]
    r = httpx.post(f"{server.base_url}/api/hold", headers=rebound)
    assert r.status_code == 400 and not held(server)
    with pytest.raises(InvalidStatus):
        connect(f"{server.ws_url}/ws/reference", additional_headers=rebound, open_timeout=10)
    port = server.settings.port
    for name in (f"localhost:{port}", f"127.0.0.1:{port}", "LOCALHOST"):
        assert httpx.get(f"{server.base_url}/api/health", headers={"Host": name}).status_code == 200
    # a deployed name is served once listed
    assert httpx.get(f"{listed_server.base_url}/api/health",
                     headers={"Host": f"robot.lab:{listed_server.settings.port}"}).status_code == 200
    assert httpx.get(f"{server.base_url}/api/health",
                     headers={"Host": f"robot.lab:{port}"}).status_code == 400
    assert_history_sound(server)


# ------------------------------------------------------------------------------ the token

def test_an_empty_token_is_an_error_not_auth_off():
    from pydantic import ValidationError

    from server.config import Settings

    for empty in ("", "   "):
        with pytest.raises(ValidationError, match="must not be empty"):
            Settings(token=empty)
    port = free_port()
    done = subprocess.run([sys.executable, "-m", "icpg.cli", "serve", "--port", str(port),
                           "--no-console"], cwd=REPO, capture_output=True, text=True, timeout=60,
                          env={**os.environ, "ICPG_TOKEN": "",
                               "PYTHONPATH": str(REPO) + os.pathsep + os.environ.get("PYTHONPATH", "")})
    assert done.returncode == 2, done.stderr
    assert "--token" in done.stderr and "must not be empty" in done.stderr


def test_reading_the_history_and_the_recording_needs_the_token(token_server):
    for path in ("/api/history", "/api/recording.csv"):
        assert httpx.get(token_server.base_url + path).status_code == 401
        # the whole recording window as CSV: seconds of work on a loaded host
        assert httpx.get(token_server.base_url + path, headers=AUTH, timeout=60.0).status_code == 200
    for path in ("/api/health", "/api/state", "/api/motions", "/api/robot", "/api/program"):
        assert httpx.get(token_server.base_url + path).status_code == 200
    assert_history_sound(token_server, AUTH)


def test_exposure_warnings():
    from server.config import Settings
    from server.security import exposure_warnings

    for host in ("127.0.0.1", "::1", "localhost", "127.0.0.2"):
        assert exposure_warnings(Settings(host=host)) == [], host
    (line,) = exposure_warnings(Settings(host="0.0.0.0"))
    assert "0.0.0.0" in line and "ICPG_TOKEN" in line
    assert exposure_warnings(Settings(host="0.0.0.0", token="t")) == []
    assert len(exposure_warnings(Settings(allowed_hosts=["*"], cors_origins=["*"]))) == 2


@pytest.mark.slow
def test_a_non_loopback_bind_without_a_token_warns_in_the_log_and_in_health(tmp_path):
    srv = ServerProcess("--host", "0.0.0.0", "--history", str(tmp_path / "h.sqlite3")).start()
    try:
        health = httpx.get(f"{srv.base_url}/api/health", timeout=10.0).json()
    finally:
        srv.stop()
    assert any("0.0.0.0" in w and "ICPG_TOKEN" in w for w in health["warnings"]), health
    assert "WARNING" in srv.output and "without ICPG_TOKEN" in srv.output, srv.output[-2000:]


def test_a_loopback_server_has_no_warnings(server):
    assert httpx.get(f"{server.base_url}/api/health").json()["warnings"] == []


# ------------------------------------------------------------------------------ the log

def test_repeated_log_lines_are_rate_limited():
    from server.security import RateLimitFilter

    flt = RateLimitFilter(interval_s=0.3)

    def record() -> logging.LogRecord:
        return logging.LogRecord("asyncio", logging.ERROR, __file__, 1,
                                 "socket.accept() out of system resource", None, None)

    passed = [flt.filter(record()) for _ in range(1000)]
    assert passed[0] and sum(passed) == 1
    time.sleep(0.35)
    last = record()
    assert flt.filter(last) and "999 similar" in last.getMessage()
