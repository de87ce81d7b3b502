"""cpg.timeline.play (the one stepping loop) against hand-written loops on twin oscillators, its
hooks, and the CSV writer."""

from __future__ import annotations

import numpy as np
import pytest

import cpg
from cpg import timeline as tl
from cpg.csvtable import Column, matrix_columns, write_csv

LIM = cpg.JointLimits([-1.2, -1.2], [1.2, 1.2], [2.0, 2.0])
LOOP = cpg.FourierMotion([0.1, 0.0], [[0.3, 0.05], [0.0, 0.1]], [[0.0, 0.02], [0.4, 0.0]], 4.0, name="loop")
FAST = cpg.FourierMotion([0.0, 0.1], [[0.2], [0.1]], [[0.1], [0.3]], 3.0, name="fast")
REST = cpg.ConstantMotion([0.2, -0.3], name="rest")


def make() -> cpg.BoundedOscillator:
    return cpg.BoundedOscillator(LIM, cpg.Gains(B=15, K=10, D=25, gamma=10), LOOP, position=[1.0, -1.0],
                                 velocity=[0.0, 0.5])


def row(osc) -> np.ndarray:
    return np.concatenate([[osc.phase], osc.y, osc.dy, osc.ddy, [osc.lyapunov]])


def test_play_equals_a_hand_written_loop_of_steps_and_switches():
    entries = (tl.Entry(1.0, FAST, blend=0.3, phase_on_switch="nearest"), tl.Entry(2.5, LOOP, period=5.0),
               tl.Entry(2.5, REST, blend=0.2), tl.Entry(3.7, LOOP))
    run = tl.play(make(), tl.Timeline(entries, 5.0), sample_every=7)
    twin = make()
    rows = [row(twin)]
    for step in range(5000):
        for e in entries:
            if e.step(0.001) == step:
                twin.set_motion(e.motion, e.period, e.phase_on_switch, blend=e.blend)
        assert twin.step() == cpg.StepStatus.OK
        if (step + 1) % 7 == 0:
            rows.append(row(twin))
    assert run.rows == len(rows) == 5000 // 7 + 1
    assert np.array_equal(run.samples[:run.rows], np.array(rows))
    assert run.switch_steps == [1000, 2500, 2500, 3700] and run.steps == 5000
    # a row shows the state after its step, before a switch at that boundary
    assert run.row_entry[1000 // 7] == -1 and run.row_entry[1000 // 7 + 1] == 0
    assert run.row_entry[-1] == 3 and run.psi_modes == [twin.psi_mode] * 4


class _WaitForPhase(tl.Hook):
    """Defer every entry until the phase has passed a threshold; count the calls."""

    def __init__(self, threshold: float):
        self.threshold, self.asked, self.ats = threshold, [], 0

    def due(self, osc, index, entry, step):
        self.asked.append(step)
        return osc.phase >= self.threshold

    def at(self, osc, step):
        self.ats += 1


def test_a_deferred_entry_takes_effect_at_the_first_boundary_the_hook_allows():
    hook = _WaitForPhase(1.4567)
    run = tl.play(make(), tl.Timeline((tl.Entry(1.0, REST),), 3.0), sample_every=1, hook=hook)
    twin = make()
    first = None
    for step in range(3000):
        if first is None and step >= 1000 and twin.phase >= 1.4567:
            first = step
            twin.set_motion(REST)
        twin.step()
    assert run.switch_steps == [first] and first > 1000
    assert hook.asked == list(range(1000, first + 1))       # asked at every boundary while deferred
    assert np.array_equal(run.samples[-1], row(twin))


class _GammaAt(tl.Hook):
    """The hook's own schedule: set gamma to 0 at one boundary."""

    def __init__(self, step: int):
        self.pending = [step]

    def wake(self, step):
        return self.pending[0] if self.pending and self.pending[0] >= step else None

    def scheduled(self, osc, step):
        self.pending.pop(0)
        osc.set_gamma(0.0)


def test_scheduled_actions_run_at_their_boundary_inside_a_compiled_run():
    run = tl.play(make(), tl.Timeline((), 2.0), sample_every=1, hook=_GammaAt(1234))
    twin = make()
    twin.advance(1234)
    twin.set_gamma(0.0)
    twin.advance(766)
    assert np.array_equal(run.samples[-1], row(twin)) and run.steps == 2000


class _Follower(tl.Hook):
    per_step = True

    def __init__(self):
        self.after, self.at_steps = [], []

    def at(self, osc, step):
        self.at_steps.append(step)

    def after_step(self, osc, step, status):
        self.after.append((step, float(osc.y[0]), status))


def test_per_step_hooks_see_every_boundary_and_every_step():
    hook = _Follower()
    run = tl.play(make(), tl.Timeline((tl.Entry(0.05, REST),), 0.1), hook=hook)
    assert run.rows == 0 and run.steps == 100
    assert hook.at_steps == list(range(101))
    assert [s for s, _, _ in hook.after] == list(range(1, 101))
    assert all(st == cpg.StepStatus.OK for _, _, st in hook.after)


def test_a_fault_stops_the_run_with_the_last_good_state():
    # exact psi forced on a motion near the upper limit, started far from it: |u| reaches 1
    lim = cpg.JointLimits([-1.2, -1.2], [1.2, 1.2], [0.2, 0.2])
    edge = cpg.FourierMotion([0.96, 0.0], [[0.0], [0.0]], [[0.1], [0.1]], 2 * np.pi, name="edge")
    osc = cpg.BoundedOscillator(lim, cpg.Gains(B=15, K=10, D=25, gamma=10, p=None), edge, position=[0.0, 0.0],
                                velocity=[0.0, 0.0])
    run = tl.play(osc, tl.Timeline((), 5.0), sample_every=1)
    assert run.status == cpg.StepStatus.PSI_DOMAIN and run.faults == 1 and run.steps < 5000
    y_dy = run.samples[:run.rows, :5]                     # phase, y, dy: the bounded outputs
    assert np.all(np.isfinite(y_dy)) and np.all(np.abs(y_dy[:, 1:3]) < 1.2) and run.rows == run.steps + 1


def test_csv_writer_formats_each_column_and_checks_lengths(tmp_path):
    q = np.array([[1.0, 2.5], [3.25, -4.0]])
    text = write_csv([Column("t", [0.0, 0.5], ".3f"), Column("motion", ["a", "b"], ""), *matrix_columns("q", q, ".2f")],
                     tmp_path / "x.csv")
    assert text == "t,motion,q1,q2\n0.000,a,1.00,2.50\n0.500,b,3.25,-4.00\n"
    assert (tmp_path / "x.csv").read_text() == text
    with pytest.raises(ValueError, match="different lengths"):
        write_csv([Column("a", [1.0]), Column("b", [1.0, 2.0])])
