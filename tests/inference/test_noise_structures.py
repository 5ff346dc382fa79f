"""The noise structures a prior declares: shared diagonal Psi (the paper), sigma^2 I, one Psi_s per
component (``gcmfa.models.priors.IsotropicGammaPrior`` / ``ComponentGammaPrior``).

Oracles independent of the code under test:
1. the NumPyro model's log density equals a scipy log joint written out by hand;
2. CAVI's closed-form bound equals the Monte Carlo ELBO of the NumPyro model under the meanfield
   guide at CAVI's factors (the SVI path), within 3 standard errors;
3. every factor update never decreases F (float64), and the noise update is a coordinate
   maximum: the gradient of F in the noise factor's log shape and log rate vanishes there;
4. reductions: per-component noise with S = 1 is the shared model, isotropic noise with D = 1 the
   diagonal one (equal bounds after the same sweeps);
5. the mixture density with per-component Psi_s equals scipy's dense mixture;
6. ``noise="auto"`` (the default) compares the diagonal and isotropic fits by F exactly when the diagonal fit
   calls a coordinate mostly noise, and keeps the higher bound.
"""

import jax

jax.config.update("jax_enable_x64", True)

import dataclasses  # noqa: E402

import jax.numpy as jnp  # noqa: E402
import numpy as np  # noqa: E402
import pytest  # noqa: E402
from _cavi_testutils import CAPACITY, make_problem  # noqa: E402
from numpyro.infer.util import log_density as numpyro_log_density  # noqa: E402
from scipy import stats  # noqa: E402
from scipy.stats import multivariate_normal  # noqa: E402

from gcmfa.errors import InputError  # noqa: E402
from gcmfa.inference import cavi, cavi_driver, guide_params, svi  # noqa: E402
from gcmfa.inference import elbo as E  # noqa: E402
from gcmfa.inference.fit import FitOptions, fit_vbgcmfa  # noqa: E402
from gcmfa.inference.io import load_model, save_model  # noqa: E402
from gcmfa.inference.mappings import log_density  # noqa: E402
from gcmfa.inference.posterior import QGamma, posterior_means  # noqa: E402
from gcmfa.models.gcmfa import gcmfa_model  # noqa: E402
from gcmfa.models.priors import (  # noqa: E402
    ComponentGammaPrior,
    IsotropicGammaPrior,
    default_prior,
    noise_structure,
    with_noise_structure,
)
from gcmfa.models.synthetic import random_params, sample_gcmfa  # noqa: E402
from gcmfa.models.types import GCMFAConfig, GCMFAParams  # noqa: E402

F64 = jnp.float64
STRUCTURES = ("isotropic", "component")


def F(post, local, x, prior):
    return float(E.elbo_terms(post, local, x, prior).total())


def _recast(x, prior, state, structure):
    """The problem of ``make_problem`` with the noise prior recast and the factors rebuilt."""
    prior = with_noise_structure(prior, structure)
    loc = state.local
    st = cavi_driver.init_state(x, CAPACITY, prior, loc.resp, loc.latent_mean,
                                active=state.posterior.active,
                                active_dims=state.posterior.active_dims, dtype=F64)  # fmt: skip
    return prior, st


# ----------------------------------------------------------------------------- 1. the model


@pytest.mark.parametrize("structure", STRUCTURES)
def test_model_log_density_equals_hand_log_joint(structure):
    rng = np.random.default_rng(7)
    config = GCMFAConfig(3, 2, 4)
    S, d, D, N = 3, 2, 4, 6
    x = rng.normal(size=(N, D))
    prior = with_noise_structure(default_prior(x, d, dtype=F64), structure)
    assert noise_structure(prior.noise_precision) == structure
    noise = rng.gamma(3.0, 2.0, size=() if structure == "isotropic" else (S, D))
    p = {
        "weights": rng.dirichlet(np.ones(S) * 2.0),
        "ard_precision": rng.gamma(2.0, 1.0, size=(S, d)),
        "loadings": rng.normal(size=(S, D, d)),
        "means": rng.normal(size=(S, D)),
        "centres": rng.normal(size=(S, d)),
        "latent_precision": rng.gamma(3.0, 1.0, size=(S, d)),
        "noise_precision": noise,
        "assignment": rng.integers(0, S, size=N),
        "latent": rng.normal(size=(N, d)),
    }
    ours, _ = numpyro_log_density(gcmfa_model, (jnp.asarray(x), config, prior), {}, p)

    gam = stats.gamma.logpdf
    lp = stats.dirichlet.logpdf(p["weights"], np.ones(S))
    lp += gam(p["ard_precision"], 1.0, scale=1.0).sum()
    lp += stats.norm.logpdf(p["loadings"], 0.0, 1.0 / np.sqrt(p["ard_precision"][:, None])).sum()
    mu_sd = 1.0 / np.sqrt(np.asarray(prior.means.precision))
    lp += stats.norm.logpdf(p["means"], np.asarray(prior.means.mean), mu_sd).sum()
    lp += stats.norm.logpdf(p["centres"], 0.0, 1.0).sum()
    lp += gam(p["latent_precision"], 1.0, scale=1 / 0.01).sum()
    nz = prior.noise_precision
    lp += gam(noise, np.asarray(nz.shape), scale=1 / np.asarray(nz.rate)).sum()
    s = p["assignment"]
    lp += np.log(p["weights"][s]).sum()
    kappa = p["centres"][s]
    lp += stats.norm.logpdf(p["latent"], kappa, 1 / np.sqrt(p["latent_precision"][s])).sum()
    loc = p["means"][s] + np.einsum("nij,nj->ni", p["loadings"][s], p["latent"] - kappa)
    prec = np.broadcast_to(noise, (N, D)) if structure == "isotropic" else noise[s]
    lp += stats.norm.logpdf(x, loc, 1 / np.sqrt(prec)).sum()
    np.testing.assert_allclose(float(ours), lp, rtol=1e-11)


# ----------------------------------------------------------------------------- 2. bound vs MC ELBO


@pytest.mark.parametrize("structure", STRUCTURES)
def test_bound_equals_monte_carlo_elbo_of_the_model(structure):
    config = GCMFAConfig(2, 2, 5)
    params = random_params(jax.random.PRNGKey(0), config, noise_std=0.1, dtype=F64)
    x, _, s = sample_gcmfa(jax.random.PRNGKey(1), params, 100)
    prior = with_noise_structure(default_prior(x, 2, dtype=F64), structure)
    resp = np.eye(2)[np.asarray(s)] * 0.9 + 0.05
    g0 = np.asarray(jax.random.normal(jax.random.PRNGKey(2), (100, 2)))
    state, trace = cavi_driver.fit_cavi(x, config, prior, (resp, g0), max_iter=200, tol=1e-6,
                                        dtype=F64, progress=False)  # fmt: skip
    assert np.all(np.diff(trace) >= -1e-9 * np.abs(trace[1:]))
    f = float(trace[-1])
    gp = guide_params.guide_params_from_cavi(state)
    # 8 keys x 400 particles: the per-key estimates are skewed (a few particles far in the tail
    # of q(psi_si)), so fewer keys understate the SE (5 x 100 gave z = 3.8 on one seed; 3.2k
    # particles on two other seeds z = -0.9, 1.4)
    mean, se, _ = svi.mc_elbo(jax.random.PRNGKey(5), gp, x, config, prior, num_particles=400,
                              num_keys=8)  # fmt: skip
    assert se < 1.0
    assert abs(mean - f) < 3 * se, (structure, f, mean, se)
    # the round trip through the guide's parameters keeps the noise factor
    back = guide_params.svi_params_to_posterior(gp).noise_precision
    np.testing.assert_allclose(
        np.asarray(back.shape), np.asarray(state.posterior.noise_precision.shape)
    )


# ----------------------------------------------------------------------------- 3. CAVI updates


@pytest.mark.parametrize("structure", STRUCTURES)
@pytest.mark.parametrize("seed,num_active,num_dims", [(0, 1, 2), (1, 2, 2), (2, 3, 1)])
def test_bound_never_decreases_after_any_update(structure, seed, num_active, num_dims):
    x, prior, state = make_problem(seed, num_active, num_dims)
    prior, state = _recast(x, prior, state, structure)
    post, local = state.posterior, state.local
    f = F(post, local, x, prior)
    for sweep in range(4):
        for name in cavi.UPDATE_ORDER:
            if name in ("latents", "assignments"):
                upd = cavi.update_latents if name == "latents" else cavi.update_assignments
                local = upd(post, local, x, prior)
            else:
                post = cavi._GLOBAL_UPDATES[name](post, local, x, prior)
            f_new = F(post, local, x, prior)
            assert f_new >= f - 1e-10 * abs(f), (structure, name, sweep, f, f_new)
            f = f_new


@pytest.mark.parametrize("structure", STRUCTURES)
def test_noise_update_is_a_coordinate_maximum(structure):
    x, prior, state = make_problem(4, 2, 2, sweeps=3)
    prior, state = _recast(x, prior, state, structure)
    post = cavi.update_noise(state.posterior, state.local, x, prior)
    q = post.noise_precision

    def f_of(log_a, log_b):
        p = post._replace(noise_precision=QGamma(jnp.exp(log_a), jnp.exp(log_b)))
        return E.elbo_terms(p, state.local, x, prior).total()

    ga, gb = jax.grad(f_of, argnums=(0, 1))(jnp.log(q.shape), jnp.log(q.rate))
    scale = abs(F(post, state.local, x, prior))
    assert float(jnp.max(jnp.abs(ga))) < 1e-8 * scale
    assert float(jnp.max(jnp.abs(gb))) < 1e-8 * scale
    if structure == "component":  # inactive components keep the prior (and add no KL)
        inactive = ~np.asarray(post.active)
        np.testing.assert_array_equal(np.asarray(q.shape)[inactive],
                                      np.broadcast_to(prior.noise_precision.shape, q.shape.shape)[inactive])  # fmt: skip


def test_reductions_component_with_one_component_and_isotropic_in_one_dimension():
    cfg1 = GCMFAConfig(1, 2, 5)
    params = random_params(jax.random.PRNGKey(3), cfg1, noise_std=0.2, dtype=F64)
    x, _, _ = sample_gcmfa(jax.random.PRNGKey(4), params, 60)
    g0 = np.asarray(jax.random.normal(jax.random.PRNGKey(5), (60, 2)))
    base = default_prior(x, 2, dtype=F64)

    def run(prior, data, cfg):
        st, trace = cavi_driver.fit_cavi(data, cfg, prior, (np.ones((data.shape[0], 1)), g0),
                                         max_iter=20, tol=1e-14, dtype=F64, progress=False)  # fmt: skip
        return trace

    with pytest.warns(cavi_driver.ConvergenceWarning):
        shared = run(base, x, cfg1)
    with pytest.warns(cavi_driver.ConvergenceWarning):
        comp = run(with_noise_structure(base, "component"), x, cfg1)
    np.testing.assert_allclose(comp, shared, rtol=1e-12)

    x1 = x[:, :1]
    cfg_d1 = GCMFAConfig(1, 2, 1)
    base1 = default_prior(x1, 2, dtype=F64)
    with pytest.warns(cavi_driver.ConvergenceWarning):
        diag = run(base1, x1, cfg_d1)
    with pytest.warns(cavi_driver.ConvergenceWarning):
        iso = run(with_noise_structure(base1, "isotropic"), x1, cfg_d1)
    np.testing.assert_allclose(iso, diag, rtol=1e-12)


# ----------------------------------------------------------------------------- 5. the density


def test_log_density_with_one_psi_per_component_is_the_dense_mixture():
    params = random_params(jax.random.PRNGKey(3), GCMFAConfig(3, 2, 5), dtype=F64)
    x, _, _ = sample_gcmfa(jax.random.PRNGKey(4), params, 9)
    rng = np.random.default_rng(1)
    psi = rng.uniform(0.05, 0.5, size=(3, 5))
    p = GCMFAParams(*(np.asarray(a) for a in params))._replace(noise_variances=psi)
    x = np.asarray(x)
    logw = np.stack([
        np.log(p.weights[s]) + multivariate_normal.logpdf(
            x, p.means[s], p.loadings[s] @ np.diag(p.latent_variances[s]) @ p.loadings[s].T
            + np.diag(psi[s]))
        for s in range(3)
    ], axis=1)  # fmt: skip
    jp = GCMFAParams(*(jnp.asarray(a) for a in p))
    np.testing.assert_allclose(np.asarray(log_density(jp, jnp.asarray(x))),
                               np.logaddexp.reduce(logw, axis=1), rtol=1e-10)  # fmt: skip
    cov = np.asarray(jp.component_covariances())
    np.testing.assert_allclose(np.diagonal(cov, axis1=1, axis2=2) - psi,
                               np.einsum("sik,sk->si", p.loadings**2, p.latent_variances))  # fmt: skip


def test_fit_save_load_with_component_noise(tmp_path):
    config = GCMFAConfig(2, 1, 4)
    params = random_params(jax.random.PRNGKey(8), config, noise_std=0.1, dtype=F64)
    x, _, _ = sample_gcmfa(jax.random.PRNGKey(9), params, 150)
    out = fit_vbgcmfa(np.asarray(x), FitOptions(components=2, latent_dim=1, noise="component",
                                                dtype=F64, max_iter=100, init="pca"))  # fmt: skip
    assert out.summary["noise"] == "component"
    assert out.fitted.params.noise_variances.shape == (2, 4)
    assert out.fitted.meta["prior"]["noise_precision"]["family"] == "ComponentGammaPrior"
    path = tmp_path / "m.npz"
    save_model(path, out.fitted)
    back = load_model(path)
    np.testing.assert_array_equal(back.params.noise_variances, out.fitted.params.noise_variances)
    assert isinstance(back.posterior.noise_precision, QGamma)
    np.testing.assert_array_equal(np.asarray(posterior_means(back.posterior).noise_variances),
                                  out.fitted.params.noise_variances)  # fmt: skip


# ----------------------------------------------------------------------------- 6. auto


def _curve_with_a_noise_coordinate(height_sd, n=300, seed=0):
    """A 1-D curve in the first two coordinates and an independent third coordinate."""
    rng = np.random.default_rng(seed)
    t = rng.uniform(0, 3 * np.pi, n)
    return np.stack([np.cos(t) * t / 3, np.sin(t) * t / 3, height_sd * rng.normal(size=n)], 1) + (
        0.03 * rng.normal(size=(n, 3))
    )


def test_auto_compares_diagonal_and_isotropic_by_the_bound_when_a_coordinate_is_noise():
    x = _curve_with_a_noise_coordinate(1.0)  # coordinate 2 is pure noise of variance ~1
    opts = FitOptions(components=4, latent_dim=1, dtype=F64, max_iter=150, init="pca")
    auto = fit_vbgcmfa(x, dataclasses.replace(opts, noise="auto"))
    choice = auto.summary["noise_choice"]
    assert choice["flagged"] == [2] and set(choice["elbo"]) == {"diagonal", "isotropic"}
    diag = fit_vbgcmfa(x, dataclasses.replace(opts, noise="diagonal")).summary["elbo"]
    iso = fit_vbgcmfa(x, dataclasses.replace(opts, noise="isotropic")).summary["elbo"]
    assert choice["elbo"] == pytest.approx({"diagonal": diag, "isotropic": iso}, rel=1e-12)
    assert choice["chosen"] == ("isotropic" if iso > diag else "diagonal")
    assert auto.summary["noise"] == choice["chosen"] == auto.fitted.meta["noise"]
    assert auto.fitted.meta["summary"]["noise_choice"] == choice
    assert auto.summary["elbo"] == pytest.approx(max(diag, iso), rel=1e-12)
    # a coordinate that really is independent noise: the diagonal Psi explains it and wins
    assert choice["chosen"] == "diagonal"


def test_auto_fits_once_when_no_coordinate_is_mostly_noise():
    x = _curve_with_a_noise_coordinate(0.0)[:, :2]
    out = fit_vbgcmfa(x, FitOptions(components=4, latent_dim=1, dtype=F64, max_iter=150,
                                    init="pca", noise="auto"))  # fmt: skip
    choice = out.summary["noise_choice"]
    assert choice["flagged"] == [] and choice["chosen"] == "diagonal"
    assert set(choice["elbo"]) == {"diagonal"}
    assert out.fitted.meta["summary"]["noise_choice"] == choice  # the model file says the same


def test_prior_types_declare_the_structure():
    prior = default_prior(np.ones((3, 4)) * np.arange(3)[:, None], 2, dtype=F64)
    iso = with_noise_structure(prior, "isotropic").noise_precision
    assert isinstance(iso, IsotropicGammaPrior) and np.ndim(iso.rate) == 0
    np.testing.assert_allclose(float(iso.rate), float(np.mean(prior.noise_precision.rate)))
    comp = with_noise_structure(prior, "component").noise_precision
    assert isinstance(comp, ComponentGammaPrior)
    with pytest.raises(ValueError, match="noise structure"):
        with_noise_structure(prior, "full")
    with pytest.raises(ValueError, match="VB factor"):
        with_noise_structure(prior._replace(noise_precision=None), "component")


def test_a_model_file_with_a_noise_factor_of_another_shape_is_refused(tmp_path):
    config = GCMFAConfig(2, 1, 4)
    params = random_params(jax.random.PRNGKey(8), config, noise_std=0.1, dtype=F64)
    x, _, _ = sample_gcmfa(jax.random.PRNGKey(9), params, 120)
    out = fit_vbgcmfa(np.asarray(x), FitOptions(components=2, latent_dim=1, noise="component",
                                                dtype=F64, max_iter=20, init="pca"))  # fmt: skip
    post = out.fitted.posterior
    bad = post._replace(noise_precision=QGamma(post.noise_precision.shape[:, :3],
                                               post.noise_precision.rate[:, :3]))  # fmt: skip
    out.fitted.posterior = bad
    save_model(tmp_path / "bad.npz", out.fitted)
    with pytest.raises(InputError, match="noise_precision has shape"):
        load_model(tmp_path / "bad.npz")
