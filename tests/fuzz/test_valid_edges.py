"""Valid inputs at the edges still succeed: the fewest rows, a single row, unicode paths, --force
over the command's own output."""

import json

import numpy as np
from harness import refused, run

from gcmfa.commands.inputs import MIN_ROWS
from gcmfa.inference.io import load_model


def test_minimum_rows_and_unicode_paths(tmp_path):
    folder = tmp_path / "données ünïcode 模型"
    folder.mkdir()
    x = np.random.default_rng(0).standard_normal((MIN_ROWS, 3))
    np.save(folder / "x é.npy", x)
    argv = ["fit", "x é.npy", "--out", "modèle.npz", "--max-components", "2", "--max-latent-dim",
            "2", "--init", "pca", "--max-iter", "30", "--json"]  # fmt: skip
    status, out, err = run(argv, folder)
    assert status == 0, err
    summary = json.loads(out.strip().splitlines()[-1])
    assert summary["num_components"] >= 1
    model = load_model(folder / "modèle.npz")
    np.save(folder / "one row.npy", x[:1])
    status, _, err = run(["embed", "modèle.npz", "one row.npy", "--out", "g ü.npy"], folder)
    assert status == 0, err
    g = np.load(folder / "g ü.npy")
    assert g.shape == (1, model.params.latent_dim) and np.all(np.isfinite(g))
    status, _, err = run(["reconstruct", "modèle.npz", "g ü.npy", "--out", "x ü.npy"], folder)
    assert status == 0, err
    assert np.load(folder / "x ü.npy").shape == (1, 3)
    # the same output again: refused without --force, replaced with it
    refused(["embed", "modèle.npz", "one row.npy", "--out", "g ü.npy"], folder, match="--force")
    status, _, err = run(["embed", "modèle.npz", "one row.npy", "--out", "g ü.npy", "--force"],
                         folder)  # fmt: skip
    assert status == 0, err
    # one row too few for a fit
    np.save(folder / "short.npy", x[:-1])
    refused(["fit", "short.npy", "--out", "m2.npz"], folder, match="too few rows")
