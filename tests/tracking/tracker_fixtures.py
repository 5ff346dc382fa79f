"""Shared, cached fixtures of the tracker tests: real mocap, a stand-in GCMFA, a tiny sequence.

The stand-in GCMFA (tests only) is built without CAVI so the tracker tests do not depend on the
fit: a global PCA to d dimensions, k-means clusters in that latent space, and per cluster the
least-squares local linear map from g to x. It is a valid coordinated mixture (every cluster's
latent coordinates live in one global space), which is all the trackers need.
"""

from __future__ import annotations

import functools
from pathlib import Path

import numpy as np

from gcmfa.models.types import GCMFAParams
from gcmfa.tracking.mocap.datasets import data_root  # noqa: E402

WALK = data_root() / "cmu_bvh_daz_subset" / "07"


@functools.cache
def walk_clips(indices=(1, 2, 3)):
    from gcmfa.tracking.mocap.poses import load_file

    return tuple(load_file(WALK / f"07_{i:02d}.bvh") for i in indices)


def pca_gcmfa(x: np.ndarray, num_components: int = 4, latent_dim: int = 3, seed: int = 0):
    """A stand-in GCMFA fitted by PCA + k-means + local least squares (tests only)."""
    from sklearn.cluster import KMeans

    mu = x.mean(0)
    _, _, vt = np.linalg.svd(x - mu, full_matrices=False)
    g = (x - mu) @ vt[:latent_dim].T
    g = g / g.std(0)
    lab = KMeans(num_components, n_init=4, random_state=seed).fit_predict(g)
    w, m, lam, k, sv, res = [], [], [], [], [], []
    for c in range(num_components):
        gc, xc = g[lab == c], x[lab == c]
        kc, mc = gc.mean(0), xc.mean(0)
        a = np.linalg.lstsq(gc - kc, xc - mc, rcond=None)[0].T
        w.append(len(gc) / len(g))
        m.append(mc)
        lam.append(a)
        k.append(kc)
        sv.append(gc.var(0) + 1e-3)
        res.append(xc - mc - (gc - kc) @ a.T)
    return GCMFAParams(
        np.array(w),
        np.array(m),
        np.array(lam),
        np.array(k),
        np.array(sv),
        np.concatenate(res).var(0) + 1e-4,
    )


@functools.cache
def walk_model():
    clips = walk_clips()
    return pca_gcmfa(np.concatenate([c.pose for c in clips]))


@functools.cache
def walk_prior():
    from gcmfa.tracking.filters.base import tracking_prior_from_clips

    clips = walk_clips()
    return tracking_prior_from_clips(
        [c.pose for c in clips], [c.pelvis for c in clips], [c.heading for c in clips]
    )


def render_small(out, clip, num_frames=10, noise="none", width=200, height=150, seed=0):
    """Render the first frames of a clip into a small 3-camera sequence."""
    from gcmfa.tracking.observe.camera import default_rig
    from gcmfa.tracking.observe.render import render_sequence

    names, cams = default_rig()
    scale = np.array([width / 640.0, height / 480.0])
    cams = cams._replace(fc=cams.fc * scale[0], cc=(cams.cc + 0.5) * scale - 0.5)
    render_sequence(
        out,
        clip.pose[:num_frames],
        clip.heading[:num_frames],
        clip.pelvis[:num_frames],
        clip.skeleton,
        camera_names=names,
        cameras=cams,
        width=width,
        height=height,
        noise=noise,
        seed=seed,
    )
    return Path(out)


def write_walk_setup(root, num_frames: int, width=160, height=120):
    """A model folder and a rendered sequence for the CLI tests: ``root/walk.npz`` (the stand-in
    GCMFA), ``root/walk.tracking.npz`` and ``root/seq`` (the first frames of 07_01, clean)."""
    from gcmfa.inference.io import FittedModel, save_model
    from gcmfa.tracking.filters.base import save_tracking_prior

    root = Path(root)
    model = root / "walk.npz"
    save_model(model, FittedModel(params=walk_model(), meta={"note": "test stand-in"}))
    save_tracking_prior(root / "walk.tracking.npz", walk_prior())
    seq = render_small(root / "seq", walk_clips()[0], num_frames, width=width, height=height)
    return model, seq
