"""``gcmfa evaluate RESULT SEQ``: HumanEva 3D error (mm) of a tracking result, per frame and overall.

RESULT is read and checked by :func:`gcmfa.tracking.evaluate.load_result`; SEQ is opened and
checked whole (:func:`gcmfa.tracking.observe.sequence.open_sequence`) when it has a ``meta.json``,
and a folder holding only ``groundtruth.npz`` is accepted too. A result whose frames have no
ground-truth marker at all (every one NaN: HumanEva's disabled markers) is refused, not scored NaN.
"""

from __future__ import annotations

import json
import os
from pathlib import Path

import numpy as np

from gcmfa.commands.inputs import check_seed
from gcmfa.errors import InputError
from gcmfa.tracking.evaluate import error_summary, evaluate_result, load_result
from gcmfa.tracking.observe.sequence import open_sequence, read_groundtruth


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
    check_seed(args.seed)
    result = load_result(args.result)
    seq = Path(args.seq)
    if not seq.is_dir():
        raise InputError(f"{seq}: not a sequence folder")
    # a sequence folder is checked whole; a folder with only groundtruth.npz is evaluated too
    gt = read_groundtruth(open_sequence(seq) if os.path.lexists(seq / "meta.json") else seq)
    if gt is None:
        raise InputError(f"{args.seq}: no groundtruth.npz to evaluate against")
    err = evaluate_result(result, gt, source=str(args.result))
    if not np.isfinite(err.mean_mm):
        raise InputError(
            f"{seq / 'groundtruth.npz'}: no marker in the frames of {args.result} (all NaN)"
        )
    summary = error_summary(err)
    if args.json:
        print(json.dumps(summary))
    else:
        print(f"{len(summary['frames'])} frames: mean {err.mean_mm:.2f} mm, sd {err.sd_mm:.2f} mm")
    return 0
