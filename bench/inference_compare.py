"""Time for CAVI and for each SVI guide to reach the same ELBO, on the S-curve and on mocap poses.

    python bench/inference_compare.py [--quick] [--steps N] [--out bench/results]

Writes ``<out>/inference_compare.json``: per data set the output of
:func:`gcmfa.experiments.inference_compare.compare` (CAVI's F, the MC ELBO of the meanfield guide at
CAVI's parameters with its SE, each guide's final ELBO and wall-clock, the common target and each
method's time to reach it, ``speed_ratio`` = SVI time / CAVI time). All methods run in this process
from the same start with compilation excluded, so the ratios are comparable on a shared machine;
absolute seconds are not. Mocap poses come from :func:`gcmfa.tracking.mocap.datasets.load_action`
(``walk``/``train``, every k-th frame); the set is skipped with a note if the data are missing.
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

import jax

jax.config.update("jax_enable_x64", True)

import numpy as np  # noqa: E402

from gcmfa.atomic import atomic_file  # noqa: E402
from gcmfa.experiments.inference_compare import compare, public  # noqa: E402
from gcmfa.experiments.scurve import make_data  # noqa: E402
from gcmfa.models.types import GCMFAConfig  # noqa: E402
from gcmfa.tracking.mocap.datasets import load_action  # noqa: E402


def scurve_data(n: int) -> np.ndarray:
    return make_data("roweis", n, 0.06, seed=0)[0]


def mocap_data(n: int) -> np.ndarray:
    pose = np.asarray(load_action("walk", "train").pose, dtype=np.float64)
    pose = pose[:: max(1, pose.shape[0] // n)][:n]
    keep = pose.std(0) > 1e-6  # constant angles carry no information (and break the prior)
    return pose[:, keep]


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--quick", action="store_true", help="small sets, few SVI steps")
    p.add_argument("--steps", type=int, default=None, help="SVI steps (default 300 quick / 5000)")
    p.add_argument("--out", default=str(Path(__file__).parent / "results"))
    args = p.parse_args(argv)
    steps = args.steps or (300 if args.quick else 5000)
    sets = {
        "scurve": (lambda: scurve_data(300 if args.quick else 1200), (4 if args.quick else 12, 2)),
        "mocap_walk": (
            lambda: mocap_data(300 if args.quick else 1500),
            (2 if args.quick else 6, 3),
        ),
    }
    results = {"config": {"quick": args.quick, "steps": steps}, "sets": {}}
    for name, (load, (num_components, latent_dim)) in sets.items():
        try:
            x = load()
        except Exception as err:  # noqa: BLE001 - a missing data set is reported, not fatal
            results["sets"][name] = {"skipped": f"{type(err).__name__}: {err}"}
            print(f"{name}: skipped ({err})", file=sys.stderr)
            continue
        config = GCMFAConfig(num_components, latent_dim, x.shape[1])
        t0 = time.perf_counter()
        res = public(
            compare(
                x,
                config,
                steps=steps,
                lr=0.01,
                num_particles=20 if args.quick else 100,
                num_keys=3 if args.quick else 5,
                max_iter=200 if args.quick else 500,
            )
        )
        res["total_seconds_incl_compile"] = time.perf_counter() - t0
        results["sets"][name] = res
        print(
            f"{name}: N={res['num_data']} D={res['obs_dim']} S={res['num_components']} "
            f"d={res['latent_dim']}  F={res['cavi_elbo']:.2f} ({res['cavi_seconds']:.2f} s)  "
            f"MC@CAVI={res['mc_elbo_at_cavi']:.2f}+-{res['mc_elbo_se']:.2f}  "
            f"SVI={ {g: round(v, 2) for g, v in res['svi_elbo'].items()} } "
            f"time-to-target ratio={res['speed_ratio']}",
            file=sys.stderr,
        )
    path = Path(args.out) / "inference_compare.json"
    with atomic_file(path) as tmp:
        tmp.write_text(json.dumps(results, indent=1))
    print(json.dumps({"out": str(path)}))
    return 0


if __name__ == "__main__":
    sys.exit(main())
