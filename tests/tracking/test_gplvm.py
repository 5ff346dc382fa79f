"""The GPLVM: the fitted log-likelihood increases; decoding; the cache; the GPLVM-PF runs."""

import jax
import numpy as np

from gcmfa.tracking.filters.gplvm import decode, fit_gplvm, fit_or_load_gplvm, load_gplvm


def _data(n=60, seed=0):
    rng = np.random.default_rng(seed)
    t = np.linspace(0, 2 * np.pi, n)
    y = np.stack([np.sin(k * t + k) for k in range(1, 6)], 1) * np.arange(1, 6)
    return y + 0.02 * rng.normal(size=y.shape)


def test_gplvm_log_likelihood_increases():
    y = _data()
    model, trace = fit_gplvm(y, 2, max_iter=60, return_trace=True)
    trace = np.asarray(trace)
    assert trace[-1] > trace[0] + 10.0
    assert np.all(np.diff(trace) >= -1e-6 * np.abs(trace[1:]).max())
    # the GP mean at the training latent points reproduces the training poses closely
    rec = np.asarray(decode(model, jax.numpy.asarray(model.latent)))
    assert np.abs(rec - y).mean() < 0.1 * np.abs(y - y.mean(0)).mean()


def test_gplvm_cache_round_trip_and_refit(tmp_path):
    y = _data(40)
    path = tmp_path / "m.gplvm.npz"
    a = fit_or_load_gplvm(path, y, 2, max_iter=20)
    b, header = load_gplvm(path)
    np.testing.assert_array_equal(a.latent, b.latent)
    assert header["latent_dim"] == 2
    c = fit_or_load_gplvm(path, y, 2, max_iter=20)  # loaded, not refitted
    np.testing.assert_array_equal(a.latent, c.latent)
    d = fit_or_load_gplvm(path, y + 1.0, 2, max_iter=20)  # other poses: refitted
    assert not np.array_equal(np.asarray(d.y_mean), np.asarray(a.y_mean))


def test_gplvm_pf_tracks_toy():
    from toy_tracking import toy_log_lik, toy_problem

    from gcmfa.tracking.filters.base import run_tracker
    from gcmfa.tracking.filters.gplvm_pf import GPLVMParticleFilter, GPLVMPFConfig

    params, prior, obs, start, (pose, _, pelvis) = toy_problem(30)
    model = fit_gplvm(prior.poses, 2, max_iter=60)
    obs[12] = None
    pf = GPLVMParticleFilter(toy_log_lik, model, prior, None, GPLVMPFConfig(num_particles=200))
    res = run_tracker(pf, obs, jax.random.PRNGKey(0), start)
    assert np.all(np.isfinite(res.pose)) and not res.observed[12]
    # before the gap (a plain bootstrap filter need not recover quickly from one: measured)
    assert np.abs(res.pose[:12] - pose[:12]).mean() < 0.15
