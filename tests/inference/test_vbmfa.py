"""Beal's VBMFA (post-coordination step 1): monotone bound, FA oracle, births and deaths."""

from dataclasses import replace

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from sklearn.decomposition import FactorAnalysis
from sklearn.metrics import adjusted_rand_score

from gcmfa.inference import vbmfa as V
from gcmfa.inference.backends import VBMFABackend
from gcmfa.inference.initialise import kmeans_responsibilities
from gcmfa.inference.selection import BEAL_SEARCH, select_structure
from gcmfa.models.priors import default_prior
from gcmfa.models.synthetic import random_params, sample_gcmfa
from gcmfa.models.types import GCMFAConfig

jax.config.update("jax_enable_x64", True)
K, D_MAX, D = 5, 3, 6


@pytest.fixture(scope="module")
def data():
    p = random_params(jax.random.PRNGKey(10), GCMFAConfig(3, 2, D), dtype=jnp.float64)
    x, _, s = sample_gcmfa(jax.random.PRNGKey(11), p, 300)
    return np.asarray(x), np.asarray(s)


@pytest.mark.parametrize("isotropic", [False, True])
def test_bound_monotone_every_update(data, isotropic):
    x, _ = data
    cfg = V.VBMFAConfig(K, D_MAX, D, isotropic_noise=isotropic)
    prior = default_prior(x, D_MAX, dtype=jnp.float64)
    resp = kmeans_responsibilities(x, 3, K, seed=1)
    xj = jnp.asarray(x)
    st = V.init_from_responsibilities(jnp.asarray(resp), xj, prior, cfg)
    st, f = V.vbmfa_step(st, xj, prior, cfg)
    f = float(f)
    updates = [jax.jit(u, static_argnames="config") for u in V.UPDATES]
    total = jax.jit(
        lambda st, x, p, config: V.bound(st, x, p, config).total, static_argnames="config"
    )
    for _ in range(8):
        for name, update in zip([u.__name__ for u in V.UPDATES], updates, strict=True):
            st = update(st, xj, prior, config=cfg)
            new = float(total(st, xj, prior, config=cfg))
            assert new >= f - 1e-7 * abs(f), name
            f = new
    if isotropic:
        assert np.ptp(np.asarray(st.noise_var)) == 0.0


def test_sweeps_monotone_and_converge(data):
    x, _ = data
    prior = default_prior(x, D_MAX, dtype=jnp.float64)
    cfg = V.VBMFAConfig(K, D_MAX, D)
    _, trace = V.fit_vbmfa(
        jnp.asarray(kmeans_responsibilities(x, 3, K)),
        jnp.asarray(x),
        prior,
        cfg,
        max_iter=400,
        tol=1e-9,
    )
    assert np.all(np.diff(trace) >= -1e-7 * np.abs(trace[1:]))


def test_single_component_matches_factor_analysis():
    rng = np.random.default_rng(0)
    w = rng.standard_normal((D, 2))
    x = rng.standard_normal((2000, 2)) @ w.T + rng.standard_normal((2000, D)) * 0.3 + 1.0
    prior = default_prior(x, 2, dtype=jnp.float64)
    cfg = V.VBMFAConfig(2, 2, D)
    resp = np.zeros((2000, 2))
    resp[:, 0] = 1.0
    st, _ = V.fit_vbmfa(jnp.asarray(resp), jnp.asarray(x), prior, cfg, max_iter=300, tol=1e-9)
    cov = np.asarray(V.component_covariances(st))[0]
    fa = FactorAnalysis(2).fit(x)
    assert np.mean(np.abs(cov - fa.get_covariance())) < 0.02
    np.testing.assert_allclose(np.asarray(V.component_means(st))[0], x.mean(0), atol=0.01)


def test_birth_and_death_select_three_components(data):
    x, s = data
    backend = VBMFABackend(x, GCMFAConfig(K, D_MAX, D), max_iter=300, tol=1e-7)
    resp0 = kmeans_responsibilities(x, 1, K)
    search = replace(BEAL_SEARCH, max_failures=6)
    res = select_structure(backend, resp0, None, search, key=jax.random.PRNGKey(0))
    assert res.num_components == 3
    labels = np.asarray(backend.resp(res.fit)).argmax(1)
    assert adjusted_rand_score(s, labels) >= 0.95
    for rec in res.history:
        if rec.proposal == "split":
            assert rec.accepted == (rec.elbo_after > rec.elbo_before)
