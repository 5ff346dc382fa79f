"""The annealed particle filter: the survival-rate rule, tracking a toy problem, missing frames."""

from dataclasses import replace

import jax
import numpy as np
from toy_tracking import toy_log_lik, toy_problem

from gcmfa.tracking.filters.apf import AnnealedParticleFilter, APFConfig
from gcmfa.tracking.filters.base import run_tracker

CFG = replace(APFConfig(), num_particles=200, num_layers=4)


def test_annealing_rate_gives_target_survival_rate():
    params, prior, obs, start, _ = toy_problem(6)
    for alpha in (0.3,):  # not the default: the rule must follow the target
        apf = AnnealedParticleFilter(toy_log_lik, prior, None, replace(CFG, survival_rate=alpha))
        state, _, _ = apf.init(jax.random.PRNGKey(0), obs[0], start)
        for t in range(1, 4):
            state, _, info = apf.step(jax.random.PRNGKey(t), state, obs[t])
            np.testing.assert_allclose(np.asarray(info.ess) / CFG.num_particles, alpha, rtol=1e-3)
            assert np.all(np.asarray(info.betas) > 0)


def test_apf_tracks_toy_and_survives_missing_frames():
    params, prior, obs, start, (pose, heading, pelvis) = toy_problem(25)
    obs[8] = obs[9] = None
    apf = AnnealedParticleFilter(toy_log_lik, prior, None, CFG)
    res = run_tracker(apf, obs, jax.random.PRNGKey(1), start)
    assert res.pose.shape == pose.shape and np.all(np.isfinite(res.pose))
    assert list(np.flatnonzero(~res.observed)) == [8, 9]
    assert res.info[8] is None and res.info[9] is None  # prediction only: no diagnostics
    assert res.info[10].betas.shape == (CFG.num_layers,)
    err = np.abs(res.pose - pose).mean(1)
    # pose noise sd of the toy likelihood is 0.05; the spread of the poses is ~1. In the two
    # missing frames the APF's poses cannot move (no pose dynamics): leave them and the frame
    # after them out of the bound.
    ok = np.ones(len(err), bool)
    ok[8:11] = False
    assert err[ok].mean() < 0.1, err
    assert np.linalg.norm(res.pelvis - pelvis, axis=1).mean() < 30.0
