"""Model selection by F: splits, merges, deaths, ARD (longer than 450 lines because its moves share one search state).

The search (paper Sect. 5.1.1; DESIGN §4; Beal's VBMFA birth and death, notes/model_anchors.md
§1.1), configured by one :class:`SearchConfig`, on a :class:`~gcmfa.inference.backends.Backend`:

1. Start from S = 1 in a capacity of K slots and d_max latent dimensions; converge.
2. **Split** a parent drawn with probability $\\propto \\exp(-\\omega F_s)$ ($F_s$: its share of the
   local bound per point) among the components not tried since the last accepted split, as
   Beal's birth (:func:`~gcmfa.inference.proposals.split_component`); re-converge.
3. **Accept iff F rose** (F includes $KL[q(\\pi) \\| p(\\pi)]$ over the current S: gotcha 19).
4. **Death**: after every convergence, components with mass $N_s < 1$ are removed (Beal's
   ``removal = 1``) and the fit re-converged.
5. **Stop** when every component has failed since the last accepted split, after ``max_failures``
   consecutive failures, or when the capacity is full; then **merge** (SMEM), and resume the
   splits after an accepted merge.
6. **ARD**: the dimensions the rule of :mod:`gcmfa.inference.backends` reads as inactive are
   masked and the fit re-converged; if one was, the search resumes at the pruned structure.

Every step appends a :class:`Record` (proposal, parent and child slots, F before and after,
accepted, S, d) to an auditable history; records are built in one place (:meth:`_Search.record`).
"""

from __future__ import annotations

import dataclasses
import time
from collections.abc import Callable
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np
from jax import Array

from gcmfa.inference.backends import ARDReport, Backend, Fit, active_dimensions
from gcmfa.inference.proposals import (
    choose_parent,
    merge_components,
    merge_likelihood_ratios,
    prune_components,
    split_component,
)

__all__ = [
    "BEAL_SEARCH",
    "Record",
    "SearchConfig",
    "SelectionResult",
    "TABLE6_SEARCH",
    "VBGCMFA_SEARCH",
    "select_structure",
]

# ----------------------------------------------------------------------------- configuration


@dataclasses.dataclass(frozen=True)
class SearchConfig:
    """How :func:`select_structure` searches (the defaults are Beal's VBMFA search, :data:`BEAL_SEARCH`).

    The measurements behind the departures from Beal's search are in ``docs/decisions.md``
    ("Model search"); each line below says what a setting does and why in one sentence.

    Attributes:
      omega: temperature of the parent draw $\\propto \\exp(-\\omega F_s)$ (paper Sect. 5.1.1).
      max_failures: stop after this many consecutive rejected splits.
      death_threshold: remove components with responsibility mass below this (points; Beal: 1).
      ard_threshold: the ARD rule's multiple of the mean noise variance (1: PPCA's rule).
      prune_dims: mask the inactive latent dimensions and re-converge when the search stops.
      select_components: ``False`` fits the initial structure only (fixed S).
      latent_source: the latent means a proposal starts from: ``"current"`` (the converged
        q(g_n)) or ``"initial"`` (the LLE/PCA initialisation, again).
      tries_per_parent: rejected splits (each with a fresh random direction) a component may
        have in one pass before it counts as tried. 1 is Beal's rule; a random direction often
        cuts a strip-like component along its flat axis, which F rejects.
      split_axes: the first ``split_axes`` tries of a parent in a pass cut along its local
        principal axes (largest variance first); later tries draw Beal's random direction. 0 is
        Beal's rule; the axes cover a curved strip where random cuts stop early.
      search_after_pruning: when the ARD pruning masks a dimension, resume the split search at
        the pruned structure: a dead dimension costs its share of F in every component, so splits
        judged at d_max stop early. (Pruning after every split traps small S at too small d.)
      merge_tries: when the split search stops, try merging the ``merge_tries`` best-scoring
        pairs of the backend's ``merge_scores``, and merge plus split for the top pair
        (:meth:`_Search.merge_pass`); accepted iff F rose, then the split search resumes. 0 is
        Beal's (no merges); merges undo the folds greedy splits leave (SMEM, Ueda et al. 2000).
      likelihood_merges: when those raised no F, try merging the ``likelihood_merges`` pairs
        one pooled Gaussian explains best
        (:func:`~gcmfa.inference.proposals.merge_likelihood_ratios`), again after every accepted
        one, until none raises F. 0: none. Greedy splits from S = 1 leave flat pieces of one
        component, which the fold score ranks last.
    """

    omega: float = 1.0
    max_failures: int = 20
    death_threshold: float = 1.0
    ard_threshold: float = 1.0
    prune_dims: bool = True
    select_components: bool = True
    latent_source: str = "current"
    tries_per_parent: int = 1
    split_axes: int = 0
    search_after_pruning: bool = True
    merge_tries: int = 0
    likelihood_merges: int = 0

    def __post_init__(self):
        if self.latent_source not in ("current", "initial"):
            raise ValueError("latent_source must be 'current' or 'initial'")
        for name in ("max_failures", "tries_per_parent", "split_axes", "merge_tries",
                     "likelihood_merges"):  # fmt: skip
            if getattr(self, name) < 0:
                raise ValueError(f"{name} must be >= 0, got {getattr(self, name)}")

    def fixed(self) -> SearchConfig:
        """The same settings with the structure fixed (no splits, merges or pruning)."""
        return dataclasses.replace(self, select_components=False, prune_dims=False)


BEAL_SEARCH = SearchConfig()
"""Beal's VBMFA search: random split directions, one try per parent, no merges."""

VBGCMFA_SEARCH = SearchConfig(
    split_axes=2, merge_tries=3, tries_per_parent=3, latent_source="initial", likelihood_merges=3
)
"""The VBGCMFA's default search: Beal's with principal-axis splits (three tries per parent and
pass, so that both axes are tried before a random direction), proposals started from the initial
latent coordinates, and merges (the fold score's, then the pooled-Gaussian ranking's). Principal
axes and fold merges were chosen by F and the S-curve reconstruction (Roweis seeds 0, 2, 4 and
the Table 6 mocap actions); the three tries, the initial latents and the likelihood merges on
the development half of the selection panel (``bench/selection_panel.py --half dev``;
``docs/decisions.md``, "One set of defaults")."""

TABLE6_SEARCH = SearchConfig(split_axes=2, merge_tries=3)
"""The search the Table 6 models were fitted and their capacities chosen with (the VBGCMFA's
default before the selection panel); kept so that the table reruns as measured."""

# ----------------------------------------------------------------------------- history


class Record(NamedTuple):
    """One audited step of model selection."""

    step: int
    proposal: str  # "initial", "fixed", "split", "merge", "split-merge", "death", "prune_dims"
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
            for k, v in self._asdict().items()
        }


class SelectionResult(NamedTuple):
    """The outcome of :func:`select_structure`.

    :param fit: the backend's :class:`~gcmfa.inference.backends.Fit` of the chosen structure.
    :param history: the :class:`Record` of every step.
    :param elbo_trace: F per sweep of the final re-convergence.
    :param iterations: sweeps over all fits.
    :param active_dims: (d_max,) bool, the dimensions the ARD rule keeps.
    :param dim_variance: $v_j$ of the ARD rule, (d_max,); ``noise_level`` its $\\bar\\Psi$.
    :param extra: ``dim_rho``, ``capacity``, ``component_dims``, ``dim_variance_final``.
    """

    fit: Fit
    history: list[Record]
    elbo: float
    elbo_trace: np.ndarray
    iterations: int
    splits_tried: int
    splits_accepted: int
    merges_tried: int
    merges_accepted: int
    num_components: int
    latent_dim: int
    active_dims: np.ndarray
    dim_variance: np.ndarray
    noise_level: float
    seconds: float
    extra: dict


# ----------------------------------------------------------------------------- the search


class _Search:
    """The state of one :func:`select_structure` run: the backend, the history, the counters."""

    def __init__(self, backend: Backend, config: SearchConfig, init_latent, progress):
        self.backend, self.config, self.progress = backend, config, progress
        self.init_latent = init_latent
        self.history: list[Record] = []
        self.sweeps = 0
        self.splits_tried = self.splits_accepted = self.merges_tried = self.merges_accepted = 0

    # -- bookkeeping -----------------------------------------------------------------------------
    def record(self, proposal, *, before, after: Fit | float, accepted, num_components, t0,
               parent=None, child=None, latent_dim=None, iterations=None, note="",
               into: list | None = None) -> None:  # fmt: skip
        """Build the :class:`Record` of one step; append it to the history (and report it) or to
        ``into``. ``after`` is the candidate fit (its F and sweeps) or F itself."""
        fit = after if isinstance(after, Fit) else None
        rec = Record(
            step=len(self.history if into is None else into),
            proposal=proposal,
            parent=parent,
            child=child,
            elbo_before=before,
            elbo_after=fit.elbo if fit is not None else after,
            accepted=accepted,
            num_components=int(num_components),
            latent_dim=int(latent_dim),
            iterations=int(len(fit.trace) - 1 if iterations is None else iterations),
            seconds=time.perf_counter() - t0,
            note=note,
        )
        if into is not None:
            into.append(rec)
            return
        self.history.append(rec)
        if self.progress is not None and proposal != "death":
            self.progress(rec)

    def converge(self, resp, latent_mean, latent_cov, active, active_dims) -> Fit:
        fit = self.backend.fit(resp, latent_mean, latent_cov, active, active_dims)
        self.sweeps += len(fit.trace) - 1
        return fit

    def latents(self, fit: Fit):
        """Where a proposal's latent means start (``SearchConfig.latent_source``)."""
        if self.config.latent_source == "initial" or self.init_latent is None:
            return self.init_latent, None
        return self.backend.latent(fit)

    def num_dims(self, fit: Fit) -> int:
        return int(np.sum(self.backend.active_dims(fit)))

    # -- deaths ------------------------------------------------------------------------------------
    def remove_dead(self, fit: Fit, into: list | None = None) -> Fit:
        """Apply Beal's death rule until no active component has mass below the threshold."""
        b, threshold = self.backend, self.config.death_threshold
        for _ in range(b.config.num_components):
            active = b.active(fit)
            mass = np.asarray(jnp.sum(b.resp(fit), axis=0))
            dead = active & (mass < threshold)
            if not dead.any():
                return fit
            t0 = time.perf_counter()
            new_resp, keep = prune_components(b.resp(fit), jnp.asarray(active), threshold)
            before = fit.elbo
            fit = b.refit_masked(fit, new_resp, keep, b.active_dims(fit))
            self.sweeps += len(fit.trace) - 1
            note = f"removed slots {np.flatnonzero(dead).tolist()}"
            self.record("death", before=before, after=fit, accepted=True, t0=t0,
                        parent=int(np.flatnonzero(dead)[0]), num_components=np.sum(keep),
                        latent_dim=self.num_dims(fit), note=note, into=into)  # fmt: skip
        return fit

    def refit(self, fit: Fit, resp, active) -> tuple[Fit, int, int]:
        """Re-converge a proposal (responsibilities ``resp`` over the ``active`` slots) and apply
        the death rule; returns ``(fit, deaths, sweeps of the first re-convergence)``."""
        lat_mean, lat_cov = self.latents(fit)
        dims = jnp.asarray(self.backend.active_dims(fit))
        cand = self.converge(resp, lat_mean, lat_cov, jnp.asarray(active), dims)
        deaths: list[Record] = []
        n_it = len(cand.trace) - 1
        return self.remove_dead(cand, into=deaths), len(deaths), n_it

    # -- splits ------------------------------------------------------------------------------------
    def split_proposal(self, fit: Fit, key, parent: int, child: int, axis: int):
        """Beal's birth of slot ``child`` from ``parent``: ``(resp, active)``, or ``None`` when
        either side would hold fewer than ``death_threshold`` points."""
        b = self.backend
        new_resp, _ = split_component(
            key, b.resp(fit), b.x, b.means(fit), b.covariances(fit), parent, child, axis
        )
        new_mass = np.asarray(jnp.sum(new_resp, axis=0))
        if min(new_mass[parent], new_mass[child]) < self.config.death_threshold:
            return None
        active = b.active(fit).copy()
        active[child] = True
        return new_resp, active

    def split_pass(self, fit: Fit, key: Array) -> tuple[Fit, Array]:
        """Steps 2-5: split until a full pass over the components fails (or the capacity is full)."""
        b, cfg = self.backend, self.config
        tried: set[int] = set()
        rejections: dict[int, int] = {}
        failures = 0
        while cfg.select_components and failures < cfg.max_failures:
            active = b.active(fit)
            if active.all():
                break  # capacity full
            mass = np.asarray(jnp.sum(b.resp(fit), axis=0))
            candidates = active & (mass >= 2 * cfg.death_threshold)
            candidates[list(tried)] = False
            if not candidates.any():
                break  # a full pass over the components without an accepted split
            key, k_parent, k_dir = jax.random.split(key, 3)
            parent = choose_parent(k_parent, b.scores(fit), candidates, cfg.omega)
            child = int(np.flatnonzero(~active)[0])
            t0 = time.perf_counter()
            tries = rejections.get(parent, 0)
            axis = tries if tries < cfg.split_axes else -1
            proposal = self.split_proposal(fit, k_dir, parent, child, axis)
            self.splits_tried += 1
            before = fit.elbo
            if proposal is None:
                cand, accepted, after, n_it, note = None, False, float("nan"), 0, "degenerate split"
            else:
                cand, deaths, n_it = self.refit(fit, *proposal)
                after = cand.elbo
                accepted = bool(np.isfinite(after) and after > before)
                note = f"{deaths} death(s) during re-convergence" if deaths else ""
            self.record("split", before=before, after=after, accepted=accepted, t0=t0,
                        parent=parent, child=child, iterations=n_it, note=note,
                        num_components=(b.active(cand) if accepted else active).sum(),
                        latent_dim=self.num_dims(fit))  # fmt: skip
            if accepted:
                grew = b.active(cand).sum() > active.sum()
                fit = cand
                self.splits_accepted += 1
                if grew:
                    tried.clear()
                    rejections.clear()
                    failures = 0
                else:  # F rose but a death undid the split: no net growth, keep counting
                    tried.add(parent)
                    failures += 1
            else:
                rejections[parent] = rejections.get(parent, 0) + 1
                if rejections[parent] >= cfg.tries_per_parent:
                    tried.add(parent)
                failures += 1
        return fit, key

    # -- merges ------------------------------------------------------------------------------------
    def merge(self, fit: Fit, a: int, c: int, label: str) -> tuple[Fit, bool]:
        """Merge slots ``a`` and ``c`` (the lighter into the heavier), re-converge, record the
        proposal (``label`` opens its note) and accept iff F rose: ``(candidate, accepted)``."""
        b = self.backend
        active = b.active(fit)
        mass = np.asarray(jnp.sum(b.resp(fit), axis=0))
        keep, drop = (a, c) if mass[a] >= mass[c] else (c, a)
        t0 = time.perf_counter()
        merged_active = active.copy()
        merged_active[drop] = False
        merged, deaths, _ = self.refit(fit, merge_components(b.resp(fit), keep, drop),
                                       merged_active)  # fmt: skip
        self.merges_tried += 1
        accepted = bool(np.isfinite(merged.elbo) and merged.elbo > fit.elbo)
        self.merges_accepted += int(accepted)
        note = label + (f"; {deaths} death(s)" if deaths else "")
        self.record("merge", before=fit.elbo, after=merged, accepted=accepted, t0=t0,
                    parent=keep, child=drop, note=note, latent_dim=self.num_dims(fit),
                    num_components=(b.active(merged) if accepted else active).sum())  # fmt: skip
        return merged, accepted

    def likelihood_merge_pass(self, fit: Fit) -> tuple[Fit, int]:
        """Step 5a: merge the pairs one Gaussian explains best while F rises
        (``SearchConfig.likelihood_merges`` tries per round). Returns ``(fit, merges accepted)``."""
        b, tries, accepted_total = self.backend, self.config.likelihood_merges, 0
        if tries == 0:
            return fit, 0
        for _ in range(b.config.num_components):
            active = b.active(fit)
            ratio = np.asarray(merge_likelihood_ratios(b.x, b.resp(fit), b.ard(fit).noise_level),
                               np.float64)  # fmt: skip
            ratio = np.where(np.triu(np.outer(active, active), 1), ratio, -np.inf)
            order = np.argsort(-ratio, axis=None)[: min(tries, int(np.isfinite(ratio).sum()))]
            for flat in order:
                a, c = (int(v) for v in np.unravel_index(flat, ratio.shape))
                merged, accepted = self.merge(fit, a, c, f"gaussian ratio={ratio[a, c]:.4g}")
                if accepted:
                    fit, accepted_total = merged, accepted_total + 1
                    break
            else:
                break  # no pair of this round raised F (or no pair left)
        return fit, accepted_total

    def merge_pass(self, fit: Fit) -> tuple[Fit, bool]:
        """Step 5a: try the ``merge_tries`` highest-scoring pairs of ``merge_scores`` in order; keep
        the first proposal that raises F. Returns ``(fit, accepted)``.

        Each pair is first merged alone (S - 1). If that lowers F for the highest-scoring pair, the
        merge is combined with a split (SMEM's split-and-merge, S unchanged): the merged fit's
        ``merge_tries`` worst-fitting components (lowest per-point share of F) are each cut along
        their first two principal axes into the freed slot, and the candidate with the highest F
        is kept if it beats the current F (only that one is recorded). The best, not the first:
        on Roweis' S-curve the first candidate to raise F did so with a new fold
        (``docs/decisions.md``, "Model search"). If none of these raised F, the likelihood
        merges (:meth:`likelihood_merge_pass`).
        """
        b, tries = self.backend, self.config.merge_tries
        scores = np.array(b.merge_scores(fit), dtype=np.float64)
        active = b.active(fit)
        upper = np.triu(np.outer(active, active), 1) & (scores > 0)
        order = np.argsort(-np.where(upper, scores, -np.inf), axis=None)[: int(upper.sum())]

        for pair, flat in enumerate(order[:tries]):
            a, c = (int(v) for v in np.unravel_index(flat, scores.shape))
            merged, accepted = self.merge(fit, a, c, f"score={scores[a, c]:.4g}")
            if accepted:
                return merged, True
            if pair > 0 or not np.isfinite(merged.elbo):
                continue  # split-and-merge only for the highest-scoring pair
            # split-and-merge: re-use the freed slot for a split of a badly fitted component; all
            # candidates are fitted and the best kept (the first to raise F can be another fold)
            m_active = b.active(merged)
            child = int(np.flatnonzero(~m_active)[0])
            shares = np.asarray(b.scores(merged), dtype=np.float64)
            parents = [int(p) for p in np.argsort(shares) if m_active[p] and np.isfinite(shares[p])]
            best, fitted = None, 0
            for parent in parents[:tries]:
                for axis in (0, 1):
                    t0 = time.perf_counter()
                    key = jax.random.PRNGKey(0)  # unused for principal axes
                    proposal = self.split_proposal(merged, key, parent, child, axis)
                    if proposal is None:
                        continue
                    cand, deaths, _ = self.refit(merged, *proposal)
                    fitted += 1
                    rose = bool(np.isfinite(cand.elbo) and cand.elbo > fit.elbo)
                    if rose and (best is None or cand.elbo > best[0].elbo):
                        best = (cand, parent, axis, deaths, t0)
            self.merges_tried += fitted
            if best is not None:
                cand, parent, axis, deaths, t0 = best
                keep, drop = self.history[-1].parent, self.history[-1].child  # merge()'s record
                note = (
                    f"merged {keep}+{drop} (score={scores[a, c]:.4g}), split {parent} along "
                    f"axis {axis}, the best of {fitted}" + (f"; {deaths} death(s)" if deaths else "")
                )
                self.record("split-merge", before=fit.elbo, after=cand, accepted=True, t0=t0,
                            parent=parent, child=child, note=note, latent_dim=self.num_dims(fit),
                            num_components=b.active(cand).sum())  # fmt: skip
                self.merges_accepted += 1
                return cand, True
        fit, pooled = self.likelihood_merge_pass(fit)
        return fit, pooled > 0

    # -- ARD ---------------------------------------------------------------------------------------
    def ard_prune(self, fit: Fit) -> tuple[Fit, np.ndarray, ARDReport, bool]:
        """Step 6: mask the dimensions the ARD rule reads as inactive and re-converge.

        Returns ``(fit, dims, report, changed)``: the (pruned) fit, the dimensions the rule keeps,
        the rule's inputs (before the pruning) and whether a dimension was masked.
        """
        b, cfg = self.backend, self.config
        rep = b.ard(fit)
        current = b.active_dims(fit)
        dims = active_dimensions(rep.dim_variance, rep.noise_level, cfg.ard_threshold) & current
        if not (cfg.prune_dims and dims.any() and (dims != current).any()):
            return fit, dims, rep, False
        t0 = time.perf_counter()
        pruned = b.mask_dims(fit, dims)
        if pruned is None:  # a backend whose latent columns are not shared coordinates
            return fit, dims, rep, False
        self.sweeps += len(pruned.trace) - 1
        pruned = self.remove_dead(pruned)
        note = (
            f"v_j={np.round(rep.dim_variance, 6).tolist()} noise={rep.noise_level:.6g} "
            f"E[rho_j]={np.round(rep.rho, 4).tolist()} kept={dims.tolist()}"
        )
        self.record("prune_dims", before=fit.elbo, after=pruned, accepted=True, t0=t0,
                    num_components=b.active(pruned).sum(), latent_dim=dims.sum(), note=note)  # fmt: skip
        return pruned, dims, rep, True


def select_structure(
    backend: Backend,
    init_resp,
    init_latent=None,
    config: SearchConfig = BEAL_SEARCH,
    *,
    key: Array | None = None,
    progress: Callable[[Record], None] | None = None,
) -> SelectionResult:
    """Choose S by splits, merges and deaths and d by ARD, accepting a proposal iff F rose.

    Args:
      backend: a :class:`~gcmfa.inference.backends.Backend` (the VBGCMFA's or the VBMFA's).
      init_resp: (N, K) initial responsibilities (one column for S = 1).
      init_latent: (N, d) initial latent means (LLE/PCA; the GCMFA backend needs them).
      config: :class:`SearchConfig` (default: Beal's search).
      key: PRNG key of the parent draws and split directions (default key 0).
      progress: optional callable ``progress(record)`` called after every step but deaths.

    Returns:
      :class:`SelectionResult`.
    """
    key = jax.random.PRNGKey(0) if key is None else key
    t_start = time.perf_counter()
    search = _Search(backend, config, init_latent, progress)
    k_cap, d_cap = backend.config.num_components, backend.config.latent_dim

    t0 = time.perf_counter()
    init_resp = jnp.asarray(init_resp)
    active0 = np.asarray(jnp.sum(init_resp, axis=0) > 0)
    fit = search.converge(init_resp, init_latent, None, jnp.asarray(active0), None)
    search.record("initial" if config.select_components else "fixed", before=None, after=fit,
                  accepted=True, t0=t0, num_components=active0.sum(),
                  latent_dim=search.num_dims(fit))  # fmt: skip
    fit = search.remove_dead(fit)

    # Search phases: split until the search stops, merge, prune by the ARD rule, and, if that
    # masked a dimension, search again at the pruned structure (``search_after_pruning``).
    for _phase in range(d_cap + 1):
        for _round in range(k_cap + 1):  # each accepted merge frees a slot; F rises strictly
            fit, key = search.split_pass(fit, key)
            if not (config.select_components and config.merge_tries + config.likelihood_merges):
                break
            fit, merged = search.merge_pass(fit)
            if not merged:
                break
        fit, dims, rule, changed = search.ard_prune(fit)
        if not (changed and config.search_after_pruning and config.select_components):
            break
    final = backend.ard(fit)
    comp_dims = np.sum(final.per_component > config.ard_threshold * final.noise_level, axis=1)
    return SelectionResult(
        fit=fit,
        history=search.history,
        elbo=fit.elbo,
        elbo_trace=np.asarray(fit.trace),
        iterations=search.sweeps,
        splits_tried=search.splits_tried,
        splits_accepted=search.splits_accepted,
        merges_tried=search.merges_tried,
        merges_accepted=search.merges_accepted,
        num_components=int(backend.active(fit).sum()),
        latent_dim=int(dims.sum()),
        active_dims=dims,
        dim_variance=np.asarray(rule.dim_variance),
        noise_level=rule.noise_level,
        seconds=time.perf_counter() - t_start,
        extra={
            "dim_rho": np.asarray(rule.rho).tolist(),
            "capacity": [k_cap, d_cap],
            "component_dims": comp_dims[backend.active(fit)].tolist(),
            "dim_variance_final": np.asarray(final.dim_variance).tolist(),
        },
    )
