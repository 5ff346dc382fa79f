"""Execute every notebook (jupytext percent ``.py`` files in ``notebooks/``) at toy size.

Each notebook runs in this process with ``runpy`` (``GCMFA_FAST=1``, figures into a temporary
folder), the way numpyro's ``test_examples.py`` runs its scripts: in-process execution shares JAX's
compilation caches between notebooks, which a kernel per notebook (nbclient) would not. The test
checks that the notebook ran without error and wrote its figures. A cheap second test checks that
each file is a valid jupytext notebook without stored outputs.
"""

from pathlib import Path

import pytest

NOTEBOOKS = Path(__file__).resolve().parents[1] / "notebooks"
FIGURES = {
    "model_selection.py": [
        "model_selection_elbo.png",
        "model_selection_ard_forest.png",
        "model_selection_hinton.png",
    ],
    "inference_comparison.py": ["inference_comparison_elbo.png"],
    "swapping_priors.py": ["swapping_priors_structure.png", "swapping_priors_lognormal_svi.png"],
    "scurve.py": ["scurve_roweis.png"],
}


def test_every_notebook_is_listed():
    assert sorted(p.name for p in NOTEBOOKS.glob("*.py")) == sorted(FIGURES)


@pytest.mark.parametrize("name", sorted(FIGURES))
def test_notebook_is_jupytext_without_outputs(name):
    jupytext = pytest.importorskip("jupytext")
    nb = jupytext.read(NOTEBOOKS / name)
    code = [c for c in nb.cells if c.cell_type == "code"]
    assert len(code) >= 2
    assert all(not c.get("outputs") for c in code)
    assert any(c.cell_type == "markdown" for c in nb.cells)


@pytest.mark.parametrize("name", sorted(FIGURES))
def test_notebook_runs(name, tmp_path, monkeypatch):
    import runpy

    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    monkeypatch.setenv("GCMFA_FAST", "1")
    monkeypatch.setenv("GCMFA_FIGURES", str(tmp_path))
    monkeypatch.chdir(tmp_path)
    try:
        runpy.run_path(str(NOTEBOOKS / name), run_name="__main__")
    finally:
        plt.close("all")
    for fig in FIGURES[name]:
        path = tmp_path / fig
        assert path.exists(), f"{name} did not write {fig}"
        assert path.stat().st_size > 1000
