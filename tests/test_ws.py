"""WS /ws/reference against a real uvicorn server with real websocket clients."""

from __future__ import annotations

import base64
import json
import os
import socket
import threading
import time

import httpx
import numpy as np
import pytest
from websockets.exceptions import ConnectionClosed
from websockets.sync.client import connect

from tests.server_support import ServerThread

FIELDS = {"seq", "t", "phase", "motion", "period", "q", "dq", "ddq", "ee", "mq", "mdq", "status",
          "lyapunov", "station"}


@pytest.fixture(scope="module")
def server(tmp_path_factory):
    srv = ServerThread(history_path=tmp_path_factory.mktemp("ws") / "h.sqlite3").start()
    yield srv
    srv.stop()


@pytest.fixture(scope="module")
def http(server):
    with httpx.Client(base_url=server.base_url, timeout=10.0) as client:
        client.get("/api/health")                   # open the keep-alive connection now
        yield client


@pytest.fixture(scope="module")
def robot(server):
    return httpx.get(f"{server.base_url}/api/robot").json()


@pytest.fixture(scope="module")
def periodic(server):
    return [m for m in httpx.get(f"{server.base_url}/api/motions").json() if m["kind"] == "periodic"]


def collect(url: str, seconds: float) -> list[dict]:
    frames = []
    with connect(url) as ws:
        end = time.monotonic() + seconds
        while time.monotonic() < end:
            frames.append(json.loads(ws.recv(timeout=2.0)))
    return frames


def test_frames_carry_every_field_at_the_requested_rate(server, robot):
    frames = collect(f"{server.ws_url}/ws/reference?rate=50", 1.0)
    assert 35 <= len(frames) <= 55
    first = frames[0]
    assert set(first) == FIELDS
    assert len(first["q"]) == robot["n"] and len(first["ee"]) == 3 and len(first["mq"]) == robot["n"]
    seqs = [f["seq"] for f in frames]
    assert all(b > a for a, b in zip(seqs, seqs[1:]))
    gaps = np.diff(seqs)
    assert np.median(gaps) == pytest.approx(20, abs=2)     # 1 kHz loop / 50 Hz stream
    q = np.array([f["q"] for f in frames])
    assert np.all(q > robot["limits"]["lower"]) and np.all(q < robot["limits"]["upper"])


@pytest.mark.parametrize("rate", ["0", "0.5", "1001", "abc", "nan", "inf", "-5"])
def test_a_bad_rate_is_refused_with_close_code_1008(server, rate):
    with connect(f"{server.ws_url}/ws/reference?rate={rate}") as ws:
        with pytest.raises(ConnectionClosed) as err:
            ws.recv(timeout=2.0)
    assert err.value.rcvd.code == 1008
    assert "rate" in err.value.rcvd.reason


def test_a_motion_change_is_in_the_stream_from_the_acknowledged_frame(server, periodic, http):
    """The 200 names the first frame that shows the change (`seq`, `t`), and is sent only once
    that frame is published: every frame from it on shows the new motion, none before it does.
    (The wall-clock time from the request to the stream is measured by bench/bench_load.py's
    ack phase, not asserted here.)"""
    a, b = periodic[0]["name"], periodic[1]["name"]
    http.post("/api/command", json={"motion": a})
    with connect(f"{server.ws_url}/ws/reference?rate=1000") as ws:
        assert json.loads(ws.recv(timeout=2.0))["motion"] == a
        reply = http.post("/api/command", json={"motion": b}).json()
        before, after = [], []
        while len(after) < 50:
            frame = json.loads(ws.recv(timeout=2.0))
            (after if frame["seq"] >= reply["seq"] else before).append(frame)
    assert reply["accepted"] and reply["new"]["motion"] == b
    assert all(f["motion"] == a for f in before), [(f["seq"], f["motion"]) for f in before[-5:]]
    assert all(f["motion"] == b for f in after), [(f["seq"], f["motion"]) for f in after[:5]]
    assert after[0]["t"] >= reply["t"] - 1e-9


def test_position_and_velocity_are_continuous_across_a_switch(server, periodic, robot):
    base = server.base_url
    vmax = np.array(robot["limits"]["max_velocity"])
    dt = 1.0 / robot["loop_rate"]
    httpx.post(f"{base}/api/command", json={"motion": periodic[0]["name"], "period": 9.0})
    frames = []
    with connect(f"{server.ws_url}/ws/reference?rate=1000") as ws:
        for _ in range(100):
            frames.append(json.loads(ws.recv(timeout=2.0)))
        target = periodic[-1]
        httpx.post(f"{base}/api/command",
                   json={"motion": target["name"], "period": target["t_min"] * 1.05})
        # read on until 100 frames after the switch: frames streamed before the command was
        # applied may still be queued in the socket, however long the host took to apply it
        after = None
        while after is None or len(frames) < after + 100:
            frames.append(json.loads(ws.recv(timeout=2.0)))
            if after is None and frames[-1]["motion"] == target["name"]:
                after = len(frames)
            assert len(frames) < 20_000, "the switch never reached the stream"
    names = [f["motion"] for f in frames]
    switch = names.index(target["name"])
    assert 100 <= switch < len(frames) - 99
    seq = np.array([f["seq"] for f in frames])
    q, dq, ddq = (np.array([f[k] for f in frames]) for k in ("q", "dq", "ddq"))
    span = np.diff(seq)[:, None] * dt                        # s between consecutive frames
    # |dq| < vmax bounds every position step; the largest acceleration in the window bounds
    # every velocity step (factor 2: at dt = 1 ms the sampled ddq does not resolve the fast
    # part of a saturated-psi transient); a jump to the new motion's velocity would be
    # ~0.1-0.7 rad/s, two orders of magnitude more
    dq_step = np.abs(np.diff(dq, axis=0))
    assert np.all(np.abs(np.diff(q, axis=0)) <= vmax * span * (1 + 1e-9))
    assert np.all(dq_step <= 2.0 * np.abs(ddq).max(axis=0) * span + 1e-6)
    # the step across the switch itself, per loop period between the two frames (a jump to the
    # new motion's velocity would be 0.1-0.7 rad/s in one period)
    assert dq_step[switch - 1].max() < 0.02 * max(1.0, span[switch - 1, 0] / dt)
    assert np.all(np.abs(dq) < vmax)


def test_clients_can_disconnect_and_reconnect(server):
    url = f"{server.ws_url}/ws/reference?rate=200"
    for _ in range(5):
        with connect(url) as ws:
            ws.recv(timeout=2.0)
    for _ in range(5):                                       # abrupt: no closing handshake
        ws = connect(url)
        ws.recv(timeout=2.0)
        ws.socket.shutdown(socket.SHUT_RDWR)
        ws.socket.close()
    frames = collect(url, 0.3)
    assert len(frames) >= 30
    deadline = time.monotonic() + 3.0
    while time.monotonic() < deadline:
        health = httpx.get(f"{server.base_url}/api/health").json()
        if health["stream_clients"] == 0:
            break
        time.sleep(0.05)
    # nothing left behind and nothing wrong; a loaded host may miss loop deadlines, which is
    # bench_load's to measure, not this test's
    assert health["stream_clients"] == 0
    assert [r for r in health["reasons"] if "missed" not in r] == [], health["reasons"]


def _silent_client(host: str, port: int, rate: int) -> socket.socket:
    """A websocket client that completes the handshake and then never reads a byte."""
    sock = socket.socket(socket.AF_INET, socket.SOCK_STREAM)
    sock.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 4096)
    sock.connect((host, port))
    key = base64.b64encode(os.urandom(16)).decode()
    sock.sendall((f"GET /ws/reference?rate={rate} HTTP/1.1\r\nHost: {host}:{port}\r\n"
                  "Upgrade: websocket\r\nConnection: Upgrade\r\n"
                  f"Sec-WebSocket-Key: {key}\r\nSec-WebSocket-Version: 13\r\n\r\n").encode())
    return sock


def test_a_client_that_never_reads_stalls_neither_the_loop_nor_the_others(server):
    port = server.settings.port
    silent = [_silent_client("127.0.0.1", port, 1000) for _ in range(3)]
    try:
        time.sleep(1.0)          # long enough to fill their socket buffers many times over
        # the loop's clock is read through two requests: bracket each with the wall clock, so
        # the comparison holds however long a loaded host takes to answer them
        outer0 = time.monotonic()
        before = httpx.get(f"{server.base_url}/api/state").json()
        t0 = time.monotonic()
        got: list[int] = []
        worst_gap: list[int] = []

        def reader():
            seqs = [f["seq"] for f in collect(f"{server.ws_url}/ws/reference?rate=100", 2.0)]
            got.extend(seqs)
            worst_gap.append(int(np.diff(seqs).max()))

        threads = [threading.Thread(target=reader) for _ in range(2)]
        for t in threads:
            t.start()
        for t in threads:
            t.join()
        elapsed = time.monotonic() - t0
        after = httpx.get(f"{server.base_url}/api/state").json()
        outer = time.monotonic() - outer0
        # 2 readers, 100 Hz, 2 s: a stalled reader would get (almost) nothing. The margin is for
        # a loaded 2-core machine where this test process shares the GIL with the server.
        assert len(got) >= 0.7 * 2 * 100 * 2.0
        assert max(worst_gap) < 250                           # never a 0.25 s hole
        # the loop kept time (not stalled by the silent clients): its clock advanced by the wall
        # time between the two reads, which lies between `elapsed` and `outer`
        assert 0.9 * elapsed - 0.1 <= after["time"] - before["time"] <= 1.1 * outer + 0.1
        assert httpx.get(f"{server.base_url}/api/health").json()["stream_clients"] >= 3
    finally:
        for sock in silent:
            sock.close()


def _read_ws_text(sock: socket.socket) -> str:
    """One unmasked server-to-client text frame from a raw socket."""
    def exactly(n: int) -> bytes:
        data = b""
        while len(data) < n:
            chunk = sock.recv(n - len(data))
            if not chunk:
                raise ConnectionError("closed")
            data += chunk
        return data

    head = exactly(2)
    length = head[1] & 0x7F
    if length == 126:
        length = int.from_bytes(exactly(2), "big")
    elif length == 127:
        length = int.from_bytes(exactly(8), "big")
    return exactly(length).decode()


def _read_upgrade(sock: socket.socket) -> None:
    """Read the server's answer to the handshake of `_silent_client`: 101, switched."""
    response = b""
    while b"\r\n\r\n" not in response:
        response += sock.recv(1)
    assert b" 101 " in response.split(b"\r\n")[0]


def test_a_slow_reader_loses_frames_and_seq_shows_the_gap(server):
    sock = _silent_client("127.0.0.1", server.settings.port, 1000)
    try:
        _read_upgrade(sock)
        first = json.loads(_read_ws_text(sock))
        time.sleep(1.0)                       # 1000 frames are produced meanwhile
        frames = [json.loads(_read_ws_text(sock)) for _ in range(400)]
    finally:
        sock.close()
    seqs = np.array([first["seq"]] + [f["seq"] for f in frames])
    assert np.all(np.diff(seqs) > 0)
    # only what the transport buffers held was queued; then a gap, then the newest frames
    assert np.diff(seqs).max() > 300
    assert frames[-1]["seq"] - first["seq"] > 1000 + 300


def test_a_stalled_client_does_not_hold_back_another_at_the_same_rate(server):
    """One sender serves every client at a rate: a client that stopped reading is skipped while
    its send waits, never waited for, so another client at the same rate keeps getting frames.
    In frames, not seconds: the reader gets 400 frames while the stalled client, whose buffers
    hold far fewer, gets almost none of them; when it reads again it gets its backlog, then a
    gap (`seq`), then the newest frames."""
    stalled = _silent_client("127.0.0.1", server.settings.port, 100)
    try:
        _read_upgrade(stalled)
        with connect(f"{server.ws_url}/ws/reference?rate=100") as ws:
            seen = [json.loads(ws.recv(timeout=5.0))["seq"] for _ in range(400)]
        assert all(b > a for a, b in zip(seen, seen[1:]))
        got = []
        while not got or got[-1] <= seen[-1]:       # read on past the reader's last frame
            got.append(json.loads(_read_ws_text(stalled))["seq"])
            assert len(got) < 5000, "the stalled client never got a frame newer than the reader's"
    finally:
        stalled.close()
    assert all(b > a for a, b in zip(got, got[1:]))
    # what its buffers held (a few dozen frames), then the newest: not the 400 the reader got
    assert len(set(got) & set(seen)) < len(seen) // 2, (len(got), len(set(got) & set(seen)))
    assert np.diff(got).max() > (seen[-1] - seen[0]) // 2           # skipped, not waited for


def test_clients_at_different_rates_each_get_their_own(server):
    """A sender per rate: a 20 Hz and a 100 Hz client at once, each at its own rate (the gap
    between frames in loop periods, not wall-clock time)."""
    with connect(f"{server.ws_url}/ws/reference?rate=20") as slow, \
            connect(f"{server.ws_url}/ws/reference?rate=100") as fast:
        fast_seqs, slow_seqs = [], []
        while len(slow_seqs) < 20:
            slow_seqs.append(json.loads(slow.recv(timeout=5.0))["seq"])
            for _ in range(5):
                fast_seqs.append(json.loads(fast.recv(timeout=5.0))["seq"])
    assert np.median(np.diff(slow_seqs)) == pytest.approx(50, abs=5)     # 1 kHz loop / 20 Hz
    assert np.median(np.diff(fast_seqs)) == pytest.approx(10, abs=2)     # 1 kHz loop / 100 Hz
