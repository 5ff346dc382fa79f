"""The Isomap initialisation: its coordinates and its silence on clustered data."""

import warnings

import numpy as np
from scipy.sparse import SparseEfficiencyWarning

from gcmfa.inference.initialise import isomap_coordinates


def test_isomap_on_separated_clusters_gives_scaled_coordinates_without_sparse_warnings():
    # Two far-apart clusters: scikit-learn completes the disconnected neighbour graph, which made
    # scipy print one SparseEfficiencyWarning per edit on `gcmfa fit`'s stderr.
    rng = np.random.default_rng(0)
    x = np.r_[rng.standard_normal((150, 4)), rng.standard_normal((150, 4)) + 40.0]
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        z = isomap_coordinates(x, 2)
    assert not [w for w in caught if issubclass(w.category, SparseEfficiencyWarning)]
    assert z.shape == (300, 2) and np.all(np.isfinite(z))
    np.testing.assert_allclose(z.mean(0), 0.0, atol=1e-9)
    np.testing.assert_allclose(z[:, 0].std(), 1.0)
    # the clusters stay apart along the first coordinate
    assert abs(z[:150, 0].mean() - z[150:, 0].mean()) > 1.0
