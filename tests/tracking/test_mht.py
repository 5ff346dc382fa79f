"""The multiple-hypothesis tracker (Algorithm 2): toy problem, merge/prune rules, a real clip."""

from dataclasses import replace

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from toy_tracking import toy_log_lik, toy_problem

from gcmfa.tracking.filters.base import run_tracker
from gcmfa.tracking.filters.mht import MHTConfig, MultipleHypothesisTracker
from gcmfa.tracking.filters.mht_search import Candidates, Pieces, Search, merge_prune, search_pieces

CFG = replace(MHTConfig(), max_modes=4, hypotheses_per_mode=24, opt_steps=6)


@pytest.fixture(scope="module")
def toy():
    params, prior, obs, start, truth = toy_problem(25)
    mht = MultipleHypothesisTracker(toy_log_lik, params, prior, None, CFG)
    return mht, params, obs, start, truth


def test_mht_tracks_toy_with_missing_frames(toy):
    mht, params, obs, start, (pose, heading, pelvis) = toy
    obs = list(obs)
    obs[8] = obs[9] = None
    res = run_tracker(mht, obs, jax.random.PRNGKey(0), start)
    assert np.all(np.isfinite(res.pose)) and list(np.flatnonzero(~res.observed)) == [8, 9]
    err = np.abs(res.pose - pose).mean(1)
    ok = np.ones(len(err), bool)
    ok[8:11] = False  # the gap and the frame after it (prediction only, then recovery)
    assert err[ok].mean() < 0.05, err
    # in the gap the constant-velocity prediction beats holding the last observed pose
    hold = np.abs(pose[8:10] - res.pose[7]).mean(1)
    assert np.all(err[8:10] < hold), (err[8:10], hold)
    assert np.linalg.norm(res.pelvis - pelvis, axis=1).mean() < 20.0


def test_local_optimisation_never_decreases_objective(toy):
    mht, params, obs, start, _ = toy
    state, _, _ = mht.init(jax.random.PRNGKey(0), obs[0], start)
    for t in range(1, 4):
        state, _, info = mht.step(jax.random.PRNGKey(t), state, obs[t])
        before, after = np.asarray(info.objective_before), np.asarray(info.objective_after)
        ok = np.isfinite(before)
        assert np.all(after[ok] >= before[ok] - 1e-6)
        assert np.any(after[ok] > before[ok] + 1e-3)  # and it does improve something
        w = np.exp(np.asarray(state.log_weight))
        np.testing.assert_allclose(w.sum(), 1.0, rtol=1e-5)
        assert 1 <= int(info.num_modes) <= CFG.max_modes


def test_merge_and_prune_rules(toy):
    params, prior, obs, start, _ = toy_problem(4)
    mht = MultipleHypothesisTracker(
        toy_log_lik, params, prior, None, replace(CFG, max_modes=3, latent_damping=1.0)
    )
    dz = params.latent_dim + 4
    z = jnp.zeros((5, dz))
    z = z.at[1].set(z[0] + 0.1)  # within the merge radius of candidate 0
    z = z.at[2, 0].set(10.0)  # far away, weight comparable
    z = z.at[3, 0].set(-10.0)  # far away, negligible weight -> pruned
    z = z.at[4, 1].set(10.0)  # far away, -inf (inactive) -> dropped
    scale = jnp.ones((5, dz))
    logw = jnp.log(jnp.asarray([0.5, 0.2, 0.3, 1e-6, 0.0]))
    logw = logw.at[4].set(-jnp.inf)
    cov = jnp.zeros((5, params.latent_dim, params.latent_dim))
    st = merge_prune(Candidates(z, scale, logw, z, cov), mht.config)
    w = np.exp(np.asarray(st.log_weight))
    active = np.isfinite(np.asarray(st.log_weight))
    assert active.sum() == 2
    np.testing.assert_allclose(sorted(w[active]), [0.3, 0.7], rtol=1e-5)  # 0.5 + 0.2 merged
    kept_g0 = np.asarray(st.g)[active][:, 0]
    assert sorted(np.round(kept_g0, 3)) == [0.0, 10.0]


@pytest.fixture(scope="module")
def clean_training_sequence(tmp_path_factory):
    from tracker_fixtures import render_small, walk_clips

    return render_small(tmp_path_factory.mktemp("seq") / "walk", walk_clips()[0], num_frames=10)


@pytest.mark.slow
def test_mht_stays_on_a_clean_training_clip(clean_training_sequence):
    """(slow: about 2 min on 2 busy cores, mostly compiling the gradient of the likelihood; the
    CI versions are the toy tests above and test_track_cli's real sequence.) Stated bound: mean 15-marker error below 60 mm on 10 clean frames of a training clip,
    started at the true state (a per-frame bound of 100 mm)."""
    from tracker_fixtures import walk_model, walk_prior

    from gcmfa.tracking.evaluate import evaluate_result
    from gcmfa.tracking.observe.sequence import read_groundtruth
    from gcmfa.tracking.track import track_sequence

    cfg = replace(MHTConfig(), max_modes=4, hypotheses_per_mode=24, opt_steps=6)
    res = track_sequence(
        walk_model(),
        clean_training_sequence,
        "mht",
        walk_prior(),
        init_from_groundtruth=True,
        config=cfg,
    )
    err = evaluate_result(res, read_groundtruth(clean_training_sequence))
    assert err.mean_mm < 60.0, err.per_frame_mm
    assert np.nanmax(err.per_frame_mm) < 100.0, err.per_frame_mm


def test_latent_motion_spread_is_the_training_step_per_frame():
    # poses decoded from a latent path with a known constant step, stored every 3rd frame:
    # the fitted per-frame rms step is that step (f_x->g inverts f_g->x on a one-component model)
    from gcmfa.inference.mappings import latent_to_data
    from gcmfa.models.synthetic import random_params
    from gcmfa.models.types import GCMFAConfig
    from gcmfa.tracking.filters.base import TrackingPrior
    from gcmfa.tracking.filters.mht import fit_latent_motion

    p = random_params(jax.random.PRNGKey(0), GCMFAConfig(1, 2, 8), dtype=jnp.float64)
    p = p._replace(noise_variances=jnp.full((8,), 1e-8), latent_variances=jnp.full((1, 2), 4.0))
    step = np.array([0.02, -0.05])
    g = p.centres[0] + np.arange(0, 60, 3)[:, None] * step
    poses = np.asarray(latent_to_data(p, jnp.asarray(g)))
    prior = TrackingPrior(None, np.ones(8), -np.ones(8), np.ones(8), poses, np.zeros(20, int), 3)
    np.testing.assert_allclose(fit_latent_motion(p, prior), np.abs(step), rtol=1e-4)


def test_latent_spread_modes(toy):
    _, params, _, _, _ = toy
    from toy_tracking import toy_problem

    prior = toy_problem(5)[1]
    for mode in ("cluster", "motion", "both"):
        cfg = replace(CFG, latent_spread=mode)
        mht = MultipleHypothesisTracker(toy_log_lik, params, prior, None, cfg)
        assert (mht._motion_sd is None) == (mode == "cluster")
    with pytest.raises(ValueError, match="latent_spread"):
        MultipleHypothesisTracker(toy_log_lik, params, prior, None, replace(CFG, latent_spread="x"))


def test_cluster_pieces_recover_a_lost_mode():
    # Started at the wrong latent point (the true pose's opposite on the circle), the predicted
    # modes alone stay lost: the motion spread is one training step and the pull of the
    # likelihood is local. The cluster pieces (Sect. 6.2: the clusters reused as modes) re-seed
    # the search from kappa_s and the tracker recovers at once.
    from gcmfa.inference.mappings import latent_to_data
    from gcmfa.tracking.filters.base import TrackEstimate

    params, prior, obs, start, (pose, _, _) = toy_problem(20)
    wrong = np.asarray(latent_to_data(params, jnp.asarray([-1.5, 0.0])))
    lost = TrackEstimate(wrong, start.heading, start.pelvis)
    errs = {}
    for eps in (0.0, 0.3):
        cfg = replace(CFG, cluster_weight=eps, latent_spread="motion")
        mht = MultipleHypothesisTracker(toy_log_lik, params, prior, None, cfg)
        res = run_tracker(mht, obs, jax.random.PRNGKey(0), lost)
        errs[eps] = np.abs(res.pose - pose).mean(1)
    assert errs[0.3][1:].mean() < 0.05, errs[0.3]  # found from frame 1 on
    assert errs[0.0][1:7].min() > 0.3, errs[0.0]  # still lost six frames later without them


def test_cluster_refine_keeps_the_heaviest_pieces(toy):
    # MHTConfig.cluster_refine: only the pieces of highest posterior weight w_k E_k (Eq. 12) are
    # refined. Piece 2 sits on the true state, pieces 0 and 3 far from it (tiny evidence), piece
    # 1 is inactive; piece 3's prior weight is the largest, so the choice must use the evidence.
    mht, params, obs, _, (pose, heading, pelvis) = toy
    true = np.concatenate([[1.5, 0.0], pelvis[0], [heading[0]]])
    far = true + np.array([-3.0, 1.0, 200.0, 0.0, 0.0, 0.5])
    pred = jnp.asarray(np.stack([far, far, true, far]))
    spread = jnp.asarray(np.tile([0.05, 0.05, 2.0, 2.0, 2.0, 0.01], (4, 1)))
    log_w = jnp.asarray([-3.0, -np.inf, -2.0, -1.0])
    parents = pred.at[:, 2].set(jnp.arange(4.0))  # tags: which piece a candidate came from
    key = jax.random.PRNGKey(0)
    pieces = Pieces(pred, spread, log_w, parents)

    def search(keep):
        cands, _ = search_pieces(key, pieces, obs[0], Search(8, 1, False, keep), mht._score, CFG)
        return cands

    one = search(1)
    assert one.z.shape[0] == 1 and float(one.parent[0, 2]) == 2.0
    # keep = all pieces changes nothing; with one seed per piece a candidate's weight is
    # its piece's w_k E_k, so the two kept are the two heaviest of the full set, weights kept
    every, four = search(None), search(4)
    np.testing.assert_allclose(np.asarray(four.log_w), np.asarray(every.log_w))
    np.testing.assert_array_equal(np.asarray(four.parent), np.asarray(every.parent))
    two = search(2)
    tags = np.asarray(two.parent[:, 2]).astype(int)
    assert sorted(tags.tolist()) == sorted(np.argsort(-np.asarray(every.log_w))[:2].tolist())
    np.testing.assert_allclose(np.asarray(two.log_w), np.asarray(every.log_w)[tags], rtol=1e-5)


def test_cluster_weight_is_validated(toy):
    _, params, _, _, _ = toy
    prior = toy_problem(5)[1]
    with pytest.raises(ValueError, match="cluster_weight"):
        MultipleHypothesisTracker(
            toy_log_lik, params, prior, None, replace(CFG, cluster_weight=1.0)
        )


def test_full_latent_covariances_are_accepted():
    # post-coordination models carry full (S, d, d) latent covariances; the tracker reads their
    # diagonals for its sampling spreads: a diagonal model written as full matrices tracks
    # exactly as the diagonal one does (same seed)
    params, prior, obs, start, _ = toy_problem(8)
    full = params._replace(
        latent_variances=jax.vmap(jnp.diag)(jnp.asarray(params.latent_variances))
    )
    poses = []
    for p in (params, full):
        mht = MultipleHypothesisTracker(toy_log_lik, p, prior, None, CFG)
        np.testing.assert_allclose(mht._latent_sd, np.sqrt(params.latent_variances), rtol=1e-6)
        poses.append(run_tracker(mht, obs, jax.random.PRNGKey(0), start).pose)
    np.testing.assert_allclose(poses[1], poses[0], atol=1e-4)
