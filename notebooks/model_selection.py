# ---
# jupyter:
#   jupytext:
#     formats: py:percent
#     text_representation:
#       extension: .py
#       format_name: percent
#       format_version: '1.3'
#   kernelspec:
#     display_name: Python 3
#     language: python
#     name: python3
# ---

# %% [markdown]
# # Model selection: how VBGCMFA chooses S and d
#
# Split proposals are accepted only if the converged bound F increases (Sect. 5.1); the latent
# dimension is read from the ARD posteriors. This notebook shows F over the selection steps with
# accepted and rejected splits, a forest plot of the ARD precisions $E[\rho]$, a Hinton-style map of
# the loadings, and the chosen S and d. `GCMFA_FAST=1` runs it at toy size.

# %%
import os
from dataclasses import replace
from pathlib import Path

import jax

jax.config.update("jax_enable_x64", True)

import arviz as az
import matplotlib.pyplot as plt
import numpy as np

from gcmfa.experiments.scurve import make_data
from gcmfa.inference.diagnostics import summary, to_inference_data
from gcmfa.inference.fit import FitOptions, fit_vbgcmfa
from gcmfa.inference.selection import VBGCMFA_SEARCH

FAST = os.environ.get("GCMFA_FAST", "0") == "1"
FIGURES = Path(os.environ.get("GCMFA_FIGURES", "figures"))
FIGURES.mkdir(parents=True, exist_ok=True)

# %%
N = 300 if FAST else 1200
x, clean, t = make_data("roweis", N, 0.06, seed=0)
options = FitOptions(
    max_components=4 if FAST else 16,
    max_latent_dim=3,
    init="lle",
    seed=0,
    max_iter=100 if FAST else 500,
    tol=1e-5 if FAST else 1e-6,
    search=replace(VBGCMFA_SEARCH, max_failures=2 if FAST else 20),
)
out = fit_vbgcmfa(x, options)
S, d = out.summary["num_components"], out.summary["latent_dim"]
print(f"chosen S = {S}, d = {d}, F = {out.summary['elbo']:.2f}")

# %% [markdown]
# ## F over the selection steps
# Each record is one proposal (split, merge or death) re-converged by CAVI; green = accepted.

# %%
history = out.fitted.history
sweeps = np.cumsum([r.get("iterations", 0) or 0 for r in history])
elbo = np.array([np.nan if r.get("elbo_after") is None else r["elbo_after"] for r in history])
accepted = np.array([bool(r.get("accepted")) for r in history])
fig, ax = plt.subplots(figsize=(7, 4))
ax.plot(sweeps, np.where(accepted, elbo, np.nan), "o-", color="tab:green", label="accepted")
ax.plot(sweeps[~accepted], elbo[~accepted], "x", color="tab:red", label="rejected")
ax.set_xlabel("CAVI sweeps (cumulative)")
ax.set_ylabel("F (nats)")
ax.legend()
fig.tight_layout()
fig.savefig(FIGURES / "model_selection_elbo.png", dpi=100)

# %% [markdown]
# ## ARD precisions $E[\rho_{s,j}]$: forest plot from draws of q

# %%
idata = to_inference_data(
    out.fitted.posterior,
    num_draws=200 if FAST else 1000,
    elbo_trace=out.summary["elbo_trace"],
    history=history,
)
axes = az.plot_forest(
    idata, var_names=["ard_precision"], combined=True, figsize=(7, 2 + 0.4 * S * d)
)
plt.gcf().savefig(FIGURES / "model_selection_ard_forest.png", dpi=100, bbox_inches="tight")
summary(idata, var_names=["ard_precision", "weights"])

# %% [markdown]
# ## Hinton-style map of $E[\Lambda_s]$ (all d_max columns; pruned ones are zero)


# %%
def hinton(ax, matrix):
    """Squares with area proportional to |value|; white positive, black negative."""
    ax.set_facecolor("gray")
    vmax = np.abs(matrix).max() or 1.0
    for (i, j), v in np.ndenumerate(matrix):
        size = np.sqrt(abs(v) / vmax)
        ax.add_patch(
            plt.Rectangle(
                (j - size / 2, i - size / 2), size, size, color="white" if v > 0 else "black"
            )
        )
    ax.set_xlim(-0.5, matrix.shape[1] - 0.5)
    ax.set_ylim(matrix.shape[0] - 0.5, -0.5)
    ax.set_aspect("equal")


post = out.fitted.posterior
active = np.asarray(post.active, bool)
loadings = np.asarray(post.loadings.mean)[active][:, :, :-1]  # (S, D, d_max)
fig, axes = plt.subplots(
    1, loadings.shape[0], figsize=(max(4.5, 1.2 * loadings.shape[0] + 1), 2.8), squeeze=False
)
for s, ax in enumerate(axes[0]):
    hinton(ax, loadings[s])
    ax.set_title(f"s={s}", fontsize=8)
    ax.set_xticks([])
    ax.set_yticks([])
fig.suptitle(
    f"E[Lambda_s]: rows D={loadings.shape[1]}, columns d_max={loadings.shape[2]}", fontsize=9
)
fig.savefig(FIGURES / "model_selection_hinton.png", dpi=100, bbox_inches="tight")
