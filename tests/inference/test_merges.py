"""Merge moves of model selection (SMEM-style, ``SearchConfig(merge_tries=...)``): the proposal,
the two merge criteria, and the acceptance rule (a merge is kept iff F rose). The audit of merges
inside a whole selection run is in test_selection.py (the recovery fit has them on by default)."""

from dataclasses import replace
from types import SimpleNamespace

import jax
import jax.numpy as jnp
import numpy as np

from gcmfa.inference.backends import Fit, GCMFABackend, VBMFABackend
from gcmfa.inference.proposals import merge_components, merge_likelihood_ratios
from gcmfa.inference.selection import BEAL_SEARCH, _Search
from gcmfa.models.types import GCMFAConfig

jax.config.update("jax_enable_x64", True)


def _planes(n=150, gap=3.0, seed=0):
    """Two parallel unit squares in 3-D (z = 0 and z = gap), points and their (u, v) coordinates."""
    rng = np.random.default_rng(seed)
    uv = rng.random((2 * n, 2))
    z = np.repeat([0.0, gap], n)
    x = np.c_[uv, z] + 0.02 * rng.standard_normal((2 * n, 3))
    return x, uv, np.repeat([0, 1], n)


def _hard(labels, k):
    return jnp.asarray(np.eye(k)[labels])


def test_merge_components_moves_the_responsibilities():
    rng = np.random.default_rng(1)
    resp = jnp.asarray(np.c_[rng.dirichlet(np.ones(3), 20), np.zeros(20)])
    new = np.asarray(merge_components(resp, 2, 0))
    np.testing.assert_allclose(new[:, 2], np.asarray(resp[:, 2] + resp[:, 0]))
    np.testing.assert_array_equal(new[:, 0], 0.0)
    np.testing.assert_array_equal(new[:, 1], np.asarray(resp[:, 1]))
    np.testing.assert_allclose(new.sum(1), 1.0)


def test_merge_score_flags_components_folded_onto_one_latent_region():
    # Plane A split in two halves laid side by side in g (a consistent embedding), plane B given
    # the same latent coordinates as A (a fold: Eq. 7 cannot tell B's points from A's).
    x, uv, plane = _planes()
    half = (uv[:, 0] > 0.5).astype(int)
    labels = np.where(plane == 0, half, 2)  # A-left 0, A-right 1, B 2
    backend = GCMFABackend(
        x, GCMFAConfig(4, 2, 3), dtype=jnp.float64, max_iter=3, noise="isotropic"
    )
    resp = jnp.concatenate([_hard(labels, 3), jnp.zeros((len(x), 1))], axis=1)
    active = jnp.array([True, True, True, False])
    fit = backend.fit(resp, jnp.asarray(uv - 0.5), None, active, None)
    m = backend.merge_scores(fit)
    np.testing.assert_allclose(m, m.T)
    assert np.all(m[3] == 0) and np.all(m[:, 3] == 0)
    # the folded pairs cost the reconstruction far more than the consistent neighbours
    assert min(m[0, 2], m[1, 2]) > 1000 * m[0, 1]


def test_vbmfa_merge_score_is_the_responsibility_cosine():
    x, _, plane = _planes(n=40)
    backend = VBMFABackend(x, GCMFAConfig(3, 2, 3), dtype=jnp.float64, max_iter=5)
    rng = np.random.default_rng(2)
    fit = backend.fit(jnp.asarray(np.c_[rng.dirichlet(np.ones(2), len(x)), np.zeros(len(x))]))
    r = np.asarray(backend.resp(fit))[:, :2]
    m = backend.merge_scores(fit)
    cos = r[:, 0] @ r[:, 1] / np.linalg.norm(r[:, 0]) / np.linalg.norm(r[:, 1])
    np.testing.assert_allclose(m[0, 1], cos, rtol=1e-10)
    np.testing.assert_allclose(np.diag(m), 0.0)
    np.testing.assert_allclose(m[:, 2], 0.0)


def test_merge_pass_rejoins_a_plane_cut_in_two():
    # One flat plane fitted by two components: one factor analyser explains it, so merging
    # them must raise F, and the pass keeps the merge and records it.
    x, uv, plane = _planes()
    x, uv = x[plane == 0], uv[plane == 0]
    backend = GCMFABackend(
        x, GCMFAConfig(3, 2, 3), dtype=jnp.float64, max_iter=200, tol=1e-7, noise="isotropic"
    )
    resp = jnp.concatenate([_hard((uv[:, 0] > 0.5).astype(int), 2), jnp.zeros((len(x), 1))], 1)
    fit = backend.fit(resp, jnp.asarray(uv - 0.5), None, jnp.array([True, True, False]), None)
    search = _Search(backend, replace(BEAL_SEARCH, merge_tries=2), jnp.asarray(uv - 0.5), None)
    merged, accepted = search.merge_pass(fit)
    assert accepted and search.merges_tried == 1
    assert backend.active(merged).sum() == 1
    assert merged.elbo > fit.elbo
    (rec,) = search.history
    assert rec.proposal == "merge" and rec.accepted
    assert rec.elbo_before == fit.elbo and rec.elbo_after == merged.elbo
    # nothing left to merge: the pass tries nothing and keeps the fit
    again, accepted = search.merge_pass(merged)
    assert again is merged and search.merges_tried == 1 and not accepted


class _CountingBackend:
    """A stand-in backend whose F counts structure, to test the merge pass's control flow.

    Data: three tight clusters on a line (x = 0, 10, 20). F = -100 per component spanning two
    clusters - 10 per cluster shared by two components + 15 per component + 0.5 per component
    entirely right of x = 20, so from the start (slot 0 spans clusters 0 and 1, slots 1 and 2
    share cluster 2) merging 1 and 2 alone loses F; the first split-merge candidate (re-splitting
    the merged slot 1 along x) beats F by 0.5, and the best one (merge, then split slot 0 along
    its long axis) reaches one cluster per component.
    """

    def __init__(self):
        rng = np.random.default_rng(0)
        centres = np.repeat([0.0, 10.0, 20.0], 20)
        self.cluster = np.repeat([0, 1, 2], 20)
        self.x = jnp.asarray(
            np.c_[centres + 0.3 * rng.standard_normal(60), rng.standard_normal(60)]
        )
        self.config = GCMFAConfig(4, 2, 2)
        self.returned = []

    def f(self, resp, active):
        labels = np.asarray(resp).argmax(1)
        comps = [k for k in np.flatnonzero(active) if (labels == k).any()]
        span = sum(len(set(self.cluster[labels == k])) > 1 for k in comps)
        shared = sum(len(set(labels[self.cluster == c])) > 1 for c in range(3))
        right = sum(bool(np.all(np.asarray(self.x)[labels == k, 0] > 20.0)) for k in comps)
        return -100.0 * span - 10.0 * shared + 15.0 * len(comps) + 0.5 * right

    def fit(self, resp, lat_mean=None, lat_cov=None, active=None, active_dims=None):
        active = np.asarray(active, bool)
        resp = np.asarray(resp) * active
        value = self.f(resp, active)
        self.returned.append(value)
        return Fit(SimpleNamespace(resp=jnp.asarray(resp), active=active), np.array([value]))

    def resp(self, fit):
        return fit.state.resp

    def active(self, fit):
        return fit.state.active.copy()

    def active_dims(self, fit):
        return np.ones(2, bool)

    def means(self, fit):
        r = np.asarray(fit.state.resp)
        return jnp.asarray((r.T @ np.asarray(self.x)) / np.maximum(r.sum(0), 1e-9)[:, None])

    def covariances(self, fit):
        r, x, mu = np.asarray(fit.state.resp), np.asarray(self.x), np.asarray(self.means(fit))
        d = x[:, None] - mu[None]
        cov = np.einsum("nk,nki,nkj->kij", r, d, d) / np.maximum(r.sum(0), 1e-9)[:, None, None]
        return jnp.asarray(cov + 1e-6 * np.eye(2))

    def scores(self, fit):
        return np.array([0.0, -1.0, 0.0, 0.0])  # slot 1 is tried first

    def merge_scores(self, fit):
        m = np.zeros((4, 4))
        m[1, 2] = m[2, 1] = 5.0  # the two components sharing cluster 2
        m[0, 1] = m[1, 0] = 1.0
        return m


def test_split_and_merge_keeps_the_best_candidate():
    be = _CountingBackend()
    labels = np.where(be.cluster < 2, 0, np.where(np.asarray(be.x)[:, 1] > 0, 1, 2))
    fit = be.fit(_hard(labels, 4), active=np.array([True, True, True, False]))
    assert fit.elbo == -100 - 10 + 45
    search = _Search(be, replace(BEAL_SEARCH, merge_tries=3), None, None)
    new, accepted = search.merge_pass(fit)
    history, tried = search.history, search.merges_tried
    assert accepted
    kinds = [r.proposal for r in history]
    assert kinds == ["merge", "split-merge"]  # the lone merge lost F, then one split-merge kept
    assert not history[0].accepted and history[0].elbo_after < fit.elbo
    # every split-merge candidate was fitted, and the one kept has the highest F of them
    candidates = be.returned[2:]
    assert tried == 1 + len(candidates) and len(candidates) >= 2
    assert new.elbo == max(candidates) == 45.0 and history[1].elbo_after == new.elbo
    labels = np.asarray(be.resp(new)).argmax(1)
    assert all(len(set(labels[be.cluster == c])) == 1 for c in range(3))
    assert len(set(labels)) == 3


def _gaussian_ell(x, w, ridge):
    """The maximised log-likelihood of one Gaussian fitted to the weighted points (the oracle)."""
    n = w.sum()
    mean = (w[:, None] * x).sum(0) / n
    cov = ((w[:, None] * (x - mean)).T @ (x - mean)) / n
    return -0.5 * n * (np.linalg.slogdet(cov + ridge * np.eye(x.shape[1]))[1] + x.shape[1])


def test_merge_likelihood_ratios_equal_direct_gaussian_fits():
    # Pooled moments (the proposal's formula) against a Gaussian fitted to the union directly.
    rng = np.random.default_rng(3)
    x = rng.standard_normal((80, 4)) @ rng.standard_normal((4, 4)) + 5.0  # off-centre
    resp = np.c_[rng.dirichlet(np.ones(3), 80), np.zeros(80)]
    ratio = np.asarray(merge_likelihood_ratios(jnp.asarray(x), jnp.asarray(resp), 0.01))
    for a in range(3):
        for c in range(3):
            if a == c:
                assert ratio[a, c] == -np.inf
                continue
            want = (_gaussian_ell(x, resp[:, a] + resp[:, c], 0.01)
                    - _gaussian_ell(x, resp[:, a], 0.01) - _gaussian_ell(x, resp[:, c], 0.01))  # fmt: skip
            np.testing.assert_allclose(ratio[a, c], want, rtol=1e-9)
    assert np.all(ratio[3] == -np.inf) and np.all(ratio[:, 3] == -np.inf)  # an empty slot


def test_likelihood_merges_rejoin_pieces_the_fold_score_ranks_last():
    # Plane A cut in two halves laid side by side in g (a consistent embedding), plane B apart.
    # The pooled-Gaussian ranking tries A's halves first; the merge raises F and is kept; the
    # next round's best pair (A with B) lowers F and stops the pass.
    x, uv, plane = _planes()
    half = (uv[:, 0] > 0.5).astype(int)
    labels = np.where(plane == 0, half, 2)
    latent = jnp.asarray(np.where(plane[:, None] == 0, uv - 0.5, uv + 1.0))
    backend = GCMFABackend(
        x, GCMFAConfig(4, 2, 3), dtype=jnp.float64, max_iter=200, tol=1e-7, noise="isotropic"
    )
    resp = jnp.concatenate([_hard(labels, 3), jnp.zeros((len(x), 1))], axis=1)
    fit = backend.fit(resp, latent, None, jnp.array([True, True, True, False]), None)
    ratio = np.asarray(merge_likelihood_ratios(backend.x, backend.resp(fit), 1e-4))
    assert ratio[0, 1] > max(ratio[0, 2], ratio[1, 2])
    config = replace(BEAL_SEARCH, likelihood_merges=1)
    search = _Search(backend, config, latent, None)
    merged, accepted = search.merge_pass(fit)
    assert accepted and backend.active(merged).sum() == 2
    first, second = search.history
    assert first.proposal == "merge" and first.accepted and {first.parent, first.child} == {0, 1}
    assert first.elbo_after > first.elbo_before and "gaussian ratio" in first.note
    assert second.proposal == "merge" and not second.accepted
    assert search.merges_tried == 2 and search.merges_accepted == 1
    # every point of plane A in one component, plane B in the other
    hard = np.asarray(backend.resp(merged)).argmax(1)
    assert len(set(hard[plane == 0])) == 1 and len(set(hard[plane == 1])) == 1
