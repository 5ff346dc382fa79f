"""S-curve reconstruction, VBGCMFA vs post-coordination (paper Sect. 5.3, Table 4, Fig. 3).

    python bench/scurve.py [--quick] [--seeds 0 1 2 3 4] [--generators roweis sklearn]
                           [--noise-model diagonal|isotropic] [--restarts R] [--out bench/results]
    python bench/scurve.py --format bench/results/scurve_isotropic/scurve.json

Writes ``<out>/scurve[_<noise-model>].json`` and ``scurve_<generator>.png`` (see
:mod:`gcmfa.experiments.scurve`). Bounds are compared in float64 (x64 enabled here).
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

import jax

jax.config.update("jax_enable_x64", True)

from gcmfa.experiments import scurve  # noqa: E402


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--quick", action="store_true", help="one seed, one generator, short fits")
    p.add_argument("--short-fits", action="store_true", help="short fits on every seed")
    p.add_argument("--seeds", type=int, nargs="+", default=[0, 1, 2, 3, 4])
    p.add_argument("--generators", nargs="+", default=list(scurve.GENERATORS))
    p.add_argument("--noise-model", default="diagonal", choices=["diagonal", "isotropic"])
    p.add_argument("--max-components", type=int, default=16)
    p.add_argument("--max-latent-dim", type=int, default=3)
    p.add_argument(
        "--restarts", type=int, default=1, help="fits per method, the highest bound is kept"
    )
    p.add_argument("--out", default=str(Path(__file__).parent / "results"))
    p.add_argument("--format", metavar="JSON", help="print the Table 4 analogues of a result file")
    args = p.parse_args(argv)
    if args.format:
        table = json.loads(Path(args.format).read_text())["table"]
        for kind in ("vs_clean", "vs_noisy"):
            print(f"reconstruction {kind.replace('_', ' ')} points\n")
            print(scurve.format_table(table, kind) + "\n")
        return 0
    out = Path(args.out) / f"scurve_{args.noise_model}"

    def progress(res):
        for m, r in res["methods"].items():
            print(
                f"{res['generator']} seed {res['seed']} {m}: S={r['num_components']} "
                f"d={r['latent_dim']} rmse_vs_clean={[round(v, 4) for v in r['vs_clean']['rmse']]} "
                f"floor={[round(v, 4) for v in res['floor']['vs_clean']]} {r['seconds']:.1f}s",
                file=sys.stderr,
                flush=True,
            )

    result = scurve.run(
        out,
        generators=tuple(args.generators),
        seeds=tuple(args.seeds),
        quick=args.quick,
        short_fits=args.short_fits,
        noise=0.06,
        noise_model=args.noise_model,
        max_components=args.max_components,
        max_latent_dim=args.max_latent_dim,
        restarts=args.restarts,
        progress=progress,
    )
    print(json.dumps({"out": str(out / "scurve.json"), "table": result["table"]}))
    return 0


if __name__ == "__main__":
    sys.exit(main())
