"""The S-curve experiment of paper Sect. 5.3 (Table 4, Fig. 3): VBGCMFA against post-coordination.

Data: 1200 points, isotropic Gaussian noise of std 0.06 per coordinate, from either generator
(notes/model_anchors.md §4.1): ``"roweis"`` (Roweis' ``scurve.m``: height in [0, 5], the two halves
share their angles) or ``"sklearn"`` (``make_s_curve``: height in [0, 2], i.i.d.). Coordinates are
(x, height, z).

Both methods choose S and d by themselves (VBGCMFA: splits + ARD, :mod:`gcmfa.inference.selection`;
post-coordination: Beal's VBMFA births/deaths then the Teh-Roweis alignment,
:mod:`gcmfa.inference.alignment`).

Reconstruction (Table 4): $\\hat x_n = f_{g\\to x}(E[g \\mid x_n])$ (Eq. 7 after Eq. 6) from the
*noisy* training point, compared per coordinate with

- the **noise-free** point (``vs_clean``): the error cannot fall below the noise component *within*
  the surface (a 2-D latent coordinate cannot tell it from a shift along the surface): floor
  $\\approx \\sigma\\,(1/\\sqrt2, 1, 1/\\sqrt2)$ per coordinate, $\\sigma\\sqrt{2/3} \\approx 0.049$ overall;
- the **noisy** point (``vs_noisy``): the error cannot fall below the noise component *normal* to the
  surface: floor $\\approx (0.042, 0.008, 0.042)$, $\\sigma/\\sqrt3 \\approx 0.035$ overall (the notes'
  "noise floor").

Both floors are measured, not assumed: each noisy point is projected onto a dense sample of the
true surface (nearest neighbour), and the per-coordinate RMSE of that projection to the clean point
and to the noisy point is the floor. Per coordinate we report the RMSE
$\\sqrt{\\frac1N\\sum_n (\\hat x_{ni} - x_{ni})^2}$ and, as Table 4 does, the mean and variance over the
points of the absolute error $|\\hat x_{ni} - x_{ni}|$; over seeds, the mean and sd of the RMSE.
"""

from __future__ import annotations

import dataclasses
import json
import os
import time
from pathlib import Path

import jax.numpy as jnp
import numpy as np

from gcmfa.atomic import atomic_file
from gcmfa.inference.fit import FIT_METHODS, FitOptions, FitOutput
from gcmfa.inference.mappings import data_to_latent, latent_to_data
from gcmfa.inference.selection import SearchConfig

GENERATORS = ("roweis", "sklearn")
METHODS = ("vbgcmfa", "post-coordination")
COORDS = ("x", "height", "z")
_SEARCH_FIELDS = {f.name for f in dataclasses.fields(SearchConfig)}


def roweis_scurve(n: int, noise: float, seed: int = 0, height: float = 5.0):
    """Roweis' ``scurve.m`` with Gaussian noise: (noisy (N, 3), clean (N, 3), t (N,)).

    ``t`` is the arc-length coordinate along the S (radians of the unit circles), in
    [-pi, 2 pi]; the two halves reuse the same N/2 angles, as in the original.
    """
    rng = np.random.default_rng(seed)
    half = n // 2
    angle = np.pi * (1.5 * rng.random(half) - 1.0)
    h = height * rng.random(2 * half)
    x = np.concatenate([np.cos(angle), -np.cos(angle)])
    z = np.concatenate([np.sin(angle), 2.0 - np.sin(angle)])
    clean = np.stack([x, h, z], axis=1)
    t = np.concatenate([angle, np.pi - angle])
    noisy = clean + noise * rng.standard_normal(clean.shape)
    return noisy, clean, t


def sklearn_scurve(n: int, noise: float, seed: int = 0):
    """``sklearn.datasets.make_s_curve`` (noisy, clean, t); the clean points share the draws."""
    from sklearn.datasets import make_s_curve

    noisy, t = make_s_curve(n, noise=noise, random_state=seed)
    clean, t2 = make_s_curve(n, noise=0.0, random_state=seed)
    assert np.allclose(t, t2)
    return noisy, clean, t


def make_data(generator: str, n: int = 1200, noise: float = 0.06, seed: int = 0):
    if generator == "roweis":
        return roweis_scurve(n, noise, seed)
    if generator == "sklearn":
        return sklearn_scurve(n, noise, seed)
    raise ValueError(f"unknown S-curve generator {generator!r}")


def _dense_surface(generator: str, m: int = 400_000, seed: int = 12345) -> np.ndarray:
    if generator == "roweis":
        _, clean, _ = roweis_scurve(m, 0.0, seed)
    else:
        _, clean, _ = sklearn_scurve(m, 0.0, seed)
    return clean


def noise_floor(generator: str, noisy: np.ndarray, clean: np.ndarray) -> dict:
    """Per-coordinate RMSE of the projection of each noisy point onto the true surface.

    Returns ``{"vs_clean": [3], "vs_noisy": [3], "overall_vs_clean", "overall_vs_noisy"}``.
    """
    from sklearn.neighbors import NearestNeighbors

    surface = _dense_surface(generator)
    nn = NearestNeighbors(n_neighbors=1).fit(surface)
    proj = surface[nn.kneighbors(noisy, return_distance=False)[:, 0]]
    vs_clean = np.sqrt(np.mean((proj - clean) ** 2, axis=0))
    vs_noisy = np.sqrt(np.mean((proj - noisy) ** 2, axis=0))
    return {
        "vs_clean": vs_clean.tolist(),
        "vs_noisy": vs_noisy.tolist(),
        "overall_vs_clean": float(np.sqrt(np.mean(vs_clean**2))),
        "overall_vs_noisy": float(np.sqrt(np.mean(vs_noisy**2))),
    }


def reconstruction_errors(recon: np.ndarray, target: np.ndarray) -> dict:
    """Per-coordinate RMSE and Table-4 style mean / variance of the absolute error."""
    err = recon - target
    rmse = np.sqrt(np.mean(err**2, axis=0))
    return {
        "rmse": rmse.tolist(),
        "overall_rmse": float(np.sqrt(np.mean(err**2))),
        "abs_mean": np.mean(np.abs(err), axis=0).tolist(),
        "abs_var": np.var(np.abs(err), axis=0).tolist(),
    }


def fit_method(
    method: str,
    x: np.ndarray,
    *,
    seed: int,
    quick: bool = False,
    noise_model: str = "diagonal",
    **overrides,
) -> FitOutput:
    """Fit one method with model selection (:data:`gcmfa.inference.fit.FIT_METHODS`).

    ``overrides`` name :class:`~gcmfa.inference.fit.FitOptions` or
    :class:`~gcmfa.inference.selection.SearchConfig` fields. The library's defaults but for the
    capacity (S <= 16, d_max = 3, the user's ``--max-components 16 --max-latent-dim 3``) and the
    quick mode's shorter fits (``docs/decisions.md``, "S-curve experiment").
    """
    fields = dict(max_components=16, max_latent_dim=3, seed=seed, noise=noise_model)
    search = {}
    if quick:
        fields.update(max_iter=150, tol=1e-5)
        search["max_failures"] = 12
    for name, value in overrides.items():
        (search if name in _SEARCH_FIELDS else fields)[name] = value
    base = FIT_METHODS[method].search
    options = FitOptions(**fields, search=dataclasses.replace(base, **search))
    return FIT_METHODS[method].fit(x, options)


def evaluate(params, noisy: np.ndarray, clean: np.ndarray) -> dict:
    """Reconstruction errors of f_g->x(f_x->g(noisy)) against the clean and the noisy points."""
    p = type(params)(*(jnp.asarray(a) for a in params))
    g = data_to_latent(p, jnp.asarray(noisy)).mean
    recon = np.asarray(latent_to_data(p, g))
    return {
        "vs_clean": reconstruction_errors(recon, clean),
        "vs_noisy": reconstruction_errors(recon, noisy),
        "embedding": np.asarray(g),
        "reconstruction": recon,
    }


def run_one(
    generator: str,
    seed: int,
    *,
    n: int = 1200,
    noise: float = 0.06,
    quick: bool = False,
    methods=METHODS,
    **kwargs,
) -> dict:
    """Fit both methods on one data set and evaluate them; returns a JSON-able dict (+ arrays)."""
    noisy, clean, t = make_data(generator, n, noise, seed)
    out = {
        "generator": generator,
        "seed": seed,
        "n": n,
        "noise": noise,
        "noise_model": kwargs.get("noise_model", "diagonal"),
        "floor": noise_floor(generator, noisy, clean),
        "methods": {},
    }
    arrays = {"noisy": noisy, "clean": clean, "t": t}
    for method in methods:
        t0 = time.perf_counter()
        fo = fit_method(method, noisy, seed=seed, quick=quick, **kwargs)
        seconds = time.perf_counter() - t0
        ev = evaluate(fo.fitted.params, noisy, clean)
        arrays[f"{method}/embedding"] = ev.pop("embedding")
        arrays[f"{method}/reconstruction"] = ev.pop("reconstruction")
        arrays[f"{method}/params"] = fo.fitted.params
        out["methods"][method] = {
            "num_components": fo.summary["num_components"],
            "latent_dim": fo.summary["latent_dim"],
            "elbo": fo.summary["elbo"],
            "iterations": fo.summary["iterations"],
            "splits_tried": fo.summary["splits_tried"],
            "splits_accepted": fo.summary["splits_accepted"],
            "seconds": seconds,
            "ard": fo.fitted.meta.get("ard_rule", {}),
            **ev,
        }
    return out, arrays


def aggregate(runs: list[dict]) -> dict:
    """Mean and sd over seeds of the per-coordinate RMSEs, floors and ratios, per generator/method."""
    table = {}
    for gen in sorted({r["generator"] for r in runs}):
        rs = [r for r in runs if r["generator"] == gen]
        entry = {"seeds": [r["seed"] for r in rs]}
        for kind in ("vs_clean", "vs_noisy"):
            floors = np.array([r["floor"][kind] for r in rs])
            entry[f"floor_{kind}"] = floors.mean(axis=0).tolist()
            entry[f"floor_overall_{kind}"] = float(
                np.mean([r["floor"][f"overall_{kind}"] for r in rs])
            )
        for method in rs[0]["methods"]:
            m = {}
            for kind in ("vs_clean", "vs_noisy"):
                rm = np.array([r["methods"][method][kind]["rmse"] for r in rs])
                fl = np.array([r["floor"][kind] for r in rs])
                m[f"rmse_{kind}_mean"] = rm.mean(axis=0).tolist()
                m[f"rmse_{kind}_sd"] = rm.std(axis=0).tolist()
                m[f"ratio_to_floor_{kind}"] = (rm / fl).mean(axis=0).tolist()
                m[f"abs_mean_{kind}"] = np.mean(
                    [r["methods"][method][kind]["abs_mean"] for r in rs], axis=0
                ).tolist()
                m[f"abs_var_{kind}"] = np.mean(
                    [r["methods"][method][kind]["abs_var"] for r in rs], axis=0
                ).tolist()
            m["num_components"] = [r["methods"][method]["num_components"] for r in rs]
            m["latent_dim"] = [r["methods"][method]["latent_dim"] for r in rs]
            m["seconds"] = [r["methods"][method]["seconds"] for r in rs]
            entry[method] = m
        ours, post = entry.get("vbgcmfa"), entry.get("post-coordination")
        if ours and post:
            entry["ours_below_post_every_coordinate_vs_clean"] = bool(
                np.all(np.array(ours["rmse_vs_clean_mean"]) < np.array(post["rmse_vs_clean_mean"]))
            )
            entry["ours_below_post_every_coordinate_vs_noisy"] = bool(
                np.all(np.array(ours["rmse_vs_noisy_mean"]) < np.array(post["rmse_vs_noisy_mean"]))
            )
        table[gen] = entry
    return table


def _ellipse(ax, mean2, cov2, **kw):
    from matplotlib.patches import Ellipse

    vals, vecs = np.linalg.eigh(cov2)
    vals = np.maximum(vals, 1e-12)
    angle = np.degrees(np.arctan2(vecs[1, -1], vecs[0, -1]))
    ax.add_patch(
        Ellipse(mean2, 4 * np.sqrt(vals[-1]), 4 * np.sqrt(vals[0]), angle=angle, fill=False, **kw)
    )


def figure(arrays: dict, path: str | os.PathLike, title: str = "") -> Path:
    """A Fig. 3-like figure: data coloured by the manifold coordinate with each method's
    components (2-sd ellipses of $\\Lambda_s\\Sigma_s\\Lambda_s^T$ projected on x-z), and the 2-D
    embeddings with the components' latent ellipses ($\\kappa_s$, $\\Sigma_s$)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    methods = [m for m in METHODS if f"{m}/params" in arrays]
    fig = plt.figure(figsize=(5 * len(methods), 9))
    t, noisy = arrays["t"], arrays["noisy"]
    for col, method in enumerate(methods):
        p = arrays[f"{method}/params"]
        ax = fig.add_subplot(2, len(methods), col + 1, projection="3d")
        ax.scatter(noisy[:, 0], noisy[:, 2], noisy[:, 1], c=t, s=3, cmap="viridis")
        cov = np.einsum("sik,skl,sjl->sij", p.loadings, _full(p.latent_variances), p.loadings)
        for s in range(p.weights.shape[0]):
            vals, vecs = np.linalg.eigh(cov[s])
            for k in (-1, -2):
                axis = 2 * np.sqrt(max(vals[k], 0)) * vecs[:, k]
                seg = np.stack([p.means[s] - axis, p.means[s] + axis])
                ax.plot(seg[:, 0], seg[:, 2], seg[:, 1], color="crimson", lw=1)
        ax.set_title(f"{method}: S={p.weights.shape[0]}, d={p.centres.shape[1]}")
        ax.set_xlabel("x")
        ax.set_ylabel("z")
        ax.set_zlabel("height")
        ax2 = fig.add_subplot(2, len(methods), len(methods) + col + 1)
        g = arrays[f"{method}/embedding"]
        if g.shape[1] >= 2:
            ax2.scatter(g[:, 0], g[:, 1], c=t, s=3, cmap="viridis")
            sig = _full(p.latent_variances)
            for s in range(p.weights.shape[0]):
                _ellipse(ax2, p.centres[s, :2], sig[s, :2, :2], color="crimson", lw=1)
        else:
            ax2.scatter(g[:, 0], t, c=t, s=3, cmap="viridis")
        ax2.set_title(f"{method}: embedding g")
        ax2.set_aspect("equal", adjustable="datalim")
    if title:
        fig.suptitle(title)
    fig.tight_layout()
    path = Path(path)
    with atomic_file(path) as tmp:
        fig.savefig(tmp, dpi=110, format="png")
    plt.close(fig)
    return path


def _full(latent_variances: np.ndarray) -> np.ndarray:
    lv = np.asarray(latent_variances)
    if lv.ndim == 2:
        return np.einsum("sk,kl->skl", lv, np.eye(lv.shape[1]))
    return lv


def run(
    out_dir: str | os.PathLike | None = None,
    *,
    generators=GENERATORS,
    seeds=(0, 1, 2, 3, 4),
    n: int = 1200,
    noise: float = 0.06,
    quick: bool = False,
    methods=METHODS,
    progress=None,
    short_fits: bool = False,
    **kwargs,
) -> dict:
    """Run the experiment; write ``scurve.json`` and ``scurve_<generator>.png`` into ``out_dir``.

    ``quick`` (the demo): one seed, one generator, shorter fits. ``short_fits``: shorter fits
    (150 sweeps per re-convergence, tol 1e-5, 12 consecutive failed splits) on all the seeds and generators.
    """
    if quick:
        generators, seeds = generators[:1], seeds[:1]
    quick = quick or short_fits
    runs, figures = [], {}
    for gen in generators:
        for seed in seeds:
            res, arrays = run_one(
                gen, seed, n=n, noise=noise, quick=quick, methods=methods, **kwargs
            )
            runs.append(res)
            if progress is not None:
                progress(res)
            if out_dir is not None and seed == seeds[0]:
                figures[gen] = str(
                    figure(
                        arrays,
                        Path(out_dir) / f"scurve_{gen}.png",
                        title=f"S-curve ({gen}), seed {seed}, noise {noise}",
                    )
                )
    result = {
        "config": {
            "n": n,
            "noise": noise,
            "seeds": list(seeds),
            "generators": list(generators),
            "quick": quick,
            "restarts": int(kwargs.get("restarts", 1)),
        },
        "table": aggregate(runs),
        "runs": runs,
        "figures": figures,
    }
    if out_dir is not None:
        path = Path(out_dir) / "scurve.json"
        with atomic_file(path) as tmp:
            tmp.write_text(json.dumps(result, indent=1))
    return result


def format_table(table: dict, kind: str = "vs_clean") -> str:
    """Markdown Table 4 analogue: per generator and method, reconstruction RMSE per coordinate
    against the noise-free points (``kind="vs_clean"``) or the noisy training points
    (``"vs_noisy"``, Table 4's own comparison), mean (sd) over seeds, the ratio to the matching
    noise floor per coordinate and overall, and S, d per seed."""
    lines = [
        "| generator | method | S | d | x | height | z | ratio to floor (x / h / z) | overall ratio |",
        "|---|---|---|---|---|---|---|---|---|",
    ]
    for gen, row in table.items():
        floor = row[f"floor_{kind}"]
        for method in METHODS:
            if method not in row:
                continue
            m = row[method]
            cells = [
                f"{mu:.4f} ({sd:.4f})"
                for mu, sd in zip(m[f"rmse_{kind}_mean"], m[f"rmse_{kind}_sd"], strict=True)
            ]
            ratio = " / ".join(f"{r:.2f}" for r in m[f"ratio_to_floor_{kind}"])
            overall = np.sqrt(np.mean(np.square(m[f"rmse_{kind}_mean"])))
            s = ", ".join(str(v) for v in m["num_components"])
            d = ", ".join(str(v) for v in m["latent_dim"])
            lines.append(
                f"| {gen} | {method} | {s} | {d} | {' | '.join(cells)} | {ratio} "
                f"| {overall / row[f'floor_overall_{kind}']:.2f} |"
            )
        lines.append(
            f"| {gen} | noise floor | | | "
            + " | ".join(f"{f:.4f}" for f in floor)
            + f" | 1 | 1 ({row[f'floor_overall_{kind}']:.4f}) |"
        )
    return "\n".join(lines)
