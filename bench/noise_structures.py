"""Shared against per-component noise on the pose data: bound and validation log-likelihood (#18).

    python bench/noise_structures.py [--actions walk jog] [--out bench/results/noise_structures.json]

For each action, the last training clip of every training subject (by clip-name prefix) is a
**validation** set and the other training clips the fit set; no test clip is read. On the fit
set it fits the VBGCMFA with ``gcmfa fit``'s defaults (capacity S <= 20, d <= 8, the paper's shared
diagonal $\\Psi$), then, at the S and d that search chose, a fixed-structure fit with the shared
$\\Psi$ and one with a diagonal $\\Psi_s$ per component (``--noise component``,
:class:`gcmfa.models.priors.ComponentGammaPrior`) from the same initialisation, and reports F, S, d,
seconds and the mean log-likelihood per validation frame (posterior means,
:func:`gcmfa.inference.mappings.log_density`), beside scikit-learn's ``GaussianMixture`` (full
covariances, K by BIC over 1-16) and ``BayesianGaussianMixture`` (K = 20, full) fitted on the same
frames in the same run.
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

import jax.numpy as jnp
import numpy as np
from sklearn.mixture import BayesianGaussianMixture, GaussianMixture

from gcmfa.atomic import atomic_file
from gcmfa.experiments.provenance import load_now, provenance
from gcmfa.inference.fit import FitOptions, fit_vbgcmfa
from gcmfa.inference.mappings import log_density
from gcmfa.tracking.mocap.datasets import load_action

GMM_KS = (1, 2, 4, 6, 8, 12, 16)
STRUCTURES = ("diagonal", "component")


def subject(clip_id: str) -> str:
    """The subject of a registry clip id: CMU ``cmu_daz/07_01`` -> ``07``, HDM05 actor ``bd``."""
    name = clip_id.split("/", 1)[1]
    return name.split("_")[1] if name.startswith("HDM_") else name.split("_")[0]


def validation_split(data) -> tuple[np.ndarray, np.ndarray, list[str]]:
    """(fit mask, validation mask, validation clip ids): each subject's last training clip."""
    ids = list(data.clip_ids)
    last = {}
    for i, cid in enumerate(ids):
        last[subject(cid)] = i
    val_idx = sorted(last.values())
    val = np.isin(data.clip_index, val_idx)
    return ~val, val, [ids[i] for i in val_idx]


def _score(out, x, xv, seconds) -> dict:
    p = out.fitted.params

    def ll(a):
        return float(np.mean(np.asarray(log_density(p, jnp.asarray(a, jnp.float32)))))

    return {"elbo": out.summary["elbo"], "num_components": int(p.num_components),
            "latent_dim": int(p.latent_dim), "seconds": seconds, "validation_loglik": ll(xv),
            "fit_loglik": ll(x)}  # fmt: skip


def run_action(action: str, search_component: bool) -> dict:
    data = load_action(action, "train")
    fit_mask, val_mask, val_ids = validation_split(data)
    x, xv = data.pose[fit_mask], data.pose[val_mask]
    row = {"fit_frames": int(len(x)), "validation_frames": int(len(xv)),
           "validation_clips": val_ids, "models": {}}  # fmt: skip
    searched = ("diagonal", "component") if search_component else ("diagonal",)
    for structure in searched:  # the default search, capacity S <= 20, d <= 8
        t0 = time.perf_counter()
        out = fit_vbgcmfa(x, FitOptions(max_components=20, max_latent_dim=8, noise=structure))
        row["models"][f"{structure}_search"] = _score(out, x, xv, time.perf_counter() - t0)
        print(action, structure, row["models"][f"{structure}_search"], flush=True)
    # both structures at the diagonal search's S and d, from the same initialisation: F compares
    # the noise structures at one structure
    s, d = (row["models"]["diagonal_search"][k] for k in ("num_components", "latent_dim"))
    for structure in STRUCTURES:
        t0 = time.perf_counter()
        out = fit_vbgcmfa(x, FitOptions(components=s, latent_dim=d, noise=structure))
        row["models"][f"{structure}_fixed"] = _score(out, x, xv, time.perf_counter() - t0)
        print(action, structure, "fixed", row["models"][f"{structure}_fixed"], flush=True)
    t0 = time.perf_counter()
    gmms = {k: GaussianMixture(k, covariance_type="full", random_state=0).fit(x) for k in GMM_KS}
    bic = {k: float(g.bic(x)) for k, g in gmms.items()}
    k_best = min(bic, key=bic.get)
    row["models"]["gmm_bic"] = {"k": int(k_best), "bic": bic, "seconds": time.perf_counter() - t0,
                                "validation_loglik": float(gmms[k_best].score(xv))}  # fmt: skip
    t0 = time.perf_counter()
    bgmm = BayesianGaussianMixture(n_components=20, covariance_type="full", random_state=0,
                                   max_iter=500).fit(x)  # fmt: skip
    row["models"]["bgmm20"] = {"seconds": time.perf_counter() - t0,
                               "validation_loglik": float(bgmm.score(xv))}  # fmt: skip
    print(action, {k: v.get("validation_loglik") for k, v in row["models"].items()}, flush=True)
    return row


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--actions", nargs="+", default=["walk", "jog"])
    p.add_argument("--search-component", action="store_true",
                   help="also run the search with per-component noise (over 27 min on the walk "
                   "at load 6, not finished: not by default)")  # fmt: skip
    p.add_argument("--out", type=Path, default=Path("bench/results/noise_structures.json"))
    args = p.parse_args(argv)
    out = {"provenance": provenance(), "command": " ".join(["python", *sys.argv]),
           "actions": {a: run_action(a, args.search_component) for a in args.actions}, "load_at_end": load_now()}  # fmt: skip
    args.out.parent.mkdir(parents=True, exist_ok=True)
    with atomic_file(args.out) as tmp:
        tmp.write_text(json.dumps(out, indent=1))
    return 0


if __name__ == "__main__":
    sys.exit(main())
