"""``gcmfa evaluate RESULT SEQ``: HumanEva 3D error (mm) of a tracking result, per frame and overall."""

from __future__ import annotations

import json

from gcmfa.errors import InputError
from gcmfa.tracking.evaluate import error_summary, evaluate_result, load_result
from gcmfa.tracking.observe.sequence import read_groundtruth


def add_parser(subparsers) -> None:
    p = subparsers.add_parser(
        "evaluate",
        help="3D marker error (mm) of a tracking result against a sequence's ground truth",
        description=(
            "HumanEva error.m: per frame, the mean over the 15 markers of the Euclidean distance "
            "(mm) between RESULT's markers and SEQ/groundtruth.npz; overall mean and sd."
        ),
    )
    p.add_argument("result", metavar="RESULT", help="result .npz written by `gcmfa track`")
    p.add_argument("seq", metavar="SEQ", help="sequence folder with groundtruth.npz")
    p.add_argument("--seed", type=int, default=0, help="unused (no randomness); for uniformity")
    p.add_argument("--json", action="store_true", help="print one JSON object as the last line")
    p.set_defaults(func=run)


def run(args) -> int:
    result = load_result(args.result)
    gt = read_groundtruth(args.seq)
    if gt is None:
        raise InputError(f"{args.seq}: no groundtruth.npz to evaluate against")
    err = evaluate_result(result, gt, source=str(args.result))
    summary = error_summary(err)
    if args.json:
        print(json.dumps(summary))
    else:
        print(f"{len(summary['frames'])} frames: mean {err.mean_mm:.2f} mm, sd {err.sd_mm:.2f} mm")
    return 0
