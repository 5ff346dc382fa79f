"""``gcmfa demo``: the whole pipeline end to end on the shipped motion capture.

Stages (each writes into ``--out``):

1. **data**: load every action's train/test split from ``data/``, print a summary per action and
   export the pose vectors (``data/<action>_<split>.npz``, the ``gcmfa data export`` format).
2. **scurve**: the S-curve experiment of Sect. 5.3 (Table 4, Fig. 3): ours vs post-coordination.
3. **tracking**: per action, fit the model on the training split (Table 5: S and d), render held-out
   test clips as noisy multi-view silhouettes, track them with the MHT, the APF and the GPLVM-PF, and
   evaluate in mm (Table 6, Fig. 4, overlays like Figs. 5-9).

The default is the quick mode (a few minutes on 2 CPU cores: fewer actions, frames and particles);
``--full`` runs every action at full size. ``--stages`` picks a subset.
"""

from __future__ import annotations

import json
import sys
import time
from pathlib import Path

import numpy as np

from gcmfa.atomic import check_output_dir, mark_output_dir
from gcmfa.commands.data import export_action
from gcmfa.commands.inputs import check_seed
from gcmfa.errors import InputError
from gcmfa.experiments import scurve
from gcmfa.experiments.table6 import format_tables, run_table6
from gcmfa.tracking.mocap.datasets import ACTIONS, registry

STAGES = ("data", "scurve", "tracking")


def add_parser(subparsers) -> None:
    p = subparsers.add_parser(
        "demo",
        help="run the pipeline end to end on the shipped data",
        description=__doc__.split("\n\n")[0],
    )
    p.add_argument("--out", default="demo_out", help="output folder (default: demo_out)")
    p.add_argument(
        "--force", action="store_true", help="write over an earlier demo output in --out"
    )
    mode = p.add_mutually_exclusive_group()
    mode.add_argument("--quick", action="store_true", default=True, help="quick mode (default)")
    mode.add_argument("--full", action="store_true", help="every action at full size")
    p.add_argument("--stages", default=",".join(STAGES), help=f"comma list from {STAGES}")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--json", action="store_true", help="print a JSON summary as the last line")
    p.set_defaults(func=run)


def _stage_data(out: Path, quick: bool) -> dict:
    summary = {}
    reg = registry()
    print(f"{'action':<12} {'split':<6} {'clips':>5} {'frames':>7}  stand-in note", flush=True)
    for action in ACTIONS:
        for split in ("train", "test"):
            path = out / "data" / f"{action}_{split}.npz"
            arrays = export_action(action, split, path)
            frames, clips = int(arrays["pose"].shape[0]), int(len(np.unique(arrays["clip_index"])))
            summary[f"{action}/{split}"] = {"clips": clips, "frames": frames, "file": str(path)}
            note = reg[action].note if split == "train" else ""
            print(f"{action:<12} {split:<6} {clips:>5} {frames:>7}  {note}", flush=True)
    return summary


def _stage_scurve(out: Path, quick: bool, seed: int) -> dict:
    # The S-curve's noise is isotropic by construction; a diagonal Psi would absorb the
    # axis-aligned height coordinate (see gcmfa.experiments.scurve).
    result = scurve.run(out / "scurve", quick=quick, noise_model="isotropic")
    print(scurve.format_table(result["table"]), flush=True)
    return {"table": result["table"], "figures": result["figures"]}


def _stage_tracking(out: Path, quick: bool, seed: int) -> dict:
    result = run_table6(out / "tracking", quick=quick, seed=seed)
    print(format_tables(result), flush=True)
    return result


def run(args) -> int:
    stages = [s.strip() for s in args.stages.split(",") if s.strip()]
    unknown = [s for s in stages if s not in STAGES]
    if unknown:
        raise InputError(f"--stages: unknown stage(s) {', '.join(unknown)} (choose from {STAGES})")
    if not stages:
        raise InputError(f"--stages: no stage given (choose from {STAGES})")
    check_seed(args.seed)
    quick = not args.full
    out = mark_output_dir(check_output_dir(args.out, command="demo", force=args.force), "demo")
    summary = {"mode": "quick" if quick else "full", "out": str(out), "stages": {}}
    for stage in stages:
        t0 = time.perf_counter()
        print(f"\n== gcmfa demo: {stage} ==", flush=True)
        if stage == "data":
            result = _stage_data(out, quick)
        elif stage == "scurve":
            result = _stage_scurve(out, quick, args.seed)
        else:
            result = _stage_tracking(out, quick, args.seed)
        seconds = time.perf_counter() - t0
        summary["stages"][stage] = {"seconds": round(seconds, 2), "result": result}
        print(f"[{stage}: {seconds:.1f} s]", file=sys.stderr, flush=True)
    (out / "demo_summary.json").write_text(json.dumps(summary, indent=1, default=str))
    print(f"\nwrote {out}/ (tables, figures, demo_summary.json)")
    if args.json:
        print(json.dumps(summary, default=str))
    return 0
