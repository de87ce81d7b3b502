"""The numbered examples run and print what their docstrings promise."""

import re
import subprocess
import sys
from pathlib import Path

EXAMPLES = Path(__file__).parent.parent / "examples"


def test_example_01_runs():
    proc = subprocess.run([sys.executable, str(EXAMPLES / "01_bounded_oscillator.py")], capture_output=True,
                          text=True, timeout=120)
    assert proc.returncode == 0, proc.stderr
    assert "-> rest" in proc.stdout and "max |y|" in proc.stdout


def test_example_02_defers_the_posture_switch_to_a_peak():
    proc = subprocess.run([sys.executable, str(EXAMPLES / "02_timeline_hook.py")], capture_output=True,
                          text=True, timeout=120)
    assert proc.returncode == 0, proc.stderr
    lines = proc.stdout.splitlines()
    asked, took = (float(x) for x in re.findall(r"(\d+\.\d+) s", lines[1]))
    assert asked == 6.0
    assert lines[0].strip().startswith("loop: asked at  3.0 s, took effect at  3.000 s")
    assert 6.0 < took < 6.0 + 3.0                 # within one period of the 3 s loop
    assert "final y = [ 0.2 -0.3]" in proc.stdout


def test_package_docstring_example():
    import doctest

    import cpg

    assert doctest.testmod(cpg, raise_on_error=False).failed == 0
