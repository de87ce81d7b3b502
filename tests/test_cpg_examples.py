"""The numbered examples run and print what their docstrings promise."""

import subprocess
import sys
from pathlib import Path

EXAMPLES = Path(__file__).parent.parent / "examples"


def test_example_01_runs():
    proc = subprocess.run([sys.executable, str(EXAMPLES / "01_bounded_oscillator.py")], capture_output=True,
                          text=True, timeout=120)
    assert proc.returncode == 0, proc.stderr
    assert "-> rest" in proc.stdout and "max |y|" in proc.stdout


def test_package_docstring_example():
    import doctest

    import cpg

    assert doctest.testmod(cpg, raise_on_error=False).failed == 0
