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
# # CAVI against NumPyro SVI on the same model
#
# Same data, same structure, same start. CAVI's bound F; the Monte Carlo ELBO of the mean-field
# guide (CAVI's family, q(s_n) enumerated in the guide) at CAVI's parameters, which must equal F;
# SVI with that guide and with an AutoNormal (a *collapsed* bound: a different objective). ELBO
# against wall-clock time, then the posterior moments side by side.

# %%
import os
from pathlib import Path

import jax

jax.config.update("jax_enable_x64", True)

import matplotlib.pyplot as plt
import pandas as pd

from gcmfa.experiments.inference_compare import compare, public
from gcmfa.experiments.scurve import make_data
from gcmfa.inference.diagnostics import summary, to_inference_data
from gcmfa.models.types import GCMFAConfig

FAST = os.environ.get("GCMFA_FAST", "0") == "1"
FIGURES = Path(os.environ.get("GCMFA_FIGURES", "figures"))
FIGURES.mkdir(parents=True, exist_ok=True)

# %%
N = 200 if FAST else 1200
x, clean, t = make_data("roweis", N, 0.06, seed=0)
config = GCMFAConfig(3 if FAST else 12, 2, 3)
result = compare(
    x,
    config,
    steps=300 if FAST else 5000,
    lr=0.01,
    num_particles=10 if FAST else 100,
    num_keys=3 if FAST else 5,
    max_iter=100 if FAST else 500,
)
report = public(result)
print({k: report[k] for k in ("cavi_elbo", "mc_elbo_at_cavi", "mc_elbo_se", "cavi_seconds")})
print("SVI:", report["svi_elbo"], report["svi_seconds"])
print("time to", round(report["target_elbo"], 2), ":", report["time_to_target"])

# %%
fig, ax = plt.subplots(figsize=(7, 4))
for method, trace in report["traces"].items():
    keep = [i for i, t in enumerate(trace["seconds"]) if t > 0]  # log axis: drop the t = 0 start
    ax.plot(
        [trace["seconds"][i] for i in keep], [trace["elbo"][i] for i in keep], label=method, lw=1
    )
ax.axhline(report["target_elbo"], color="gray", ls=":", label="common target")
ax.set_xscale("log")
lo = min(min(tr["elbo"][len(tr["elbo"]) // 10 :]) for tr in report["traces"].values())
ax.set_ylim(lo, max(report["cavi_elbo"], *report["svi_elbo"].values()) + 5)
ax.set_xlabel("wall-clock seconds (compilation excluded)")
ax.set_ylabel("ELBO (nats)")
ax.legend()
fig.tight_layout()
fig.savefig(FIGURES / "inference_comparison_elbo.png", dpi=100)

# %% [markdown]
# ## Posterior moments side by side (draws from each q)

# %%
draws = 200 if FAST else 1000
idata_cavi = to_inference_data(result["_state"], num_draws=draws, method="cavi")
idata_svi = to_inference_data(result["_svi_params"]["meanfield"], num_draws=draws)
idata_auto = to_inference_data(result["_svi_params"]["autonormal"], num_draws=draws)
names = ["weights", "noise_precision"]
table = pd.concat(
    {
        "cavi": summary(idata_cavi, var_names=names)[["mean", "sd"]],
        "svi-meanfield": summary(idata_svi, var_names=names)[["mean", "sd"]],
        "svi-autonormal": summary(idata_auto, var_names=names)[["mean", "sd"]],
    },
    axis=1,
)
table
