"""Write outputs all-or-nothing, and never over what the user made.

- :func:`atomic_file` / :func:`atomic_dir`: a failed command never leaves a half-written file or
  folder; what is written gets the user's umask (``tempfile`` makes 0600 files and 0700 folders).
- :func:`check_output_file` / :func:`check_output_dir`: called before any long work, they refuse
  an output path that is a folder where a file is wanted (or the reverse), that cannot be
  written, or that exists: a file is replaced only with ``--force``; a non-empty folder only with
  ``--force`` *and* if it holds the :data:`MARKER` file that the same command wrote there, so
  ``--out .`` or ``--out ~`` can never be wiped.
"""

from __future__ import annotations

import contextlib
import json
import os
import shutil
import tempfile
from collections.abc import Iterator
from pathlib import Path

from gcmfa.errors import InputError

MARKER = ".gcmfa-output.json"
"""The file gcmfa writes into every output folder: ``{"command": ...}``, the command that made it."""


def _umask() -> int:
    mask = os.umask(0)
    os.umask(mask)
    return mask


def _publish(tmp: Path, folder: bool) -> None:
    """Give a temporary file or folder the mode an ordinary ``open`` / ``mkdir`` would have."""
    os.chmod(tmp, (0o777 if folder else 0o666) & ~_umask())


def _writable_parent(path: Path) -> None:
    parent = path.absolute().parent
    while not parent.exists():
        parent = parent.parent
    if not parent.is_dir():
        raise InputError(f"{path}: {parent} is not a folder")
    if not os.access(parent, os.W_OK | os.X_OK):
        raise InputError(f"{path}: cannot write in {parent} (permission denied)")


def check_output_file(path: str | os.PathLike, *, force: bool = False) -> Path:
    """Refuse an output file that cannot be (over)written; returns ``path`` as a Path.

    Raises:
      InputError: ``path`` is a folder, exists (without ``force``), or its folder is not
        writable.
    """
    path = Path(path)
    if path.is_dir():
        raise InputError(f"{path}: is a folder; give a file name")
    if path.exists() and not force:
        raise InputError(f"{path}: exists; pass --force to replace it")
    if path.exists() and not os.access(path, os.W_OK):
        raise InputError(f"{path}: cannot replace it (permission denied)")
    _writable_parent(path)
    return path


def output_owner(path: str | os.PathLike) -> str | None:
    """The command that wrote the output folder ``path`` (its :data:`MARKER`), or ``None``."""
    marker = Path(path) / MARKER
    try:
        owner = json.loads(marker.read_text()).get("command")
    except (OSError, ValueError, AttributeError):
        return None
    return owner if isinstance(owner, str) else None


def check_output_dir(path: str | os.PathLike, *, command: str, force: bool = False) -> Path:
    """Refuse an output folder that is not new, empty, or an earlier output of ``command``.

    Raises:
      InputError: ``path`` is a file; a non-empty folder that ``gcmfa command`` did not write;
        an earlier output of it without ``force``; or not writable.
    """
    path = Path(path)
    if path.exists() and not path.is_dir():
        raise InputError(f"{path}: exists and is not a folder")
    if path.is_dir() and any(path.iterdir()):
        if output_owner(path) != command:
            raise InputError(
                f"{path}: a folder with files that gcmfa {command} did not write; give a new "
                "--out (nothing was changed)"
            )
        if not force:
            raise InputError(f"{path}: holds an earlier gcmfa {command} output; pass --force")
    _writable_parent(path / "x")
    return path


def mark_output_dir(path: str | os.PathLike, command: str) -> Path:
    """Create the output folder ``path`` (if needed) and write its :data:`MARKER`."""
    path = Path(path)
    path.mkdir(parents=True, exist_ok=True)
    (path / MARKER).write_text(json.dumps({"command": command}))
    return path


@contextlib.contextmanager
def atomic_file(path: str | os.PathLike, suffix: str | None = None) -> Iterator[Path]:
    """Yield a temporary path next to ``path``; move it onto ``path`` only if the block succeeds.

    Args:
      path: the final file.
      suffix: suffix of the temporary file (defaults to ``path``'s, so that e.g. ``np.savez``
        does not append another ``.npz``).
    """
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(
        dir=path.parent,
        prefix=f".{path.name}.",
        suffix=suffix if suffix is not None else path.suffix,
    )
    os.close(fd)
    tmp = Path(tmp)
    try:
        yield tmp
        _publish(tmp, folder=False)
        os.replace(tmp, path)
    finally:
        if tmp.exists():
            tmp.unlink()


@contextlib.contextmanager
def atomic_dir(
    path: str | os.PathLike, *, command: str, force: bool = False
) -> Iterator[Path]:
    """Yield a temporary folder next to ``path``; it replaces ``path`` only if the block succeeds.

    ``path`` is checked first (:func:`check_output_dir`): only a new or empty folder, or with
    ``force`` an earlier output of the same ``command``, is ever replaced. The new folder holds the
    :data:`MARKER` of ``command``.
    """
    path = check_output_dir(path, command=command, force=force)
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = Path(tempfile.mkdtemp(dir=path.parent, prefix=f".{path.name}."))
    try:
        mark_output_dir(tmp, command)
        yield tmp
        _publish(tmp, folder=True)
        if path.exists():
            check_output_dir(path, command=command, force=force)  # unchanged since the start?
            shutil.rmtree(path)
        os.replace(tmp, path)
    finally:
        if tmp.exists():
            shutil.rmtree(tmp)
