"""The ``gcmfa`` command line: one sub-command module per verb in :mod:`gcmfa.commands`.

Each module ``gcmfa/commands/<verb>.py`` defines ``add_parser(subparsers)``, which registers the
sub-command and sets ``func`` (called with the parsed arguments; returns the exit status).
:func:`main` imports only the module of the verb it is given (all of them for ``--help``), so
``gcmfa data list`` does not import NumPyro, ArviZ and scikit-learn for ``fit`` and ``compare``.
Bad input (:class:`gcmfa.errors.InputError`, ``FileNotFoundError``, a file-system error on a path
the user gave, or arguments argparse refuses) prints one ``error:`` line and exits 2.

The verbs that compile JAX programs use JAX's persistent compilation cache
(:func:`use_compilation_cache`), so a user's second ``gcmfa fit`` of the same shapes does not
compile again.
"""

from __future__ import annotations

import argparse
import importlib
import os
import sys
from pathlib import Path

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


# verbs that run no JAX program (they do not import JAX at all)
NO_JAX = {"data", "evaluate"}
CACHE_ENV = "GCMFA_CACHE"
# Store every compiled program: a fit's programs mostly compile in < 0.2 s each, and together they are
# the start-up time. Measured (a fixed S = 2 fit of 200 x 3 points, 2 cores): 5.1 s with no cache, 3.9 s
# with a 0.2 s threshold (2 programs kept), 2.9 s with none (75 programs, 0.5 MB).
CACHE_MIN_COMPILE_SECONDS = 0.0


def cache_dir() -> Path | None:
    """Where compiled programs are kept: ``$GCMFA_CACHE``, else ``$XDG_CACHE_HOME/gcmfa/jax``
    (``~/.cache/gcmfa/jax``); ``GCMFA_CACHE=off`` turns the cache off (``None``)."""
    value = os.environ.get(CACHE_ENV)
    if value is not None:
        return None if value.strip().lower() in ("", "0", "off", "no", "false") else Path(value)
    base = os.environ.get("XDG_CACHE_HOME") or Path.home() / ".cache"
    return Path(base) / "gcmfa" / "jax"


def use_compilation_cache() -> Path | None:
    """Turn on JAX's persistent compilation cache at :func:`cache_dir` (unless the user already
    configured one); returns the folder, or ``None`` when off. A cache that cannot be created is
    skipped silently: it only saves time."""
    import jax  # here, so that the verbs of NO_JAX never import it

    folder = cache_dir()
    if folder is None or jax.config.jax_compilation_cache_dir:
        return None
    try:
        folder.mkdir(parents=True, exist_ok=True)
    except OSError:
        return None
    jax.config.update("jax_compilation_cache_dir", str(folder))
    if "JAX_PERSISTENT_CACHE_MIN_COMPILE_TIME_SECS" not in os.environ:  # the user's, if set
        jax.config.update("jax_persistent_cache_min_compile_time_secs", CACHE_MIN_COMPILE_SECONDS)
    return folder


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
    if args.command not in NO_JAX:
        use_compilation_cache()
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
