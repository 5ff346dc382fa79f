"""The ``gcmfa`` command line: one sub-command module per verb in :mod:`gcmfa.commands`.

Each module ``gcmfa/commands/<verb>.py`` defines ``add_parser(subparsers)``, which registers the
sub-command and sets ``func`` (called with the parsed arguments; returns the exit status).
:func:`main` imports only the module of the verb it is given (all of them for ``--help``), so
``gcmfa data list`` does not import NumPyro, ArviZ and scikit-learn for ``fit`` and ``compare``.
Bad input (:class:`gcmfa.errors.InputError`, ``FileNotFoundError``, a file-system error on a path
the user gave, or arguments argparse refuses) prints one ``error:`` line and exits 2.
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


class _Parser(argparse.ArgumentParser):
    """argparse with a one-line error (argparse prints the usage too): ``gcmfa VERB: error: ...``."""

    def error(self, message):
        self.exit(2, f"{self.prog}: error: {message}\n")


def build_parser(verbs=None) -> argparse.ArgumentParser:
    """The parser with the sub-commands of ``verbs`` (default: every verb of :data:`COMMANDS`)."""
    parser = _Parser(
        prog="gcmfa",
        description="VB globally coordinated mixtures of factor analyzers and 3D body tracking.",
    )
    parser.add_argument("--version", action="version", version=f"gcmfa {__version__}")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND", parser_class=_Parser)
    modules = dict.fromkeys(COMMANDS[v] for v in (verbs or COMMANDS))
    for module in modules:
        importlib.import_module(f"gcmfa.commands.{module}").add_parser(sub)
    return parser


def main(argv: list[str] | None = None) -> int:
    argv = sys.argv[1:] if argv is None else list(argv)
    verb = next((a for a in argv if not a.startswith("-")), None)
    parser = build_parser([verb] if verb in COMMANDS else None)
    try:
        args = parser.parse_args(argv)
    except SystemExit as done:  # --help, --version, or an argument argparse refused
        return int(done.code or 0)
    if not getattr(args, "func", None):
        parser.print_help()
        return 2
    try:
        status = args.func(args)
    except (InputError, FileNotFoundError, NotImplementedError) as err:
        msg = str(err).strip().splitlines()[0] if str(err).strip() else type(err).__name__
        print(f"gcmfa {args.command}: error: {msg}", file=sys.stderr)
        return 2
    except OSError as err:  # a file-system error on a path the user gave (a folder, no space)
        where = f"{err.filename}: " if err.filename else ""
        print(f"gcmfa {args.command}: error: {where}{err.strerror or err}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print(f"gcmfa {args.command}: interrupted", file=sys.stderr)
        return 130
    return int(status or 0)


if __name__ == "__main__":
    sys.exit(main())
