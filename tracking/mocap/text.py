"""Reading a mocap text file (BVH, ASF, AMC, URDF) with a one-line error, and the value checks
every reader shares.

The files are read as latin-1: it decodes every byte, so a stray non-ASCII byte (in a comment or
a name) never stops a read, and the numbers and keywords are ASCII either way.

Every number a reader takes from a file goes through :func:`number` (one token) or
:func:`check_values` (a block of frames): it must be finite and no larger than :data:`MAX_ABS` in
magnitude, so that nothing downstream (forward kinematics, squared distances) overflows or turns
into NaN; a frame duration must lie in [:data:`MIN_FRAME_TIME`, :data:`MAX_FRAME_TIME`].
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from gcmfa.errors import InputError

MAX_ABS = 1e6
"""The largest magnitude of a number in a mocap file (file units: cm, inches/L, m, degrees,
radians). The shipped clips stay below 2e3; 1e6 cm is 10 km."""
MIN_FRAME_TIME = 1e-3
"""Shortest frame duration (s) a clip may declare: 1000 Hz."""
MAX_FRAME_TIME = 1.0
"""Longest frame duration (s) a clip may declare: 1 Hz."""


def read_text(path: Path) -> str:
    """The file's text; InputError ``"<path>: cannot read (<reason>)"`` when it cannot be read."""
    try:
        return path.read_text(encoding="latin-1")
    except OSError as err:
        raise InputError(f"{path}: cannot read ({err.strerror or type(err).__name__})") from err


def number(token: str, what: str, where: str) -> float:
    """``token`` as a finite float of magnitude <= :data:`MAX_ABS`; InputError naming ``what``."""
    try:
        value = float(token)
    except (TypeError, ValueError):
        raise InputError(f"{where}: {what}: {str(token)[:40]!r} is not a number") from None
    if not np.isfinite(value) or abs(value) > MAX_ABS:
        raise InputError(f"{where}: {what}: {value:g} is not finite or exceeds {MAX_ABS:g}")
    return value


def check_values(values: np.ndarray, where: str, what: str = "", first: int = 0) -> None:
    """Every row (a frame) of ``values`` finite and no larger than :data:`MAX_ABS` in magnitude.

    ``first`` is the number of the first row in the messages (0 for BVH/DeepMimic, 1 for AMC).
    """
    ok = np.isfinite(values) & (np.abs(values) <= MAX_ABS)
    if not np.all(ok):
        t = int(np.nonzero(~ok.reshape(ok.shape[0], -1).all(axis=1))[0][0])
        bad = values.reshape(values.shape[0], -1)[t][~ok.reshape(ok.shape[0], -1)[t]][0]
        kind = (
            "NaN or infinite values"
            if not np.isfinite(bad)
            else f"a value {bad:g} beyond {MAX_ABS:g}"
        )
        raise InputError(f"{where}: frame {t + first} has {kind}{f' ({what})' if what else ''}")


def check_frame_time(seconds: float, where: str) -> float:
    """A frame duration within [:data:`MIN_FRAME_TIME`, :data:`MAX_FRAME_TIME`] seconds."""
    if not (np.isfinite(seconds) and MIN_FRAME_TIME <= seconds <= MAX_FRAME_TIME):
        raise InputError(
            f"{where}: frame time {seconds:g} s is out of range "
            f"({MIN_FRAME_TIME:g} to {MAX_FRAME_TIME:g} s, i.e. 1 to 1000 Hz)"
        )
    return seconds


def check_count(k: int, limit: int, what: str, where: str) -> None:
    """At most ``limit`` items of ``what`` (joints, bones, nesting depth) in one file."""
    if k > limit:
        raise InputError(f"{where}: more than {limit} {what} (not a human skeleton)")
