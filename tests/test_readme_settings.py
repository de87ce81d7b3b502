"""The configuration table (docs/deployment.md, linked from the README) is generated from
`server.config.Settings`: every field is a row (flag, variable, default, meaning) and nothing
else is (scripts/settings_table.py --write)."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]


def test_the_readme_lists_every_setting_as_the_code_defines_it():
    result = subprocess.run([sys.executable, str(REPO / "scripts" / "settings_table.py"), "--check"],
                            capture_output=True, text=True)
    assert result.returncode == 0, result.stderr
