"""Load benchmark of the service: the 1 kHz loop (in its runtime process) under stream clients,
console viewers, heavy reads, and the latency of a command.

Starts `icpg serve` as a subprocess (console on, simulated robot on, no token), then runs, one
after the other, each for --seconds:

1. `idle`: nothing connected;
2. `3v+N`: 3 console viewers (websocket clients on the console port that receive what a
   browser's page would: the scene and GUI messages) and N stream clients at --rate Hz, for each
   N in --clients;
3. `heavy`: 3 viewers, 100 stream clients and four parallel `/api/recording.csv` downloads,
   repeated for the whole phase;
4. `ack`: --commands period changes over REST while a 1 kHz stream client watches: the time from
   sending the command to its 200, and from the 200 to the first frame showing the new period.

For each phase it prints the loop's p99 |period - dt| and largest period over the phase (the
timing window is set to the phase length), overruns (ticks whose work ended after the next
deadline) per 10,000 periods, frames delivered to the worst stream client (those of the
phase's loop time, `seq`, whenever they arrived; and those that arrived within the phase), the CPU use of the API
process, of the runtime process and of the client processes, and the machine's load average;
for a phase with stream clients also the API process's CPU per 1,000 frames/s sent (of the whole
process, and above the phase with the same viewers and no stream client, when it ran: what the
stream itself costs). The clients run in processes of their own, apart from the service: the
stream clients shared out over --client-processes processes, the viewers in one more (one
process reading 10,000 frames a second was itself the bottleneck on a busy host). --noise N
runs N busy-loop processes beside the service for the whole run: a noisy host, reproducibly.
The figures of the old design (the loop as a thread beside uvicorn and the console, measured
on the same kind of machine) are printed for comparison.

Targets (issue 10), 2-core machine, default scheduling: <= 1 overrun in 10,000 periods and p99
|period - dt| <= 0.25 ms with 3 viewers and 100 clients, and the same under heavy reads; >= 99 %
of frames to each of 100 clients; 200 clients served with no error; acknowledgement to a
visible change within 5 ms p99.

    .venv/bin/python bench/bench_load.py                       # 30 s phases, 10/50/100/200
    .venv/bin/python bench/bench_load.py --seconds 10 --clients 0,100 --phases streams
    .venv/bin/python bench/bench_load.py --seconds 10 --clients 0,100 --phases streams --noise 1
"""

from __future__ import annotations

import argparse
import asyncio
import json
import os
import subprocess
import sys
import tempfile
import threading
import time
from pathlib import Path

import httpx
import numpy as np
import psutil

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))

from tests.server_support import ServerProcess, free_port  # noqa: E402

from load_clients import seq_of, start_clients  # noqa: E402  (beside this file)

#: The old design (loop thread in the API's interpreter), measured on the 2-core machine.
OLD_DESIGN = [
    ("idle", "0.84 ms", "0.7 % (70 per 10k)"),
    ("3 viewers + 100 clients", "2.5 ms", "5.0 % (500 per 10k)"),
    ("heavy reads (4 x recording.csv)", "stalls of up to 846 ms", "-"),
]


def _current_seq(srv: ServerProcess) -> int:
    """The loop's newest `seq` now: the first frame of a fresh stream client (sent at once)."""
    from websockets.sync.client import connect

    with connect(f"{srv.ws_url}/ws/reference?rate=1000", open_timeout=10) as ws:
        return seq_of(ws.recv(timeout=10))


def _cpu(proc: psutil.Process | None) -> float:
    if proc is None:
        return 0.0
    try:
        t = proc.cpu_times()
    except psutil.Error:
        return 0.0
    return t.user + t.system


class Service:
    """`icpg serve` with its console, and handles on its two processes."""

    def __init__(self, tmp: str, seconds: float, loop_rate: float, extra: list[str]) -> None:
        self.console_port = free_port()
        self.loop_rate = loop_rate
        self.srv = ServerProcess("--rate", f"{loop_rate:g}", "--history", f"{tmp}/history.sqlite3",
                                 "--log-level", "warning", "--console",
                                 "--console-port", str(self.console_port), *extra,
                                 env={"ICPG_TIMING_WINDOW_S": f"{seconds:g}"})
        self.srv.start()
        health = httpx.get(f"{self.srv.base_url}/api/health").json()
        self.api = psutil.Process(self.srv.process.pid)
        self.runtime = psutil.Process(health["runtime"]["pid"])
        self.console_ok = bool(health.get("console", {}).get("running"))

    def loop(self) -> dict:
        return httpx.get(f"{self.srv.base_url}/api/state", timeout=10).json()["loop"]

    def stop(self) -> None:
        self.srv.stop()


def _wait_streams_closed(srv: ServerProcess, timeout: float = 30.0) -> int:
    """Wait until the service has let go of the phase's stream clients; returns how many it
    still counts after `timeout` s (0 when all are gone)."""
    deadline = time.monotonic() + timeout
    while True:
        count = httpx.get(f"{srv.base_url}/api/health", timeout=10).json()["stream_clients"]
        if count == 0 or time.monotonic() > deadline:
            return count
        time.sleep(0.2)


def run_phase(svc: Service, name: str, clients: int, viewers: int, rate: float, seconds: float,
              heavy: bool = False, processes: int = 4) -> dict:
    srv = svc.srv
    stream_url = f"{srv.ws_url}/ws/reference?rate={rate:g}"
    console_url = f"ws://127.0.0.1:{svc.console_port}" if viewers and svc.console_ok else None
    workers = start_clients(name, stream_url, console_url, clients, viewers, seconds, processes)
    if workers:
        time.sleep(1.0)
    client_procs = [psutil.Process(w.pid) for w, _ in workers]
    downloads = {"count": 0, "bytes": 0, "errors": 0}
    stop = threading.Event()

    def download() -> None:
        with httpx.Client(base_url=srv.base_url, timeout=60) as http:
            while not stop.is_set():
                try:
                    r = http.get("/api/recording.csv")
                    downloads["count"] += 1
                    downloads["bytes"] += len(r.content)
                    downloads["errors"] += r.status_code != 200
                except httpx.HTTPError:
                    downloads["errors"] += 1

    before = svc.loop()
    cpu0 = (_cpu(svc.api), _cpu(svc.runtime), sum(map(_cpu, client_procs)), time.monotonic())
    downloaders = [threading.Thread(target=download) for _ in range(4 if heavy else 0)]
    for d in downloaders:
        d.start()
    result: dict[str, list] = {"frames": [], "by_seq": [], "view_bytes": [], "errors": []}
    first = _current_seq(srv) if clients else 0
    for _, parent in workers:
        parent.send(("go", first, first + round(seconds * svc.loop_rate)))
    for _, parent in workers:
        for key, values in parent.recv().items():
            result[key] += values
    if not workers:
        time.sleep(seconds)
    stop.set()
    for d in downloaders:
        d.join(60)
    wall = time.monotonic() - cpu0[3]
    cpu1 = (_cpu(svc.api), _cpu(svc.runtime), sum(map(_cpu, client_procs)))
    after = svc.loop()
    for worker, _ in workers:
        worker.join(30)
        if worker.is_alive():            # a client stuck in its closing handshake
            print(f"{'':>10} a client process did not exit within 30 s; terminated")
            worker.terminate()
            worker.join(5)
    left = _wait_streams_closed(srv)
    periods = after["steps"] - before["steps"]
    frames = result["frames"]
    expected = rate * seconds
    return {
        "phase": name, "clients": clients, "heavy": heavy, "viewers": len(result["view_bytes"]),
        "p99_period_error_ms": after["p99_period_error_ms"], "max_period_ms": after["max_period_ms"],
        "overruns": after["overruns"] - before["overruns"], "periods": periods,
        "per_10k": 1e4 * (after["overruns"] - before["overruns"]) / max(periods, 1),
        "frames_min": min(frames) if frames else None,
        "delivered_min": min(frames) / expected if frames else None,
        "by_seq_min": min(result["by_seq"]) if frames else None,
        "delivered_by_seq_min": min(result["by_seq"]) / expected if frames else None,
        "view_kib_s": sum(result["view_bytes"]) / 1024 / seconds if result["view_bytes"] else 0,
        "errors": result["errors"][:3], "error_count": len(result["errors"]),
        "downloads": downloads, "streams_left": left,
        "frames_per_s": sum(result["by_seq"]) / seconds,
        "cpu_api": 100 * (cpu1[0] - cpu0[0]) / wall, "cpu_runtime": 100 * (cpu1[1] - cpu0[1]) / wall,
        "cpu_clients": 100 * (cpu1[2] - cpu0[2]) / wall, "load": os.getloadavg()[0],
    }


async def _ack_latency(srv: ServerProcess, commands: int) -> dict:
    """REST period changes watched by a 1 kHz stream client."""
    from websockets.asyncio.client import connect

    sent_to_200, ok_to_visible = [], []
    async with connect(f"{srv.ws_url}/ws/reference?rate=1000", ping_interval=None) as ws, \
            httpx.AsyncClient(base_url=srv.base_url, timeout=10) as http:
        state = (await http.get("/api/motions")).json()
        circle = next(m for m in state if m["name"] == "horizontal_circle")
        periods = [circle["t_min"] * 1.5 + 0.1 * k for k in range(commands)]

        async def watch(period: float) -> float:
            while True:
                frame = json.loads(await ws.recv())
                if frame["period"] == period:
                    return time.perf_counter()

        await http.post("/api/command", json={"motion": "horizontal_circle", "period": 10.0})
        for period in periods:
            while True:                                  # drain what is queued
                try:
                    await asyncio.wait_for(ws.recv(), 0.002)
                except (asyncio.TimeoutError, TimeoutError):
                    break
            watcher = asyncio.create_task(watch(period))
            t0 = time.perf_counter()
            r = await http.post("/api/command", json={"period": period})
            t1 = time.perf_counter()
            assert r.status_code == 200, r.text
            seen = await asyncio.wait_for(watcher, 5)
            sent_to_200.append(t1 - t0)
            ok_to_visible.append(max(0.0, seen - t1))
            await asyncio.sleep(0.05)
    ms = 1e3
    return {"commands": commands,
            "sent_to_200_p50_ms": float(np.percentile(sent_to_200, 50)) * ms,
            "sent_to_200_p99_ms": float(np.percentile(sent_to_200, 99)) * ms,
            "ok_to_visible_p50_ms": float(np.percentile(ok_to_visible, 50)) * ms,
            "ok_to_visible_p99_ms": float(np.percentile(ok_to_visible, 99)) * ms}


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--clients", default="10,50,100,200", help="comma-separated client counts")
    parser.add_argument("--viewers", type=int, default=3, help="console viewers in each phase")
    parser.add_argument("--rate", type=float, default=100.0, help="stream rate per client, Hz")
    parser.add_argument("--seconds", type=float, default=30.0, help="duration of each phase, s")
    parser.add_argument("--loop-rate", type=float, default=1000.0, help="CPG loop rate, Hz")
    parser.add_argument("--commands", type=int, default=200, help="commands in the ack phase")
    parser.add_argument("--spin-us", type=float, default=None,
                        help="the loop's spin before each deadline (default: the service's)")
    parser.add_argument("--loop-nice", type=int, default=None,
                        help="niceness of the runtime (default: the service's)")
    parser.add_argument("--loop-priority", type=int, default=0,
                        help="SCHED_FIFO priority of the runtime (0: default scheduling)")
    parser.add_argument("--phases", default="idle,streams,heavy,ack",
                        help="which phases to run (comma-separated)")
    parser.add_argument("--client-processes", type=int, default=4,
                        help="processes the stream clients are shared out over (viewers: one more)")
    parser.add_argument("--noise", type=int, default=0,
                        help="busy-loop processes run beside the service for the whole run (a noisy host)")
    parser.add_argument("--json", help="also write the results to this JSON file")
    args = parser.parse_args(argv)
    extra = ["--loop-priority", str(args.loop_priority)]
    if args.spin_us is not None:
        extra += ["--loop-spin-us", f"{args.spin_us:g}"]
    if args.loop_nice is not None:
        extra += ["--loop-nice", str(args.loop_nice)]
    wanted = set(args.phases.split(","))
    counts = [int(c) for c in args.clients.split(",") if c]
    results = []
    noise = [subprocess.Popen([sys.executable, "-c", "while True: pass"]) for _ in range(args.noise)]
    try:
        return _run(args, wanted, counts, extra, results)
    finally:
        for proc in noise:
            proc.kill()
            proc.wait()


def _per_kfps(r: dict, base: dict | None) -> str:
    """The API process's CPU per 1,000 stream frames/s sent: of the whole process, and above
    `base` (the same viewers without stream clients: what the stream itself costs)."""
    if not r["frames_per_s"]:
        return ""
    k = r["frames_per_s"] / 1000
    text = f"API CPU per 1,000 frames/s: {r['cpu_api'] / k:.2f} % (the whole process)"
    if base is not None:
        text += f", {(r['cpu_api'] - base['cpu_api']) / k:.2f} % above {base['phase']}"
    return f"{text}; {r['frames_per_s']:.0f} frames/s to {r['clients']} clients"


def _run(args: argparse.Namespace, wanted: set[str], counts: list[int], extra: list[str],
         results: list[dict]) -> int:
    with tempfile.TemporaryDirectory() as tmp:
        svc = Service(tmp, args.seconds, args.loop_rate, extra)
        try:
            time.sleep(2.0)
            print(f"machine: {psutil.cpu_count()} cores, load average {os.getloadavg()[0]:.2f} "
                  f"at start; {'SCHED_FIFO %d' % args.loop_priority if args.loop_priority else 'default scheduling'}; "
                  f"spin {args.spin_us if args.spin_us is not None else 'default'} us; "
                  f"runtime nice {args.loop_nice if args.loop_nice is not None else 'default'}; "
                  f"console {'on' if svc.console_ok else 'NOT running'}; "
                  f"{args.seconds:g} s per phase, streams at {args.rate:g} Hz; stream clients in "
                  f"{args.client_processes} processes; {args.noise} busy-loop processes beside")
            print(f"{'phase':>10} {'p99 err ms':>10} {'max ms':>7} {'overruns':>8} {'per 10k':>7} "
                  f"{'frames/client min (of N)':>24} {'delivered':>9} {'in window':>9} {'viewer KiB/s':>12} "
                  f"{'errors':>6} {'CPU api/runtime/clients':>24} {'load':>5}")
            phases = [("idle", 0, 0, False)] if "idle" in wanted else []
            if "streams" in wanted:
                phases += [(f"3v+{n}", n, args.viewers, False) for n in counts]
            if "heavy" in wanted:
                phases.append(("heavy", 100, args.viewers, True))
            for name, clients, viewers, heavy in phases:
                r = run_phase(svc, name, clients, viewers, args.rate, args.seconds, heavy,
                              args.client_processes)
                results.append(r)
                # the worst client: frames of the window's loop time that reached it, and those
                # that arrived within the window's wall-clock time
                frames = (f"{r['by_seq_min']} (of {args.rate * args.seconds:.0f})"
                          if r["by_seq_min"] is not None else "-")
                delivered, arrived = (f"{100 * r[k]:.1f}%" if r[k] is not None else "-"
                                      for k in ("delivered_by_seq_min", "delivered_min"))
                cpu = f"{r['cpu_api']:.0f}/{r['cpu_runtime']:.0f}/{r['cpu_clients']:.0f} %"
                print(f"{name:>10} {r['p99_period_error_ms']:>10.3f} {r['max_period_ms']:>7.2f} "
                      f"{r['overruns']:>8} {r['per_10k']:>7.2f} {frames:>24} {delivered:>9} {arrived:>9} "
                      f"{r['view_kib_s']:>12.0f} {r['error_count']:>6} {cpu:>24} {r['load']:>5.2f}",
                      flush=True)
                if r["frames_per_s"]:       # above the phase with the same viewers and no client
                    base = next((b for b in results if b["clients"] == 0
                                 and b["viewers"] == r["viewers"] and not b.get("heavy")), None)
                    print(f"{'':>10} {_per_kfps(r, base)}")
                if r["errors"]:
                    print(f"{'':>10} errors: {r['errors']}")
                if r["streams_left"]:
                    print(f"{'':>10} {r['streams_left']} stream clients still counted 30 s after "
                          "the phase")
                if heavy:
                    d = r["downloads"]
                    print(f"{'':>10} heavy reads: {d['count']} recording.csv downloads "
                          f"({d['bytes'] / 2**20:.0f} MiB, {d['errors']} errors) during the phase")
            if "ack" not in wanted:
                return 0
            ack = asyncio.run(_ack_latency(svc.srv, args.commands))
            results.append({"phase": "ack", **ack})
            print(f"{'ack':>10} {ack['commands']} commands: sent -> 200 p50 "
                  f"{ack['sent_to_200_p50_ms']:.2f} ms, p99 {ack['sent_to_200_p99_ms']:.2f} ms; "
                  f"200 -> visible in a 1 kHz stream p50 {ack['ok_to_visible_p50_ms']:.2f} ms, "
                  f"p99 {ack['ok_to_visible_p99_ms']:.2f} ms")
        finally:
            svc.stop()
    print("\nthe old design (loop thread beside uvicorn and the console), same machine:")
    for phase, p99, overruns in OLD_DESIGN:
        print(f"  {phase:>32}: p99 |period - dt| {p99}, overruns {overruns}")
    if args.json:
        Path(args.json).write_text(json.dumps(results, indent=2))
    return 0


if __name__ == "__main__":
    sys.exit(main())
