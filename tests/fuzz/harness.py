"""What every hostile-input test asserts, and the two profiles it runs at.

A hostile input goes through the command line in-process (:func:`gcmfa.cli.main`), in a scratch
folder. :func:`refused` asserts the contract of the README: exit status 2, exactly one line on
stderr (``gcmfa VERB: error: ...``), no traceback, and nothing left behind: no new file anywhere
in the scratch folder and every file that was there unchanged (the user's files are never
deleted or rewritten). :func:`refused_or_done` is for mutations that may leave a valid input
(e.g. a perturbed number in a mocap file): either a clean refusal as above, or exit 0.

Profiles: every fuzz test is parametrized by :data:`PROFILES`; the default suite runs its
``[fast]`` case with a few examples (a few minutes in all) and ``pytest -m slow`` its ``[long]``
case, the same test with many more::

    @pytest.mark.parametrize("profile", PROFILES)
    def test_something(scratch, profile):
        @profile
        @given(x=...)
        def check(x):
            ...

        check()
"""

from __future__ import annotations

import contextlib
import hashlib
import io
import os
from collections.abc import Sequence
from pathlib import Path

import pytest
from hypothesis import HealthCheck, settings

from gcmfa.cli import main

FAST_EXAMPLES = 12
SLOW_EXAMPLES = 120

FAST = settings(
    max_examples=FAST_EXAMPLES,
    deadline=None,
    derandomize=True,  # the default suite is reproducible; the slow profile explores
    suppress_health_check=[HealthCheck.function_scoped_fixture, HealthCheck.too_slow],
    database=None,
)
SLOW = settings(
    max_examples=SLOW_EXAMPLES,
    deadline=None,
    suppress_health_check=[HealthCheck.function_scoped_fixture, HealthCheck.too_slow],
    database=None,
)


def profiles(fast: int = FAST_EXAMPLES, slow: int = SLOW_EXAMPLES) -> list:
    """The two profiles as pytest parameters: ``[fast]`` in the default suite, ``[long]`` slow."""
    return [
        pytest.param(settings(parent=FAST, max_examples=fast), id="fast"),
        pytest.param(settings(parent=SLOW, max_examples=slow), id="long", marks=pytest.mark.slow),
    ]


PROFILES = profiles()


def snapshot(folder: Path) -> dict[str, str]:
    """Every file under ``folder`` (relative path -> content hash), hidden ones included."""
    out = {}
    for root, _, files in os.walk(folder):
        for name in files:
            p = Path(root) / name
            out[str(p.relative_to(folder))] = hashlib.sha256(p.read_bytes()).hexdigest()
    return out


def run(argv: Sequence[str], cwd: Path) -> tuple[int, str, str]:
    """``gcmfa argv`` in-process in ``cwd``: (status, stdout, stderr)."""
    out, err = io.StringIO(), io.StringIO()
    here = os.getcwd()
    os.chdir(cwd)
    try:
        with contextlib.redirect_stdout(out), contextlib.redirect_stderr(err):
            status = main([str(a) for a in argv])
    finally:
        os.chdir(here)
    return status, out.getvalue(), err.getvalue()


def _one_error_line(verb: str, err: str, argv) -> str:
    lines = [line for line in err.strip().splitlines() if line.strip()]
    assert "Traceback" not in err, f"{argv}: traceback\n{err}"
    assert len(lines) == 1, f"{argv}: expected one error line, got\n{err}"
    assert lines[0].startswith(f"gcmfa {verb}: error: "), f"{argv}: {lines[0]!r}"
    return lines[0]


def refused(argv: Sequence[str], cwd: Path, *, match: str | None = None) -> str:
    """Assert ``gcmfa argv`` refuses its input cleanly and changes nothing in ``cwd``."""
    before = snapshot(cwd)
    status, _, err = run(argv, cwd)
    assert status == 2, f"{argv}: exit {status} on a hostile input\n{err}"
    line = _one_error_line(str(argv[0]), err, argv)
    assert snapshot(cwd) == before, f"{argv}: files changed or left behind"
    if match is not None:
        assert match in line, f"{argv}: {line!r} does not say {match!r}"
    return line


def refused_or_done(argv: Sequence[str], cwd: Path) -> int:
    """Assert ``gcmfa argv`` either succeeds or refuses cleanly (nothing left on refusal)."""
    before = snapshot(cwd)
    status, _, err = run(argv, cwd)
    assert status in (0, 2), f"{argv}: exit {status}\n{err}"
    if status == 2:
        _one_error_line(str(argv[0]), err, argv)
        assert snapshot(cwd) == before, f"{argv}: files changed or left behind"
    else:
        assert "Traceback" not in err, f"{argv}: traceback on success\n{err}"
    return status
