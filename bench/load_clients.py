"""The client processes of bench/bench_load.py: stream clients and console viewers, apart from
the service under test (and from the bench's own process), each reporting what it received."""

from __future__ import annotations

import asyncio
import multiprocessing as mp
import time


def seq_of(message: str | bytes) -> int:
    """The `seq` of a stream frame, read without parsing the rest (it is the first key)."""
    text = message if isinstance(message, str) else message.decode()
    return int(text[7:text.index(",", 7)]) if text.startswith('{"seq":') else -1


def _client_process(stream_url: str, console_url: str | None, clients: int, viewers: int,
                    seconds: float, conn) -> None:
    """Open the clients, report 'connected', wait for ("go", first seq, end seq), read for
    `seconds`, report what arrived: per stream client the frames that arrived in the window,
    and the frames of the window's loop time (first <= seq < end) whenever they arrived (a
    client process that lags behind still counts what the service sent it)."""
    import viser
    from websockets.asyncio.client import connect

    async def main() -> None:
        streams = [await connect(stream_url, max_size=2**20, ping_interval=None)
                   for _ in range(clients)]
        page = console_url.replace("ws://", "http://") if console_url else None
        views = [await connect(console_url, max_size=2**26, ping_interval=None, origin=page,
                               subprotocols=[f"viser-v{viser.__version__}"])
                 for _ in range(viewers)] if console_url else []
        frames = [0] * clients
        by_seq = [0] * clients
        view_bytes = [0] * len(views)
        errors: list[str] = []
        window = [float("inf"), float("inf")]
        span = [float("inf"), float("inf")]

        # one recv per frame, no timeout task around it (the reading process stays cheap);
        # cancelled at the end (websockets' recv is safe to cancel)
        async def read_stream(i: int, ws) -> None:
            try:
                async for message in ws:
                    now = time.monotonic()
                    frames[i] += window[0] <= now < window[1]
                    seq = seq_of(message)
                    by_seq[i] += span[0] <= seq < span[1]
                    if seq >= span[1] and now >= window[1]:
                        return                       # the window's frames are all in
            except Exception as exc:  # noqa: BLE001
                errors.append(repr(exc))

        async def read_view(i: int, ws) -> None:
            try:
                async for message in ws:
                    view_bytes[i] += len(message)
            except Exception as exc:  # noqa: BLE001
                errors.append(f"viewer: {exc!r}")

        tasks = [asyncio.create_task(read_stream(i, ws)) for i, ws in enumerate(streams)]
        views_tasks = [asyncio.create_task(read_view(i, ws)) for i, ws in enumerate(views)]
        conn.send("connected")
        _, span[0], span[1] = await asyncio.get_running_loop().run_in_executor(None, conn.recv)
        window[0] = time.monotonic()
        window[1] = window[0] + seconds
        await asyncio.sleep(seconds + 0.05)
        for task in views_tasks:
            task.cancel()
        if tasks:                # the window's last frames, still on their way to a lagging reader
            await asyncio.wait(tasks, timeout=5.0)
        for task in tasks:
            task.cancel()
        await asyncio.gather(*tasks, *views_tasks, return_exceptions=True)
        conn.send({"frames": frames, "by_seq": by_seq, "view_bytes": view_bytes, "errors": errors})
        # all at once, each reading until its close is answered: a client that stopped reading
        # cannot get the answer behind the frames queued for it (websockets pauses reading past
        # max_queue) and waits its close_timeout (10 s); one after the other, 100 clients took
        # over 15 minutes, and the service rightly counted those not closed yet
        await asyncio.gather(*(_close_reading(ws) for ws in streams + views))

    asyncio.run(main())


async def _close_reading(ws) -> None:
    """Close `ws`, reading (and dropping) what arrives until the closing handshake ends."""
    async def drain() -> None:
        try:
            async for _ in ws:
                pass
        except Exception:  # noqa: BLE001 - closed with an error: closed all the same
            pass

    reader = asyncio.create_task(drain())
    await ws.close()
    await reader


def _split(clients: int, processes: int) -> list[int]:
    """`clients` shared out over at most `processes` client processes (none empty)."""
    k = max(1, min(processes, clients))
    return [clients // k + (i < clients % k) for i in range(k)] if clients else []


def start_clients(name: str, stream_url: str, console_url: str | None, clients: int,
                  viewers: int, seconds: float, processes: int) -> list[tuple]:
    """The client processes of a phase, each connected: the stream clients shared out over
    `processes` processes, the viewers in one of their own (a single process reading 10,000
    frames a second, beside a viewer's scene, was itself the bottleneck on a busy host)."""
    jobs = [(n, 0) for n in _split(clients, processes)]
    if console_url and viewers:
        jobs.append((0, viewers))
    workers = []
    for n, v in jobs:
        parent, child = mp.Pipe()
        worker = mp.get_context("spawn").Process(
            target=_client_process, args=(stream_url, console_url if v else None, n, v, seconds, child))
        worker.start()
        workers.append((worker, parent))
    for worker, parent in workers:
        if not parent.poll(120) or parent.recv() != "connected":
            raise RuntimeError(f"{name}: clients did not connect")
    return workers
