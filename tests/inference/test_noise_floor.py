"""The noise update in float32 with exactly collinear columns (a Heywood case): F stays finite.

The CMU walks converted from Daz BVH copy spine2's rotation onto chest's and neck2's onto head's,
so two columns of the pose vector are equal; a factor explains both exactly, the expected squared
residual R_i of ``update_noise`` is zero, and in float32 its three sums cancel to a negative
number (F was NaN, and the split search stopped at S = 1, on a 2000-frame walk fit).
"""

import jax.numpy as jnp
import numpy as np

from gcmfa.inference.fit import FitOptions, fit_vbgcmfa


def test_collinear_columns_in_float32_keep_a_finite_bound():
    rng = np.random.default_rng(0)
    z = rng.standard_normal((2000, 4)) * 0.02
    # columns 0 = 1 and 2 = 3 exactly; an offset like a joint angle's makes the sums cancel
    x = (np.concatenate([z[:, :1], z[:, :1], z[:, 1:2], z[:, 1:2], z[:, 2:]], 1) + 1.2).astype(
        np.float32
    )
    options = FitOptions(components=1, latent_dim=3, init="pca", max_iter=300, dtype=jnp.float32)
    fit = fit_vbgcmfa(x, options)
    psi = np.asarray(fit.fitted.params.noise_variances)
    assert np.isfinite(fit.fitted.meta["elbo"])
    assert np.all(psi > 0), psi
    # the floor is the rounding error of sum_n x_ni^2 (eps * E[x^2]), reached by an exactly
    # explained pair; a column with its own noise that no factor explains keeps it (0.02^2)
    floor = np.finfo(np.float32).eps * np.mean(x.astype(np.float64) ** 2, 0)
    i = int(np.argmin(psi))
    assert i < 4 and psi[i] < 2 * floor[i], (psi, floor)
    np.testing.assert_allclose(psi.max(), 0.02**2, rtol=0.2)
