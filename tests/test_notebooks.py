"""Every notebook runs top to bottom (its code cells, in order, in one namespace)."""

import json
from pathlib import Path

import matplotlib
import pytest

NOTEBOOKS = sorted((Path(__file__).resolve().parents[1] / "notebooks").glob("*.ipynb"))


@pytest.mark.parametrize("path", NOTEBOOKS, ids=[p.name for p in NOTEBOOKS])
def test_notebook_runs(path, tmp_path, monkeypatch):
    matplotlib.use("Agg")
    monkeypatch.chdir(tmp_path)
    cells = json.loads(path.read_text())["cells"]
    import matplotlib.pyplot as plt

    namespace = {"__name__": "__notebook__"}
    code = [c for c in cells if c["cell_type"] == "code"]
    ran = 0
    for i, cell in enumerate(code):
        exec(compile("".join(cell["source"]), f"{path.name}[code cell {i}]", "exec"), namespace)
        ran += 1
    figures = len(plt.get_fignums())
    plt.close("all")
    assert ran == len(code) > 0
    assert figures >= 1  # a notebook that shows nothing is not a notebook


def test_quickstart_tells_the_truth(tmp_path, monkeypatch):
    """The quickstart's story holds: the calibration carried to a run without reference works."""
    import numpy as np

    matplotlib.use("Agg")
    monkeypatch.chdir(tmp_path)
    path = next(p for p in NOTEBOOKS if p.name == "quickstart.ipynb")
    namespace = {"__name__": "__notebook__"}
    for cell in json.loads(path.read_text())["cells"]:
        if cell["cell_type"] == "code":
            exec("".join(cell["source"]), namespace)
    import matplotlib.pyplot as plt

    plt.close("all")
    err, gyro, out = namespace["err"], namespace["gyro"], namespace["out"]
    assert np.sqrt(np.mean(err**2)) < 1.5 * gyro.readout_noise
    assert 0.6 < np.mean(np.abs(err) <= out.corrected_angle_sigma) < 0.76


def test_there_is_a_notebook():
    assert NOTEBOOKS


@pytest.mark.parametrize("path", NOTEBOOKS, ids=[p.name for p in NOTEBOOKS])
def test_notebook_is_paired_with_its_diffable_script(path):
    """Each notebook has a jupytext percent script beside it, with the same cells (review the .py in diffs)."""
    jupytext = pytest.importorskip("jupytext")
    script = path.with_suffix(".py")
    assert script.exists(), f"{script.name} missing: run jupytext --set-formats ipynb,py:percent {path.name}"
    cells = [(c["cell_type"], "".join(c["source"]).strip()) for c in json.loads(path.read_text())["cells"]]
    paired = [(c["cell_type"], "".join(c["source"]).strip()) for c in jupytext.read(script)["cells"]]
    assert paired == cells, f"{script.name} and {path.name} differ: run jupytext --sync {path.name}"
