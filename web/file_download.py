"""A file of any length sent from the console's port in constant memory (`FileSender`).

The console's HTTP answers are those of viser's `websockets` server: `process_request` returns
one `websockets.http11.Response`, whose body is bytes in memory, and websockets closes the
connection after sending it. There is no streamed body, and viser's own file download
(`send_file_download`) also takes the whole file as bytes. So a session's recording (2.8 MB a
minute at 100 Hz: 56 MB for 20 minutes) is sent by the connection's own socket:

- `FileSender.send(connection, head, path, size)` duplicates the TCP socket under the
  connection's asyncio transport (`transport.get_extra_info("socket")`, asyncio's documented
  way to it), closes the transport (websockets then writes nothing more on it: its own answer is
  dropped, and the duplicate keeps the TCP connection open), and in a thread of its own writes
  the HTTP head and then the file with `socket.sendfile` (the kernel copies the file to the
  socket: nothing of it passes through Python), half-closes, and waits for the browser to close;
- at most `max_parallel` downloads run at once (more are answered 503 by the caller), each
  gives up after `SEND_TIMEOUT_S` s without progress, and a TLS connection (whose bytes must go
  through the transport) is not taken over (the caller answers it another way).

What this relies on in websockets 16 (`tests/test_recording_download.py` checks it): a
`ServerConnection` has its asyncio `transport` as an attribute, and writes to a closed transport
are dropped (asyncio's own rule) rather than raised.
"""

from __future__ import annotations

import logging
import os
import socket
import threading
from pathlib import Path

from websockets.asyncio.server import ServerConnection

log = logging.getLogger(__name__)

#: most downloads sent at once (each holds a thread and a socket, never the file)
MAX_PARALLEL = 4
#: a download whose browser takes nothing for this long is given up, s
SEND_TIMEOUT_S = 60.0
#: how long the socket waits for the browser to close after the last byte, s
LINGER_S = 5.0


class FileSender:
    """Sends files over connections taken from websockets, at most `max_parallel` at once."""

    def __init__(self, max_parallel: int = MAX_PARALLEL) -> None:
        self._slots = threading.BoundedSemaphore(max_parallel)

    def send(self, connection: ServerConnection, head: bytes, path: Path, size: int) -> bool:
        """Take `connection` over and send `head` (the HTTP status line and headers, ended by an
        empty line) and the first `size` bytes of `path` in a thread; call it from the event
        loop, in `process_request`. False (nothing done) when `max_parallel` downloads run or
        the connection cannot be taken over (TLS); the caller then answers it itself."""
        transport = getattr(connection, "transport", None)
        if transport is None or transport.get_extra_info("sslcontext") is not None:
            return False
        raw = transport.get_extra_info("socket")
        if raw is None or not self._slots.acquire(blocking=False):
            return False
        try:
            own = socket.socket(fileno=os.dup(raw.fileno()))
        except OSError:
            self._slots.release()
            raise
        transport.close()          # websockets writes nothing more; `own` keeps the connection
        threading.Thread(target=self._run, args=(own, head, path, size), daemon=True,
                         name="icpg-console-download").start()
        return True

    def _run(self, sock: socket.socket, head: bytes, path: Path, size: int) -> None:
        try:
            sock.settimeout(SEND_TIMEOUT_S)
            sock.sendall(head)
            with open(path, "rb") as handle:
                sock.sendfile(handle, 0, size)
            sock.shutdown(socket.SHUT_WR)
            sock.settimeout(LINGER_S)      # read until the browser closes: no reset cuts the end
            while sock.recv(4096):
                pass
        except OSError as exc:             # the browser went away, or took nothing for a minute
            log.info("console: a download of %s ended early: %s", path.name, exc)
        finally:
            sock.close()
            self._slots.release()


__all__ = ["FileSender", "LINGER_S", "MAX_PARALLEL", "SEND_TIMEOUT_S"]
