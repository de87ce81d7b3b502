"""The rehabilitation scenario: the issue's checks on a shortened timeline, outputs, the CLI."""

from __future__ import annotations

import csv
import os

import numpy as np
import pytest

from experiments import cli as scenarios
from experiments.rehab import (PAPER_TIMELINE, SHORT_TIMELINE, CheckWindow, Timeline, check_rehab, csv_columns,
                           distance_to_path, run_rehab, write_csv)


@pytest.fixture(scope="module")
def short_run():
    return run_rehab(SHORT_TIMELINE)


def test_short_timeline_meets_the_issue_checks(short_run):
    report = check_rehab(short_run)
    assert report.passed, "\n".join(report.lines())
    windows = [c for c in report.checks if c.name.startswith("ee distance")]
    assert len(windows) == len(SHORT_TIMELINE.checks) + 1  # plus the final centre check
    assert all(c.value <= 1.0 for c in windows)  # mm


def test_reference_inside_limits_and_speed(short_run):
    lim = short_run.robot.limits
    assert np.all(short_run.q > lim.lower) and np.all(short_run.q < lim.upper)
    assert np.all(np.abs(short_run.dq) < lim.max_velocity)
    assert np.degrees(np.abs(short_run.dq).max()) <= 40.0
    assert short_run.faults == 0


def test_reference_is_continuous_across_switches(short_run):
    dt = np.diff(short_run.t)
    assert np.allclose(dt, 0.01)
    jump = np.abs(np.diff(short_run.q, axis=0)).max(axis=0)
    assert np.all(jump <= short_run.robot.limits.max_velocity * 0.01 * 1.0001)
    djump = np.abs(np.diff(short_run.dq, axis=0)).max()
    assert djump < np.radians(40.0) * 0.5  # no velocity steps: at most a few deg/s per 10 ms


def test_measured_tracks_reference(short_run):
    report = check_rehab(short_run)
    tr = report.tracking
    assert tr["measured vs reference: max |mq - q| (deg)"] < 3.0
    assert tr["measured vs reference: RMS end-effector distance (mm)"] < 1.0
    assert tr["measured vs reference: max end-effector distance (mm)"] < 5.0


@pytest.mark.slow
def test_checks_can_fail():
    """A window right after the switch to the vertical circle is not settled: the check says so."""
    early = Timeline(SHORT_TIMELINE.events, 41.0, (CheckWindow(40.2, 41.0, "vertical_circle"),),
                     SHORT_TIMELINE.figure_windows)
    run = run_rehab(early, payload_mass=0.0)
    report = check_rehab(run)
    first = report.checks[0]
    assert not first.passed and first.value > 1.0 and not report.passed


def test_distance_to_path_is_exact_for_a_circle(short_run):
    entry = short_run.library.get("horizontal_circle")
    c = np.array([0.6, 0.0, 0.5])
    rng = np.random.default_rng(0)
    pts = c + rng.normal(scale=0.05, size=(200, 3))
    rel = pts - c
    exact = np.hypot(np.hypot(rel[:, 0], rel[:, 1]) - 0.1, rel[:, 2])
    assert np.allclose(distance_to_path(pts, entry), exact, atol=1e-7)


@pytest.mark.slow
def test_csv_and_figures(short_run, tmp_path):
    path = tmp_path / "rehab.csv"
    write_csv(short_run, str(path))
    with open(path) as fh:
        rows = list(csv.reader(fh))
    header, body = rows[0], rows[1:]
    assert header == csv_columns(7)
    assert header[:3] == ["t", "phase", "motion"] and header[-14] == "mq1" and header[17:20] == ["ee_x", "ee_y", "ee_z"]
    assert len(body) >= 100 * SHORT_TIMELINE.duration
    data = np.array([[float(v) for i, v in enumerate(r) if i != 2] for r in body])
    assert np.allclose(data[:, 2:9], short_run.q, atol=1e-8)
    assert np.allclose(data[:, 16:19], short_run.ee, atol=1e-8)
    assert {r[2] for r in body} == {"horizontal_circle", "vertical_circle", "centre"}

    from experiments.rehab_figures import write_figures

    for p in write_figures(short_run, str(tmp_path)):
        assert os.path.getsize(p) > 10_000 and open(p, "rb").read(8) == b"\x89PNG\r\n\x1a\n"


@pytest.mark.slow
def test_cli_writes_outputs_and_dispatches(tmp_path, capsys):
    out = tmp_path / "out"
    assert scenarios.main(["rehab", "-o", str(out), "--timeline", "short", "-q", "--no-figures"]) == 0
    printed = capsys.readouterr().out
    assert "[PASS] ee distance to horizontal_circle" in printed and "FAIL" not in printed
    assert (out / "rehab.csv").exists()
    assert scenarios.main(["sprint"]) == 2


@pytest.mark.slow
def test_paper_timeline_meets_the_issue_checks():
    """The full 120 s run (about 3 s of CPU; no figures)."""
    report = check_rehab(run_rehab(PAPER_TIMELINE))
    assert report.passed, "\n".join(report.lines())
