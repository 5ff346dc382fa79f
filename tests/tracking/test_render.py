"""Exact silhouettes and the background-subtraction noise model."""

import cv2
import jax.numpy as jnp
import numpy as np
import pytest
from observe_helpers import JOINT_NAMES, SEGMENTS, scaled_rig, standing_joints

from gcmfa.errors import InputError
from gcmfa.tracking.observe import body as bm
from gcmfa.tracking.observe import noise as sn
from gcmfa.tracking.observe import render
from gcmfa.tracking.observe.camera import project_all

FEET = [JOINT_NAMES.index(n) for n in ("r_ankle", "r_toe", "l_ankle", "l_toe")]


@pytest.fixture(scope="module")
def scene():
    names, cams, w, h = scaled_rig(0.5)
    poses = np.stack([standing_joints(400, -300, 30), standing_joints(-600, 500, 200)])
    body = bm.body_from_joints(poses[0], SEGMENTS, JOINT_NAMES)
    masks = render.render_silhouettes(poses, body, cams, w, h)
    return cams, w, h, poses, body, masks


def test_masks_shape_and_values(scene):
    cams, w, h, poses, body, masks = scene
    assert masks.shape == (2, 3, h, w) and masks.dtype == np.uint8
    assert set(np.unique(masks)) == {0, 255}
    frac = (masks > 0).mean(axis=(2, 3))
    assert np.all(frac > 0.005) and np.all(frac < 0.2)


def test_silhouette_contains_every_projected_marker(scene):
    """Joint centres (the ground-truth markers lie on them) project inside the clean masks."""
    cams, w, h, poses, body, masks = scene
    for t in range(len(poses)):
        uv = np.asarray(project_all(cams, jnp.asarray(poses[t])))
        for c in range(3):
            ij = np.round(uv[c]).astype(int)
            assert np.all(masks[t, c][ij[:, 1], ij[:, 0]] == 255)


def test_silhouette_is_the_union_of_the_capsules(scene):
    """Two-sided: every projected surface point is foreground, and every foreground pixel
    lies within 1.5 px of a projected point of the capsules (dense sample of the volume)."""
    cams, w, h, poses, body, masks = scene
    parts = bm.body_parts(jnp.asarray(poses[0]), body)
    a, b = np.asarray(parts.start), np.asarray(parts.end)
    surf = np.asarray(bm.sample_surface_points(parts, num_along=40, num_around=48))
    surf = surf.reshape(len(SEGMENTS), 40, 48, 3)
    centres = a[:, None] + np.linspace(0, 1, 40)[None, :, None] * (b - a)[:, None]
    vol = np.concatenate(
        [
            (centres[:, :, None] + f * (surf - centres[:, :, None])).reshape(-1, 3)
            for f in (0.0, 0.3, 0.6, 0.85, 0.98)
        ]
    )
    # the end spheres' caps
    rng = np.random.default_rng(0)
    dirs = rng.standard_normal((400, 3))
    dirs /= np.linalg.norm(dirs, axis=1, keepdims=True)
    caps = np.concatenate(
        [
            a[:, None] + 0.98 * body.radius_start[:, None, None] * dirs,
            b[:, None] + 0.98 * body.radius_end[:, None, None] * dirs,
        ]
    ).reshape(-1, 3)
    pts = np.concatenate([vol, caps])
    for c in range(3):
        uv = np.asarray(project_all(cams, jnp.asarray(pts))[c])
        ij = np.round(uv).astype(int)
        # a point within half a pixel of the outline may round to a background pixel centre
        to_fg = cv2.distanceTransform(
            (masks[0, c] == 0).astype(np.uint8), cv2.DIST_L2, cv2.DIST_MASK_PRECISE
        )
        assert to_fg[ij[:, 1], ij[:, 0]].max() <= 1.0
        assert (masks[0, c][ij[:, 1], ij[:, 0]] == 255).mean() > 0.995
        hit = np.zeros((h, w), np.uint8)
        hit[ij[:, 1], ij[:, 0]] = 1
        dist = cv2.distanceTransform(1 - hit, cv2.DIST_L2, cv2.DIST_MASK_PRECISE)
        assert dist[masks[0, c] > 0].max() <= 1.5


def test_subpixel_rendering(scene):
    """A sub-pixel shift of the body changes the mask (vertices carry fractional bits)."""
    cams, w, h, poses, body, masks = scene
    shifted = render.render_silhouettes(poses[0] + np.array([3.0, 0, 0]), body, cams, w, h)
    diff = np.count_nonzero(shifted != masks[0])
    assert 0 < diff < 0.2 * np.count_nonzero(masks[0])


def test_noise_none_is_identity_and_levels_are_ordered(scene):
    cams, w, h, poses, body, masks = scene
    params = sn.noise_params("none")
    out = sn.corrupt_silhouettes(masks[0], params, np.random.default_rng(0))
    assert all(np.array_equal(o, m) for o, m in zip(out, masks[0], strict=True))
    shadows = render.shadow_outlines(poses[0], FEET, cams)
    errs = {}
    for level in ("light", "realistic", "heavy"):
        rng = np.random.default_rng(1)
        e = []
        for _ in range(8):
            for o, m in zip(
                sn.corrupt_silhouettes(masks[0], sn.NOISE_LEVELS[level], rng, shadows),
                masks[0],
                strict=True,
            ):
                if o is not None:
                    e.append(np.count_nonzero(o != m) / np.count_nonzero(m))
        errs[level] = np.mean(e)
    assert 0 < errs["light"] < errs["realistic"] < errs["heavy"], errs


def test_noise_kinds(scene):
    cams, w, h, poses, body, masks = scene
    m = masks[0, 0]
    rng = np.random.default_rng(2)
    # dropped frame
    assert sn.corrupt_silhouette(m, sn.NoiseParams(drop_prob=1.0), rng) is None
    # holes only remove foreground, blobs only add it
    holes = sn.corrupt_silhouette(m, sn.NoiseParams(holes_mean=20), rng)
    assert np.all(holes <= m) and np.count_nonzero(holes) < np.count_nonzero(m)
    blobs = sn.corrupt_silhouette(m, sn.NoiseParams(blobs_mean=20, blob_near_body=0.0), rng)
    assert np.all(blobs >= m) and np.count_nonzero(blobs) > np.count_nonzero(m)
    # the shadow adds foreground below the feet (larger image v), nowhere above the knees
    shadow = render.shadow_outlines(poses[0], FEET, cams)
    s = sn.corrupt_silhouette(m, sn.NoiseParams(shadow_prob=1.0), rng, shadow[0])
    added = np.nonzero((s > 0) & (m == 0))
    assert added[0].size > 0
    knee_v = np.asarray(project_all(cams, jnp.asarray(poses[0]))[0])[JOINT_NAMES.index("r_knee"), 1]
    assert added[0].min() > knee_v
    # min_area removes specks
    speck = m.copy()
    speck[2, 2] = 255
    assert sn.corrupt_silhouette(speck, sn.NoiseParams(min_area=10), rng)[2, 2] == 0
    with pytest.raises(InputError, match="unknown level"):
        sn.noise_params("extreme")
