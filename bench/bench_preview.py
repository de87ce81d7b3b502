"""Benchmark of an exercise preview from the console and over REST, in one run.

The designer's usual exercises, for a patient whose range is the robot's less 0.09 rad a joint:
a 10 cm vertical circle, a 7 cm circle tilted by 45 deg, a 20 cm line from side to side and a
20 cm figure-eight in the vertical plane, all at (60, 0, 50) cm. Each is previewed on a real
`icpg serve` (console on, token set, loopback ports, its build worker warmed at start as always)

- over REST: `POST /api/exercises/preview`, request sent -> answer with the path received;
- from the console: a headless tab on the console's websocket that speaks what the browser's page
  speaks (viser's messages: it types the form into the design fields, picks the patient and
  presses Preview), from the click sent -> the dashed preview path and the "Preview of" line
  received; the console's own button callback runs, in the server, as for a person.

The tab stays connected for both (the server streams the robot to it, as to a browser).
Printed: cold (the first preview on a fresh server, the tab connected and the patient picked:
what the first click costs; `--cold` fresh servers a path) and warm (`--runs` previews of every
shape a path, alternating), p50 and max, and the console/REST ratio of the p50s. `--before REF`
also serves the code of git commit REF (a temporary `git worktree`) and prints its figures
and the speed-up beside this tree's, phase by phase in the same run. `--load N` keeps N busy
Python loops running meanwhile (a loaded machine). The times end where the page would start
drawing: a browser's own work (software WebGL on a machine without a GPU) comes on top.

Run: .venv/bin/python bench/bench_preview.py [--runs 5] [--cold 2] [--before REF] [--load N]
"""

from __future__ import annotations

import argparse
import asyncio
import os
import re
import signal
import socket
import statistics
import subprocess
import sys
import tempfile
import threading
import time
from collections.abc import Callable
from pathlib import Path

import httpx

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))
sys.path.insert(0, str(ROOT / "bench"))

from trees import trees as bench_trees  # noqa: E402
from web import words  # noqa: E402

TOKEN = "bench-preview"
MARGIN_RAD = 0.09
#: (name, the design form as typed in cm, s and deg, the REST body in m)
SHAPES: tuple[tuple[str, dict[str, str], dict[str, object]], ...] = (
    ("10 cm vertical circle", {words.SHAPE_LABEL: "circle", words.SIZE_LABEL: "10",
                               words.PLANE_LABEL: "vertical"},
     {"shape": "circle", "radius": 0.10, "plane": "vertical"}),
    ("45 deg tilted circle", {words.SHAPE_LABEL: "circle", words.SIZE_LABEL: "7",
                              words.PLANE_LABEL: "tilted", words.TILT_LABEL: "45"},
     {"shape": "circle", "radius": 0.07, "plane": "tilted", "tilt_deg": 45.0}),
    ("20 cm line", {words.SHAPE_LABEL: "line", words.SIZE_LABEL: "20",
                    words.DIRECTION_LABEL: "side to side"},
     {"shape": "line", "length": 0.20, "direction": [0.0, 1.0, 0.0]}),
    ("20 cm figure-eight", {words.SHAPE_LABEL: "figure-eight", words.SIZE_LABEL: "20",
                            words.PLANE_LABEL: "vertical"},
     {"shape": "figure_eight", "size": 0.20, "plane": "vertical"}),
)
COMMON_FORM = {words.CENTRE_LABEL: "60, 0, 50", words.DESIGN_PERIOD_LABEL: "8"}
COMMON_BODY = {"centre": [0.6, 0.0, 0.5], "period": 8.0}


class HeadlessTab:
    """One console tab without a browser: viser's websocket from the page's side.

    Decodes what the server sends (zstd-compressed msgpack), keeps the GUI inputs by label and
    sends what the page sends when a person types, picks or clicks (a `GuiUpdateMessage`).
    """

    def __init__(self, console_url: str, cookie: str) -> None:
        import msgspec
        import zstandard

        self._msgpack, self._zstd = msgspec.msgpack, zstandard.ZstdDecompressor()
        self.inputs: dict[str, dict] = {}     # label -> {"uuid", "value", "props"}
        self._by_uuid: dict[str, dict] = {}
        self.received: list[tuple[float, list[dict]]] = []   # (arrival, messages)
        self._cond = threading.Condition()
        self._loop = asyncio.new_event_loop()
        self._ws = None
        self._host = console_url.split("//", 1)[1].rstrip("/")
        self._cookie = cookie
        threading.Thread(target=self._loop.run_forever, daemon=True).start()
        self._task = asyncio.run_coroutine_threadsafe(self._run(), self._loop)

    async def _run(self) -> None:
        import viser
        from websockets.asyncio.client import connect

        async with connect(f"ws://{self._host}/", subprotocols=[f"viser-v{viser.__version__}"],
                           origin=f"http://{self._host}", additional_headers={"Cookie": self._cookie},
                           max_size=None, compression=None) as ws:
            self._ws = ws
            # the page's first message: its camera (viser makes the client on it)
            await ws.send(self._msgpack.encode({
                "type": "ViewerCameraMessage", "wxyz": [1.0, 0.0, 0.0, 0.0], "position": [2.0, 0.0, 1.0],
                "fov": 1.0, "near": 0.01, "far": 100.0, "image_height": 850, "image_width": 1150,
                "look_at": [0.0, 0.0, 0.5], "up_direction": [0.0, 0.0, 1.0]}))
            async for raw in ws:
                now = time.perf_counter()
                size = int.from_bytes(raw[:8], "little")
                packed = int.from_bytes(raw[8:16], "little")
                inner = self._zstd.decompress(raw[16:16 + packed], max_output_size=size)
                self._take(now, self._msgpack.decode(inner)["messages"])

    def _take(self, now: float, messages: list[dict]) -> None:
        with self._cond:
            for m in messages:
                kind = m["type"]
                if kind.startswith("Gui") and "uuid" in m and kind not in ("GuiUpdateMessage", "GuiRemoveMessage"):
                    entry = {"uuid": m["uuid"], "value": m.get("value"), "props": dict(m.get("props") or {})}
                    self._by_uuid[m["uuid"]] = entry
                    if entry["props"].get("label"):
                        self.inputs[entry["props"]["label"]] = entry
                elif kind == "GuiUpdateMessage" and m["uuid"] in self._by_uuid:
                    entry = self._by_uuid[m["uuid"]]
                    for key, value in m["updates"].items():
                        if key == "value":
                            entry["value"] = value
                        else:
                            entry["props"][key] = value
            self.received.append((now, messages))
            self._cond.notify_all()

    def send(self, label: str, value: object) -> None:
        """What the page sends when `label`'s input is set to `value` (a button: True); the
        server handles a tab's messages in order, so a click sent after typing sees the text."""
        data = self._msgpack.encode({"type": "GuiUpdateMessage", "uuid": self.inputs[label]["uuid"],
                                     "updates": {"value": value}})
        asyncio.run_coroutine_threadsafe(self._ws.send(data), self._loop).result(10)
        with self._cond:   # the page shows what it sent (the server echoes it to the others only)
            self.inputs[label]["value"] = value

    def wait(self, condition: Callable[[], object], timeout: float, what: str) -> object:
        deadline = time.monotonic() + timeout
        with self._cond:
            while not (found := condition()):
                if self._task.done():
                    raise RuntimeError(f"the tab's websocket closed: {self._task.exception()!r}")
                if not self._cond.wait(max(0.0, deadline - time.monotonic())) and time.monotonic() > deadline:
                    raise TimeoutError(f"headless tab: {what} not seen in {timeout:g} s")
            return found

    def close(self) -> None:
        if self._ws is not None:
            asyncio.run_coroutine_threadsafe(self._ws.close(), self._loop).result(10)
        self._loop.call_soon_threadsafe(self._loop.stop)


class Served:
    """`icpg serve` from `root` with its console, a patient, and a headless tab that picked it."""

    def __init__(self, root: Path) -> None:
        self.folder = Path(tempfile.mkdtemp(prefix="icpg-bench-preview-"))
        with socket.socket() as sock:
            sock.bind(("127.0.0.1", 0))
            self.port = sock.getsockname()[1]
        env = {**os.environ, "PYTHONPATH": str(root) + os.pathsep + os.environ.get("PYTHONPATH", ""),
               "ICPG_TOKEN": TOKEN}
        self.log = self.folder / "serve.log"
        with open(self.log, "wb") as out:
            self.process = subprocess.Popen(
                [sys.executable, "-m", "icpg.cli", "serve", "--port", str(self.port), "--console",
                 "--console-port", "0", "--history", str(self.folder / "history.sqlite3"),
                 "--log-level", "info"], cwd=root, env=env, stdout=out, stderr=subprocess.STDOUT)
        self.api = httpx.Client(base_url=f"http://127.0.0.1:{self.port}", timeout=120.0,
                                headers={"Authorization": f"Bearer {TOKEN}"})
        self.tab: HeadlessTab | None = None
        try:
            self._ready()
        except BaseException:
            self.stop()
            raise

    def _ready(self) -> None:
        deadline = time.monotonic() + 180.0
        console_url = ""
        while True:
            if self.process.poll() is not None or time.monotonic() > deadline:
                raise RuntimeError(f"icpg serve did not start:\n{self.log.read_text()[-3000:]}")
            found = re.search(r"therapist console on (http://\S+/)", self.log.read_text(errors="replace"))
            try:
                if found and self.api.get("/api/patients").status_code == 200:
                    console_url = found.group(1)
                    break
            except httpx.HTTPError:
                pass
            time.sleep(0.2)
        lim = self.api.get("/api/robot").json()["limits"]
        self.patient = self.api.post("/api/patients", json={"code": "bench", "limits": {
            "lower": [v + MARGIN_RAD for v in lim["lower"]], "upper": [v - MARGIN_RAD for v in lim["upper"]],
            "max_velocity": lim["max_velocity"]}}).raise_for_status().json()["id"]
        login = httpx.get(f"{console_url}icpg/login", timeout=30.0,
                          headers={"Authorization": f"Bearer {TOKEN}", "X-Icpg-Name": "bench"})
        self.tab = tab = HeadlessTab(console_url, login.headers["set-cookie"].split(";")[0])
        option = tab.wait(lambda: words.PREVIEW_LABEL in tab.inputs and next(
            (o for o in tab.inputs[words.PATIENT_LABEL]["props"].get("options", ()) if "bench" in o), None),
            60.0, "the patient in the console's list")
        tab.send(words.PATIENT_LABEL, option)
        tab.wait(lambda: tab.inputs[words.PREVIEW_LABEL]["props"].get("disabled") is False, 30.0,
                 "Preview enabled")
        time.sleep(1.0)  # the state refreshes that follow a pick are over

    def rest(self, body: dict[str, object]) -> float:
        """One preview over REST: seconds from the request to the answer with its path."""
        t0 = time.perf_counter()
        answer = self.api.post("/api/exercises/preview", json={"patient": self.patient, **body})
        seconds = time.perf_counter() - t0
        answer.raise_for_status()
        assert len(answer.json()["path"]) > 10
        return seconds

    def console(self, form: dict[str, str]) -> float:
        """One preview from the console's Preview button: seconds from the click sent to the
        dashed path and the "Preview of" line received."""
        tab = self.tab
        assert tab is not None
        for label, value in form.items():
            if tab.inputs[label]["value"] != value:
                tab.send(label, value)
        start = len(tab.received)
        t0 = time.perf_counter()
        tab.send(words.PREVIEW_LABEL, True)

        def seen() -> float | None:
            drawn = said = None
            for at, messages in tab.received[start:]:
                for m in messages:
                    if drawn is None and m["type"] == "LineSegmentsMessage" and m.get("name") == "/therapy/preview":
                        drawn = at
                    if m["type"] == "GuiUpdateMessage":
                        text = str(m["updates"].get("_markdown", ""))   # a markdown's text
                        if "Not done" in text:
                            raise RuntimeError(f"console refused the preview: {text}")
                        if said is None and text.startswith("Preview of"):
                            said = at
            return None if drawn is None or said is None else max(drawn, said)

        done = tab.wait(seen, 120.0, "the preview drawn")
        return float(done) - t0

    def stop(self) -> None:
        if self.tab is not None:
            try:
                self.tab.close()
            except Exception:  # noqa: BLE001 - the server goes anyway
                pass
        if self.process.poll() is None:
            self.process.send_signal(signal.SIGTERM)
        try:
            self.process.wait(30)
        except subprocess.TimeoutExpired:
            self.process.kill()


def body_of(shape: dict[str, object], name: str) -> dict[str, object]:
    return {"name": name, **COMMON_BODY, **shape}


def form_of(form: dict[str, str], name: str) -> dict[str, str]:
    return {**COMMON_FORM, **form, words.NAME_LABEL: name}


def cold(root: Path) -> tuple[float, float]:
    """(REST, console) seconds of the first preview (the 10 cm circle), each on a fresh server."""
    name, form, body = SHAPES[0]
    out = []
    for path in ("rest", "console"):
        served = Served(root)
        try:
            out.append(served.rest(body_of(body, "cold")) if path == "rest"
                       else served.console(form_of(form, "cold")))
        finally:
            served.stop()
    return out[0], out[1]


def warm(root: Path, runs: int) -> dict[str, tuple[list[float], list[float]]]:
    """shape -> (REST seconds, console seconds), `runs` each, alternating, after one of each."""
    served = Served(root)
    try:
        out: dict[str, tuple[list[float], list[float]]] = {}
        for k, (name, form, body) in enumerate(SHAPES):
            rest, console = [], []
            served.rest(body_of(body, f"warm_{k}"))
            served.console(form_of(form, f"warm_{k}"))
            for _ in range(runs):
                rest.append(served.rest(body_of(body, f"warm_{k}")))
                console.append(served.console(form_of(form, f"warm_{k}")))
            out[name] = (rest, console)
        return out
    finally:
        served.stop()


def figures(times: list[float]) -> str:
    return f"p50 {statistics.median(times):5.2f} s  max {max(times):5.2f} s"


def report(label: str, cold_runs: list[tuple[float, float]], warm_runs: dict) -> dict[str, float]:
    """Print one tree's figures; returns the p50s by row (for the before/after)."""
    print(f"\n{label}")
    p50: dict[str, float] = {}
    rows = [("cold: first preview (10 cm vertical circle)", [c[0] for c in cold_runs], [c[1] for c in cold_runs])]
    rows += [(f"warm: {name}", rest, console) for name, (rest, console) in warm_runs.items()]
    every_rest = [t for _, (rest, _) in warm_runs.items() for t in rest]
    every_console = [t for _, (_, console) in warm_runs.items() for t in console]
    rows.append(("warm: all four shapes", every_rest, every_console))
    for what, rest, console in rows:
        ratio = statistics.median(console) / statistics.median(rest)
        print(f"  {what:44} REST {figures(rest)} | console {figures(console)} | console/REST {ratio:4.2f}")
        p50[f"{what} REST"] = statistics.median(rest)
        p50[f"{what} console"] = statistics.median(console)
    return p50


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--runs", type=int, default=5, help="warm previews of each shape a path")
    parser.add_argument("--cold", type=int, default=2, help="fresh servers for the cold preview, a path")
    parser.add_argument("--before", default=None, help="git commit whose code is measured too")
    parser.add_argument("--load", type=int, default=0,
                        help="busy processes (a Python loop each) running throughout: a loaded machine")
    args = parser.parse_args(argv)
    burners = [subprocess.Popen([sys.executable, "-c", "while True: pass"]) for _ in range(args.load)]
    try:
        with bench_trees(args.before) as trees:
            colds: dict[str, list[tuple[float, float]]] = {label: [] for label, _ in trees}
            for _ in range(args.cold):       # the trees in turn: the same load for both
                for label, root in trees:
                    colds[label].append(cold(root))
            warms = {label: warm(root, args.runs) for label, root in trees}
        load = os.getloadavg()
    finally:
        for burner in burners:
            burner.kill()
    print(f"exercise preview, {args.cold} cold server(s) and {args.runs} warm runs a shape a path, "
          f"{args.load} busy processes beside; {os.cpu_count()} CPUs, load average at the end "
          f"{', '.join(f'{v:.2f}' for v in load)}")
    p50s = {label: report(label, colds[label], warms[label]) for label, _ in trees}
    if args.before:
        old, new = p50s[trees[0][0]], p50s[trees[1][0]]
        print("\nspeed-up, p50 before / p50 now:")
        for key in new:
            print(f"  {key:58} {old[key]:5.2f} s -> {new[key]:5.2f} s  ({old[key] / new[key]:4.1f}x)")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
