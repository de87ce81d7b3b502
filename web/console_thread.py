"""The console thread (`icpg-console`): what the page shows moves with the service.

At `rate_hz` (default 40 Hz) it moves the robot to `controller.latest()`, adds the end effector to
the trace and redraws it every TRACE_EVERY updates; it redraws the charts at `plot_rate_hz`, pings
the tab that holds control (`web.handover.Heartbeat`), and calls `refresh` (the state into every
tab) once `dirty` is set (a controller event) and at least `state_poll_hz` times a second.
"""

from __future__ import annotations

import logging
import threading
import time
from collections.abc import Callable
from typing import TYPE_CHECKING

import viser

from web.handover import Heartbeat
from web.panels import LivePanels
from web.scene import RobotScene

if TYPE_CHECKING:
    from server.controller import Controller

log = logging.getLogger(__name__)

#: The trace is redrawn every TRACE_EVERY robot updates (it is the costliest message to send; at
#: 40 robot updates/s it still grows 20 times a second).
TRACE_EVERY = 2
#: A failing console tick logs its traceback at most this often, s.
ERROR_LOG_INTERVAL_S = 10.0
#: The measured update rate is over this last stretch of time, s.
RATE_WINDOW_S = 2.0


class ConsoleThread:
    """The loop of the module doc, in its own daemon thread between `start()` and `stop()`.

    Attributes:
        measured_rate_hz: robot updates sent to the page per second, over the last 2 s (kept
            after `stop()`).
    """

    def __init__(self, controller: Controller, server: viser.ViserServer, scene: RobotScene,
                 panels: LivePanels, heartbeat: Heartbeat, *, rate_hz: float,
                 plot_rate_hz: float, state_poll_hz: float, refresh: Callable[[], None],
                 dirty: threading.Event) -> None:
        self._controller = controller
        self._server = server
        self._scene = scene
        self._panels = panels
        self._heartbeat = heartbeat
        self._tick = 1.0 / rate_hz
        self._plot_every = 1.0 / plot_rate_hz
        self._state_every = 1.0 / state_poll_hz
        self._refresh = refresh
        self._dirty = dirty
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None
        self.measured_rate_hz = 0.0

    def start(self) -> None:
        """Start the thread; returns at once."""
        self._stop.clear()
        self._thread = threading.Thread(target=self._run, name="icpg-console", daemon=True)
        self._thread.start()

    def stop(self) -> None:
        """Stop the thread (waits up to 5 s for its last tick); idempotent."""
        self._stop.set()
        if self._thread is not None:
            self._thread.join(timeout=5.0)
            self._thread = None

    def _run(self) -> None:
        server, scene, panels = self._server, self._scene, self._panels
        next_plot = next_state = time.monotonic()
        last_seq = None
        deadline = time.monotonic()
        rate_window: list[float] = []
        last_error_log = -ERROR_LOG_INTERVAL_S
        updates = 0
        while not self._stop.is_set():
            deadline += self._tick
            now = time.monotonic()
            try:
                frame = self._controller.latest()
                if frame is not None and frame.seq != last_seq:
                    last_seq = frame.seq
                    updates += 1
                    with server.atomic():
                        scene.set_joints(frame.q)
                        scene.trace.append(frame.t, frame.ee)
                        if updates % TRACE_EVERY == 0:
                            scene.trace.draw(frame.period)
                    panels.append(frame.t, frame.phase, frame.period, frame.q, frame.dq)
                    # robot updates sent per second, over the last 2 s
                    rate_window.append(now)
                    while rate_window and rate_window[0] < now - RATE_WINDOW_S:
                        rate_window.pop(0)
                    if len(rate_window) > 1 and rate_window[-1] > rate_window[0]:
                        self.measured_rate_hz = (len(rate_window) - 1) / (rate_window[-1] - rate_window[0])
                if now >= next_plot:
                    next_plot = now + self._plot_every
                    panels.draw()
                self._heartbeat.beat(now)
                if self._dirty.is_set() or now >= next_state:
                    self._dirty.clear()
                    next_state = now + self._state_every
                    self._refresh()
            except Exception:  # noqa: BLE001 - the page must keep updating after one bad tick
                if now - last_error_log > ERROR_LOG_INTERVAL_S:  # at most one traceback per interval
                    last_error_log = now
                    log.exception("console update failed; continuing")
            delay = deadline - time.monotonic()
            if delay > 0:
                self._stop.wait(delay)
            else:
                deadline = time.monotonic()  # fell behind: do not try to catch up in a burst
