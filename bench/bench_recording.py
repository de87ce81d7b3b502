"""Benchmark of the recording's downloads: a 25 MB recording the old way against the new one.

The samples: 300 s at 100 Hz (30,000 rows) of the 7-joint iiwa playing a 10 s circle, reference
and measured arm: the default ring of `GET /api/recording.csv` (ICPG_RECORD_SECONDS = 300),
25 MB in the old format. Prints, in one run on the same machine:
  1. the live ring as CSV in this process, time and (in a second run) peak Python memory
     (tracemalloc):
     old: the ring copied whole, every float written with `repr` by a Python loop, the text
          encoded whole (what `PlainTextResponse` sent);
     new: `SharedRecording.iter_csv`: BLOCK_ROWS (500) rows at a time, compact numbers, each
          piece encoded;
  2. the same over HTTP (uvicorn on loopback, 4 parallel downloads, as `bench_load.py`'s heavy
     reads): wall time and this process's peak resident set above its start (VmHWM, reset);
  3. a session's recording file of 25 MB (the old format) in this process:
     old console: the file read whole, then its HTTP response serialized (the body copied);
     new REST: `file_chunks` (1 MiB at a time); gzip: `gzip_chunks`;
     new console: `socket.sendfile` (`web.file_download`) into a socket pair a thread drains;
  4. the same samples' file sizes: old format, new format, new format gzipped.

Run: .venv/bin/python bench/bench_recording.py
"""

from __future__ import annotations

import io
import math
import os
import socket
import sys
import tempfile
import threading
import time
import tracemalloc
from collections.abc import Callable, Iterator
from pathlib import Path

import numpy as np

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
sys.path.insert(0, ROOT)

from cpg import schema  # noqa: E402
from server.runtime.reader import SharedRecording  # noqa: E402
from server.runtime.recording_format import BLOCK_ROWS  # noqa: E402
from server.runtime.shared import Geometry, Header, SharedState  # noqa: E402
from server.therapy.downloads import file_chunks, gzip_chunks  # noqa: E402

JOINTS = [f"lbr_iiwa_joint_{k + 1}" for k in range(7)]
ROWS = 30000
PARALLEL = 4


def circle_rows(rows: int = ROWS) -> np.ndarray:
    """(rows, W) ring rows: t from 1075.5 s, phase, motion 0, period 10 s, q/dq/ddq sines of
    the joints' own phases, ee on a 7 cm circle, the measured arm 10 ms behind."""
    n, width = len(JOINTS), len(schema.header(schema.RECORDING, JOINTS))
    t = 1075.5 + 0.01 * np.arange(rows)
    w = 2 * math.pi / 10.0
    arg = w * t[:, None] + np.linspace(0.3, 2.1, n)[None, :]
    out = np.zeros((rows, width))
    out[:, 0], out[:, 1], out[:, 3] = t, (t - 1075.5) % 10.0, 10.0
    out[:, 4:4 + 3 * n] = np.hstack([0.4 * np.sin(arg), 0.4 * w * np.cos(arg),
                                     -0.4 * w * w * np.sin(arg)])
    out[:, 4 + 3 * n:7 + 3 * n] = [0.6, 0.0, 0.5] + 0.07 * np.cos(arg[:, :3])
    out[:, 7 + 3 * n:7 + 5 * n] = np.hstack([0.4 * np.sin(arg - 0.01),
                                             0.4 * w * np.cos(arg - 0.01)])
    return out


def old_format_rows(recording: SharedRecording, rows: np.ndarray) -> str:
    """The previous `SharedRecording.format_rows`: repr of every float, a Python loop."""
    out = io.StringIO()
    for row in rows.tolist():
        period = "" if math.isnan(row[3]) else repr(row[3])
        rest = ",".join(map(repr, row[4:]))
        out.write(f"{row[0]!r},{row[1]!r},{recording.motion_name(row[2])},{period},{rest}\n")
    return out.getvalue()


def old_ring_csv(recording: SharedRecording) -> bytes:
    """The previous `GET /api/recording.csv` body: the whole ring, formatted, encoded."""
    text = ",".join(recording.header()) + "\n" + old_format_rows(recording, recording.snapshot())
    return text.encode()


def new_ring_csv(recording: SharedRecording) -> Iterator[bytes]:
    return (piece.encode() for piece in recording.iter_csv())


def consume(run: Callable[[], Iterator[bytes] | bytes]) -> int:
    """Bytes of `run()`'s body, produced whole (one piece at a time for a generator)."""
    body = run()
    return len(body) if isinstance(body, bytes) else sum(len(piece) for piece in body)


def measure(run: Callable[[], Iterator[bytes] | bytes]) -> tuple[float, float, int]:
    """(seconds, peak MB of Python memory, bytes) of producing `run()`'s body: timed in one
    run, its memory traced in another (tracemalloc slows what allocates)."""
    start = time.perf_counter()
    size = consume(run)
    seconds = time.perf_counter() - start
    tracemalloc.start()
    consume(run)
    peak = tracemalloc.get_traced_memory()[1] / 1e6
    tracemalloc.stop()
    return seconds, peak, size


def rss_mb(field: str) -> float:
    for line in Path("/proc/self/status").read_text().splitlines():
        if line.startswith(field + ":"):
            return int(line.split()[1]) / 1024
    return math.nan


def over_http(recording: SharedRecording) -> dict[str, tuple[float, float]]:
    """{route: (seconds for PARALLEL downloads at once, peak RSS MB above the start)}."""
    import httpx
    import uvicorn
    from fastapi import FastAPI
    from fastapi.responses import PlainTextResponse, StreamingResponse

    app = FastAPI()

    @app.get("/old.csv")
    def old() -> PlainTextResponse:
        return PlainTextResponse(old_ring_csv(recording).decode(), media_type="text/csv")

    @app.get("/new.csv")
    def new() -> StreamingResponse:
        return StreamingResponse(new_ring_csv(recording), media_type="text/csv")

    with socket.socket() as probe:
        probe.bind(("127.0.0.1", 0))
        port = probe.getsockname()[1]
    server = uvicorn.Server(uvicorn.Config(app, host="127.0.0.1", port=port, log_level="warning"))
    thread = threading.Thread(target=server.run, daemon=True)
    thread.start()
    while not server.started:
        time.sleep(0.05)

    def fetch(path: str) -> None:
        with httpx.stream("GET", f"http://127.0.0.1:{port}{path}", timeout=300.0) as r:
            for _ in r.iter_raw():
                pass

    out = {}
    try:
        for path in ("/new.csv", "/old.csv"):    # new first: the old one's peak stays behind
            fetch(path)                          # warm
            base = rss_mb("VmRSS")
            Path("/proc/self/clear_refs").write_text("5")    # VmHWM := VmRSS
            start = time.perf_counter()
            clients = [threading.Thread(target=fetch, args=(path,)) for _ in range(PARALLEL)]
            for c in clients:
                c.start()
            for c in clients:
                c.join()
            out[path] = (time.perf_counter() - start, rss_mb("VmHWM") - base)
    finally:
        server.should_exit = True
        thread.join(10.0)
    return out


def sendfile_run(path: Path, size: int) -> Callable[[], bytes]:
    """The console's way: `socket.sendfile` of the file into a socket pair, drained by a
    thread; the body is the count it read (nothing of the file in this process's memory)."""
    def run() -> bytes:
        a, b = socket.socketpair()
        got = [0]

        def drain() -> None:
            while data := b.recv(1 << 16):
                got[0] += len(data)

        reader = threading.Thread(target=drain)
        reader.start()
        with open(path, "rb") as handle:
            a.sendfile(handle, 0, size)
        a.shutdown(socket.SHUT_WR)
        reader.join()
        a.close()
        b.close()
        return str(got[0]).encode()
    return run


def main() -> int:
    from websockets.datastructures import Headers
    from websockets.http11 import Response

    rows = circle_rows()
    shared = SharedState.create(Geometry(n=len(JOINTS), slots=4, timing_window=64,
                                         recording_rows=ROWS + 1))
    try:
        shared.recording[:ROWS] = rows
        shared.header[Header.REC_COUNT] = ROWS
        recording = SharedRecording(shared, JOINTS, ["horizontal_circle"], 100.0)
        print(f"recording: {ROWS} rows ({ROWS / 100:.0f} s at 100 Hz), "
              f"{len(recording.header())} columns")
        print("\n1. the live ring as CSV, in process")
        for name, run in (("old (repr, whole)", lambda: old_ring_csv(recording)),
                          (f"new (compact, {BLOCK_ROWS}-row blocks)", lambda: new_ring_csv(recording))):
            seconds, peak, size = measure(run)
            print(f"   {name:34} {seconds:6.2f} s  peak {peak:6.1f} MB  body {size / 1e6:5.1f} MB")

        print(f"\n2. the same over HTTP, {PARALLEL} parallel downloads (uvicorn, loopback)")
        for path, (seconds, grown) in over_http(recording).items():
            label = "old (PlainTextResponse)" if path == "/old.csv" else "new (StreamingResponse)"
            print(f"   {label:34} {seconds:6.2f} s  peak RSS +{grown:6.1f} MB")

        with tempfile.TemporaryDirectory() as folder:
            old_path, new_path = Path(folder) / "old.csv", Path(folder) / "new.csv"
            old_path.write_bytes(old_ring_csv(recording))
            new_path.write_text("".join(recording.iter_csv()))
            old_size, new_size = old_path.stat().st_size, new_path.stat().st_size

            def console_old() -> bytes:
                with open(old_path, "rb") as handle:
                    body = handle.read(old_size)
                return Response(200, "OK", Headers({"Content-Length": str(len(body))}),
                                body).serialize()

            print(f"\n3. a session's recording file of {old_size / 1e6:.1f} MB, in process")
            for name, run in (("old console (read whole)", console_old),
                              ("new REST (1 MiB chunks)", lambda: file_chunks(old_path, old_size)),
                              ("new REST .gz (gzip_chunks)", lambda: gzip_chunks(old_path, old_size)),
                              ("new console (sendfile)", sendfile_run(old_path, old_size))):
                seconds, peak, size = measure(run)
                print(f"   {name:34} {seconds:6.2f} s  peak {peak:6.1f} MB")

            gz = sum(len(piece) for piece in gzip_chunks(new_path, new_size))
            print(f"\n4. file sizes of these {ROWS} rows: old {old_size / 1e6:.1f} MB "
                  f"({old_size / ROWS:.0f} B/row, {old_size / ROWS * 6000 / 1e6:.1f} MB/min), "
                  f"new {new_size / 1e6:.1f} MB ({new_size / ROWS:.0f} B/row, "
                  f"{new_size / ROWS * 6000 / 1e6:.1f} MB/min), new .gz {gz / 1e6:.1f} MB "
                  f"({gz / new_size:.0%})")
    finally:
        shared.close()
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
