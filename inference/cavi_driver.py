"""The CAVI driver: a starting state from initial local factors, and sweeps until F converges.

:func:`init_state` builds the global factors from given q(s_n), q(g_n) (LLE/PCA coordinates and
k-means responsibilities, paper Appendix) by M-steps; :func:`fit_cavi` applies the jitted sweep
:func:`gcmfa.inference.cavi.cavi_step` until the relative change of F is below ``tol``, with a
tqdm bar and the per-sweep trace of F, and warns (:class:`ConvergenceWarning`) when it stops at
``max_iter`` (scikit-learn's mixtures do the same).
"""

from __future__ import annotations

import sys
import warnings

import jax
import jax.numpy as jnp
import numpy as np
from jax import Array
from tqdm.auto import tqdm

from gcmfa.inference.cavi import cavi_step, check_shapes, m_step
from gcmfa.inference.elbo import elbo_terms
from gcmfa.inference.expectations import broadcast_prior, masked_local
from gcmfa.inference.posterior import (
    CAVIState,
    LocalPosterior,
    Posterior,
    QDirichlet,
    QGamma,
    QGaussian,
    QPoint,
    QRowGaussian,
)
from gcmfa.models.priors import GCMFAPrior, check_conjugate
from gcmfa.models.types import GCMFAConfig

__all__ = ["ConvergenceWarning", "fit_cavi", "init_state"]


class ConvergenceWarning(UserWarning):
    """CAVI stopped at ``max_iter`` before the relative change of F fell below ``tol``."""


def _cast_prior(prior: GCMFAPrior, dtype) -> GCMFAPrior:
    return jax.tree.map(lambda v: jnp.asarray(v, dtype), prior)


def init_state(
    data: Array,
    config: GCMFAConfig,
    prior: GCMFAPrior,
    resp: Array,
    latent_mean: Array,
    *,
    latent_cov: Array | None = None,
    active: Array | None = None,
    active_dims: Array | None = None,
    dtype=jnp.float32,
    num_m_steps: int = 2,
) -> CAVIState:
    """A CAVI state from initial local factors (e.g. LLE/PCA coordinates and k-means responsibilities).

    The global factors are built from the given q(s_n), q(g_n) by ``num_m_steps`` M-steps (the
    first starts from $q(\\kappa_s)$ at the responsibility-weighted mean of $m_n$, zero loadings and
    $E[\\psi_i] = 1/\\mathrm{var}(x_i)$). The local factors are kept as given, so the first
    :func:`cavi_step` starts with them.

    Args:
      data: (N, D).
      config: capacity K, d and D.
      prior: conjugate priors.
      resp: (N, K) initial responsibilities (renormalised over the active components).
      latent_mean: (N, d) initial latent means (unit variance scale, Appendix).
      latent_cov: (N, d, d) or None for $10^{-2} I$.
      active: (K,) bool, default all; active_dims: (d,) bool, default all.
      dtype: float dtype of the state.
      num_m_steps: M-steps used to build the global factors.
    """
    check_conjugate(prior)
    x = jnp.asarray(data, dtype)
    prior = _cast_prior(prior, dtype)
    k, d, obs_dim = config.num_components, config.latent_dim, config.obs_dim
    n = x.shape[0]
    if x.shape != (n, obs_dim):
        raise ValueError(f"data must have shape (N, {obs_dim}), got {x.shape}")
    active = jnp.ones((k,), bool) if active is None else jnp.asarray(active, bool)
    active_dims = jnp.ones((d,), bool) if active_dims is None else jnp.asarray(active_dims, bool)
    resp = jnp.where(active[None], jnp.asarray(resp, dtype), 0.0)
    if resp.shape != (n, k) or latent_mean.shape != (n, d):
        raise ValueError(
            f"resp must be (N, K) = ({n}, {k}) and latent_mean (N, d) = ({n}, {d}), got "
            f"{resp.shape} and {latent_mean.shape}"
        )
    row = jnp.sum(resp, axis=-1, keepdims=True)
    uniform = active.astype(dtype)[None] / jnp.sum(active)
    resp = jnp.where(row > 0, resp / jnp.where(row > 0, row, 1.0), uniform)
    if latent_cov is None:
        latent_cov = jnp.broadcast_to(1e-2 * jnp.eye(d, dtype=dtype), (n, d, d))
    local = LocalPosterior(resp, jnp.asarray(latent_mean, dtype), jnp.asarray(latent_cov, dtype))

    pv = broadcast_prior(prior, k, d, obs_dim, dtype)
    count = jnp.sum(local.resp, axis=0)
    kappa0 = (local.resp.T @ local.latent_mean) / jnp.maximum(count, 1e-12)[:, None]
    var = jnp.maximum(jnp.var(x, axis=0), jnp.finfo(dtype).tiny)
    if prior.noise_precision is None:
        noise = QPoint(1.0 / var)
    else:  # E[psi] = 1 / var(x) in the noise structure's shape (mean variance if isotropic)
        shape = pv.psi_a + 0.5 * n
        var = jnp.mean(var) if shape.ndim == 0 else var
        noise = QGamma(shape, shape * var)
    posterior = Posterior(
        weights=QDirichlet(pv.u),
        ard_precision=QGamma(pv.ard_a, pv.ard_b),
        loadings=QRowGaussian(
            jnp.zeros((k, obs_dim, d + 1), dtype), jnp.zeros((k, obs_dim, d + 1, d + 1), dtype)
        ),
        centres=QGaussian(kappa0, jnp.zeros((k, d, d), dtype)),
        latent_precision=QGamma(pv.tau_a, pv.tau_b),
        noise_precision=noise,
        active=active,
        active_dims=active_dims,
    )
    local = masked_local(local, posterior)
    for _ in range(max(num_m_steps, 1)):
        posterior = m_step(posterior, local, x, prior)
    f = elbo_terms(posterior, local, x, prior).total()
    return CAVIState(posterior, local, f, jnp.zeros((), jnp.int32))


def _cast_state(state: CAVIState, dtype) -> CAVIState:
    def cast(v):
        v = jnp.asarray(v)
        return v.astype(dtype) if jnp.issubdtype(v.dtype, jnp.floating) else v

    return jax.tree.map(cast, state)


def fit_cavi(
    data: Array,
    config: GCMFAConfig,
    prior: GCMFAPrior,
    init: CAVIState | LocalPosterior | tuple[Array, Array],
    *,
    max_iter: int = 500,
    tol: float = 1e-6,
    dtype=jnp.float32,
    noise: str = "diagonal",
    progress: bool = True,
) -> tuple[CAVIState, np.ndarray]:
    """Run CAVI sweeps until the relative change of F is below ``tol`` (or ``max_iter``).

    Args:
      data: (N, D) observations.
      config: capacity K = ``num_components``, d = ``latent_dim`` (d_max) and D.
      prior: conjugate priors (``NotImplementedError`` otherwise, see
        :func:`gcmfa.models.priors.check_conjugate`).
      init: a :class:`CAVIState` (continue from it, e.g. after a split: its ``elbo`` is
        recomputed), a :class:`LocalPosterior`, or a tuple ``(resp (N, K), latent_mean (N, d))``
        passed to :func:`init_state` (all components and dimensions active).
      max_iter: maximum number of sweeps.
      tol: convergence when $|F_t - F_{t-1}| \\le \\mathrm{tol} \\cdot |F_t|$.
      dtype: float32 (default) or float64 (needs ``jax_enable_x64``).
      progress: show a tqdm bar on stderr.

    Returns:
      ``(state, elbo_trace)``: the final :class:`CAVIState` and F at the initial state followed by F
      after every sweep, a float64 NumPy array of length ``iterations + 1``.

    Warns:
      ConvergenceWarning: when ``max_iter`` sweeps did not converge.
    """
    check_conjugate(prior)
    x = jnp.asarray(data, dtype)
    prior = _cast_prior(prior, dtype)
    if isinstance(init, CAVIState):
        state = _cast_state(init, dtype)
        state = state._replace(elbo=elbo_terms(state.posterior, state.local, x, prior).total())
    elif isinstance(init, LocalPosterior):
        state = init_state(
            x, config, prior, init.resp, init.latent_mean, latent_cov=init.latent_cov, dtype=dtype
        )
    else:
        resp, latent_mean = init
        state = init_state(x, config, prior, resp, latent_mean, dtype=dtype)
    check_shapes(state.posterior, x, config)

    trace = [float(state.elbo)]
    converged = False
    with tqdm(total=max_iter, file=sys.stderr, disable=not progress, desc="CAVI") as bar:
        for _ in range(max_iter):
            state, _info = cavi_step(state, x, prior, config)
            f = float(state.elbo)
            prev = trace[-1]
            trace.append(f)
            bar.update(1)
            bar.set_postfix(F=f"{f:.6g}")
            if not np.isfinite(f):
                warnings.warn(
                    f"CAVI: the bound became {f} at sweep {len(trace) - 1}",
                    ConvergenceWarning,
                    stacklevel=2,
                )
                break
            if abs(f - prev) <= tol * abs(f):
                converged = True
                break
    if not converged and np.isfinite(trace[-1]):
        warnings.warn(
            f"CAVI did not converge in {max_iter} sweeps (last relative change "
            f"{abs(trace[-1] - trace[-2]) / abs(trace[-1]):.3g} > tol={tol:g})",
            ConvergenceWarning,
            stacklevel=2,
        )
    return state, np.asarray(trace, dtype=np.float64)
