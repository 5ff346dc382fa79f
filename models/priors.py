"""Prior objects of the GCMFA (paper Table 3 and Sect. 5.2), swappable without touching inference.

Each prior is a small NamedTuple of arrays (a pytree, so it passes through ``jax.jit``). Its class
names its family; ``distribution(shape)`` gives the NumPyro distribution the model samples from.
The NumPyro model (:func:`gcmfa.models.gcmfa.gcmfa_model`) and SVI accept any prior with a
``distribution`` method; coordinate-ascent VB (CAVI) needs the conjugate family of each site and
raises ``NotImplementedError`` for anything else (see :func:`check_conjugate`).

Swap a prior by replacing one field of :class:`GCMFAPrior`::

    prior = default_prior(data, config)._replace(ard=GammaPrior(shape=2.0, rate=0.5))
    prior = prior._replace(ard=LogNormalPrior(loc=0.0, scale=1.0))   # SVI only
"""

from __future__ import annotations

from typing import NamedTuple

import jax.numpy as jnp
import numpy as np
import numpyro.distributions as dist
from jax import Array


class DirichletPrior(NamedTuple):
    """Symmetric Dirichlet on the mixing weights, $\\pi \\sim \\mathrm{Dir}(u^*, \\dots, u^*)$.

    Conjugate to the categorical assignments. ``concentration`` is $u^*$ per component.
    """

    concentration: Array

    conjugate = True

    def distribution(self, num_components: int) -> dist.Distribution:
        return dist.Dirichlet(jnp.broadcast_to(self.concentration, (num_components,)))


class GammaPrior(NamedTuple):
    """Gamma prior on precisions, shape $a^*$ and **rate** $b^*$ (mean a/b), broadcast elementwise.

    Conjugate to a Gaussian whose precision it is: the ARD precisions of the loading columns,
    the latent precisions $1/\\Sigma_{s,jj}$ and the noise precisions $1/\\Psi_{ii}$.
    """

    shape: Array
    rate: Array

    conjugate = True

    def distribution(self, shape: tuple[int, ...]) -> dist.Distribution:
        a = jnp.broadcast_to(self.shape, shape)
        b = jnp.broadcast_to(self.rate, shape)
        return dist.Gamma(a, b).to_event(len(shape))


class GaussianPrior(NamedTuple):
    """Diagonal Gaussian prior $N(m^*, \\mathrm{diag}(\\beta^*)^{-1})$ on a vector.

    Used for the component means $\\mu_s$ (length D) and the latent centres $\\kappa_s$ (length d).
    Conjugate to the Gaussian likelihood terms in which the vector appears linearly.
    """

    mean: Array
    precision: Array

    conjugate = True

    def distribution(self, size: int) -> dist.Distribution:
        loc = jnp.broadcast_to(self.mean, (size,))
        scale = jnp.broadcast_to(1.0 / jnp.sqrt(self.precision), (size,))
        return dist.Normal(loc, scale).to_event(1)


class IsotropicGammaPrior(NamedTuple):
    """Isotropic noise $\\Psi = \\psi^{-1} I$ with one precision $\\psi \\sim \\mathrm{Gamma}(a^*, b^*)$.

    A noise structure for ``noise_precision`` (site shape ()): every coordinate of every component
    gets the same noise variance. Conjugate like :class:`GammaPrior`; ``shape`` and ``rate`` are
    scalars.
    """

    shape: Array
    rate: Array

    conjugate = True

    def distribution(self, shape: tuple[int, ...] = ()) -> dist.Distribution:
        del shape  # one precision whatever D is
        return dist.Gamma(jnp.asarray(self.shape), jnp.asarray(self.rate))


class ComponentGammaPrior(NamedTuple):
    """Per-component diagonal noise $\\Psi_s$, $1/\\Psi_{s,ii} \\sim \\mathrm{Gamma}(a^*_i, b^*_i)$
    independently for every component s (the "unique" errors of McLachlan's MFA, EMMIXmfa).

    A noise structure for ``noise_precision`` (site shape (S, D), in the components plate): the
    paper's model shares one $\\Psi$ across components (:class:`GammaPrior`); this variant lets
    each component's residual variance differ, which makes the mixture marginal a stronger density
    at the cost of D parameters per component. Conjugate; ``shape`` and ``rate`` broadcast to (D,).
    """

    shape: Array
    rate: Array

    conjugate = True

    distribution = GammaPrior.distribution  # per component: the components plate adds the S axis


NOISE_STRUCTURES = ("diagonal", "isotropic", "component")
"""The noise structures, named by the ``noise_precision`` prior that declares them: ``GammaPrior``
(or ``None``, an ML-II point estimate) the paper's shared diagonal $\\Psi$,
:class:`IsotropicGammaPrior` $\\sigma^2 I$, :class:`ComponentGammaPrior` one diagonal $\\Psi_s$ per
component."""


def noise_structure(noise_prior) -> str:
    """The noise structure (:data:`NOISE_STRUCTURES`) a ``noise_precision`` prior declares."""
    if isinstance(noise_prior, IsotropicGammaPrior):
        return "isotropic"
    if isinstance(noise_prior, ComponentGammaPrior):
        return "component"
    return "diagonal"


def noise_shape(noise_prior, num_components: int, obs_dim: int) -> tuple[int, ...]:
    """The shape of the ``noise_precision`` site: () isotropic, (D,) shared, (S, D) per component."""
    return {"isotropic": (), "diagonal": (obs_dim,), "component": (num_components, obs_dim)}[
        noise_structure(noise_prior)
    ]


def with_noise_structure(prior: GCMFAPrior, structure: str) -> GCMFAPrior:
    """``prior`` with its noise prior recast as ``structure`` (:data:`NOISE_STRUCTURES`).

    The hyperparameters carry over: per-coordinate ones stay per coordinate (``"component"``
    repeats them for every component); ``"isotropic"`` takes the mean shape and the mean rate
    over coordinates (for the default prior, Gamma(1, 1e-3 * the mean data variance)).
    An ML-II prior (``None``) stays ``None`` for ``"diagonal"`` and is refused otherwise.
    """
    if structure not in NOISE_STRUCTURES:
        raise ValueError(f"noise structure must be one of {NOISE_STRUCTURES}, got {structure!r}")
    noise = prior.noise_precision
    if noise is None:
        if structure != "diagonal":
            raise ValueError(
                f"{structure} noise is a VB factor: give noise_precision a Gamma prior"
            )
        return prior
    a, b = jnp.asarray(noise.shape), jnp.asarray(noise.rate)
    if structure == "isotropic":
        new = IsotropicGammaPrior(shape=jnp.mean(a), rate=jnp.mean(b))
    elif structure == "component":
        new = ComponentGammaPrior(shape=a, rate=b)
    else:
        new = GammaPrior(shape=a, rate=b)
    return prior._replace(noise_precision=new)


class LogNormalPrior(NamedTuple):
    """A non-conjugate alternative for any precision: $\\log \\rho \\sim N(\\text{loc}, \\text{scale}^2)$.

    Usable with SVI; CAVI raises ``NotImplementedError`` (it has no closed-form update for it).
    """

    loc: Array
    scale: Array

    conjugate = False

    def distribution(self, shape: tuple[int, ...]) -> dist.Distribution:
        loc = jnp.broadcast_to(self.loc, shape)
        scale = jnp.broadcast_to(self.scale, shape)
        return dist.LogNormal(loc, scale).to_event(len(shape))


class GCMFAPrior(NamedTuple):
    """All priors of the GCMFA; one field per prior site of the NumPyro model.

    :param weights: prior on $\\pi$ (site ``"weights"``), :class:`DirichletPrior`.
    :param ard: prior on the ARD precisions $\\rho_{s,j}$ of loading column j of component s
        (site ``"ard_precision"``), :class:`GammaPrior`. Rows of $\\Lambda_s$ are
        $N(0, \\mathrm{diag}(\\rho_s)^{-1})$ (Table 3).
    :param means: prior on $\\mu_s$ (site ``"means"``), :class:`GaussianPrior` of length D.
    :param centres: prior on $\\kappa_s$ (site ``"centres"``), :class:`GaussianPrior` of length d.
    :param latent_precision: prior on the precisions $1/\\Sigma_{s,jj}$ (site
        ``"latent_precision"``), :class:`GammaPrior`.
    :param noise_precision: prior on $1/\\Psi_{ii}$ (site ``"noise_precision"``),
        :class:`GammaPrior` (the paper's shared diagonal $\\Psi$), or ``None`` for a point estimate
        of it (ML-II, as in Beal's VBMFA); :class:`IsotropicGammaPrior` ($\\sigma^2 I$) or
        :class:`ComponentGammaPrior` (one diagonal $\\Psi_s$ per component) declare the other
        noise structures (:func:`noise_structure`).
    """

    weights: DirichletPrior
    ard: GammaPrior
    means: GaussianPrior
    centres: GaussianPrior
    latent_precision: GammaPrior
    noise_precision: GammaPrior | IsotropicGammaPrior | ComponentGammaPrior | None


def default_prior(
    data: Array | np.ndarray | None, latent_dim: int, *, dtype=jnp.float32
) -> GCMFAPrior:
    """The default, data-scaled priors (documented like scikit-learn's defaults).

    - ``weights``: Dirichlet with concentration 1 per component (uniform over the simplex for any S).
      Beal's VBMFA keeps the *total* concentration at 1 (alpha/S per component); a per-component
      concentration makes the prior on each weight the same whatever S is, so the Dirichlet's share
      of the bound changes with S only through the number of components.
    - ``ard``: Gamma(1, 1) on each column precision, Beal's ``pa = pb = 1``.
    - ``means``: N(data mean, diag(1 / data variance)), Beal's ``mean_mcl``/``nu_mcl`` initialisation:
      component means spread like the data.
    - ``centres``: N(0, I) on $\\kappa_s$: the global latent space is scaled to unit variance (LLE/PCA
      initialisation rescales to unit variance, Appendix).
    - ``latent_precision``: Gamma(1, 0.01): mean precision 100, i.e. a component's latent spread
      ~0.1 of the unit-variance latent space (a strip of 1/S of a uniform unit-variance coordinate
      has variance 1/S^2, so this matches S ~ 10), shape 1 keeping it weak. The rate is a
      pseudo sum of squares added to every component's latent scatter; with the former rate 0.1
      it pushed each component's latent spread up independently of its neighbours (the
      per-component scale $\\Lambda_s \\to \\Lambda_s/c$, $\\Sigma_s \\to c^2\\Sigma_s$ is otherwise
      nearly free), so the latent Gaussians grew into each other and $p(s \\mid g)$ of Eq. 7 blended
      the wrong components. Measured on the S-curve (noise 0.06, fixed S, d=2, isotropic noise,
      initialised at the true coordinates, 300 sweeps): Eq. 7 reconstruction RMSE (x, h, z) vs the
      clean points, sklearn N=800 S=10: rate 0.1 (0.147, 0.126, 0.088) -> 0.01 (0.061, 0.071,
      0.053); Roweis N=1200 S=12: (0.194, 0.101, 0.090) -> (0.055, 0.061, 0.055), i.e. equal to
      the hard-assignment reconstruction, and F was higher with 0.01 in both (rate 0.001: similar
      errors, lower F).
    - ``noise_precision``: Gamma(1, 1e-3 * data variance) per dimension: mean precision
      1000 / variance, i.e. an expected noise standard deviation of ~3 % of the data's, shape 1
      so the data dominate after a handful of points.

    Args:
      data: (N, D) training data, used only for the data-scaled defaults; ``None`` gives a unit-scale
        prior (zero mean, unit variance) whose ``means`` length is broadcast later.
      latent_dim: d (or d_max).
      dtype: float dtype of the arrays.
    """
    del latent_dim  # the latent priors are per-dimension scalars broadcast to any d
    if data is None:
        mean, var = jnp.zeros((), dtype), jnp.ones((), dtype)
    else:
        x = np.asarray(data, dtype=np.float64)
        mean = jnp.asarray(x.mean(axis=0), dtype)
        var = jnp.asarray(np.maximum(x.var(axis=0), 1e-12), dtype)
    one = jnp.ones((), dtype)
    return GCMFAPrior(
        weights=DirichletPrior(concentration=one),
        ard=GammaPrior(shape=one, rate=one),
        means=GaussianPrior(mean=mean, precision=1.0 / var),
        centres=GaussianPrior(mean=jnp.zeros((), dtype), precision=one),
        latent_precision=GammaPrior(shape=one, rate=jnp.asarray(0.01, dtype)),
        noise_precision=GammaPrior(shape=one, rate=1e-3 * var),
    )


def check_conjugate(prior: GCMFAPrior) -> None:
    """Raise ``NotImplementedError`` unless every prior has the conjugate family CAVI needs."""
    expected = {
        "weights": DirichletPrior,
        "ard": GammaPrior,
        "means": GaussianPrior,
        "centres": GaussianPrior,
        "latent_precision": GammaPrior,
        "noise_precision": (GammaPrior, IsotropicGammaPrior, ComponentGammaPrior, type(None)),
    }
    for name, family in expected.items():
        value = getattr(prior, name)
        if not isinstance(value, family):
            raise NotImplementedError(
                f"CAVI has no closed-form update for a {type(value).__name__} prior on '{name}'; "
                f"use a conjugate prior ({getattr(family, '__name__', family)}) or SVI "
                "(gcmfa.inference.svi)"
            )
