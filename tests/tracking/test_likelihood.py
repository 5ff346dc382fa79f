"""The render-free bidirectional chamfer likelihood and the per-frame preprocessing."""

import cv2
import jax
import jax.numpy as jnp
import numpy as np
import pytest
from observe_helpers import JOINT_NAMES, SEGMENTS, perturb, scaled_rig, standing_joints
from scipy.stats import spearmanr

from gcmfa.errors import InputError
from gcmfa.tracking.observe import body as bm
from gcmfa.tracking.observe import likelihood as lk
from gcmfa.tracking.observe import noise as sn
from gcmfa.tracking.observe import observations as ob
from gcmfa.tracking.observe import render

FEET = [JOINT_NAMES.index(n) for n in ("r_ankle", "r_toe", "l_ankle", "l_toe")]


@pytest.fixture(scope="module")
def clean():
    names, cams, w, h = scaled_rig(0.5)
    truth = standing_joints(300, -200, 40)
    body = bm.body_from_joints(truth, SEGMENTS, JOINT_NAMES)
    masks = render.render_silhouettes(truth, body, cams, w, h)
    obs = ob.preprocess_masks(masks, num_samples=192, rng=0)
    return cams, w, h, truth, body, masks, obs


def _hypotheses(truth, scales, per_scale, seed):
    rng = np.random.default_rng(seed)
    return np.stack([perturb(truth, s, rng) for s in scales for _ in range(per_scale)])


def test_distance_transform_measures_distance_to_the_silhouette(clean):
    cams, w, h, truth, body, masks, obs = clean
    fg = masks[0] > 0
    assert np.all(obs.distance[0][fg] == 0)
    assert np.all(obs.distance[0][~fg] >= 1)
    # exact Euclidean: a background pixel's value is its distance to the nearest fg pixel
    vs, us = np.nonzero(fg)
    q = np.array([5, 7])  # (v, u) far in the corner, background
    assert not fg[q[0], q[1]]
    d = np.sqrt((vs - q[0]) ** 2 + (us - q[1]) ** 2).min()
    assert abs(obs.distance[0][q[0], q[1]] - d) < 1e-3
    # samples are foreground pixels
    s = obs.samples.astype(int)
    for c in range(3):
        assert np.all(masks[c][s[c, :, 1], s[c, :, 0]] == 255)


def test_truth_beats_every_perturbation_and_cost_grows_with_size(clean):
    cams, w, h, truth, body, masks, obs = clean
    scales = (0.03, 0.06, 0.12, 0.25, 0.5)
    hyps = _hypotheses(truth, scales, 60, seed=1)
    cost = np.asarray(
        lk.chamfer_cost(jnp.asarray(np.concatenate([truth[None], hyps])), obs, cams, body)
    )
    assert np.all(cost[1:] > cost[0]), (cost[0], cost[1:].min())
    # 301 hypotheses run in chunks on CPU (lax.map over vmapped chunks of 256, plus a
    # remainder); one plain vmap over 241 of them (the shape of the next test) agrees
    if lk._chunk(lk.DEFAULT_CONFIG, 301):
        plain = lk.chamfer_cost(
            jnp.asarray(np.concatenate([truth[None], hyps[:240]])), obs, cams, body
        )
        np.testing.assert_allclose(np.asarray(plain), cost[:241], rtol=1e-6, atol=1e-6)
    means = cost[1:].reshape(len(scales), -1).mean(axis=1)
    assert np.all(np.diff(means) > 0), means
    # the truth's cost is small: the render-free model matches its own render to ~1 px
    assert cost[0] < 2.0


def test_realistic_noise_truth_ranks_in_the_best_few_percent(clean):
    cams, w, h, truth, body, masks, _ = clean
    shadows = render.shadow_outlines(truth, FEET, cams)
    hyps = _hypotheses(truth, (0.05, 0.1, 0.2, 0.3), 60, seed=2)
    all_h = jnp.asarray(np.concatenate([truth[None], hyps]))
    ranks = []
    for seed in range(4):
        rng = np.random.default_rng(100 + seed)
        noisy = sn.corrupt_silhouettes(masks, sn.NOISE_LEVELS["realistic"], rng, shadows)
        obs = ob.preprocess_masks(noisy, num_samples=192, rng=seed, width=w, height=h)
        cost = np.asarray(lk.chamfer_cost(all_h, obs, cams, body))
        ranks.append(np.mean(cost[1:] < cost[0]))
    assert max(ranks) <= 0.03, ranks


def _raster_chamfer(model_mask, obs_mask):
    """Brute-force symmetric chamfer between two masks (mean pixel distances both ways)."""
    d_obs = cv2.distanceTransform(
        (obs_mask == 0).astype(np.uint8), cv2.DIST_L2, cv2.DIST_MASK_PRECISE
    )
    d_mod = cv2.distanceTransform(
        (model_mask == 0).astype(np.uint8), cv2.DIST_L2, cv2.DIST_MASK_PRECISE
    )
    return d_obs[model_mask > 0].mean() + d_mod[obs_mask > 0].mean()


def test_agrees_in_ranking_with_a_raster_chamfer():
    """Render-free cost vs rendering every hypothesis and a full-image chamfer (160 x 120)."""
    names, cams, w, h = scaled_rig(0.25)
    truth = standing_joints(0, 0, 0)
    body = bm.body_from_joints(truth, SEGMENTS, JOINT_NAMES)
    masks = render.render_silhouettes(truth, body, cams, w, h)
    obs = ob.preprocess_masks(masks, num_samples=256, rng=0, contour_fraction=0.0)
    hyps = _hypotheses(truth, (0.05, 0.1, 0.2, 0.4), 12, seed=3)
    ours = np.asarray(lk.chamfer_cost(jnp.asarray(hyps), obs, cams, body))
    rendered = render.render_silhouettes(hyps, body, cams, w, h)
    brute = np.array([sum(_raster_chamfer(r[c], masks[c]) for c in range(3)) for r in rendered])
    rho = spearmanr(ours, brute).statistic
    assert rho > 0.85, rho


def test_gradients_are_finite_and_informative(clean):
    cams, w, h, truth, body, masks, obs = clean
    rng = np.random.default_rng(4)
    start = jnp.asarray(perturb(truth, 0.1, rng)[None])
    grad = jax.jit(jax.grad(lambda j: lk.chamfer_cost(j, obs, cams, body).sum()))
    g = grad(start)
    assert np.all(np.isfinite(np.asarray(g))) and np.abs(np.asarray(g)).max() > 0
    # a small step against the gradient lowers the cost
    c0 = float(lk.chamfer_cost(start, obs, cams, body)[0])
    c1 = float(lk.chamfer_cost(start - 2.0 * g / jnp.abs(g).max(), obs, cams, body)[0])
    assert c1 < c0
    # finite at the truth too (zero distances, degenerate capsule directions)
    g0 = grad(jnp.asarray(truth[None]))
    assert np.all(np.isfinite(np.asarray(g0)))


def test_invalid_camera_is_ignored(clean):
    cams, w, h, truth, body, masks, obs = clean
    hyps = jnp.asarray(_hypotheses(truth, (0.2,), 5, seed=5))
    masked = obs._replace(valid=np.array([1, 1, 0], np.float32))
    two = ob.preprocess_masks([masks[0], masks[1], np.zeros_like(masks[2])], rng=0)
    assert list(two.valid) == [1, 1, 0]
    a = np.asarray(lk.chamfer_cost(hyps, masked, cams, body))
    b = np.asarray(lk.chamfer_cost(hyps, two, cams, body))
    np.testing.assert_allclose(a, b, rtol=1e-5)
    assert np.all(a < np.asarray(lk.chamfer_cost(hyps, obs, cams, body)))


def test_log_likelihood_fn_over_poses():
    """make_log_likelihood_fn: poses -> FK -> cost, one call; the true pose scores best."""
    from gcmfa.tracking.mocap import skeleton as sk
    from gcmfa.tracking.mocap.kinematics import forward_kinematics

    names, cams, w, h = scaled_rig(0.5)
    skel = sk.default_skeleton()
    rng = np.random.default_rng(6)
    H = 64
    pose = 0.1 * rng.standard_normal(sk.POSE_DIM)
    poses = pose + 0.15 * rng.standard_normal((H, sk.POSE_DIM))
    poses[0], poses[1] = pose, 0.0  # the truth, and the rest pose (to size the body)
    heading = jnp.full(H, 0.4)
    pelvis = jnp.tile(jnp.array([200.0, -100.0, 950.0]), (H, 1))
    joints = jax.jit(jax.vmap(forward_kinematics, in_axes=(0, 0, 0, None)))(
        jnp.asarray(poses), heading, pelvis, skel
    )  # one FK compilation for the whole test
    body = bm.body_from_joints(np.asarray(joints[1]), sk.SEGMENTS, sk.JOINT_NAMES)
    masks = render.render_silhouettes(joints[0], body, cams, w, h)
    obs = ob.preprocess_masks(masks, rng=0)
    # chunks of 16 exercise the lax.map path that the trackers hit (500+ hypotheses)
    config = lk.ChamferConfig(chunk_size=16)
    fn = lk.make_log_likelihood_fn(skel, cams, body, temperature=2.0, config=config)
    ll = np.asarray(fn(jnp.asarray(poses), heading, pelvis, obs))
    assert ll.shape == (H,) and np.argmax(ll) == 0
    direct = -np.asarray(lk.chamfer_cost(joints, obs, cams, body)) / 2.0
    np.testing.assert_allclose(ll, direct, rtol=1e-5, atol=1e-6)


# --------------------------------------------------------------------------- bad input


def test_preprocess_skips_or_raises_on_bad_masks(clean):
    cams, w, h, truth, body, masks, obs = clean
    empty = np.zeros_like(masks[0])
    full = np.full_like(masks[0], 255)
    out = ob.preprocess_masks([masks[0], empty, full], rng=0)
    assert list(out.valid) == [1, 0, 0]
    assert ob.preprocess_masks([empty, None, full], rng=0) is None
    assert ob.preprocess_masks([None, None, None], rng=0) is None
    with pytest.raises(InputError, match="empty"):
        ob.preprocess_masks([masks[0], empty, masks[2]], on_bad="raise")
    with pytest.raises(InputError, match="all-foreground"):
        ob.preprocess_masks([full], on_bad="raise")
    with pytest.raises(InputError, match="expected 320x240"):
        ob.preprocess_masks([masks[0], masks[1][:100]], width=w, height=h)


def test_read_mask_errors(tmp_path, clean):
    cams, w, h, truth, body, masks, obs = clean
    assert ob.read_mask(tmp_path / "missing.png", w, h) is None
    bad = tmp_path / "bad.png"
    bad.write_bytes(b"not a png at all")
    with pytest.raises(InputError, match="not a readable image"):
        ob.read_mask(bad, w, h)
    small = tmp_path / "small.png"
    cv2.imwrite(str(small), masks[0][:50, :60])
    with pytest.raises(InputError, match="expected 320x240"):
        ob.read_mask(small, w, h)
    ok = tmp_path / "ok.png"
    cv2.imwrite(str(ok), masks[0])
    np.testing.assert_array_equal(ob.read_mask(ok, w, h), masks[0])


@pytest.mark.slow
def test_full_size_real_clip_truth_ranks_best(tmp_path):
    """Full size (640 x 480), a real clip rendered by `gcmfa render` with realistic noise: the
    ground-truth pose ranks in the best 3% of 500 pose-space perturbations on every frame."""

    from gcmfa.cli import main
    from gcmfa.tracking.mocap.datasets import data_root
    from gcmfa.tracking.observe import sequence as sq
    from gcmfa.tracking.track import sequence_skeleton

    clip = "cmu_bvh_daz_subset/07/07_11.bvh"
    root = data_root()
    out = tmp_path / "seq"
    args = ["render", str(root / clip), "--out", str(out), "--frames", "0:60", "--seed", "1"]
    assert main(args + ["--noise", "realistic"]) == 0
    seq = sq.open_sequence(out)
    gt = sq.read_groundtruth(seq)
    skel = sequence_skeleton(gt)
    body = bm.body_from_skeleton(skel)
    fn = lk.make_log_likelihood_fn(skel, seq.cameras, body)
    rng = np.random.default_rng(0)
    H = 501
    for t in range(0, 60, 12):
        obs = ob.load_frame(seq, t)
        if obs is None:
            continue
        poses = gt["pose"][t] + rng.choice([0.05, 0.1, 0.2], (H, 1)) * rng.standard_normal(
            (H, gt["pose"].shape[1])
        )
        poses[0] = gt["pose"][t]
        pelvis = gt["pelvis"][t] + 20.0 * rng.standard_normal((H, 3))
        pelvis[0] = gt["pelvis"][t]
        ll = np.asarray(
            fn(jnp.asarray(poses), jnp.full(H, gt["heading"][t]), jnp.asarray(pelvis), obs)
        )
        assert np.mean(ll[1:] > ll[0]) <= 0.03, (t, np.mean(ll[1:] > ll[0]))
