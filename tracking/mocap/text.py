"""Reading a mocap text file (BVH, ASF, AMC, URDF) with a one-line error.

The files are read as latin-1: it decodes every byte, so a stray non-ASCII byte (in a comment or
a name) never stops a read, and the numbers and keywords are ASCII either way.
"""

from __future__ import annotations

from pathlib import Path

from gcmfa.errors import InputError


def read_text(path: Path) -> str:
    """The file's text; InputError ``"<path>: cannot read (<reason>)"`` when it cannot be read."""
    try:
        return path.read_text(encoding="latin-1")
    except OSError as err:
        raise InputError(f"{path}: cannot read ({err.strerror})") from err
