"""The two SVI guides of the GCMFA, on the very model of :mod:`gcmfa.models.gcmfa`.

``"meanfield"``
    A hand-written guide of the **same mean-field family as CAVI** (DESIGN §4, notes §3.3):
    $q(\\pi)\\,\\prod_s q(\\rho_s)\\,q(\\Sigma_s^{-1})\\,q(\\kappa_s)\\prod_i q([\\Lambda_s]_{i\\cdot}, \\mu_{s,i})
    \\;q(\\Psi^{-1})\\prod_n q(s_n)\\,q(g_n)$ with Dirichlet, Gamma, Gamma, full-covariance Gaussian,
    joint Gaussian per loading row and mean (Beal's augmented loading), Gamma, Categorical and
    full-covariance Gaussian factors. $q(s_n)$ is enumerated **in the guide**
    (``infer={"enumerate": "parallel"}``), so the sum over $s_n$ is exact and the objective is the
    paper's factorised bound $F$: at CAVI's parameters its Monte Carlo estimate equals
    :func:`gcmfa.inference.elbo` 's closed form up to Monte Carlo noise from the continuous factors.
    The joint row factor is sampled as $q(\\Lambda_{si\\cdot})\\,q(\\mu_{si} \\mid \\Lambda_{si\\cdot})$,
    both Gaussian, read off one Cholesky factor of the joint covariance (order $[\\Lambda_{si\\cdot},
    \\mu_{si}]$), which is exactly the joint density.

``"autonormal"``
    What a user tries first: ``AutoNormal`` (a diagonal Normal in unconstrained space) on every
    continuous site, with the discrete ``"assignment"`` site **enumerated in the model**
    (``config_enumerate``) and hidden from the autoguide (``handlers.block``, notes §8.2). This
    gives a **collapsed** bound, $E_q[\\log \\sum_s p(s)p(g\\mid s)p(x \\mid g, s)] + H[q]$: a
    different objective from $F$ (notes §8.3), tighter in $s$ but looser in every continuous factor
    (diagonal covariances, no mean-loading coupling). Its value is not comparable to $F$ term by
    term; compare the fitted moments instead.

Analytic KL divergences are used (``config_kl``) for the global sites whose prior does not depend
on other latent variables and for which NumPyro has the KL (the Dirichlet on $\\pi$, the Gammas on
$\\rho$, $\\Sigma^{-1}$ and $\\Psi^{-1}$): that lowers the variance and leaves the expected value,
the ELBO of the guide, unchanged. A prior without a registered KL (e.g.
:class:`gcmfa.models.priors.LogNormalPrior`) falls back to the Monte Carlo term.

All Gamma-family draws of the meanfield guide (and the Dirichlet, as normalised Gammas) come from
one ``jax.random.gamma`` call: its implicit-reparameterisation gradient dominates the compilation
time otherwise. Compiled SVI runners and ELBO estimators are cached per structure.

Parameters of the meanfield guide (``param_map``s) are made and converted in
:mod:`gcmfa.inference.guide_params`.

References:
  Beal. Variational algorithms for approximate Bayesian inference. PhD thesis, UCL, 2003, ch. 4.
  Obermeyer et al. Tensor variable elimination for plated factor graphs. ICML 2019 (TraceEnum).
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpyro
import numpyro.distributions as dist
from jax import Array
from numpyro import handlers
from numpyro.contrib.funsor import config_enumerate
from numpyro.distributions import constraints
from numpyro.infer.autoguide import AutoNormal
from numpyro.infer.initialization import init_to_median, init_to_value

from gcmfa.models.gcmfa import gcmfa_model
from gcmfa.models.priors import GCMFAPrior, noise_shape, noise_structure
from gcmfa.models.types import GCMFAConfig

__all__ = [
    "GUIDES",
    "analytic_kl_sites",
    "check_guide",
    "make_guide",
    "meanfield_guide",
    "svi_model",
]

GUIDES = ("meanfield", "autonormal")
_ANALYTIC_KL_SITES = ("weights", "ard_precision", "latent_precision", "noise_precision")


def check_guide(guide: str) -> str:
    """``guide`` if it is one of :data:`GUIDES`, else ``ValueError``."""
    if guide not in GUIDES:
        raise ValueError(f"guide must be one of {GUIDES}, got {guide!r}")
    return guide


# --------------------------------------------------------------------------------------------
# (a) the mean-field guide
# --------------------------------------------------------------------------------------------


def _joint_gamma(key: Array | None, shapes: list[Array]) -> list[Array]:
    """Unit-rate Gamma draws for several shape arrays with one (reparameterised) sampler call."""
    if key is None:  # unseeded (e.g. shape inference): any positive value will do
        return [jnp.ones_like(a) for a in shapes]
    flat = jnp.concatenate([jnp.reshape(a, (-1,)) for a in shapes])
    g = jax.random.gamma(key, flat, dtype=flat.dtype)
    out, start = [], 0
    for a in shapes:
        out.append(jnp.reshape(g[start : start + a.size], a.shape))
        start += a.size
    return out


class _PresampledGamma(dist.Gamma):
    """``Gamma(concentration, rate)`` whose ``sample`` returns a value drawn beforehand.

    Used to draw all the guide's Gamma-family sites in one sampler call; ``value`` must be a
    reparameterised draw from this Gamma. Being a ``Gamma``, it keeps Gamma's log density and KLs.
    """

    pytree_data_fields = ("value",)

    def __init__(self, concentration, rate, value, *, validate_args=None):
        self.value = value
        super().__init__(concentration, rate, validate_args=validate_args)

    def sample(self, key, sample_shape=()):
        return jnp.broadcast_to(self.value, sample_shape + self.batch_shape + self.event_shape)


class _PresampledDirichlet(dist.Dirichlet):
    """``Dirichlet(concentration)`` whose ``sample`` returns a value drawn beforehand."""

    pytree_data_fields = ("value",)

    def __init__(self, concentration, value, *, validate_args=None):
        self.value = value
        super().__init__(concentration, validate_args=validate_args)

    def sample(self, key, sample_shape=()):
        return jnp.broadcast_to(self.value, sample_shape + self.batch_shape + self.event_shape)


def meanfield_guide(
    data: Array | None,
    config: GCMFAConfig,
    prior: GCMFAPrior,
    num_data: int | None = None,
) -> None:
    """The mean-field guide of CAVI's family, for :func:`gcmfa.models.gcmfa.gcmfa_model`.

    Takes the model's arguments. Its parameters must be supplied (``init_params`` /
    ``param_map``, e.g. from :func:`gcmfa.inference.guide_params.init_guide_params` or
    :func:`gcmfa.inference.guide_params.guide_params_from_cavi`); the
    ``numpyro.param`` defaults below only fix shapes.
    """
    num_components, latent_dim, obs_dim = config.num_components, config.latent_dim, config.obs_dim
    if data is not None:
        num_data = data.shape[0]
    dtype = data.dtype if data is not None else jnp.result_type(float)
    S, d, D, N = num_components, latent_dim, obs_dim, num_data
    pos = constraints.positive
    chol = constraints.lower_cholesky

    def ones(*shape):
        return jnp.ones(shape, dtype)

    def eye(n, *batch):
        return jnp.broadcast_to(jnp.eye(n, dtype=dtype), batch + (n, n))

    kl_sites = analytic_kl_sites(prior, config)

    def infer(name):
        # replay copies the guide's infer dict onto the model site, so the flag lives here
        return {"kl": "analytic"} if name in kl_sites else {}

    # All Gamma-family parameters first, so that one jax.random.gamma call draws every Gamma and the
    # Dirichlet (normalised Gammas): one implicit-reparameterisation sampler to compile, not five.
    conc = numpyro.param("q_weights_concentration", ones(S), constraint=pos)
    a = numpyro.param("q_ard_shape", ones(S, d), constraint=pos)
    b = numpyro.param("q_ard_rate", ones(S, d), constraint=pos)
    la = numpyro.param("q_latent_precision_shape", ones(S, d), constraint=pos)
    lb = numpyro.param("q_latent_precision_rate", ones(S, d), constraint=pos)
    shapes = [conc, a, la]
    structure = noise_structure(prior.noise_precision)
    if prior.noise_precision is not None:  # the noise structure's shape: (D,), () or (S, D)
        nshape = noise_shape(prior.noise_precision, S, D)
        na = numpyro.param("q_noise_shape", ones(*nshape), constraint=pos)
        nb = numpyro.param("q_noise_rate", ones(*nshape), constraint=pos)
        shapes.append(na)
    draws = _joint_gamma(numpyro.prng_key(), shapes)

    numpyro.sample(
        "weights",
        _PresampledDirichlet(conc, draws[0] / draws[0].sum(-1, keepdims=True)),
        infer=infer("weights"),
    )
    with numpyro.plate("components", S, dim=-1):
        numpyro.sample(
            "ard_precision",
            _PresampledGamma(a, b, draws[1] / b).to_event(1),
            infer=infer("ard_precision"),
        )

        rows_loc = numpyro.param("q_rows_loc", jnp.zeros((S, D, d + 1), dtype))
        rows_tril = numpyro.param("q_rows_scale_tril", eye(d + 1, S, D), constraint=chol)
        # q(Lambda_si, mu_si) = q(Lambda_si) q(mu_si | Lambda_si), read off the joint Cholesky factor
        # L = [[L_ll, 0], [l_ml, l_mm]]: Lambda = a + L_ll e1, mu = b + l_ml.e1 + l_mm e2.
        l_ll = rows_tril[..., :d, :d]
        loadings = numpyro.sample(
            "loadings", dist.MultivariateNormal(rows_loc[..., :d], scale_tril=l_ll).to_event(1)
        )
        l_inv = jax.scipy.linalg.solve_triangular(l_ll, eye(d, S, D), lower=True)
        e1 = jnp.einsum("...ikl,...il->...ik", l_inv, loadings - rows_loc[..., :d])
        cond_loc = rows_loc[..., d] + jnp.einsum("...ik,...ik->...i", rows_tril[..., d, :d], e1)
        numpyro.sample("means", dist.Normal(cond_loc, rows_tril[..., d, d]).to_event(1))

        c_loc = numpyro.param("q_centres_loc", jnp.zeros((S, d), dtype))
        c_tril = numpyro.param("q_centres_scale_tril", eye(d, S), constraint=chol)
        numpyro.sample("centres", dist.MultivariateNormal(c_loc, scale_tril=c_tril))

        numpyro.sample(
            "latent_precision",
            _PresampledGamma(la, lb, draws[2] / lb).to_event(1),
            infer=infer("latent_precision"),
        )
        if structure == "component":
            numpyro.sample(
                "noise_precision",
                _PresampledGamma(na, nb, draws[3] / nb).to_event(1),
                infer=infer("noise_precision"),
            )
    if prior.noise_precision is not None and structure != "component":
        noise_q = _PresampledGamma(na, nb, draws[3] / nb)
        numpyro.sample(
            "noise_precision",
            noise_q if structure == "isotropic" else noise_q.to_event(1),
            infer=infer("noise_precision"),
        )

    with numpyro.plate("data", N, dim=-1):
        probs = numpyro.param("q_assignment_probs", ones(N, S) / S, constraint=constraints.simplex)
        numpyro.sample("assignment", dist.Categorical(probs), infer={"enumerate": "parallel"})
        m = numpyro.param("q_latent_loc", jnp.zeros((N, d), dtype))
        c = numpyro.param("q_latent_scale_tril", eye(d, N), constraint=chol)
        numpyro.sample("latent", dist.MultivariateNormal(m, scale_tril=c))


def _has_kl(q: dist.Distribution, p: dist.Distribution) -> bool:
    try:
        dist.kl_divergence(q, p)
    except NotImplementedError:
        return False
    return True


def analytic_kl_sites(prior: GCMFAPrior, config: GCMFAConfig) -> tuple[str, ...]:
    """The global sites whose KL is computed in closed form for this prior (see module docs)."""
    S, d, D = config.num_components, config.latent_dim, config.obs_dim

    def gamma(*shape):
        return dist.Gamma(jnp.ones(shape), jnp.ones(shape)).to_event(1)

    pairs = {
        "weights": (dist.Dirichlet(jnp.ones(S)), prior.weights.distribution(S)),
        "ard_precision": (gamma(S, d), prior.ard.distribution((d,)).expand((S,))),
        "latent_precision": (
            gamma(S, d),
            prior.latent_precision.distribution((d,)).expand((S,)),
        ),
    }
    structure = noise_structure(prior.noise_precision)
    if structure == "isotropic":
        pairs["noise_precision"] = (dist.Gamma(1.0, 1.0), prior.noise_precision.distribution())
    elif structure == "component":
        pairs["noise_precision"] = (
            gamma(S, D),
            prior.noise_precision.distribution((D,)).expand((S,)),
        )
    elif prior.noise_precision is not None:
        pairs["noise_precision"] = (gamma(D), prior.noise_precision.distribution((D,)))
    return tuple(name for name in _ANALYTIC_KL_SITES if name in pairs and _has_kl(*pairs[name]))


def svi_model(prior: GCMFAPrior, config: GCMFAConfig, guide: str = "meanfield"):
    """The model as SVI sees it for ``guide``: analytic KLs marked, or ``assignment`` enumerated.

    Returns a callable with :func:`gcmfa_model` 's signature.
    """
    if check_guide(guide) == "meanfield" or config.num_components == 1:
        return gcmfa_model
    return config_enumerate(gcmfa_model)


def make_guide(guide: str = "meanfield", init_values: dict[str, Array] | None = None):
    """The guide callable: :func:`meanfield_guide`, or an ``AutoNormal`` on the blocked model.

    Args:
      guide: ``"meanfield"`` or ``"autonormal"``.
      init_values: for ``"autonormal"``, constrained site values to centre the initial guide on
        (e.g. CAVI's posterior means, :func:`autonormal_init_values`); default: the prior median.
    """
    if check_guide(guide) == "meanfield":
        return meanfield_guide
    init_loc_fn = init_to_value(values=init_values) if init_values else init_to_median
    return AutoNormal(handlers.block(gcmfa_model, hide=["assignment"]), init_loc_fn=init_loc_fn)
