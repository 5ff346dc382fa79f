"""How close can a latent-space tracker get? The floor of a model on a clip, in mm.

A tracker whose pose is ``f_g->x(g)`` (Eq. 7) cannot be closer to the truth than the best latent
point for the true pose. Two measures of that floor, both posed with the *true* root (pelvis,
heading), so they are the model's part of the error alone:

- the **round trip** ``f_g->x(f_x->g(x))`` (Eqs. 6-7): where the model's own embedding of the true
  pose maps back. An upper bound on the floor: Eq. 6 minimises a latent-space criterion, not
  the marker error, and blends components where they overlap;
- the **best latent point**: ``argmin_g`` of the mean marker error of ``f_g->x(g)`` against the true
  markers, by Adam from the embedding (every frame at once, one jitted scan; the best iterate of
  each frame is kept, so it is never above the round trip).

Against the paper's target (MHT error <= 0.6 x the APF's, Table 6), a best latent point above
0.6 x the APF's error means no tracker in this latent space can meet it on that clip, however
good its search; a floor well below the tracker's error means the search or the likelihood,
not the model, is what loses (``bench/latent_floor.py`` reports both for a Table 6 run).
"""

from __future__ import annotations

import functools
import json
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np

from gcmfa.errors import InputError
from gcmfa.experiments.table6_report import (  # MHT error <= 0.6 x the APF's
    TARGET_BASELINE,
    TARGET_RATIO,
    ours,
)
from gcmfa.inference.io import load_model
from gcmfa.inference.mappings import data_to_latent, latent_to_data
from gcmfa.models.types import GCMFAParams
from gcmfa.tracking.mocap.kinematics import forward_kinematics, markers_from_joints
from gcmfa.tracking.observe.sequence import open_sequence, read_groundtruth
from gcmfa.tracking.track import sequence_skeleton


def _as_jax(params):
    return GCMFAParams(*(jnp.asarray(a) for a in params))


def _marker_fn(heading, pelvis, skeleton, dtype):
    """poses (T, D) -> markers (T, 15, 3) mm, posed with the given root of every frame."""
    fk = jax.vmap(forward_kinematics, in_axes=(0, 0, 0, None))
    h, p = jnp.asarray(heading, dtype), jnp.asarray(pelvis, dtype)
    return lambda q: markers_from_joints(fk(q, h, p, skeleton))


def round_trip_errors(params, pose, heading, pelvis, skeleton) -> np.ndarray:
    """Per-frame mean marker error (T,) mm of ``f_g->x(f_x->g(pose))`` against ``pose``."""
    params = _as_jax(params)
    x = jnp.asarray(pose, params.means.dtype)
    markers = _marker_fn(heading, pelvis, skeleton, x.dtype)
    back = latent_to_data(params, data_to_latent(params, x).mean)
    return np.asarray(jnp.linalg.norm(markers(back) - markers(x), axis=-1).mean(-1))


def round_trip_mm(params, pose, heading, pelvis, skeleton) -> float:
    """Mean marker error (mm) of f_g->x(f_x->g(pose)) against pose, posed with the true root."""
    return float(np.mean(round_trip_errors(params, pose, heading, pelvis, skeleton)))


def best_latent_points(
    params, pose, heading, pelvis, skeleton, steps: int = 400, learning_rate: float = 0.02
) -> tuple[np.ndarray, np.ndarray]:
    """The latent point of each frame whose decoded pose is nearest the true markers.

    Args:
      params: a fitted :class:`~gcmfa.models.types.GCMFAParams`.
      pose: (T, D) true poses; heading (T,), pelvis (T, 3) mm: the true root.
      skeleton: the subject's skeleton.
      steps, learning_rate: Adam on ``sum_t err_t(g_t)`` (the frames are independent, so this is
        T separate minimisations run together), started at the embedding ``f_x->g(pose)``.

    Returns:
      ``(g (T, d), error (T,) mm)``: the best iterate of each frame, its mean marker error.
    """
    params = _as_jax(params)
    x = jnp.asarray(pose, params.means.dtype)
    root = (jnp.asarray(heading, x.dtype), jnp.asarray(pelvis, x.dtype))
    skeleton = type(skeleton)(*(jnp.asarray(a) for a in skeleton))
    g0 = data_to_latent(params, x).mean
    g, e = _latent_search()(params, x, g0, *root, skeleton, int(steps), float(learning_rate))
    return np.asarray(g), np.asarray(e)


@functools.cache
def _latent_search():
    """The jitted Adam search of :func:`best_latent_points`, built once per process (compiled
    once per shape and step count, not once per call)."""
    b1, b2 = 0.9, 0.999

    @functools.partial(jax.jit, static_argnames="steps")
    def search(params, x, g0, heading, pelvis, skeleton, steps, learning_rate):
        markers = _marker_fn(heading, pelvis, skeleton, x.dtype)
        true = markers(x)

        def errors(g):
            return jnp.linalg.norm(markers(latent_to_data(params, g)) - true, axis=-1).mean(-1)

        def step(carry, t):
            g, m, v, best_g, best_e = carry
            e, vjp = jax.vjp(errors, g)  # per-frame errors and the gradient of their sum
            (gr,) = vjp(jnp.ones_like(e))
            better = e < best_e
            best_g = jnp.where(better[:, None], g, best_g)
            best_e = jnp.where(better, e, best_e)
            m = b1 * m + (1 - b1) * gr
            v = b2 * v + (1 - b2) * gr * gr
            mh, vh = m / (1 - b1**t), v / (1 - b2**t)
            g = g - learning_rate * mh / (jnp.sqrt(vh) + 1e-8)
            return (g, m, v, best_g, best_e), None

        zeros = jnp.zeros_like(g0)
        init = (g0, zeros, zeros, g0, jnp.full(g0.shape[:1], jnp.inf, g0.dtype))
        ts = jnp.arange(1, steps + 1, dtype=g0.dtype)
        (g, _, _, best_g, best_e), _ = jax.lax.scan(step, init, ts)
        e = errors(g)  # the last iterate is a candidate too
        better = e < best_e
        return jnp.where(better[:, None], g, best_g), jnp.where(better, e, best_e)

    return search


def floor_of_table6(table6_dir, steps: int = 400, models_dir=None) -> dict:
    """The floors of every action of a Table 6 run, beside its APF and MHT errors.

    Reads ``table6.json``, ``models/<action>.npz`` and ``sequences/<action>`` of a
    ``bench/table6.py`` output folder (the same model and rendered clip the trackers used);
    ``models_dir`` takes the models from another folder instead (e.g. another capacity's fits
    of :mod:`gcmfa.experiments.table6_validation`, which hold the test clips out too).

    Returns:
      ``{"settings": {"table6", "steps", "target_ratio"}, "actions": {action: {"clip",
      "frames", "round_trip_mm", "best_latent_mm", "best_latent_per_frame_mm", "apf_mm",
      "mht_mm", "target_mm", "floor_meets_target"}}}``; ``apf_mm`` and ``mht_mm`` are the
      Table 6 run's own errors (with its models, whatever ``models_dir`` is): those of its
      target baseline (the APF) and of ours (the MHT).
    """
    root = Path(table6_dir)
    table_path = root / "table6.json"
    if not table_path.is_file():
        raise InputError(f"{root}: no table6.json (run bench/table6.py --out {root} first)")
    table = json.loads(table_path.read_text())
    models = Path(models_dir) if models_dir is not None else root / "models"
    out = {
        "settings": dict(
            table6=str(root), models=str(models), steps=steps, target_ratio=TARGET_RATIO
        )
    }
    out["actions"] = {}
    for action, entry in table["actions"].items():
        model = models / f"{action}.npz"
        seq_dir = root / "sequences" / action
        if not model.is_file():
            raise InputError(f"{model}: no such model (the floor of {action} needs it)")
        if not seq_dir.is_dir():
            raise InputError(f"{seq_dir}: no such sequence (the floor of {action} needs it)")
        params = load_model(model).params
        gt = read_groundtruth(open_sequence(seq_dir))
        args = (params, gt["pose"], gt["heading"], gt["pelvis"], sequence_skeleton(gt))
        _, best = best_latent_points(*args, steps=steps)
        methods = entry["methods"]
        apf, mht = methods[TARGET_BASELINE]["mean_mm"], methods[ours()]["mean_mm"]
        out["actions"][action] = {
            "clip": entry.get("test_clip"),
            "frames": int(len(best)),
            "round_trip_mm": round_trip_mm(*args),
            "best_latent_mm": float(np.mean(best)),
            "best_latent_per_frame_mm": best.tolist(),
            "apf_mm": apf,
            "mht_mm": mht,
            "target_mm": TARGET_RATIO * apf,
            "floor_meets_target": bool(np.mean(best) <= TARGET_RATIO * apf),
        }
    return out


def format_floor(result: dict) -> str:
    """The floors as a markdown table."""
    lines = [
        "| action | frames | round trip mm | best latent mm | target 0.6 x APF mm | MHT mm "
        "| floor below target |",
        "|" + "---|" * 7,
    ]
    for a, e in result["actions"].items():
        lines.append(
            f"| {a} | {e['frames']} | {e['round_trip_mm']:.1f} | {e['best_latent_mm']:.1f} | "
            f"{e['target_mm']:.1f} | {e['mht_mm']:.1f} | "
            f"{'yes' if e['floor_meets_target'] else 'no'} |"
        )
    return "\n".join(lines)
