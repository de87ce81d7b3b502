"""Scenario files and `icpg simulate`: the contract of issue 2, and one clear line for bad input."""

from __future__ import annotations

import copy
import csv
import json
import math
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

import cpg
from cpg.scenario import load_scenario, simulate

EXAMPLE = json.loads((Path(__file__).parent.parent / "examples" / "scenario_two_joint.json").read_text())


def run_cli(tmp_path: Path, scenario: dict, *extra: str) -> subprocess.CompletedProcess:
    path = tmp_path / "scenario.json"
    path.write_text(json.dumps(scenario))
    return subprocess.run([sys.executable, "-m", "icpg.cli", "simulate", str(path), "-o", str(tmp_path / "out.csv"),
                           *extra], capture_output=True, text=True, timeout=120)


def test_cli_writes_the_contract_csv(tmp_path):
    proc = run_cli(tmp_path, EXAMPLE)
    assert proc.returncode == 0, proc.stderr
    rows = list(csv.reader((tmp_path / "out.csv").open()))
    header, body = rows[0], rows[1:]
    assert header == ["t", "phase", "motion", "q1", "q2", "dq1", "dq2", "ddq1", "ddq2", "lyapunov"]
    assert len(body) == 20000 // 10 + 1
    assert float(body[0][0]) == 0.0 and float(body[1][0]) == pytest.approx(0.01)
    assert [float(v) for v in body[0][3:7]] == [1.0, -1.0, 0.0, 0.5]      # the initial state
    # the switch at t = 10 s governs the step that starts at 10 s: the sample at 10.00 s still
    # ends a `loop` step, the one at 10.01 s a `rest` step
    by_t = {round(float(r[0]), 4): r for r in body}
    assert by_t[10.0][2] == "loop" and by_t[10.01][2] == "rest"
    q = np.array([[float(v) for v in r[3:5]] for r in body])
    dq = np.array([[float(v) for v in r[5:7]] for r in body])
    assert np.all(np.abs(q) < 1.2) and np.all(np.abs(dq) < 2.0)
    assert np.allclose(q[-1], [0.2, -0.3], atol=1e-6)                      # settled on the posture
    assert "psi: exact" in proc.stderr


def test_gamma_zero_phase_column_is_time_plus_initial_phase():
    sc = copy.deepcopy(EXAMPLE)
    sc["gains"]["gamma"] = 0
    sc["initial"]["phase"] = 0.75
    result = simulate(sc)
    assert np.abs(result.phase - (result.t + 0.75)).max() < 1e-9


def test_simulate_matches_stepping_by_hand():
    sc = load_scenario(EXAMPLE)
    result = simulate(sc)
    osc = sc.build_oscillator()
    for _ in range(10000):
        osc.step()
    osc.set_motion(sc.motions["rest"])
    for _ in range(5000):
        osc.step()
    row = int(15.0 / 0.01)
    assert np.allclose(result.q[row], osc.y, atol=1e-12) and result.phase[row] == pytest.approx(osc.phase)


def test_nearest_phase_on_switch_starts_closer():
    sc = copy.deepcopy(EXAMPLE)
    sc["motions"]["fast"] = dict(sc["motions"]["loop"], period=3.0)
    sc["timeline"] = [{"t": 0, "motion": "loop"}, {"t": 10, "motion": "fast"}]
    keep = simulate(sc)
    sc["phase_on_switch"] = "nearest"
    nearest = simulate(sc)
    i = int(10.01 / 0.01)
    assert nearest.lyapunov[i] <= keep.lyapunov[i] + 1e-12
    assert np.array_equal(keep.q[i - 1], nearest.q[i - 1])


def test_unbounded_scenario():
    sc = copy.deepcopy(EXAMPLE)
    sc["oscillator"] = "unbounded"
    del sc["limits"]
    del sc["gains"]["D"]
    result = simulate(sc)
    # slow mode of s'' + B s' + K s = 0 is -0.7 /s: 10 s on the posture take V1 from ~10 to ~1e-6
    assert result.psi_modes == [None, None] and result.lyapunov[-1] < 1e-4


def test_auto_p_reports_saturation_where_theorem2_fails():
    sc = copy.deepcopy(EXAMPLE)
    del sc["gains"]["p"]
    sc["motions"]["edge"] = {"type": "fourier", "period": 1.0, "offset": [0.95, 0.0],
                             "cos": [[0.2], [0.1]], "sin": [[0.0], [0.0]]}
    sc["timeline"].append({"t": 15, "motion": "edge"})
    result = simulate(sc)
    assert result.psi_modes == ["exact", "exact", "saturated"]
    assert np.all(result.q < 1.2) and np.all(np.abs(result.dq) < 2.0)


def bad(path: str, value):
    sc = copy.deepcopy(EXAMPLE)
    keys = path.split(".")
    target = sc
    for key in keys[:-1]:
        target = target[int(key)] if key.isdigit() else target[key]
    last = keys[-1]
    if value is KeyError:
        del target[last]
    else:
        target[int(last) if last.isdigit() else last] = value
    return sc


@pytest.mark.parametrize(
    "scenario, message",
    [
        (bad("gains.B", -1), "gains.B is -1"),
        (bad("gains.D", [25, 3]), "joint 2 has K\\*D = 30 <= B\\^2 = 225"),
        (bad("gains.gamma", -2), "gains.gamma is -2"),
        (bad("motions.loop.offset", [1.1, 0.0]), r"joint 1 reaches 1.45159 rad at t = 0.0504\d* s, not below its upper limit 1.2 rad"),
        (bad("timeline.0.period", 0.5), "the shortest allowed period is 1.6"),
        (bad("timeline.1.motion", "walk"), "unknown motion 'walk'; known: loop, rest"),
        (bad("limits.upper", [1.2]), "expected 2 values"),
        (bad("initial.position", [1.3, 0.0]), r"initial.position\[0\] \(joint 1\) is 1.3"),
        (bad("initial.velocity", [0.0, -2.0]), "must be below 2"),
        (bad("motions.loop.cos", [[0.3, 0.05], [0.0]]), "motions.loop.cos: expected 2 rows of equal length"),
        (bad("dt", 0), "dt: Input should be greater than 0"),
        (bad("limits", KeyError), "limits: missing"),
        (bad("timeline.0.t", 1.0), "the first entry must be at t = 0"),
        (bad("gains.p", -3), "gains.p"),
        (bad("oscillator", "elastic"), "oscillator"),
    ],
)
def test_bad_input_gives_one_clear_line(tmp_path, capsys, scenario, message):
    import re

    from icpg.cli import main

    # in this process (the command's own entry point, as `icpg` calls it): a subprocess per case
    # would add seconds of start-up each; test_nan_in_the_file_is_refused runs the real command
    path = tmp_path / "scenario.json"
    path.write_text(json.dumps(scenario))
    try:
        code = main(["simulate", str(path), "-o", str(tmp_path / "out.csv")])
    except SystemExit as exc:
        code = exc.code
    assert code == 2
    lines = capsys.readouterr().err.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("icpg simulate: error: ")
    assert re.search(message, lines[0]), lines[0]


def test_nan_in_the_file_is_refused(tmp_path):
    path = tmp_path / "nan.json"
    path.write_text(json.dumps(EXAMPLE).replace('"duration": 20.0', '"duration": NaN'))
    proc = subprocess.run([sys.executable, "-m", "icpg.cli", "simulate", str(path), "-o", str(tmp_path / "o.csv")],
                          capture_output=True, text=True, timeout=60)
    assert proc.returncode == 2 and "duration" in proc.stderr and "finite" in proc.stderr


def test_exact_psi_meeting_u_ge_1_stops_with_a_clear_error():
    sc = copy.deepcopy(EXAMPLE)
    sc["limits"]["max_velocity"] = [0.2, 0.2]
    sc["initial"] = {"position": [0.0, 0.0], "velocity": [0.0, 0.0]}
    sc["motions"] = {"edge": {"type": "fourier", "period": 2 * math.pi, "offset": [0.96, 0.0],
                              "cos": [[0.0], [0.0]], "sin": [[0.1], [0.1]]}}
    sc["timeline"] = [{"t": 0, "motion": "edge"}]
    with pytest.raises(cpg.CPGError, match=r"\|u\| reached .* >= 1 at joint 1"):
        simulate(sc)


def test_timeline_blend_makes_ddq_continuous():
    sc = copy.deepcopy(EXAMPLE)
    sc["sample_every"] = 1
    plain = simulate(sc)
    sc["timeline"][1]["blend"] = 0.5
    blended = simulate(sc)
    i = 10000                                  # the switch
    jump_plain = np.abs(plain.ddq[i + 1] - plain.ddq[i]).max()
    jump_blend = np.abs(np.diff(blended.ddq[i - 5:i + 600], axis=0)).max()
    assert jump_plain > 1.0 and jump_blend < 0.05 * jump_plain
    assert np.allclose(blended.q[-1], [0.2, -0.3], atol=1e-6)
