"""The `icpg` command line.

Each subcommand lives with the package it belongs to and is imported only when it is run, so
`icpg simulate` never pays for importing the server, viser or Pinocchio.

    icpg simulate SCENARIO.json -o OUT.csv     -> cpg.cli
    icpg motions build [--robot iiwa|panda]    -> motions.cli
    icpg scenario rehab|biped|biped-modes|biped-gaits -> experiments.cli
    icpg serve [--host H] [--port P] ...       -> icpg.serve
    icpg warm-up                               -> cpg.backend
    icpg db status|upgrade|export|import|backup -> server.storage.cli
"""

from __future__ import annotations

import importlib
import sys

# subcommand -> (module, one-line help); each module has `main(argv: list[str]) -> int`
COMMANDS: dict[str, tuple[str, str]] = {
    "simulate": ("cpg.cli", "run a CPG scenario file and write the sampled outputs as CSV"),
    "motions": ("motions.cli", "build or list the motion library"),
    "scenario": ("experiments.cli", "run one of the paper's experiments and write CSV + figures"),
    "serve": ("icpg.serve", "start the REST/websocket service and the therapist console"),
    "warm-up": ("cpg.backend", "compile the CPG kernel into numba's cache ahead of a first start"),
    "db": ("server.storage.cli", "the history database: status, upgrade, export, import, backup"),
}


def _usage() -> str:
    lines = ["usage: icpg COMMAND [ARGS...]", "", "commands:"]
    lines += [f"  {name:<10} {text}" for name, (_, text) in COMMANDS.items()]
    lines += ["", "Run `icpg COMMAND --help` for the options of one command."]
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> int:
    """Dispatch `icpg COMMAND ...` to the module that owns COMMAND; returns the exit status."""
    argv = list(sys.argv[1:] if argv is None else argv)
    if not argv or argv[0] in ("-h", "--help"):
        print(_usage())
        return 0 if argv else 2
    if argv[0] == "--version":
        from icpg import __version__

        print(__version__)
        return 0
    name, rest = argv[0], argv[1:]
    if name not in COMMANDS:
        print(f"icpg: unknown command {name!r}; valid commands: {', '.join(COMMANDS)}", file=sys.stderr)
        return 2
    module = importlib.import_module(COMMANDS[name][0])
    return int(module.main(rest) or 0)


if __name__ == "__main__":
    sys.exit(main())
