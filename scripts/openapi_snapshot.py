"""docs/openapi.json: the service's REST contract, as the app describes it at /openapi.json,
committed so that a change of the contract shows in review as a diff of this file, the REST
reference can be read without a running service, and the fuzz tests load it at collection
without building the app (tests/test_fuzz_api.py checks that the live service serves exactly it).

    .venv/bin/python scripts/openapi_snapshot.py            # print it
    .venv/bin/python scripts/openapi_snapshot.py --write    # replace docs/openapi.json
    .venv/bin/python scripts/openapi_snapshot.py --check    # exit 1 when docs/openapi.json differs
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
SNAPSHOT = REPO / "docs" / "openapi.json"
sys.path.insert(0, str(REPO))


def served_schema() -> dict:
    """The OpenAPI document of the app `icpg serve` builds (no runtime is started)."""
    from server.app import create_app
    from server.config import Settings
    from server.controller import Controller
    from server.therapy.service import TherapyService

    controller = Controller(Settings(console=False, history_path=":memory:"))
    try:
        return create_app(controller, TherapyService(controller)).openapi()
    finally:
        controller.stop()


def dumps(schema: dict) -> str:
    return json.dumps(schema, indent=1, sort_keys=True, ensure_ascii=False) + "\n"


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    group = parser.add_mutually_exclusive_group()
    group.add_argument("--write", action="store_true", help="replace docs/openapi.json")
    group.add_argument("--check", action="store_true", help="exit 1 when docs/openapi.json differs")
    args = parser.parse_args()
    text = dumps(served_schema())
    if args.write:
        SNAPSHOT.write_text(text, encoding="utf-8")
    elif args.check:
        if SNAPSHOT.read_text(encoding="utf-8") != text:
            print(f"{SNAPSHOT.relative_to(REPO)} is not the served schema: run "
                  "scripts/openapi_snapshot.py --write", file=sys.stderr)
            return 1
    else:
        sys.stdout.write(text)
    return 0


if __name__ == "__main__":
    sys.exit(main())
