"""The globally coordinated mixture of factor analyzers as a NumPyro generative model.

.. math::

    \\pi &\\sim \\mathrm{Dir}(u^*) \\\\
    \\rho_{s,j} &\\sim \\mathrm{Gamma}(a^*, b^*), \\quad j = 1..d \\\\
    [\\Lambda_s]_{i\\cdot} &\\sim N(0, \\mathrm{diag}(\\rho_s)^{-1}), \\quad i = 1..D \\\\
    \\mu_s &\\sim N(\\mu^*, \\mathrm{diag}(\\beta^*_\\mu)^{-1}) \\\\
    \\kappa_s &\\sim N(\\kappa^*, \\mathrm{diag}(\\beta^*_\\kappa)^{-1}) \\\\
    1/\\Sigma_{s,jj} &\\sim \\mathrm{Gamma}(a^*_\\Sigma, b^*_\\Sigma) \\\\
    1/\\Psi_{ii} &\\sim \\mathrm{Gamma}(a^*_\\Psi, b^*_\\Psi) \\quad\\text{(or a point estimate)} \\\\
    s_n &\\sim \\mathrm{Cat}(\\pi) \\\\
    g_n \\mid s_n &\\sim N(\\kappa_{s_n}, \\Sigma_{s_n}) \\\\
    x_n \\mid g_n, s_n &\\sim N(\\mu_{s_n} + \\Lambda_{s_n}(g_n - \\kappa_{s_n}), \\Psi)

Site names (stable; guides, CAVI converters and the ArviZ adapter rely on them):
``"weights"``, ``"ard_precision"`` (S, d), ``"loadings"`` (S, D, d), ``"means"`` (S, D),
``"centres"`` (S, d), ``"latent_precision"`` (S, d), ``"noise_precision"`` (D,) (the noise
structure its prior declares, :func:`gcmfa.models.priors.noise_structure`: () for
$\\Psi = \\psi^{-1} I$, (S, D) in the components plate for one $\\Psi_s$ per component),
``"assignment"`` (N,), ``"latent"`` (N, d), ``"obs"`` (N, D). Plates: ``"components"``, ``"data"``.

Decisions where the paper is silent or inconsistent, and why:

1. **Diagonal $\\Sigma_s$ with Gamma priors on its precisions.** Table 2 lists $\\Sigma^{(s)}$ as d x 1
   and Sect. 5.2 places "a Gamma prior" on it, which is conjugate only for a diagonal matrix; the
   appendix's full matrices belong to the point-estimated E-step. A Wishart would need a KL that
   NumPyro lacks, which would break the SVI cross-check.
2. **Gamma precisions on $\\Psi$ by default** (a VB factor), so that the model has no free
   parameters and NumPyro's ELBO and the CAVI bound are the same objective. Beal's ML-II point
   estimate is kept as the option ``prior.noise_precision = None`` (a ``numpyro.param`` here).
3. **$q(\\mu_s, \\Lambda_s)$ is joint per output row** (Beal's augmented loading $[\\Lambda_s, \\mu_s]$)
   in CAVI; the model itself puts independent priors on them (Table 3). Factorising them
   (cangermueller/vbmfa) gives a looser bound.
4. **No $\\beta^*_\\Lambda$.** Table 3 writes the row covariance as $\\rho^{-1}\\mathrm{diag}(\\beta^*_\\Lambda)^{-1}$;
   with a Gamma on $\\rho$ a second fixed scale is redundant (absorbed into $b^*$), as in Beal (2003).
5. **The latent prior is the component's own Gaussian** $N(\\kappa_s, \\Sigma_s)$ (Sect. 4). Eq. 11 also writes
   a separate $p(g_n)$; a second prior on $g_n$ would double count, so there is none.
6. **The Dirichlet concentration is per component** (see :func:`gcmfa.models.priors.default_prior`).

References:
  Li, Tian, Sclaroff, Yang. 3D human motion tracking with a coordinated mixture of factor
  analyzers. IJCV 87(1), 2010.
  Beal. Variational algorithms for approximate Bayesian inference. PhD thesis, UCL, 2003, ch. 4.
  Teh, Roweis. Automatic alignment of local representations. NIPS 2002.
"""

from __future__ import annotations

import jax.numpy as jnp
import numpyro
import numpyro.distributions as dist
from jax import Array
from numpyro.ops.indexing import Vindex

from gcmfa.models.priors import GCMFAPrior, noise_structure
from gcmfa.models.types import GCMFAConfig

SITES = (
    "weights",
    "ard_precision",
    "loadings",
    "means",
    "centres",
    "latent_precision",
    "noise_precision",
    "assignment",
    "latent",
    "obs",
)
GLOBAL_SITES = SITES[:7]
LOCAL_SITES = ("assignment", "latent")


def gcmfa_model(
    data: Array | None,
    config: GCMFAConfig,
    prior: GCMFAPrior,
    num_data: int | None = None,
) -> None:
    """The GCMFA generative model (paper Sect. 4-5, Table 3).

    Args:
      data: (N, D) observations, or ``None`` to sample from the prior predictive.
      config: S = ``config.num_components``, d = ``config.latent_dim``, D = ``config.obs_dim``.
      prior: the prior objects; any object with a ``distribution`` method may stand in for a field.
      num_data: N when ``data`` is ``None``.

    The assignment site is a plain ``Categorical``: enumerate it in the guide (``TraceEnum_ELBO``,
    ``infer={"enumerate": "parallel"}``) to get the mean-field bound of the paper, or in the model
    (``config_enumerate``) to get the collapsed bound. Parameters are indexed with ``Vindex`` so both
    work.
    """
    num_components, latent_dim, obs_dim = config.num_components, config.latent_dim, config.obs_dim
    if data is not None:
        num_data = data.shape[0]
    if num_data is None:
        raise ValueError("gcmfa_model needs data or num_data")

    structure = noise_structure(prior.noise_precision)
    weights = numpyro.sample("weights", prior.weights.distribution(num_components))
    with numpyro.plate("components", num_components, dim=-1):
        ard = numpyro.sample("ard_precision", prior.ard.distribution((latent_dim,)))
        loadings = numpyro.sample(
            "loadings",
            dist.Normal(
                0.0,
                jnp.broadcast_to(
                    (1.0 / jnp.sqrt(ard))[..., None, :], ard.shape[:-1] + (obs_dim, latent_dim)
                ),
            ).to_event(2),
        )
        means = numpyro.sample("means", prior.means.distribution(obs_dim))
        centres = numpyro.sample("centres", prior.centres.distribution(latent_dim))
        latent_precision = numpyro.sample(
            "latent_precision", prior.latent_precision.distribution((latent_dim,))
        )
        if structure == "component":  # one diagonal Psi_s per component
            noise_precision = numpyro.sample(
                "noise_precision", prior.noise_precision.distribution((obs_dim,))
            )
    if prior.noise_precision is None:
        noise_precision = numpyro.param(
            "noise_precision", jnp.ones(obs_dim), constraint=dist.constraints.positive
        )
    elif structure == "isotropic":  # Psi = I / psi
        noise_precision = numpyro.sample("noise_precision", prior.noise_precision.distribution())
        noise_precision = jnp.broadcast_to(
            noise_precision[..., None], noise_precision.shape + (obs_dim,)
        )
    elif structure == "diagonal":
        noise_precision = numpyro.sample(
            "noise_precision", prior.noise_precision.distribution((obs_dim,))
        )

    with numpyro.plate("data", num_data, dim=-1):
        s = numpyro.sample("assignment", dist.Categorical(weights))
        kappa = Vindex(centres)[..., s, :]
        g = numpyro.sample(
            "latent",
            dist.Normal(kappa, 1.0 / jnp.sqrt(Vindex(latent_precision)[..., s, :])).to_event(1),
        )
        loc = Vindex(means)[..., s, :] + jnp.einsum(
            "...ij,...j->...i", Vindex(loadings)[..., s, :, :], g - kappa
        )
        if structure == "component":
            noise_precision = Vindex(noise_precision)[..., s, :]
        numpyro.sample(
            "obs", dist.Normal(loc, 1.0 / jnp.sqrt(noise_precision)).to_event(1), obs=data
        )
