"""The two checks every ``.npz`` reader of :mod:`gcmfa.tracking` builds on, and the bounds of
what those files may hold.

:func:`read_npz` reads every array of an ``.npz`` without unpickling anything and turns every way
the file can be damaged into one :class:`~gcmfa.errors.InputError`; :func:`check_array` checks one
array's dtype, shape (tied across the arrays of a file), finiteness and range. The readers of the
ground truth (:mod:`gcmfa.tracking.observe.sequence`), tracking results
(:mod:`gcmfa.tracking.evaluate`), training clips and tracking priors
(:mod:`gcmfa.tracking.filters.prior_checks`) declare their arrays with them.
"""

from __future__ import annotations

import math
import os
import zipfile
from pathlib import Path

import numpy as np

from gcmfa.errors import InputError

#: The largest world coordinate (mm) and angle (rad) a file may hold: 10 km, and 10^4 rad.
#: Nothing physical comes near; beyond them squares and sums overflow float32 in the trackers.
MAX_WORLD_MM = 1e7
MAX_ANGLE_RAD = 1e4
#: The most frames a sequence or a result may have (``%06d`` frame numbers; 4.6 hours at 60 Hz).
MAX_FRAMES = 1_000_000
#: The most uncompressed bytes an ``.npz`` reader accepts.
MAX_NPZ_BYTES = 2**30


def read_npz(path: str | os.PathLike, what: str = "file") -> dict[str, np.ndarray]:
    """Every array of an ``.npz`` file, never unpickling anything.

    Each member's ``.npy`` header is read before its data: an object (pickle) array, an unknown
    ``.npy`` version or more than :data:`MAX_NPZ_BYTES` in all is refused without reading data.
    Zip members that are not ``.npy`` files are ignored.

    Args:
      path: the file; what: its kind for messages (``"result file"``, ...).

    Raises:
      InputError: no such file, not a file, or not a readable ``.npz`` (not a zip archive,
        truncated, a damaged member, pickled objects, too large).
    """
    path = Path(path)
    if not path.exists():
        raise InputError(f"{path}: no such {what}")
    if not path.is_file():
        raise InputError(f"{path}: not a file (expected a {what}, an .npz)")
    arrays, total = {}, 0
    try:
        with zipfile.ZipFile(path) as zf:
            for info in zf.infolist():
                if not info.filename.endswith(".npy"):
                    continue
                key = info.filename[: -len(".npy")]
                with zf.open(info) as f:
                    version = np.lib.format.read_magic(f)
                    if version == (1, 0):
                        shape, _, dtype = np.lib.format.read_array_header_1_0(f)
                    elif version == (2, 0):
                        shape, _, dtype = np.lib.format.read_array_header_2_0(f)
                    else:
                        raise InputError(f"{path}: array {key!r} has .npy version {version}")
                    if dtype.hasobject:
                        raise InputError(
                            f"{path}: array {key!r} holds Python objects (pickles are never loaded)"
                        )
                    total += math.prod(shape) * dtype.itemsize
                    if total > MAX_NPZ_BYTES:
                        raise InputError(f"{path}: more than {MAX_NPZ_BYTES} bytes of arrays")
                with zf.open(info) as f:
                    arrays[key] = np.lib.format.read_array(f, allow_pickle=False)
    except InputError:
        raise
    except Exception as err:  # BadZipFile, zlib.error, EOFError, ValueError, ...: damaged bytes
        reason = str(err).splitlines()[0] if str(err).strip() else type(err).__name__
        raise InputError(f"{path}: cannot read this {what} ({reason})") from None
    return arrays


_KINDS = {
    "real": ("fiu", "a real number array"),
    "int": ("iu", "an integer array"),
    "bool": ("b", "a boolean array"),
    "str": ("US", "a string array"),
}


def check_array(
    a,
    name: str,
    where: str,
    *,
    kind: str = "real",
    shape: tuple = (),
    dims: dict | None = None,
    finite: bool = True,
    allow_nan: bool = False,
    bound: float | None = None,
    low: float | None = None,
    high: float | None = None,
) -> np.ndarray:
    """Check one array read from a file and return it converted (float64 / int64 / bool / str).

    Args:
      a: the array; name: its key; where: the file (for messages).
      kind: ``"real"`` (integer or floating; booleans, complex, strings refused), ``"int"``,
        ``"bool"`` or ``"str"``.
      shape: the expected shape; an entry is an int or a name (``"T"``) bound through ``dims``,
        so that arrays of one file agree (``dims`` is updated with the names bound here).
      finite: refuse NaN and infinities (``allow_nan``: refuse only infinities).
      bound: refuse ``|x| > bound``; low, high: refuse ``x < low`` / ``x > high``.

    Raises:
      InputError: ``where: 'name' ...`` saying what is wrong.
    """
    dims = {} if dims is None else dims
    a = np.asarray(a)
    kinds, desc = _KINDS[kind]
    if a.dtype.kind not in kinds:
        raise InputError(f"{where}: {name!r} must be {desc}, got dtype {a.dtype}")
    want = (
        "(" + ", ".join(str(dims.get(s, s)) for s in shape) + ("," if len(shape) == 1 else "") + ")"
    )
    if a.ndim != len(shape):
        raise InputError(f"{where}: {name!r} must have shape {want}, got {a.shape}")
    for s, n in zip(shape, a.shape, strict=True):
        expected = dims.get(s, s) if isinstance(s, str) else s
        if isinstance(expected, int) and n != expected:
            raise InputError(f"{where}: {name!r} must have shape {want}, got {a.shape}")
    for s, n in zip(shape, a.shape, strict=True):
        if isinstance(s, str):
            dims[s] = n
    if kind in ("str", "bool"):
        return a
    if kind == "int":
        if a.size and (a.min() < -(2**62) or a.max() > 2**62):
            raise InputError(f"{where}: {name!r} holds integers out of range")
        out = a.astype(np.int64)
    else:
        with np.errstate(over="ignore"):  # a longdouble beyond float64: inf, refused below
            out = a.astype(np.float64)
        bad = np.isinf(out) if allow_nan else ~np.isfinite(out)
        if finite and bad.any():
            what = "infinite" if allow_nan else "NaN or infinite"
            raise InputError(f"{where}: {name!r} holds {int(bad.sum())} {what} values")
    with np.errstate(invalid="ignore"):
        if bound is not None and np.any(np.abs(out) > bound):
            raise InputError(f"{where}: {name!r} holds values beyond +-{bound:g}")
        if low is not None and np.any(out < low):
            raise InputError(f"{where}: {name!r} holds values below {low:g}")
        if high is not None and np.any(out > high):
            raise InputError(f"{where}: {name!r} holds values above {high:g}")
    return out
