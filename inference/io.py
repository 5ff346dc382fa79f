"""Save and load fitted GCMFA models: ``.npz`` arrays plus a JSON header; no file can run code.

File layout (``format_version`` 2), one ``.npz`` archive:

- ``header``: a 0-d unicode array holding one JSON object: ``format_version``, ``obs_dim``,
  ``latent_dim``, ``num_components``, ``method``, ``prior`` (a description), ``pose_layout``
  (optional), ``elbo``, ``history`` (a list of JSON records), the ``posterior`` structure
  (optional), and any other JSON-able metadata the caller passes.
- ``params.<field>``: the arrays of :class:`gcmfa.models.types.GCMFAParams`.
- ``posterior.<path>``: the leaves of an optional variational posterior, a nested NamedTuple of
  the types in :data:`POSTERIOR_TYPES`. The header names each node's type by its *name* in that
  table (``{"type": "QGamma", "fields": {...}}``), never a module path: the loader builds only
  those types, with exactly their fields, and refuses anything else.

Everything a file holds is checked before it is used (:func:`load_model`): the header's types
and sizes, every array's shape against the header, its dtype (floating point; masks boolean)
and that it is finite, and that the parameters are a valid GCMFA (positive weights summing to
one, positive variances). Any failure is one :class:`gcmfa.errors.InputError` line.

Version 1 files (which named each type by a module path and a class name) are migrated on
load: a node whose module is ``gcmfa.inference.posterior`` and whose class is in the table is
read as that type; any other is refused. Arrays keep their dtypes and come back as NumPy arrays,
so a round trip is exact. Writes are atomic (:func:`gcmfa.atomic.atomic_file`).
"""

from __future__ import annotations

import json
import os
import zipfile
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from gcmfa.atomic import atomic_file
from gcmfa.errors import InputError
from gcmfa.inference.posterior import (
    LocalPosterior,
    Posterior,
    QDirichlet,
    QGamma,
    QGaussian,
    QPoint,
    QRowGaussian,
)
from gcmfa.models.types import GCMFAParams

FORMAT_VERSION = 2
READABLE_VERSIONS = (1, 2)
_PARAM_FIELDS = GCMFAParams._fields
_V1_MODULE = "gcmfa.inference.posterior"

POSTERIOR_TYPES: dict[str, type] = {
    cls.__name__: cls
    for cls in (Posterior, LocalPosterior, QDirichlet, QGamma, QGaussian, QPoint, QRowGaussian)
}
"""The only types a model file's posterior can be built of, by the name the saver writes."""


@dataclass
class FittedModel:
    """A fitted model as stored on disk.

    Attributes:
      params: the point parameters (posterior means, active components only).
      posterior: the full variational posterior (a nested NamedTuple of :data:`POSTERIOR_TYPES`),
        or ``None``.
      meta: the JSON header (format_version, obs_dim, latent_dim, num_components, method, ...).
      history: the model-selection / fit history, a list of JSON-able records.
    """

    params: GCMFAParams
    posterior: Any = None
    meta: dict = field(default_factory=dict)
    history: list = field(default_factory=list)


def _jsonable(value):
    """Convert NumPy scalars/arrays, tuples and slices into plain JSON values."""
    if isinstance(value, dict):
        return {str(k): _jsonable(v) for k, v in value.items()}
    if isinstance(value, slice):
        return [value.start, value.stop]
    if isinstance(value, (list, tuple)):
        return [_jsonable(v) for v in value]
    if isinstance(value, np.generic):
        return value.item()
    if hasattr(value, "shape") and hasattr(value, "dtype"):  # numpy / jax arrays
        return np.asarray(value).tolist()
    return value


# ----------------------------------------------------------------------------- the posterior tree


def _flatten_posterior(tree, prefix: str, arrays: dict) -> Any:
    """Store the leaves of a nested NamedTuple under ``prefix``; return its JSON structure."""
    if tree is None:
        return None
    if isinstance(tree, tuple) and hasattr(tree, "_fields"):
        name = type(tree).__name__
        if POSTERIOR_TYPES.get(name) is not type(tree):
            raise TypeError(f"cannot save a posterior of type {name} (not in POSTERIOR_TYPES)")
        return {
            "type": name,
            "fields": {
                f: _flatten_posterior(getattr(tree, f), f"{prefix}.{f}", arrays)
                for f in tree._fields
            },
        }
    arrays[prefix] = np.asarray(tree)
    return {"array": prefix}


def _checked_array(key, arrays: dict, where: str) -> np.ndarray:
    if not isinstance(key, str) or not key.startswith("posterior.") or key not in arrays:
        raise InputError(f"{where}: posterior array {key!r} is missing")
    a = arrays[key]
    if a.dtype == bool:
        return a
    if not np.issubdtype(a.dtype, np.floating):
        raise InputError(f"{where}: posterior array {key} has dtype {a.dtype}, not floating point")
    if not np.all(np.isfinite(a)):
        raise InputError(f"{where}: posterior array {key} is not finite")
    return a


def _type_name(node: dict, version: int, where: str) -> str:
    """The table name of a node: version 2 writes it; version 1 wrote [module, class]."""
    if version >= 2:
        name = node.get("type")
    else:
        cls = node.get("class")
        ok = isinstance(cls, list) and len(cls) == 2 and cls[0] == _V1_MODULE
        name = cls[1] if ok else None
    if not isinstance(name, str) or name not in POSTERIOR_TYPES:
        raise InputError(f"{where}: posterior type {name!r} is not one this gcmfa builds")
    return name


def _rebuild_posterior(node, arrays: dict, version: int, where: str, depth: int = 0) -> Any:
    """Build the posterior tree from its JSON structure, only from :data:`POSTERIOR_TYPES`."""
    if not isinstance(node, dict) or depth > 4:
        raise InputError(f"{where}: malformed posterior structure")
    if set(node) == {"array"}:
        return _checked_array(node["array"], arrays, where)
    cls = POSTERIOR_TYPES[_type_name(node, version, where)]
    fields = node.get("fields")
    if not isinstance(fields, dict) or set(fields) != set(cls._fields):
        raise InputError(
            f"{where}: posterior {cls.__name__} needs exactly the fields {cls._fields}"
        )
    return cls(
        *(_rebuild_posterior(fields[f], arrays, version, where, depth + 1) for f in cls._fields)
    )


def _check_posterior(post, params: GCMFAParams, where: str) -> None:
    """The shapes of a :class:`Posterior` agree with each other and with the parameters."""
    if not isinstance(post, Posterior):
        raise InputError(f"{where}: the posterior is a {type(post).__name__}, not a Posterior")
    try:
        k, obs_dim, d1 = post.loadings.mean.shape
    except ValueError:
        raise InputError(f"{where}: posterior loadings must be (K, D, d + 1)") from None
    d = d1 - 1
    expected = {
        "weights.concentration": (post.weights.concentration, (k,)),
        "ard_precision": (post.ard_precision.shape, (k, d)),
        "loadings.cov": (post.loadings.cov, (k, obs_dim, d1, d1)),
        "centres.mean": (post.centres.mean, (k, d)),
        "centres.cov": (post.centres.cov, (k, d, d)),
        "latent_precision": (post.latent_precision.shape, (k, d)),
        "active": (post.active, (k,)),
        "active_dims": (post.active_dims, (d,)),
    }
    for name, (array, shape) in expected.items():
        if np.shape(array) != shape:
            raise InputError(f"{where}: posterior {name} has shape {np.shape(array)}, not {shape}")
    noise_shape = np.shape(
        post.noise_precision[0]
    )  # the noise structures: shared, isotropic, per s
    if noise_shape not in ((obs_dim,), (), (k, obs_dim)):
        raise InputError(
            f"{where}: posterior noise_precision has shape {noise_shape}, not ({obs_dim},), () "
            f"or ({k}, {obs_dim})"
        )
    if post.active.dtype != bool or post.active_dims.dtype != bool:
        raise InputError(f"{where}: posterior masks must be boolean")
    compact = (int(post.active.sum()), int(post.active_dims.sum()), obs_dim)
    if compact != (params.num_components, params.latent_dim, params.obs_dim):
        raise InputError(f"{where}: the posterior's active structure {compact} is not the model's")


# ----------------------------------------------------------------------------- the parameters


def _header_size(meta: dict, key: str, where: str) -> int:
    value = meta.get(key)
    if not isinstance(value, int) or isinstance(value, bool) or not 1 <= value <= 100_000:
        raise InputError(f"{where}: header {key} must be a positive integer, got {value!r}")
    return value


def _check_params(arrays: dict, meta: dict, where: str) -> GCMFAParams:
    missing = [f for f in _PARAM_FIELDS if f"params.{f}" not in arrays]
    if missing:
        raise InputError(f"{where}: model file lacks arrays {missing}")
    s, d, obs = (_header_size(meta, k, where) for k in ("num_components", "latent_dim", "obs_dim"))
    params = GCMFAParams(*(arrays[f"params.{f}"] for f in _PARAM_FIELDS))
    expected = {
        "weights": (s,),
        "means": (s, obs),
        "loadings": (s, obs, d),
        "centres": (s, d),
        "latent_variances": (s, d, d) if params.latent_variances.ndim == 3 else (s, d),
        "noise_variances": (s, obs) if params.noise_variances.ndim == 2 else (obs,),
    }
    for name, shape in expected.items():
        a = getattr(params, name)
        if tuple(a.shape) != shape:
            raise InputError(f"{where}: array {name} has shape {a.shape}, header says {shape}")
        if not np.issubdtype(a.dtype, np.floating):
            raise InputError(f"{where}: array {name} has dtype {a.dtype}, not floating point")
        if not np.all(np.isfinite(a)):
            raise InputError(f"{where}: array {name} is not finite")
    w = params.weights.astype(np.float64)
    if np.any(w <= 0) or abs(w.sum() - 1.0) > 1e-3:
        raise InputError(f"{where}: mixing weights must be positive and sum to one")
    if np.any(params.noise_variances <= 0):
        raise InputError(f"{where}: noise variances must be positive")
    lv = params.latent_variances
    diag = np.diagonal(lv, axis1=-2, axis2=-1) if lv.ndim == 3 else lv
    if np.any(diag <= 0):
        raise InputError(f"{where}: latent variances must be positive")
    return params


# ----------------------------------------------------------------------------- save and load


def save_model(path: str | os.PathLike, fitted: FittedModel) -> Path:
    """Write ``fitted`` to ``path`` (a ``.npz`` file), atomically.

    Args:
      path: destination; ``.npz`` is the conventional suffix (kept as given).
      fitted: the model; ``meta`` may hold any JSON-able values (``method``, ``prior``,
        ``pose_layout``, ``elbo``, ...); ``format_version`` and the shape fields are set here.

    Returns:
      The path written.
    """
    params = GCMFAParams(*(np.asarray(getattr(fitted.params, f)) for f in _PARAM_FIELDS))
    arrays = {f"params.{f}": getattr(params, f) for f in _PARAM_FIELDS}
    structure = _flatten_posterior(fitted.posterior, "posterior", arrays)
    header = dict(_jsonable(dict(fitted.meta)))
    header.update(
        format_version=FORMAT_VERSION,
        obs_dim=int(params.means.shape[-1]),
        latent_dim=int(params.centres.shape[-1]),
        num_components=int(params.weights.shape[0]),
        history=_jsonable(list(fitted.history)),
        posterior=structure,
    )
    header.setdefault("method", None)
    header.setdefault("elbo", None)
    arrays["header"] = np.array(json.dumps(header, allow_nan=True))
    path = Path(path)
    with atomic_file(path) as tmp:
        with open(tmp, "wb") as fh:
            np.savez(fh, **arrays)
    return path


def _read_arrays(path: Path) -> dict[str, np.ndarray]:
    try:
        loaded = np.load(path, allow_pickle=False)
        if isinstance(loaded, np.ndarray):  # a .npy file: one array, no header
            raise InputError(f"{path}: not a gcmfa model file (a single array, not an .npz)")
        with loaded as npz:
            return {k: npz[k] for k in npz.files}
    except InputError:
        raise
    except (OSError, ValueError, EOFError, zipfile.BadZipFile, KeyError) as err:
        reason = str(err).splitlines()[0] if str(err) else type(err).__name__
        raise InputError(f"{path}: not a readable gcmfa model file ({reason})") from None


def load_model(path: str | os.PathLike) -> FittedModel:
    """Read and check a model written by :func:`save_model` (module docstring).

    Raises:
      FileNotFoundError: no such file.
      InputError: not a model file, truncated, needs pickles, another ``format_version``, or any
        array or header field that is not what the format says.
    """
    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"{path}: no such model file")
    arrays = _read_arrays(path)
    header = arrays.pop("header", None)
    if header is None or header.dtype.kind != "U" or header.shape != ():
        raise InputError(f"{path}: not a gcmfa model file (no header)")
    try:
        meta = json.loads(str(header))
    except json.JSONDecodeError as err:
        raise InputError(f"{path}: corrupt model header ({err})") from None
    if not isinstance(meta, dict):
        raise InputError(f"{path}: corrupt model header")
    version = meta.get("format_version")
    if version not in READABLE_VERSIONS or isinstance(version, bool):
        raise InputError(
            f"{path}: model format_version {version!r} is not supported (this gcmfa reads "
            f"versions {', '.join(map(str, READABLE_VERSIONS))}); refit the model"
        )
    params = _check_params(arrays, meta, str(path))
    structure = meta.pop("posterior", None)
    posterior = None
    if structure is not None:
        posterior = _rebuild_posterior(structure, arrays, version, str(path))
        _check_posterior(posterior, params, str(path))
    history = meta.pop("history", None) or []
    if not isinstance(history, list):
        raise InputError(f"{path}: header history must be a list")
    return FittedModel(params=params, posterior=posterior, meta=meta, history=history)
