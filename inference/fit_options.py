"""What every fit method takes and returns: :class:`FitOptions` (the ``gcmfa fit`` flags),
:class:`FitOutput` and the registry entry :class:`FitMethod` (the methods are in
:mod:`gcmfa.inference.fit`)."""

from __future__ import annotations

import dataclasses
from collections.abc import Callable
from typing import Any, NamedTuple

from gcmfa.inference.initialise import METHODS as INIT_METHODS
from gcmfa.inference.io import FittedModel
from gcmfa.inference.selection import Record, SearchConfig, SelectionResult
from gcmfa.models.priors import NOISE_STRUCTURES, GCMFAPrior

__all__ = ["NOISE_CHOICES", "FitMethod", "FitOptions", "FitOutput", "Progress", "SVIOptions"]


@dataclasses.dataclass(frozen=True)
class SVIOptions:
    """Settings of the ``svi`` method: Adam steps, step size and the guide (only ``"meanfield"``,
    CAVI's family, can be saved as a model)."""

    num_steps: int = 2000
    lr: float = 0.01
    guide: str = "meanfield"


NOISE_CHOICES = ("auto", *NOISE_STRUCTURES)
"""What ``FitOptions.noise`` (``gcmfa fit --noise``) takes."""


@dataclasses.dataclass(frozen=True)
class FitOptions:
    """What every fit method takes (the ``gcmfa fit`` flags).

    Attributes:
      max_components, max_latent_dim: the capacity K and d_max of model selection.
      components, latent_dim: a fixed S and d (both or neither; no model selection).
      init: the latent initialisation, one of :data:`gcmfa.inference.initialise.METHODS`
        (default Isomap: on the development half of the selection panel the paper's LLE left the
        S-curves at 9.6x the noise floor (median) and collapsed separated clusters; Isomap 1.2x;
        ``docs/decisions.md``, "Model search").
      seed: seed of the initialisation's k-means / embedding and of the split draws.
      restarts: repeat with seeds ``seed, seed + 1, ...`` and keep the highest F.
      prior: the prior objects (:class:`gcmfa.models.priors.GCMFAPrior`); ``None``: the
        documented data-scaled defaults (:func:`gcmfa.models.priors.default_prior`).
      dtype: working float dtype (``None``: float64 under ``jax_enable_x64``, else float32).
      max_iter, tol: sweeps per re-convergence and the relative change of F that stops them.
      noise: the noise structure, one of :data:`NOISE_CHOICES`. ``"diagonal"`` (the paper's
        shared diagonal $\\Psi$), ``"isotropic"`` ($\\sigma^2 I$) and ``"component"`` (one diagonal
        $\\Psi_s$ per component; ``vbgcmfa`` and ``svi`` only) recast the prior's noise factor
        (:func:`gcmfa.models.priors.with_noise_structure`). ``"auto"`` (the default) keeps the
        prior's own structure, and when that is the shared diagonal $\\Psi$ and the fit calls most
        of some coordinate's variance noise, fits $\\sigma^2 I$ too and keeps the higher F
        (:func:`gcmfa.inference.fit.fit_with_noise_choice`). Chosen on the selection panel's
        development half (``docs/decisions.md``, "Noise structures"): against the paper's
        diagonal $\\Psi$, which left the height of all 5 S-curves measured as noise, it explained it
        on 3; on the other 2 the bound preferred the diagonal fit.
      n_neighbors, eigen_solver: the LLE / Isomap neighbourhood and LLE's eigen-solver.
      search: the model search (:class:`gcmfa.inference.selection.SearchConfig`); ``None``: the
        method's own (:data:`FIT_METHODS`).
      svi: the ``svi`` method's settings.
    """

    max_components: int = 20
    max_latent_dim: int = 5
    components: int | None = None
    latent_dim: int | None = None
    init: str = "isomap"
    seed: int = 0
    restarts: int = 1
    prior: GCMFAPrior | None = dataclasses.field(default=None, compare=False)
    dtype: Any = None
    max_iter: int = 500
    tol: float = 1e-6
    noise: str = "auto"
    n_neighbors: int = 12
    eigen_solver: str = "auto"
    search: SearchConfig | None = None
    svi: SVIOptions = SVIOptions()

    def __post_init__(self):
        if (self.components is None) != (self.latent_dim is None):
            raise ValueError("components and latent_dim: give both (a fixed structure) or neither")
        for name in ("max_components", "max_latent_dim", "components", "latent_dim", "restarts",
                     "max_iter"):  # fmt: skip
            value = getattr(self, name)
            if value is not None and value < 1:
                raise ValueError(f"{name} must be a positive integer, got {value}")
        if self.init not in INIT_METHODS:
            raise ValueError(f"init must be one of {INIT_METHODS}, got {self.init!r}")
        if self.noise not in NOISE_CHOICES:
            raise ValueError(f"noise must be one of {NOISE_CHOICES}, got {self.noise!r}")
        if not self.tol > 0:
            raise ValueError(f"tol must be positive, got {self.tol}")

    @property
    def fixed(self) -> bool:
        """A fixed structure (S and d given): no model selection."""
        return self.components is not None

    @property
    def capacity(self) -> tuple[int, int]:
        """(K, d_max): the fixed S and d, or the capacity of model selection."""
        if self.fixed:
            return int(self.components), int(self.latent_dim)
        return int(self.max_components), int(self.max_latent_dim)


class FitOutput(NamedTuple):
    """A fitted model ready to save, its JSON summary and the search record (``None`` for SVI)."""

    fitted: FittedModel
    summary: dict
    selection: SelectionResult | None


Progress = Callable[[Record], None]


class FitMethod(NamedTuple):
    """An entry of :data:`FIT_METHODS`.

    :param fit: ``fit(x, options, *, progress=None) -> FitOutput``.
    :param search: the method's default model search, or ``None`` if it fits a fixed structure
      only (then ``options.components`` and ``options.latent_dim`` are required).
    :param restarts: whether ``options.restarts > 1`` is supported.
    :param noises: the ``options.noise`` values it fits (:data:`NOISE_CHOICES` by default).
    """

    name: str
    fit: Callable[..., FitOutput]
    search: SearchConfig | None
    restarts: bool
    description: str
    noises: tuple[str, ...] = NOISE_CHOICES
