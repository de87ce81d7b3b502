"""A request with two of a header sent once (Host, Origin, Cookie, ...) is refused with 400 on
both ports of a real `icpg serve`, websocket upgrades included, never a 500; the console's
answers say `nosniff`."""

from __future__ import annotations

import socket

import pytest

from tests.server_support import ServerProcess, free_port


@pytest.fixture(scope="module")
def served(tmp_path_factory):
    console = free_port()
    srv = ServerProcess("--history", str(tmp_path_factory.mktemp("dup") / "h.sqlite3"),
                        "--console", "--console-port", str(console),
                        unset=("ICPG_START_MOVING",)).start()
    yield srv, console
    srv.stop()


def _head(port: int, request: str) -> tuple[str, str]:
    """(status line, the whole head, lower-case) of the answer to a raw request."""
    with socket.create_connection(("127.0.0.1", port), timeout=20) as s:
        s.sendall(request.encode("latin-1"))
        data = b""
        while b"\r\n\r\n" not in data:
            chunk = s.recv(65536)
            if not chunk:
                break
            data += chunk
    head = data.split(b"\r\n\r\n")[0].decode("latin-1")
    return head.split("\r\n")[0], head.lower()


UPGRADE = ("Upgrade: websocket\r\nConnection: Upgrade\r\n"
           "Sec-WebSocket-Key: dGhlIHNhbXBsZSBub25jZQ==\r\nSec-WebSocket-Version: 13\r\n")


@pytest.mark.parametrize("twice", ["Host: evil.example", "Origin: http://evil.example",
                                   "Cookie: a=b"])
def test_a_second_singleton_header_is_400_on_the_console_page_and_its_websocket(served, twice):
    _, console = served
    own = f"Host: 127.0.0.1:{console}\r\nOrigin: http://127.0.0.1:{console}\r\nCookie: x=y\r\n"
    for extra in ("", UPGRADE):
        status, head = _head(console, f"GET / HTTP/1.1\r\n{own}{twice}\r\n{extra}\r\n")
        assert status.startswith("HTTP/1.1 400"), (twice, extra, status)
        assert "x-content-type-options: nosniff" in head
    status, head = _head(console, f"GET / HTTP/1.1\r\n{own}\r\n")
    assert status.startswith("HTTP/1.1 200") and "x-content-type-options: nosniff" in head


def test_a_second_host_is_400_on_the_api(served):
    srv, _ = served
    status, _ = _head(srv.port, f"GET /api/state HTTP/1.1\r\nHost: 127.0.0.1:{srv.port}\r\n"
                                "Host: evil.example\r\n\r\n")
    assert status.startswith("HTTP/1.1 400"), status
