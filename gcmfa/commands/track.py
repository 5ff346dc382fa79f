"""``gcmfa track MODEL SEQ --method NAME --out RESULT.npz``: track a silhouette sequence.

The methods are the trackers of :mod:`gcmfa.tracking.filters.registry`, read when the parser is
built (``mht``: the paper's MHT, the default; ``apf`` and ``gplvm``: the baselines).

Bad input is refused with one ``error:`` line before any tracking work: the flags and the output
path, the model (:func:`gcmfa.inference.io.load_model`), the sequence folder as a whole
(:func:`gcmfa.tracking.observe.sequence.open_sequence`, ``read_groundtruth``), ``--frames``
beyond the sequence, and the training sources or the ``MODEL.tracking.npz`` cache. A frame whose
images turn out damaged when decoded stops tracking with one line too. RESULT (and, with
``--train``, the cache) is written only after tracking, and only if every estimate is finite
(:func:`gcmfa.tracking.evaluate.check_result`, the check ``gcmfa evaluate`` reads it with).
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np

from gcmfa.atomic import atomic_file, check_output_file
from gcmfa.commands.inputs import check_seed
from gcmfa.errors import InputError
from gcmfa.inference.io import load_model
from gcmfa.tracking.evaluate import (
    RESULT_FORMAT,
    RESULT_FORMAT_VERSION,
    check_result,
    error_summary,
    evaluate_result,
)
from gcmfa.tracking.filters import registry
from gcmfa.tracking.observe.sequence import open_sequence, read_groundtruth
from gcmfa.tracking.track import (
    check_pose_dim,
    get_tracking_prior,
    track_sequence,
    tracking_prior_path,
    write_tracking_prior,
)

#: The most particles ``--particles`` may ask for (each frame scores every particle in every
#: camera; the defaults are a few hundred).
MAX_PARTICLES = 100_000


def _method_help() -> str:
    specs = [registry.get(n) for n in registry.names()]
    return "; ".join(f"{s.name}: {s.summary or s.label}" for s in specs) + " (default %(default)s)"


def _particles_help() -> str:
    specs = [registry.get(n) for n in registry.names()]
    defaults = [
        f"{s.label} {s.config_type().num_particles}"
        for s in specs
        if registry.has_particles(s.config_type)
    ]
    return f"particles of the particle filters (default: {', '.join(defaults)})"


def add_parser(subparsers) -> None:
    labels = [registry.get(n).label for n in registry.names()]
    p = subparsers.add_parser(
        "track",
        help=f"track a multi-view silhouette sequence ({', '.join(labels)})",
        description=(
            "Track SEQ (a folder written by `gcmfa render`, or real silhouettes in that layout) "
            "with the latent-space MHT of a fitted MODEL (paper Algorithm 2) or a baseline. "
            "RESULT.npz holds markers (T, 15, 3) mm, pose, pelvis, heading, seconds_per_frame. "
            "The first frame is initialised from its silhouettes unless --init-from-groundtruth."
        ),
    )
    p.add_argument("model", metavar="MODEL", help="fitted model .npz (gcmfa fit)")
    p.add_argument("seq", metavar="SEQ", help="sequence folder")
    p.add_argument(
        "--method", choices=registry.names(), default=registry.names("ours")[0], help=_method_help()
    )
    p.add_argument("--out", required=True, metavar="RESULT", help="result .npz")
    p.add_argument("--force", action="store_true", help="replace RESULT if it exists")
    p.add_argument("--seed", type=int, default=0, help="random seed (default 0)")
    p.add_argument(
        "--init-from-groundtruth",
        action="store_true",
        help="start from the first frame's ground-truth state instead of the silhouettes",
    )
    p.add_argument(
        "--train",
        nargs="+",
        metavar="DATA",
        default=None,
        help=(
            "training mocap (.bvh files, or .npz with pose [pelvis, heading]) for the root "
            "dynamics and the baselines' training poses; cached as MODEL.tracking.npz"
        ),
    )
    p.add_argument("--frames", type=int, default=None, help="track only the first N frames")
    p.add_argument("--particles", type=int, default=None, help=_particles_help())
    p.add_argument("--json", action="store_true", help="print one JSON object as the last line")
    p.set_defaults(func=run)


def run(args) -> int:
    # Everything the command reads is checked before any tracking work: flags, the output path,
    # the model, the whole sequence folder, the training sources or the prior cache. Nothing is
    # written unless tracking succeeds with finite estimates (RESULT, then MODEL.tracking.npz).
    check_seed(args.seed)
    out = check_output_file(args.out, force=args.force).resolve()
    readers = [args.model, tracking_prior_path(args.model), *(args.train or [])]
    if any(out == Path(p).resolve() for p in readers):
        raise InputError(f"{args.out}: is an input of this command (the model, its tracking "
                         "prior or a --train file); give another --out")  # fmt: skip
    if args.frames is not None and args.frames < 1:
        raise InputError("--frames: must be at least 1")
    if args.particles is not None and not 2 <= args.particles <= MAX_PARTICLES:
        raise InputError(f"--particles: must be in [2, {MAX_PARTICLES}], got {args.particles}")
    fitted = load_model(args.model)
    params = fitted.params
    check_pose_dim(params, str(args.model))
    seq = open_sequence(args.seq)
    gt = read_groundtruth(seq)
    if args.init_from_groundtruth and gt is None:
        raise InputError(f"{args.seq}: --init-from-groundtruth needs groundtruth.npz")
    if args.frames is not None and args.frames > seq.num_frames:
        raise InputError(f"--frames: {args.frames}, but {args.seq} has {seq.num_frames} frames")
    if args.train:
        check_output_file(tracking_prior_path(args.model), force=True)  # a cache: replaced
    prior = get_tracking_prior(args.model, params, args.train, write_cache=False)
    result = track_sequence(
        params,
        seq,
        args.method,
        prior,
        model_path=args.model,
        seed=args.seed,
        init_from_groundtruth=args.init_from_groundtruth,
        num_frames=args.frames,
        num_particles=args.particles,
        progress=True,
    )
    header = {
        "format": RESULT_FORMAT,
        "format_version": RESULT_FORMAT_VERSION,
        "method": args.method,
        "model": str(args.model),
        "seq": str(args.seq),
        "seed": args.seed,
        "init": "groundtruth" if args.init_from_groundtruth else "silhouettes",
    }
    arrays = {"header": np.asarray(json.dumps(header)), "method": np.asarray(args.method),
              **result._asdict()}  # fmt: skip
    try:
        check_result(arrays, f"{args.out}")
    except InputError as err:  # a diverged tracker: nothing non-finite is written
        raise InputError(f"{args.method} on {args.seq}: nothing written, {err}") from None
    with atomic_file(args.out) as tmp:
        np.savez(tmp, **arrays)
    if args.train:
        write_tracking_prior(args.model, prior, args.train)
    summary = {
        **header,
        "out": str(args.out),
        "frames": int(result.markers.shape[0]),
        "predicted_only_frames": int((~result.observed).sum()),
        "seconds_per_frame": float(result.seconds_per_frame),
    }
    if gt is not None:
        err = error_summary(evaluate_result(result, gt, str(args.out)))
        summary["mean_mm"] = err["mean_mm"]  # None where no frame has a ground-truth marker
        summary["sd_mm"] = err["sd_mm"]
    if args.json:
        print(json.dumps(summary))
    else:
        mean = summary.get("mean_mm")
        extra = f", mean error {mean:.1f} mm" if mean is not None else ""
        print(
            f"tracked {summary['frames']} frames with {args.method} "
            f"({summary['seconds_per_frame']:.3f} s/frame{extra}) -> {args.out}"
        )
    return 0
