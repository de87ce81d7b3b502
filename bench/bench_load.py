"""Load benchmark of the reference stream: N websocket clients at R Hz against the 1 kHz loop.

Starts `icpg serve` as a subprocess (no console, simulated robot on), then for each N in
--clients opens N websocket clients in a separate client process, lets them read for --seconds
and prints, per N:

- the loop's p99 period error |period - dt| (ms) and its largest period, over the run,
- overruns (ticks whose work ended after the next deadline) and skipped deadlines in the run,
- frames delivered per client (min / mean) against rate * seconds, and the delivered share,
- CPU use of the server process and of the client process (% of one core),
- the machine's load average (this machine may be shared: read the figures with it).

Targets (issue 4), at 50 clients: p99 period error < 1 ms, no overruns, >= 95 % of frames.

    .venv/bin/python bench/bench_load.py                      # 10, 50, 100 clients, 100 Hz, 30 s
    .venv/bin/python bench/bench_load.py --clients 50 --seconds 10
"""

from __future__ import annotations

import argparse
import asyncio
import json
import multiprocessing as mp
import os
import sys
import tempfile
import time
from pathlib import Path

import httpx
import psutil

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))

from tests.server_support import ServerProcess  # noqa: E402


def _client_process(url: str, count: int, seconds: float, conn, nice: int) -> None:
    """Open `count` clients, report 'connected', read for `seconds`, report the counts."""
    from websockets.asyncio.client import connect

    if nice:
        os.nice(nice)

    async def main() -> None:
        sockets = [await connect(url, max_size=2**20, ping_interval=None) for _ in range(count)]
        frames = [0] * count
        gaps = [0] * count
        window = [float("inf"), float("inf")]        # counting starts at "go"
        stop = asyncio.Event()

        async def read(i: int, ws) -> None:
            last = None
            while not stop.is_set():                 # read from the start: nothing piles up
                try:
                    message = await asyncio.wait_for(ws.recv(), 0.5)
                except (asyncio.TimeoutError, TimeoutError):
                    continue
                now = time.monotonic()
                if not window[0] <= now < window[1]:
                    continue
                seq = json.loads(message)["seq"]
                if last is not None:
                    gaps[i] = max(gaps[i], seq - last)
                last = seq
                frames[i] += 1

        readers = [asyncio.create_task(read(i, ws)) for i, ws in enumerate(sockets)]
        conn.send("connected")
        await asyncio.get_running_loop().run_in_executor(None, conn.recv)   # go
        window[0] = time.monotonic()
        window[1] = window[0] + seconds
        await asyncio.sleep(seconds + 0.05)
        stop.set()
        await asyncio.gather(*readers)
        conn.send({"frames": frames, "max_gap": gaps})
        for ws in sockets:
            await ws.close()

    asyncio.run(main())


def _cpu_seconds(proc: psutil.Process) -> float:
    t = proc.cpu_times()
    return t.user + t.system


def run_one(srv: ServerProcess, clients: int, rate: float, seconds: float, nice: int) -> dict:
    url = f"{srv.ws_url}/ws/reference?rate={rate:g}"
    parent, child = mp.Pipe()
    worker = mp.get_context("spawn").Process(target=_client_process, args=(url, clients, seconds, child, nice))
    worker.start()
    if not parent.poll(60) or parent.recv() != "connected":
        raise RuntimeError("clients did not connect")
    time.sleep(1.0)                                   # let the connections settle
    server_proc = psutil.Process(srv.process.pid)
    client_proc = psutil.Process(worker.pid)
    http = httpx.Client(base_url=srv.base_url, timeout=10)
    before = http.get("/api/state").json()["loop"]
    cpu_s0, cpu_c0, wall0 = _cpu_seconds(server_proc), _cpu_seconds(client_proc), time.monotonic()
    parent.send("go")
    result = parent.recv()
    wall = time.monotonic() - wall0
    cpu_s1, cpu_c1 = _cpu_seconds(server_proc), _cpu_seconds(client_proc)
    after = http.get("/api/state").json()["loop"]
    http.close()
    worker.join(30)
    frames = result["frames"]
    expected = rate * seconds
    return {
        "clients": clients, "rate": rate, "seconds": seconds,
        "p99_period_error_ms": after["p99_period_error_ms"], "max_period_ms": after["max_period_ms"],
        "mean_period_ms": after["mean_period_ms"], "p99_work_ms": after["p99_work_ms"],
        "overruns": after["overruns"] - before["overruns"],
        "skipped": after["skipped"] - before["skipped"],
        "frames_min": min(frames), "frames_mean": sum(frames) / len(frames), "expected": expected,
        "delivered": sum(frames) / (len(frames) * expected), "max_seq_gap": max(result["max_gap"]),
        "server_cpu": 100 * (cpu_s1 - cpu_s0) / wall, "client_cpu": 100 * (cpu_c1 - cpu_c0) / wall,
        "load": os.getloadavg()[0],
    }


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--clients", default="10,50,100", help="comma-separated client counts")
    parser.add_argument("--rate", type=float, default=100.0, help="stream rate per client, Hz")
    parser.add_argument("--seconds", type=float, default=30.0, help="duration of each run, s")
    parser.add_argument("--loop-rate", type=float, default=1000.0, help="CPG loop rate, Hz")
    parser.add_argument("--loop-priority", type=int, default=0,
                        help="SCHED_FIFO priority of the server's loop thread (0 = normal)")
    parser.add_argument("--nice", type=int, default=0,
                        help="niceness added to the server and client processes (negative needs "
                             "root: a bigger CPU share on a shared machine)")
    parser.add_argument("--json", help="also write the results to this JSON file")
    args = parser.parse_args(argv)
    counts = [int(c) for c in args.clients.split(",")]
    with tempfile.TemporaryDirectory() as tmp:
        srv = ServerProcess("--rate", f"{args.loop_rate:g}", "--history", f"{tmp}/history.sqlite3",
                            "--log-level", "warning", "--loop-priority", str(args.loop_priority),
                            env={"ICPG_TIMING_WINDOW_S": f"{args.seconds:g}"}, nice=args.nice).start()
        try:
            time.sleep(2.0)
            idle = httpx.get(f"{srv.base_url}/api/state").json()["loop"]
            print(f"machine: {psutil.cpu_count()} cores, load average {os.getloadavg()[0]:.2f}; "
                  f"loop priority {args.loop_priority}, nice {args.nice}; "
                  f"idle loop before the runs: p99 period error {idle['p99_period_error_ms']:.3f} ms, "
                  f"{idle['overruns']} overruns so far")
            header = (f"{'clients':>7} {'p99 err ms':>10} {'max ms':>7} {'overruns':>8} {'skipped':>7} "
                      f"{'frames/client min/mean (of N)':>30} {'delivered':>9} {'max gap':>7} "
                      f"{'server CPU':>10} {'client CPU':>10} {'load':>5}")
            print(header)
            results = []
            for count in counts:
                r = run_one(srv, count, args.rate, args.seconds, args.nice)
                results.append(r)
                frames = f"{r['frames_min']}/{r['frames_mean']:.0f} (of {r['expected']:.0f})"
                print(f"{count:>7} {r['p99_period_error_ms']:>10.3f} {r['max_period_ms']:>7.2f} "
                      f"{r['overruns']:>8} {r['skipped']:>7} {frames:>30} {100 * r['delivered']:>8.1f}% "
                      f"{r['max_seq_gap']:>7} {r['server_cpu']:>9.0f}% {r['client_cpu']:>9.0f}% "
                      f"{r['load']:>5.2f}", flush=True)
        finally:
            srv.stop()
    if args.json:
        Path(args.json).write_text(json.dumps(results, indent=2))
    return 0


if __name__ == "__main__":
    sys.exit(main())
