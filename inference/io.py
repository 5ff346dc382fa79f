"""Save and load fitted GCMFA models: ``.npz`` arrays plus a JSON header, never pickle.

File layout (``format_version`` 1), one ``.npz`` archive:

- ``header``: a 0-d unicode array holding one JSON object: ``format_version``, ``obs_dim``,
  ``latent_dim``, ``num_components``, ``method``, ``prior`` (a description), ``pose_layout``
  (optional), ``elbo``, ``history`` (a list of JSON records), the ``posterior`` structure
  (optional), and any other JSON-able metadata the caller passes.
- ``params.<field>``: the arrays of :class:`gcmfa.models.types.GCMFAParams`.
- ``posterior.<path>``: the leaves of an optional variational posterior (a nested NamedTuple of
  arrays); the header records each NamedTuple's module and class so :func:`load_model` can rebuild
  it, importing only classes under the ``gcmfa`` package (the file never carries code). If the class
  cannot be found, the posterior comes back as nested dicts.

Arrays keep their dtypes and come back as NumPy arrays, so a round trip is exact.
Writes are atomic (:func:`gcmfa.atomic.atomic_file`).
"""

from __future__ import annotations

import importlib
import json
import os
import zipfile
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from gcmfa.atomic import atomic_file
from gcmfa.errors import InputError
from gcmfa.models.types import GCMFAParams

FORMAT_VERSION = 1
_PARAM_FIELDS = GCMFAParams._fields


@dataclass
class FittedModel:
    """A fitted model as stored on disk.

    Attributes:
      params: the point parameters (posterior means, active components only).
      posterior: the full variational posterior (a nested NamedTuple of arrays), or ``None``.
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


def _flatten_posterior(tree, prefix: str, arrays: dict) -> Any:
    """Store the leaves of a nested NamedTuple under ``prefix``; return its JSON structure."""
    if tree is None:
        return None
    if isinstance(tree, tuple) and hasattr(tree, "_fields"):
        cls = type(tree)
        return {
            "class": [cls.__module__, cls.__qualname__],
            "fields": {
                name: _flatten_posterior(getattr(tree, name), f"{prefix}.{name}", arrays)
                for name in tree._fields
            },
        }
    if isinstance(tree, dict):
        return {
            "class": None,
            "fields": {k: _flatten_posterior(v, f"{prefix}.{k}", arrays) for k, v in tree.items()},
        }
    arrays[prefix] = np.asarray(tree)
    return {"array": prefix}


def _rebuild_posterior(node, arrays) -> Any:
    if node is None:
        return None
    if "array" in node:
        key = node["array"]
        if key not in arrays:
            raise InputError(f"model file: posterior array '{key}' is missing")
        return arrays[key]
    fields = {k: _rebuild_posterior(v, arrays) for k, v in node["fields"].items()}
    cls_path = node.get("class")
    if cls_path:
        module, qualname = cls_path
        if module.split(".")[0] == "gcmfa":  # never import code outside this package
            try:
                cls = importlib.import_module(module)
                for part in qualname.split("."):
                    cls = getattr(cls, part)
                return cls(**fields)
            except (ImportError, AttributeError, TypeError):
                pass
    return fields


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


def load_model(path: str | os.PathLike) -> FittedModel:
    """Read a model written by :func:`save_model`.

    Raises:
      FileNotFoundError: no such file.
      InputError: not a model file, truncated, needs pickles, or another ``format_version``.
    """
    path = Path(path)
    if not path.exists():
        raise FileNotFoundError(f"{path}: no such model file")
    try:
        with np.load(path, allow_pickle=False) as npz:
            arrays = {k: npz[k] for k in npz.files}
    except (OSError, ValueError, zipfile.BadZipFile, EOFError) as err:
        raise InputError(f"{path}: not a readable gcmfa model file ({err})") from None
    if "header" not in arrays:
        raise InputError(f"{path}: not a gcmfa model file (no header)")
    try:
        meta = json.loads(str(arrays.pop("header")))
    except json.JSONDecodeError as err:
        raise InputError(f"{path}: corrupt model header ({err})") from None
    if not isinstance(meta, dict):
        raise InputError(f"{path}: corrupt model header")
    version = meta.get("format_version")
    if version != FORMAT_VERSION:
        raise InputError(
            f"{path}: model format_version {version!r} is not supported (this gcmfa reads "
            f"version {FORMAT_VERSION}); refit the model"
        )
    missing = [f for f in _PARAM_FIELDS if f"params.{f}" not in arrays]
    if missing:
        raise InputError(f"{path}: model file lacks arrays {missing}")
    params = GCMFAParams(*(arrays[f"params.{f}"] for f in _PARAM_FIELDS))
    num_components, latent_dim, obs_dim = (
        meta.get("num_components"),
        meta.get("latent_dim"),
        meta.get("obs_dim"),
    )
    expected = {
        "weights": (num_components,),
        "means": (num_components, obs_dim),
        "loadings": (num_components, obs_dim, latent_dim),
        "centres": (num_components, latent_dim),
        "latent_variances": (num_components, latent_dim),
        "noise_variances": (obs_dim,),
    }
    if params.latent_variances.ndim == 3:  # full latent covariances (post-coordination)
        expected["latent_variances"] = (num_components, latent_dim, latent_dim)
    for name, shape in expected.items():
        if tuple(getattr(params, name).shape) != shape:
            raise InputError(
                f"{path}: array {name} has shape {getattr(params, name).shape}, header says {shape}"
            )
    structure = meta.pop("posterior", None)
    posterior = _rebuild_posterior(structure, arrays) if structure else None
    history = meta.pop("history", []) or []
    return FittedModel(params=params, posterior=posterior, meta=meta, history=history)
