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
# # Swapping a prior
#
# Priors are objects (`gcmfa.models.priors`): replace one field of the `GCMFAPrior` and fit again.
# A smaller Dirichlet concentration favours fewer components; the ARD Gamma sets how strongly
# unused loading columns are shrunk. A non-conjugate prior (LogNormal on the ARD precisions) runs in
# SVI, while CAVI refuses it with a clear `NotImplementedError`.

# %%
import os
from dataclasses import replace
from pathlib import Path

import jax

jax.config.update("jax_enable_x64", True)

import jax.numpy as jnp
import matplotlib.pyplot as plt
import numpy as np

from gcmfa.experiments.scurve import make_data
from gcmfa.inference import cavi_driver, svi
from gcmfa.inference.fit import FitOptions, fit_vbgcmfa
from gcmfa.inference.selection import VBGCMFA_SEARCH
from gcmfa.models.priors import DirichletPrior, GammaPrior, LogNormalPrior, default_prior
from gcmfa.models.types import GCMFAConfig

FAST = os.environ.get("GCMFA_FAST", "0") == "1"
FIGURES = Path(os.environ.get("GCMFA_FIGURES", "figures"))
FIGURES.mkdir(parents=True, exist_ok=True)

# %%
N = 200 if FAST else 1200
x, clean, t = make_data("roweis", N, 0.06, seed=0)
base = default_prior(x, 3, dtype=jnp.float64)
one = jnp.ones((), jnp.float64)
variants = {
    "default": base,
    "Dirichlet u*=1e-3": base._replace(weights=DirichletPrior(1e-3 * one)),
    "ARD Gamma(1, 1e-3)": base._replace(ard=GammaPrior(shape=one, rate=1e-3 * one)),
}
if FAST:
    variants.pop("ARD Gamma(1, 1e-3)")
chosen = {}
for name, prior in variants.items():
    options = FitOptions(
        prior=prior,
        max_components=4 if FAST else 16,
        max_latent_dim=3,
        init="lle",
        seed=0,
        dtype=jnp.float64,
        max_iter=100 if FAST else 500,
        tol=1e-5 if FAST else 1e-6,
        search=replace(VBGCMFA_SEARCH, max_failures=2 if FAST else 20),
    )
    out = fit_vbgcmfa(x, options)
    chosen[name] = (out.summary["num_components"], out.summary["latent_dim"], out.summary["elbo"])
    print(f"{name:>22}: S = {chosen[name][0]}, d = {chosen[name][1]}, F = {chosen[name][2]:.2f}")

# %%
fig, ax = plt.subplots(figsize=(6, 3))
names = list(chosen)
ax.bar(np.arange(len(names)) - 0.2, [chosen[n][0] for n in names], 0.4, label="S")
ax.bar(np.arange(len(names)) + 0.2, [chosen[n][1] for n in names], 0.4, label="d")
ax.set_xticks(np.arange(len(names)), names, fontsize=8)
ax.legend()
fig.tight_layout()
fig.savefig(FIGURES / "swapping_priors_structure.png", dpi=100)

# %% [markdown]
# ## A non-conjugate prior: SVI yes, CAVI no

# %%
lognormal = base._replace(ard=LogNormalPrior(loc=0.0 * one, scale=one))
config = GCMFAConfig(2, 2, x.shape[1])
try:
    cavi_driver.fit_cavi(x, config, lognormal, svi.cavi_start(x, config, base), dtype=jnp.float64)
except NotImplementedError as err:
    print("CAVI:", err)
params, trace, times = svi.fit_svi(
    jax.random.PRNGKey(0),
    jnp.asarray(x),
    config,
    lognormal,
    num_steps=200 if FAST else 3000,
    lr=0.01,
)
print("SVI with a LogNormal ARD prior: last ELBO estimates", np.round(trace[-5:], 1))
fig, ax = plt.subplots(figsize=(6, 3))
ax.plot(times, trace, lw=0.8)
ax.set_ylim(np.percentile(trace, 5), trace.max() + 10)
ax.set_xlabel("seconds")
ax.set_ylabel("ELBO estimate")
ax.set_title("SVI, LogNormal prior on the ARD precisions")
fig.tight_layout()
fig.savefig(FIGURES / "swapping_priors_lognormal_svi.png", dpi=100)
