"""Model selection by the bound F: top-down splits (S) and ARD pruning (d).

The procedure (paper Sect. 5.1.1; DESIGN §4; Beal's VBMFA birth/death, notes/model_anchors.md §1.1):

1. Start from S = 1 in a capacity of K component slots and d_max latent dimensions; converge.
2. **Propose a split**: choose a parent with probability $\\propto \\exp(-\\omega F_s)$, where $F_s$ is
   the component's share of the local bound normalised by its responsibility mass (so the
   worst-fitting component per point is the likeliest), among the components not yet tried since
   the last accepted split (Beal's passes over the candidates, drawn stochastically as the paper
   does). Split it as Beal's birth: draw a direction $\\delta \\sim N(0, \\Lambda_s \\Sigma_s \\Lambda_s^T + \\Psi)$
   from its local covariance and hard-partition its responsibilities by the sign of
   $\\delta^T(x_n - \\mu_s)$; the child takes one half in a free slot (:func:`split_component`). The
   global factors are rebuilt from the partitioned responsibilities (so the two halves' means sit
   near $\\mu_s \\pm$ a multiple of $\\delta$, Beal's $\\mu \\pm \\delta$) and re-converged.
3. **Accept iff F rose**: F includes $KL[q(\\pi) \\| p(\\pi)]$ over the *current* S active components
   (gotcha 19). Otherwise restore the previous state.
4. **Death**: after every convergence, components with responsibility mass $N_s < 1$
   (Beal's ``removal = 1``) are removed (:func:`prune_components`) and the fit re-converged.
5. **Stop** when every active component has failed once since the last accepted split, after
   ``max_failures`` consecutive failures, or when the capacity K is full.
5a. **Merge** (optional, ``merge_tries``; SMEM, Ueda et al. 2000): when the split search stops, the
   pairs the backend's ``merge_scores`` ranks highest are merged one at a time (the responsibilities
   of one join the other's, :func:`merge_components`) and re-converged; the first merge that raises
   F is kept and the split search resumes. If merging the top pair alone lowers F, it is combined
   with a split of a badly fitted component into the freed slot (SMEM's split-and-merge, S
   unchanged; the best candidate is kept if it raises F). The VBGCMFA ranks pairs by what blending
   them costs the Eq. 7 reconstruction (components folded onto one latent region), the VBMFA by the
   cosine of their responsibilities (SMEM's criterion).
6. **ARD** (:func:`active_dimensions`): latent dimension j is kept iff the mass-weighted data-space
   variance its loading columns explain, $v_j = \\sum_s \\frac{N_s}{N} \\|E[\\Lambda_{s,:j}]\\|^2 \\,
   E[\\Sigma_{s,jj}]$, exceeds ``ard_threshold`` (default 1) times the mean noise variance
   $\\bar\\Psi = \\frac1D\\sum_i E[\\Psi_{ii}]$. Why: a direction that explains less variance than the
   noise does along it is the one probabilistic PCA's maximum-likelihood solution drops
   ($\\lambda_j \\le \\sigma^2$, Tipping & Bishop 1999), and the bound cannot distinguish it from noise.
   The mean $E[\\Lambda]$ (not $E[\\Lambda\\Lambda^T]$, which for a pruned column is the prior variance)
   and the product with $\\Sigma_{s,jj}$ (the scale split between $\\Lambda_s$ and $\\Sigma_s$ is not
   identified) are what matter. An $E[\\rho]$-ratio rule (e.g. $10^3\\times$ the smallest) cannot work
   with the default Gamma(1, 1) ARD prior: $E[\\rho_{sj}] = (a^* + D/2)/(b^* + \\dots) \\le a^* + D/2$,
   so a dead column's precision saturates at about 2.5 for D = 3. E[rho] is still recorded in the
   history. Inactive dimensions are then masked (``active_dims``) and the fit re-converged; if a
   dimension was masked, the split search resumes at the pruned structure (steps 2-6 again).

Every step appends a record to an auditable history (:class:`Record`): the proposal, its parent
and child slots, F before and after, whether it was accepted, S and d.

The loop is written against a small backend interface (:class:`GCMFABackend` for the VBGCMFA via
:mod:`gcmfa.inference.cavi`, :class:`VBMFABackend` for Beal's VBMFA of the post-coordination
comparator), with a fixed capacity and active masks, so nothing recompiles as S and d change.
"""

from __future__ import annotations

import time
from dataclasses import asdict, dataclass, field
from functools import cached_property, partial
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np
from jax import Array

from gcmfa.models.priors import GCMFAPrior, default_prior
from gcmfa.models.types import GCMFAConfig

NOISE_MODELS = ("diagonal", "isotropic")
# ----------------------------------------------------------------------------- pure proposals


@jax.jit
def split_component(
    key: Array, resp: Array, x: Array, means: Array, covariances: Array, parent, child, axis=-1
) -> tuple[Array, Array]:
    """Beal's birth: hard-partition component ``parent``'s responsibilities into slot ``child``.

    Args:
      key: PRNG key for the split direction.
      resp: (N, K) responsibilities.
      x: (N, D) data.
      means: (K, D) component means $E[\\mu_s]$.
      covariances: (K, D, D) local covariances ($\\Lambda_s \\Sigma_s \\Lambda_s^T + \\Psi$).
      parent, child: slot indices (int scalars; the child slot must be inactive).
      axis: -1 for Beal's random direction $\\delta \\sim N(0, \\text{cov}_s)$; k >= 0 for the
        k-th principal axis of $\\text{cov}_s$ (decreasing variance).

    Returns:
      ``(new_resp (N, K), delta (D,))``: the parent keeps the points with
      $\\delta^T(x_n - \\mu_s) \\le 0$, the child takes the others.
    """
    cov = covariances[parent]
    chol = jnp.linalg.cholesky(
        cov + 1e-9 * jnp.trace(cov) * jnp.eye(cov.shape[-1], dtype=cov.dtype)
    )
    random = chol @ jax.random.normal(key, (cov.shape[-1],), cov.dtype)
    _, vecs = jnp.linalg.eigh(cov)
    principal = vecs[:, ::-1][:, jnp.clip(axis, 0, cov.shape[-1] - 1)]
    delta = jnp.where(axis < 0, random, principal)
    side = (x - means[parent]) @ delta > 0  # (N,)
    r_parent = resp[:, parent]
    new = resp.at[:, child].set(jnp.where(side, r_parent, 0.0))
    new = new.at[:, parent].set(jnp.where(side, 0.0, r_parent))
    return new, delta


@jax.jit
def prune_components(resp: Array, active: Array, threshold: float = 1.0) -> tuple[Array, Array]:
    """Remove active components whose responsibility mass is below ``threshold`` (Beal: 1 point).

    Args:
      resp: (N, K) responsibilities; active: (K,) bool.

    Returns:
      ``(resp, active)``: the removed components' responsibilities are zeroed and each row is
      renormalised over the remaining ones (a row left with no mass is spread uniformly).
    """
    mass = jnp.sum(resp, axis=0)
    keep = active & (mass >= threshold)
    r = jnp.where(keep[None], resp, 0.0)
    row = jnp.sum(r, axis=1, keepdims=True)
    uniform = keep.astype(resp.dtype)[None] / jnp.maximum(jnp.sum(keep), 1)
    r = jnp.where(row > 0, r / jnp.where(row > 0, row, 1.0), uniform)
    return r, keep


def choose_parent(key: Array, scores: np.ndarray, candidates: np.ndarray, omega: float) -> int:
    """Draw a parent with probability $\\propto \\exp(-\\omega F_s)$ over ``candidates`` (paper 5.1.1)."""
    scores = np.asarray(scores, dtype=np.float64)
    logits = np.where(candidates & np.isfinite(scores), -omega * scores, -np.inf)
    logits = logits - np.max(logits)
    p = np.exp(logits)
    p = p / p.sum()
    u = float(jax.random.uniform(key))
    return int(min(np.searchsorted(np.cumsum(p), u), len(p) - 1))


# ----------------------------------------------------------------------------- history


@dataclass
class Record:
    """One audited step of model selection."""

    step: int
    proposal: str  # "initial", "split", "merge", "split-merge", "death", "prune_dims", "fixed"
    parent: int | None
    child: int | None
    elbo_before: float | None
    elbo_after: float
    accepted: bool
    num_components: int
    latent_dim: int
    iterations: int
    seconds: float
    note: str = ""

    def to_json(self) -> dict:
        return {
            k: (None if isinstance(v, float) and not np.isfinite(v) else v)
            for k, v in asdict(self).items()
        }


@dataclass
class SelectionResult:
    """The outcome of :func:`select_structure`."""

    fit: Any  # the backend's fit object of the chosen structure
    history: list[Record]
    elbo: float
    elbo_trace: np.ndarray  # F per sweep of the final re-convergence
    iterations: int  # CAVI sweeps over all fits
    splits_tried: int
    splits_accepted: int
    num_components: int
    latent_dim: int
    active_dims: np.ndarray
    dim_variance: np.ndarray  # v_j of the ARD rule, (d_max,)
    noise_level: float  # mean noise variance of the ARD rule
    seconds: float = 0.0
    extra: dict = field(default_factory=dict)
    merges_tried: int = 0
    merges_accepted: int = 0


# ----------------------------------------------------------------------------- backends


@dataclass
class Fit:
    state: Any
    trace: np.ndarray

    @property
    def elbo(self) -> float:
        return float(self.trace[-1])


@partial(jax.jit, static_argnames="config")
def isotropic_noise_step(state, x, prior: GCMFAPrior, config: GCMFAConfig):
    """One CAVI sweep of the GCMFA with $\\Psi = \\sigma^2 I$ (an ML-II point estimate).

    The sweep is :func:`gcmfa.inference.cavi.cavi_step`'s (E-step, then the M-step, whose last
    update is the noise) with the noise update replaced by its isotropic coordinate maximum: with
    $R_i$ the expected squared residual of coordinate i, F contains
    $\\sum_i [\\tfrac N2 \\log\\psi - \\tfrac\\psi2 R_i]$, maximised by $\\psi = ND / \\sum_i R_i$, the
    harmonic mean of the per-coordinate ML-II precisions $N / R_i$ that ``update_noise`` returns.
    Requires ``prior.noise_precision is None`` (a point estimate; F then has no noise KL).
    """
    from gcmfa.inference import cavi
    from gcmfa.inference.elbo import elbo
    from gcmfa.inference.posterior import CAVIState, QPoint

    local = cavi.e_step(state.posterior, state.local, x, prior)
    post = cavi.m_step(state.posterior, local, x, prior)
    psi = post.noise_precision.value
    iso = psi.shape[-1] / jnp.sum(1.0 / psi)
    post = post._replace(noise_precision=QPoint(jnp.full_like(psi, iso)))
    f = elbo(post, local, x, prior)
    return CAVIState(post, local, f, state.step + 1)


class _Backend:
    """What both backends share: the data and prior in one dtype, the noise model, the stopping rule."""

    def __init__(
        self,
        x,
        config: GCMFAConfig,
        prior: GCMFAPrior | None = None,
        *,
        dtype=None,
        max_iter: int = 500,
        tol: float = 1e-6,
        noise: str = "diagonal",
    ):
        if noise not in NOISE_MODELS:
            raise ValueError(f"noise must be one of {NOISE_MODELS}, got {noise!r}")
        self.noise = noise
        self.dtype = dtype or (jnp.float64 if jax.config.jax_enable_x64 else jnp.float32)
        self.x = jnp.asarray(x, self.dtype)
        self.config = config
        if prior is None:
            prior = default_prior(x, config.latent_dim, dtype=self.dtype)
        prior = self._adapt_prior(prior)
        self.prior = jax.tree.map(lambda v: jnp.asarray(v, self.dtype), prior)
        self.max_iter, self.tol = max_iter, tol

    def _adapt_prior(self, prior: GCMFAPrior) -> GCMFAPrior:
        return prior


class GCMFABackend(_Backend):
    """The VBGCMFA, fitted by CAVI (:mod:`gcmfa.inference.cavi`).

    ``noise="diagonal"`` (the paper's shared diagonal $\\Psi$, with the prior's noise factor) or
    ``"isotropic"`` ($\\Psi = \\sigma^2 I$, an ML-II point estimate, :func:`isotropic_noise_step`).
    """

    name = "vbgcmfa"

    @property
    def _cavi(self):
        from gcmfa.inference import cavi

        return cavi

    def _adapt_prior(self, prior: GCMFAPrior) -> GCMFAPrior:
        # Psi = sigma^2 I is an ML-II point estimate (isotropic_noise_step), not a VB factor.
        return prior._replace(noise_precision=None) if self.noise == "isotropic" else prior

    def _fit_isotropic(self, state) -> Fit:
        from gcmfa.inference.elbo import elbo

        state = state._replace(elbo=elbo(state.posterior, state.local, self.x, self.prior))
        trace = [float(state.elbo)]
        for _ in range(self.max_iter):
            state = isotropic_noise_step(state, self.x, self.prior, self.config)
            trace.append(float(state.elbo))
            if not np.isfinite(trace[-1]) or abs(trace[-1] - trace[-2]) <= self.tol * abs(
                trace[-1]
            ):
                break
        return Fit(state, np.asarray(trace))

    def fit(self, resp, latent_mean, latent_cov=None, active=None, active_dims=None) -> Fit:
        import warnings

        c = self._cavi
        state = c.init_state(
            self.x,
            self.config,
            self.prior,
            jnp.asarray(resp, self.dtype),
            jnp.asarray(latent_mean, self.dtype),
            latent_cov=latent_cov,
            active=active,
            active_dims=active_dims,
            dtype=self.dtype,
        )
        if self.noise == "isotropic":
            return self._fit_isotropic(state)
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", c.ConvergenceWarning)
            state, trace = c.fit_cavi(
                self.x,
                self.config,
                self.prior,
                state,
                max_iter=self.max_iter,
                tol=self.tol,
                dtype=self.dtype,
                progress=False,
            )
        return Fit(state, trace)

    def refit_masked(self, fit: Fit, resp, active, active_dims) -> Fit:
        loc = fit.state.local
        return self.fit(resp, loc.latent_mean, loc.latent_cov, active, active_dims)

    def resp(self, fit: Fit) -> Array:
        return fit.state.local.resp

    def latent(self, fit: Fit):
        return fit.state.local.latent_mean, fit.state.local.latent_cov

    def active(self, fit: Fit) -> np.ndarray:
        return np.asarray(fit.state.posterior.active)

    def active_dims(self, fit: Fit) -> np.ndarray:
        return np.asarray(fit.state.posterior.active_dims)

    def scores(self, fit: Fit) -> np.ndarray:
        from gcmfa.inference.elbo import component_shares

        st = fit.state
        return np.asarray(component_shares(st.posterior, st.local, self.x, self.prior))

    def means(self, fit: Fit) -> Array:
        return fit.state.posterior.loadings.mean[..., -1]

    def covariances(self, fit: Fit) -> Array:
        from gcmfa.inference.posterior import expected_precision

        post = fit.state.posterior
        dm = post.active_dims.astype(self.dtype)
        lam = post.loadings.mean[..., :-1] * dm
        sig = dm / expected_precision(post.latent_precision)
        psi = 1.0 / expected_precision(post.noise_precision)
        return jnp.einsum("sik,sk,sjk->sij", lam, sig, lam) + jnp.diag(psi)[None]

    def dim_variance(self, fit: Fit) -> tuple[np.ndarray, float, np.ndarray]:
        """(v_j (d,), mean noise variance, mass-weighted E[rho_j] (d,)) for the ARD rule."""
        from gcmfa.inference.posterior import expected_precision

        post = fit.state.posterior
        active = np.asarray(post.active)
        mass = np.asarray(jnp.sum(fit.state.local.resp, axis=0)) * active
        w = mass / max(mass.sum(), 1e-12)
        lam = np.asarray(post.loadings.mean[..., :-1])  # (K, D, d)
        sig = 1.0 / np.asarray(expected_precision(post.latent_precision))  # (K, d)
        per = np.sum(lam**2, axis=1) * sig * active[:, None]  # (K, d)
        v = np.einsum("k,kd->d", w, per)
        noise = float(np.mean(1.0 / np.asarray(expected_precision(post.noise_precision))))
        rho = np.einsum("k,kd->d", w, np.asarray(expected_precision(post.ard_precision)))
        return v, noise, rho, per

    def merge_scores(self, fit: Fit) -> np.ndarray:
        """(K, K) symmetric: what blending each pair costs the Eq. 7 reconstruction.

        $M_{ab} = \\sum_n q(s_n{=}a)\\,p(b \\mid E[g_n])\\,\\|f_b(E[g_n]) - f_a(E[g_n])\\|^2_{\\Psi^{-1}}
        + (a \\leftrightarrow b)$, with $f_s(g) = \\mu_s + \\Lambda_s (g - \\kappa_s)$ and $p(s \\mid g)$
        the latent-only responsibilities of Eq. 7: the squared error f_g->x makes on a's points
        because it cannot tell them from b's in the latent space while b's local map disagrees.
        Neighbours along a consistent embedding overlap but agree (small M); two components
        stacked on one latent region with different maps (a fold) score high.
        """
        from gcmfa.inference.mappings import latent_responsibilities
        from gcmfa.inference.posterior import posterior_means

        post, loc = fit.state.posterior, fit.state.local
        active = np.flatnonzero(np.asarray(post.active))
        dims = np.asarray(post.active_dims, dtype=bool)
        p = posterior_means(post)
        g = jnp.asarray(np.asarray(loc.latent_mean)[:, dims], p.centres.dtype)
        q = jnp.asarray(np.asarray(loc.resp)[:, active], p.centres.dtype)  # (N, S)
        pg = latent_responsibilities(p, g)  # (N, S)
        local = p.means + jnp.einsum("sik,nsk->nsi", p.loadings, g[:, None] - p.centres)
        local = local / jnp.sqrt(p.noise_variances)  # in units of the noise sd (Psi^-1 metric)
        norm2 = jnp.sum(local**2, axis=-1)  # (N, S)
        sq = norm2[:, :, None] + norm2[:, None, :] - 2.0 * jnp.einsum("nai,nbi->nab", local, local)
        m = np.asarray(jnp.einsum("na,nb,nab->ab", q, pg, jnp.maximum(sq, 0.0)))
        out = np.zeros((self.config.num_components,) * 2)
        out[np.ix_(active, active)] = m + m.T
        return out


class VBMFABackend(_Backend):
    """Beal's VBMFA (:mod:`gcmfa.inference.vbmfa`): no coordination, local z ~ N(0, I)."""

    name = "vbmfa"

    @property
    def _vb(self):
        from gcmfa.inference import vbmfa

        return vbmfa

    @cached_property
    def vconfig(self):
        c = self.config
        return self._vb.VBMFAConfig(
            c.num_components, c.latent_dim, c.obs_dim, isotropic_noise=self.noise == "isotropic"
        )

    def fit(self, resp, latent_mean=None, latent_cov=None, active=None, active_dims=None) -> Fit:
        resp = jnp.asarray(resp, self.dtype)
        if active is not None:
            resp = jnp.where(jnp.asarray(active)[None], resp, 0.0)
            resp = resp / jnp.maximum(jnp.sum(resp, axis=1, keepdims=True), 1e-300)
        state, trace = self._vb.fit_vbmfa(
            resp, self.x, self.prior, self.vconfig, max_iter=self.max_iter, tol=self.tol
        )
        return Fit(state, trace)

    def refit_masked(self, fit: Fit, resp, active, active_dims) -> Fit:
        return self.fit(resp, active=active)

    def resp(self, fit: Fit) -> Array:
        return fit.state.resp

    def latent(self, fit: Fit):
        return None, None

    def active(self, fit: Fit) -> np.ndarray:
        return np.asarray(fit.state.active)

    def active_dims(self, fit: Fit) -> np.ndarray:
        return np.ones(self.config.latent_dim, bool)

    def scores(self, fit: Fit) -> np.ndarray:
        return np.asarray(self._vb.component_scores(fit.state, self.x, self.prior, self.vconfig))

    def means(self, fit: Fit) -> Array:
        return self._vb.component_means(fit.state)

    def covariances(self, fit: Fit) -> Array:
        return self._vb.component_covariances(fit.state)

    def dim_variance(self, fit: Fit):
        """Per-component local columns are not shared, so v is (K, d) sorted per component."""
        st = fit.state
        active = np.asarray(st.active)
        mass = np.asarray(jnp.sum(st.resp, axis=0)) * active
        w = mass / max(mass.sum(), 1e-12)
        per = np.sum(np.asarray(st.load_mean[..., 1:]) ** 2, axis=1) * active[:, None]  # (K, d)
        col = np.sort(per, axis=1)[:, ::-1]
        v = np.einsum("k,kd->d", w, col)  # mass-weighted, columns sorted by size per component
        noise = float(np.mean(np.asarray(st.noise_var)))
        rho = np.einsum("k,kd->d", w, np.sort(np.asarray(st.ard_shape / st.ard_rate), axis=1))
        return v, noise, rho, per

    def merge_scores(self, fit: Fit) -> np.ndarray:
        """(K, K) SMEM merge criterion (Ueda et al. 2000): the cosine of the responsibility
        vectors, $r_a^T r_b / (\\|r_a\\| \\|r_b\\|)$ (no global latent space to blend in)."""
        r = np.asarray(fit.state.resp) * np.asarray(fit.state.active)[None]
        norm = np.linalg.norm(r, axis=0)
        norm = np.where(norm > 0, norm, 1.0)  # an empty slot's column is 0 anyway
        m = (r.T @ r) / np.outer(norm, norm)
        np.fill_diagonal(m, 0.0)
        return m


# ----------------------------------------------------------------------------- the loop


def active_dimensions(
    dim_variance: np.ndarray, noise_level: float, threshold: float = 1.0
) -> np.ndarray:
    """The ARD rule: dimension j is active iff $v_j > \\text{threshold} \\cdot \\bar\\Psi$ (module doc)."""
    return np.asarray(dim_variance) > threshold * noise_level


def _remove_dead(backend, fit: Fit, threshold: float, history: list, counter: list) -> Fit:
    """Apply Beal's death rule until no active component has mass below ``threshold``."""
    for _ in range(backend.config.num_components):
        resp = backend.resp(fit)
        active = backend.active(fit)
        mass = np.asarray(jnp.sum(resp, axis=0))
        dead = active & (mass < threshold)
        if not dead.any():
            return fit
        t0 = time.perf_counter()
        new_resp, keep = prune_components(resp, jnp.asarray(active), threshold)
        before = fit.elbo
        fit = backend.refit_masked(fit, new_resp, keep, backend.active_dims(fit))
        counter[0] += len(fit.trace) - 1
        history.append(
            Record(
                len(history),
                "death",
                int(np.flatnonzero(dead)[0]),
                None,
                before,
                fit.elbo,
                True,
                int(np.sum(keep)),
                int(np.sum(backend.active_dims(fit))),
                len(fit.trace) - 1,
                time.perf_counter() - t0,
                note=f"removed slots {np.flatnonzero(dead).tolist()}",
            )
        )
    return fit


def _ard_prune(backend, fit: Fit, threshold, death_threshold, history, sweeps, log, enabled):
    """Step 6: mask the dimensions the ARD rule reads as inactive and re-converge.

    Returns ``(fit, dims, (v, noise, rho), changed)``: the (pruned) fit, the dimensions the rule
    keeps, the rule's inputs, and whether a dimension was masked.
    """
    v, noise, rho, _ = backend.dim_variance(fit)
    current = backend.active_dims(fit)
    dims = active_dimensions(v, noise, threshold) & current
    if not (enabled and backend.name == "vbgcmfa" and dims.any() and (dims != current).any()):
        return fit, dims, (v, noise, rho), False
    t0 = time.perf_counter()
    before = fit.elbo
    lat_mean, lat_cov = backend.latent(fit)
    pruned = backend.fit(
        backend.resp(fit), lat_mean, lat_cov, jnp.asarray(backend.active(fit)), jnp.asarray(dims)
    )
    sweeps[0] += len(pruned.trace) - 1
    pruned = _remove_dead(backend, pruned, death_threshold, history, sweeps)
    log(
        Record(
            len(history),
            "prune_dims",
            None,
            None,
            before,
            pruned.elbo,
            True,
            int(backend.active(pruned).sum()),
            int(dims.sum()),
            len(pruned.trace) - 1,
            time.perf_counter() - t0,
            note=f"v_j={np.round(v, 6).tolist()} noise={noise:.6g} "
            f"E[rho_j]={np.round(rho, 4).tolist()} kept={dims.tolist()}",
        )
    )
    return pruned, dims, (v, noise, rho), True


def merge_components(resp: Array, keep: int, drop: int) -> Array:
    """A merge proposal (SMEM, Ueda et al. 2000): slot ``drop``'s responsibilities join
    ``keep``'s."""
    resp = jnp.asarray(resp)
    return resp.at[:, keep].add(resp[:, drop]).at[:, drop].set(0.0)


def _split_proposal(backend, fit: Fit, key, parent: int, child: int, axis: int, min_mass: float):
    """Beal's birth of slot ``child`` from ``parent`` (:func:`split_component` on ``fit``):
    ``(resp, active)``, or ``None`` when either side would hold fewer than ``min_mass`` points."""
    new_resp, _ = split_component(
        key,
        backend.resp(fit),
        backend.x,
        backend.means(fit),
        backend.covariances(fit),
        parent,
        child,
        axis,
    )
    new_mass = np.asarray(jnp.sum(new_resp, axis=0))
    if min(new_mass[parent], new_mass[child]) < min_mass:
        return None
    active = backend.active(fit).copy()
    active[child] = True
    return new_resp, active


def _refit(backend, fit: Fit, resp, active, latents, death_threshold, sweeps):
    """Re-converge a proposal (responsibilities ``resp`` over the ``active`` slots, latent start
    from ``latents(fit)``) and apply the death rule; returns ``(fit, deaths, sweeps of the first
    re-convergence)``."""
    lat_mean, lat_cov = latents(fit)
    cand = backend.fit(
        resp, lat_mean, lat_cov, jnp.asarray(active), jnp.asarray(backend.active_dims(fit))
    )
    n_it = len(cand.trace) - 1
    sweeps[0] += n_it
    sub: list[Record] = []
    cand = _remove_dead(backend, cand, death_threshold, sub, sweeps)
    return cand, len(sub), n_it


def _merge_pass(backend, fit: Fit, tries: int, latents, death_threshold, history, sweeps, log):
    """Try the ``tries`` highest-scoring pairs of :meth:`merge_scores` in order; keep the first
    proposal that raises F. Returns ``(fit, tried, accepted)``.

    Each pair is first merged alone (S - 1). If that lowers F for the highest-scoring pair, the
    merge is combined with a split (SMEM's split-and-merge, S unchanged): the merged fit's
    ``tries`` worst-fitting components (lowest per-point share of F, as for the split draw) are
    each cut along their first two principal axes into the freed slot, and the candidate with the
    highest F is kept if it beats the current F (only that one is recorded). Why: a split that F
    accepts can fold the embedding (two components on one latent region with different local
    maps) and still be the best S-component state the split moves found, so merging the pair back
    alone loses F; measured on Roweis' S-curve (seed 2, principal-axis splits) the fold scored
    12000 against <= 900 for the other pairs, its merge lost 6.9 nats, and the merge plus a split
    of another component along its second axis gained 6.1 nats (F -4025.8 -> -4019.7; z 3.3x ->
    1.08x the noise floor), while another candidate beat F by only 0.1 nats with a new fold (x
    2.7x the floor), hence the best candidate, not the first.
    """
    scores = np.array(backend.merge_scores(fit), dtype=np.float64)
    active = backend.active(fit)
    mass = np.asarray(jnp.sum(backend.resp(fit), axis=0))
    upper = np.triu(np.outer(active, active), 1) & (scores > 0)
    order = np.argsort(-np.where(upper, scores, -np.inf), axis=None)[: int(upper.sum())]
    tried = 0

    def record(kind, keep, child, cand, accepted, t0, note):
        log(
            Record(
                len(history),
                kind,
                keep,
                child,
                fit.elbo,
                cand.elbo,
                accepted,
                int((backend.active(cand) if accepted else active).sum()),
                int(np.sum(backend.active_dims(fit))),
                len(cand.trace) - 1,
                time.perf_counter() - t0,
                note=note,
            )
        )

    for pair, flat in enumerate(order[:tries]):
        a, b = np.unravel_index(flat, scores.shape)
        keep, drop = (int(a), int(b)) if mass[a] >= mass[b] else (int(b), int(a))
        t0 = time.perf_counter()
        merged_active = active.copy()
        merged_active[drop] = False
        merged, deaths, _ = _refit(
            backend,
            fit,
            merge_components(backend.resp(fit), keep, drop),
            merged_active,
            latents,
            death_threshold,
            sweeps,
        )
        tried += 1
        accepted = bool(np.isfinite(merged.elbo) and merged.elbo > fit.elbo)
        note = f"score={scores[a, b]:.4g}" + (f"; {deaths} death(s)" if deaths else "")
        record("merge", keep, drop, merged, accepted, t0, note)
        if accepted:
            return merged, tried, True
        if pair > 0 or not np.isfinite(merged.elbo):
            continue  # split-and-merge only for the highest-scoring pair
        # split-and-merge: re-use the freed slot for a split of a badly fitted component; all
        # candidates are fitted and the best kept (the first to raise F can be another fold)
        m_active = backend.active(merged)
        child = int(np.flatnonzero(~m_active)[0])
        shares = np.asarray(backend.scores(merged), dtype=np.float64)
        parents = [int(p) for p in np.argsort(shares) if m_active[p] and np.isfinite(shares[p])]
        best, fitted = None, 0
        for parent in parents[:tries]:
            for axis in (0, 1):
                t0 = time.perf_counter()
                key = jax.random.PRNGKey(0)  # unused for principal axes
                proposal = _split_proposal(
                    backend, merged, key, parent, child, axis, death_threshold
                )
                if proposal is None:
                    continue
                cand, deaths, _ = _refit(
                    backend, merged, *proposal, latents, death_threshold, sweeps
                )
                fitted += 1
                rose = bool(np.isfinite(cand.elbo) and cand.elbo > fit.elbo)
                if rose and (best is None or cand.elbo > best[0].elbo):
                    best = (cand, parent, axis, deaths, t0)
        tried += fitted
        if best is not None:
            cand, parent, axis, deaths, t0 = best
            note = (
                f"merged {keep}+{drop} (score={scores[a, b]:.4g}), split {parent} along axis "
                f"{axis}, the best of {fitted}" + (f"; {deaths} death(s)" if deaths else "")
            )
            record("split-merge", parent, child, cand, True, t0, note)
            return cand, tried, True
    return fit, tried, False


def select_structure(
    backend,
    init_resp,
    init_latent=None,
    *,
    key: Array | None = None,
    omega: float = 1.0,
    max_failures: int = 20,
    death_threshold: float = 1.0,
    ard_threshold: float = 1.0,
    prune_dims: bool = True,
    select_components: bool = True,
    latent_source: str = "current",
    tries_per_parent: int = 1,
    split_axes: int = 0,
    search_after_pruning: bool = True,
    merge_tries: int = 0,
    progress=None,
) -> SelectionResult:
    """Choose S by splits and deaths and d by ARD, accepting a split iff F rose (module doc).

    Args:
      backend: :class:`GCMFABackend` or :class:`VBMFABackend`.
      init_resp: (N, K) initial responsibilities (one column for S = 1).
      init_latent: (N, d) initial latent means (LLE/PCA; the GCMFA backend needs them).
      key: PRNG key of the parent draws and split directions (default key 0).
      omega: temperature of the parent draw $\\propto \\exp(-\\omega F_s)$.
      max_failures: stop after this many consecutive rejected splits.
      death_threshold: remove components with responsibility mass below this (points).
      ard_threshold: the ARD rule's multiple of the mean noise variance.
      prune_dims: mask the inactive latent dimensions and re-converge at the end.
      select_components: ``False`` fits the initial structure only (fixed S).
      latent_source: the latent means a split proposal starts from: ``"current"`` (the
        converged q(g_n)) or ``"initial"`` (the LLE/PCA initialisation, again).
      tries_per_parent: rejected splits (each with a fresh random direction) a component may have
        in one pass before it counts as tried (step 5). 1 is Beal's rule. With few components,
        a random direction often cuts along the long *flat* axis (the height of Roweis'
        S-curve, 5 against a 1.2 arc per component at S = 8), the split is rejected, and with
        S = 2 the search stops after two such draws (measured: S = 2, RMSE 0.69 on x).
      split_axes: the first ``split_axes`` tries of a parent in a pass split along its local
        principal axes (largest variance first); later tries draw Beal's random direction. 0 is
        Beal's rule. Why: a random $\\delta \\sim N(0, \\text{cov}_s)$ mostly points along the
        longest axis, and on a strip-like component (Roweis' S-curve: height 5 against a 1.2
        arc per component at S = 8) cutting across the long flat axis never raises F, so the
        search stops before the curvature is covered. Measured on that seed (0) with
        ``split_axes=2`` and no merges: S 8 -> 12 and F -4140 -> -4075, but the Eq. 6-7
        reconstruction got worse (x 1.3x -> 2.6x the noise floor, a fold). With ``merge_tries``,
        whose merges and split-and-merges undo such folds, both improved (:func:`fit_vbgcmfa`
        uses 2).
      search_after_pruning: when the final ARD pruning masks a dimension, resume the split search
        at the pruned structure (and prune again when it stops). Why: a dimension the rule reads
        as dead still costs its share of the bound in every component, so splits judged at
        d_max pay for it and the search stops early (measured, sklearn S-curve seed 1, d_max = 3:
        the pruning alone raised F by 142 nats at S = 10; the resumed search reached S = 12 and
        removed a fold, z RMSE 0.093 -> 0.047). Pruning *inside* the search, after every split,
        was tried and rejected: at small S the poorly fitted noise inflates the rule's threshold
        and it pruned Roweis' S-curve to d = 1 at S = 4, a trap the splits cannot leave.
      merge_tries: when the split search stops, try merging the ``merge_tries`` best-scoring
        pairs of the backend's ``merge_scores`` (one at a time, from ``latent_source``; for the
        top pair also merge plus split, see :func:`_merge_pass`); a proposal is accepted iff F
        rose, and then the split search resumes. 0 (Beal's VBMFA) has no merges. Why (SMEM:
        Ueda et al. 2000; Ueda and Ghahramani 2002 for variational MFA): splits alone are
        greedy; one that F accepts early (Roweis' S-curve, data seed 2: a component at the
        curved end cut along the height) can leave two components on one latent region with
        different local maps, a fold the split moves cannot undo. Merging that pair raised F
        by 25 nats there (-4067 -> -4042) and the Eq. 6-7 reconstruction fell from x 2.0x to
        1.2x the noise floor.
      progress: optional callable ``progress(record)`` called after every step.

    Returns:
      :class:`SelectionResult`.
    """
    if latent_source not in ("current", "initial"):
        raise ValueError("latent_source must be 'current' or 'initial'")
    key = jax.random.PRNGKey(0) if key is None else key
    t_start = time.perf_counter()
    history: list[Record] = []
    sweeps = [0]
    k_cap = backend.config.num_components
    d_cap = backend.config.latent_dim

    def log(rec):
        history.append(rec)
        if progress is not None:
            progress(rec)

    t0 = time.perf_counter()
    init_resp = jnp.asarray(init_resp)
    active0 = np.asarray(jnp.sum(init_resp, axis=0) > 0)
    fit = backend.fit(init_resp, init_latent, None, jnp.asarray(active0), None)
    sweeps[0] += len(fit.trace) - 1
    log(
        Record(
            0,
            "initial" if select_components else "fixed",
            None,
            None,
            None,
            fit.elbo,
            True,
            int(active0.sum()),
            int(np.sum(backend.active_dims(fit))),
            len(fit.trace) - 1,
            time.perf_counter() - t0,
        )
    )
    fit = _remove_dead(backend, fit, death_threshold, history, sweeps)

    splits_tried = splits_accepted = merges_tried = merges_accepted = 0

    def latents(fit):
        if latent_source == "initial" or init_latent is None:
            return init_latent, None
        return backend.latent(fit)

    # Search phases: split until the search stops, prune by the ARD rule, and, if that masked a
    # dimension, search again at the pruned structure (``search_after_pruning``).
    for _phase in range(d_cap + 1):
        for _round in range(k_cap + 1):  # each accepted merge frees a slot; F rises strictly
            tried: set[int] = set()
            rejections: dict[int, int] = {}
            failures = 0
            while select_components and failures < max_failures:
                active = backend.active(fit)
                if active.all():
                    break  # capacity full
                resp = backend.resp(fit)
                mass = np.asarray(jnp.sum(resp, axis=0))
                candidates = active & (mass >= 2 * death_threshold)
                candidates[list(tried)] = False
                if not candidates.any():
                    break  # a full pass over the components without an accepted split
                key, k_parent, k_dir = jax.random.split(key, 3)
                scores = backend.scores(fit)
                parent = choose_parent(k_parent, scores, candidates, omega)
                child = int(np.flatnonzero(~active)[0])
                t0 = time.perf_counter()
                tries = rejections.get(parent, 0)
                axis = tries if tries < split_axes else -1
                proposal = _split_proposal(
                    backend, fit, k_dir, parent, child, axis, death_threshold
                )
                splits_tried += 1
                before = fit.elbo
                if proposal is None:
                    accepted, after, n_it, note = False, float("nan"), 0, "degenerate split"
                else:
                    cand, deaths, n_it = _refit(
                        backend, fit, *proposal, latents, death_threshold, sweeps
                    )
                    after = cand.elbo
                    accepted = bool(np.isfinite(after) and after > before)
                    note = f"{deaths} death(s) during re-convergence" if deaths else ""
                log(
                    Record(
                        len(history),
                        "split",
                        parent,
                        child,
                        before,
                        after,
                        accepted,
                        int((backend.active(cand) if accepted else active).sum()),
                        int(np.sum(backend.active_dims(fit))),
                        n_it,
                        time.perf_counter() - t0,
                        note=note,
                    )
                )
                if accepted:
                    grew = backend.active(cand).sum() > active.sum()
                    fit = cand
                    splits_accepted += 1
                    if grew:
                        tried.clear()
                        rejections.clear()
                        failures = 0
                    else:  # F rose but a death undid the split: no net growth, keep counting
                        tried.add(parent)
                        failures += 1
                else:
                    rejections[parent] = rejections.get(parent, 0) + 1
                    if rejections[parent] >= tries_per_parent:
                        tried.add(parent)
                    failures += 1
            if not (select_components and merge_tries > 0):
                break
            fit, n_merges, merged = _merge_pass(
                backend, fit, merge_tries, latents, death_threshold, history, sweeps, log
            )
            merges_tried += n_merges
            merges_accepted += int(merged)
            if not merged:
                break

        fit, dims, (v, noise, rho), changed = _ard_prune(
            backend, fit, ard_threshold, death_threshold, history, sweeps, log, prune_dims
        )
        if not (changed and search_after_pruning and select_components):
            break
    v_final, noise_final, _, per = backend.dim_variance(fit)
    comp_dims = np.sum(per > ard_threshold * noise_final, axis=1)[backend.active(fit)]
    return SelectionResult(
        fit=fit,
        history=history,
        elbo=fit.elbo,
        elbo_trace=np.asarray(fit.trace),
        iterations=sweeps[0],
        splits_tried=splits_tried,
        splits_accepted=splits_accepted,
        merges_tried=merges_tried,
        merges_accepted=merges_accepted,
        num_components=int(backend.active(fit).sum()),
        latent_dim=int(dims.sum()),
        active_dims=dims,
        dim_variance=np.asarray(v),
        noise_level=noise,
        seconds=time.perf_counter() - t_start,
        extra={
            "dim_rho": np.asarray(rho).tolist(),
            "capacity": [k_cap, d_cap],
            "component_dims": comp_dims.tolist(),
            "dim_variance_final": np.asarray(v_final).tolist(),
        },
    )


__all__ = [
    "Fit",
    "GCMFABackend",
    "Record",
    "SelectionResult",
    "VBMFABackend",
    "active_dimensions",
    "best_of_restarts",
    "choose_parent",
    "prune_components",
    "select_structure",
    "split_component",
]


# ----------------------------------------------------------------------------- drivers


@dataclass
class FitOutput:
    """A fitted model ready to save, its JSON summary and the selection record."""

    fitted: Any  # gcmfa.inference.io.FittedModel
    summary: dict
    selection: SelectionResult


def describe_prior(prior: GCMFAPrior) -> dict:
    """A JSON description of the prior objects (family and hyperparameters)."""
    out = {}
    for name in prior._fields:
        value = getattr(prior, name)
        if value is None:
            out[name] = None
            continue
        out[name] = {"family": type(value).__name__}
        for f in value._fields:
            arr = np.asarray(getattr(value, f))
            out[name][f] = arr.tolist() if arr.size <= 64 else f"array{arr.shape}"
    return out


def summary_of(result: SelectionResult, method: str, seconds: float) -> dict:
    """The ``--json`` summary of a fit (keys fixed by the CLI contract)."""
    return {
        "method": method,
        "num_components": int(result.num_components),
        "latent_dim": int(result.latent_dim),
        "elbo": float(result.elbo),
        "elbo_trace": [float(f) for f in result.elbo_trace],
        "iterations": int(result.iterations),
        "seconds": float(seconds),
        "splits_tried": int(result.splits_tried),
        "splits_accepted": int(result.splits_accepted),
        "merges_tried": int(result.merges_tried),
        "merges_accepted": int(result.merges_accepted),
    }


def best_of_restarts(run, seed: int, restarts: int) -> tuple[SelectionResult, list[float]]:
    """Random restarts: ``run(seed + r)`` for ``r < restarts``; the result with the highest F, and
    the F of every restart (in order)."""
    if restarts < 1:
        raise ValueError("restarts must be >= 1")
    best, elbos = None, []
    for r in range(restarts):
        res = run(seed + r)
        elbos.append(float(res.elbo))
        if best is None or res.elbo > best.elbo:
            best = res
    return best, elbos


def fit_vbgcmfa(
    x,
    *,
    max_components: int = 20,
    max_latent_dim: int = 5,
    components: int | None = None,
    latent_dim: int | None = None,
    init: str = "lle",
    seed: int = 0,
    prior: GCMFAPrior | None = None,
    dtype=None,
    max_iter: int = 500,
    tol: float = 1e-6,
    omega: float = 1.0,
    max_failures: int = 20,
    ard_threshold: float = 1.0,
    n_neighbors: int = 12,
    eigen_solver: str = "auto",
    latent_source: str = "current",
    noise: str = "diagonal",
    tries_per_parent: int = 1,
    split_axes: int = 2,
    merge_tries: int = 3,
    restarts: int = 1,
    progress=None,
) -> FitOutput:
    """Fit the VBGCMFA with model selection (or a fixed structure) and package the result.

    With ``components`` and ``latent_dim`` both given the structure is fixed (capacity = S,
    d_max = d, k-means initial responsibilities in the latent initialisation, no pruning);
    otherwise S starts at 1 in a capacity of ``max_components`` and d is read by ARD from
    ``max_latent_dim`` (:func:`select_structure`).

    The search differs from Beal's births and deaths in two defaults, both chosen by F and the
    S-curve reconstruction (``merge_tries=0, split_axes=0`` give Beal's search):

    - ``merge_tries=3``: merge and split-and-merge proposals when the split search stops
      (:func:`select_structure`). Measured on the Roweis S-curve, data seed 2: with Beal's random
      split directions a merge raised F from -4067 to -4042 and took the reconstruction of x from
      2.0x to 1.2x the noise floor.
    - ``split_axes=2``: a parent's first tries cut along its principal axes. Measured: F rose on
      all five Table 6 mocap actions (1000 frames, S <= 12, d <= 5; by 722 to 3753 nats) and on
      all ten S-curve runs (Roweis seeds 0 / 2 / 4: -4082 / -4042 / -4137 -> -4065 / -4016 /
      -4011); it fell on one fit, the 3000 x 36 walk poses of ``bench/fit_time.py --short``
      (298918 at S = 11 -> 295617 at S = 9). Without the split-and-merge step it folded Roweis
      seed 2 (a late split F preferred by 6.6 nats, z at 3.3x the floor), which that step undoes
      (z 1.08x).

    ``restarts`` > 1 repeats the whole procedure with seeds ``seed, seed + 1, ...`` (the
    initialisation's k-means / embedding seeds and the split draws) and keeps the fit with the
    highest F. Why: the split search is greedy and random; measured on the Roweis S-curve (data
    seed 2), fit seed 2 stopped at F = -4067 with x at 2.0x the noise floor, fit seed 1 reached
    F = -4039 at 1.2x.

    Returns:
      :class:`FitOutput` whose ``fitted`` holds the compact point parameters (posterior means of the
      active components and dimensions) and the full posterior.
    """
    from gcmfa.inference.initialise import initialise
    from gcmfa.inference.io import FittedModel
    from gcmfa.inference.posterior import posterior_means

    t0 = time.perf_counter()
    x = np.asarray(x)
    fixed = components is not None and latent_dim is not None
    k_cap = int(components) if fixed else int(max_components)
    d_cap = int(latent_dim) if fixed else int(max_latent_dim)
    config = GCMFAConfig(k_cap, d_cap, x.shape[1])
    backend = GCMFABackend(x, config, prior, dtype=dtype, max_iter=max_iter, tol=tol, noise=noise)

    def run(seed_r: int) -> SelectionResult:
        start = initialise(
            x,
            capacity=k_cap,
            latent_dim=d_cap,
            num_components=k_cap if fixed else 1,
            method=init,
            seed=seed_r,
            n_neighbors=n_neighbors,
            eigen_solver=eigen_solver,
        )
        return select_structure(
            backend,
            start.resp,
            start.latent_mean,
            key=jax.random.PRNGKey(seed_r),
            omega=omega,
            max_failures=max_failures,
            ard_threshold=ard_threshold,
            prune_dims=not fixed,
            select_components=not fixed,
            latent_source=latent_source,
            tries_per_parent=tries_per_parent,
            split_axes=split_axes,
            merge_tries=merge_tries,
            progress=progress,
        )

    result, restart_elbos = best_of_restarts(run, seed, restarts)
    seconds = time.perf_counter() - t0
    post = result.fit.state.posterior
    params = posterior_means(post)
    params = type(params)(*(np.asarray(a) for a in params))
    summary = summary_of(result, "vbgcmfa", seconds)
    summary["latent_dim"] = int(params.latent_dim)
    meta = {
        "method": "vbgcmfa",
        "elbo": float(result.elbo),
        "init": init,
        "noise": noise,
        "seed": int(seed),
        "restarts": {"count": int(restarts), "elbo": restart_elbos},
        "capacity": {"max_components": k_cap, "max_latent_dim": d_cap},
        "prior": describe_prior(backend.prior),
        "ard_rule": {
            "rule": "keep dim j iff sum_s (N_s/N) ||E[Lambda_s[:, j]]||^2 E[Sigma_s,jj] "
            "> threshold * mean_i E[Psi_ii]",
            "threshold": ard_threshold,
            "dim_variance": result.dim_variance.tolist(),
            "noise_level": result.noise_level,
            "dim_rho": result.extra["dim_rho"],
            "component_dims": result.extra["component_dims"],
        },
        "summary": {k: v for k, v in summary.items() if k != "elbo_trace"},
    }
    fitted = FittedModel(
        params=params, posterior=post, meta=meta, history=[r.to_json() for r in result.history]
    )
    return FitOutput(fitted, summary, result)
