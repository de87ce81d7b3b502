"""One timeline runner: switch an oscillator's desired motion at given times and step it.

    timeline = Timeline((Entry(5.0, rest), Entry(9.0, loop, period=5.0, blend=0.5)), duration=20.0)
    run = play(osc, timeline, sample_every=10)
    run.samples[:run.rows]        # [phase, y, dy, ddy, V] after every 10th step, row 0 at t = 0

`play` is the only stepping loop outside the kernel: `icpg simulate`, the rehabilitation and the
biped experiments all go through it. What differs between them is a `Hook`: when an entry may take
effect (`due`), how it is applied (`switch`), actions the hook schedules itself (`wake` and
`scheduled`), and what happens at each step boundary (`at`, `after_step`: e.g. a simulated robot
that follows the reference). Without per-step hooks the steps between two events run in one
compiled loop.

Step boundary `s` (time s * dt) is handled in this order: the hook's own scheduled action, the
timeline entries asked for at or before s (in order, each once `due`), then `at`; then the step
from s to s + 1 and `after_step`. A sample row is written after each step whose index is a
multiple of `sample_every`, so the row at a switch boundary shows the state before the switch.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from cpg.motion import FourierMotion
from cpg.status import StepStatus


@dataclass(frozen=True)
class Entry:
    """Asked at time t (s): follow `motion` played at `period` (s; None = its own), switching with
    `phase_on_switch` ('keep' or 'nearest') and a right-hand-side blend of `blend` s (0 = at once)."""

    t: float
    motion: FourierMotion
    period: float | None = None
    blend: float = 0.0
    phase_on_switch: str = "keep"

    def step(self, dt: float) -> int:
        """The first step boundary at or after t, to half a step: ceil(t / dt - 1/2)."""
        return int(math.ceil(self.t / dt - 0.5))


@dataclass(frozen=True)
class Timeline:
    """Entries in time order and the run's length (s)."""

    entries: tuple[Entry, ...]
    duration: float

    def steps(self, dt: float) -> int:
        """Steps of dt (s) in the run."""
        return int(round(self.duration / dt))


class Hook:
    """What a run does besides stepping and switching at the asked times. Override what you need.

    `per_step = True` asks for `after_step` after every step (then every step is its own call);
    otherwise the steps between two boundaries where something happens run in one compiled loop.
    """

    per_step: bool = False

    def due(self, osc, index: int, entry: Entry, step: int) -> bool:
        """May timeline entry `index`, asked for at or before boundary `step`, take effect now? A
        False defers it: it is asked again at the next boundary (the run goes step by step)."""
        return True

    def switch(self, osc, index: int, entry: Entry, step: int) -> None:
        """Apply entry `index` at boundary `step` (default: the oscillator's own switch)."""
        osc.set_motion(entry.motion, entry.period, entry.phase_on_switch, blend=entry.blend)

    def wake(self, step: int) -> int | None:
        """The first boundary at or after `step` at which `scheduled` must run; None if none."""
        return None

    def scheduled(self, osc, step: int) -> None:
        """The hook's own action at boundary `step`, before the timeline's switches there."""

    def at(self, osc, step: int) -> None:
        """Called at every boundary where the run stops (every boundary with per_step), after the
        switches there."""

    def after_step(self, osc, step: int, status: StepStatus) -> None:
        """Called after each step (per_step only); `step` is the boundary just reached."""


@dataclass
class Playback:
    """What `play` produced.

    Attributes:
        samples: (rows, 3n + 2) [phase s, y (n), dy (n), ddy (n), V]; rows 0..rows-1 are filled.
        rows: rows written (row r is the state after step r * sample_every; row 0 the start).
        row_entry: (rows,) index of the timeline entry in force for each row (-1: none yet).
        switch_steps: boundary at which each applied entry took effect, in entry order.
        psi_modes: the oscillator's psi_mode right after each applied entry.
        steps: steps done; status: OK, or the fault that stopped the run (stop_on_fault).
        faults: steps that did not return OK.
    """

    samples: np.ndarray
    rows: int
    row_entry: np.ndarray
    switch_steps: list[int] = field(default_factory=list)
    psi_modes: list = field(default_factory=list)
    steps: int = 0
    status: StepStatus = StepStatus.OK
    faults: int = 0


def play(osc, timeline: Timeline, *, sample_every: int = 0, hook: Hook | None = None,
         stop_on_fault: bool = True) -> Playback:
    """Run `osc` (a Bounded/UnboundedOscillator, in its current state) through `timeline`.

    Every entry is applied when asked (or when the hook finds it due); the oscillator's own motion
    at the start is whatever it was built with. sample_every: a row every so many steps (0: no
    samples). stop_on_fault: stop at the first step that is not OK (the state stays the last good
    one); otherwise count it and go on with the held state.
    """
    hook = Hook() if hook is None else hook
    dt = osc.dt
    total = timeline.steps(dt)
    entries = timeline.entries
    asked = [e.step(dt) for e in entries]
    n = osc.n
    rows = total // sample_every + 1 if sample_every > 0 else 0
    run = Playback(np.zeros((rows, 3 * n + 2)), 0, np.full(rows, -1, dtype=np.int64))
    if rows:
        run.samples[0, 0] = osc.phase
        run.samples[0, 1:] = np.concatenate([osc.y, osc.dy, osc.ddy, [osc.lyapunov]])
        run.rows = 1
    empty = np.zeros((0, 3 * n + 2))
    k, current, step = 0, -1, 0
    while True:
        if hook.wake(step) == step:
            hook.scheduled(osc, step)
        waiting = False
        while k < len(entries) and asked[k] <= step:
            if not hook.due(osc, k, entries[k], step):
                waiting = True
                break
            hook.switch(osc, k, entries[k], step)
            run.switch_steps.append(step)
            run.psi_modes.append(getattr(osc, "psi_mode", None))
            current, k = k, k + 1
        hook.at(osc, step)
        if step >= total:
            break
        stop = total
        if k < len(entries):
            stop = min(stop, max(asked[k], step + 1))
        wake = hook.wake(step + 1)
        if wake is not None:
            stop = min(stop, max(wake, step + 1))
        if waiting or hook.per_step:
            stop = step + 1
        buf = run.samples if rows else empty
        done, written, status = osc.advance_sampled(stop - step, sample_every, buf, run.rows)
        run.row_entry[run.rows:run.rows + written] = current
        run.rows += written
        step += done
        if status != StepStatus.OK:
            run.faults += 1
            if stop_on_fault:
                run.status, run.steps = status, step
                return run
            step += 1          # the step is spent with the state held
        if hook.per_step:
            hook.after_step(osc, step, status)
    run.steps = step
    return run
