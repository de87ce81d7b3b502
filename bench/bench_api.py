"""Benchmark of the REST command path and the state read, on a real `icpg serve`, in one run.

For each tree measured (this one, and with `--before REF` the code of git commit REF served from a
temporary `git worktree` in the same run, the two taking turns), against `icpg serve` with a token
and a fresh SQLite history (WAL, synchronous=FULL: every acknowledged command is on disk),
loopback, simulated arm, console off:

1. `commands`: --commands period changes of the playing circle, one after the other over one
   keep-alive connection (sent -> 200 answered: the row durable, the change applied and visible);
2. `state`: --reads `GET /api/state` over one keep-alive connection;
3. `idle` and `burst`: the loop's missed deadlines (overruns per tick, from the service's own
   counters) over --burst-s seconds with nothing sent, then over --burst-s seconds of
   --rate commands/s (period changes from --clients connections, each paced on its own absolute
   schedule), with the answers' p50/p99 and how many were refused with 429.

Targets (the speed issue, a quiet 2-core machine): command p50 <= 2 ms and p99 <= 5 ms; state read
p50 <= 1 ms; 200 commands/s for 30 s with <= 0.01 % missed deadlines.

Run: .venv/bin/python bench/bench_api.py [--before REF] [--commands 300] [--burst-s 30]
"""

from __future__ import annotations

import argparse
import http.client
import json
import os
import statistics
import subprocess
import sys
import tempfile
import threading
import time
from dataclasses import dataclass
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))
from trees import trees  # noqa: E402
TOKEN = "bench-api-token-0123456789abcdef"
HEADERS = {"Authorization": f"Bearer {TOKEN}", "Content-Type": "application/json"}


def free_port() -> int:
    import socket
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


class Served:
    """`icpg serve` of the tree at `root` (its own code on PYTHONPATH), until `stop`."""

    def __init__(self, root: Path) -> None:
        self.port = free_port()
        self.folder = Path(tempfile.mkdtemp(prefix="icpg-bench-api-"))
        env = {**os.environ, "PYTHONPATH": str(root)}
        env.pop("ICPG_START_MOVING", None)
        self.log = (self.folder / "serve.log").open("w")
        self.process = subprocess.Popen(
            [sys.executable, "-m", "icpg.cli", "serve", "--port", str(self.port), "--no-console",
             "--token", TOKEN, "--history", str(self.folder / "history.sqlite3")],
            cwd=root, env=env, stdout=self.log, stderr=subprocess.STDOUT)
        deadline = time.monotonic() + 120
        while True:
            try:
                if self.get("/api/health")[0] == 200:
                    break
            except OSError:
                pass
            if self.process.poll() is not None or time.monotonic() > deadline:
                raise RuntimeError(f"icpg serve did not start: {(self.folder / 'serve.log').read_text()[-2000:]}")
            time.sleep(0.2)

    def connection(self) -> http.client.HTTPConnection:
        return http.client.HTTPConnection("127.0.0.1", self.port, timeout=30)

    def get(self, path: str) -> tuple[int, dict]:
        conn = self.connection()
        try:
            return request(conn, "GET", path)
        finally:
            conn.close()

    def stop(self) -> None:
        self.process.terminate()
        try:
            self.process.wait(20)
        except subprocess.TimeoutExpired:
            self.process.kill()
        self.log.close()


def request(conn: http.client.HTTPConnection, method: str, path: str,
            body: dict | None = None) -> tuple[int, dict]:
    conn.request(method, path, body=None if body is None else json.dumps(body), headers=HEADERS)
    response = conn.getresponse()
    data = response.read()
    return response.status, json.loads(data) if data else {}


def quantile(values: list[float], q: float) -> float:
    ordered = sorted(values)
    return ordered[min(len(ordered) - 1, int(q * len(ordered)))]


@dataclass
class Figures:
    command_ms: list[float]
    state_ms: list[float]
    idle_share: float
    burst_share: float
    burst_ms: list[float]
    burst_sent: int
    burst_refused: int
    burst_s: float


def loop_counters(served: Served) -> tuple[int, int]:
    loop = served.get("/api/state")[1]["loop"]
    return int(loop["overruns"]), int(loop["ticks"])


def measure(root: Path, commands: int, reads: int, burst_s: float, rate: float,
            clients: int) -> Figures:
    served = Served(root)
    try:
        conn = served.connection()
        motions = {m["name"]: m for m in request(conn, "GET", "/api/motions")[1]}
        t_min = motions["horizontal_circle"]["t_min"]
        status, answer = request(conn, "POST", "/api/command",
                                 {"motion": "horizontal_circle", "period": 2 * t_min})
        assert status == 200, answer
        periods = [round(1.5 * t_min + 0.01 * (k % 50), 3) for k in range(commands + 20)]
        for period in periods[:20]:                        # the first ones warm the path
            request(conn, "POST", "/api/command", {"period": period})
        command_ms = []
        for period in periods[20:]:
            start = time.perf_counter()
            status, answer = request(conn, "POST", "/api/command", {"period": period})
            command_ms.append((time.perf_counter() - start) * 1e3)
            assert status == 200, answer
        state_ms = []
        for _ in range(reads):
            start = time.perf_counter()
            status, _ = request(conn, "GET", "/api/state")
            state_ms.append((time.perf_counter() - start) * 1e3)
            assert status == 200
        conn.close()

        o0, t0 = loop_counters(served)
        time.sleep(burst_s)
        o1, t1 = loop_counters(served)
        idle_share = (o1 - o0) / max(1, t1 - t0)

        burst_ms: list[float] = []
        refused = [0]
        sent = [0]
        lock = threading.Lock()
        start_at = time.monotonic() + 0.2
        end_at = start_at + burst_s

        def client(index: int) -> None:
            own = served.connection()
            interval = clients / rate
            due = start_at + index * interval / clients
            k = index
            while due < end_at:
                now = time.monotonic()
                if due > now:
                    time.sleep(due - now)
                begin = time.perf_counter()
                status, answer = request(own, "POST", "/api/command",
                                         {"period": round(1.5 * t_min + 0.01 * (k % 50), 3)})
                took = (time.perf_counter() - begin) * 1e3
                with lock:
                    sent[0] += 1
                    if status == 429:
                        refused[0] += 1
                    else:
                        assert status == 200, answer
                        burst_ms.append(took)
                k += clients
                due += interval
            own.close()

        o0, t0 = loop_counters(served)
        threads = [threading.Thread(target=client, args=(i,)) for i in range(clients)]
        for thread in threads:
            thread.start()
        for thread in threads:
            thread.join()
        o1, t1 = loop_counters(served)
        burst_share = (o1 - o0) / max(1, t1 - t0)
        return Figures(command_ms, state_ms, idle_share, burst_share, burst_ms, sent[0],
                       refused[0], burst_s)
    finally:
        served.stop()


def report(label: str, f: Figures) -> None:
    print(f"\n{label}")
    print(f"  command (sent -> 200), {len(f.command_ms)} in a row: p50 {quantile(f.command_ms, 0.5):6.2f} ms"
          f"  p99 {quantile(f.command_ms, 0.99):6.2f} ms  max {max(f.command_ms):6.2f} ms"
          f"   (targets p50 <= 2 ms, p99 <= 5 ms: "
          f"{'met' if quantile(f.command_ms, 0.5) <= 2 and quantile(f.command_ms, 0.99) <= 5 else 'not met'})")
    print(f"  GET /api/state, {len(f.state_ms)} in a row:      p50 {quantile(f.state_ms, 0.5):6.2f} ms"
          f"  p99 {quantile(f.state_ms, 0.99):6.2f} ms"
          f"   (target p50 <= 1 ms: {'met' if quantile(f.state_ms, 0.5) <= 1 else 'not met'})")
    rate = f.burst_sent / f.burst_s
    print(f"  loop, {f.burst_s:g} s idle: missed deadlines {100 * f.idle_share:.4f} %")
    print(f"  loop, {f.burst_s:g} s of {rate:.0f} commands/s: missed deadlines {100 * f.burst_share:.4f} %"
          f" (target <= 0.01 %: {'met' if f.burst_share <= 1e-4 else 'not met'}); answers p50 "
          f"{quantile(f.burst_ms, 0.5):.2f} ms, p99 {quantile(f.burst_ms, 0.99):.2f} ms; "
          f"{f.burst_refused} refused with 429")


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--before", default=None, help="git commit whose code is measured too")
    parser.add_argument("--commands", type=int, default=300)
    parser.add_argument("--reads", type=int, default=500)
    parser.add_argument("--burst-s", type=float, default=30.0)
    parser.add_argument("--rate", type=float, default=200.0, help="commands/s in the burst")
    parser.add_argument("--clients", type=int, default=4, help="connections sending the burst")
    args = parser.parse_args(argv)
    with trees(args.before) as measured:
        results = {label: measure(root, args.commands, args.reads, args.burst_s, args.rate,
                                  args.clients) for label, root in measured}
    load = os.getloadavg()
    print(f"REST commands and reads on `icpg serve` (token, SQLite history with synchronous=FULL, "
          f"loopback); {os.cpu_count()} CPUs, load average at the end "
          f"{', '.join(f'{v:.2f}' for v in load)}")
    for label, figures in results.items():
        report(label, figures)
    if args.before:
        old, new = results[measured[0][0]], results[measured[1][0]]
        print(f"\ncommand p50 {quantile(old.command_ms, 0.5):.2f} -> {quantile(new.command_ms, 0.5):.2f} ms; "
              f"state p50 {quantile(old.state_ms, 0.5):.2f} -> {quantile(new.state_ms, 0.5):.2f} ms; "
              f"missed deadlines in the burst {100 * old.burst_share:.4f} -> {100 * new.burst_share:.4f} %")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
