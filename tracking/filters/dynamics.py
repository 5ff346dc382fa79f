"""Linear dynamics of the root (pelvis position, heading) and of latent / pose states.

The paper models "the global translation ... separately by simple linear dynamics learned from
motion capture data" (Sect. 7) and predicts the latent modes with "a simple constant velocity
predictor" (Algorithm 2). Both are the same damped constant-velocity model here:

.. math::
    v_t = r_t - r_{t-1}, \\qquad r_{t+1} = r_t + a \\odot v_t + \\epsilon_t,
    \\quad \\epsilon_t \\sim N(0, \\mathrm{diag}(q)),

with one damping coefficient ``a`` per group of coordinates, fitted by least squares on the
velocities of the training clips (``a = sum <v_{t+1}, v_t> / sum |v_t|^2`` over the group), and
the noise variance ``q`` the mean squared residual. Groups keep the model invariant to the
walking direction: the two horizontal pelvis axes share one coefficient (a full 2x2 matrix with
an offset would learn the training clips' compass direction, which a test subject need not
share), the vertical axis has its own, and the heading its own. ``a = 1`` is the undamped
constant-velocity model; ``a = 0`` is a random walk.

Everything is in the HumanEva world frame: Z up, millimetres; the heading in radians (unwrapped
over time before differencing).
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import NamedTuple

import jax.numpy as jnp
import numpy as np
from jax import Array


class DampedVelocity(NamedTuple):
    """A damped constant-velocity model, per coordinate (K coordinates).

    Attributes:
      damping: (K,) ``a``: the fraction of the last velocity carried into the next step.
      noise_std: (K,) ``sqrt(q)``: standard deviation of the one-step prediction residual.
    """

    damping: Array
    noise_std: Array


class RootDynamics(NamedTuple):
    """Dynamics of the root: pelvis (3 coordinates, mm) and heading (1, radians).

    Attributes:
      pelvis: :class:`DampedVelocity` with K = 3.
      heading: :class:`DampedVelocity` with K = 1.
    """

    pelvis: DampedVelocity
    heading: DampedVelocity


def predict(model: DampedVelocity, current: Array, previous: Array) -> Array:
    """Constant-velocity prediction ``r_t + a (r_t - r_{t-1})``; any leading batch axes.

    Args:
      model: the dynamics (K coordinates).
      current: (..., K) state at time t.
      previous: (..., K) state at time t - 1.

    Returns:
      (..., K) predicted state at t + 1.
    """
    return current + model.damping * (current - previous)


def fit_damped_velocity(
    trajectories: Sequence[np.ndarray],
    groups: Sequence[Sequence[int]] | None = None,
    min_noise_std: float | np.ndarray = 1e-6,
) -> DampedVelocity:
    """Fit the damping and the noise of a damped constant-velocity model by least squares.

    Args:
      trajectories: clips, each (T_i, K) (T_i >= 3; shorter clips are skipped).
      groups: partition of the K coordinates into groups sharing one damping coefficient
        (and one noise level); default: every coordinate its own group.
      min_noise_std: floor of the fitted noise standard deviation (scalar or (K,)).

    Returns:
      :class:`DampedVelocity` with (K,) arrays (float64 NumPy).

    Raises:
      ValueError: no clip has three frames.
    """
    clips = [np.asarray(t, np.float64) for t in trajectories]
    clips = [c if c.ndim == 2 else c[:, None] for c in clips]
    clips = [c for c in clips if c.shape[0] >= 3]
    if not clips:
        raise ValueError("fit_damped_velocity: need at least one trajectory of 3 or more frames")
    k = clips[0].shape[1]
    groups = [list(g) for g in groups] if groups is not None else [[i] for i in range(k)]
    v_prev = np.concatenate([np.diff(c, axis=0)[:-1] for c in clips])  # (N, K)
    v_next = np.concatenate([np.diff(c, axis=0)[1:] for c in clips])
    damping = np.ones(k)
    noise = np.zeros(k)
    for g in groups:
        num = float(np.sum(v_next[:, g] * v_prev[:, g]))
        den = float(np.sum(v_prev[:, g] ** 2))
        a = num / den if den > 0 else 0.0
        a = float(np.clip(a, 0.0, 1.0))  # stable and never reversing
        res = v_next[:, g] - a * v_prev[:, g]
        damping[g] = a
        noise[g] = np.sqrt(np.mean(res**2))
    noise = np.maximum(noise, np.broadcast_to(np.asarray(min_noise_std, np.float64), (k,)))
    return DampedVelocity(damping=damping, noise_std=noise)


def fit_root_dynamics(
    pelvis: Sequence[np.ndarray], heading: Sequence[np.ndarray], min_pelvis_std: float = 1.0
) -> RootDynamics:
    """Learn the root dynamics from training mocap (Sect. 7).

    Args:
      pelvis: clips of pelvis positions, each (T_i, 3) mm, Z up, at the tracking frame rate.
      heading: the same clips' headings, each (T_i,) radians (unwrapped here).
      min_pelvis_std: floor (mm) of the pelvis noise.

    Returns:
      :class:`RootDynamics` (x and y share one damping coefficient; z and heading their own).
    """
    pel = fit_damped_velocity(pelvis, groups=[[0, 1], [2]], min_noise_std=min_pelvis_std)
    head = fit_damped_velocity(
        [np.unwrap(np.asarray(h, np.float64).reshape(-1))[:, None] for h in heading],
        min_noise_std=1e-3,
    )
    return RootDynamics(pelvis=pel, heading=head)


def default_root_dynamics() -> RootDynamics:
    """Undamped constant velocity with 20 mm / 0.05 rad noise (for tests and a missing fit)."""
    return RootDynamics(
        pelvis=DampedVelocity(np.ones(3), np.full(3, 20.0)),
        heading=DampedVelocity(np.ones(1), np.full(1, 0.05)),
    )


def root_dynamics_to_dict(dyn: RootDynamics) -> dict:
    """JSON-able form of :class:`RootDynamics` (for model headers and caches)."""
    return {
        "pelvis_damping": np.asarray(dyn.pelvis.damping).tolist(),
        "pelvis_noise_std": np.asarray(dyn.pelvis.noise_std).tolist(),
        "heading_damping": np.asarray(dyn.heading.damping).tolist(),
        "heading_noise_std": np.asarray(dyn.heading.noise_std).tolist(),
    }


def root_dynamics_from_dict(d: dict) -> RootDynamics:
    """Inverse of :func:`root_dynamics_to_dict`."""
    return RootDynamics(
        pelvis=DampedVelocity(
            np.asarray(d["pelvis_damping"], float), np.asarray(d["pelvis_noise_std"], float)
        ),
        heading=DampedVelocity(
            np.asarray(d["heading_damping"], float), np.asarray(d["heading_noise_std"], float)
        ),
    )


def pose_step_std(poses: Sequence[np.ndarray], floor: float = 1e-3) -> np.ndarray:
    """Per-coordinate standard deviation of the one-frame change of a pose/latent vector.

    Used for the annealed particle filter's diffusion noise (Deutscher et al. 2000 set it from
    the largest expected change per frame) and the GPLVM-PF's latent diffusion.

    Args:
      poses: clips, each (T_i, D).
      floor: lower bound of every entry.

    Returns:
      (D,) standard deviations.
    """
    steps = np.concatenate(
        [np.diff(np.asarray(p, np.float64), axis=0) for p in poses if len(p) > 1]
    )
    return np.maximum(np.sqrt(np.mean(steps**2, axis=0)), floor)


def as_jax(dyn: RootDynamics, dtype=jnp.float32) -> RootDynamics:
    """The same dynamics as JAX arrays of ``dtype`` (for closing over in jitted trackers)."""
    return RootDynamics(
        pelvis=DampedVelocity(*(jnp.asarray(a, dtype) for a in dyn.pelvis)),
        heading=DampedVelocity(*(jnp.asarray(a, dtype) for a in dyn.heading)),
    )
