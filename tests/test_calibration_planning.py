"""Calibration planning (experiments/calibration_planning.py and its notebook): the plans, the rule, the story."""

import importlib.util
import json
import sys
from pathlib import Path

import matplotlib
import numpy as np
import pandas as pd
import pytest

ROOT = Path(__file__).resolve().parents[1]
NOTEBOOK = ROOT / "notebooks" / "calibration_planning.ipynb"


@pytest.fixture(scope="module")
def planning():
    spec = importlib.util.spec_from_file_location(
        "calibration_planning", ROOT / "experiments" / "calibration_planning.py"
    )
    module = importlib.util.module_from_spec(spec)
    sys.modules[spec.name] = module  # dataclasses look their module up there
    spec.loader.exec_module(module)
    yield module
    sys.modules.pop(spec.name, None)


def test_plans_log_the_table_angle_where_they_say(planning):
    t = np.arange(0.0, 200.0, 0.5)
    single = planning.Plan(20.0)
    assert single.name == "single 20 s" and single.kind == "single"
    assert np.array_equal(single.mask(t), t < 20.0)
    periodic = planning.Plan(2.0, 60.0)
    assert periodic.name == "2 s every 60 s" and periodic.kind == "periodic"
    assert np.flatnonzero(periodic.mask(t)).size == 4 * 4  # 0-2, 60-62, 120-122, 180-182 at 2 Hz
    both = planning.Plan(2.0, 60.0, first=20.0)
    assert both.name == "20 s + 2 s every 60 s" and both.kind == "first+periodic"
    assert np.array_equal(both.mask(t), (t < 20.0) | (np.mod(t, 60.0) < 2.0))


def test_the_recommendation_is_the_least_reference_time_that_meets_the_target(planning):
    summary = pd.DataFrame(
        {
            "plan": ["a", "b", "c", "d"],
            "kind": ["single", "single", "periodic", "first+periodic"],
            "reference_s": [10.0, 40.0, 8.0, 30.0],
            "residual_after": [1.5, 1.02, 1.3, 1.04],
            "residual_end": [2.0, 1.1, 1.01, 1.03],
            "convergence_s": [5.0, 5.0, np.nan, 5.0],
        }
    )
    table = planning.recommend(summary, targets=(1.05, 1.2)).set_index(["target", "score", "kind"])
    assert table.loc[(1.05, "residual_after", "any"), "plan"] == "d"  # b meets it too, with more reference
    assert table.loc[(1.05, "residual_after", "periodic"), "plan"] == "-"
    assert table.loc[(1.05, "residual_end", "any"), "plan"] == "c"
    assert table.loc[(1.2, "residual_end", "single"), "plan"] == "b"
    assert table.loc[(1.05, "residual_end", "single"), "plan"] == "-"


def test_the_notebook_tells_the_truth(tmp_path, monkeypatch):
    """Longer single references leave less; sparse fixes after a converged start keep the whole run at the floor."""
    matplotlib.use("Agg")
    monkeypatch.chdir(tmp_path)
    namespace = {"__name__": "__notebook__"}
    for cell in json.loads(NOTEBOOK.read_text())["cells"]:
        if cell["cell_type"] == "code":
            exec("".join(cell["source"]), namespace)
    import matplotlib.pyplot as plt

    assert len(plt.get_fignums()) >= 2
    plt.close("all")
    summary = namespace["summary"].set_index("plan")
    after = summary["residual_after"]
    assert after["single 5 s"] > after["single 20 s"] > after["single 60 s"]
    assert after["single 5 s"] > 3.0 and after["single 60 s"] < 1.05
    start_and_fixes = summary.loc["20 s + 2 s every 60 s"]
    assert start_and_fixes["residual_after"] < 1.05 and start_and_fixes["residual_end"] < 1.05
    assert summary.loc["single 20 s", "residual_end"] > 1.2  # the same start without the fixes: the drift grows
    assert 0.55 < start_and_fixes["inside_1sigma"] < 0.85  # its sigma is honest
    # fixes alone, from the start: the end of the run is at the floor, the start is not
    assert summary.loc["2 s every 60 s", "residual_end"] < 1.05 < 2.0 < summary.loc["2 s every 60 s", "residual_after"]
    best = namespace["recommendation"].set_index(["target", "score", "kind"]).loc[(1.05, "residual_after", "any")]
    assert best["plan"] == "20 s + 2 s every 60 s"
    meets = summary[summary["residual_after"] <= 1.05]
    assert best["reference_s"] == meets["reference_s"].min() < summary.loc["single 60 s", "reference_s"]
