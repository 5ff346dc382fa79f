"""Teh-Roweis alignment (LLC): recovers a known affine relation between local coordinates."""

import numpy as np
import pytest

from gcmfa.inference.alignment import align, aligned_params, lle_weights
from gcmfa.models.types import GCMFAParams


@pytest.fixture(scope="module")
def flat_manifold():
    """A 2-D sheet embedded in 3-D, cut into 4 components with random local affine frames."""
    rng = np.random.default_rng(0)
    n = 600
    u = rng.uniform(0, [4.0, 2.0], size=(n, 2))  # true global coordinates
    basis = np.linalg.qr(rng.standard_normal((3, 2)))[0]
    x = u @ basis.T + 0.001 * rng.standard_normal((n, 3))
    labels = np.minimum((u[:, 0] // 1.0).astype(int), 3)  # 4 strips along u_0
    resp = np.eye(4)[labels]
    # local coordinates z_s = A_s^-1 (u - c_s), random invertible A_s per component
    maps = rng.standard_normal((4, 2, 2)) + 2 * np.eye(2)
    centres = np.array([[0.5 + k, 1.0] for k in range(4)])
    z = np.einsum("skl,nsl->nsk", np.linalg.inv(maps), u[:, None, :] - centres[None])
    return x, u, resp, z, maps, centres, basis


def test_lle_weights_rows_sum_to_one(flat_manifold):
    w = lle_weights(flat_manifold[0], n_neighbors=8)
    np.testing.assert_allclose(np.asarray(w.sum(axis=1)).ravel(), 1.0, atol=1e-12)
    assert w.nnz == 8 * w.shape[0]


def test_alignment_recovers_affine_relation(flat_manifold):
    x, u, resp, z, maps, centres, _ = flat_manifold
    al = align(x, resp, z, 2, n_neighbors=10)
    g = al.embedding
    # zero mean, unit covariance (the LLC constraint)
    np.testing.assert_allclose(g.mean(axis=0), 0.0, atol=1e-6)
    np.testing.assert_allclose(g.T @ g / len(g), np.eye(2), atol=1e-6)
    # g is one affine function of the true coordinates u, shared by all components
    design = np.concatenate([u, np.ones((len(u), 1))], axis=1)
    coef, *_ = np.linalg.lstsq(design, g, rcond=None)
    resid = g - design @ coef
    assert np.sqrt(np.mean(resid**2)) < 0.02
    # and per component, g = L_s z + l_s composes with z = A_s^-1 (u - c_s) to that same map
    a, b = coef[:2].T, coef[2]
    for s in range(4):
        np.testing.assert_allclose(al.maps[s], a @ maps[s], atol=0.05)
        np.testing.assert_allclose(al.offsets[s], a @ centres[s] + b, atol=0.05)


def test_aligned_params_reconstruct(flat_manifold):
    from gcmfa.inference.mappings import data_to_latent, latent_to_data

    x, u, resp, z, maps, centres, basis = flat_manifold
    al = align(x, resp, z, 2, n_neighbors=10)
    # the local FA of component s: x = mu_s + Lambda_s z with Lambda_s = basis A_s
    loadings = np.einsum("ik,skl->sil", basis, maps)
    means = centres @ basis.T
    p = aligned_params(np.full(4, 0.25), means, loadings, np.full(3, 1e-4), al)
    assert isinstance(p, GCMFAParams) and p.latent_variances.shape == (4, 2, 2)
    g = np.asarray(data_to_latent(p, x).mean)
    xr = np.asarray(latent_to_data(p, g))
    assert np.sqrt(np.mean((xr - x) ** 2)) < 0.05
