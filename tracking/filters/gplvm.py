"""A Gaussian-process latent variable model (Lawrence 2005) fitted in JAX, for the GPLVM-PF baseline.

Model: the standardised training poses ``Y`` (N, D) have independent GP columns over latent points
``X`` (N, q) with the RBF kernel plus noise,

.. math::
    k(x, x') = \\sigma_f^2 \\exp(-|x - x'|^2 / (2 \\ell^2)) + \\sigma_n^2 \\delta_{xx'},

    -\\log p(Y, X) = \\tfrac{D}{2} \\log|K| + \\tfrac12 \\mathrm{tr}(K^{-1} Y Y^T)
                    + \\tfrac{ND}{2} \\log 2\\pi + \\tfrac12 |X|_F^2 + \\tfrac{Nq}{2}\\log 2\\pi,

with a unit Gaussian prior on X (Lawrence 2005, Eq. 6 with the prior of Sect. 3). X starts at
the PCA projection of Y scaled to unit variance per dimension; X and the log hyper-parameters are
optimised together by SciPy's L-BFGS-B on ``jax.value_and_grad`` in float64. Poses are decoded by
the GP posterior mean ``f(x) = k(x, X) K^{-1} Y``, mapped back to pose units.

The fitted model is cached as ``.npz`` + JSON header (:func:`save_gplvm` / :func:`load_gplvm`),
next to the GCMFA model file (``MODEL.gplvm.npz``); the header records a fingerprint of the
training poses and the latent dimension, so a stale cache is refitted.

References:
  Lawrence (2005), Probabilistic non-linear principal component analysis with Gaussian process
  latent variable models, JMLR 6.
  Tian, Li & Sclaroff (2005), Articulated pose estimation in a learned smooth space of feasible
  solutions, CVPR workshops (the GPLVM particle filter).
"""

from __future__ import annotations

import hashlib
import json
from pathlib import Path
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np
import scipy.optimize

from gcmfa.atomic import atomic_file
from gcmfa.errors import InputError

GPLVM_FORMAT_VERSION = 1
_LOG_2PI = float(np.log(2 * np.pi))


class GPLVM(NamedTuple):
    """A fitted GPLVM (NumPy arrays).

    Attributes:
      latent: (N, q) latent points X.
      log_signal: () log sigma_f^2.
      log_lengthscale: () log ell.
      log_noise: () log sigma_n^2.
      alpha: (N, D) ``K^{-1} Y`` (standardised Y).
      y_mean, y_scale: (D,) pose standardisation (pose = y * scale + mean).
    """

    latent: np.ndarray
    log_signal: np.ndarray
    log_lengthscale: np.ndarray
    log_noise: np.ndarray
    alpha: np.ndarray
    y_mean: np.ndarray
    y_scale: np.ndarray

    @property
    def latent_dim(self) -> int:
        return int(self.latent.shape[1])


def rbf(a, b, log_signal, log_lengthscale):
    """RBF kernel matrix (..., Na, Nb) of points a (Na, q), b (Nb, q)."""
    d2 = jnp.sum((a[:, None, :] - b[None, :, :]) ** 2, axis=-1)
    return jnp.exp(log_signal) * jnp.exp(-0.5 * d2 / jnp.exp(2 * log_lengthscale))


def neg_log_joint(latent, log_signal, log_lengthscale, log_noise, y, jitter=1e-6):
    """``-log p(Y | X) - log p(X)`` of the GPLVM (module docstring), ()."""
    n, dim = y.shape
    k = rbf(latent, latent, log_signal, log_lengthscale)
    k = k + (jnp.exp(log_noise) + jitter) * jnp.eye(n, dtype=y.dtype)
    chol = jnp.linalg.cholesky(k)
    logdet = 2.0 * jnp.sum(jnp.log(jnp.diag(chol)))
    alpha = jax.scipy.linalg.cho_solve((chol, True), y)
    data = 0.5 * dim * logdet + 0.5 * jnp.sum(y * alpha) + 0.5 * n * dim * _LOG_2PI
    prior = 0.5 * jnp.sum(latent**2) + 0.5 * latent.size * _LOG_2PI
    return data + prior


def _standardise(poses):
    y_mean = poses.mean(axis=0)
    y_scale = np.maximum(poses.std(axis=0), 1e-3)
    return (poses - y_mean) / y_scale, y_mean, y_scale


def pca_init(y: np.ndarray, latent_dim: int) -> np.ndarray:
    """PCA projection of standardised Y onto its first q components, unit variance each."""
    yc = y - y.mean(axis=0)
    _, _, vt = np.linalg.svd(yc, full_matrices=False)
    x = yc @ vt[:latent_dim].T
    return x / np.maximum(x.std(axis=0), 1e-9)


def fit_gplvm(poses: np.ndarray, latent_dim: int, max_iter: int = 300, return_trace: bool = False):
    """Fit a GPLVM to training poses by L-BFGS-B (float64, ``jax.value_and_grad``).

    Args:
      poses: (N, D) training poses (N of a few hundred; O(N^3) per iteration).
      latent_dim: q (the GCMFA's d in the Table 6 comparison).
      max_iter: L-BFGS-B iterations.
      return_trace: also return the list of log-joint values ``log p(Y, X)`` per iteration.

    Returns:
      :class:`GPLVM` (and the trace if asked).
    """
    poses = np.asarray(poses, np.float64)
    if poses.ndim != 2 or poses.shape[0] < latent_dim + 2:
        raise InputError(f"GPLVM: need (N, D) poses with N > q + 1, got {poses.shape}")
    if not np.all(np.isfinite(poses)):
        raise InputError("GPLVM: training poses contain NaN or inf")
    y, y_mean, y_scale = _standardise(poses)
    n, _ = y.shape
    x0 = pca_init(y, latent_dim)
    theta0 = np.concatenate([x0.ravel(), [0.0, 0.0, np.log(0.1)]])

    with jax.enable_x64(True):
        yj = jnp.asarray(y, jnp.float64)

        def objective(theta):
            x = theta[: n * latent_dim].reshape(n, latent_dim)
            ls, ll, ln = theta[-3], theta[-2], theta[-1]
            return neg_log_joint(x, ls, ll, ln, yj)

        vg = jax.jit(jax.value_and_grad(objective))

        last = {}

        def fun(theta):
            v, g = vg(jnp.asarray(theta, jnp.float64))
            last["value"] = float(v)
            return float(v), np.asarray(g, np.float64)

        trace = [-fun(theta0)[0]]
        # the callback runs after each accepted iterate, whose value fun() computed last
        res = scipy.optimize.minimize(
            fun,
            theta0,
            jac=True,
            method="L-BFGS-B",
            options={"maxiter": max_iter},
            callback=lambda th: trace.append(-last["value"]),
        )
        theta = res.x
        x = theta[: n * latent_dim].reshape(n, latent_dim)
        ls, ll, ln = theta[-3], theta[-2], theta[-1]
        k = np.asarray(rbf(jnp.asarray(x), jnp.asarray(x), ls, ll)) + (np.exp(ln) + 1e-6) * np.eye(
            n
        )
        alpha = np.linalg.solve(k, y)
    model = GPLVM(x, np.asarray(ls), np.asarray(ll), np.asarray(ln), alpha, y_mean, y_scale)
    return (model, trace) if return_trace else model


def decode(model: GPLVM, x: jax.Array) -> jax.Array:
    """GP posterior mean pose of latent points x (..., q) -> (..., D); jit/vmap-able."""
    dtype = x.dtype
    lat = jnp.asarray(model.latent, dtype)
    flat = x.reshape(-1, x.shape[-1])
    k = rbf(
        flat, lat, jnp.asarray(model.log_signal, dtype), jnp.asarray(model.log_lengthscale, dtype)
    )
    y = k @ jnp.asarray(model.alpha, dtype)
    pose = y * jnp.asarray(model.y_scale, dtype) + jnp.asarray(model.y_mean, dtype)
    return pose.reshape(*x.shape[:-1], pose.shape[-1])


def gplvm_cache_path(model_path) -> Path:
    """``MODEL.gplvm.npz`` next to ``MODEL.npz``."""
    p = Path(model_path)
    return p.with_name(p.stem + ".gplvm.npz")


def poses_fingerprint(poses: np.ndarray) -> str:
    """A short hash of the training poses (to detect a stale cache)."""
    return hashlib.sha256(
        np.ascontiguousarray(np.asarray(poses, np.float64)).tobytes()
    ).hexdigest()[:16]


def save_gplvm(path, model: GPLVM, meta: dict | None = None) -> None:
    """Write the GPLVM as ``.npz`` + JSON header (atomic, no pickle)."""
    header = {
        "format": "gcmfa-gplvm",
        "format_version": GPLVM_FORMAT_VERSION,
        "latent_dim": model.latent_dim,
        **(meta or {}),
    }
    with atomic_file(path) as tmp:
        np.savez(tmp, header=np.asarray(json.dumps(header)), **model._asdict())


def load_gplvm(path) -> tuple[GPLVM, dict]:
    """Read a cached GPLVM; returns (model, header).

    Raises:
      InputError: unreadable, another format or version, or missing arrays.
    """
    try:
        with np.load(path, allow_pickle=False) as z:
            arrays = {k: z[k] for k in z.files}
        header = json.loads(str(arrays.pop("header")))
    except FileNotFoundError:
        raise InputError(f"{path}: no such GPLVM file") from None
    except (OSError, ValueError, KeyError, EOFError) as err:
        raise InputError(f"{path}: not a GPLVM file ({err})") from err
    if (
        header.get("format") != "gcmfa-gplvm"
        or header.get("format_version") != GPLVM_FORMAT_VERSION
    ):
        raise InputError(f"{path}: not a GPLVM file of format version {GPLVM_FORMAT_VERSION}")
    try:
        return GPLVM(**{f: arrays[f] for f in GPLVM._fields}), header
    except KeyError as err:
        raise InputError(f"{path}: missing array {err}") from err


def fit_or_load_gplvm(path, poses: np.ndarray, latent_dim: int, max_iter: int = 300) -> GPLVM:
    """Load the cache at ``path`` if it matches (same poses, same q), else fit and write it."""
    fp = poses_fingerprint(poses)
    try:
        model, header = load_gplvm(path)
        if header.get("poses_fingerprint") == fp and model.latent_dim == latent_dim:
            return model
    except InputError:
        pass
    model = fit_gplvm(poses, latent_dim, max_iter=max_iter)
    save_gplvm(path, model, {"poses_fingerprint": fp, "num_points": int(len(poses))})
    return model
