"""The selection panel: fresh data sets the model search is judged on, in two halves.

The search (:mod:`gcmfa.inference.selection`) was developed on a handful of S-curves and the
mocap actions; this panel is data it has never seen. :func:`panel` draws, from one fixed seed,

- S-curves from both generators (:mod:`gcmfa.experiments.scurve`), N in [600, 3000], noise
  standard deviation in [0.03, 0.1], data seeds from 10 000 on (the tuning used seeds 0-4);
- random GCMFAs (:func:`gcmfa.models.synthetic.random_gcmfa`) with S in [2, 8], a dimension in
  [1, 4] per component, D in [5, 30], separations from 2 (overlapping) to 10 (far apart),
  Dirichlet(2) weights floored at 0.6 / S, N in [500, 5000];

and splits each kind into a **development** half (settings may be chosen on it) and a
**held-out** half (reported, never tuned on): the cases alternate in pairs, so both halves hold
both generators and the whole range of each setting.

Each case is fitted as a user runs ``gcmfa fit``: the library defaults and the flags of
:func:`user_flags` only (S-curves ``--max-latent-dim 3``, the noise structure by the
default ``--noise auto``; until 2026-12-25 they took the issue's ``--noise isotropic``; GCMFAs
``--max-latent-dim 6``, or D where D < 6). What :func:`run_case` reports, per method:

- S, the dimension of each component as the method's search chose it (the ARD rule per
  component), the effective dimension of each component of the saved parameters (eigenvalues of
  $\\Lambda_s \\Sigma_s \\Lambda_s^T$ above the rule's threshold times the mean noise variance,
  whatever the latent coordinates), F and seconds;
- GCMFAs: |ΔS|, the adjusted Rand index of the exact $\\arg\\max_s p(s \\mid x)$ against the
  true components, whether every component's dimension is exact (components matched by the
  Hungarian method on the contingency table);
- S-curves: the reconstruction RMSE per coordinate against the clean points, over the measured
  floor (:func:`gcmfa.experiments.scurve.noise_floor`);
- the held-out log-likelihood per point (:func:`gcmfa.inference.mappings.log_density`, posterior
  means) of fresh draws from the same generator, beside scikit-learn's ``GaussianMixture`` (full
  covariances, K by BIC) and ``BayesianGaussianMixture`` (K = 20, full) fitted on the same data
  in the same run, and, for GCMFAs, the true model's.
"""

from __future__ import annotations

import dataclasses
import time
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np
from scipy.optimize import linear_sum_assignment
from sklearn.metrics import adjusted_rand_score
from sklearn.mixture import BayesianGaussianMixture, GaussianMixture

from gcmfa.experiments.scurve import evaluate, make_data, noise_floor
from gcmfa.inference.fit import FIT_METHODS, FitOptions
from gcmfa.inference.mappings import component_posterior, log_density
from gcmfa.inference.selection import SearchConfig
from gcmfa.models.synthetic import random_gcmfa, sample_gcmfa
from gcmfa.models.types import GCMFAConfig, GCMFAParams

__all__ = [
    "HALVES",
    "PANEL_SEED",
    "Case",
    "effective_dims",
    "make_case_data",
    "panel",
    "run_case",
    "summarise",
    "user_flags",
]

PANEL_SEED = 20261224
"""The seed of :func:`panel`; the cases it draws were used for nothing before the panel."""
HALVES = ("dev", "heldout")
TEST_POINTS = 1000
GMM_MAX_COMPONENTS = 20


@dataclasses.dataclass(frozen=True)
class Case:
    """One data set of the panel (S-curve fields or GCMFA fields are ``None`` for the other kind)."""

    name: str
    kind: str  # "scurve" | "gcmfa"
    half: str  # "dev" | "heldout"
    seed: int
    n: int
    generator: str | None = None
    noise: float | None = None
    num_components: int | None = None
    component_dims: tuple[int, ...] | None = None
    obs_dim: int | None = None
    separation: float | None = None
    weights: tuple[float, ...] | None = None
    noise_std: float | None = None


class CaseData(NamedTuple):
    """Training and held-out points of a case; ``clean`` and the measured ``floor`` (S-curves) or
    the true ``labels`` and parameters ``truth`` (GCMFAs)."""

    x: np.ndarray
    x_test: np.ndarray
    clean: np.ndarray | None = None
    floor: np.ndarray | None = None
    labels: np.ndarray | None = None
    truth: GCMFAParams | None = None


def _half(i: int) -> str:
    return HALVES[(i // 2) % 2 == 1]


def panel(num_scurves: int = 20, num_gcmfas: int = 20) -> tuple[Case, ...]:
    """The panel's cases, drawn from :data:`PANEL_SEED` (deterministic)."""
    rng = np.random.default_rng(PANEL_SEED)
    cases = []
    for i in range(num_scurves):
        cases.append(Case(
            name=f"scurve-{i:02d}", kind="scurve", half=_half(i), seed=10_000 + i,
            n=int(rng.integers(600, 3001)), generator=("roweis", "sklearn")[i % 2],
            noise=round(float(rng.uniform(0.03, 0.1)), 4),
        ))  # fmt: skip
    for i in range(num_gcmfas):
        s = int(rng.integers(2, 9))
        d = int(rng.integers(1, 5))
        dims = rng.integers(1, d + 1, size=s)
        dims[rng.integers(s)] = d  # the largest dimension is d
        w = np.maximum(rng.dirichlet(2.0 * np.ones(s)), 0.6 / s)
        cases.append(Case(
            name=f"gcmfa-{i:02d}", kind="gcmfa", half=_half(i), seed=20_000 + i,
            n=int(rng.integers(500, 5001)), num_components=s,
            component_dims=tuple(int(v) for v in dims),
            obs_dim=int(rng.integers(max(5, d + 2), 31)),
            separation=round(float(np.exp(rng.uniform(np.log(2.0), np.log(10.0)))), 3),
            weights=tuple(round(float(v), 4) for v in w / w.sum()),
            noise_std=round(float(rng.uniform(0.05, 0.2)), 4),
        ))  # fmt: skip
    return tuple(cases)


def make_case_data(case: Case) -> CaseData:
    """Draw the training points and :data:`TEST_POINTS` held-out points of ``case``."""
    if case.kind == "scurve":
        x, clean, _ = make_data(case.generator, case.n, case.noise, case.seed)
        x_test, _, _ = make_data(case.generator, TEST_POINTS, case.noise, case.seed + 500_000)
        floor = np.asarray(noise_floor(case.generator, x, clean)["vs_clean"])
        return CaseData(x, x_test, clean=clean, floor=floor)
    config = GCMFAConfig(case.num_components, max(case.component_dims), case.obs_dim)
    key_p, key_x, key_t = jax.random.split(jax.random.PRNGKey(case.seed), 3)
    truth = random_gcmfa(key_p, config, component_dims=case.component_dims,
                         weights=case.weights, separation=case.separation,
                         noise_std=case.noise_std)  # fmt: skip
    x, _, s = sample_gcmfa(key_x, truth, case.n)
    x_test, _, _ = sample_gcmfa(key_t, truth, TEST_POINTS)
    truth = GCMFAParams(*(np.asarray(a) for a in truth))
    return CaseData(np.asarray(x, np.float64), np.asarray(x_test, np.float64),
                    labels=np.asarray(s), truth=truth)  # fmt: skip


def user_flags(case: Case) -> dict:
    """The ``gcmfa fit`` flags a user gives for ``case`` (as :class:`FitOptions` fields)."""
    if case.kind == "scurve":  # the noise by the defaults' choice (auto), not by a flag
        return {"max_latent_dim": 3}
    return {"max_latent_dim": min(6, case.obs_dim)}  # LLE embeds in at most D dimensions


def effective_dims(params: GCMFAParams, threshold: float = 1.0) -> np.ndarray:
    """Per component, the eigenvalues of $\\Lambda_s \\Sigma_s \\Lambda_s^T$ above ``threshold``
    times the mean noise variance (the ARD rule, read off the point parameters), (S,) ints."""
    lam = np.asarray(params.loadings, np.float64)
    lv = np.asarray(params.latent_variances, np.float64)
    sig = lv if lv.ndim == 3 else np.einsum("sk,kl->skl", lv, np.eye(lv.shape[-1]))
    # the nonzero eigenvalues of L Sig L^T are those of Sig^1/2 L^T L Sig^1/2 (d x d)
    chol = np.linalg.cholesky(sig)
    small = np.einsum("skj,sik,sil,slm->sjm", chol, lam, lam, chol)
    eig = np.linalg.eigvalsh(small)
    return np.sum(eig > threshold * float(np.mean(params.noise_variances)), axis=-1)


def _matched_dims(labels, assigned, true_dims, fit_dims) -> bool:
    """Whether, with S equal, every true component's dimension equals its matched component's."""
    if len(true_dims) != len(fit_dims):
        return False
    table = np.zeros((len(true_dims), len(fit_dims)))
    np.add.at(table, (labels, assigned), 1)
    rows, cols = linear_sum_assignment(-table)
    return bool(np.all(np.asarray(true_dims)[rows] == np.asarray(fit_dims)[cols]))


def _jax_params(params: GCMFAParams) -> GCMFAParams:
    return GCMFAParams(*(jnp.asarray(np.asarray(a), jnp.float32) for a in params))


def _mean_log_density(params: GCMFAParams, x: np.ndarray) -> float:
    return float(np.mean(np.asarray(log_density(_jax_params(params), jnp.asarray(x, jnp.float32)))))


def score_params(case: Case, data: CaseData, params: GCMFAParams, component_dims=None) -> dict:
    """Everything the panel reports about one fitted (or the true) ``params`` on ``case``.

    ``component_dims``: the dimension of each component as the method's search chose it (in the
    order of ``params``' components); default :func:`effective_dims` of ``params``, which is
    reported beside as ``param_dims`` (post-coordination's aligned parameters are a poorer
    density than its VBMFA, so the two can differ there).
    """
    param_dims = effective_dims(params)
    dims = param_dims if component_dims is None else np.asarray(component_dims)
    out = {
        "num_components": int(params.num_components),
        "component_dims": dims.tolist(),
        "param_dims": param_dims.tolist(),
        "heldout_loglik": _mean_log_density(params, data.x_test),
    }
    if case.kind == "gcmfa":
        resp = component_posterior(_jax_params(params), jnp.asarray(data.x, jnp.float32))
        assigned = np.asarray(jnp.argmax(resp, axis=-1))
        out["abs_delta_s"] = abs(int(params.num_components) - case.num_components)
        out["ari"] = float(adjusted_rand_score(data.labels, assigned))
        out["dims_exact"] = _matched_dims(data.labels, assigned, case.component_dims, dims)
    else:
        ev = evaluate(GCMFAParams(*(np.asarray(a, np.float64) for a in params)), data.x,
                      data.clean)  # fmt: skip
        rmse = np.asarray(ev["vs_clean"]["rmse"])
        out["rmse"] = rmse.tolist()
        out["floor"] = data.floor.tolist()
        out["rmse_ratio"] = (rmse / data.floor).tolist()
    return out


def _gmm_baselines(data: CaseData) -> dict:
    """scikit-learn's mixtures on the same training points: K by BIC, and the Bayesian K = 20."""
    t0 = time.perf_counter()
    best, best_bic = None, np.inf
    for k in range(1, min(GMM_MAX_COMPONENTS, len(data.x) // 10) + 1):
        gmm = GaussianMixture(k, covariance_type="full", random_state=0, reg_covar=1e-6)
        bic = gmm.fit(data.x).bic(data.x)
        if bic < best_bic:
            best, best_bic = gmm, bic
    gmm_seconds = time.perf_counter() - t0
    t0 = time.perf_counter()
    bgmm = BayesianGaussianMixture(n_components=GMM_MAX_COMPONENTS, covariance_type="full",
                                   random_state=0, max_iter=500).fit(data.x)  # fmt: skip
    bgmm_seconds = time.perf_counter() - t0
    return {
        "gmm_bic": {"num_components": int(best.n_components), "seconds": gmm_seconds,
                    "heldout_loglik": float(np.mean(best.score_samples(data.x_test)))},
        "bgmm": {"num_components": int(np.sum(bgmm.weights_ > 1.0 / len(data.x))),
                 "seconds": bgmm_seconds,
                 "heldout_loglik": float(np.mean(bgmm.score_samples(data.x_test)))},
    }  # fmt: skip


def run_case(case: Case, methods=("vbgcmfa", "post-coordination"), **overrides) -> dict:
    """Fit every method on ``case`` as a user would (:func:`user_flags`, plus ``overrides`` of
    :class:`FitOptions` or :class:`~gcmfa.inference.selection.SearchConfig` fields, e.g. a
    development setting, applied to each method's own search) and score it
    (:func:`score_params`)."""
    data = make_case_data(case)
    out = {"case": dataclasses.asdict(case), "flags": {**user_flags(case), **overrides},
           "methods": {}}  # fmt: skip
    if data.truth is not None:
        out["truth"] = score_params(case, data, data.truth)
    search_fields = {f.name for f in dataclasses.fields(SearchConfig)}
    search = {k: v for k, v in overrides.items() if k in search_fields}
    fields = {k: v for k, v in overrides.items() if k not in search_fields}
    for method in methods:
        own = FIT_METHODS[method].search
        options = FitOptions(**{**user_flags(case), **fields},
                             search=dataclasses.replace(own, **search) if search else None)  # fmt: skip
        t0 = time.perf_counter()
        fo = FIT_METHODS[method].fit(data.x, options)
        seconds = time.perf_counter() - t0
        dims = fo.selection.extra["component_dims"] if fo.selection is not None else None
        scores = score_params(case, data, fo.fitted.params, dims)
        out["methods"][method] = {"elbo": float(fo.summary["elbo"]), "seconds": seconds,
                                  "latent_dim": int(fo.summary["latent_dim"]),
                                  "noise_choice": fo.summary.get("noise_choice"), **scores}  # fmt: skip
    out.update(_gmm_baselines(data))
    return out


def summarise(results: list[dict], half: str | None = None) -> dict:
    """The panel's rates per method (and half): the issue's criteria, counted."""
    rows = [r for r in results if half is None or r["case"]["half"] == half]
    out = {}
    methods = sorted({m for r in rows for m in r["methods"]})
    for method in methods:
        sc = [r for r in rows if r["case"]["kind"] == "scurve" and method in r["methods"]]
        gm = [r for r in rows if r["case"]["kind"] == "gcmfa" and method in r["methods"]]
        # a reconstruction that is not finite (a degenerate fit in float32) counts as a failure
        ratio = [max(np.nan_to_num(r["methods"][method]["rmse_ratio"], nan=np.inf)) for r in sc]
        beats = [r["methods"][method]["heldout_loglik"] >= r["gmm_bic"]["heldout_loglik"]
                 for r in rows if method in r["methods"]]  # fmt: skip
        out[method] = {
            "scurves": len(sc),
            "scurve_within_1.3_floor": float(np.mean([v <= 1.3 for v in ratio])) if sc else None,
            "scurve_max_ratio_median": float(np.median(ratio)) if sc else None,
            "scurve_not_finite": int(np.sum(~np.isfinite(ratio))),
            "gcmfas": len(gm),
            "gcmfa_s_exact": float(np.mean([r["methods"][method]["abs_delta_s"] == 0 for r in gm]))
            if gm else None,
            "gcmfa_dims_exact": float(np.mean([r["methods"][method]["dims_exact"] for r in gm]))
            if gm else None,
            "gcmfa_ari_mean": float(np.mean([r["methods"][method]["ari"] for r in gm]))
            if gm else None,
            "gcmfa_ari_ge_0.95": float(np.mean([r["methods"][method]["ari"] >= 0.95 for r in gm]))
            if gm else None,
            "heldout_loglik_ge_gmm_bic": float(np.mean(beats)) if beats else None,
            "seconds_mean": float(np.mean([r["methods"][method]["seconds"] for r in sc + gm])),
        }  # fmt: skip
    return out
