"""Suite-wide test setup.

x64 is enabled before any array is created, so bounds are compared in float64 (DESIGN §8); library
code defaults to float32 and takes a dtype option, which tests of the float32 path pass explicitly.
Matplotlib draws off-screen.
"""

import os

os.environ.setdefault("MPLBACKEND", "Agg")
os.environ.setdefault("GCMFA_FAST", "1")

import jax  # noqa: E402

jax.config.update("jax_enable_x64", True)
jax.config.update("jax_default_matmul_precision", "highest")
