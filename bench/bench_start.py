"""Benchmark of a first start: `icpg serve` to healthy, with numba's cache empty and warm.

Each start is a real `icpg serve --no-console` on a loopback port with a new history file,
timed from the command to the first `GET /api/health` that answers `ok` (polled every 50 ms):

- cold: NUMBA_CACHE_DIR a new empty folder (a fresh install; target <= 10 s);
- warm: the same folder once the kernel is compiled into it (target <= 3 s).

After the cold start the service is watched for `--observe` s (default 10) more: the missed-deadline
share that /api/health reports over that time (the service's own measure of its loop, judged as
health judges it once its window holds a second of periods) against the health limit
(ICPG_MAX_OVERRUN_SHARE), and when the log says the loop swapped to the compiled kernel.

`--before REF` also starts the code of git commit REF (a temporary `git worktree`) in the same run,
cold then warm, and prints its figures beside this tree's. The host's load (`uptime`) is printed
with the figures: on a shared 2-core machine the neighbours move them.

Run: .venv/bin/python bench/bench_start.py [--before REF] [--repeat N] [--observe S]
"""

from __future__ import annotations

import argparse
import os
import re
import shutil
import socket
import subprocess
import sys
import tempfile
import threading
import time
from dataclasses import dataclass, field
from pathlib import Path

import httpx

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "bench"))

from trees import trees  # noqa: E402
COLD_TARGET_S, WARM_TARGET_S = 10.0, 3.0
SWAP_LINE = re.compile(r"kernel: compiled in the background in ([\d.]+) s")


def free_port() -> int:
    with socket.socket() as sock:
        sock.bind(("127.0.0.1", 0))
        return sock.getsockname()[1]


def load() -> str:
    return " ".join(f"{x:.2f}" for x in os.getloadavg())


@dataclass
class Start:
    """One start: seconds to the first answer and to the first `ok`, and what was seen after."""

    first_s: float = float("nan")
    first_status: str = "?"
    first_reasons: list = field(default_factory=list)
    ok_s: float = float("nan")
    max_share: float = 0.0          # the largest missed-deadline share in the first observe_s
    max_share_after: float = 0.0    # the largest one after that, until the swap and 3 s more
    limit: float = 0.01
    swap_s: float | None = None     # the background compile's time, from the log
    load: str = ""


def serve(tree: Path, cache: Path, observe_s: float, until_swap: bool = False) -> Start:
    """Start `icpg serve` from `tree` with NUMBA_CACHE_DIR=cache; time it to `ok`, then watch
    health for observe_s s (and, until_swap, until 3 s after the log says the loop swapped to the
    compiled kernel, at most 120 s); stop it."""
    port, history = free_port(), Path(tempfile.mkdtemp(prefix="icpg-bench-start-")) / "h.db"
    env = {**os.environ, "NUMBA_CACHE_DIR": str(cache), "PYTHONPATH": str(tree)}
    result, lines = Start(load=load()), []
    t0 = time.monotonic()
    process = subprocess.Popen([sys.executable, "-m", "icpg.cli", "serve", "--no-console",
                                "--port", str(port), "--history", str(history)], cwd=tree,
                               env=env, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
    threading.Thread(target=lambda: lines.extend(process.stdout), daemon=True).start()
    client, swapped_at = httpx.Client(timeout=2.0), 0.0
    try:
        while time.monotonic() - t0 < 180 and process.poll() is None:
            try:
                health = client.get(f"http://127.0.0.1:{port}/api/health").json()
            except (httpx.HTTPError, ValueError):
                time.sleep(0.05)
                continue
            now = time.monotonic() - t0
            if result.first_status == "?":
                result.first_s, result.first_status = now, health["status"]
                result.first_reasons = health["reasons"]
            if health["status"] == "ok" and result.ok_s != result.ok_s:
                result.ok_s = now
            share = health["loop_overrun_share"]
            if now >= result.first_s + 1.0:        # as health judges it: a second of periods
                if now <= result.first_s + observe_s:
                    result.max_share = max(result.max_share, share)
                else:
                    result.max_share_after = max(result.max_share_after, share)
            if result.swap_s is None:
                for line in lines[-50:]:
                    if match := SWAP_LINE.search(line):
                        result.swap_s, swapped_at = float(match.group(1)), now
            if result.ok_s == result.ok_s and now > result.first_s + observe_s and (
                    not until_swap or now > 120 or (result.swap_s is not None
                                                     and now > swapped_at + 3.0)):
                break
            time.sleep(0.05)
    finally:
        client.close()
        process.terminate()
        try:
            process.wait(30)
        except subprocess.TimeoutExpired:
            process.kill()
            process.wait()
        shutil.rmtree(history.parent, ignore_errors=True)
    return result


def warm_up(tree: Path, cache: Path) -> None:
    """Finish the compile into `cache` (a cold start stopped early stops its background compile);
    a tree without `icpg warm-up` compiled it before its loop started."""
    if (tree / "cpg" / "backend.py").exists():
        subprocess.run([sys.executable, "-m", "cpg.backend"], cwd=tree, check=True,
                       env={**os.environ, "NUMBA_CACHE_DIR": str(cache), "PYTHONPATH": str(tree)})


def describe(label: str, kind: str, start: Start, target: float) -> str:
    met = "met" if start.ok_s <= target else "NOT met"
    text = (f"{label:>22} {kind:<4} ok after {start.ok_s:5.1f} s (target {target:g} s: {met}); "
            f"first answer {start.first_s:5.1f} s {start.first_status}")
    if start.first_reasons:
        text += f" ({'; '.join(start.first_reasons)[:90]})"
    if kind == "cold":
        text += (f"; missed deadlines: largest share {start.max_share:.2%} in the first 10 s "
                 f"(health limit 1.00%), {start.max_share_after:.2%} after")
        text += (f"; kernel swapped after a {start.swap_s:.1f} s background compile"
                 if start.swap_s is not None else "; no swap seen")
    return text + f"  [load {start.load}]"


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--before", default=None, help="git commit whose code is measured too")
    parser.add_argument("--repeat", type=int, default=1, help="starts of each kind per tree")
    parser.add_argument("--observe", type=float, default=10.0,
                        help="seconds a cold start is watched after its first `ok`")
    args = parser.parse_args()
    with trees(args.before) as measured:
        for label, tree in measured:
            for _ in range(args.repeat):
                cache = Path(tempfile.mkdtemp(prefix="icpg-bench-numba-"))
                try:
                    cold = serve(tree, cache, args.observe,
                                 until_swap=(tree / "cpg" / "backend.py").exists())
                    print(describe(label, "cold", cold, COLD_TARGET_S), flush=True)
                    warm_up(tree, cache)
                    warm = serve(tree, cache, 1.0)
                    print(describe(label, "warm", warm, WARM_TARGET_S), flush=True)
                finally:
                    shutil.rmtree(cache, ignore_errors=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
