"""The controller: owns the CPG loop and is the only path by which anything changes it.

REST routes, the websocket stream and the therapist console all call these methods, so every
client gets the same validation. Threads:

- the loop thread (`server.loop.FixedRateLoop`) steps the oscillator and the simulated robot and
  publishes a `Frame` every tick; it is the only thread that touches the oscillator. Commands are
  validated in the caller's thread, then handed to the loop thread, which applies them at the
  start of its next tick and answers through a future (at most one loop period of latency);
- the history writer thread (`server.history.History`) writes the session record;
- the event thread calls listeners (`add_listener`) with every accepted command and refusal,
  so a slow listener never delays the loop or a request.

The loop never raises and never publishes a non-finite value: when the oscillator reports a
non-OK status, or a step raises, the last valid (bounded) output is held, health turns
`degraded` with the reason, and the error is logged.
"""

from __future__ import annotations

import logging
import math
import queue
import threading
import time
from collections.abc import Callable
from concurrent.futures import Future
from concurrent.futures import TimeoutError as FutureTimeout
from dataclasses import dataclass, replace
from typing import Any

import numpy as np

from server.config import Settings
from server.frame import Frame
from server.history import Event, History
from server.loop import FixedRateLoop
from server.recording import Recording

log = logging.getLogger(__name__)

#: Frame.motion while `hold` is active.
HOLD_MOTION = "hold"
#: Largest number of entries in one program, and the latest entry time (s).
MAX_PROGRAM_ENTRIES = 1000
MAX_PROGRAM_SECONDS = 24 * 3600.0


class CommandError(Exception):
    """A refused request. `status_code` is the HTTP status the REST layer answers with
    (401 unauthorised, 409 conflict with the current state, 422 invalid value, 503 loop not
    answering); `message` is one line naming the key and what is allowed; `detail` carries
    machine-readable facts (e.g. {"valid": [...]} or {"t_min": 4.1})."""

    def __init__(self, status_code: int, message: str, detail: dict[str, Any] | None = None):
        super().__init__(message)
        self.status_code = int(status_code)
        self.message = message
        self.detail = dict(detail or {})


@dataclass(frozen=True)
class Setpoint:
    """What the CPG is told to do: motion name, period (s, None for a posture), gamma, hold."""

    motion: str
    period: float | None
    gamma: float
    held: bool = False

    def as_dict(self) -> dict[str, Any]:
        return {"motion": self.motion, "period": self.period, "gamma": self.gamma,
                "held": self.held}


@dataclass(frozen=True)
class MotionInfo:
    """A library entry as the server sees it; `t_min` is computed here from the robot's limits."""

    name: str
    kind: str                 # "periodic" | "posture"
    nominal_period: float | None
    t_min: float              # s; 0 for a posture
    description: str
    motion: Any               # cpg.FourierMotion | cpg.ConstantMotion

    def as_dict(self) -> dict[str, Any]:
        return {"name": self.name, "kind": self.kind, "nominal_period": self.nominal_period,
                "t_min": self.t_min, "description": self.description}


@dataclass
class _Program:
    client: str
    entries: list[dict[str, Any]]        # validated: t, motion, period (resolved)
    start_t: float                       # CPG time at start, s
    next_index: int = 0
    state: str = "running"               # running | finished | cancelled
    ended_t: float | None = None


def _finite(name: str, value: Any, *, low: float | None = None, high: float | None = None,
            strict_low: bool = False) -> float:
    if isinstance(value, bool) or not isinstance(value, (int, float, np.integer, np.floating)):
        raise CommandError(422, f"{name} must be a number, got {value!r}", {"key": name})
    number = float(value)
    if not math.isfinite(number):
        raise CommandError(422, f"{name} must be a finite number, got {value!r}", {"key": name})
    if low is not None and (number <= low if strict_low else number < low):
        op = ">" if strict_low else ">="
        raise CommandError(422, f"{name} must be {op} {low:g}, got {number:g}", {"key": name})
    if high is not None and number > high:
        raise CommandError(422, f"{name} must be <= {high:g}, got {number:g}", {"key": name})
    return number


class Controller:
    """One per service. Build with `Controller(settings)`; `start()` runs the loop.

    Args:
        settings: service settings (robot, library, loop rate, limits on client values, ...).
        robot, library: already loaded `motions` objects (default: loaded by name from settings).
        history: the session record (default: `History(settings.history_path)`).
    """

    def __init__(self, settings: Settings, *, robot: Any = None, library: Any = None,
                 history: History | None = None) -> None:
        import cpg
        from motions.library import load_library
        from motions.robots import load_robot

        self._cpg = cpg
        self.settings = settings
        self.robot = robot if robot is not None else load_robot(settings.robot)
        self.library = library if library is not None else load_library(settings.library or settings.robot)
        self.limits = self.robot.limits
        self.dt = settings.dt
        self.history = history if history is not None else History(settings.history_path)

        self.motions: dict[str, MotionInfo] = {}
        for name in self.library.names:
            entry = self.library.get(name)
            motion = entry.motion
            periodic = entry.kind == "periodic"
            # never trust the stored T_min: recompute it from the motion and our limits
            t_min = float(motion.t_min(self.limits)) if periodic else 0.0
            self.motions[name] = MotionInfo(
                name=name, kind=entry.kind, nominal_period=float(entry.nominal_period) if periodic else None,
                t_min=t_min, description=entry.description, motion=motion)
        if not self.motions:
            raise ValueError(f"motion library {settings.library or settings.robot!r} is empty")

        start_name = settings.motion or next(
            (m.name for m in self.motions.values() if m.kind == "periodic"), next(iter(self.motions)))
        info = self._lookup(start_name)
        start_period = self._resolve_period(info, settings.period)
        gamma = float(settings.gamma if settings.gamma is not None else self.robot.gains.gamma)
        self._check_gamma(gamma)
        gains = self.robot.gains.replace(gamma=gamma)

        q0 = np.asarray(self.robot.rest_posture, dtype=np.float64)
        self._osc = cpg.BoundedOscillator(self.limits, gains, info.motion, period=start_period,
                                          dt=self.dt, position=q0, velocity=np.zeros_like(q0))
        # compile (or load from numba's cache) every kernel the loop may call, here rather than
        # inside the first late tick: a throwaway copy takes the steps
        import copy
        warm = copy.deepcopy(self._osc)
        warm.step()
        warm.advance(2)
        self._setpoint = Setpoint(motion=info.name, period=start_period, gamma=gamma)
        self._resume_to: Setpoint | None = None
        self._program: _Program | None = None

        self._sim = None
        if settings.simulate:
            from motions.sim import SimulatedRobot
            self._sim = SimulatedRobot(self.robot, dt=self.dt, q0=q0)

        # published outputs (written by the loop thread only; read by anyone)
        self._seq = 0
        self._lyapunov = float(self._osc.lyapunov)
        self._mq = q0.copy()
        self._mdq = np.zeros_like(q0)
        self._latest = self._make_frame(self._osc.y, self._osc.dy, self._osc.ddy)
        self.recording = Recording(self.robot.joint_names, seconds=settings.record_seconds,
                                   rate=settings.record_rate)

        # faults
        self._faults = 0
        self._last_fault: dict[str, Any] | None = None
        self._last_fault_mono = -math.inf
        self._fault_log_mono = -math.inf

        # command path
        self._command_lock = threading.RLock()     # serialises validate-then-apply
        self._inbox: queue.SimpleQueue[tuple[Callable[[], Any], Future]] = queue.SimpleQueue()
        self._direct_lock = threading.Lock()       # used only while the loop is not running
        window = max(2, int(settings.timing_window_s * settings.loop_rate))
        self.loop = FixedRateLoop(self._tick, settings.loop_rate, window=window,
                                  on_error=self._on_loop_error, priority=settings.loop_priority)

        # listeners
        self._listeners: list[Callable[[dict[str, Any]], None]] = []
        self._events: queue.SimpleQueue[dict[str, Any] | None] = queue.SimpleQueue()
        self._event_thread: threading.Thread | None = None
        self._started = False
        self._stopped = False

    # ================================================================ lifecycle
    def start(self) -> None:
        """Start the history writer, the event thread and the loop thread."""
        if self._started:
            return
        self._started = True
        self.history.start()
        self._event_thread = threading.Thread(target=self._dispatch_events, name="icpg-events",
                                              daemon=True)
        self._event_thread.start()
        self.loop.start()
        self._emit(Event(kind="start", accepted=True, client="server",
                         message=f"service started: robot {self.robot.name}, "
                                 f"{self.settings.loop_rate:g} Hz",
                         new=self._setpoint.as_dict()))

    def stop(self) -> None:
        """Stop the loop, flush the history and stop the event thread. Idempotent."""
        if self._stopped:
            return
        self._stopped = True
        self.loop.stop()
        if self._started:
            self._emit(Event(kind="stop", accepted=True, client="server",
                             message="service stopped", previous=self._setpoint.as_dict()))
            self._events.put(None)
            if self._event_thread is not None:
                self._event_thread.join(2.0)
        self.history.close()

    # ================================================================ listeners
    def add_listener(self, listener: Callable[[dict[str, Any]], None]) -> None:
        """Call `listener(event)` (from the event thread) for every accepted command and refusal.
        `event` is a dict with kind, accepted, status_code, client, message, request, changed,
        previous, new, ts."""
        self._listeners.append(listener)

    def remove_listener(self, listener: Callable[[dict[str, Any]], None]) -> None:
        try:
            self._listeners.remove(listener)
        except ValueError:
            pass

    def _emit(self, event: Event) -> None:
        self.history.record(event)
        self._events.put(event.as_dict())

    def _dispatch_events(self) -> None:
        while True:
            event = self._events.get()
            if event is None:
                return
            for listener in list(self._listeners):
                try:
                    listener(event)
                except Exception:  # noqa: BLE001 - a listener must not break the others
                    log.exception("event listener %r raised", listener)

    def refuse(self, kind: str, *, client: str, status_code: int, message: str,
               request: dict[str, Any] | None = None) -> None:
        """Record a refusal that happened outside the controller (bad auth, malformed body)."""
        self._emit(Event(kind=kind, accepted=False, client=client, status_code=status_code,
                         message=message, request=dict(request or {}),
                         previous=self._setpoint.as_dict()))

    # ================================================================ reading
    def latest(self) -> Frame:
        """The newest loop sample (never blocks)."""
        return self._latest

    def motion_list(self) -> list[dict[str, Any]]:
        return [m.as_dict() for m in self.motions.values()]

    def robot_info(self) -> dict[str, Any]:
        lim, gains = self.limits, self._osc.gains
        B, K, D = gains.broadcast(lim.n)
        return {
            "name": self.robot.name, "joints": list(self.robot.joint_names), "n": lim.n,
            "ee_frame": self.robot.ee_frame,
            "limits": {"lower": lim.lower.tolist(), "upper": lim.upper.tolist(),
                       "max_velocity": lim.max_velocity.tolist()},
            "gains": {"B": B.tolist(), "K": K.tolist(), "D": D.tolist(),
                      "gamma": self._setpoint.gamma, "p": gains.p},
            "rest_posture": np.asarray(self.robot.rest_posture).tolist(),
            "dt": self.dt, "loop_rate": self.settings.loop_rate,
            "max_gamma": self.settings.max_gamma, "max_period": self.settings.max_period,
        }

    def state(self) -> dict[str, Any]:
        """Everything GET /api/state returns (see server.routes.schemas.State)."""
        frame = self._latest
        lyapunov = self._lyapunov
        setpoint = self._setpoint
        resume = self._resume_to
        timing = self.loop.timing().as_dict()
        return {
            "time": frame.t, "seq": frame.seq, "phase": frame.phase, "motion": frame.motion,
            "period": frame.period, "gamma": setpoint.gamma,
            "mode": "AS" if setpoint.gamma == 0 else "AOS", "held": setpoint.held,
            "resume_motion": resume.motion if resume else None,
            "resume_period": resume.period if resume else None,
            "q": frame.q.tolist(), "dq": frame.dq.tolist(), "ddq": frame.ddq.tolist(),
            "ee": frame.ee.tolist(), "mq": frame.mq.tolist(), "mdq": frame.mdq.tolist(),
            "lyapunov": lyapunov, "converged": bool(lyapunov < self.settings.converged_threshold),
            "converged_threshold": self.settings.converged_threshold,
            "psi_mode": self._psi_mode, "program": self._program_summary(),
            "loop": timing,
        }

    def health(self) -> dict[str, Any]:
        """{"status": "ok" | "degraded", "reasons": [...], ...}."""
        reasons = []
        if self._started and not self._stopped and not self.loop.alive:
            reasons.append("loop thread is not running")
        if self._stopped:
            reasons.append("service stopped")
        since = time.monotonic() - self._last_fault_mono
        if self._last_fault is not None and since < self.settings.fault_hold_s:
            reasons.append(f"loop fault {since:.1f} s ago: {self._last_fault['message']}")
        if self.history.write_errors:
            reasons.append(f"history: {self.history.write_errors} event(s) could not be written")
        return {"status": "degraded" if reasons else "ok", "reasons": reasons,
                "loop_alive": self.loop.alive, "faults": self._faults,
                "last_fault": self._last_fault, "time": self._latest.t}

    def history_page(self, **kwargs: Any) -> dict[str, Any]:
        return self.history.page(**kwargs)

    # ================================================================ commands
    def command(self, motion: str | None = None, period: float | None = None, *,
                client: str) -> dict[str, Any]:
        """Switch motion and/or period. A motion without a period plays at its nominal period;
        a period alone applies to the current motion (or, while holding, to the motion held
        from, which resumes). Ends a hold and cancels a running program."""
        request = {"motion": motion, "period": period}
        with self._command_lock:
            try:
                if motion is None and period is None:
                    raise CommandError(422, "a command needs `motion`, `period` or both", {})
                if period is not None:
                    period = _finite("period", period, low=0.0, strict_low=True,
                                     high=self.settings.max_period)
                current = self._resume_to if self._setpoint.held else self._setpoint
                info = self._lookup(motion if motion is not None else current.motion)
                if motion is None and info.kind != "periodic":
                    raise CommandError(
                        422, f"current motion {info.name!r} is a posture; a period needs a "
                             f"periodic motion", {"key": "period", "motion": info.name})
                target_period = self._resolve_period(info, period)
            except CommandError as exc:
                self._refused("command", client, request, exc)
                raise
            self._cancel_program_locked(client, reason="manual command")
            return self._change(kind="command", client=client, request=request,
                                motion=info, period=target_period)

    def set_mode(self, gamma: float, *, client: str) -> dict[str, Any]:
        """Set the phase gain online: 0 = AS (trajectory tracking), > 0 = AOS (limit cycle)."""
        request = {"gamma": gamma}
        with self._command_lock:
            try:
                value = self._check_gamma(gamma)
            except CommandError as exc:
                self._refused("mode", client, request, exc)
                raise

            def apply() -> dict[str, Any]:
                previous = self._setpoint
                self._osc.set_gamma(value)
                self._setpoint = replace(previous, gamma=value)
                if self._resume_to is not None:
                    self._resume_to = replace(self._resume_to, gamma=value)
                return self._accepted("mode", client, request, previous, self._setpoint,
                                      f"gamma {previous.gamma:g} -> {value:g}")

            return self._submit(apply, "mode", client, request)

    def hold(self, *, client: str) -> dict[str, Any]:
        """Hold the current posture: track a constant at the current output (smooth stop).
        Already holding: accepted, nothing changes. Cancels a running program."""
        request: dict[str, Any] = {}
        with self._command_lock:
            self._cancel_program_locked(client, reason="hold")
            # the posture to hold: the newest output (at most one loop period old), validated
            # and prepared here so the switch inside the loop is cheap
            posture = self._cpg.ConstantMotion(self._latest.q, name=HOLD_MOTION)
            self._cpg.prepare(posture, self.limits, None)

            def apply() -> dict[str, Any]:
                previous = self._setpoint
                if previous.held:
                    return self._accepted("hold", client, request, previous, previous,
                                          "already holding")
                self._osc.set_motion(posture, None, phase_on_switch="keep",
                                     blend=self.settings.switch_blend_s)
                self._resume_to = previous
                self._setpoint = Setpoint(motion=HOLD_MOTION, period=None, gamma=previous.gamma,
                                          held=True)
                return self._accepted("hold", client, request, previous, self._setpoint,
                                      f"holding the posture at t = {self._osc.t:.3f} s")

            return self._submit(apply, "hold", client, request)

    def resume(self, *, client: str) -> dict[str, Any]:
        """Return from a hold to the motion and period held from (409 when not holding)."""
        request: dict[str, Any] = {}
        with self._command_lock:
            if not self._setpoint.held or self._resume_to is None:
                exc = CommandError(409, "not holding: nothing to resume", {"held": False})
                self._refused("resume", client, request, exc)
                raise exc
            target = self._resume_to
            info = self._lookup(target.motion)
            return self._change(kind="resume", client=client, request=request, motion=info,
                                period=target.period)

    # ---------------------------------------------------------------- programs
    def start_program(self, entries: list[dict[str, Any]], *, client: str) -> dict[str, Any]:
        """Run a timeline from now: entries [{"t": s from now, "motion": name?, "period": s?}],
        t non-decreasing. Every entry is validated before anything runs. Replaces a running
        program; ends a hold when the first entry is applied."""
        request = {"entries": entries}
        with self._command_lock:
            try:
                resolved = self._validate_program(entries)
            except CommandError as exc:
                self._refused("program", client, request, exc)
                raise

            def apply() -> dict[str, Any]:
                previous = self._setpoint
                old = self._program
                if old is not None and old.state == "running":
                    old.state, old.ended_t = "cancelled", self._osc.t
                self._program = _Program(client=client, entries=resolved, start_t=self._osc.t)
                self._run_program()
                return self._accepted("program", client, request, previous, self._setpoint,
                                      f"program of {len(resolved)} entries started")

            result = self._submit(apply, "program", client, request)
            result["program"] = self.program_status()
            return result

    def cancel_program(self, *, client: str) -> dict[str, Any]:
        """Cancel the running program (409 when none runs). The current motion keeps playing."""
        with self._command_lock:
            if self._program is None or self._program.state != "running":
                exc = CommandError(409, "no program is running", {})
                self._refused("program_cancel", client, {}, exc)
                raise exc
            result = self._cancel_program_locked(client, reason="cancelled by client")
            result = result or {}
            result["program"] = self.program_status()
            return result

    def program_status(self) -> dict[str, Any]:
        """{"state": "none"|"running"|"finished"|"cancelled", "entries", "next_index", ...}."""
        program = self._program
        if program is None:
            return {"state": "none", "entries": [], "next_index": 0, "elapsed": 0.0,
                    "client": None, "next_t": None}
        now = self._latest.t
        end = program.ended_t if program.ended_t is not None else now
        nxt = program.entries[program.next_index]["t"] if program.next_index < len(program.entries) else None
        return {"state": program.state, "entries": [dict(e) for e in program.entries],
                "next_index": program.next_index, "elapsed": max(0.0, end - program.start_t),
                "client": program.client, "next_t": nxt}

    def _program_summary(self) -> dict[str, Any]:
        status = self.program_status()
        return {k: status[k] for k in ("state", "next_index", "elapsed", "next_t")} | {
            "length": len(status["entries"])}

    def _validate_program(self, entries: Any) -> list[dict[str, Any]]:
        if not isinstance(entries, list) or not entries:
            raise CommandError(422, "a program needs a non-empty list of entries", {"key": "entries"})
        if len(entries) > MAX_PROGRAM_ENTRIES:
            raise CommandError(422, f"a program has at most {MAX_PROGRAM_ENTRIES} entries, "
                                    f"got {len(entries)}", {"key": "entries"})
        current = self._resume_to if self._setpoint.held else self._setpoint
        motion_name = current.motion
        last_t = 0.0
        resolved = []
        for i, entry in enumerate(entries):
            where = f"entries[{i}]"
            if not isinstance(entry, dict):
                raise CommandError(422, f"{where} must be an object with t, motion, period", {"index": i})
            unknown = set(entry) - {"t", "motion", "period"}
            if unknown:
                raise CommandError(422, f"{where} has unknown key(s) {sorted(unknown)}; allowed: "
                                        "t, motion, period", {"index": i})
            try:
                t = _finite(f"{where}.t", entry.get("t"), low=0.0, high=MAX_PROGRAM_SECONDS)
                if t < last_t:
                    raise CommandError(422, f"{where}.t = {t:g} s is before the previous entry's "
                                            f"{last_t:g} s; times must not decrease", {"index": i})
                motion, period = entry.get("motion"), entry.get("period")
                if motion is None and period is None:
                    raise CommandError(422, f"{where} needs motion, period or both", {"index": i})
                if period is not None:
                    period = _finite(f"{where}.period", period, low=0.0, strict_low=True,
                                     high=self.settings.max_period)
                if motion is not None and not isinstance(motion, str):
                    raise CommandError(422, f"{where}.motion must be a string", {"index": i})
                info = self._lookup(motion if motion is not None else motion_name)
                if motion is None and info.kind != "periodic":
                    raise CommandError(422, f"{where}: motion {info.name!r} is a posture; a "
                                            "period needs a periodic motion", {"index": i})
                target = self._resolve_period(info, period)
            except CommandError as exc:
                exc.detail.setdefault("index", i)
                if not exc.message.startswith(where):
                    exc.message = f"{where}: {exc.message}"
                    exc.args = (exc.message,)
                raise
            resolved.append({"t": t, "motion": info.name, "period": target})
            motion_name, last_t = info.name, t
        return resolved

    def _run_program(self) -> None:
        """Loop thread: apply every program entry that is due."""
        program = self._program
        if program is None or program.state != "running":
            return
        elapsed = self._osc.t - program.start_t
        while program.next_index < len(program.entries) and \
                program.entries[program.next_index]["t"] <= elapsed + 1e-9:
            entry = program.entries[program.next_index]
            index = program.next_index
            program.next_index += 1
            info = self.motions[entry["motion"]]
            try:
                self._apply_motion(kind="program_step", client=f"program:{program.client}",
                                   request={"index": index, **entry}, motion=info,
                                   period=entry["period"])
            except Exception as exc:  # noqa: BLE001 - validated already; refuse and go on
                log.exception("program entry %d could not be applied", index)
                self._emit(Event(kind="program_step", accepted=False,
                                 client=f"program:{program.client}", status_code=422,
                                 message=f"entries[{index}]: {exc}", request=dict(entry),
                                 previous=self._setpoint.as_dict()))
        if program.next_index >= len(program.entries):
            program.state, program.ended_t = "finished", self._osc.t

    def _cancel_program_locked(self, client: str, *, reason: str) -> dict[str, Any] | None:
        if self._program is None or self._program.state != "running":
            return None

        def apply() -> dict[str, Any]:
            program = self._program
            if program is None or program.state != "running":
                return {}
            program.state, program.ended_t = "cancelled", self._osc.t
            return self._accepted("program_cancel", client, {"reason": reason}, self._setpoint,
                                  self._setpoint, f"program cancelled ({reason}) after "
                                                  f"{program.next_index} of {len(program.entries)} entries")

        return self._submit(apply, "program_cancel", client, {"reason": reason})

    # ---------------------------------------------------------------- helpers
    def _lookup(self, name: Any) -> MotionInfo:
        if not isinstance(name, str) or name not in self.motions:
            valid = list(self.motions)
            raise CommandError(422, f"unknown motion {name!r}; valid motions: {', '.join(valid)}",
                               {"key": "motion", "valid": valid})
        return self.motions[name]

    def _resolve_period(self, info: MotionInfo, period: float | None) -> float | None:
        """The period `info` will play at, checked with the CPG's own validation."""
        cpg = self._cpg
        if info.kind != "periodic":
            if period is not None:
                raise CommandError(422, f"motion {info.name!r} is a posture; it takes no period",
                                   {"key": "period", "motion": info.name})
            return None
        target = float(period if period is not None else info.nominal_period)
        if not math.isfinite(target) or target <= 0 or target > self.settings.max_period:
            raise CommandError(422, f"period must be in (0, {self.settings.max_period:g}] s, "
                                    f"got {target:g}", {"key": "period"})
        if target <= info.t_min:      # T_min is the CPG's (motion.t_min); refuse tiny periods early
            raise CommandError(
                422, f"period {target:g} s is too short for motion {info.name!r}: T_min = "
                     f"{info.t_min:.4g} s; choose a period above T_min",
                {"key": "period", "t_min": info.t_min, "motion": info.name})
        try:
            # the CPG's own validation; also caches what set_motion needs, so the switch is
            # cheap inside the loop (under 1 ms)
            with np.errstate(all="ignore"):
                cpg.prepare(info.motion, self.limits, target)
        except cpg.PeriodTooShortError as exc:
            raise CommandError(
                422, f"period {target:g} s is too short for motion {info.name!r}: T_min = "
                     f"{exc.t_min:.4g} s (the velocity limit of joint {exc.joint + 1}); choose a "
                     f"period above T_min", {"key": "period", "t_min": exc.t_min,
                                             "motion": info.name}) from None
        except cpg.InfeasibleMotionError as exc:
            raise CommandError(
                422, f"motion {info.name!r} at period {target:g} s is infeasible: {exc}",
                {"key": "motion", "joint": exc.joint, "time": exc.time, "value": exc.value,
                 "bound": exc.bound}) from None
        except cpg.CPGError as exc:
            raise CommandError(422, f"motion {info.name!r}: {exc}", {"key": "motion"}) from None
        return target

    def _check_gamma(self, gamma: Any) -> float:
        return _finite("gamma", gamma, low=0.0, high=self.settings.max_gamma)

    def _change(self, *, kind: str, client: str, request: dict[str, Any], motion: MotionInfo,
                period: float | None) -> dict[str, Any]:
        return self._submit(lambda: self._apply_motion(kind=kind, client=client, request=request,
                                                       motion=motion, period=period),
                            kind, client, request)

    def _apply_motion(self, *, kind: str, client: str, request: dict[str, Any],
                      motion: MotionInfo, period: float | None) -> dict[str, Any]:
        """Loop thread: switch the oscillator (y, dy stay continuous) and record it."""
        previous = self._setpoint
        blend = self.settings.switch_blend_s
        if not previous.held and previous.motion == motion.name:
            if period != previous.period:
                self._osc.set_motion(motion.motion, period, phase_on_switch="keep", blend=blend)
        else:
            self._osc.set_motion(motion.motion, period,
                                 phase_on_switch=self.settings.phase_on_switch, blend=blend)
        self._setpoint = Setpoint(motion=motion.name, period=period, gamma=previous.gamma)
        self._resume_to = None
        what = f"{motion.name}" + (f" at {period:g} s" if period is not None else "")
        return self._accepted(kind, client, request, previous, self._setpoint, what)

    def _accepted(self, kind: str, client: str, request: dict[str, Any], previous: Setpoint,
                  new: Setpoint, message: str) -> dict[str, Any]:
        before, after = previous.as_dict(), new.as_dict()
        changed = [k for k in before if before[k] != after[k]]
        self._emit(Event(kind=kind, accepted=True, client=client, message=message,
                         request=_jsonable(request), changed=changed, previous=before, new=after))
        self._publish_setpoint()
        return {"accepted": True, "kind": kind, "message": message, "changed": changed,
                "previous": before, "new": after, "t": self._osc.t, "seq": self._seq}

    def _refused(self, kind: str, client: str, request: dict[str, Any], exc: CommandError) -> None:
        self._emit(Event(kind=kind, accepted=False, client=client, status_code=exc.status_code,
                         message=exc.message, request=_jsonable(request),
                         previous=self._setpoint.as_dict()))

    def _submit(self, apply: Callable[[], dict[str, Any]], kind: str, client: str,
                request: dict[str, Any], timeout: float = 2.0) -> dict[str, Any]:
        """Run `apply` in the loop thread (or here, under a lock, when the loop is not running)."""
        if self.loop.in_loop_thread:
            return apply()
        if not self.loop.alive:
            with self._direct_lock:
                return apply()
        future: Future = Future()
        self._inbox.put((apply, future))
        try:
            return future.result(timeout)
        except FutureTimeout:
            exc = CommandError(503, f"the CPG loop did not answer within {timeout:g} s", {})
            self._refused(kind, client, request, exc)
            raise exc from None

    # ================================================================ the loop tick
    @property
    def _psi_mode(self) -> str:
        return str(getattr(self._osc, "psi_mode", "unknown"))

    def _publish_setpoint(self) -> None:
        """Refresh the latest frame's motion/period right after a change (loop thread)."""
        frame = self._latest
        self._latest = replace(frame, motion=self._setpoint.motion, period=self._setpoint.period)

    def _drain_inbox(self) -> None:
        while True:
            try:
                apply, future = self._inbox.get_nowait()
            except queue.Empty:
                return
            if not future.set_running_or_notify_cancel():
                continue
            try:
                future.set_result(apply())
            except CommandError as exc:
                future.set_exception(exc)
            except Exception as exc:  # noqa: BLE001 - report, never kill the loop
                log.exception("command failed inside the loop")
                self._fault(f"command failed: {exc!r}")
                future.set_exception(CommandError(422, f"the CPG refused the change: {exc}", {}))

    def _tick(self, steps: int) -> None:
        """One loop period (or `steps` of them, after a late wake). Never raises."""
        self._drain_inbox()
        try:
            self._run_program()
        except Exception as exc:  # noqa: BLE001
            self._fault(f"program step raised {exc!r}")
        osc = self._osc
        status_ok = self._cpg.StepStatus.OK
        try:
            status = osc.step() if steps == 1 else osc.advance(steps)
            if status != status_ok:
                self._fault(f"CPG step returned {getattr(status, 'name', status)} at "
                            f"t = {osc.t:.3f} s; holding the last valid output")
            y, dy, ddy = osc.y, osc.dy, osc.ddy
            if not (np.all(np.isfinite(y)) and np.all(np.isfinite(dy)) and np.all(np.isfinite(ddy))):
                raise FloatingPointError("CPG output is not finite")
            lyap = float(osc.lyapunov)
            self._lyapunov = lyap if math.isfinite(lyap) else self._lyapunov
        except Exception as exc:  # noqa: BLE001 - hold the last valid output
            self._fault(f"CPG step raised {exc!r}; holding the last valid output")
            last = self._latest
            y, dy, ddy = last.q, np.zeros_like(last.dq), np.zeros_like(last.ddq)
        if self._sim is not None:
            try:
                for _ in range(steps):
                    mq, mdq = self._sim.step(y, dy, ddy)
                if np.all(np.isfinite(mq)) and np.all(np.isfinite(mdq)):
                    self._mq, self._mdq = np.array(mq, dtype=np.float64), np.array(mdq, dtype=np.float64)
                else:
                    self._fault("simulated robot returned a non-finite state; holding the last one")
            except Exception as exc:  # noqa: BLE001
                self._fault(f"simulated robot raised {exc!r}; holding its last state")
        else:
            self._mq, self._mdq = y, dy
        self._seq += steps
        try:
            frame = self._make_frame(y, dy, ddy)
        except Exception as exc:  # noqa: BLE001
            self._fault(f"could not build the output frame: {exc!r}")
            frame = replace(self._latest, seq=self._seq)
        self._latest = frame
        self.recording.maybe_append(frame)

    def _make_frame(self, y: np.ndarray, dy: np.ndarray, ddy: np.ndarray) -> Frame:
        ee = np.asarray(self.robot.forward_kinematics(y), dtype=np.float64)
        osc = self._osc
        return Frame(seq=self._seq, t=float(osc.t), phase=float(osc.phase),
                     motion=self._setpoint.motion, period=self._setpoint.period,
                     q=np.array(y, dtype=np.float64), dq=np.array(dy, dtype=np.float64),
                     ddq=np.array(ddy, dtype=np.float64), ee=ee, mq=self._mq.copy(),
                     mdq=self._mdq.copy())

    def _fault(self, message: str) -> None:
        self._faults += 1
        now = time.monotonic()
        self._last_fault_mono = now
        self._last_fault = {"message": message, "t": float(self._latest.t), "wall": time.time(),
                            "count": self._faults}
        if now - self._fault_log_mono > 1.0:       # at most one log line a second
            self._fault_log_mono = now
            log.error("loop fault (%d so far): %s", self._faults, message)

    def _on_loop_error(self, exc: BaseException) -> None:
        self._fault(f"loop tick raised {exc!r}")


def _jsonable(value: Any) -> Any:
    """A copy of `value` that json.dumps accepts (non-finite floats and odd types as strings)."""
    if isinstance(value, dict):
        return {str(k): _jsonable(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [_jsonable(v) for v in value]
    if isinstance(value, float) and not math.isfinite(value):
        return repr(value)
    if value is None or isinstance(value, (bool, int, float, str)):
        return value
    return repr(value)
