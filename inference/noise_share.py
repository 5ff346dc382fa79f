"""How much of each coordinate's variance a fitted model calls noise.

A coordinate the latent space does not carry is absorbed by the noise $\\Psi$ (the S-curve's
axis-aligned height under the paper's diagonal $\\Psi$ is the example); the fit then reports it
instead of leaving the user to find it in the reconstruction error.
"""

from __future__ import annotations

import numpy as np

from gcmfa.models.types import GCMFAParams

__all__ = ["NOISE_WARNING_SHARE", "noise_report", "noise_shares"]

NOISE_WARNING_SHARE = 0.5
"""A coordinate whose variance is more than this share noise ($E[\\Psi_{ii}] / \\mathrm{Var}(x_i)$)
is named in the summary's ``noise_warning``: the model leaves it unexplained (e.g. the S-curve's
axis-aligned height under the diagonal $\\Psi$)."""


def noise_shares(x, noise_variances) -> np.ndarray:
    """Per coordinate, the share of the data's variance the fit calls noise, (D,) in [0, 1]."""
    var = np.var(np.asarray(x, np.float64), axis=0)
    psi = np.broadcast_to(np.asarray(noise_variances, np.float64), var.shape)
    return np.clip(psi / np.maximum(var, np.finfo(np.float64).tiny), 0.0, 1.0)


def noise_report(x, params: GCMFAParams) -> dict:
    """The ``--json`` keys ``noise_share`` (per coordinate) and ``noise_warning`` (the coordinates
    above :data:`NOISE_WARNING_SHARE`)."""
    psi = np.asarray(params.noise_variances, np.float64)
    if psi.ndim == 2:  # one Psi_s per component: the mixture's expected noise variance
        psi = np.asarray(params.weights, np.float64) @ psi
    share = noise_shares(x, psi)
    return {
        "noise_share": [round(float(v), 4) for v in share],
        "noise_warning": np.flatnonzero(share > NOISE_WARNING_SHARE).tolist(),
    }
