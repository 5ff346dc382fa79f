"""The ArviZ adapter (gcmfa.inference.diagnostics): dims, coords, draws from q, summary, history."""

import jax

jax.config.update("jax_enable_x64", True)

import json  # noqa: E402

import jax.numpy as jnp  # noqa: E402
import numpy as np  # noqa: E402
import pytest  # noqa: E402

from gcmfa.inference import diagnostics, guide_params  # noqa: E402
from gcmfa.models.priors import default_prior  # noqa: E402
from gcmfa.models.synthetic import random_params, sample_gcmfa  # noqa: E402
from gcmfa.models.types import GCMFAConfig  # noqa: E402

az = pytest.importorskip("arviz")


@pytest.fixture(scope="module")
def meanfield_params():
    config = GCMFAConfig(3, 2, 4)
    truth = random_params(jax.random.PRNGKey(0), config, dtype=jnp.float64)
    x, _, _ = sample_gcmfa(jax.random.PRNGKey(1), truth, 60)
    prior = default_prior(x, 2, dtype=jnp.float64)
    return guide_params.init_guide_params(jax.random.PRNGKey(2), x, config, prior), config


def test_meanfield_params_to_inference_data(meanfield_params):
    params, config = meanfield_params
    trace = np.linspace(-500.0, -300.0, 17)
    history = [
        {
            "step": 0,
            "proposal": "initial",
            "elbo_after": -400.0,
            "accepted": True,
            "num_components": 1,
            "latent_dim": 2,
        },
        {
            "step": 1,
            "proposal": "split",
            "elbo_after": -350.0,
            "accepted": False,
            "num_components": 2,
            "latent_dim": 2,
        },
    ]
    idata = diagnostics.to_inference_data(
        params,
        num_draws=300,
        key=jax.random.PRNGKey(3),
        elbo_trace=trace,
        elbo_seconds=np.arange(17.0),
        history=history,
    )
    post = idata.posterior
    assert post["loadings"].dims == ("chain", "draw", "component", "obs_dim", "latent_dim")
    assert post["loadings"].shape == (1, 300, 3, 4, 2)
    assert post["ard_precision"].dims == ("chain", "draw", "component", "latent_dim")
    assert post["noise_precision"].dims == ("chain", "draw", "obs_dim")
    assert list(post.coords["component"].values) == [0, 1, 2]
    np.testing.assert_allclose(post["weights"].sum("component"), 1.0, rtol=1e-10)
    # draws follow q: the mean of q(rho) is shape / rate
    expected = np.asarray(params["q_ard_shape"] / params["q_ard_rate"])
    sd = np.sqrt(expected**2 / np.asarray(params["q_ard_shape"]))
    got = post["ard_precision"].mean(("chain", "draw")).values
    assert np.all(np.abs(got - expected) < 4 * sd / np.sqrt(300))
    np.testing.assert_allclose(idata.sample_stats["elbo"].values.ravel(), trace)
    assert idata.sample_stats["elbo"].dims[-1] == "iteration"
    np.testing.assert_array_equal(idata.constant_data["history_accepted"].values, [True, False])
    assert diagnostics.selection_history(idata)[1]["proposal"] == "split"
    assert json.loads(post.attrs["selection_history"])[0]["elbo_after"] == -400.0

    table = diagnostics.summary(idata, var_names=["ard_precision", "weights"])
    assert {"mean", "sd", "hdi_3%", "hdi_97%"} <= set(table.columns)
    assert len(table) == 3 * 2 + 3
    assert np.all(np.isfinite(table["mean"].values))


def test_cavi_posterior_coords_follow_active_masks(meanfield_params):
    params, _ = meanfield_params
    post = guide_params.svi_params_to_posterior(params)
    post = post._replace(
        active=jnp.array([True, False, True]), active_dims=jnp.array([False, True])
    )
    idata = diagnostics.to_inference_data(post, num_draws=50)
    assert list(idata.posterior.coords["component"].values) == [0, 2]
    assert list(idata.posterior.coords["latent_dim"].values) == [1]
    assert idata.posterior["loadings"].shape == (1, 50, 2, 4, 1)
    assert idata.posterior.attrs["method"] == "cavi"


def test_autonormal_params_to_inference_data():
    params = {
        "weights_auto_loc": jnp.zeros(2),
        "weights_auto_scale": jnp.full(2, 0.1),
        "ard_precision_auto_loc": jnp.zeros((3, 2)),
        "ard_precision_auto_scale": jnp.full((3, 2), 0.1),
        "noise_precision_auto_loc": jnp.log(jnp.full(4, 5.0)),
        "noise_precision_auto_scale": jnp.full(4, 1e-6),
        "loadings_auto_loc": jnp.zeros((3, 4, 2)),
        "loadings_auto_scale": jnp.ones((3, 4, 2)),
    }
    idata = diagnostics.to_inference_data(params, num_draws=40)
    assert idata.posterior["weights"].shape == (1, 40, 3)
    np.testing.assert_allclose(idata.posterior["noise_precision"].values, 5.0, rtol=1e-4)
    assert idata.posterior.attrs["method"] == "svi-autonormal"


def test_unknown_input_is_rejected():
    with pytest.raises(TypeError):
        diagnostics.to_inference_data({"foo": jnp.ones(2)})
