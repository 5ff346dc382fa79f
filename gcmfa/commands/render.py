"""``gcmfa render MOCAP --out SEQ``: a multi-view silhouette sequence from motion capture.

MOCAP is a BVH file, an AMC file (with ``--asf``), a DeepMimic clip, or ``ACTION:CLIP`` from the
dataset registry (:mod:`gcmfa.tracking.mocap.datasets`; read by
:func:`gcmfa.tracking.mocap.lookup.load_motion`). The clip is resampled to 60 Hz, posed on the
capsule body model, centred in the capture area, rendered exactly in every camera (the default
3-camera rig or ``--cameras`` .cal files), corrupted with ``--noise`` and written in the layout
of :mod:`gcmfa.tracking.observe.sequence`.
"""

from __future__ import annotations

import json
import sys
from pathlib import Path

import numpy as np

from gcmfa.atomic import check_output_dir
from gcmfa.commands.inputs import check_positive, check_seed
from gcmfa.errors import InputError
from gcmfa.tracking.mocap.lookup import load_motion
from gcmfa.tracking.observe.body import check_body_variation
from gcmfa.tracking.observe.camera import default_rig, read_cal, stack_cameras
from gcmfa.tracking.observe.render import render_sequence
from gcmfa.tracking.observe.sequence import check_camera_names

NOISE_CHOICES = ("none", "light", "realistic", "heavy")


def add_parser(subparsers) -> None:
    p = subparsers.add_parser(
        "render",
        help="render a multi-view silhouette sequence (+ calibration, ground truth) from mocap",
        description=(
            "Render silhouettes of the capsule body model posed by MOCAP in calibrated cameras, "
            "corrupt them like background subtraction, and write SEQ/meta.json, "
            "SEQ/calibration/*.cal, SEQ/silhouettes/<camera>/%06d.png and SEQ/groundtruth.npz."
        ),
    )
    p.add_argument(
        "mocap",
        metavar="MOCAP",
        help="a .bvh file, an .amc file (with --asf), a DeepMimic clip, or ACTION:CLIP",
    )
    p.add_argument("--out", required=True, metavar="SEQ", help="output sequence folder")
    p.add_argument(
        "--force",
        action="store_true",
        help="replace SEQ if it is an earlier output of gcmfa render (no other folder is replaced)",
    )
    p.add_argument("--asf", default=None, help="ASF skeleton of an AMC motion")
    p.add_argument(
        "--cameras",
        nargs="+",
        default=None,
        metavar="FILE.cal",
        help=(
            "HumanEva .cal files (camera names = file stems; give MOCAP before this option); "
            "default: the 3-camera rig"
        ),
    )
    p.add_argument("--width", type=int, default=640, help="image width (default 640)")
    p.add_argument("--height", type=int, default=480, help="image height (default 480)")
    p.add_argument(
        "--noise",
        default="realistic",
        choices=NOISE_CHOICES,
        help="background-subtraction noise level (default realistic)",
    )
    p.add_argument(
        "--frames", default=None, metavar="A:B", help="frames A..B-1 (at 60 Hz) of the clip"
    )
    p.add_argument("--fps", type=float, default=60.0, help="frame rate to resample to (60)")
    p.add_argument(
        "--no-recentre",
        action="store_true",
        help="keep the clip's own world position (default: centre it in the capture area)",
    )
    p.add_argument(
        "--body-variation",
        type=float,
        default=0.0,
        metavar="SD",
        help=(
            "render a body the trackers do not know: each part's radii scaled by exp(SD z), "
            "z ~ N(0, 1) (default 0: the trackers' own capsules)"
        ),
    )
    p.add_argument("--seed", type=int, default=0, help="noise seed")
    p.add_argument("--json", action="store_true", help="print one JSON object as the last line")
    p.set_defaults(func=run)


def parse_frames(text: str | None, num_frames: int) -> tuple[int, int]:
    """``A:B`` (Python slice bounds, either may be empty or negative) -> (start, stop)."""
    if text is None:
        return 0, num_frames
    parts = text.split(":")
    if len(parts) != 2:
        raise InputError(f"--frames: expected A:B, got {text!r}")
    try:
        a = int(parts[0]) if parts[0].strip() else None
        b = int(parts[1]) if parts[1].strip() else None
    except ValueError:
        raise InputError(f"--frames: expected integers A:B, got {text!r}") from None
    start, stop, _ = slice(a, b).indices(num_frames)
    if stop <= start:
        raise InputError(f"--frames: {text!r} selects no frame of a {num_frames}-frame clip")
    return start, stop


def run(args) -> int:
    if args.width < 16 or args.height < 16:
        raise InputError("--width/--height: images must be at least 16x16 pixels")
    check_seed(args.seed)
    check_positive(args.fps, "--fps")
    try:
        check_body_variation(args.body_variation)
    except InputError as err:
        raise InputError(f"--body-variation: {err}") from None
    check_output_dir(args.out, command="render", force=args.force)
    if args.cameras:  # the calibration first: it is cheap and the mocap is not
        names = [Path(f).stem for f in args.cameras]
        if len(set(names)) != len(names):
            raise InputError("--cameras: two calibration files have the same name")
        names = check_camera_names(names, "--cameras")
        cameras = stack_cameras([read_cal(f) for f in args.cameras])
    else:
        names, cameras = default_rig(args.width, args.height)  # same views at any size
    motion, source = load_motion(args.mocap, args.asf, args.fps)
    start, stop = parse_frames(args.frames, motion.num_frames)
    meta = render_sequence(
        args.out,
        np.asarray(motion.pose)[start:stop],
        np.asarray(motion.heading)[start:stop],
        np.asarray(motion.pelvis)[start:stop],
        motion.skeleton,
        camera_names=names,
        cameras=cameras,
        width=args.width,
        height=args.height,
        fps=float(motion.fps),
        noise=args.noise,
        seed=args.seed,
        body_variation=args.body_variation,
        source=source,
        recentre=not args.no_recentre,
        first_frame=start,
        progress=sys.stderr.isatty(),
        force=args.force,
    )
    summary = {
        "out": str(args.out),
        "source": source,
        "frames": meta["frames"],
        "first_frame": start,
        "cameras": meta["cameras"],
        "width": meta["width"],
        "height": meta["height"],
        "fps": meta["fps"],
        "noise": meta["noise"],
        "body_variation": meta["body_variation"],
        "dropped": meta["dropped"],
        "frames_partly_out_of_view": meta["frames_partly_out_of_view"],
        "seed": args.seed,
    }
    if args.json:
        print(json.dumps(summary))
    else:
        print(
            f"rendered {meta['frames']} frames x {len(meta['cameras'])} cameras "
            f"({meta['noise']} noise, {meta['dropped']} dropped) to {args.out}"
        )
    return 0
