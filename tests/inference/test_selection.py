"""Model selection: pure split/prune proposals, the parent draw, the audit trail, and recovery of
S = 3, d = 2 from data of a known GCMFA (D = 10), started at S = 1 with d_max = 5."""

from dataclasses import replace

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from scipy.linalg import subspace_angles
from sklearn.metrics import adjusted_rand_score

from gcmfa.inference.fit import FitOptions, fit_vbgcmfa
from gcmfa.inference.proposals import choose_parent, prune_components, split_component
from gcmfa.inference.selection import VBGCMFA_SEARCH
from gcmfa.models.synthetic import random_params, sample_gcmfa
from gcmfa.models.types import GCMFAConfig

jax.config.update("jax_enable_x64", True)


def test_split_component_partitions_the_parent():
    rng = np.random.default_rng(0)
    x = jnp.asarray(rng.standard_normal((50, 3)))
    resp = jnp.asarray(rng.dirichlet(np.ones(2), 50))
    resp = jnp.concatenate([resp, jnp.zeros((50, 2))], axis=1)
    means = jnp.zeros((4, 3))
    covs = jnp.broadcast_to(jnp.eye(3), (4, 3, 3))
    new, delta = split_component(jax.random.PRNGKey(1), resp, x, means, covs, 0, 2)
    new = np.asarray(new)
    np.testing.assert_allclose(new[:, 0] + new[:, 2], np.asarray(resp[:, 0]))
    np.testing.assert_array_equal(new[:, 1], np.asarray(resp[:, 1]))
    np.testing.assert_array_equal(new[:, 3], 0.0)
    side = np.asarray(x @ delta) > 0
    assert np.all(new[side, 0] == 0) and np.all(new[~side, 2] == 0)
    assert 0 < side.sum() < 50


def test_prune_components_removes_light_ones():
    resp = jnp.asarray(np.array([[0.6, 0.4, 0.0]] * 10 + [[0.95, 0.05, 0.0]] * 10))
    resp = resp.at[:, 1].set(jnp.where(jnp.arange(20) < 1, 0.5, 0.01))
    resp = resp / resp.sum(1, keepdims=True)
    new, keep = prune_components(resp, jnp.array([True, True, False]), 1.0)
    assert np.asarray(keep).tolist() == [True, False, False]
    np.testing.assert_allclose(np.asarray(new[:, 0]), 1.0)


def test_choose_parent_follows_exp_minus_omega_f():
    scores = np.array([-1.0, -2.0, -3.0, np.inf])
    cand = np.array([True, True, True, False])
    keys = jax.random.split(jax.random.PRNGKey(0), 3000)
    draws = np.array([choose_parent(k, scores, cand, 1.0) for k in keys])
    p = np.exp(-scores[:3])
    p /= p.sum()
    freq = np.bincount(draws, minlength=4) / len(draws)
    assert freq[3] == 0
    np.testing.assert_allclose(freq[:3], p, atol=0.03)


@pytest.fixture(scope="session")
def recovery():
    true = random_params(jax.random.PRNGKey(0), GCMFAConfig(3, 2, 10), dtype=jnp.float64)
    x, _, s = sample_gcmfa(jax.random.PRNGKey(1), true, 450)
    options = FitOptions(
        max_components=5,
        max_latent_dim=5,
        init="pca",
        seed=0,
        dtype=jnp.float64,
        max_iter=200,
        tol=1e-5,
        search=replace(VBGCMFA_SEARCH, max_failures=4),
    )
    out = fit_vbgcmfa(np.asarray(x), options)
    return true, np.asarray(x), np.asarray(s), out


def test_recovers_three_components_and_two_dims(recovery):
    true, x, s, out = recovery
    sel = out.selection
    assert sel.num_components == 3
    post = sel.fit.state
    labels = np.asarray(post.local.resp).argmax(1)
    assert adjusted_rand_score(s, labels) >= 0.95
    # every component uses two latent dimensions by the ARD rule (see selection's docstring)
    assert sel.extra["component_dims"] == [2, 2, 2]
    assert out.summary["num_components"] == 3


def test_recovered_covariances_and_subspaces(recovery):
    true, x, s, out = recovery
    fitted = out.fitted.params
    labels = np.asarray(out.selection.fit.state.local.resp).argmax(1)
    active = np.flatnonzero(np.asarray(out.selection.fit.state.posterior.active))
    true_cov = np.asarray(true.component_covariances())
    fit_cov = np.asarray(fitted.component_covariances())
    for k in range(3):
        slot = np.bincount(labels[s == k]).argmax()
        j = int(np.flatnonzero(active == slot)[0])
        rel = np.linalg.norm(fit_cov[j] - true_cov[k]) / np.linalg.norm(true_cov[k])
        assert rel < 0.25
        # principal subspace of the fitted component vs the true loadings
        evals, evecs = np.linalg.eigh(fit_cov[j] - np.diag(fitted.noise_variances))
        angles = subspace_angles(evecs[:, -2:], np.asarray(true.loadings[k]))
        assert np.degrees(angles.max()) < 10.0
        np.testing.assert_allclose(fitted.means[j], np.asarray(true.means[k]), atol=0.3)


def test_history_audit(recovery):
    _, _, _, out = recovery
    history = out.selection.history
    assert history[0].proposal == "initial" and history[0].num_components == 1
    splits = [r for r in history if r.proposal == "split"]
    assert len(splits) == out.summary["splits_tried"] >= 2
    for r in splits:
        rose = np.isfinite(r.elbo_after) and r.elbo_after > r.elbo_before
        assert r.accepted == rose
    accepted = [r for r in history if r.accepted and r.proposal == "split"]
    assert len(accepted) == out.summary["splits_accepted"] >= 2
    # merges (on by default, merge_tries=3): counted, and accepted iff F rose
    merges = [r for r in history if r.proposal in ("merge", "split-merge")]
    # every lone merge is recorded; of the split-and-merge candidates only the one kept
    assert out.summary["merges_tried"] >= len(merges) >= 1
    assert sum(r.accepted for r in merges) == out.summary["merges_accepted"]
    for r in merges:
        assert r.accepted == bool(np.isfinite(r.elbo_after) and r.elbo_after > r.elbo_before)
    # the bound of the kept model only ever rises along accepted splits and merges
    path = [history[0].elbo_after] + [
        r.elbo_after
        for r in history
        if r.accepted and r.proposal in ("split", "merge", "split-merge")
    ]
    assert np.all(np.diff(path) > 0)
    # the saved history is JSON-able and matches
    assert out.fitted.history[0]["proposal"] == "initial"


def test_search_resumes_after_ard_pruning(recovery):
    # d_max = 5: the first pruning comes before a split proposal, and every split after a pruning
    # is judged at the pruned structure
    _, _, _, out = recovery
    history = out.selection.history
    prunes = [i for i, r in enumerate(history) if r.proposal == "prune_dims"]
    assert prunes and history[prunes[0]].latent_dim < 5
    assert history[prunes[0]].elbo_after > history[prunes[0]].elbo_before
    later = [i for i, r in enumerate(history) if r.proposal == "split" and i > prunes[0]]
    assert later
    for i in later:
        last = max(j for j in prunes if j < i)
        assert history[i].latent_dim == history[last].latent_dim


def test_split_along_a_principal_axis():
    key = jax.random.PRNGKey(3)
    x = jax.random.normal(key, (400, 3)) * jnp.array([3.0, 1.0, 0.2])
    resp = jnp.zeros((400, 2)).at[:, 0].set(1.0)
    cov = jnp.stack([jnp.cov(x.T), jnp.eye(3)])
    means = jnp.zeros((2, 3))
    for axis, expect in ((0, 0), (1, 1)):
        new, delta = split_component(key, resp, x, means, cov, 0, 1, axis)
        assert abs(float(delta[expect])) > 0.99 * float(jnp.linalg.norm(delta))
        np.testing.assert_array_equal(np.asarray(new[:, 1] > 0), np.asarray(x @ delta > 0))
    _, delta = split_component(key, resp, x, means, cov, 0, 1, -1)  # Beal's random draw
    assert abs(float(delta[0])) < 0.999 * float(jnp.linalg.norm(delta))


def test_restarts_keep_the_highest_bound(recovery):
    true, x, _, _ = recovery
    base = FitOptions(max_components=4, max_latent_dim=3, init="pca", dtype=jnp.float64,
                      max_iter=60, tol=1e-4, search=replace(VBGCMFA_SEARCH, max_failures=2))  # fmt: skip
    one = [fit_vbgcmfa(x, replace(base, seed=s)).summary["elbo"] for s in (5, 6)]
    best = fit_vbgcmfa(x, replace(base, seed=5, restarts=2))
    np.testing.assert_allclose(best.fitted.meta["restarts"]["elbo"], one, rtol=1e-9)
    assert best.summary["elbo"] == max(one)
    with pytest.raises(ValueError, match="restarts"):
        replace(base, restarts=0)
