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
# # The S-curve (paper Sect. 5.3): Table 4 and Fig. 3 analogues
#
# VBGCMFA against post-coordination (VBMFA, then the Teh-Roweis alignment) on the noisy S-curve,
# through `gcmfa.experiments.scurve` (the same code as `gcmfa demo` and `bench/scurve.py`).
# Reconstruction errors per coordinate are compared with the measured noise floors.

# %%
import os
from pathlib import Path

import jax

jax.config.update("jax_enable_x64", True)

import pandas as pd
from IPython.display import Image, display

from gcmfa.experiments import scurve

FAST = os.environ.get("GCMFA_FAST", "0") == "1"
FIGURES = Path(os.environ.get("GCMFA_FIGURES", "figures"))
FIGURES.mkdir(parents=True, exist_ok=True)

# %%
result = scurve.run(
    FIGURES,
    generators=("roweis",) if FAST else scurve.GENERATORS,
    seeds=(0,) if FAST else (0, 1, 2, 3, 4),
    n=300 if FAST else 1200,
    quick=FAST,
    methods=("vbgcmfa",) if FAST else scurve.METHODS,
)

# %% [markdown]
# ## Table 4 analogue (RMSE per coordinate; mean over seeds)

# %%
rows = []
for run in result["runs"]:
    for method, m in run["methods"].items():
        rows.append(
            {
                "generator": run["generator"],
                "seed": run["seed"],
                "method": method,
                "S": m["num_components"],
                "d": m["latent_dim"],
                "F": m["elbo"],
                "seconds": m["seconds"],
            }
        )
pd.DataFrame(rows)

# %%
result["table"]

# %% [markdown]
# ## Fig. 3 analogue

# %%
for path in result["figures"].values():
    display(Image(filename=path))
