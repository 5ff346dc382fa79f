"""``gcmfa compare DATA [--components S --latent-dim d] [--steps N] [--lr LR] [--seed N] [--json]``.

Fits CAVI and NumPyro SVI (the meanfield guide of CAVI's family and an AutoNormal) on the same
data, structure and start, and reports the bounds and wall-clock times
(:func:`gcmfa.experiments.inference_compare.compare`). Without ``--components``/``--latent-dim``
the structure is first chosen by CAVI model selection (``gcmfa fit``'s default), then held fixed.

With ``--json`` the last stdout line is one JSON object with ``cavi_elbo``, ``cavi_seconds``,
``mc_elbo_at_cavi``, ``mc_elbo_se``, ``svi_elbo``/``svi_seconds`` per guide, ``time_to_target``,
``speed_ratio`` and the ELBO-versus-time ``traces``.
"""

from __future__ import annotations

import json
import sys

import jax

from gcmfa.commands.inputs import load_data, validate_structure_args
from gcmfa.errors import InputError
from gcmfa.experiments.inference_compare import compare, public
from gcmfa.inference.fit import FitOptions, fit_vbgcmfa
from gcmfa.inference.guides import GUIDES
from gcmfa.inference.initialise import METHODS as INIT_METHODS
from gcmfa.models.types import GCMFAConfig


def add_parser(subparsers) -> None:
    p = subparsers.add_parser("compare", help="CAVI vs NumPyro SVI (both guides): bounds and time")
    p.add_argument("data", metavar="DATA", help=".npy / .npz (X or pose) / .csv of shape (N, D)")
    p.add_argument("--components", type=int, default=None, metavar="S")
    p.add_argument("--latent-dim", type=int, default=None, metavar="d")
    p.add_argument("--steps", type=int, default=2000, metavar="N", help="SVI steps (default 2000)")
    p.add_argument("--lr", type=float, default=0.01, help="Adam step size (default 0.01)")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--init", default="pca", choices=INIT_METHODS)
    p.add_argument("--max-iter", type=int, default=500, help="CAVI sweeps (default 500)")
    p.add_argument("--tol", type=float, default=1e-6, help="CAVI relative change of F to stop")
    p.add_argument("--particles", type=int, default=50, help="particles per MC ELBO estimate")
    p.add_argument(
        "--guides", default="meanfield,autonormal", help="comma-separated SVI guides to run"
    )
    p.add_argument("--json", action="store_true", help="print the JSON result as the last line")
    p.set_defaults(func=run)


def _validate(args) -> list[str]:
    validate_structure_args(args, ("components", "latent_dim", "steps", "max_iter", "particles"))
    if not args.lr > 0:
        raise InputError(f"--lr: must be positive, got {args.lr}")
    guides = [g.strip() for g in args.guides.split(",") if g.strip()]
    bad = [g for g in guides if g not in GUIDES]
    if bad or not guides:
        raise InputError(f"--guides: choose from {', '.join(GUIDES)} (got {args.guides!r})")
    return guides


def run(args) -> int:
    guides = _validate(args)
    x, _ = load_data(args.data)
    jax.config.update("jax_enable_x64", True)  # bound comparisons in float64
    if args.components is None:
        print("choosing the structure by CAVI model selection ...", file=sys.stderr)
        options = FitOptions(init=args.init, seed=args.seed, dtype=jax.numpy.float64)
        chosen = fit_vbgcmfa(x, options)
        config = GCMFAConfig(
            int(chosen.summary["num_components"]), int(chosen.summary["latent_dim"]), x.shape[1]
        )
    else:
        config = GCMFAConfig(args.components, args.latent_dim, x.shape[1])
    result = public(
        compare(
            x,
            config,
            steps=args.steps,
            lr=args.lr,
            seed=args.seed,
            init=args.init,
            max_iter=args.max_iter,
            tol=args.tol,
            num_particles=args.particles,
            guides=tuple(guides),
        )
    )
    result["data"] = str(args.data)
    if args.json:
        print(json.dumps(result))
    else:
        print(
            f"S={result['num_components']} d={result['latent_dim']} N={result['num_data']}\n"
            f"CAVI   F = {result['cavi_elbo']:.4f} in {result['cavi_seconds']:.2f} s "
            f"({result['cavi_sweeps']} sweeps); MC ELBO of the meanfield guide at CAVI = "
            f"{result['mc_elbo_at_cavi']:.4f} +- {result['mc_elbo_se']:.4f}"
        )
        for g in guides:
            ratio = result["speed_ratio"][g]
            print(
                f"SVI[{g}] ELBO = {result['svi_elbo'][g]:.4f} +- {result['svi_elbo_se'][g]:.4f} "
                f"in {result['svi_seconds'][g]:.2f} s ({result['svi_steps']} steps); time to "
                f"{result['target_elbo']:.4f}: "
                + (f"{ratio:.1f}x CAVI's" if ratio is not None else "not reached")
            )
    return 0
