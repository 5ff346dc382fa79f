"""``gcmfa track MODEL SEQ --method NAME --out RESULT.npz``: track a silhouette sequence.

The methods are the trackers of :mod:`gcmfa.tracking.filters.registry`, read when the parser is
built (``mht``: the paper's MHT, the default; ``apf`` and ``gplvm``: the baselines).
"""

from __future__ import annotations

import json

import numpy as np

from gcmfa.atomic import atomic_file
from gcmfa.errors import InputError
from gcmfa.inference.io import load_model
from gcmfa.tracking.evaluate import evaluate_result
from gcmfa.tracking.filters import registry
from gcmfa.tracking.observe.sequence import read_groundtruth
from gcmfa.tracking.track import check_pose_dim, get_tracking_prior, track_sequence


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
    if args.frames is not None and args.frames < 1:
        raise InputError("--frames: must be at least 1")
    if args.particles is not None and args.particles < 2:
        raise InputError("--particles: must be at least 2")
    fitted = load_model(args.model)
    params = fitted.params
    check_pose_dim(params, str(args.model))
    prior = get_tracking_prior(args.model, params, args.train)
    result = track_sequence(
        params,
        args.seq,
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
        "format": "gcmfa-track-result",
        "format_version": 1,
        "method": args.method,
        "model": str(args.model),
        "seq": str(args.seq),
        "seed": args.seed,
        "init": "groundtruth" if args.init_from_groundtruth else "silhouettes",
    }
    with atomic_file(args.out) as tmp:
        np.savez(
            tmp,
            header=np.asarray(json.dumps(header)),
            method=np.asarray(args.method),
            **result._asdict(),
        )
    summary = {
        **header,
        "out": str(args.out),
        "frames": int(result.markers.shape[0]),
        "predicted_only_frames": int((~result.observed).sum()),
        "seconds_per_frame": float(result.seconds_per_frame),
    }
    gt = read_groundtruth(args.seq)
    if gt is not None:
        err = evaluate_result(result, gt, str(args.out))
        summary["mean_mm"] = err.mean_mm
        summary["sd_mm"] = err.sd_mm
    if args.json:
        print(json.dumps(summary))
    else:
        extra = f", mean error {summary['mean_mm']:.1f} mm" if "mean_mm" in summary else ""
        print(
            f"tracked {summary['frames']} frames with {args.method} "
            f"({summary['seconds_per_frame']:.3f} s/frame{extra}) -> {args.out}"
        )
    return 0
