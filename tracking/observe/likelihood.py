"""The bidirectional, render-free chamfer likelihood (``notes/tracking_anchors.md`` §3.2).

The paper scores a hypothesis by "the chamfer matching cost between the projected model and the
image silhouettes", taken as proportional to the negative log-likelihood (Sect. 6.2; Balan et al.
2005). Here, for a hypothesis with posed capsules (:mod:`gcmfa.tracking.observe.body`) and each camera c:

1. every capsule's end points are projected (full Bouguet model) and its end radii become pixel
   radii ``rho = f r / Z_c`` (f the mean focal length), giving a 2-D tapered capsule;
2. **model -> data**: ``num_along x len(across)`` points on a grid over each projected capsule
   (``across`` in units of the local radius, so +-0.8 lies just inside the limb outline) plus
   one point just inside each rounded end are looked up bilinearly in the distance transform
   ``D_c`` of the observed silhouette; their robust mean penalises limbs outside the silhouette;
3. **data -> model**: each of the S silhouette samples gets its distance to the nearest projected
   capsule (point-to-segment distance minus the interpolated radius, clipped at 0); their robust
   mean penalises silhouette left unexplained (without it limbs collapse into the torso);
4. ``cost = sum_c valid_c (w_model m2d_c + w_data d2m_c)`` in pixels, ``log p(z | X) = -cost / T``.

Distances are robustly truncated with ``tau * tanh(d / tau)`` (linear, i.e. ordinary chamfer,
for d << tau, bounded by tau), so blobs, shadows and missing parts cannot dominate. Points
outside the image look up the border value plus their distance to the image. Everything is one
``jit(vmap(vmap))`` over hypotheses x cameras with fixed shapes and no rendering, and it is
differentiable (a.e.) in the joint positions.
"""

from __future__ import annotations

import dataclasses
import functools

import jax
import jax.numpy as jnp
import numpy as np

from gcmfa.tracking.mocap.kinematics import forward_kinematics
from gcmfa.tracking.observe.body import BodyModel, BodyParts, body_parts
from gcmfa.tracking.observe.camera import Camera, project, to_camera_frame


@dataclasses.dataclass(frozen=True)
class ChamferConfig:
    """Static settings of the chamfer cost.

    Attributes:
      num_along: model points per capsule along its axis.
      across: offsets across the axis, in units of the local projected radius.
      cap: position of the end points beyond each axis end, in units of the end radius.
      tau: robust truncation scale (px) of every distance.
      weight_model: weight of the model -> data term.
      weight_data: weight of the data -> model term.
      chunk_size: hypotheses per vectorised chunk (``lax.map`` over chunks of a ``vmap``), which
        keeps the (chunk, C, P, S) intermediates in cache: about 25% faster on CPU for batches of
        thousands. ``None`` (default) = 256 on CPU and one ``vmap`` over the whole batch on an
        accelerator; 0 = never chunk.
    """

    num_along: int = 5
    across: tuple[float, ...] = (-0.8, 0.0, 0.8)
    cap: float = 0.7
    tau: float = 20.0
    weight_model: float = 1.0
    weight_data: float = 1.0
    chunk_size: int | None = None


DEFAULT_CONFIG = ChamferConfig()
_EPS = 1e-6


def _safe_norm(x, axis=-1):
    return jnp.sqrt(jnp.sum(x * x, axis=axis) + _EPS)


def project_parts(parts: BodyParts, camera: Camera):
    """Project posed capsules into one camera as 2-D tapered capsules.

    Args:
      parts: start/end (P, 3) mm, radii (P,) mm.
      camera: a single camera.

    Returns:
      (a (P, 2), b (P, 2), rho_a (P,), rho_b (P,)): projected axis end points and pixel radii.
    """
    a = project(camera, parts.start)
    b = project(camera, parts.end)
    f = 0.5 * (camera.fc[0] + camera.fc[1])
    za = jnp.maximum(to_camera_frame(camera, parts.start)[..., 2], 1.0)
    zb = jnp.maximum(to_camera_frame(camera, parts.end)[..., 2], 1.0)
    return a, b, f * parts.radius_start / za, f * parts.radius_end / zb


def model_points(a, b, rho_a, rho_b, config: ChamferConfig = DEFAULT_CONFIG):
    """Points on a grid over each projected capsule: (P, num_along * len(across) + 2, 2) px."""
    d = b - a
    length = _safe_norm(d)
    u = d / length[:, None]
    n = jnp.stack([-u[:, 1], u[:, 0]], axis=-1)
    t = jnp.linspace(0.0, 1.0, config.num_along, dtype=a.dtype)
    s = jnp.asarray(config.across, a.dtype)
    rho_t = rho_a[:, None] + t[None, :] * (rho_b - rho_a)[:, None]  # (P, A)
    centre = a[:, None, :] + t[None, :, None] * d[:, None, :]  # (P, A, 2)
    grid = (
        centre[:, :, None, :]
        + (s[None, None, :, None] * rho_t[:, :, None, None]) * n[:, None, None, :]
    )  # (P, A, K, 2)
    grid = grid.reshape(a.shape[0], -1, 2)
    caps = jnp.stack(
        [a - config.cap * rho_a[:, None] * u, b + config.cap * rho_b[:, None] * u], axis=1
    )
    return jnp.concatenate([grid, caps], axis=1)


def bilinear_lookup(image, points):
    """Bilinear lookup of image (H, W) at pixel points (..., 2) (u, v) -> (...,).

    Points outside the image take the value at the nearest border point plus their distance
    to the image rectangle (exact for a distance transform).
    """
    h, w = image.shape
    u, v = points[..., 0], points[..., 1]
    uc = jnp.clip(u, 0.0, w - 1.0)
    vc = jnp.clip(v, 0.0, h - 1.0)
    outside = jnp.sqrt((u - uc) ** 2 + (v - vc) ** 2 + _EPS) - jnp.sqrt(_EPS)
    u0 = jnp.clip(jnp.floor(uc), 0, w - 2)
    v0 = jnp.clip(jnp.floor(vc), 0, h - 2)
    fu = uc - u0
    fv = vc - v0
    i0 = v0.astype(jnp.int32) * w + u0.astype(jnp.int32)
    flat = image.reshape(-1).astype(points.dtype)
    g00 = flat[i0]
    g01 = flat[i0 + 1]
    g10 = flat[i0 + w]
    g11 = flat[i0 + w + 1]
    top = g00 + fu * (g01 - g00)
    bottom = g10 + fu * (g11 - g10)
    return top + fv * (bottom - top) + outside


def _robust(d, tau):
    return tau * jnp.tanh(d / tau)


def capsule_distance(q, a, b, rho_a, rho_b):
    """Distance of points q (S, 2) to the nearest 2-D tapered capsule (P) -> (S,), 0 inside.

    Point-to-segment distance minus the radius interpolated at the closest point, clipped at 0.
    Written as (P, S) element-wise terms from expanded dot products, S innermost (about 2x
    faster on CPU than broadcasting (S, P, 2) differences), in coordinates centred on the
    samples' mean so that float32 keeps sub-pixel precision.
    """
    centre = jnp.mean(q, axis=0)
    q = q - centre
    a = a - centre
    d = b - centre - a  # (P, 2)
    len2 = jnp.sum(d * d, axis=-1) + _EPS  # (P,)
    qx, qy = q[None, :, 0], q[None, :, 1]  # (1, S)
    # (P, S) products written element-wise, not as matmuls: no reduced-precision (TF32) dots
    e = d[:, 0:1] * qx + d[:, 1:2] * qy - jnp.sum(a * d, axis=-1)[:, None]  # (q - a) . d
    w2 = (
        (qx * qx + qy * qy)
        - 2.0 * (a[:, 0:1] * qx + a[:, 1:2] * qy)
        + jnp.sum(a * a, axis=-1)[:, None]
    )
    t = jnp.clip(e / len2[:, None], 0.0, 1.0)
    r2 = jnp.maximum(w2 - 2.0 * t * e + t * t * len2[:, None], 0.0)  # |q - a - t d|^2
    dist = jnp.sqrt(r2 + _EPS) - (rho_a[:, None] + t * (rho_b - rho_a)[:, None])
    return jnp.maximum(jnp.min(dist, axis=0), 0.0)


def camera_cost(parts: BodyParts, camera: Camera, distance, samples, config=DEFAULT_CONFIG):
    """Chamfer cost (px) of one hypothesis in one camera: (m2d, d2m) scalars."""
    a, b, ra, rb = project_parts(parts, camera)
    pts = model_points(a, b, ra, rb, config)
    m2d = jnp.mean(_robust(bilinear_lookup(distance, pts), config.tau))
    d2m = jnp.mean(_robust(capsule_distance(samples.astype(a.dtype), a, b, ra, rb), config.tau))
    return m2d, d2m


def hypothesis_cost(parts: BodyParts, obs, cameras: Camera, config=DEFAULT_CONFIG):
    """Total chamfer cost of one hypothesis over all cameras (Sect. 6.2's matching cost), ()."""
    m2d, d2m = jax.vmap(camera_cost, in_axes=(None, 0, 0, 0, None))(
        parts, cameras, obs.distance, obs.samples, config
    )
    per_cam = config.weight_model * m2d + config.weight_data * d2m
    return jnp.sum(jnp.asarray(obs.valid, per_cam.dtype) * per_cam)


def _chunk(config: ChamferConfig, num: int) -> int:
    size = config.chunk_size
    if size is None:
        size = 256 if jax.default_backend() == "cpu" else 0
    return size if 0 < size < num else 0


def map_hypotheses(fn, xs, config: ChamferConfig = DEFAULT_CONFIG):
    """``vmap(fn)(xs)`` over the leading axis of the pytree ``xs``, in chunks (``chunk_size``)."""
    num = jax.tree_util.tree_leaves(xs)[0].shape[0]
    size = _chunk(config, num)
    if size == 0:
        return jax.vmap(fn)(xs)
    return jax.lax.map(fn, xs, batch_size=size)


@functools.partial(jax.jit, static_argnames=("config",))
def chamfer_cost(joints, obs, cameras: Camera, body: BodyModel, config=DEFAULT_CONFIG):
    """Chamfer costs of H hypotheses given as joint positions.

    Args:
      joints: (H, J, 3) mm world.
      obs: a :class:`gcmfa.tracking.observe.observations.FrameObservation` (C cameras).
      cameras: stacked cameras (C, ...).
      body: the :class:`~gcmfa.tracking.observe.body.BodyModel`.
      config: :class:`ChamferConfig` (static).

    Returns:
      (H,) costs in pixels (lower is better).
    """
    return map_hypotheses(
        lambda j: hypothesis_cost(body_parts(j, body), obs, cameras, config), joints, config
    )


def log_likelihood(joints, obs, cameras, body, temperature=1.0, config=DEFAULT_CONFIG):
    """``log p(z | X) = -cost / T`` for H hypotheses given as joints (H, J, 3) -> (H,)."""
    return -chamfer_cost(joints, obs, cameras, body, config) / temperature


def make_log_likelihood_fn(
    skeleton, cameras: Camera, body_params: BodyModel, temperature=1.0, config=DEFAULT_CONFIG
):
    """The function the trackers call: poses -> log-likelihoods, one jitted call per batch.

    Args:
      skeleton: the subject's ``gcmfa.tracking.mocap.skeleton.Skeleton``.
      cameras: stacked cameras (C, ...).
      body_params: the :class:`~gcmfa.tracking.observe.body.BodyModel` of the subject.
      temperature: T in ``-cost / T`` (the trackers may rescale further, e.g. APF's beta).
      config: :class:`ChamferConfig`.

    Returns:
      ``fn(pose (H, D), heading (H,), pelvis (H, 3), obs) -> (H,)`` log-likelihoods.
    """
    body = BodyModel(*[np.asarray(f) for f in body_params])

    @jax.jit
    def fn(pose, heading, pelvis, obs):
        def one(x):
            joints = forward_kinematics(x[0], x[1], x[2], skeleton)
            return hypothesis_cost(body_parts(joints, body), obs, cameras, config)

        return -map_hypotheses(one, (pose, heading, pelvis), config) / temperature

    return fn
