"""Capsule body model: sizes from bone lengths, posing from joints, jit/vmap over many poses."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from observe_helpers import JOINT_NAMES, SEGMENTS, standing_joints

from gcmfa.errors import InputError
from gcmfa.tracking.observe import body as bm


@pytest.fixture(scope="module")
def body():
    return bm.body_from_joints(standing_joints(), SEGMENTS, JOINT_NAMES)


def test_radii_follow_bone_lengths(body):
    j = standing_joints()
    big = bm.body_from_joints(1.2 * j, SEGMENTS, JOINT_NAMES)
    np.testing.assert_allclose(big.radius_start, 1.2 * body.radius_start)
    np.testing.assert_allclose(big.radius_end, 1.2 * body.radius_end)
    names = dict(zip(JOINT_NAMES, range(len(JOINT_NAMES)), strict=True))
    p = {(a, b): i for i, (a, b) in enumerate(SEGMENTS)}
    thigh = p[(names["r_hip"], names["r_knee"])]
    shin = p[(names["r_knee"], names["r_ankle"])]
    forearm = p[(names["r_elbow"], names["r_wrist"])]
    torso = p[(names["pelvis"], names["neck"])]
    # plausible adult sizes (mm) and ordering torso > thigh > shin > forearm, tapering
    assert 110 < body.radius_start[torso] < 160
    assert 60 < body.radius_start[thigh] < 100
    assert body.radius_start[thigh] > body.radius_start[shin] > body.radius_start[forearm]
    assert body.radius_end[thigh] < body.radius_start[thigh]
    head = p[(names["neck"], names["head"])]
    assert body.trim_end[head] > 0  # the head sphere stops at the head top


def test_body_parts_shapes_and_vmap(body):
    j = jnp.asarray(standing_joints())
    parts = bm.body_parts(j, body)
    assert parts.start.shape == (len(SEGMENTS), 3)
    batch = jnp.stack([j, j + 10.0, j - 5.0])
    f = jax.jit(jax.vmap(lambda x: bm.body_parts(x, body).end))
    out = f(batch)
    assert out.shape == (3, len(SEGMENTS), 3)
    np.testing.assert_allclose(np.asarray(out[1] - out[0]), 10.0, atol=1e-4)
    # the head's axis ends one radius below the head top, so its sphere touches the top
    names = list(JOINT_NAMES)
    head = [i for i, (a, b) in enumerate(SEGMENTS) if b == names.index("head")][0]
    top = np.asarray(j[names.index("head")])
    end = np.asarray(parts.end[head])
    assert abs(np.linalg.norm(top - end) - body.radius_end[head]) < 1e-3


def test_surface_points_are_on_the_capsules(body):
    parts = bm.body_parts(jnp.asarray(standing_joints()), body)
    pts = np.asarray(bm.sample_surface_points(parts, num_along=3, num_around=6))
    assert pts.shape == (len(SEGMENTS) * 18, 3)
    a, b = np.asarray(parts.start), np.asarray(parts.end)
    k = np.repeat(np.arange(len(SEGMENTS)), 18)
    t = np.einsum("ij,ij->i", pts - a[k], b[k] - a[k]) / np.sum((b[k] - a[k]) ** 2, axis=1)
    r = body.radius_start[k] + np.clip(t, 0, 1) * (body.radius_end[k] - body.radius_start[k])
    d = np.linalg.norm(pts - (a[k] + np.clip(t, 0, 1)[:, None] * (b[k] - a[k])), axis=1)
    np.testing.assert_allclose(d, r, rtol=1e-5)


def test_bad_body_input():
    j = standing_joints()
    with pytest.raises(InputError):
        bm.body_from_joints(j[:, :2], SEGMENTS)
    with pytest.raises(InputError):
        bm.body_from_joints(j, [(0, 99)])
    with pytest.raises(InputError):
        bm.body_from_joints(np.zeros((3, 3)), [(0, 1)])
