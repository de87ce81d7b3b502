"""The configuration table of docs/deployment.md, generated from `server.config.Settings` (one
row per field: flag, environment variable, default, meaning), so the table and the code cannot
disagree.

    .venv/bin/python scripts/settings_table.py            # print the table
    .venv/bin/python scripts/settings_table.py --write    # replace the table in docs/deployment.md
    .venv/bin/python scripts/settings_table.py --check    # exit 1 when docs/deployment.md differs
"""

from __future__ import annotations

import argparse
import sys
import typing
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))

HEADER = "| flag | environment | default | meaning |\n|---|---|---|---|\n"


def table() -> str:
    from pydantic_core import PydanticUndefined

    from server.cli import _flag
    from server.config import Settings

    rows = []
    for name, field in Settings.model_fields.items():
        flag = _flag(name)
        if field.annotation is bool:
            flag = f"{flag} / --no-{flag[2:]}"
        default = field.default
        if default is PydanticUndefined and field.default_factory is not None:
            default = field.default_factory()
        shown = "none" if default is None else f"`{default!r}`" if not isinstance(default, str) \
            else f"`{default}`"
        if isinstance(default, list):
            shown = f"`{default!r}`"
        meaning = (field.description or "").replace("|", "\\|")
        if typing.get_origin(field.annotation) is list:
            meaning += " (flag repeatable; variable a JSON list)"
        rows.append(f"| `{flag}` | `ICPG_{name.upper()}` | {shown} | {meaning} |")
    return HEADER + "\n".join(rows) + "\n"


def readme_table(text: str) -> tuple[int, int]:
    """(start, end) of the configuration table in the document's text."""
    start = text.index(HEADER)
    end = start + len(HEADER)
    while end < len(text) and text.startswith("| `", end):
        end = text.index("\n", end) + 1
    return start, end


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--write", action="store_true")
    parser.add_argument("--check", action="store_true")
    args = parser.parse_args(argv)
    fresh = table()
    readme = REPO / "docs" / "deployment.md"
    text = readme.read_text()
    start, end = readme_table(text)
    if args.write:
        readme.write_text(text[:start] + fresh + text[end:])
        return 0
    if args.check:
        if text[start:end] != fresh:
            print("docs/deployment.md's configuration table differs from server.config.Settings; "
                  "run scripts/settings_table.py --write", file=sys.stderr)
            return 1
        return 0
    sys.stdout.write(fresh)
    return 0


if __name__ == "__main__":
    sys.exit(main())
