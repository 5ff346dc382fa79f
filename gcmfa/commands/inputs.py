"""What the commands read from the user, checked in one place: data matrices, numeric flags and
structure flags (output paths: :mod:`gcmfa.atomic`; model files: :mod:`gcmfa.inference.io`; mocap,
sequence and result files: their readers in :mod:`gcmfa.tracking`).

Every check raises :class:`gcmfa.errors.InputError` with a message naming the file or flag, which
the command line prints as one ``error:`` line before any long computation (exit status 2).
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np

from gcmfa.errors import InputError

MIN_ROWS = 20
"""The fewest rows a training matrix may have (LLE's neighbourhoods and k-means need some)."""

MAX_ABS = 1e15
"""The largest magnitude a data value may have: the bound and the updates square the data and sum
N of the squares, which overflows float32 (3.4e38) from about 1e17 and float64 near 1e150."""


def check_matrix(x, source: str, min_rows: int = MIN_ROWS) -> np.ndarray:
    """``x`` as an (N, D) float64 array of finite, real values no larger than :data:`MAX_ABS`."""
    x = np.asarray(x)
    if x.dtype.kind == "c":
        raise InputError(f"{source}: complex values (the model is real-valued)")
    if x.dtype.kind not in "iuf":
        raise InputError(f"{source}: not a numeric array (dtype {x.dtype})")
    x = x.astype(np.float64)
    if x.ndim != 2:
        raise InputError(f"{source}: expected a 2-D array (N, D), got shape {x.shape}")
    if x.shape[1] < 1:
        raise InputError(f"{source}: no columns")
    if x.shape[0] < min_rows:
        raise InputError(f"{source}: too few rows ({x.shape[0]}; need at least {min_rows})")
    if not np.all(np.isfinite(x)):
        bad = int(np.sum(~np.isfinite(x)))
        raise InputError(f"{source}: contains {bad} NaN or infinite values")
    if x.size and np.max(np.abs(x)) > MAX_ABS:
        raise InputError(
            f"{source}: values up to {np.max(np.abs(x)):.3g}; rescale the data (|x| <= {MAX_ABS:g})"
        )
    return x


def load_data(path: str, min_rows: int = MIN_ROWS) -> tuple[np.ndarray, list | None]:
    """Read DATA (.npy, .npz with ``X`` or ``pose``, or .csv) as (N, D) float64, plus the
    ``pose_layout`` of a ``gcmfa data export`` file (or ``None``)."""
    p = Path(path)
    if not p.exists():
        raise FileNotFoundError(f"{path}: no such file")
    if not p.is_file():
        raise InputError(f"{path}: not a file")
    suffix = p.suffix.lower()
    layout = None
    try:
        if suffix == ".npy":
            x = np.load(p, allow_pickle=False)
        elif suffix == ".npz":
            with np.load(p, allow_pickle=False) as npz:
                key = "X" if "X" in npz.files else "pose" if "pose" in npz.files else None
                if key is None:
                    raise InputError(
                        f"{path}: .npz has no array 'X' or 'pose' "
                        f"(found {', '.join(npz.files) or 'nothing'})"
                    )
                x = npz[key]
                if "pose_layout" in npz.files:
                    layout = json.loads(str(npz["pose_layout"]))
        elif suffix == ".csv":
            try:
                x = np.loadtxt(p, delimiter=",", ndmin=2)
            except ValueError:
                x = np.loadtxt(p, delimiter=",", ndmin=2, skiprows=1)  # one header line
        else:
            raise InputError(f"{path}: unknown data format (use .npy, .npz or .csv)")
    except InputError:
        raise
    except (OSError, ValueError, EOFError) as err:
        raise InputError(
            f"{path}: cannot read ({str(err).splitlines()[0] if str(err) else err})"
        ) from None
    except Exception as err:  # zipfile.BadZipFile and friends from truncated files
        raise InputError(f"{path}: cannot read ({type(err).__name__})") from None
    return check_matrix(x, path, min_rows), layout


def validate_structure_args(args, positive_ints: tuple[str, ...]) -> None:
    """Check --components/--latent-dim (both or neither), positive integers and a positive --tol.

    Shared by ``gcmfa fit`` and ``gcmfa compare``.
    """
    if (args.components is None) != (args.latent_dim is None):
        raise InputError("--components and --latent-dim: give both (fixed structure) or neither")
    for name in positive_ints:
        value = getattr(args, name)
        if value is not None and value < 1:
            raise InputError(f"--{name.replace('_', '-')}: must be a positive integer, got {value}")
    check_positive(args.tol, "--tol")
    check_seed(args.seed)


def check_seed(value: int, flag: str = "--seed") -> int:
    """A seed is an integer in [0, 2**32) (NumPy's and JAX's seeds)."""
    if not 0 <= value < 2**32:
        raise InputError(f"{flag}: must be an integer in [0, 2**32), got {value}")
    return value


def check_positive(value: float, flag: str) -> float:
    """A finite, positive number (a rate, a size, a tolerance)."""
    if not (np.isfinite(value) and value > 0):
        raise InputError(f"{flag}: must be a finite positive number, got {value}")
    return value
