"""The floor of a latent-space tracker: the round trip and the best latent point, in mm."""

import json
import subprocess
import sys
from pathlib import Path

import jax.numpy as jnp
import numpy as np
import pytest

from gcmfa.errors import InputError
from gcmfa.experiments.latent_floor import (
    best_latent_points,
    floor_of_table6,
    round_trip_errors,
    round_trip_mm,
)
from gcmfa.inference.io import FittedModel, save_model
from gcmfa.inference.mappings import latent_to_data
from gcmfa.models.types import GCMFAParams
from gcmfa.tracking.mocap.poses import POSE_DIM
from gcmfa.tracking.mocap.skeleton import default_skeleton

ROOT = Path(__file__).resolve().parents[2]


def _still(n):
    return np.zeros(n), np.tile([0.0, 0.0, 900.0], (n, 1))


def test_round_trip_is_zero_on_the_model_and_grows_off_it():
    # One factor analyser with negligible noise: poses in its span embed to their own g and come
    # back unchanged (0 mm); poses moved off the span come back to the span, by a visible amount.
    rng = np.random.default_rng(0)
    d = 3
    lam = rng.normal(size=(1, POSE_DIM, d)) * 0.1
    mu = rng.normal(size=(1, POSE_DIM)) * 0.1
    params = GCMFAParams(
        np.ones(1), mu, lam, np.zeros((1, d)), np.ones((1, d)), np.full(POSE_DIM, 1e-8)
    )
    g = rng.normal(size=(20, d))
    pose = mu[0] + g @ lam[0].T
    skel = default_skeleton()
    assert round_trip_mm(params, pose, *_still(20), skel) < 1.0
    off = pose + rng.normal(size=pose.shape) * 0.1
    assert round_trip_mm(params, off, *_still(20), skel) > 20.0


def test_best_latent_point_finds_the_generating_point_where_the_round_trip_misses_it():
    # Two overlapping clusters: f_g->x (Eq. 7) blends them, so the embedding f_x->g of a decoded
    # pose is not its g and the round trip is tens of mm off; the decoded poses lie on the model
    # exactly, so the best latent point must find a g with ~0 mm (the generating one).
    rng = np.random.default_rng(0)
    s, d, n = 2, 2, 12
    params = GCMFAParams(
        np.full(s, 0.5),
        rng.normal(size=(s, POSE_DIM)) * 0.1,
        rng.normal(size=(s, POSE_DIM, d)) * 0.15,
        np.array([[0.0, 0.0], [0.7, 0.0]]),
        np.ones((s, d)),
        np.full(POSE_DIM, 1e-4),
    )
    g = rng.normal(size=(n, d))
    pose = np.asarray(latent_to_data(GCMFAParams(*map(jnp.asarray, params)), jnp.asarray(g)))
    skel = default_skeleton()
    trip = round_trip_errors(params, pose, *_still(n), skel)
    g_best, best = best_latent_points(params, pose, *_still(n), skel)
    assert trip.shape == best.shape == (n,)
    assert np.mean(trip) > 20.0  # the embedding misses ...
    assert np.all(best < 1.0)  # ... the search does not
    assert np.all(best <= trip + 1e-4)  # it starts at the embedding and keeps its best iterate
    np.testing.assert_allclose(g_best, g, atol=0.02)


def test_best_latent_point_of_real_poses_is_below_the_round_trip():
    from tracker_fixtures import walk_clips, walk_model

    clip = walk_clips()[0]
    args = (walk_model(), clip.pose[:30], clip.heading[:30], clip.pelvis[:30], clip.skeleton)
    trip = round_trip_errors(*args)
    _, best = best_latent_points(*args, steps=200)
    assert np.all(best <= trip + 1e-4)
    assert np.mean(best) < 0.9 * np.mean(trip)


def _table6_folder(root, apf_mm):
    from tracker_fixtures import render_small, walk_clips, walk_model

    save_model(root / "models" / "walk.npz", FittedModel(params=walk_model(), meta={}))
    render_small(root / "sequences" / "walk", walk_clips()[0], num_frames=5, width=160, height=120)
    table = {"actions": {"walk": {"test_clip": "cmu_daz/07_01", "methods": {
        "apf": {"mean_mm": apf_mm}, "mht": {"mean_mm": 40.0}}}}}  # fmt: skip
    (root / "table6.json").write_text(json.dumps(table))
    return root


def test_floor_of_a_table6_folder(tmp_path):
    from tracker_fixtures import walk_clips, walk_model

    root = _table6_folder(tmp_path / "t6", apf_mm=1000.0)
    res = floor_of_table6(root, steps=50)["actions"]["walk"]
    clip = walk_clips()[0]
    args = (walk_model(), clip.pose[:5], clip.heading[:5], clip.pelvis[:5], clip.skeleton)
    _, best = best_latent_points(*args, steps=50)  # the same model and frames the folder holds
    assert res["frames"] == 5
    np.testing.assert_allclose(res["best_latent_per_frame_mm"], best, rtol=1e-4, atol=1e-3)
    assert res["best_latent_mm"] <= res["round_trip_mm"] + 1e-4
    assert res["target_mm"] == pytest.approx(600.0)
    assert res["floor_meets_target"]  # a 600 mm target is met by any floor of a walk model
    # another model of the same action (models_dir) gives its own floor on the same clip
    from tracker_fixtures import pca_gcmfa

    other = tmp_path / "other"
    coarse = pca_gcmfa(np.concatenate([c.pose for c in walk_clips()]), 1, 1)
    save_model(other / "walk.npz", FittedModel(params=coarse, meta={}))
    res1 = floor_of_table6(root, steps=50, models_dir=other)
    assert res1["settings"]["models"] == str(other)
    assert res1["actions"]["walk"]["best_latent_mm"] > res["best_latent_mm"] + 1.0  # d = 1
    (root / "table6.json").write_text(json.dumps({"actions": {"walk": {"methods": {
        "apf": {"mean_mm": 1e-3}, "mht": {"mean_mm": 40.0}}}}}))  # fmt: skip
    assert not floor_of_table6(root, steps=50)["actions"]["walk"]["floor_meets_target"]


def test_bad_folders_are_refused_with_one_line(tmp_path):
    with pytest.raises(InputError, match="no table6.json"):
        floor_of_table6(tmp_path)
    (tmp_path / "table6.json").write_text(json.dumps({"actions": {"walk": {"methods": {}}}}))
    with pytest.raises(InputError, match="walk.npz: no such model"):
        floor_of_table6(tmp_path)
    out = subprocess.run(
        [sys.executable, str(ROOT / "bench" / "latent_floor.py"), "--table6", str(tmp_path / "x")],
        capture_output=True,
        text=True,
    )
    assert out.returncode == 2
    assert "no table6.json" in out.stderr.strip().splitlines()[-1]
    assert not (tmp_path / "x").exists()
