"""A 20-minute session's recording (120,000 rows at 100 Hz, written by the real row formatter)
downloaded from a real `icpg serve` (uvicorn, the runtime, the console on its own port): over
REST plain and gzip, and from the console behind its login, each byte for byte, while the API
process's memory stays flat (its peak resident set during the download grows by well under a
quarter of the file; the old console read the whole file, and refused one over 64 MiB)."""

from __future__ import annotations

import hashlib
import math
import threading
import time
import zlib
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path

import httpx
import numpy as np
import pytest

from cpg import schema
from server.runtime.recording_format import BLOCK_ROWS, RowFormat
from tests.console_support import ConsoleService, wait_for

TOKEN = "download-test-token"
AUTH = {"Authorization": f"Bearer {TOKEN}"}
ROWS = 20 * 60 * 100                  # 20 minutes at 100 Hz
DEG = math.pi / 180


def write_session_recording(path: Path, joints: list[str], rows: int = ROWS) -> None:
    """A session's recording of `rows` samples of a 10 s circle (every joint a sine of its own
    phase, the measured arm a little behind), formatted as the recorder formats it."""
    fmt = RowFormat(schema.RECORDING, len(joints))
    width = len(schema.header(schema.RECORDING, joints))
    n = len(joints)
    with open(path, "w", encoding="utf-8", newline="") as out:
        out.write(",".join(schema.header(schema.RECORDING, joints)) + "\n")
        for start in range(0, rows, BLOCK_ROWS):
            k = np.arange(start, min(start + BLOCK_ROWS, rows))
            t = 1075.5 + 0.01 * k
            w = 2 * math.pi / 10.0
            arg = w * t[:, None] + np.arange(n)[None, :]
            block = np.zeros((len(k), width))
            block[:, 0], block[:, 1], block[:, 3] = t, t - 1075.5, 10.0
            block[:, 4:4 + n] = 0.4 * np.sin(arg)
            block[:, 4 + n:4 + 2 * n] = 0.4 * w * np.cos(arg)
            block[:, 4 + 2 * n:4 + 3 * n] = -0.4 * w * w * np.sin(arg)
            block[:, 4 + 3 * n:7 + 3 * n] = 0.6 + 0.07 * np.sin(arg[:, :3])
            block[:, 7 + 3 * n:7 + 4 * n] = 0.4 * np.sin(arg - 0.01)
            block[:, 7 + 4 * n:7 + 5 * n] = 0.4 * w * np.cos(arg - 0.01)
            out.write(fmt.lines(block, lambda code: "horizontal_circle", t0=1075.5))


def rss_bytes(pid: int, field: str = "VmRSS") -> int:
    for line in Path(f"/proc/{pid}/status").read_text().splitlines():
        if line.startswith(field + ":"):
            return int(line.split()[1]) * 1024
    raise AssertionError(f"no {field} for process {pid}")


@contextmanager
def peak_growth(pid: int) -> Iterator[list[int]]:
    """Yields a list that holds, after the block, the growth of the process's peak resident
    set over its resident set before the block (bytes): the kernel's peak (VmHWM, reset on
    entry) where it can be reset, and a sample every 2 ms in any case."""
    base = rss_bytes(pid)
    try:
        Path(f"/proc/{pid}/clear_refs").write_text("5")   # resets VmHWM to the current RSS
        reset = True
    except OSError:
        reset = False
    peak = [base]
    done = threading.Event()

    def sample() -> None:
        while not done.is_set():
            peak[0] = max(peak[0], rss_bytes(pid))
            time.sleep(0.002)

    thread = threading.Thread(target=sample, daemon=True)
    thread.start()
    out: list[int] = []
    try:
        yield out
    finally:
        done.set()
        thread.join()
        top = max(peak[0], rss_bytes(pid, "VmHWM") if reset else 0)
        out.append(top - base)


def download(url: str, headers: dict[str, str], gz: bool = False) -> tuple[str, int, httpx.Headers]:
    """(sha256 of the body, decompressed when `gz`; bytes received; the headers), streamed."""
    digest = hashlib.sha256()
    unzip = zlib.decompressobj(16 + zlib.MAX_WBITS) if gz else None
    received = 0
    with httpx.stream("GET", url, headers=headers, timeout=120.0) as r:
        assert r.status_code == 200, r.read()[:300]
        for chunk in r.iter_raw():
            received += len(chunk)
            digest.update(unzip.decompress(chunk) if unzip is not None else chunk)
        if unzip is not None:
            digest.update(unzip.flush())
            assert unzip.eof
        return digest.hexdigest(), received, r.headers


@pytest.fixture(scope="module")
def service(tmp_path_factory: pytest.TempPathFactory) -> Iterator[ConsoleService]:
    svc = ConsoleService(tmp_path_factory.mktemp("download"), token=TOKEN).start()
    yield svc
    svc.stop()


@pytest.mark.slow
@pytest.mark.long
@pytest.mark.timeout(600)
def test_a_20_minute_recording_downloads_in_constant_memory(service: ConsoleService) -> None:
    api = service.api_url
    robot = httpx.get(f"{api}/api/robot", headers=AUTH, timeout=10.0).json()
    lim = robot["limits"]
    limits = {"lower": [v + 5 * DEG for v in lim["lower"]],
              "upper": [v - 5 * DEG for v in lim["upper"]],
              "max_velocity": list(lim["max_velocity"])}
    r = httpx.post(f"{api}/api/patients", json={"code": "P-long", "limits": limits},
                   headers=AUTH, timeout=30.0)
    assert r.status_code == 201, r.text
    sid = httpx.post(f"{api}/api/sessions", json={"patient": r.json()["id"]}, headers=AUTH,
                     timeout=30.0).json()["id"]
    time.sleep(1.0)
    assert httpx.post(f"{api}/api/sessions/{sid}/end", headers=AUTH, timeout=30.0).status_code == 200
    wait_for(lambda: httpx.get(f"{api}/api/sessions/{sid}", headers=AUTH, timeout=10.0).json()[
        "state"] not in ("running", "reporting"), 120.0, "the session's report")
    path = service.workdir / "therapy" / f"session-{sid}" / "recording.csv"
    assert path.exists()
    write_session_recording(path, robot["joints"])
    size = path.stat().st_size
    want = hashlib.sha256(path.read_bytes()).hexdigest()
    assert 45e6 < size < 70e6                           # about 2.8 MB a minute
    pid = service.process.pid
    cookie = {"Cookie": service.login_cookie("download")}
    routes = {"REST": (f"{api}/api/sessions/{sid}/recording.csv", AUTH, False),
              "REST gzip": (f"{api}/api/sessions/{sid}/recording.csv.gz", AUTH, True),
              "console": (f"{service.console_url}icpg/report/session/{sid}/recording.csv",
                          cookie, False)}
    for what, (url, headers, gz) in routes.items():
        with peak_growth(pid) as growth:
            got, received, answer = download(url, headers, gz)
        assert got == want, what
        assert growth[0] < 0.25 * size, (what, growth[0], size)
        if gz:
            assert answer["content-type"] == "application/gzip" and received < 0.6 * size
            assert answer["content-disposition"] == f'attachment; filename="session-{sid}.csv.gz"'
        else:
            assert int(answer["content-length"]) == size == received, what
            assert answer["content-type"].startswith("text/csv"), what
        print(f"{what}: {received / 1e6:.1f} MB, API process peak +{growth[0] / 1e6:.1f} MB")
    # the REST routes ask for the token, the console's for its login; no such session: 404
    assert httpx.get(routes["REST gzip"][0], timeout=10.0).status_code == 401
    assert httpx.get(routes["console"][0], timeout=10.0).status_code == 401
    for url, headers in ((f"{api}/api/sessions/999999/recording.csv.gz", AUTH),
                         (f"{service.console_url}icpg/report/session/999999/recording.csv", cookie)):
        assert httpx.get(url, headers=headers, timeout=10.0).status_code == 404, url


def test_the_console_sends_a_file_on_the_connection_websockets_hands_over(tmp_path: Path) -> None:
    """`web.file_download.FileSender` on a plain websockets 16 server: what it relies on there
    (the connection's asyncio transport, its socket, writes after close dropped) still holds."""
    import asyncio

    from websockets.asyncio.server import ServerConnection, serve
    from websockets.datastructures import Headers
    from websockets.http11 import Request, Response

    from tests.server_support import free_port
    from web.file_download import FileSender

    path = tmp_path / "file.bin"
    body = np.random.default_rng(3).bytes(3_000_000)
    path.write_bytes(body + b"not sent")
    senders = {"/file": FileSender(max_parallel=1), "/busy": FileSender(max_parallel=0)}
    taken: list[bool] = []

    async def process_request(connection: ServerConnection, request: Request) -> Response:
        head = Response(200, "OK", Headers({"Content-Type": "application/octet-stream",
                                            "Content-Length": str(len(body)),
                                            "Connection": "close"}), b"")
        sender = senders[request.path]
        taken.append(sender.send(connection, head.serialize(), path, len(body)))
        return head if taken[-1] else Response(503, "Service Unavailable",
                                               Headers({"Content-Length": "0"}), b"")

    async def handler(connection: ServerConnection) -> None:
        await connection.close()

    port, loop = free_port(), asyncio.new_event_loop()
    started, stop = threading.Event(), asyncio.Event()

    async def main() -> None:
        async with serve(handler, "127.0.0.1", port, process_request=process_request):
            started.set()
            await stop.wait()

    thread = threading.Thread(target=loop.run_until_complete, args=(main(),), daemon=True)
    thread.start()
    try:
        assert started.wait(10.0)
        got = httpx.get(f"http://127.0.0.1:{port}/file", timeout=30.0)
        assert got.status_code == 200 and got.content == body and taken == [True]
        # every slot busy: nothing is taken over, the caller answers (here 503)
        assert httpx.get(f"http://127.0.0.1:{port}/busy", timeout=30.0).status_code == 503
        assert httpx.get(f"http://127.0.0.1:{port}/file", timeout=30.0).content == body
        assert taken == [True, False, True]
    finally:
        loop.call_soon_threadsafe(stop.set)
        thread.join(10.0)
