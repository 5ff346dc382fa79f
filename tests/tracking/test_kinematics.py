"""Exp-map helpers and the JAX forward kinematics of the shared skeleton."""

import jax

jax.config.update("jax_enable_x64", True)

import jax.numpy as jnp  # noqa: E402
import numpy as np  # noqa: E402
import pytest  # noqa: E402
from scipy.spatial.transform import Rotation  # noqa: E402

from gcmfa.tracking.mocap import kinematics as K  # noqa: E402
from gcmfa.tracking.mocap import poses  # noqa: E402
from gcmfa.tracking.mocap import skeleton as S  # noqa: E402


def _random_rotvecs(rng, n, max_angle=np.pi - 1e-3):
    axis = rng.normal(size=(n, 3))
    axis /= np.linalg.norm(axis, axis=1, keepdims=True)
    return axis * rng.uniform(0, max_angle, size=(n, 1))


def test_exp_map_matches_scipy_and_round_trips():
    rng = np.random.default_rng(0)
    r = _random_rotvecs(rng, 500)
    R = np.asarray(K.exp_map_to_matrix(jnp.asarray(r)))
    np.testing.assert_allclose(R, Rotation.from_rotvec(r).as_matrix(), atol=1e-12)
    np.testing.assert_allclose(K.matrix_to_exp_map(R), r, atol=1e-9)
    np.testing.assert_allclose(K.exp_map_to_matrix_np(r), R, atol=1e-12)
    # tiny and zero vectors: finite values and gradients
    small = jnp.asarray([[0.0, 0.0, 0.0], [1e-9, -2e-9, 0.5e-9]])
    np.testing.assert_allclose(K.exp_map_to_matrix(small)[0], np.eye(3))
    g = jax.grad(lambda v: K.exp_map_to_matrix(v)[0, 1])(jnp.zeros(3))
    assert np.all(np.isfinite(g)) and abs(float(g[2]) + 1.0) < 1e-12  # R[0, 1] = -r_z


def test_log_map_near_pi():
    r = np.array([[np.pi - 1e-7, 0, 0], [0, 0, np.pi]])
    out = K.matrix_to_exp_map(Rotation.from_rotvec(r).as_matrix())
    assert np.all(np.linalg.norm(out, axis=1) <= np.pi + 1e-9)
    np.testing.assert_allclose(
        Rotation.from_rotvec(out).as_matrix(), Rotation.from_rotvec(r).as_matrix(), atol=1e-9
    )


def test_exp_map_continuity_removes_jumps():
    # a rotation turning steadily about one axis from 0 to 1.9 pi: the log map jumps at pi
    t = np.linspace(0.0, 1.9 * np.pi, 400)
    axis = np.array([0.3, -0.5, 0.8]) / np.linalg.norm([0.3, -0.5, 0.8])
    truth = t[:, None] * axis
    logged = K.matrix_to_exp_map(Rotation.from_rotvec(truth).as_matrix())
    assert np.max(np.linalg.norm(np.diff(logged, axis=0), axis=1)) > 6.0  # the raw jump
    fixed = K.exp_map_continuity(logged)
    steps = np.linalg.norm(np.diff(fixed, axis=0), axis=1)
    assert steps.max() < 0.05
    np.testing.assert_allclose(
        Rotation.from_rotvec(fixed).as_matrix(), Rotation.from_rotvec(truth).as_matrix(), atol=1e-9
    )
    # a jump of the rotation itself (a data glitch) restarts at |r| <= pi, it is not carried
    glitch = truth[:120].copy()
    glitch[60:] = glitch[60:] * 0.0 + [0.0, 3.0, 0.0]
    out = K.exp_map_continuity(K.matrix_to_exp_map(Rotation.from_rotvec(glitch).as_matrix()))
    np.testing.assert_allclose(out[60:], glitch[60:], atol=1e-9)
    # a sequence well inside |r| < pi is left as it is
    rng = np.random.default_rng(1)
    calm = np.cumsum(rng.normal(scale=0.01, size=(200, 3)), axis=0) + [0.5, 0.2, -0.3]
    np.testing.assert_allclose(K.exp_map_continuity(calm), calm, atol=1e-12)


def test_swing_twist_split_is_exact():
    rng = np.random.default_rng(2)
    R = Rotation.from_rotvec(_random_rotvecs(rng, 300, 2.5)).as_matrix()
    heading, swing = K.swing_twist_z(R)
    rebuilt = K.rotation_z_np(heading) @ K.exp_map_to_matrix_np(
        np.concatenate([swing, np.zeros((300, 1))], axis=1)
    )
    np.testing.assert_allclose(rebuilt, R, atol=1e-9)


@pytest.fixture(scope="module")
def random_poses():
    rng = np.random.default_rng(3)
    pose = rng.normal(scale=0.4, size=(16, S.POSE_DIM))
    heading = rng.uniform(-np.pi, np.pi, size=16)
    pelvis = rng.normal(scale=500.0, size=(16, 3)) + [0, 0, 950.0]
    return pose, heading, pelvis


def test_forward_kinematics_shapes_jit_vmap_and_rigidity(random_poses):
    pose, heading, pelvis = random_poses
    sk = S.default_skeleton(dtype=jnp.float64)
    fk = jax.jit(jax.vmap(K.forward_kinematics, in_axes=(0, 0, 0, None)))
    joints = np.asarray(fk(pose, heading, pelvis, sk))
    assert joints.shape == (16, S.NUM_JOINTS, 3)
    np.testing.assert_allclose(joints[:, S.JOINT_NAMES.index("pelvis")], pelvis, atol=1e-9)
    rest = np.asarray(K.rest_joints(sk))
    for name, (a, b) in zip(S.SEGMENT_NAMES, S.SEGMENTS, strict=True):
        d = np.linalg.norm(joints[:, a] - joints[:, b], axis=-1)
        if name in ("torso", "head"):  # carried by 3-link chains: they bend, never stretch
            assert np.all(d <= np.linalg.norm(rest[a] - rest[b]) + 1e-6)
            assert np.ptp(d) > 1.0
        else:  # the limbs, feet and pelvis are rigid
            np.testing.assert_allclose(d, np.linalg.norm(rest[a] - rest[b]), atol=1e-9)
    markers = np.asarray(K.markers_from_joints(jnp.asarray(joints)))
    assert markers.shape == (16, 15, 3)
    np.testing.assert_allclose(markers[:, S.MARKER_NAMES.index("head")], joints[:, 14])
    # float32 works too (library code does not rely on the x64 flag)
    j32 = K.forward_kinematics(
        jnp.asarray(pose[0], jnp.float32), heading[0], pelvis[0], S.default_skeleton()
    )
    assert j32.dtype == jnp.float32
    np.testing.assert_allclose(np.asarray(j32), joints[0], atol=0.05)


def test_heading_is_a_yaw_about_the_pelvis(random_poses):
    pose, heading, pelvis = random_poses
    sk = S.default_skeleton(dtype=jnp.float64)
    j0 = np.asarray(K.forward_kinematics(pose[0], 0.0, pelvis[0], sk))
    j1 = np.asarray(K.forward_kinematics(pose[0], heading[0], pelvis[0], sk))
    Rz = K.rotation_z_np(heading[0])
    np.testing.assert_allclose(j1 - pelvis[0], (j0 - pelvis[0]) @ Rz.T, atol=1e-9)


def test_heading_in_pose_option_gives_the_same_joints(random_poses):
    pose, heading, pelvis = random_poses
    sk = S.default_skeleton(dtype=jnp.float64)
    ph = poses.heading_into_pose(pose, heading)
    assert ph.shape == (16, S.POSE_DIM_HEADING)
    fk = jax.vmap(K.forward_kinematics, in_axes=(0, 0, 0, None, None))
    a = np.asarray(fk(pose, heading, pelvis, sk, False))
    b = np.asarray(
        jax.vmap(lambda p, c: K.forward_kinematics(p, 0.0, c, sk, heading_in_pose=True))(ph, pelvis)
    )
    np.testing.assert_allclose(a, b, atol=1e-8)
    back, h = poses.heading_out_of_pose(ph)
    np.testing.assert_allclose(back, pose, atol=1e-9)
    np.testing.assert_allclose(np.cos(h - heading), 1.0, atol=1e-12)


def test_layout_is_consistent():
    names = [n for n, _ in S.POSE_LAYOUT]
    assert names[0] == "root_tilt" and S.POSE_DIM == 36 and S.POSE_DIM_HEADING == 37
    assert S.POSE_LAYOUT[-1][1].stop == S.POSE_DIM
    js = S.pose_layout_json(True)
    assert js[0] == {"name": "root", "start": 0, "stop": 3, "kind": "root_expmap"}
    assert sum(e["kind"] == "hinge" for e in js) == 4
    assert S.MARKER_NAMES[:2] == ("thorax", "pelvis") and S.MARKER_NAMES[-1] == "head"
    assert len(S.SEGMENTS) == 13 and S.JOINT_NAMES[:15] == S.MARKER_NAMES


def test_axis_angle_and_bone_lengths():
    rng = np.random.default_rng(3)
    r = _random_rotvecs(rng, 50)
    angle = np.linalg.norm(r, axis=1)
    R = K.axis_angle_to_matrix_np(r / angle[:, None], angle)
    np.testing.assert_allclose(R, Rotation.from_rotvec(r).as_matrix(), atol=1e-12)
    sk = S.default_skeleton(jnp.float64)
    lengths = K.bone_lengths(sk)
    assert tuple(lengths) == S.SEGMENT_NAMES
    # the shin runs knee -> ankle: the ankle's point offset in the shin's frame
    ankle = np.asarray(sk.point_offsets)[S.JOINT_NAMES.index("l_ankle")]
    assert lengths["l_shin"] == pytest.approx(np.linalg.norm(ankle))
    assert 1.0e2 < min(lengths.values()) and max(lengths.values()) < 6.0e2
