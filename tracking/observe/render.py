"""Exact silhouettes of the capsule body model, rendered with OpenCV.

A tapered capsule is the convex hull of its two end spheres, and a perspective projection maps
the convex hull of points in front of the camera onto the convex hull of their images. So the
silhouette of one part is the 2-D convex hull of the images of the two spheres' *occluding
contours*: the circles where the rays from the optical centre touch each sphere (centre
``c - r^2 v / |v|^2``, radius ``r sqrt(1 - r^2 / |v|^2)``, in the plane normal to
``v = c - o``). Those circles are sampled at ``num_contour`` points, projected with the full
Bouguet model (distortion included; with distortion the hull is exact to within the sampling and
the small curvature distortion adds), and filled with ``cv2.fillConvexPoly`` at ``SHIFT``
fractional bits (sub-pixel vertices). A pixel is foreground when its centre is inside the
union of the filled parts; for a silhouette the order of the parts (occlusion) does not matter.

The geometry (contour points and their projections) is one jitted, vmapped JAX call over
frames x cameras; only the polygon fill runs in a Python loop over (frame, camera, part).
"""

from __future__ import annotations

import dataclasses

import cv2
import jax
import jax.numpy as jnp
import numpy as np
from tqdm import tqdm

from gcmfa.atomic import check_output_dir
from gcmfa.tracking.mocap.kinematics import forward_kinematics, markers_from_joints
from gcmfa.tracking.mocap.skeleton import JOINT_NAMES, MARKER_NAMES
from gcmfa.tracking.observe.body import (
    BodyModel,
    BodyParts,
    body_from_skeleton,
    body_parts,
    vary_body,
)
from gcmfa.tracking.observe.camera import Camera, default_rig, project
from gcmfa.tracking.observe.noise import corrupt_silhouettes, noise_params
from gcmfa.tracking.observe.sequence import write_sequence

#: Fractional bits of the polygon vertices passed to ``cv2.fillConvexPoly`` (1/16 pixel).
SHIFT = 4


def _contour_circle(centre, radius, optical_centre, num: int):
    """Occluding contour of a sphere seen from ``optical_centre``: (num, 3) points (mm)."""
    v = centre - optical_centre
    d2 = jnp.maximum(jnp.sum(v * v), 1e-6)
    d = jnp.sqrt(d2)
    r2 = jnp.minimum(radius * radius, 0.99 * d2)
    c = centre - (r2 / d2) * v
    rho = jnp.sqrt(r2 * (1.0 - r2 / d2))
    w = v / d
    helper = jnp.where(jnp.abs(w[2]) < 0.9, jnp.array([0.0, 0.0, 1.0]), jnp.array([1.0, 0.0, 0.0]))
    e1 = jnp.cross(w, helper.astype(w.dtype))
    e1 = e1 / jnp.linalg.norm(e1)
    e2 = jnp.cross(w, e1)
    ang = jnp.linspace(0.0, 2.0 * jnp.pi, num, endpoint=False, dtype=w.dtype)
    return c + rho * (jnp.cos(ang)[:, None] * e1 + jnp.sin(ang)[:, None] * e2)


def part_outline_points(parts: BodyParts, camera: Camera, num_contour: int = 40) -> jax.Array:
    """Pixel points whose convex hull is each part's silhouette in one camera.

    Args:
      parts: posed capsules of one pose, start/end (P, 3).
      camera: a single camera.
      num_contour: points per sphere contour.

    Returns:
      (P, 2 * num_contour, 2) pixel coordinates.
    """
    o = -camera.R.T @ camera.T
    circ = jax.vmap(_contour_circle, in_axes=(0, 0, None, None))
    c0 = circ(parts.start, parts.radius_start, o, num_contour)
    c1 = circ(parts.end, parts.radius_end, o, num_contour)
    return project(camera, jnp.concatenate([c0, c1], axis=1))


def _outlines_batch(joints, body: BodyModel, cameras: Camera, num_contour: int):
    """(T, J, 3) joints -> (T, C, P, 2 * num_contour, 2) pixel outline points."""

    def one_frame(j):
        parts = body_parts(j, body)
        return jax.vmap(part_outline_points, in_axes=(None, 0, None))(parts, cameras, num_contour)

    return jax.vmap(one_frame)(joints)


_outlines_jit = jax.jit(_outlines_batch, static_argnames=("num_contour",))


def outline_points(joints, body: BodyModel, cameras: Camera, num_contour: int = 40) -> np.ndarray:
    """Outline points of every part in every camera, for one pose (J, 3) or many (T, J, 3).

    Returns:
      (T, C, P, 2 * num_contour, 2) (or without T for one pose) pixel coordinates, NumPy.
    """
    joints = jnp.asarray(joints)
    single = joints.ndim == 2
    out = np.asarray(
        _outlines_jit(
            joints[None] if single else joints,
            BodyModel(*[np.asarray(f) for f in body]),
            cameras,
            num_contour,
        )
    )
    return out[0] if single else out


def convex_hulls(outlines: np.ndarray) -> list[np.ndarray]:
    """The silhouette polygon of each part: (P, K, 2) outline points -> P hulls (N_p, 2) px."""
    return [cv2.convexHull(o.astype(np.float32)).reshape(-1, 2) for o in outlines]


def fill_outlines(outlines: np.ndarray, width: int, height: int) -> np.ndarray:
    """Fill the convex hull of each part's points: (P, K, 2) px -> (height, width) uint8 mask."""
    mask = np.zeros((height, width), np.uint8)
    scale = float(1 << SHIFT)
    lim = 1e6  # keep far-away (behind-camera) points inside int32 after the shift
    for pts in outlines:
        pts = np.clip(np.asarray(pts, np.float64), -lim, lim)
        if not np.all(np.isfinite(pts)):
            continue
        hull = cv2.convexHull(pts.astype(np.float32))
        poly = np.round(hull.reshape(-1, 2) * scale).astype(np.int32)
        cv2.fillConvexPoly(mask, poly, 255, lineType=cv2.LINE_8, shift=SHIFT)
    return mask


def render_silhouettes(
    joints, body: BodyModel, cameras: Camera, width: int, height: int, num_contour: int = 40
) -> np.ndarray:
    """Exact silhouettes of the body in every camera.

    Args:
      joints: (J, 3) one pose or (T, J, 3) several, mm world.
      body: the :class:`~gcmfa.tracking.observe.body.BodyModel`.
      cameras: stacked :class:`~gcmfa.tracking.observe.camera.Camera` (C, ...).
      width, height: image size in pixels.

    Returns:
      uint8 masks (C, height, width) (or (T, C, height, width)), 255 = foreground.
    """
    out = outline_points(joints, body, cameras, num_contour)
    single = out.ndim == 4
    if single:
        out = out[None]
    masks = np.zeros(out.shape[:2] + (height, width), np.uint8)
    for t in range(out.shape[0]):
        for c in range(out.shape[1]):
            masks[t, c] = fill_outlines(out[t, c], width, height)
    return masks[0] if single else masks


def shadow_outlines(
    joints, foot_joints, cameras: Camera, semi_axes=(380.0, 200.0), direction_deg=30.0, num=32
) -> np.ndarray:
    """Image polygons of a flat elliptic shadow on the floor (z = 0) under the feet.

    Args:
      joints: (J, 3) one pose, mm.
      foot_joints: indices of the joints whose floor position the shadow surrounds (ankles, toes).
      cameras: stacked cameras (C, ...).
      semi_axes: (along the light direction, across) in mm.
      direction_deg: direction of the shadow's long axis on the floor.
      num: polygon vertices.

    Returns:
      (C, num, 2) pixel polygons.
    """
    joints = np.asarray(joints, np.float64)
    feet = joints[np.asarray(foot_joints, np.int64)]
    centre = feet[:, :2].mean(axis=0)
    a = np.deg2rad(direction_deg)
    u = np.array([np.cos(a), np.sin(a)])
    w = np.array([-u[1], u[0]])
    ang = np.linspace(0, 2 * np.pi, num, endpoint=False)
    # shift the ellipse along the light direction so that it starts under the feet
    c = centre + 0.5 * semi_axes[0] * u
    xy = c + semi_axes[0] * np.cos(ang)[:, None] * u + semi_axes[1] * np.sin(ang)[:, None] * w
    pts = np.concatenate([xy, np.zeros((num, 1))], axis=1)
    return np.asarray(jax.vmap(project, in_axes=(0, None))(cameras, jnp.asarray(pts)))


def place_in_capture_area(joints, floor_clearance_mm: float = 30.0) -> np.ndarray:
    """Offset (3,) mm that centres a clip in the capture area and puts it on the floor.

    The mean of all joints over the clip moves to x = y = 0; the lowest joint over the clip
    moves to ``floor_clearance_mm`` above the floor (z = 0).

    Args:
      joints: (T, J, 3) mm.
    """
    joints = np.asarray(joints, np.float64)
    centre = joints.reshape(-1, 3).mean(axis=0)
    return np.array([-centre[0], -centre[1], floor_clearance_mm - joints[..., 2].min()])


#: forward kinematics over frames: one compiled batch FK per process (not one per call)
_FK_BATCH = jax.jit(jax.vmap(forward_kinematics, in_axes=(0, 0, 0, None)))


def render_sequence(
    out,
    pose,
    heading,
    pelvis,
    skeleton,
    *,
    camera_names=None,
    cameras: Camera | None = None,
    width: int = 640,
    height: int = 480,
    fps: float = 60.0,
    noise="none",
    seed: int = 0,
    body_variation: float = 0.0,
    source: str = "",
    recentre: bool = True,
    first_frame: int = 0,
    progress: bool = False,
    force: bool = False,
) -> dict:
    """Render a clip into the sequence layout of :mod:`gcmfa.tracking.observe.sequence`.

    Poses the capsule body of ``skeleton`` with the shared forward kinematics, renders the exact
    silhouettes in every camera, corrupts them with the noise level (seeded per frame:
    ``default_rng((seed, first_frame + t))``), and writes masks, calibration, ground truth
    (markers = the 15 HumanEva markers of our forward kinematics, plus the joints) and
    ``meta.json`` atomically.

    Args:
      out: the sequence folder.
      pose: (T, D) pose vectors; heading: (T,); pelvis: (T, 3) mm.
      skeleton: the subject's ``Skeleton``.
      camera_names, cameras: names and stacked cameras (default: :func:`default_rig`).
      width, height, fps: image size and frame rate.
      noise: a level name or :class:`~gcmfa.tracking.observe.noise.NoiseParams`.
      seed: noise seed.
      body_variation: sd of the log scale of each part's radii in the *rendered* body
        (:func:`~gcmfa.tracking.observe.body.vary_body`; drawn from ``default_rng((seed, 2**31 - 1))``);
        0: the silhouettes are those of the trackers' own capsules. The rendered radii are in
        ``meta.json``.
      source: recorded in ``meta.json``.
      recentre: move the clip to the centre of the capture area and onto the floor
        (:func:`place_in_capture_area`); the offset is applied to the ground truth too and
        recorded in ``meta.json`` as ``world_offset_mm``.
      first_frame: index of the first rendered frame in the source clip (for ``meta.json`` and
        the noise seeds).
      progress: show a progress bar on stderr.
      force: replace an earlier ``gcmfa render`` output at ``out`` (any other folder is refused).

    Returns:
      The ``meta.json`` content.
    """
    check_output_dir(out, command="render", force=force)  # before the rendering work
    params = noise_params(noise)
    if cameras is None:
        camera_names, cameras = default_rig(width, height)
    if camera_names is None:
        camera_names = [f"C{c + 1}" for c in range(np.shape(cameras.fc)[0])]
    pose = np.asarray(pose, np.float64)
    heading = np.asarray(heading, np.float64)
    pelvis = np.array(pelvis, np.float64)
    skeleton = type(skeleton)(*[jnp.asarray(f) for f in skeleton])
    joints = np.asarray(
        _FK_BATCH(jnp.asarray(pose), jnp.asarray(heading), jnp.asarray(pelvis), skeleton),
        np.float64,
    )
    offset = place_in_capture_area(joints) if recentre else np.zeros(3)
    joints = joints + offset
    pelvis = pelvis + offset
    body = vary_body(
        body_from_skeleton(skeleton), body_variation, np.random.default_rng((seed, 2**31 - 1))
    )
    feet = [JOINT_NAMES.index(n) for n in ("l_ankle", "r_ankle", "l_toe", "r_toe")]
    outlines = outline_points(joints, body, cameras)  # (T, C, P, K, 2)
    u, v = outlines[..., 0], outlines[..., 1]
    out_of_view = (u < 0) | (u > width - 1) | (v < 0) | (v > height - 1)
    partly_out = int(np.count_nonzero(out_of_view.any(axis=(1, 2, 3))))

    def frames():
        for t in tqdm(range(len(joints)), desc="render", disable=not progress):
            masks = np.stack([fill_outlines(o, width, height) for o in outlines[t]])
            if params.is_clean():
                yield list(masks)
                continue
            rng = np.random.default_rng((seed, first_frame + t))
            shadows = shadow_outlines(joints[t], feet, cameras)
            yield corrupt_silhouettes(masks, params, rng, shadows)

    markers = np.asarray(markers_from_joints(jnp.asarray(joints)))
    groundtruth = {
        "markers": markers,
        "marker_names": np.array(MARKER_NAMES),
        "pose": pose,
        "heading": heading,
        "pelvis": pelvis,
        "joints": joints,
        "joint_names": np.array(JOINT_NAMES),
        **{f"skeleton_{k}": np.asarray(v, np.float64) for k, v in skeleton._asdict().items()},
    }
    noise_name = noise if isinstance(noise, str) else "custom"
    return write_sequence(
        out,
        camera_names=camera_names,
        cameras=cameras,
        width=width,
        height=height,
        fps=fps,
        silhouettes=frames(),
        groundtruth=groundtruth,
        noise=noise_name,
        source=source,
        extra_meta={
            "first_frame": int(first_frame),
            "seed": int(seed),
            "world_offset_mm": [float(v) for v in offset],
            "frames_partly_out_of_view": partly_out,
            "noise_params": dataclasses.asdict(params),
            "body_variation": float(body_variation),
            "body_radii_mm": {
                "start": [float(r) for r in body.radius_start],
                "end": [float(r) for r in body.radius_end],
            },
        },
        force=force,
    )
