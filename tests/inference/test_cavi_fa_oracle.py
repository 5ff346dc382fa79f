"""With S = 1 and weak priors, CAVI recovers scikit-learn FactorAnalysis's covariance.

One component, d = 2, D = 6, N = 2000 points from a factor analyser: the fitted marginal covariance
Lambda Sigma Lambda^T + Psi (posterior means) must match ``FactorAnalysis.get_covariance()`` to
within 1 % of the covariance scale (max abs entry; measured 0.12 %), and the mean must match the
data mean. The two estimators differ only through the (weak) priors and the VB treatment of
Lambda, so at this N they agree far closer than either does to the truth (about 4 %).
"""

import warnings

import jax

jax.config.update("jax_enable_x64", True)

import jax.numpy as jnp  # noqa: E402
import numpy as np  # noqa: E402
from sklearn.decomposition import PCA, FactorAnalysis  # noqa: E402

from gcmfa.inference import cavi_driver  # noqa: E402
from gcmfa.inference.posterior import posterior_means  # noqa: E402
from gcmfa.models.priors import GammaPrior, default_prior  # noqa: E402
from gcmfa.models.types import GCMFAConfig  # noqa: E402


def test_single_component_matches_sklearn_factor_analysis():
    rng = np.random.default_rng(0)
    num_data, obs_dim, latent_dim = 2000, 6, 2
    lam = rng.normal(size=(obs_dim, latent_dim))
    psi = rng.uniform(0.1, 0.5, size=obs_dim)
    x = rng.normal(size=(num_data, latent_dim)) @ lam.T
    x += rng.normal(size=x.shape) * np.sqrt(psi) + 3.0 * rng.normal(size=obs_dim)
    fa = FactorAnalysis(n_components=latent_dim, tol=1e-8, max_iter=5000).fit(x)

    weak = jnp.asarray(1e-3)
    prior = default_prior(x, latent_dim, dtype=jnp.float64)
    prior = prior._replace(
        ard=GammaPrior(weak, weak),
        means=prior.means._replace(precision=prior.means.precision * 1e-3),
        noise_precision=GammaPrior(weak, weak * jnp.asarray(x.var(axis=0))),
    )
    z = PCA(latent_dim).fit_transform(x)
    z /= z.std(axis=0)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", cavi_driver.ConvergenceWarning)
        state, trace = cavi_driver.fit_cavi(
            x,
            GCMFAConfig(1, latent_dim, obs_dim),
            prior,
            (np.ones((num_data, 1)), z),
            max_iter=300,
            tol=1e-7,
            dtype=jnp.float64,
            progress=False,
        )
    assert np.all(np.diff(trace) >= -1e-10 * np.abs(trace[1:]))
    params = posterior_means(state.posterior)
    cov = np.asarray(params.component_covariances()[0])
    ref = fa.get_covariance()
    scale = np.abs(ref).max()
    assert np.abs(cov - ref).max() < 0.01 * scale, np.abs(cov - ref).max() / scale
    np.testing.assert_allclose(np.asarray(params.means[0]), fa.mean_, atol=1e-6 * scale)
