"""Model selection on fresh data: the selection panel (:mod:`gcmfa.experiments.selection_panel`).

    python bench/selection_panel.py --half dev --out bench/results/selection_panel/dev.json
    python bench/selection_panel.py --half heldout --out bench/results/selection_panel/heldout.json

Settings are chosen on ``--half dev`` only; ``--half heldout`` is what is reported. The JSON holds
the provenance (commit, packages, machine, load), every case's result and the rates per method
(:func:`~gcmfa.experiments.selection_panel.summarise`). It is rewritten after every case, so an
interrupted run keeps what it finished; ``--resume`` skips the cases already in ``--out``.
``--report HALF FILE...`` prints the markdown table of the README from result files (one file
per method may be given). ``--set NAME=VALUE`` passes a :class:`~gcmfa.inference.fit.FitOptions` or
:class:`~gcmfa.inference.selection.SearchConfig` field to every fit (a
development setting; the file records it).
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

from tqdm import tqdm

from gcmfa.atomic import atomic_file
from gcmfa.experiments.provenance import load_now, provenance
from gcmfa.experiments.selection_panel import HALVES, panel, run_case, summarise


def _setting(text: str) -> tuple[str, object]:
    name, _, value = text.partition("=")
    try:
        return name, json.loads(value)
    except json.JSONDecodeError:
        return name, value


ROWS = (
    ("S-curves within 1.3x the floor on every coordinate", "scurve_within_1.3_floor", "share"),
    ("S-curves: worst coordinate's ratio to the floor, median", "scurve_max_ratio_median", "num"),
    ("GCMFAs with S exact", "gcmfa_s_exact", "share"),
    ("GCMFAs with every component's d exact", "gcmfa_dims_exact", "share"),
    ("GCMFAs: adjusted Rand index, mean", "gcmfa_ari_mean", "num"),
    ("GCMFAs with ARI >= 0.95", "gcmfa_ari_ge_0.95", "share"),
    ("cases with held-out log-likelihood >= the BIC-chosen GMM's", "heldout_loglik_ge_gmm_bic", "frac"),
    ("seconds per fit, mean", "seconds_mean", "num"),
)


def report(paths: list[Path], half: str) -> str:
    """A markdown table of the rates of every method in the result files ``paths`` (one ``half``).

    Files are merged by method and case name; a later file's case replaces an earlier one's (a
    rerun of some cases, e.g. ``heldout_vbgcmfa_scurve.json`` after ``heldout_vbgcmfa.json``)."""
    cases = [r for p in paths for r in json.loads(Path(p).read_text())["cases"]]
    by_method = {}
    for r in cases:  # one file per method is allowed: merge the cases' methods by name
        for m, v in r["methods"].items():
            by_method.setdefault(m, {})[r["case"]["name"]] = {**r, "methods": {m: v}}
    rates = {m: summarise(list(rows.values()), half)[m] for m, rows in sorted(by_method.items())}
    counts = {m: (v["scurves"], v["gcmfas"]) for m, v in rates.items()}
    lines = ["| " + half + " half | " + " | ".join(f"{m} ({n[0]} + {n[1]} cases)" for m, n in
             counts.items()) + " |", "|---|" + "---|" * len(rates)]  # fmt: skip
    for label, key, kind in ROWS:
        cells = []
        for v in rates.values():
            n = {"scurve": v["scurves"], "gcmfa": v["gcmfas"]}.get(key.split("_")[0])
            n = v["scurves"] + v["gcmfas"] if n is None else n
            value = v[key]
            if value is None:
                cells.append("")
            elif kind in ("share", "frac"):
                cells.append(f"{round(value * n)} / {n}")
            else:
                cells.append(f"{value:.2f}")
        lines.append(f"| {label} | " + " | ".join(cells) + " |")
    return "\n".join(lines)


def main(argv=None) -> int:
    if argv is None:
        argv = sys.argv[1:]
    if argv and argv[0] == "--report":  # python bench/selection_panel.py --report HALF FILE...
        print(report([Path(f) for f in argv[2:]], argv[1]))
        return 0
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--half", choices=[*HALVES, "all"], required=True)
    p.add_argument("--out", required=True, type=Path)
    p.add_argument("--kinds", nargs="+", default=["scurve", "gcmfa"], choices=["scurve", "gcmfa"])
    p.add_argument("--methods", nargs="+", default=["vbgcmfa", "post-coordination"])
    p.add_argument("--limit", type=int, default=None, help="the first LIMIT cases of each kind")
    p.add_argument("--set", dest="settings", action="append", default=[], type=_setting,
                   metavar="NAME=VALUE", help="a FitOptions field for every fit")  # fmt: skip
    p.add_argument("--resume", action="store_true")
    args = p.parse_args(argv)

    cases = [c for c in panel() if args.half in ("all", c.half) and c.kind in args.kinds]
    if args.limit is not None:
        cases = [c for k in args.kinds for c in [c for c in cases if c.kind == k][: args.limit]]
    settings = dict(args.settings)
    results, resumed = [], []
    head = {"provenance": provenance(), "half": args.half, "methods": args.methods,
            "settings": settings, "command": " ".join(["python", *sys.argv])}  # fmt: skip
    if args.resume and args.out.exists():
        old = json.loads(args.out.read_text())
        results, resumed = old["cases"], [*old.get("resumed", []), head["provenance"]]
        head = {k: old[k] for k in head}  # the first run's provenance and command
    done = {r["case"]["name"] for r in results}

    def write():
        out = {**head, "resumed": resumed, "load_at_end": load_now(),
               "summary": {h or "all": summarise(results, h) for h in (*HALVES, None)},
               "cases": results}  # fmt: skip
        with atomic_file(args.out) as tmp:
            tmp.write_text(json.dumps(out, indent=1))

    args.out.parent.mkdir(parents=True, exist_ok=True)
    for case in tqdm([c for c in cases if c.name not in done], desc="panel"):
        results.append(run_case(case, methods=args.methods, **settings))
        write()
    write()  # a resumed run with nothing left re-summarises with the current code
    print(json.dumps(summarise(results), indent=1))
    return 0


if __name__ == "__main__":
    sys.exit(main())
