"""The ``gcmfa`` command line: one sub-command module per verb in :mod:`gcmfa.commands`.

Each module ``gcmfa/commands/<verb>.py`` defines ``add_parser(subparsers)``, which registers the
sub-command and sets ``func`` (called with the parsed arguments; returns the exit status).
Modules are imported lazily, so ``gcmfa data list`` does not pay for JAX compilation of trackers.
Bad input (:class:`gcmfa.errors.InputError`, ``FileNotFoundError``) prints one line and exits 2.
"""

from __future__ import annotations

import argparse
import importlib
import sys

from gcmfa import __version__
from gcmfa.errors import InputError

# verb -> module under gcmfa.commands, in the order `gcmfa --help` lists them.
COMMANDS = {
    "demo": "demo",
    "data": "data",
    "fit": "fit",
    "embed": "fit",
    "reconstruct": "fit",
    "compare": "compare",
    "render": "render",
    "track": "track",
    "evaluate": "evaluate",
}


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="gcmfa",
        description="VB globally coordinated mixtures of factor analyzers and 3D body tracking.",
    )
    parser.add_argument("--version", action="version", version=f"gcmfa {__version__}")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND")
    seen = set()
    for module in COMMANDS.values():
        if module in seen:
            continue
        seen.add(module)
        try:
            mod = importlib.import_module(f"gcmfa.commands.{module}")
        except ModuleNotFoundError as err:  # a verb whose module is not written yet
            if err.name != f"gcmfa.commands.{module}":
                raise
            continue
        mod.add_parser(sub)
    return parser


def main(argv: list[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    if not getattr(args, "func", None):
        parser.print_help()
        return 2
    try:
        status = args.func(args)
    except (InputError, FileNotFoundError, NotImplementedError) as err:
        msg = str(err).strip().splitlines()[0] if str(err).strip() else type(err).__name__
        print(f"gcmfa {args.command}: error: {msg}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print(f"gcmfa {args.command}: interrupted", file=sys.stderr)
        return 130
    return int(status or 0)


if __name__ == "__main__":
    sys.exit(main())
