"""Tests of cvgnav.plots: the thesis figures and the rate-sweep figure are written, complete and never clobber."""

from __future__ import annotations

import numpy as np
import pytest
from matplotlib.image import imread

from cvgnav import batch, plots
from cvgnav.errors import InputError
from cvgnav.logio import TurntableLog
from cvgnav.params import SEED_GYRO
from cvgnav.profiles import ConstantRate
from cvgnav.simulate import simulate
from cvgnav.units import DEG


@pytest.fixture(scope="module")
def log():
    result = simulate(
        SEED_GYRO, ConstantRate(180 * DEG), duration=20.0, sample_rate=500.0, rng=np.random.default_rng(3)
    )
    return TurntableLog.from_simulation(result)


def _is_drawn_png(path):
    assert path.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    image = imread(path)
    assert image.shape[0] > 300 and image.shape[1] > 400
    # something is drawn: the thick data lines (Matlab blue, orange, red) cover a real part of the image
    drawn = np.zeros(image.shape[:2], dtype=bool)
    for color in (plots.MATLAB_BLUE, plots.MATLAB_ORANGE, (1.0, 0.0, 0.0)):
        drawn |= np.all(np.abs(image[..., :3] - np.array(color)) < 0.08, axis=-1)
    return drawn.mean()


@pytest.mark.parametrize("method", ["batch", "lsq"])
def test_thesis_figures_written_in_order(log, tmp_path, method):
    result = batch.correct_thesis(log) if method == "batch" else batch.correct_lsq(log)
    paths = plots.thesis_figures(result, tmp_path)
    assert [p.name for p in paths] == list(plots.THESIS_FIGURE_NAMES)
    for path in paths:
        assert _is_drawn_png(path) > 0.002, path.name
    assert not list(tmp_path.glob(".*.tmp*"))  # no temporary files left behind


def test_thesis_figures_never_overwrite_without_force(log, tmp_path):
    result = batch.correct_thesis(log)
    existing = tmp_path / plots.THESIS_FIGURE_NAMES[3]
    existing.write_text("user file")
    with pytest.raises(InputError, match="already exists"):
        plots.thesis_figures(result, tmp_path)
    assert existing.read_text() == "user file"
    assert not (tmp_path / plots.THESIS_FIGURE_NAMES[0]).exists()  # refused before writing anything
    paths = plots.thesis_figures(result, tmp_path, force=True)
    assert _is_drawn_png(paths[3]) > 0.002


def test_thesis_figures_reject_other_results_and_missing_folder(log, tmp_path):
    with pytest.raises(InputError, match="batch and lsq"):
        plots.thesis_figures(object(), tmp_path)
    with pytest.raises(InputError, match="not a folder"):
        plots.thesis_figures(batch.correct_thesis(log), tmp_path / "missing")


def test_rate_sweep_figure(tmp_path):
    rates = np.array([30.0, 60.0, 180.0, 720.0])
    closed = 1.0 / rates
    path = plots.rate_sweep_figure(
        rates, {"closed form": closed, "fit": closed * 0.99}, tmp_path / "sweep.png", sigmas={"fit": closed * 0.01}
    )
    assert path.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    with pytest.raises(InputError, match="already exists"):
        plots.rate_sweep_figure(rates, {"closed form": closed}, path)
