"""Fit time with model selection (S-curve, mocap poses) and time per CAVI sweep as N and S grow.

    python bench/fit_time.py [--short] [--out bench/results/fit_time.json]

- ``scurve``: 1200 S-curve points (Roweis generator, noise 0.06), VBGCMFA with splits + ARD
  (the library's default initialisation and search).
- ``mocap``: up to 3000 x 28 pose vectors of the shipped ``walk`` training split
  (:func:`gcmfa.tracking.mocap.datasets.load_action`); if the mocap package or data is missing, synthetic
  28-D data from a random GCMFA (S=6, d=3) is used and the JSON says so.
- ``per_sweep``: seconds per jitted :func:`gcmfa.inference.cavi.cavi_step` (after compilation) for
  N in {1000, 3000} and capacity K in {5, 20} (d=5, D=28), and the ratio to the smallest case
  measured in the same process. Compile time is reported separately.

float32 (the default fitting dtype). Timings are wall-clock on whatever machine runs this.
"""

from __future__ import annotations

import argparse
import json
import platform
import sys
import time
from dataclasses import replace
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np

from gcmfa.atomic import atomic_file
from gcmfa.experiments.provenance import load_now, provenance
from gcmfa.experiments.scurve import make_data
from gcmfa.inference import cavi, cavi_driver
from gcmfa.inference.fit import FitOptions, fit_vbgcmfa
from gcmfa.inference.selection import VBGCMFA_SEARCH
from gcmfa.models.priors import default_prior
from gcmfa.models.synthetic import random_params, sample_gcmfa
from gcmfa.models.types import GCMFAConfig
from gcmfa.tracking.mocap import datasets


def _mocap(n: int):
    try:
        data = datasets.load_action("walk", "train")
        x = np.asarray(data.pose, np.float64)
        step = max(1, len(x) // n)
        return x[::step][:n], "gcmfa.tracking.mocap.datasets.load_action('walk', 'train')"
    except Exception as err:  # noqa: BLE001 - fall back to synthetic data and say so
        p = random_params(jax.random.PRNGKey(0), GCMFAConfig(6, 3, 28), separation=2.0)
        x, _, _ = sample_gcmfa(jax.random.PRNGKey(1), p, n)
        return np.asarray(x, np.float64), f"synthetic 28-D GCMFA (mocap unavailable: {err})"


def per_sweep(n: int, k: int, d: int = 5, dd: int = 28, sweeps: int = 10) -> dict:
    rng = np.random.default_rng(0)
    x = jnp.asarray(rng.standard_normal((n, dd)), jnp.float32)
    config = GCMFAConfig(k, d, dd)
    prior = default_prior(x, d)
    resp = jnp.asarray(rng.dirichlet(np.ones(k), n), jnp.float32)
    g = jnp.asarray(rng.standard_normal((n, d)), jnp.float32)
    t0 = time.perf_counter()
    state = cavi_driver.init_state(x, config, prior, resp, g)
    state, _ = cavi.cavi_step(state, x, prior, config)
    jax.block_until_ready(state.elbo)
    compile_s = time.perf_counter() - t0
    t0 = time.perf_counter()
    for _ in range(sweeps):
        state, _ = cavi.cavi_step(state, x, prior, config)
    jax.block_until_ready(state.elbo)
    return {
        "N": n,
        "K": k,
        "d": d,
        "D": dd,
        "seconds_per_sweep": (time.perf_counter() - t0) / sweeps,
        "first_call_seconds": compile_s,
    }


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--short", action="store_true", help="short fits (150 sweeps, 4 failures)")
    p.add_argument("--skip-fits", action="store_true", help="only the per-sweep timings")
    p.add_argument("--out", default=str(Path(__file__).parent / "results" / "fit_time.json"))
    args = p.parse_args(argv)
    short = dict(max_iter=150, tol=1e-5, search=replace(VBGCMFA_SEARCH, max_failures=4))
    opts = short if args.short else {}
    result = {
        "provenance": provenance(),
        "init": FitOptions().init,
        "machine": platform.platform(),
        "devices": [str(dv) for dv in jax.devices()],
        "dtype": "float32",
        "short": args.short,
        "fits": {},
    }
    if not args.skip_fits:
        x, _, _ = make_data("roweis", 1200, 0.06, 0)
        t0 = time.perf_counter()
        out = fit_vbgcmfa(x, FitOptions(max_components=16, max_latent_dim=3, **opts))
        result["fits"]["scurve"] = {
            "seconds": time.perf_counter() - t0,
            **{k: v for k, v in out.summary.items() if k != "elbo_trace"},
        }
        print("scurve", result["fits"]["scurve"], file=sys.stderr, flush=True)
        xm, source = _mocap(3000)
        t0 = time.perf_counter()
        out = fit_vbgcmfa(xm, FitOptions(max_components=20, max_latent_dim=8, **opts))
        result["fits"]["mocap"] = {
            "source": source,
            "shape": list(xm.shape),
            "seconds": time.perf_counter() - t0,
            **{k: v for k, v in out.summary.items() if k != "elbo_trace"},
        }
        print("mocap", result["fits"]["mocap"], file=sys.stderr, flush=True)
    rows = [per_sweep(n, k) for n in (1000, 3000) for k in (5, 20)]
    base = rows[0]["seconds_per_sweep"]
    for r in rows:
        r["ratio_to_N1000_K5"] = r["seconds_per_sweep"] / base
    result["per_sweep"] = rows
    result["load_at_end"] = load_now()
    path = Path(args.out)
    with atomic_file(path) as tmp:
        tmp.write_text(json.dumps(result, indent=1))
    print(json.dumps(result))
    return 0


if __name__ == "__main__":
    sys.exit(main())
