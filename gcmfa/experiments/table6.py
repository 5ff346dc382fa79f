"""Table 6 (3D tracking error of the MHT against the APF and the GPLVM-PF), Table 5 (S and d per
action), Fig. 4 (error against frame) and overlays like Figs. 5-9, in one run.

For each action of the dataset registry (:mod:`gcmfa.tracking.mocap.datasets`; the stand-in clips are
named in the tables):

1. fit the VBGCMFA on the action's training split with model selection
   (:func:`gcmfa.inference.fit.fit_vbgcmfa`; a subsample of the training frames, PCA
   initialisation; the capacity of each action, ``CAPACITY``, chosen on validation clips by
   :mod:`gcmfa.experiments.table6_validation`) and learn the tracking prior (root dynamics, per-frame pose change, training
   poses) from the same training clips; both are written to ``models/<action>.npz`` and
   ``models/<action>.tracking.npz``;
2. render the first frames of one held-out test clip as 3-camera silhouettes with realistic
   background-subtraction noise (:func:`gcmfa.tracking.observe.render.render_sequence`). The clip is the
   first test clip of a *training subject* where the registry has one (HumanEva's protocol, which
   the paper follows: the same subjects, other trials; walk 07_11, jog 09_11, box 02_05[1300:]);
   where the registry tests only another subject (throw_catch and gesture: HDM05 actor tr) a
   training trial of the same motion is held out of the fit and tracked instead
   (:func:`choose_test_clip`), because a test pose far from every training pose is a floor no latent
   prior can go below (measured, gesture tr_014: the best latent point for the true markers is
   74 mm from them, the nearest training pose 99 mm). The tables name the clip and the protocol;
3. track it with every tracker of :mod:`gcmfa.tracking.filters.registry` (the MHT, the APF
   (5 x 500) and the GPLVM-PF (500)), all with the same likelihood and the same start (the first
   frame's true state, as the paper initialises its trackers; the silhouette initialisation of
   ``gcmfa track`` is measured separately with ``init="silhouettes"``), each with its config of
   :func:`tracker_configs`;
4. evaluate with HumanEva's error (mean over 15 markers, mm) and time per frame (the median wall
   time of the frames after the first two, so compilation is excluded); the targets compare ours
   with each baseline (:mod:`gcmfa.experiments.table6_report`, which writes the tables and figures).

``quick`` (for ``gcmfa demo``): one action, few frames, fewer particles (the APF keeps 5 layers).
"""

from __future__ import annotations

import json
import re
import time
from dataclasses import replace
from pathlib import Path

import numpy as np

from gcmfa.atomic import atomic_file
from gcmfa.errors import InputError
from gcmfa.experiments.table6_report import (
    format_tables,
    ours,
    plot_fig4,
    save_overlay,
    targets,
)
from gcmfa.inference.fit import FitOptions, fit_vbgcmfa
from gcmfa.inference.io import save_model
from gcmfa.inference.selection import TABLE6_SEARCH
from gcmfa.tracking.evaluate import evaluate_result
from gcmfa.tracking.filters import registry
from gcmfa.tracking.filters.base import save_tracking_prior, tracking_prior_from_clips
from gcmfa.tracking.filters.mht import MHTConfig
from gcmfa.tracking.mocap.datasets import ACTIONS, action_clips, load_action, load_clip
from gcmfa.tracking.mocap.datasets import registry as clip_registry
from gcmfa.tracking.observe.body import check_body_variation
from gcmfa.tracking.observe.noise import noise_params
from gcmfa.tracking.observe.render import render_sequence
from gcmfa.tracking.observe.sequence import open_sequence, read_groundtruth
from gcmfa.tracking.track import load_observations, track_sequence

# Model capacity per action: (max components, max latent dimension, training frames), chosen
# on validation clips, not the Table 6 clips (:mod:`gcmfa.experiments.table6_validation`,
# ``python bench/table6_validation.py``, 100 frames, two tracker seeds): the capacity with the
# lowest MHT error there. The paper's Table 5 has S up to 19 and d up to 7 from 1500-3000 frames.
# Validation MHT error, small / wide / large (mm): walk 27.7 / 31.3 / 31.7, jog 48.0 / 23.7 /
# 33.0, throw_catch 71.6 / 57.5 / 50.0, gesture 110.0 / 86.5 / 94.3, box 38.6 / 40.3 / 35.1.
CAPACITIES = {
    "small": dict(max_components=12, max_latent_dim=5, train_frames=1000),
    "wide": dict(max_components=20, max_latent_dim=5, train_frames=2000),
    "large": dict(max_components=20, max_latent_dim=8, train_frames=2000),
}
CAPACITY = {"walk": "small", "jog": "wide", "throw_catch": "large", "gesture": "wide",
            "box": "large"}  # fmt: skip


def _settings(quick: bool) -> dict:
    if quick:
        return dict(
            actions=("walk",),
            frames=12,
            particles=200,
            train_frames=600,
            max_components=8,
            max_latent_dim=5,
            max_iter=150,
        )
    # 200 frames: the paper's Table 6 is "computed over 200 tracked frames"; shorter clips are
    # tracked whole (walk 07_11 has 156, jog 09_11 81, gesture mm_013 31). Drift and lost modes
    # show only on long clips (throw_catch mm_011, MHT: 51 mm over the first 40 frames, 184 mm
    # over the last 40 of 200). The capacity keys are set per action (CAPACITY).
    return dict(actions=None, frames=200, particles=500, max_iter=200)


# Tracker configs of the quick run that differ from the defaults. The quick APF has 200 particles
# (2/5 of 500), so the MHT's search is cut alike: 4 modes, 32 hypotheses, 1 refined seed each.
# Measured, walk 07_11, 12 frames: 28.4 mm at 0.041 s/frame, against 28.2 mm at 0.067 s/frame
# with 6 modes x 2 seeds (APF: 0.058).
QUICK_CONFIGS = {"mht": MHTConfig(max_modes=4, hypotheses_per_mode=32, seeds_per_mode=1)}


def tracker_configs(quick: bool, particles: int, configs=None, overrides=None) -> dict:
    """The config of every registered tracker in a Table 6 run.

    Args:
      quick: start from :data:`QUICK_CONFIGS` where it has one, else from the defaults, with
        ``particles`` particles where the config has them.
      particles: the particle count of the particle filters.
      configs: tracker name -> config instance, used instead of that start.
      overrides: tracker name -> {field: value} replaced in its config (an ablation).

    Raises:
      InputError: an unknown tracker name or config field (before any work).
    """
    configs, overrides = dict(configs or {}), dict(overrides or {})
    unknown = sorted((set(configs) | set(overrides)) - set(registry.names()))
    if unknown:
        raise InputError(f"unknown tracker(s) {unknown}; known: {list(registry.names())}")
    out = {}
    for name in registry.names():
        spec = registry.get(name)
        fields = set(spec.config_type.__dataclass_fields__)
        changes = dict(overrides.get(name) or {})
        if set(changes) - fields:
            raise InputError(
                f"unknown {spec.config_type.__name__} field(s) {sorted(set(changes) - fields)}; "
                f"known: {sorted(fields)}"
            )
        if name in configs:
            cfg = registry.config_for(name, configs[name])
        else:
            cfg = QUICK_CONFIGS.get(name) if quick else None
            cfg = registry.config_for(name, cfg, num_particles=particles)
        out[name] = replace(cfg, **changes)
    return out


def action_settings(action: str, settings: dict) -> dict:
    """The settings of one action: ``settings`` with its capacity (``CAPACITY``) where unset."""
    return {**CAPACITIES[CAPACITY.get(action, "small")], **settings}


def _fit_action(action: str, out: Path, settings: dict, seed: int, held_out=()):
    train = load_action(action, "train")
    keep = [c for c, cid in enumerate(train.clip_ids) if cid not in held_out]
    rng = np.random.default_rng(seed)
    rows = np.flatnonzero(np.isin(train.clip_index, keep))
    take = np.sort(rng.choice(rows, size=min(len(rows), settings["train_frames"]), replace=False))
    tic = time.perf_counter()
    options = FitOptions(
        max_components=settings["max_components"],
        max_latent_dim=settings["max_latent_dim"],
        init="pca",
        seed=seed,
        max_iter=settings["max_iter"],
        search=TABLE6_SEARCH,  # what the table and its capacities were measured with
    )
    fit = fit_vbgcmfa(train.pose[take], options)
    fit_seconds = time.perf_counter() - tic
    model_path = out / "models" / f"{action}.npz"
    fit.fitted.meta["data"] = {
        "action": action,
        "split": "train",
        "num_data": int(len(take)),
        "held_out": list(held_out),
    }
    save_model(model_path, fit.fitted)
    clips = [np.flatnonzero(train.clip_index == c) for c in keep]
    prior = tracking_prior_from_clips(
        [train.pose[i] for i in clips],
        [train.pelvis[i] for i in clips],
        [train.heading[i] for i in clips],
    )
    save_tracking_prior(
        model_path.with_name(f"{action}.tracking.npz"), prior, {"action": action, "split": "train"}
    )
    params = fit.fitted.params
    table5 = {
        "num_components": int(params.num_components),
        "latent_dim": int(params.latent_dim),
        "max_components": int(settings["max_components"]),
        "max_latent_dim": int(settings["max_latent_dim"]),
        "train_frames": int(len(take)),
        "train_clips": len(keep),
        "fit_seconds": fit_seconds,
    }
    return params, prior, model_path, table5


def _clip_class(clip_id: str) -> str:
    """An HDM05 clip's motion class (``hdm05/HDM_bd_throwBasketball_001`` -> ``throwBasketball``)."""
    return re.sub(r"^hdm05/HDM_[a-z]{2}_|_\d+$", "", clip_id)


def choose_test_clip(action: str):
    """The Table 6 test clip of an action, its protocol, and the training clips it holds out.

    The registry's first test clip of a training subject (``"same subject"``); otherwise, where
    the registry tests only other subjects (the HDM05 classes: actor tr), the last training trial
    of the first test clip's motion class from the last training subject with two or more such
    trials, held out of the fit (``"held-out trial"``, HumanEva's protocol: the same subjects,
    another trial); otherwise the first test clip (``"cross subject"``).

    Returns:
      ``(ClipSpec, protocol, held_out clip ids)``.
    """
    train = action_clips(action, "train")
    subjects = {c.subject for c in train}
    test = action_clips(action, "test")
    same = [c for c in test if c.subject in subjects]
    if same:
        return same[0], "same subject", ()
    cls = _clip_class(test[0].clip_id)
    trials = [c for c in train if _clip_class(c.clip_id) == cls]
    repeated = [c for c in trials if sum(t.subject == c.subject for t in trials) >= 2]
    if repeated:
        return repeated[-1], "held-out trial", (repeated[-1].clip_id,)
    return test[0], "cross subject", ()


def _render_test(
    action: str,
    clip,
    out: Path,
    frames: int,
    seed: int,
    body_variation: float = 0.0,
    start: int = 0,
    noise: str = "realistic",
) -> Path:
    m = load_clip(clip.clip_id)
    take = slice(start, min(start + frames, m.pose.shape[0]))
    seq = out / "sequences" / action
    render_sequence(
        seq,
        m.pose[take],
        m.heading[take],
        m.pelvis[take],
        m.skeleton,
        noise=noise,
        seed=seed,
        body_variation=body_variation,
        source=clip.clip_id,
        force=True,  # the run's own clip, rendered again by every run
    )
    return seq


def run_table6(
    out_dir,
    quick: bool = True,
    seed: int = 0,
    actions=None,
    frames=None,
    init: str = "groundtruth",
    trials: int = 1,
    mht: dict | None = None,
    configs: dict | None = None,
    body_variation: float = 0.0,
    noise: str = "realistic",
    progress: bool = True,
) -> dict:
    """Run the Table 6 / Table 5 / Fig. 4 experiment; write JSON, markdown and figures.

    Args:
      out_dir: output folder (``table6.json``, ``table6.md``, ``fig4_error.png``,
        ``overlay_<action>.png``, ``models/``, ``sequences/``).
      quick: the small version (see the module docstring).
      seed: seed of the fit, the rendering noise and the trackers.
      actions: override the actions (default: all of the registry, or ``walk`` when quick).
      frames: override the number of tracked frames.
      init: ``groundtruth`` (the first frame's true state) or ``silhouettes``.
      trials: tracker runs per method with seeds ``seed, seed + 1, ...`` on the same model and
        rendered clip (the trackers are random; one run's mean moves by tens of mm on the hard
        clips, so the table reports the mean over trials and their range).
      mht: :class:`~gcmfa.tracking.filters.mht.MHTConfig` fields to override (an ablation, e.g.
        ``{"cluster_weight": 0.0}``); unknown names are refused before any work.
      configs: tracker name -> config instance instead of its default (or quick) one
        (:func:`tracker_configs`; ``mht`` is applied on top).
      body_variation: render the test clips from a body whose part radii differ from the
        trackers' (:func:`~gcmfa.tracking.observe.body.vary_body`); 0: the trackers' own capsules.
      noise: the silhouette noise level of the test clips
        (:data:`~gcmfa.tracking.observe.noise.NOISE_LEVELS`; the table's is ``realistic``).

    Returns:
      The JSON-able result: per action the Table 5 entry, and per method (the registry's
      names) mean_mm, sd_mm, seconds_per_frame, per_frame_mm, and the targets; plus the settings.
    """
    if int(trials) < 1:
        raise InputError(f"trials must be >= 1, got {trials}")
    body_variation = check_body_variation(body_variation)  # before minutes of fitting
    noise_params(noise)  # an unknown level is refused before minutes of fitting too
    mht = dict(mht or {})
    st = _settings(quick)
    cfgs = tracker_configs(quick, st["particles"], configs, {"mht": mht})
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    if actions is not None:
        st["actions"] = tuple(actions)
    if frames is not None:
        st["frames"] = int(frames)
    acts = st["actions"] or ACTIONS
    reg = clip_registry()
    result = {
        "settings": {
            **st,
            "actions": list(acts),
            "seed": seed,
            "init": init,
            "noise": noise,
            "quick": quick,
            "trials": int(trials),
            "mht": mht,
            "body_variation": float(body_variation),
            "capacity": {
                a: {k: action_settings(a, st)[k] for k in CAPACITIES["small"]} for a in acts
            },
        },
        "actions": {},
    }
    for action in acts:
        tic = time.perf_counter()
        clip, protocol, held_out = choose_test_clip(action)
        clip_id = clip.clip_id
        params, prior, model_path, t5 = _fit_action(
            action, out, action_settings(action, st), seed, held_out
        )
        seq = _render_test(action, clip, out, st["frames"], seed, body_variation, noise=noise)
        gt = read_groundtruth(seq)
        obs = load_observations(open_sequence(seq), seed=seed)
        entry = {
            "table5": t5,
            "test_clip": clip_id,
            "protocol": protocol,
            "note": reg[action].note,
            "methods": {},
        }
        estimates = {}
        for method in registry.names():
            runs = []
            for trial in range(trials):
                res = track_sequence(
                    params,
                    seq,
                    method,
                    prior,
                    model_path=model_path,
                    seed=seed + trial,
                    init_from_groundtruth=(init == "groundtruth"),
                    config=cfgs[method],
                    observations=obs,
                )
                runs.append((res, evaluate_result(res, gt)))
            entry["methods"][method] = summarise_trials(runs)
            estimates[method] = runs[0][0]
            if progress:
                e = entry["methods"][method]
                print(
                    f"{action} {method}: {e['mean_mm']:.1f} ({e['sd_mm']:.1f}) mm, trials "
                    f"{np.round(e['trial_mean_mm'], 1).tolist()}, "
                    f"{e['seconds_per_frame']:.3f} s/frame",
                    flush=True,
                )
        entry["targets"] = targets(entry["methods"])
        entry["seconds"] = time.perf_counter() - tic
        result["actions"][action] = entry
        try:
            save_overlay(out / f"overlay_{action}.png", seq, estimates[ours()], gt)
        except Exception as err:  # a figure must not lose the numbers
            entry["overlay_error"] = str(err)
        with atomic_file(out / "table6.partial.json") as tmp:  # survives an interrupted run
            tmp.write_text(json.dumps(result, indent=1))
    with atomic_file(out / "table6.json") as tmp:
        tmp.write_text(json.dumps(result, indent=1))
    with atomic_file(out / "table6.md") as tmp:
        tmp.write_text(format_tables(result) + "\n")
    plot_fig4(out / "fig4_error.png", result)
    (out / "table6.partial.json").unlink(missing_ok=True)  # the complete result replaces it
    return result


def summarise_trials(runs) -> dict:
    """One method's Table 6 entry from its trials, a list of ``(TrackedSequence,
    SequenceError)``.

    ``mean_mm`` is the mean over trials of the sequence means, ``sd_mm`` the mean over trials of
    the per-frame sd (the table's "(sd)"), ``trial_mean_mm`` the sequence mean of each trial,
    ``per_frame_mm`` the per-frame error averaged over trials, ``seconds_per_frame`` the median
    over trials.
    """
    means = [float(err.mean_mm) for _, err in runs]
    return {
        "mean_mm": float(np.mean(means)),
        "sd_mm": float(np.mean([err.sd_mm for _, err in runs])),
        "trial_mean_mm": means,
        "seconds_per_frame": float(np.median([float(r.seconds_per_frame) for r, _ in runs])),
        "setup_seconds": float(runs[0][0].setup_seconds),
        "per_frame_mm": np.nanmean([err.per_frame_mm for _, err in runs], axis=0).tolist(),
    }
