"""How sharp the walk prior is as a density, and which pose coordinates make it so (issue #18).

    python bench/pose_density.py [--out bench/results/pose_density.json]

Fits the VBGCMFA with ``gcmfa fit``'s defaults (capacity S <= 20, d <= 8) on the ``walk``
training split and scores, per frame, the walk test split and another subject's walk on another
rig (CMU 143_32, MotionBuilder BVH; the training walks are Daz BVH), beside scikit-learn's
``GaussianMixture`` (full covariances, 8 components: SMPLify's pose prior) on the same poses.
For the other rig's frames it reports, per pose coordinate, the mean squared residual outside the
most responsible component's subspace in units of $E[\\Psi_{ii}]$ (the Mahalanobis terms that make
its log-likelihood), beside $E[\\Psi_{ii}]^{1/2}$ and the coordinate's standard deviation in the
training and the other clip, the same terms for the test split, the rank of the centred
training poses, and (a sensitivity table, no setting is chosen from it) both log-likelihoods
when the fitted density is convolved with an isotropic noise of 0.005-0.05 rad.
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

import jax.numpy as jnp
import numpy as np
from sklearn.mixture import GaussianMixture

from gcmfa.atomic import atomic_file
from gcmfa.experiments.provenance import load_now, provenance
from gcmfa.inference.fit import FitOptions, fit_vbgcmfa
from gcmfa.inference.mappings import component_posterior, log_density, with_measurement_noise
from gcmfa.tracking.mocap.datasets import data_root, load_action
from gcmfa.tracking.mocap.poses import load_file
from gcmfa.tracking.mocap.skeleton import POSE_LAYOUT

OTHER_CLIP = "cmu_bvh_mb_subject143/143_32.bvh"
FLOOR_SDS = (0.0, 0.005, 0.01, 0.02, 0.05)  # radians; a sensitivity table, no default chosen


def coordinate_names() -> list[str]:
    return [f"{name}[{i}]" for name, sl in POSE_LAYOUT for i in range(sl.stop - sl.start)]


def residual_terms(params, x: np.ndarray) -> np.ndarray:
    """(N, D): $r_{ni}^2 / E[\\Psi_{ii}]$, r the residual of x_n outside its most responsible
    component's subspace (the generalised least-squares projection in the $\\Psi$ metric)."""
    psi = np.asarray(params.noise_variances, np.float64)
    s = np.asarray(component_posterior(params, jnp.asarray(x, jnp.float32))).argmax(1)
    mu = np.asarray(params.means, np.float64)[s]
    lam = np.asarray(params.loadings, np.float64)[s]  # (N, D, d)
    w = lam / psi[None, :, None]
    rhs = np.einsum("nik,ni->nk", w, x - mu)[..., None]
    g = np.linalg.solve(np.einsum("nik,nil->nkl", lam, w), rhs)[..., 0]
    res = x - mu - np.einsum("nik,nk->ni", lam, g)
    return res**2 / psi


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--out", type=Path, default=Path("bench/results/pose_density.json"))
    args = p.parse_args(argv)
    head = {"provenance": provenance(), "command": " ".join(["python", *sys.argv])}
    train = load_action("walk", "train").pose
    test = load_action("walk", "test").pose
    other = load_file(data_root() / OTHER_CLIP).pose
    t0 = time.perf_counter()
    fo = fit_vbgcmfa(train, FitOptions(max_components=20, max_latent_dim=8))
    seconds = time.perf_counter() - t0
    params = fo.fitted.params
    psi = np.asarray(params.noise_variances, np.float64)

    def mean_ll(p, x):
        return float(np.mean(np.asarray(log_density(p, jnp.asarray(x, jnp.float32)))))

    def with_floor(sd):  # the fitted density convolved with N(0, sd^2 I): a diagnostic only
        floored = with_measurement_noise(params, sd)
        return {"test": mean_ll(floored, test), "other": mean_ll(floored, other)}

    gmm = GaussianMixture(8, covariance_type="full", random_state=0).fit(train)
    terms = residual_terms(params, other).mean(0)
    order = np.argsort(-terms)
    test_terms = residual_terms(params, test).mean(0)
    names = coordinate_names()
    out = {
        **head,
        "train_frames": len(train), "test_frames": len(test), "other_frames": len(other),
        "other_clip": OTHER_CLIP,
        "train_rank": int(np.linalg.matrix_rank(train - train.mean(0), tol=1e-6)),
        "fit": {"num_components": int(params.num_components), "latent_dim": int(params.latent_dim),
                "seconds": seconds},
        "loglik_per_frame": {
            "vbgcmfa": {"test": mean_ll(params, test), "other": mean_ll(params, other)},
            "gmm8_full": {"test": float(gmm.score(test)), "other": float(gmm.score(other))},
        },
        "other_residual_terms": [
            {"coordinate": names[i], "psi_sd": float(np.sqrt(psi[i])),
             "train_sd": float(train[:, i].std()), "other_sd": float(other[:, i].std()),
             "mean_r2_over_psi": float(terms[i])}
            for i in order
        ],
        "share_of_top6": float(terms[order[:6]].sum() / terms.sum()),
        "test_residual_terms": {names[i]: float(test_terms[i]) for i in np.argsort(-test_terms)},
        "test_share_of_top6": float(np.sort(test_terms)[::-1][:6].sum() / test_terms.sum()),
        "loglik_with_noise_floor": {str(sd): with_floor(sd) for sd in FLOOR_SDS},
        "load_at_end": load_now(),
    }  # fmt: skip
    args.out.parent.mkdir(parents=True, exist_ok=True)
    with atomic_file(args.out) as tmp:
        tmp.write_text(json.dumps(out, indent=1))
    keys = ("fit", "loglik_per_frame", "share_of_top6", "test_share_of_top6",
            "loglik_with_noise_floor")  # fmt: skip
    print(json.dumps({k: out[k] for k in keys}, indent=1))
    print(list(out["test_residual_terms"].items())[:8])
    for row in out["other_residual_terms"][:8]:
        print(row)
    return 0


if __name__ == "__main__":
    sys.exit(main())
