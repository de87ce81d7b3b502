"""A session's recording file sent in pieces: plain or gzip-compressed, in constant memory.

`recording_download` says which file and how many of its bytes (its whole lines: a running
session's file grows); `file_chunks` reads them `CHUNK_BYTES` at a time; `gzip_chunks`
compresses them on the way (one `zlib` stream in the gzip format, about 0.3 MB of state), so a
download of any length holds one chunk and the compressor, never the file. Both are plain
generators: a `StreamingResponse` runs them in its thread pool, off the event loop.
"""

from __future__ import annotations

import zlib
from collections.abc import Iterator
from pathlib import Path
from typing import TYPE_CHECKING

from server.validation import CommandError

if TYPE_CHECKING:
    from server.therapy.service import TherapyService

#: bytes read (and sent) at a time
CHUNK_BYTES = 1 << 20
#: zlib's compression level of a .gz download: 1 takes a recording to 42 % of its bytes at
#: about 78 MB/s of text on one core of the development machine; 6 (zlib's default) to 37 % at
#: 13 MB/s: 4 s of the API process's CPU for a 20-minute session instead of 0.7 s, for 5 % of
#: the bytes (the API process serves the stream clients and shares the cores with the loop)
GZIP_LEVEL = 1


def complete_size(path: Path, size: int) -> int:
    """Bytes of the first `size` of the file `path` up to the end of its last whole line (a
    torn last line, one being written, left out): what a download of a growing file sends."""
    with open(path, "rb") as handle:
        end = size
        while end > 0:
            start = max(0, end - (1 << 16))
            handle.seek(start)
            tail = handle.read(end - start)
            newline = tail.rfind(b"\n")
            if newline >= 0:
                return start + newline + 1
            end = start
    return 0


def file_chunks(path: Path, size: int, chunk: int = CHUNK_BYTES) -> Iterator[bytes]:
    """The first `size` bytes of the file `path`, `chunk` bytes at a time (fewer when the file
    is shorter: it ends there)."""
    left = size
    with open(path, "rb") as handle:
        while left > 0:
            data = handle.read(min(left, chunk))
            if not data:
                return
            left -= len(data)
            yield data


def gzip_chunks(path: Path, size: int, chunk: int = CHUNK_BYTES,
                level: int = GZIP_LEVEL) -> Iterator[bytes]:
    """The first `size` bytes of `path` as one gzip member (RFC 1952; no file name, time 0),
    compressed `chunk` bytes at a time."""
    compressor = zlib.compressobj(level, zlib.DEFLATED, 16 + zlib.MAX_WBITS)   # 16+: gzip
    for data in file_chunks(path, size, chunk):
        out = compressor.compress(data)
        if out:
            yield out
    yield compressor.flush()


def recording_download(service: TherapyService, session_id: int) -> tuple[Path, int]:
    """(the session's recording file, the bytes to send: its whole lines now, a running
    session's file growing); the service's 404 when it has no file."""
    path, size = service.recording_file(session_id)
    try:
        return path, complete_size(path, size)
    except OSError:                       # deleted since (its patient was)
        raise CommandError(404, f"session {session_id} has no recording file",
                           {"key": "id"}) from None


__all__ = ["CHUNK_BYTES", "GZIP_LEVEL", "complete_size", "file_chunks", "gzip_chunks", "recording_download"]
