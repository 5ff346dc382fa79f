"""Table 6 / Table 5 / Fig. 4 analogue: MHT vs APF vs GPLVM-PF on rendered held-out mocap.

Usage: python bench/table6.py [--quick] [--out DIR] [--seed N] [--trials R] [--frames T]
                              [--actions a,b] [--mht JSON] [--body-variation SD]
                              [--noise none|light|realistic|heavy]
Writes DIR/table6.{json,md}, DIR/fig4_error.png, overlays; the default DIR's JSON is also copied to
bench/results/table6.json (an ablation or a variant in another DIR leaves that copy alone).
"""

import argparse
import json
import shutil
from pathlib import Path

from gcmfa.errors import InputError
from gcmfa.experiments.table6 import run_table6
from gcmfa.experiments.table6_report import format_tables

DEFAULT_OUT = "bench/results/table6"


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--quick", action="store_true")
    p.add_argument("--out", default=DEFAULT_OUT)
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--trials", type=int, default=1, help="tracker seeds per method (>= 1)")
    p.add_argument(
        "--mht",
        type=json.loads,
        default=None,
        help="MHTConfig overrides as JSON, e.g. '{\"cluster_weight\": 0}' (an ablation)",
    )
    p.add_argument("--frames", type=int, default=None)
    p.add_argument(
        "--body-variation",
        type=float,
        default=0.0,
        help="render from a body whose part radii differ by exp(SD z) from the trackers'",
    )
    p.add_argument(
        "--noise",
        default="realistic",
        help="silhouette noise level of the rendered test clips (the table's: realistic)",
    )
    p.add_argument("--actions", default=None, help="comma list (default: all)")
    p.add_argument("--init", default="groundtruth", choices=["groundtruth", "silhouettes"])
    a = p.parse_args()
    actions = a.actions.split(",") if a.actions else None
    try:
        result = run_table6(
            a.out,
            quick=a.quick,
            seed=a.seed,
            actions=actions,
            frames=a.frames,
            init=a.init,
            trials=a.trials,
            mht=a.mht,
            body_variation=a.body_variation,
            noise=a.noise,
        )
    except InputError as err:  # one line and exit 2, as the CLI does
        p.error(str(err))
    print(format_tables(result))
    if Path(a.out).resolve() == Path(DEFAULT_OUT).resolve() and not a.quick:
        shutil.copyfile(Path(a.out) / "table6.json", Path("bench/results/table6.json"))
    print(json.dumps({a_: e["targets"] for a_, e in result["actions"].items()}))


if __name__ == "__main__":
    main()
