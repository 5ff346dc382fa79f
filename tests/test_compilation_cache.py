"""The command line's persistent compilation cache: a second ``gcmfa fit`` compiles nothing new."""

import os
import subprocess
import sys

import numpy as np

from gcmfa.cli import cache_dir


def _fit(tmp_path, cache, out):
    # every program is stored (no compile-time threshold), so which ones are is not a matter of
    # how long each took to compile on a busy machine
    env = {**os.environ, "GCMFA_CACHE": str(cache), "JAX_ENABLE_X64": "0",
           "JAX_PERSISTENT_CACHE_MIN_COMPILE_TIME_SECS": "0"}  # fmt: skip
    env.pop("XLA_FLAGS", None)
    argv = [sys.executable, "-m", "gcmfa.cli", "fit", str(tmp_path / "x.npy"), "--out",
            str(tmp_path / out), "--components", "2", "--latent-dim", "1"]  # fmt: skip
    done = subprocess.run(argv, env=env, capture_output=True, text=True, timeout=300)
    assert done.returncode == 0, done.stderr
    return sorted(p.name for p in cache.rglob("*") if p.is_file())


def test_second_fit_reuses_every_compiled_program(tmp_path):
    rng = np.random.default_rng(0)
    t = rng.uniform(-1, 1, 200)
    np.save(tmp_path / "x.npy", np.stack([t, t**2, 0.5 * t], 1) + 0.05 * rng.standard_normal((200, 3)))
    cache = tmp_path / "cache"
    first = _fit(tmp_path, cache, "a.npz")
    assert first, "the first fit stored no compiled program"
    second = _fit(tmp_path, cache, "b.npz")
    assert second == first, f"the second fit compiled {sorted(set(second) - set(first))}"


def test_cache_folder_follows_the_environment(monkeypatch, tmp_path):
    monkeypatch.setenv("GCMFA_CACHE", str(tmp_path / "c"))
    assert cache_dir() == tmp_path / "c"
    monkeypatch.setenv("GCMFA_CACHE", "off")
    assert cache_dir() is None
    monkeypatch.delenv("GCMFA_CACHE")
    monkeypatch.setenv("XDG_CACHE_HOME", str(tmp_path / "xdg"))
    assert cache_dir() == tmp_path / "xdg" / "gcmfa" / "jax"
