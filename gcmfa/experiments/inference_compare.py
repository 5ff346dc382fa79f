"""CAVI against NumPyro SVI (both guides) on the same data and structure: bounds and wall-clock.

Used by ``gcmfa compare``, ``bench/inference_compare.py`` and ``notebooks/inference_comparison.py``.

What is compared, and how (all in one process, so the ratios are meaningful on a shared machine):

- **CAVI**: :func:`gcmfa.inference.cavi.cavi_step` from a common start (:func:`gcmfa.inference.svi.
  cavi_start`: PCA/LLE coordinates, k-means responsibilities, two M-steps), timed per sweep after
  one compiling call; stops when the relative change of F is below ``tol``.
- **The Monte Carlo ELBO of the meanfield guide at CAVI's fitted parameters**, with its SE over
  keys: it must equal F (the agreement test checks this).
- **SVI, meanfield guide** (CAVI's family, bound F) from the same start, and **SVI, AutoNormal**
  centred on the same start's means (a collapsed bound: a different objective, so its ELBO is not
  comparable to F term by term). Final values are precise Monte Carlo ELBOs of each guide.
- **Time to a common ELBO**: the target is the lowest of the final values (every method reaches it);
  a method reaches it at the first sweep (CAVI) or the first step whose running mean of the
  single-particle ELBO estimates (window ``smooth``) is at or above it. Compilation is excluded for
  every method.
"""

from __future__ import annotations

import time

import jax
import jax.numpy as jnp
import numpy as np

from gcmfa.inference import guide_params, guides, svi
from gcmfa.inference.cavi import cavi_step
from gcmfa.models.priors import GCMFAPrior, default_prior
from gcmfa.models.types import GCMFAConfig


def run_cavi_timed(x, config, prior, start, *, max_iter: int = 500, tol: float = 1e-6):
    """CAVI sweeps from ``start`` with wall-clock per sweep (compilation excluded).

    Returns:
      ``(state, elbo (T+1,), seconds (T+1,))`` with F and the time at the start and after each
      sweep.
    """
    warm, _ = cavi_step(start, x, prior, config)  # compile
    warm.elbo.block_until_ready()
    state = start
    elbos, times = [float(state.elbo)], [0.0]
    t0 = time.perf_counter()
    for _ in range(max_iter):
        state, _ = cavi_step(state, x, prior, config)
        f = float(state.elbo)
        elbos.append(f)
        times.append(time.perf_counter() - t0)
        if not np.isfinite(f) or abs(f - elbos[-2]) <= tol * abs(f):
            break
    return state, np.asarray(elbos), np.asarray(times)


def _running_mean(v: np.ndarray, window: int) -> np.ndarray:
    window = max(1, min(window, v.size))
    c = np.cumsum(np.concatenate([[0.0], v]))
    out = np.empty_like(v)
    out[window - 1 :] = (c[window:] - c[:-window]) / window
    out[: window - 1] = -np.inf  # not enough steps for a mean yet
    return out


def time_to_reach(elbo: np.ndarray, seconds: np.ndarray, target: float) -> float | None:
    """First time at which ``elbo`` is at or above ``target`` (``None`` if never)."""
    hit = np.flatnonzero(np.asarray(elbo) >= target)
    return float(seconds[hit[0]]) if hit.size else None


def _thin(t: np.ndarray, v: np.ndarray, max_points: int = 200) -> dict:
    step = max(1, int(np.ceil(t.size / max_points)))
    idx = np.unique(np.concatenate([np.arange(0, t.size, step), [t.size - 1]]))
    finite = np.isfinite(v[idx])
    return {"seconds": t[idx][finite].tolist(), "elbo": v[idx][finite].tolist()}


def compare(
    x,
    config: GCMFAConfig,
    prior: GCMFAPrior | None = None,
    *,
    steps: int = 2000,
    lr: float = 0.01,
    seed: int = 0,
    init: str = "pca",
    max_iter: int = 500,
    tol: float = 1e-6,
    num_particles: int = 50,
    num_keys: int = 5,
    smooth: int = 50,
    guides: tuple[str, ...] = guides.GUIDES,
    dtype=jnp.float64,
) -> dict:
    """Fit CAVI and SVI (each guide) on ``x`` with structure ``config``; return a JSON-able dict.

    Keys: ``cavi_elbo``, ``cavi_seconds``, ``cavi_sweeps``, ``mc_elbo_at_cavi``, ``mc_elbo_se``,
    ``svi_elbo`` / ``svi_elbo_se`` / ``svi_seconds`` (per guide), ``svi_steps``, ``target_elbo``,
    ``time_to_target`` (per method), ``speed_ratio`` (SVI time / CAVI time to the target, per guide;
    ``None`` with a ``target_note`` when the target is below the start, e.g. too few SVI steps),
    ``traces`` (per method: ``seconds`` and ``elbo``, at most 200 points), and the structure and
    sizes. Also ``_state`` / ``_svi_params`` (not JSON; popped by the command line) for plotting.
    """
    x = jnp.asarray(np.asarray(x), dtype)
    prior = prior if prior is not None else default_prior(x, config.latent_dim, dtype=dtype)
    key = jax.random.PRNGKey(seed)
    k_mc, k_svi = jax.random.split(key)

    start = svi.cavi_start(x, config, prior, init=init, seed=seed)
    state, cavi_trace, cavi_times = run_cavi_timed(
        x, config, prior, start, max_iter=max_iter, tol=tol
    )
    cfg = guide_params.compact_config(state)
    mc, mc_se, _ = svi.mc_elbo(
        k_mc,
        guide_params.guide_params_from_cavi(state),
        x,
        cfg,
        prior,
        num_particles=num_particles,
        num_keys=num_keys,
    )
    out: dict = {
        "num_data": int(x.shape[0]),
        "obs_dim": int(x.shape[1]),
        "num_components": cfg.num_components,
        "latent_dim": cfg.latent_dim,
        "dtype": str(x.dtype),
        "cavi_elbo": float(cavi_trace[-1]),
        "cavi_seconds": float(cavi_times[-1]),
        "cavi_sweeps": int(cavi_trace.size - 1),
        "mc_elbo_at_cavi": mc,
        "mc_elbo_se": mc_se,
        "mc_num_particles": num_particles,
        "mc_num_keys": num_keys,
        "svi_steps": int(steps),
        "svi_lr": float(lr),
        "svi_elbo": {},
        "svi_elbo_se": {},
        "svi_seconds": {},
        "bounds": {
            "cavi": "F (mean-field, q(s_n) q(g_n))",
            "meanfield": "F (same family as CAVI; q(s_n) enumerated in the guide)",
            "autonormal": "collapsed bound (s_n summed in the model; diagonal Normal q)",
        },
    }
    smoothed = {"cavi": (cavi_trace, cavi_times)}
    traces = {"cavi": _thin(cavi_times, cavi_trace)}
    svi_params = {}
    for guide in guides:
        params, trace, times = svi.fit_svi(
            k_svi, x, cfg, prior, guide=guide, num_steps=steps, lr=lr, init=start
        )
        value, se, _ = svi.mc_elbo(
            k_mc, params, x, cfg, prior, guide=guide, num_particles=num_particles, num_keys=num_keys
        )
        out["svi_elbo"][guide] = value
        out["svi_elbo_se"][guide] = se
        out["svi_seconds"][guide] = float(times[-1])
        run = _running_mean(trace, smooth)
        smoothed[guide] = (run, times)
        traces[guide] = _thin(times, trace)
        svi_params[guide] = params

    finals = [out["cavi_elbo"]] + [float(np.max(smoothed[g][0])) for g in guides]
    target = float(min(finals))
    out["target_elbo"] = target
    out["time_to_target"] = {m: time_to_reach(v, t, target) for m, (v, t) in smoothed.items()}
    t_cavi = out["time_to_target"]["cavi"]
    if t_cavi == 0.0:
        out["target_note"] = (
            "the common target is below the shared start's F, so no time-to-target ratio; "
            "run SVI for more steps"
        )
    out["speed_ratio"] = {
        g: (out["time_to_target"][g] / t_cavi)
        if (t_cavi and out["time_to_target"][g] is not None)
        else None
        for g in guides
    }
    out["traces"] = traces
    out["_state"] = state
    out["_svi_params"] = svi_params
    out["_config"] = cfg
    return out


def public(result: dict) -> dict:
    """The JSON-able part of :func:`compare` 's result."""
    return {k: v for k, v in result.items() if not k.startswith("_")}
