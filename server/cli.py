"""The settings of `icpg serve` from its command line: every Settings field is a flag
(`--loop-rate 500`, `--no-simulate`, ...) and an environment variable (`ICPG_LOOP_RATE=500`); a
flag beats the variable, which beats the default. `icpg.serve` (the composition root) builds the
service from what `settings_from_args` returns.
"""

from __future__ import annotations

import argparse
import typing

from pydantic import ValidationError

from server.config import Settings

# flags with a shorter spelling than the field name
_SHORT = {"loop_rate": "--rate", "history_path": "--history", "cors_origins": "--cors-origin"}


def _flag(name: str) -> str:
    return _SHORT.get(name, "--" + name.replace("_", "-"))


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="icpg serve",
        description="Serve safe CPG joint references over REST and websocket, with the "
                    "therapist console. Each flag also has an ICPG_<NAME> environment variable.")
    for name, field in Settings.model_fields.items():
        help_text = f"{field.description or ''} (env ICPG_{name.upper()}; default {field.default!r})"
        annotation = field.annotation
        if annotation is bool:
            parser.add_argument(_flag(name), dest=name, action=argparse.BooleanOptionalAction,
                                default=None, help=help_text)
        elif typing.get_origin(annotation) is list:
            parser.add_argument(_flag(name), dest=name, action="append", default=None,
                                metavar="ORIGIN", help=help_text + "; repeat for several")
        else:
            parser.add_argument(_flag(name), dest=name, default=None, metavar=name.split("_")[-1].upper(),
                                help=help_text)
    return parser


def settings_from_args(argv: list[str]) -> Settings:
    """Settings from the environment, overridden by the flags in argv (raises SystemExit 2)."""
    parser = build_parser()
    args = parser.parse_args(argv)
    overrides: dict[str, object] = {k: v for k, v in vars(args).items() if v is not None}
    try:
        return Settings(**overrides)
    except ValidationError as exc:
        problems = "; ".join(f"{_flag(str(e['loc'][0])) if e['loc'] else '?'}: {e['msg']}"
                             for e in exc.errors())
        parser.error(problems)
        raise  # unreachable
