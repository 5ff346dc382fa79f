"""bench/pose_density.py's residual terms: the generalised least-squares residual outside the most
responsible component's subspace, in units of the noise variance (checked on a constructed point)."""

import importlib.util
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np

from gcmfa.models.synthetic import random_params
from gcmfa.models.types import GCMFAConfig

ROOT = Path(__file__).resolve().parents[2]


def _bench():
    spec = importlib.util.spec_from_file_location("pose_density", ROOT / "bench" / "pose_density.py")
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def test_residual_terms_are_the_part_outside_the_subspace_over_psi():
    bench = _bench()
    p = random_params(jax.random.PRNGKey(0), GCMFAConfig(1, 2, 6), dtype=jnp.float32)
    mu, lam = np.asarray(p.means[0], np.float64), np.asarray(p.loadings[0], np.float64)
    psi = np.asarray(p.noise_variances, np.float64)
    rng = np.random.default_rng(0)
    v = rng.standard_normal((4, 6))
    w = lam / psi[:, None]  # delta must satisfy Lambda^T Psi^-1 delta = 0
    delta = v - (lam @ np.linalg.solve(lam.T @ w, w.T @ v.T)).T
    x = mu + rng.standard_normal((4, 2)) @ lam.T + delta
    terms = bench.residual_terms(p, x)
    np.testing.assert_allclose(terms, delta**2 / psi, rtol=1e-4, atol=1e-8)
    on_subspace = bench.residual_terms(p, mu + rng.standard_normal((3, 2)) @ lam.T)
    np.testing.assert_allclose(on_subspace, 0.0, atol=1e-8)
    assert len(bench.coordinate_names()) == 36
