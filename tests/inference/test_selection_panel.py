"""The selection panel: its cases span what the issue asks, its scores are right on known truths,
and a small fixed slice of it runs end to end (the full panel is ``bench/selection_panel.py``)."""

import dataclasses

import jax
import numpy as np
import pytest

from gcmfa.experiments import selection_panel as P
from gcmfa.models.types import GCMFAParams

jax.config.update("jax_enable_x64", True)


def test_panel_spans_the_ranges_and_splits_in_halves():
    cases = P.panel()
    assert cases == P.panel()  # deterministic
    sc = [c for c in cases if c.kind == "scurve"]
    gm = [c for c in cases if c.kind == "gcmfa"]
    assert len(sc) >= 20 and len(gm) >= 20
    assert {c.generator for c in sc} == {"roweis", "sklearn"}
    assert all(600 <= c.n <= 3000 and 0.03 <= c.noise <= 0.1 and c.seed >= 10_000 for c in sc)
    for c in gm:
        assert 2 <= c.num_components <= 8 and len(c.component_dims) == c.num_components
        assert all(1 <= d <= 4 for d in c.component_dims) and 5 <= c.obs_dim <= 30
        assert 500 <= c.n <= 5000 and 2.0 <= c.separation <= 10.0
        assert sum(c.weights) == pytest.approx(1.0, abs=1e-3)
    for kind in (sc, gm):  # each half holds half of each kind, and both generators
        halves = [c.half for c in kind]
        assert halves.count("dev") == halves.count("heldout")
    assert {c.generator for c in sc if c.half == "heldout"} == {"roweis", "sklearn"}
    assert len({c.seed for c in cases}) == len(cases)


def test_effective_dims_reads_the_true_component_dimensions():
    case = next(c for c in P.panel() if c.kind == "gcmfa" and len(set(c.component_dims)) > 1)
    truth = P.make_case_data(case).truth
    np.testing.assert_array_equal(P.effective_dims(truth), case.component_dims)
    # full latent covariances (post-coordination's) give the same count
    full = truth._replace(latent_variances=np.einsum("sk,kl->skl", truth.latent_variances,
                                                     np.eye(truth.latent_dim)))  # fmt: skip
    np.testing.assert_array_equal(P.effective_dims(full), case.component_dims)


def test_the_truth_scores_as_the_truth():
    """Scored with its own parameters, a well-separated case has S exact, dims exact, ARI ~ 1,
    and a relabelled model (components permuted) scores the same."""
    case = max((c for c in P.panel() if c.kind == "gcmfa"), key=lambda c: c.separation)
    data = P.make_case_data(case)
    score = P.score_params(case, data, data.truth)
    assert score["abs_delta_s"] == 0 and score["dims_exact"] and score["ari"] > 0.95
    perm = np.random.default_rng(0).permutation(case.num_components)
    shuffled = GCMFAParams(*(np.asarray(a)[perm] if a.shape[0] == case.num_components and
                             i < 5 else a for i, a in enumerate(data.truth)))  # fmt: skip
    again = P.score_params(case, data, shuffled)
    assert again["dims_exact"] and again["ari"] == pytest.approx(score["ari"])
    assert again["heldout_loglik"] == pytest.approx(score["heldout_loglik"], rel=1e-5)
    wrong = dataclasses.replace(case, component_dims=tuple(d + 1 for d in case.component_dims))
    assert not P.score_params(wrong, data, data.truth)["dims_exact"]


def test_a_small_slice_runs_and_recovers_an_easy_case():
    """CI's slice of the panel: one small far-apart GCMFA through the user's default fit; the
    full panel's rates are in bench/results/selection_panel/."""
    case = P.Case(name="ci-gcmfa", kind="gcmfa", half="dev", seed=99_001, n=600,
                  num_components=2, component_dims=(1, 2), obs_dim=6, separation=10.0,
                  weights=(0.4, 0.6), noise_std=0.1)  # fmt: skip
    out = P.run_case(case, methods=("vbgcmfa",), max_components=4, max_latent_dim=3)
    fit = out["methods"]["vbgcmfa"]
    assert fit["abs_delta_s"] == 0 and fit["ari"] > 0.95 and fit["dims_exact"], fit
    # a density at least as good as the BIC-chosen Gaussian mixture's on held-out draws
    assert fit["heldout_loglik"] >= out["gmm_bic"]["heldout_loglik"] - 0.05
    assert fit["heldout_loglik"] <= out["truth"]["heldout_loglik"] + 0.1
    rates = P.summarise([out])["vbgcmfa"]
    assert rates["gcmfa_s_exact"] == 1.0 and rates["gcmfa_dims_exact"] == 1.0
