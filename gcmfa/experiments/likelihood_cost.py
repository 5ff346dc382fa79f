"""Cost of the chamfer likelihood per hypothesis and of the per-frame preprocessing (issue 5, 7).

Setting: the default 3-camera rig at 640 x 480, the average skeleton (13 capsules), a
realistic-noise render of one pose; batches of hypotheses around it. Measured:

* ``loglik_ms_per_hypothesis``: :func:`gcmfa.tracking.observe.likelihood.make_log_likelihood_fn` (forward
  kinematics + the bidirectional chamfer cost over 3 cameras), one jitted call per batch, best of
  ``repeats`` after a warm-up (compilation excluded);
* ``cost_from_joints_ms_per_hypothesis``: the same without forward kinematics;
* the **baseline** measured in the same process: rendering every hypothesis with OpenCV and a
  full-image symmetric chamfer (distance transforms of the rendered mask), the raster approach
  of ``notes/tracking_anchors.md`` §3.3, on a smaller batch; reported as a ratio;
* ``preprocess_ms_per_frame``: distance transforms + silhouette samples of 3 cameras
  (:func:`gcmfa.tracking.observe.observations.preprocess_masks`), and the same including the PNG reads
  (:func:`gcmfa.tracking.observe.observations.load_frame`).
"""

from __future__ import annotations

import os
import tempfile
import time

import jax
import jax.numpy as jnp
import numpy as np

from gcmfa.tracking.mocap import skeleton as sk
from gcmfa.tracking.mocap.kinematics import forward_kinematics
from gcmfa.tracking.observe import likelihood as lk
from gcmfa.tracking.observe import noise as sn
from gcmfa.tracking.observe import observations as ob
from gcmfa.tracking.observe import render
from gcmfa.tracking.observe.body import body_from_skeleton
from gcmfa.tracking.observe.camera import DEFAULT_HEIGHT, DEFAULT_WIDTH, default_rig
from gcmfa.tracking.observe.sequence import write_sequence


def _best_time(fn, repeats):
    best = np.inf
    for _ in range(repeats):
        t0 = time.perf_counter()
        fn()
        best = min(best, time.perf_counter() - t0)
    return best


def run(batch_sizes=(100, 500, 1000, 2500, 5000), repeats: int = 3, raster_batch: int = 40,
        num_samples: int = 192, seed: int = 0) -> dict:  # fmt: skip
    """Run the benchmark; returns a JSON-able dict (see the module docstring)."""
    load_start = os.getloadavg()[0]  # other processes on a shared machine inflate every time
    w, h = DEFAULT_WIDTH, DEFAULT_HEIGHT
    names, cams = default_rig()
    cams = type(cams)(*[jnp.asarray(f, jnp.float32) for f in cams])
    skel = sk.default_skeleton(jnp.float32)
    body = body_from_skeleton(skel)
    rng = np.random.default_rng(seed)
    pose = (0.1 * rng.standard_normal(sk.POSE_DIM)).astype(np.float32)
    heading, pelvis = np.float32(0.3), np.array([100.0, -200.0, 950.0], np.float32)
    joints = np.asarray(forward_kinematics(pose, heading, pelvis, skel))
    clean = render.render_silhouettes(joints, body, cams, w, h)
    feet = [sk.JOINT_NAMES.index(n) for n in ("l_ankle", "r_ankle", "l_toe", "r_toe")]
    masks = sn.corrupt_silhouettes(
        clean, sn.NOISE_LEVELS["realistic"], rng, render.shadow_outlines(joints, feet, cams)
    )
    masks = [m if m is not None else c for m, c in zip(masks, clean, strict=True)]

    # preprocessing per frame
    pre = _best_time(lambda: ob.preprocess_masks(masks, num_samples=num_samples, rng=0), 5)
    obs = ob.preprocess_masks(masks, num_samples=num_samples, rng=0)
    with tempfile.TemporaryDirectory() as tmp:
        seq = os.path.join(tmp, "seq")
        write_sequence(seq, camera_names=names, cameras=cams, width=w, height=h, fps=60.0,
                       silhouettes=[masks], groundtruth=None)  # fmt: skip
        load = _best_time(lambda: ob.load_frame(seq, 0, num_samples=num_samples), 5)

    fn = lk.make_log_likelihood_fn(skel, cams, body)
    rows = []
    for n in batch_sizes:
        poses = jnp.asarray(pose + 0.1 * rng.standard_normal((n, sk.POSE_DIM)), jnp.float32)
        hd = jnp.full((n,), heading, jnp.float32)
        pv = jnp.asarray(np.tile(pelvis, (n, 1)) + 30 * rng.standard_normal((n, 3)), jnp.float32)
        jts = jax.vmap(forward_kinematics, in_axes=(0, 0, 0, None))(poses, hd, pv, skel)
        fn(poses, hd, pv, obs).block_until_ready()  # compile
        lk.chamfer_cost(jts, obs, cams, body).block_until_ready()
        t_ll = _best_time(
            lambda p=poses, hh=hd, q=pv: fn(p, hh, q, obs).block_until_ready(), repeats
        )
        t_c = _best_time(
            lambda j=jts: lk.chamfer_cost(j, obs, cams, body).block_until_ready(), repeats
        )
        rows.append({
            "hypotheses": n,
            "loglik_ms_per_hypothesis": 1e3 * t_ll / n,
            "cost_from_joints_ms_per_hypothesis": 1e3 * t_c / n,
            "loglik_ms_per_batch": 1e3 * t_ll,
        })  # fmt: skip

    # baseline in the same process: render + full-image chamfer per hypothesis (raster)
    obs_dt = obs.distance
    fg = [np.asarray(m) > 0 for m in masks]
    poses = pose + 0.1 * rng.standard_normal((raster_batch, sk.POSE_DIM))
    jts = np.asarray(
        jax.vmap(forward_kinematics, in_axes=(0, 0, 0, None))(
            jnp.asarray(poses, jnp.float32),
            jnp.full((raster_batch,), heading),
            jnp.tile(pelvis, (raster_batch, 1)),
            skel,
        )
    )
    render.outline_points(jts, body, cams)  # compile the outline geometry

    def raster():
        out = render.outline_points(jts, body, cams)
        total = np.zeros(raster_batch)
        for i in range(raster_batch):
            for c in range(len(names)):
                m = render.fill_outlines(out[i, c], w, h)
                d_mod = ob.distance_to_silhouette(m)
                total[i] += obs_dt[c][m > 0].mean() + d_mod[fg[c]].mean()
        return total

    t_raster = _best_time(raster, 1) / raster_batch
    ref = min(rows, key=lambda r: abs(r["hypotheses"] - 1000))
    return {
        "setting": {
            "cameras": len(names),
            "width": w,
            "height": h,
            "parts": int(len(body.radius_start)),
            "model_points_per_part": int(
                lk.DEFAULT_CONFIG.num_along * len(lk.DEFAULT_CONFIG.across) + 2
            ),
            "silhouette_samples_per_camera": num_samples,
            "dtype": "float32",
            "devices": [str(d) for d in jax.devices()],
            "cpu_count": os.cpu_count(),
            "load_average_1min_at_start": load_start,
            "load_average_1min_at_end": os.getloadavg()[0],
            "chunk_size": lk._chunk(lk.DEFAULT_CONFIG, 10**9),
        },  # fmt: skip
        "likelihood": rows,
        "baseline_raster_ms_per_hypothesis": 1e3 * t_raster,
        "speedup_vs_raster_at_1000": 1e3 * t_raster / ref["loglik_ms_per_hypothesis"],
        "preprocess_ms_per_frame": 1e3 * pre,
        "load_and_preprocess_ms_per_frame": 1e3 * load,
        "target_ms_per_hypothesis": 0.2,
    }
