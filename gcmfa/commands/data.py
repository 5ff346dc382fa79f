"""``gcmfa data list`` and ``gcmfa data export``: the shipped mocap as pose vectors.

``gcmfa data export ACTION --split train|test --out FILE.npz`` and
``gcmfa data export FILE.bvh|FILE.amc|FILE.txt [--asf FILE.asf] --out FILE.npz`` write
``pose`` (N, D), ``heading`` (N,), ``pelvis`` (N, 3) mm, ``markers`` (N, 15, 3) mm,
``marker_names``, ``joint_names``, ``pose_layout`` (JSON text), ``clip_index`` (N,), ``clip_ids``,
``fps`` (C,) and the per-clip skeletons ``skeleton_body_offsets`` (C, 15, 3),
``skeleton_hinge_axes`` (C, 15, 3), ``skeleton_point_offsets`` (C, 22, 3); plain arrays and
strings only (``np.load(..., allow_pickle=False)`` reads them).
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import numpy as np

from gcmfa.atomic import atomic_file, check_output_file
from gcmfa.commands.inputs import check_seed
from gcmfa.errors import InputError
from gcmfa.tracking.mocap import datasets, poses
from gcmfa.tracking.mocap.formats import MOCAP_SUFFIXES
from gcmfa.tracking.mocap.skeleton import JOINT_NAMES, MARKER_NAMES, pose_layout_json


def add_parser(subparsers) -> None:
    p = subparsers.add_parser("data", help="list and export the shipped motion capture")
    sub = p.add_subparsers(dest="data_command", metavar="SUBCOMMAND")
    p.set_defaults(func=lambda args: (p.print_help(), 2)[1])

    pl = sub.add_parser("list", help="actions, clips, frames and split")
    pl.add_argument("--json", action="store_true", help="print one JSON object")
    pl.set_defaults(func=run_list)

    pe = sub.add_parser("export", help="export an action's split or a mocap file to .npz")
    pe.add_argument(
        "source", help="an action (walk, jog, throw_catch, gesture, box) or a mocap file"
    )
    pe.add_argument("--split", choices=("train", "test"), help="split (for an action)")
    pe.add_argument("--asf", help="the ASF skeleton of an AMC file")
    pe.add_argument("--out", required=True, help="output .npz file")
    pe.add_argument("--force", action="store_true", help="replace the output file if it exists")
    pe.add_argument("--heading-in-pose", action="store_true",
                    help="put the heading into x (full root exp-map, as the paper)")  # fmt: skip
    pe.add_argument("--native-rate", action="store_true", help="do not resample to 60 Hz")
    pe.add_argument("--json", action="store_true", help="print one JSON summary")
    pe.add_argument("--seed", type=int, default=0, help="unused (no randomness)")
    pe.set_defaults(func=run_export)


def run_list(args: argparse.Namespace) -> int:
    out = {"data_root": str(datasets.data_root()), "fps": datasets.TARGET_FPS, "actions": {}}
    for name, spec in datasets.registry().items():
        entry = {"note": spec.note}
        for split in ("train", "test"):
            clips = []
            for c in getattr(spec, split):
                frames = datasets.clip_num_frames(c.clip_id)
                clips.append({"clip": c.clip_id, "frames": frames, "source": c.source,
                              "subject": c.subject, "description": c.description})  # fmt: skip
            entry[split] = {"clips": clips, "frames": sum(c["frames"] for c in clips)}
        out["actions"][name] = entry
    if args.json:
        print(json.dumps(out))
        return 0
    print(f"data: {out['data_root']} (frames at {out['fps']:g} Hz)")
    for name, entry in out["actions"].items():
        tr, te = entry["train"], entry["test"]
        print(f"\n{name}: train {len(tr['clips'])} clips / {tr['frames']} frames, "
              f"test {len(te['clips'])} clips / {te['frames']} frames")  # fmt: skip
        print(f"  note: {entry['note']}")
        for split in ("train", "test"):
            for c in entry[split]["clips"]:
                print(f"  {split:5s} {c['clip']:45s} {c['frames']:5d}  {c['source']:8s} "
                      f"{c['subject']:10s} {c['description']}")  # fmt: skip
    return 0


def _check_finite(data, where):
    for k in ("pose", "heading", "pelvis", "markers"):
        a = getattr(data, k)
        if not np.all(np.isfinite(a)):
            raise InputError(f"{where}: non-finite values in {k}")


def run_export(args: argparse.Namespace) -> int:
    check_seed(args.seed)
    out = Path(args.out)
    if out.suffix.lower() != ".npz":
        raise InputError(f"{out}: --out must end in .npz")
    check_output_file(out, force=args.force)
    src = args.source
    target = None if args.native_rate else datasets.TARGET_FPS
    if src in datasets.ACTIONS:
        if args.split is None:
            raise InputError(f"{src}: an action needs --split train|test")
        if args.asf:
            raise InputError("--asf: only for an AMC file")
        if args.native_rate:
            clips = datasets.action_clips(src, args.split)
            motions = [datasets.load_clip(c.clip_id, target_fps=None) for c in clips]
            data = datasets.motions_to_data(motions, [c.clip_id for c in clips],
                                            args.heading_in_pose)  # fmt: skip
        else:
            data = datasets.load_action(src, args.split, heading_in_pose=args.heading_in_pose)
    elif Path(src).suffix.lower() in MOCAP_SUFFIXES or Path(src).exists():
        if args.split is not None:
            raise InputError("--split: only for an action")
        motion = poses.load_file(src, asf=args.asf, target_fps=target)
        data = datasets.motions_to_data([motion], [Path(src).name], args.heading_in_pose)
    else:
        raise InputError(
            f"{src}: neither an action ({', '.join(datasets.ACTIONS)}) nor a mocap file "
            "(.bvh, .amc with --asf, DeepMimic .txt)"
        )
    _check_finite(data, src)
    arrays = export_arrays(data, args.heading_in_pose)
    with atomic_file(out) as tmp:
        np.savez(tmp, **arrays)
    summary = {
        "out": str(out),
        "source": src,
        "split": args.split,
        "frames": int(data.pose.shape[0]),
        "pose_dim": int(data.pose.shape[1]),
        "clips": len(data.clip_ids),
        "fps": sorted({float(f) for f in data.fps}),
        "heading_in_pose": bool(args.heading_in_pose),
    }
    if args.json:
        print(json.dumps(summary))
    else:
        print(f"wrote {out}: {summary['frames']} frames x {summary['pose_dim']} from "
              f"{summary['clips']} clip(s) at {summary['fps']} Hz")  # fmt: skip
    return 0


def export_arrays(data, heading_in_pose: bool = False) -> dict:
    """The arrays of a ``gcmfa data export`` file for an :class:`~gcmfa.tracking.mocap.datasets.ActionData`."""
    return {
        "pose": data.pose,
        "heading": data.heading,
        "pelvis": data.pelvis,
        "markers": data.markers,
        "marker_names": np.asarray(MARKER_NAMES),
        "joint_names": np.asarray(JOINT_NAMES),
        "pose_layout": np.asarray(json.dumps(pose_layout_json(heading_in_pose))),
        "heading_in_pose": np.asarray(bool(heading_in_pose)),
        "clip_index": data.clip_index,
        "clip_ids": np.asarray(data.clip_ids),
        "fps": data.fps,
        **datasets.stack_skeletons(data.skeletons),
    }


def export_action(action: str, split: str, path, heading_in_pose: bool = False) -> dict:
    """Export an action's split to ``path`` (atomically) in the ``gcmfa data export`` format."""
    data = datasets.load_action(action, split, heading_in_pose=heading_in_pose)
    _check_finite(data, f"{action}/{split}")
    arrays = export_arrays(data, heading_in_pose)
    with atomic_file(path) as tmp:
        np.savez(tmp, **arrays)
    return arrays
