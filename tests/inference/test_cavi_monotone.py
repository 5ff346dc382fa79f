"""CAVI never decreases F, after every single factor update, and each update is a coordinate maximum.

Float64, several seeds and structures (S = 1, 2, 3 and d = 1, 2, 3 through the active masks of one
capacity, so nothing recompiles), both noise treatments (Gamma factor and ML-II point estimate).
A failure names the update that broke the bound.
"""

import jax

jax.config.update("jax_enable_x64", True)

import jax.numpy as jnp  # noqa: E402
import numpy as np  # noqa: E402
import pytest  # noqa: E402
from _cavi_testutils import CAPACITY, make_problem  # noqa: E402

from gcmfa.inference import cavi  # noqa: E402
from gcmfa.inference import elbo as E  # noqa: E402
from gcmfa.inference.posterior import QDirichlet, QGamma, QGaussian, QPoint, QRowGaussian  # noqa: E402


def F(post, local, x, prior):
    return E.elbo_terms(post, local, x, prior).total()  # jitted in elbo.py


LOCAL = {"latents": cavi.update_latents, "assignments": cavi.update_assignments}
REL_TOL = 1e-10  # F is ~1e2-1e3 nats; float64 rounding of F is ~1e-13 relative

CASES = [  # (seed, S, d, Gamma noise prior?)
    (0, 1, 1, True),
    (1, 2, 2, True),
    (2, 3, 3, True),
    (3, 3, 1, False),
    (4, 1, 3, False),
    (5, 2, 2, False),
]


def _apply(name, post, local, x, prior):
    if name in LOCAL:
        return post, LOCAL[name](post, local, x, prior)
    return cavi._GLOBAL_UPDATES[name](post, local, x, prior), local


@pytest.mark.parametrize("seed,num_active,num_dims,noise_prior", CASES)
def test_bound_never_decreases_after_any_update(seed, num_active, num_dims, noise_prior):
    x, prior, state = make_problem(seed, num_active, num_dims, noise_prior=noise_prior)
    post, local = state.posterior, state.local
    f = float(F(post, local, x, prior))
    assert np.isfinite(f)
    start = f
    for sweep in range(4):
        for name in cavi.UPDATE_ORDER:
            post, local = _apply(name, post, local, x, prior)
            f_new = float(F(post, local, x, prior))
            assert f_new >= f - REL_TOL * abs(f), (
                f"update_{name} decreased F in sweep {sweep}: {f!r} -> {f_new!r} "
                f"(S={num_active}, d={num_dims}, noise prior={noise_prior}, seed={seed})"
            )
            f = f_new
    assert f > start + 1.0  # the sweeps did move F (the check is not vacuous)
    # cavi_step applies the same updates in the same order
    s1, info = cavi.cavi_step(state, x, prior, CAPACITY)
    p1, l1 = state.posterior, state.local
    for name in cavi.UPDATE_ORDER:
        p1, l1 = _apply(name, p1, l1, x, prior)
    np.testing.assert_allclose(float(s1.elbo), float(F(p1, l1, x, prior)), rtol=1e-12)
    np.testing.assert_allclose(float(info.elbo_terms.total()), float(s1.elbo), rtol=1e-12)


# ----------------------------------------------------------------------------- coordinate maxima


def _sym_perturb(cov, mask, eps, key):
    """cov -> (I + eps Z) cov (I + eps Z)^T with Z supported on the masked block (stays PSD)."""
    z = jax.random.normal(key, cov.shape, cov.dtype) * (mask[:, None] * mask[None, :])
    a = jnp.eye(cov.shape[-1], dtype=cov.dtype) + eps * z
    return a @ cov @ jnp.swapaxes(a, -1, -2)


def _perturb(name, post, local, eps, key):
    k1, k2 = jax.random.split(key)
    dm = post.active_dims.astype(jnp.float64)
    am = jnp.concatenate([dm, jnp.ones(1)])

    def lognormal(v, k):
        return v * jnp.exp(eps * jax.random.normal(k, v.shape))

    def gamma(q):
        return QGamma(lognormal(q.shape, k1), lognormal(q.rate, k2))

    if name == "latents":
        m = local.latent_mean + eps * jax.random.normal(k1, local.latent_mean.shape) * dm
        return post, local._replace(
            latent_mean=m, latent_cov=_sym_perturb(local.latent_cov, dm, eps, k2)
        )
    if name == "assignments":
        logits = jnp.log(jnp.where(post.active, local.resp, 1.0))
        logits = logits + eps * jax.random.normal(k1, logits.shape)
        logits = jnp.where(post.active, logits, -jnp.inf)
        return post, local._replace(resp=jax.nn.softmax(logits, axis=-1))
    if name == "weights":
        return post._replace(weights=QDirichlet(lognormal(post.weights.concentration, k1))), local
    if name == "latent_precisions":
        return post._replace(latent_precision=gamma(post.latent_precision)), local
    if name == "ard":
        return post._replace(ard_precision=gamma(post.ard_precision)), local
    if name == "noise":
        q = post.noise_precision
        q = QPoint(lognormal(q.value, k1)) if isinstance(q, QPoint) else gamma(q)
        return post._replace(noise_precision=q), local
    if name == "centres":
        c = post.centres
        m = c.mean + eps * jax.random.normal(k1, c.mean.shape) * dm
        return post._replace(centres=QGaussian(m, _sym_perturb(c.cov, dm, eps, k2))), local
    if name == "loadings":
        w = post.loadings
        m = w.mean + eps * jax.random.normal(k1, w.mean.shape) * am
        return post._replace(loadings=QRowGaussian(m, _sym_perturb(w.cov, am, eps, k2))), local
    raise ValueError(name)


@pytest.mark.parametrize(
    "seed,num_active,num_dims,noise_prior", [(10, 2, 2, True), (11, 3, 1, False), (12, 1, 3, True)]
)
def test_every_update_is_a_coordinate_maximum(seed, num_active, num_dims, noise_prior):
    x, prior, state = make_problem(seed, num_active, num_dims, noise_prior=noise_prior, sweeps=1)
    post, local = state.posterior, state.local
    key = jax.random.PRNGKey(seed)
    for name in cavi.UPDATE_ORDER:
        post, local = _apply(name, post, local, x, prior)
        f = float(F(post, local, x, prior))
        for eps in (1e-3, -1e-3, 3e-2):
            for _ in range(3):
                key, sub = jax.random.split(key)
                p2, l2 = _perturb(name, post, local, eps, sub)
                f2 = float(F(p2, l2, x, prior))
                assert f2 <= f + REL_TOL * abs(f), (
                    f"perturbing the factor of update_{name} by eps={eps} increased F: "
                    f"{f!r} -> {f2!r} (not a coordinate maximum)"
                )
