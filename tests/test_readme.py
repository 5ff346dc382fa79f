"""The README's Python walk-through runs as written (in a scratch folder) and does what it says."""

import os
import re
from pathlib import Path

import numpy as np

README = Path(__file__).resolve().parents[1] / "README.md"


def _walkthrough() -> str:
    text = README.read_text()
    section = text.split("## A walk-through in Python", 1)[1]
    return re.search(r"```python\n(.*?)```", section, flags=re.S).group(1)


def test_the_walkthrough_runs(tmp_path, capsys):
    code = _walkthrough()
    assert len(code.strip().splitlines()) <= 30  # a walk-through, not a program
    here = os.getcwd()
    os.chdir(tmp_path)
    try:
        scope: dict = {}
        exec(compile(code, str(README), "exec"), scope)
    finally:
        os.chdir(here)
    printed = capsys.readouterr().out.strip().splitlines()[-1].split()
    S, d = scope["S"], scope["d"]
    assert 1 <= S <= 4 and 1 <= d <= 4 and [int(printed[0]), int(printed[1])] == [S, d]
    assert np.isfinite(scope["cavi"].summary["elbo"]) and np.isfinite(scope["svi"].summary["elbo"])
    assert scope["svi"].summary["num_components"] == S
    # the round trip x -> g -> x is closer to x than the mean pose is
    x, back = np.asarray(scope["x"]), np.asarray(scope["x_back"])
    assert np.mean((back - x) ** 2) < np.mean((x - x.mean(0)) ** 2)
    # the saved model loads back to the same parameters, and the tracker ran on every frame
    for a, b in zip(scope["params"], scope["cavi"].fitted.params, strict=True):
        np.testing.assert_array_equal(np.asarray(a), np.asarray(b))
    assert scope["track"].markers.shape == (8, 15, 3)
    assert 0.0 < float(printed[-1]) < 200.0  # mm, from the true start on a walk the model knows
    assert (tmp_path / "walk.npz").exists() and (tmp_path / "walk_seq" / "meta.json").exists()
