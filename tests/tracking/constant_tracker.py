"""A trivial fourth tracker, for the registry test: it holds frame 0's estimate for every frame.

Frame 0's estimate is the start state if one is given (``--init-from-groundtruth``), else the mean
training pose at the triangulated silhouette centre, facing heading 0. It is one module and one
registry line (``TRACKERS["constant"] = SPEC`` or ``register(SPEC)``) away from ``gcmfa track``.
"""

from __future__ import annotations

from dataclasses import dataclass

import jax.numpy as jnp
import numpy as np

from gcmfa.tracking.filters.base import (
    BuildContext,
    TrackerShell,
    TrackEstimate,
    TrackStep,
    triangulate_silhouettes,
)
from gcmfa.tracking.filters.registry import TrackerSpec


@dataclass(frozen=True)
class ConstantConfig:
    """Nothing to set."""


class ConstantTracker(TrackerShell):
    """A :class:`~gcmfa.tracking.filters.base.Tracker` whose state is frame 0's estimate."""

    def __init__(self, mean_pose: np.ndarray, cameras):
        self.mean_pose = jnp.asarray(mean_pose, jnp.float32)
        self.cameras = cameras
        super().__init__(lambda state: (state, state), lambda key, state, obs: (state, state, ()))

    def init(self, key, obs0, start: TrackEstimate | None = None) -> TrackStep:
        if start is None:
            centre = triangulate_silhouettes(obs0, self.cameras)
            start = TrackEstimate(self.mean_pose, jnp.asarray(0.0), jnp.asarray(centre))
        est = TrackEstimate(*(jnp.asarray(a, jnp.float32) for a in start))
        return TrackStep(est, est, ())


def build(context: BuildContext, config: ConstantConfig) -> ConstantTracker:
    return ConstantTracker(np.asarray(context.prior.poses).mean(axis=0), context.cameras)


SPEC = TrackerSpec("constant", "constant pose", "baseline", ConstantConfig, build, "frame 0, held")
