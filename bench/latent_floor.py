"""The floor of a latent-space tracker on each Table 6 clip: round trip and best latent point (mm).

Usage: python bench/latent_floor.py [--table6 DIR] [--models MDIR --out ODIR] [--steps N]
Reads a bench/table6.py output folder (table6.json, models/, sequences/; --models: other fits of
the same actions); writes ODIR (default DIR)/latent_floor.json, latent_floor.png (Fig. 4 with the
floor) and prints the table beside the APF's target (0.6 x its error).
"""

import argparse
import json
from pathlib import Path

from gcmfa.atomic import atomic_file
from gcmfa.errors import InputError
from gcmfa.experiments.latent_floor import floor_of_table6, format_floor
from gcmfa.experiments.table6_report import plot_fig4


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--table6", default="bench/results/table6")
    p.add_argument("--models", default=None, help="models folder (default: DIR/models)")
    p.add_argument("--out", default=None, help="output folder (default: DIR)")
    p.add_argument("--steps", type=int, default=400, help="Adam steps of the best-latent search")
    a = p.parse_args()
    try:
        if a.steps < 1:
            raise InputError(f"--steps must be >= 1, got {a.steps}")
        result = floor_of_table6(a.table6, steps=a.steps, models_dir=a.models)
    except InputError as err:  # one line and exit 2, as the CLI does
        p.error(str(err))
    out = Path(a.out or a.table6)
    with atomic_file(out / "latent_floor.json") as tmp:
        tmp.write_text(json.dumps(result, indent=1))
    floors = {k: e["best_latent_per_frame_mm"] for k, e in result["actions"].items()}
    table = json.loads((Path(a.table6) / "table6.json").read_text())
    plot_fig4(out / "latent_floor.png", table, floors)  # Fig. 4 with the floor and the target
    print(format_floor(result))


if __name__ == "__main__":
    main()
