"""Suite-wide test setup.

x64 is enabled before any array is created, so bounds are compared in float64 (DESIGN §8); library
code defaults to float32 and takes a dtype option, which tests of the float32 path pass explicitly.
Matplotlib draws off-screen.

The suite's time is mostly XLA compiling small programs that then run for milliseconds, so the
tests ask XLA for its cheapest CPU code generation (LLVM -O0, no expensive passes): measured on the
2-core machine, 20-30 % less time on the compile-bound tests (the optimisation level changes code
speed, not the float semantics; the S = 1 SVI agreement test printed the same errors with and
without). An ``XLA_FLAGS`` already set is left alone.

The command line's persistent compilation cache is off in the suite (``GCMFA_CACHE=off``): the
in-process CLI tests would otherwise share one cache folder across tests and runs;
``tests/test_compilation_cache.py`` checks the cache itself in a fresh process.
"""

import os

os.environ.setdefault("MPLBACKEND", "Agg")
os.environ.setdefault("GCMFA_FAST", "1")
os.environ.setdefault("GCMFA_CACHE", "off")
os.environ.setdefault(
    "XLA_FLAGS", "--xla_backend_optimization_level=0 --xla_llvm_disable_expensive_passes=true"
)

import jax  # noqa: E402

jax.config.update("jax_enable_x64", True)
jax.config.update("jax_default_matmul_precision", "highest")
