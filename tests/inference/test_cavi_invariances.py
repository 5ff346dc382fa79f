"""Invariances of CAVI: translating the data shifts only the means; permuting rows changes nothing.

Float64, one capacity (K = 3, d = 3, D = 5) with S = 2, d = 2 active, a fixed number of sweeps
from the same initial local factors. The default prior puts mu* at the data mean, so it
translates with the data.
"""

import warnings

import jax

jax.config.update("jax_enable_x64", True)

import jax.numpy as jnp  # noqa: E402
import numpy as np  # noqa: E402
import pytest  # noqa: E402
from _cavi_testutils import CAPACITY, make_problem  # noqa: E402

from gcmfa.inference import cavi_driver  # noqa: E402
from gcmfa.models.priors import default_prior  # noqa: E402

SWEEPS = 15


def _fit(x, prior, init):
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", cavi_driver.ConvergenceWarning)
        return cavi_driver.fit_cavi(
            x, CAPACITY, prior, init, max_iter=SWEEPS, tol=0.0, dtype=jnp.float64, progress=False
        )


@pytest.fixture(scope="module")
def base():
    x, prior, state = make_problem(7, 2, 2)
    fitted, trace = _fit(x, prior, state)
    return x, prior, state, fitted, trace


def test_translation_shifts_only_the_means(base):
    x, prior, state, fitted, trace = base
    shift = jnp.asarray(np.random.default_rng(1).normal(size=x.shape[1]) * 50.0)
    x2 = x + shift
    prior2 = default_prior(x2, CAPACITY.latent_dim, dtype=jnp.float64)
    np.testing.assert_allclose(prior2.means.mean, prior.means.mean + shift, rtol=1e-12)
    init2 = cavi_driver.init_state(
        x2,
        CAPACITY,
        prior2,
        state.local.resp,
        state.local.latent_mean,
        latent_cov=state.local.latent_cov,
        active=state.posterior.active,
        active_dims=state.posterior.active_dims,
        dtype=jnp.float64,
    )
    moved, trace2 = _fit(x2, prior2, init2)
    np.testing.assert_allclose(trace2, trace, rtol=1e-9)
    a, b = fitted.posterior, moved.posterior
    act = np.asarray(a.active)
    mu_a, mu_b = a.loadings.mean[..., -1], b.loadings.mean[..., -1]
    np.testing.assert_allclose(mu_b[act], mu_a[act] + shift, atol=1e-7)
    np.testing.assert_allclose(b.loadings.mean[..., :-1], a.loadings.mean[..., :-1], atol=1e-7)
    np.testing.assert_allclose(b.loadings.cov, a.loadings.cov, atol=1e-9)
    for qa, qb in [
        (a.centres, b.centres),
        (a.latent_precision, b.latent_precision),
        (a.ard_precision, b.ard_precision),
        (a.noise_precision, b.noise_precision),
        (a.weights, b.weights),
        (fitted.local, moved.local),
    ]:
        for u, v in zip(qa, qb, strict=True):
            np.testing.assert_allclose(v, u, rtol=1e-7, atol=1e-9)


def test_row_permutation_leaves_the_bound_unchanged(base):
    x, prior, state, fitted, trace = base
    perm = np.random.default_rng(2).permutation(x.shape[0])
    local = jax.tree.map(lambda v: v[perm], state.local)
    init = state._replace(local=local)
    permuted, trace2 = _fit(x[perm], prior, init)
    np.testing.assert_allclose(trace2, trace, rtol=1e-11)
    for u, v in zip(
        jax.tree.leaves(fitted.posterior), jax.tree.leaves(permuted.posterior), strict=True
    ):
        np.testing.assert_allclose(v, u, rtol=1e-9, atol=1e-12)
    np.testing.assert_allclose(permuted.local.resp, fitted.local.resp[perm], rtol=1e-9, atol=1e-12)
