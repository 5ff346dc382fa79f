"""The trackers by name: the one registry that ``gcmfa track``, :mod:`gcmfa.tracking.track` and the
Table 6 experiment read.

A :class:`TrackerSpec` names a tracker, labels it for tables, gives its role (``"ours"``: the
paper's latent-space MHT, Algorithm 2; ``"baseline"``: the APF and the GPLVM-PF of Table 6), its
config dataclass and its build function ``build(context, config) -> Tracker``, where the context
is a :class:`~gcmfa.tracking.filters.base.BuildContext` (likelihood, fitted GCMFA, tracking
prior, cameras, model path). Adding a tracker is one module and one :func:`register` call.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, fields, replace
from typing import Any

from gcmfa.errors import InputError
from gcmfa.tracking.filters import apf, gplvm_pf, mht
from gcmfa.tracking.filters.base import BuildContext, Tracker

ROLES = ("ours", "baseline")


@dataclass(frozen=True)
class TrackerSpec:
    """One tracker of the registry.

    Attributes:
      name: the ``--method`` name (and the key of Table 6's JSON).
      label: its name in tables and figures.
      role: ``"ours"`` or ``"baseline"`` (Table 6 compares ours with each baseline).
      config_type: its frozen config dataclass (``config_type()`` is the default).
      build: ``(BuildContext, config) -> Tracker``.
      summary: a few words for ``gcmfa track --help``.
    """

    name: str
    label: str
    role: str
    config_type: type
    build: Callable[[BuildContext, Any], Tracker]
    summary: str = ""


TRACKERS: dict[str, TrackerSpec] = {}


def register(spec: TrackerSpec) -> TrackerSpec:
    """Add a tracker (its name must be new; one ``"ours"`` at most)."""
    if spec.role not in ROLES:
        raise ValueError(f"tracker {spec.name!r}: role must be one of {ROLES}, got {spec.role!r}")
    if spec.name in TRACKERS:
        raise ValueError(f"tracker {spec.name!r} is registered already")
    if spec.role == "ours" and names("ours"):
        raise ValueError(f"tracker {spec.name!r}: {names('ours')[0]!r} is ours already")
    TRACKERS[spec.name] = spec
    return spec


def names(role: str | None = None) -> tuple[str, ...]:
    """The registered names in registration order (of one role, if given)."""
    return tuple(n for n, s in TRACKERS.items() if role is None or s.role == role)


def get(name: str) -> TrackerSpec:
    """The spec of ``name``.

    Raises:
      InputError: no such tracker.
    """
    if name not in TRACKERS:
        raise InputError(f"--method: unknown tracker {name!r}; choose one of {', '.join(names())}")
    return TRACKERS[name]


def has_particles(config_type: type) -> bool:
    """Whether ``--particles`` applies: the config has a ``num_particles`` field."""
    return "num_particles" in {f.name for f in fields(config_type)}


def config_for(name: str, config=None, num_particles: int | None = None):
    """The config of a run: ``config`` (default ``config_type()``), with ``num_particles`` set
    where given and the config has that field (the other trackers ignore it)."""
    spec = get(name)
    config = spec.config_type() if config is None else config
    if not isinstance(config, spec.config_type):
        raise TypeError(f"tracker {name!r}: config must be a {spec.config_type.__name__}")
    if num_particles is not None and has_particles(spec.config_type):
        config = replace(config, num_particles=num_particles)
    return config


def build_tracker(
    name: str, context: BuildContext, config=None, num_particles: int | None = None
) -> Tracker:
    """Construct the tracker ``name`` with :func:`config_for`'s config."""
    return get(name).build(context, config_for(name, config, num_particles))


register(
    TrackerSpec(
        "mht",
        "MHT",
        "ours",
        mht.MHTConfig,
        mht.build,
        "the latent-space multiple-hypothesis tracker (paper Algorithm 2)",
    )
)
register(
    TrackerSpec(
        "apf",
        "APF",
        "baseline",
        apf.APFConfig,
        apf.build,
        "the annealed particle filter in the pose space (Deutscher et al. 2000)",
    )
)
register(
    TrackerSpec(
        "gplvm",
        "GPLVM-PF",
        "baseline",
        gplvm_pf.GPLVMPFConfig,
        gplvm_pf.build,
        "a particle filter in a GPLVM latent space (Tian et al. 2005)",
    )
)
