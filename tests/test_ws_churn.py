"""Stream clients come and go in every way real clients do; the server lets go of each of them.

A real uvicorn server (in this process, `ServerThread`) with a cap of `CAP` stream clients and a
short stall timeout. Each test sends a wave of `CAP` clients that leave one way (a clean close,
a close while the server sends at 1 kHz, a client that stopped reading then closes, a TCP socket
closed without a close frame, a client process killed with SIGKILL, a close frame whose answer is
never read, a client that stops reading and keeps its socket open), then checks that the server
counts no stream client within a bounded time, holds no socket of the wave, and admits a fresh
full wave of `CAP` clients (the one after them gets 1013). A client that reads, however slowly,
is not dropped.
"""

from __future__ import annotations

import asyncio
import base64
import contextlib
import os
import signal
import socket
import subprocess
import sys
import time

import httpx
import psutil
import pytest
from websockets.asyncio.client import connect
from websockets.exceptions import ConnectionClosed

from tests.server_support import REPO, ServerThread

# waves of clients leaving every way, each waited out: CI runs these, `make test-fast` does not
pytestmark = pytest.mark.slow

#: most stream clients the test server admits (ICPG_MAX_STREAM_CLIENTS)
CAP = 20
#: the test server's ICPG_STREAM_STALL_TIMEOUT_S, s
STALL_S = 2.0
#: how long the server may take to let go of a wave that left, s
LET_GO_S = STALL_S + 6.0


@pytest.fixture(scope="module")
def server(tmp_path_factory):
    srv = ServerThread(history_path=tmp_path_factory.mktemp("churn") / "h.sqlite3",
                       max_stream_clients=CAP, stream_stall_timeout_s=STALL_S).start()
    yield srv
    srv.stop()


def _count(srv: ServerThread) -> int:
    return httpx.get(f"{srv.base_url}/api/health", timeout=10.0).json()["stream_clients"]


def _server_sockets(srv: ServerThread, client_ports: set[int]) -> set[int]:
    """The ports of `client_ports` to which the server (this process) still holds a socket."""
    held = set()
    for conn in psutil.Process().net_connections(kind="tcp"):
        if conn.laddr and conn.raddr and conn.laddr.port == srv.settings.port \
                and conn.raddr.port in client_ports:
            held.add(conn.raddr.port)
    return held


def _wait_let_go(srv: ServerThread, client_ports: set[int] = frozenset(),
                 timeout: float = LET_GO_S) -> None:
    """Wait until the server counts no stream client and holds none of `client_ports`."""
    deadline = time.monotonic() + timeout
    while True:
        count, held = _count(srv), _server_sockets(srv, set(client_ports))
        if count == 0 and not held:
            return
        if time.monotonic() > deadline:
            pytest.fail(f"{timeout:g} s after the wave left the server still counts {count} "
                        f"stream clients and holds {len(held)} of their sockets")
        time.sleep(0.1)


def _url(srv: ServerThread, rate: int) -> str:
    return f"{srv.ws_url}/ws/reference?rate={rate}"


async def _open(srv: ServerThread, rate: int, n: int = CAP, **kwargs) -> list:
    """`n` stream clients that each got a first frame (not a refusal)."""
    clients = [await connect(_url(srv, rate), ping_interval=None, **kwargs) for _ in range(n)]
    for ws in clients:
        await asyncio.wait_for(ws.recv(), 5.0)
    return clients


async def _close_while_reading(clients: list) -> None:
    """Close `clients` at once, each reading (and dropping) frames until its close is answered,
    as a client with a reading task does."""
    async def drain(ws) -> None:
        with contextlib.suppress(ConnectionClosed):
            async for _ in ws:
                pass

    readers = [asyncio.create_task(drain(ws)) for ws in clients]
    await asyncio.gather(*(ws.close() for ws in clients))
    await asyncio.gather(*readers)


def _port(ws) -> int:
    return ws.transport.get_extra_info("sockname")[1]


def _a_full_wave_is_admitted(srv: ServerThread) -> None:
    """`CAP` fresh clients all get frames; one more is refused with 1013; then all close."""
    async def wave() -> None:
        clients = await _open(srv, 100)
        async with connect(_url(srv, 100), ping_interval=None) as extra:
            with pytest.raises(ConnectionClosed) as refused:
                await asyncio.wait_for(extra.recv(), 5.0)
        assert refused.value.rcvd is not None and refused.value.rcvd.code == 1013
        await _close_while_reading(clients)

    asyncio.run(wave())
    _wait_let_go(srv)


def _raw_client(srv: ServerThread, rate: int) -> socket.socket:
    """A websocket client on a bare socket (4 KiB receive buffer) past its handshake."""
    sock = socket.socket(socket.AF_INET, socket.SOCK_STREAM)
    sock.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 4096)
    sock.connect(("127.0.0.1", srv.settings.port))
    key = base64.b64encode(os.urandom(16)).decode()
    sock.sendall((f"GET /ws/reference?rate={rate} HTTP/1.1\r\nHost: 127.0.0.1:{srv.settings.port}\r\n"
                  "Upgrade: websocket\r\nConnection: Upgrade\r\n"
                  f"Sec-WebSocket-Key: {key}\r\nSec-WebSocket-Version: 13\r\n\r\n").encode())
    head = b""
    while b"\r\n\r\n" not in head:
        chunk = sock.recv(1)
        assert chunk, "the server closed the connection during the handshake"
        head += chunk
    assert b" 101 " in head.split(b"\r\n")[0], head
    return sock


def _masked_close_frame(code: int = 1000) -> bytes:
    """A client-to-server close frame (masked, as RFC 6455 requires of clients)."""
    payload = code.to_bytes(2, "big")
    mask = os.urandom(4)
    return bytes([0x88, 0x80 | len(payload)]) + mask + bytes(b ^ mask[i % 4] for i, b in enumerate(payload))


def _wait_count(srv: ServerThread, n: int, timeout: float = 10.0) -> None:
    deadline = time.monotonic() + timeout
    while _count(srv) != n:
        assert time.monotonic() < deadline, f"the server never counted {n} stream clients"
        time.sleep(0.05)


# ============================================================================ ways of leaving

def test_clients_that_close_cleanly_are_let_go(server):
    async def wave() -> set[int]:
        clients = await _open(server, 100)
        ports = {_port(ws) for ws in clients}
        for ws in clients:                  # one at a time, each while the others stream
            await _close_while_reading([ws])
        return ports

    _wait_let_go(server, asyncio.run(wave()))
    _a_full_wave_is_admitted(server)


def test_clients_that_close_while_the_server_sends_at_1_khz_are_let_go(server):
    async def wave() -> set[int]:
        clients = await _open(server, 1000)
        ports = {_port(ws) for ws in clients}
        await _close_while_reading(clients)
        return ports

    _wait_let_go(server, asyncio.run(wave()))
    _a_full_wave_is_admitted(server)


def test_clients_that_stop_reading_then_close_are_let_go(server):
    async def wave() -> set[int]:
        clients = await _open(server, 1000, close_timeout=1.0)
        ports = {_port(ws) for ws in clients}
        await asyncio.sleep(1.0)            # every buffer on the way fills; nothing is read
        # each close frame reaches the server; its answer waits behind unread frames
        await asyncio.gather(*(ws.close() for ws in clients))
        return ports

    _wait_let_go(server, asyncio.run(wave()))
    _a_full_wave_is_admitted(server)


def test_sockets_closed_without_a_close_frame_are_let_go(server):
    socks = [_raw_client(server, 1000) for _ in range(CAP)]
    ports = {s.getsockname()[1] for s in socks}
    _wait_count(server, CAP)
    time.sleep(0.3)
    for i, sock in enumerate(socks):
        if i % 2:
            sock.shutdown(socket.SHUT_RDWR)       # FIN; the rest: close with unread data (RST)
        sock.close()
    _wait_let_go(server, ports)
    _a_full_wave_is_admitted(server)


_KILLED_CLIENT = """
import sys
from websockets.sync.client import connect
clients = [connect(sys.argv[1], ping_interval=None) for _ in range(int(sys.argv[2]))]
for ws in clients:
    ws.recv(timeout=5)
print("streaming", flush=True)
while True:
    for ws in clients:
        ws.recv(timeout=5)
"""


def test_clients_of_a_process_killed_with_sigkill_are_let_go(server):
    proc = subprocess.Popen([sys.executable, "-c", _KILLED_CLIENT, _url(server, 1000), str(CAP)],
                            cwd=REPO, stdout=subprocess.PIPE, text=True)
    try:
        assert proc.stdout.readline().strip() == "streaming"
        _wait_count(server, CAP)
        ports = {c.laddr.port for c in psutil.Process(proc.pid).net_connections(kind="tcp")
                 if c.raddr and c.raddr.port == server.settings.port}
        assert len(ports) == CAP
        time.sleep(0.3)
        proc.send_signal(signal.SIGKILL)
        proc.wait(10)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait(10)
    _wait_let_go(server, ports)
    _a_full_wave_is_admitted(server)


def test_clients_that_send_a_close_frame_and_never_read_the_answer_are_let_go(server):
    socks = [_raw_client(server, 1000) for _ in range(CAP)]
    try:
        ports = {s.getsockname()[1] for s in socks}
        _wait_count(server, CAP)
        time.sleep(0.5)                       # the server's buffers toward them fill
        for sock in socks:
            sock.sendall(_masked_close_frame())
        # the sockets stay open and unread: the server's answer (behind the frames) can never
        # be delivered, so it must give up on the closing handshake by itself
        _wait_let_go(server, ports)
    finally:
        for sock in socks:
            sock.close()
    _a_full_wave_is_admitted(server)


def test_clients_that_stop_reading_and_keep_the_socket_open_are_let_go(server):
    """The leak: a client that takes nothing (a stuck process, a peer gone without a FIN or RST)
    held its stream slot and its connection for good, even after the server's own keepalive gave
    up on it. After ICPG_STREAM_STALL_TIMEOUT_S s without taking any data it is dropped."""
    socks = [_raw_client(server, 1000) for _ in range(CAP)]
    try:
        ports = {s.getsockname()[1] for s in socks}
        _wait_count(server, CAP)
        t0 = time.monotonic()
        _wait_let_go(server, ports)
        assert time.monotonic() - t0 >= STALL_S - 0.5     # not before it stalled that long
    finally:
        for sock in socks:
            sock.close()
    _a_full_wave_is_admitted(server)


@pytest.mark.slow
def test_a_slow_reader_is_not_dropped(server):
    """A client that reads, however slowly, keeps its stream (the stall timeout counts time
    without any progress, not time behind)."""
    sock = _raw_client(server, 1000)
    try:
        deadline = time.monotonic() + 3 * STALL_S
        while time.monotonic() < deadline:
            assert sock.recv(4096), "the server dropped a client that was reading"
            time.sleep(0.05)                  # at most about 80 KiB/s: far behind a 1 kHz stream
        assert _count(server) == 1
    finally:
        sock.close()
    _wait_let_go(server)
