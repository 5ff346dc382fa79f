"""Choosing the Table 6 model capacity per action on validation clips (not the Table 6 clips).

For each action and each capacity of :data:`gcmfa.experiments.table6.CAPACITIES`: fit the model
as Table 6 does (:func:`gcmfa.experiments.table6._fit_action`) with the validation clip held
out as well as the Table 6 clip, render the validation clip (realistic noise, 3 cameras), and
measure

* the *round trip* of its true poses, f_g->x(f_x->g(pose)) (Eqs. 6-7), in mm over the 15 markers
  with the true root: how well the model covers the clip, a floor for any latent-space tracker;
* the MHT error (default :class:`~gcmfa.tracking.filters.mht.MHTConfig`, started from the true state as
  in Table 6), mean over ``trials`` tracker seeds, and seconds per frame.

The capacity with the lower MHT error is ``chosen``; ``table6.CAPACITY`` holds the choices.

Validation clips (:data:`VALIDATION_CLIPS`), other trials of the training subjects as Table 6's
protocol: walk CMU 08_10 (a registry test clip of a training subject that Table 6 does not
track; 07_12, the other one, is a brisk walk whose round trip was 138 mm with every model),
jog CMU 09_09 and throw_catch HDM05 dg_009 and gesture HDM05 mm_012 (training trials, held out
of these fits only), box CMU 02_05 from frame 200 of the test part (Table 6 tracks its first
200 frames; box has one training clip).
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np

from gcmfa.atomic import atomic_file
from gcmfa.errors import InputError
from gcmfa.experiments.latent_floor import round_trip_mm
from gcmfa.experiments.table6 import (
    CAPACITIES,
    _fit_action,
    _render_test,
    _settings,
    choose_test_clip,
    summarise_trials,
)
from gcmfa.experiments.table6_report import ours
from gcmfa.tracking.evaluate import evaluate_result
from gcmfa.tracking.mocap.datasets import all_clips
from gcmfa.tracking.observe.sequence import open_sequence, read_groundtruth
from gcmfa.tracking.track import load_observations, sequence_skeleton, track_sequence

# action -> (clip id, first frame at 60 Hz, training clip ids to hold out of the fit)
VALIDATION_CLIPS = {
    "walk": ("cmu_daz/08_10", 0, ()),
    "jog": ("cmu_daz/09_09", 0, ("cmu_daz/09_09",)),
    "throw_catch": ("hdm05/HDM_dg_throwBasketball_009", 0, ("hdm05/HDM_dg_throwBasketball_009",)),
    "gesture": (
        "hdm05/HDM_mm_rotateArmsBothBackward1Reps_012",
        0,
        ("hdm05/HDM_mm_rotateArmsBothBackward1Reps_012",),
    ),
    "box": ("cmu_asf/02_05[1300:]", 200, ()),
}


def run_validation(
    out_dir, actions=None, frames: int = 100, trials: int = 2, seed: int = 0, progress=True
) -> dict:
    """Fit every capacity per action, track its validation clip; write ``validation.json``.

    Returns:
      ``{"settings": ..., "actions": {action: {"clip", "capacities": {name: {"num_components",
      "latent_dim", "fit_seconds", "round_trip_mm", "mht_mm" (per trial), "mean_mm",
      "seconds_per_frame"}}, "chosen"}}}``; the MHT is ours of the tracker registry.
    """
    acts = tuple(actions or VALIDATION_CLIPS)
    unknown = sorted(set(acts) - set(VALIDATION_CLIPS))
    if unknown:  # before minutes of fitting, and before any folder is made
        raise InputError(f"unknown action(s) {unknown}; known: {sorted(VALIDATION_CLIPS)}")
    if int(frames) < 1 or int(trials) < 1:
        raise InputError(f"frames and trials must be >= 1, got {frames} and {trials}")
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    base = _settings(quick=False)
    result = {
        "settings": dict(frames=frames, trials=trials, seed=seed, capacities=CAPACITIES),
        "actions": {},
    }
    clips = all_clips()
    for action in acts:
        clip_id, start, extra = VALIDATION_CLIPS[action]
        held = tuple(choose_test_clip(action)[2]) + tuple(extra)
        seq = _render_test(action, clips[clip_id], out, frames, seed, start=start)
        gt = read_groundtruth(open_sequence(seq))
        obs = load_observations(open_sequence(seq), seed=seed)
        entry = {"clip": clip_id, "first_frame": start, "held_out": list(held), "capacities": {}}
        for name, cap in CAPACITIES.items():
            params, prior, model_path, t5 = _fit_action(
                action, out / name, {**base, **cap}, seed, held
            )
            cover = round_trip_mm(
                params, gt["pose"], gt["heading"], gt["pelvis"], sequence_skeleton(gt)
            )
            runs = []
            for trial in range(trials):
                res = track_sequence(
                    params,
                    seq,
                    ours(),
                    prior,
                    model_path=model_path,
                    seed=seed + trial,
                    init_from_groundtruth=True,
                    observations=obs,
                )
                runs.append((res, evaluate_result(res, gt)))
            m = summarise_trials(runs)  # Table 6's summary: mean of trial means, median s/frame
            errs = m["trial_mean_mm"]
            entry["capacities"][name] = {
                "num_components": t5["num_components"],
                "latent_dim": t5["latent_dim"],
                "fit_seconds": t5["fit_seconds"],  # the fit alone, as Table 5 reports it
                "round_trip_mm": cover,
                "mht_mm": errs,
                "mean_mm": m["mean_mm"],
                "seconds_per_frame": m["seconds_per_frame"],
            }
            if progress:
                e = entry["capacities"][name]
                print(
                    f"{action} {name}: S={e['num_components']} d={e['latent_dim']} round trip "
                    f"{cover:.1f} mm, MHT {e['mean_mm']:.1f} mm {np.round(errs, 1).tolist()}, "
                    f"{e['seconds_per_frame']:.3f} s/frame",
                    flush=True,
                )
        caps = entry["capacities"]
        entry["chosen"] = min(caps, key=lambda k: caps[k]["mean_mm"])
        result["actions"][action] = entry
        with atomic_file(out / "validation.json") as tmp:
            tmp.write_text(json.dumps(result, indent=1))
    return result


def format_validation(result: dict) -> str:
    """The validation table as markdown."""
    lines = [
        "| action (validation clip) | capacity | S | d | round trip mm | MHT mm (trials) | s/frame "
        "| chosen |",
        "|" + "---|" * 8,
    ]
    for a, e in result["actions"].items():
        for name, c in e["capacities"].items():
            trials = ", ".join(f"{v:.1f}" for v in c["mht_mm"])
            lines.append(
                f"| {a} ({e['clip']}, from frame {e['first_frame']}) | {name} | "
                f"{c['num_components']} | {c['latent_dim']} | {c['round_trip_mm']:.1f} | "
                f"{c['mean_mm']:.1f} ({trials}) | {c['seconds_per_frame']:.3f} | "
                f"{'yes' if e['chosen'] == name else ''} |"
            )
    return "\n".join(lines)
