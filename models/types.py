"""Static configuration and point parameters of a globally coordinated MFA (GCMFA).

Symbols follow the paper (Li et al. 2010, Sect. 4, Table 2): S components, latent (global) dimension
d, observed dimension D. In code: ``num_components``, ``latent_dim``, ``obs_dim``.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import NamedTuple

import jax
import jax.numpy as jnp
from jax import Array


@dataclass(frozen=True)
class GCMFAConfig:
    """Shapes of a GCMFA; hashable so it can be a ``static_argnames`` of jitted functions.

    Attributes:
      num_components: S (for CAVI: the capacity; an active mask marks the components in use).
      latent_dim: d (for CAVI: d_max, the capacity; ARD marks the dimensions in use).
      obs_dim: D.
    """

    num_components: int
    latent_dim: int
    obs_dim: int

    def __post_init__(self):
        for name in ("num_components", "latent_dim", "obs_dim"):
            value = getattr(self, name)
            if not isinstance(value, int) or value < 1:
                raise ValueError(f"GCMFAConfig.{name} must be a positive int, got {value!r}")


class GCMFAParams(NamedTuple):
    """Point parameters of a GCMFA, e.g. the posterior means of a fit; only active components.

    The generative model they parameterise (paper Eqs. 4-5):
    $s \\sim \\mathrm{Cat}(\\pi)$, $g \\mid s \\sim N(\\kappa_s, \\Sigma_s)$,
    $x \\mid g, s \\sim N(\\mu_s + \\Lambda_s (g - \\kappa_s), \\Psi)$.

    :param weights: $\\pi$, (S,), sums to one.
    :param means: $\\mu_s$, (S, D).
    :param loadings: $\\Lambda_s$, (S, D, d).
    :param centres: $\\kappa_s$, (S, d).
    :param latent_variances: diagonal of $\\Sigma_s$, (S, d).
    :param noise_variances: diagonal of $\\Psi$, (D,), shared by all components; or (S, D), the
        diagonal of each component's $\\Psi_s$ (per-component noise).
    """

    weights: Array
    means: Array
    loadings: Array
    centres: Array
    latent_variances: Array
    noise_variances: Array

    @property
    def num_components(self) -> int:
        return int(self.weights.shape[0])

    @property
    def latent_dim(self) -> int:
        return int(self.centres.shape[-1])

    @property
    def obs_dim(self) -> int:
        return int(self.means.shape[-1])

    def config(self) -> GCMFAConfig:
        return GCMFAConfig(self.num_components, self.latent_dim, self.obs_dim)

    def component_covariances(self) -> Array:
        """Marginal data covariance of each component, $\\Lambda_s \\Sigma_s \\Lambda_s^T + \\Psi$, (S, D, D)."""
        lam = self.loadings
        cov = jnp.einsum("sik,sk,sjk->sij", lam, self.latent_variances, lam)
        psi = jnp.broadcast_to(self.noise_variances, self.means.shape)  # (S, D)
        return cov + jax.vmap(jnp.diag)(psi)
