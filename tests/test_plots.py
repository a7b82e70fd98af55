"""Tests of cvgnav.plots: the thesis figures and the rate-sweep figure are written, complete and never clobber."""

from __future__ import annotations

import base64
import io
import math

import numpy as np
import pytest
from matplotlib.image import imread

from cvgnav import lsq, plots, thesis
from cvgnav.errors import InputError
from cvgnav.logio import TurntableLog
from cvgnav.params import SEED_GYRO
from cvgnav.profiles import ConstantRate
from cvgnav.simulate import simulate
from cvgnav.units import DEG

K = SEED_GYRO.bryan_factor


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
    result = thesis.correct_thesis(log, bryan_factor=K) if method == "batch" else lsq.correct_lsq(log, bryan_factor=K)
    paths = plots.thesis_figures(result, tmp_path)
    assert [p.name for p in paths] == list(plots.THESIS_FIGURE_NAMES)
    for path in paths:
        assert _is_drawn_png(path) > 0.002, path.name
    assert not list(tmp_path.glob(".*.tmp*"))  # no temporary files left behind


def test_thesis_figures_never_overwrite_without_force(log, tmp_path):
    result = thesis.correct_thesis(log, bryan_factor=K)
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
        plots.thesis_figures(thesis.correct_thesis(log, bryan_factor=K), tmp_path / "missing")


def test_rate_sweep_figure(tmp_path):
    rates = np.array([30.0, 60.0, 180.0, 720.0])
    closed = 1.0 / rates
    path = plots.rate_sweep_figure(
        rates, {"closed form": closed, "fit": closed * 0.99}, tmp_path / "sweep.png", sigmas={"fit": closed * 0.01}
    )
    assert path.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    with pytest.raises(InputError, match="already exists"):
        plots.rate_sweep_figure(rates, {"closed form": closed}, path)


def test_png_base64_of_a_new_figure_decodes():
    fig = plots.new_figure((4.0, 3.0), dpi=50)
    fig.add_subplot(1, 1, 1).plot([0, 1], [0, 1])
    raw = base64.b64decode(plots.png_base64(fig), validate=True)
    image = imread(io.BytesIO(raw), format="png")
    assert image.shape[:2] == (150, 200)


def test_sigma_bands_span_the_sigma_multiples():
    fig = plots.new_figure()
    ax = fig.add_subplot(1, 1, 1)
    x = np.linspace(0.0, 1.0, 11)
    sigma = 0.1 + x
    plots.sigma_bands(ax, x, 2.0, sigma, levels=(1.0, 3.0))
    bands = ax.collections
    assert [b.get_label() for b in bands] == ["1 sigma", "3 sigma"]
    for band, n in zip(bands, (1.0, 3.0), strict=True):
        y = band.get_paths()[0].vertices[:, 1]
        assert y.min() == pytest.approx(2.0 - n * sigma.max()) and y.max() == pytest.approx(2.0 + n * sigma.max())


def test_panel_note_writes_inside_the_axes():
    fig = plots.new_figure()
    ax = fig.add_subplot(1, 1, 1)
    plots.panel_note(ax, "EKF: off scale")
    (text,) = ax.texts
    assert text.get_text() == "EKF: off scale" and text.get_transform() == ax.transAxes


def test_allan_axes_label_each_curve_with_its_read_off():
    from cvgnav.allan import allan_deviation, noise_terms
    from cvgnav.units import DEG_PER_RT_H

    rng = np.random.default_rng(4)
    n, dt = 20_001, 0.01
    density = 0.5 * DEG_PER_RT_H
    angle = np.concatenate([[0.0], np.cumsum(density * math.sqrt(dt) * rng.standard_normal(n - 1))])
    adev = allan_deviation(np.arange(n) * dt, angle)
    fig = plots.new_figure()
    ax = fig.add_subplot(1, 1, 1)
    plots.allan_axes(ax, {"white rate": adev, "again": adev}, {"white rate": noise_terms(adev)})
    labels = [t.get_text() for t in ax.get_legend().get_texts()]
    assert labels[0].startswith("white rate: N = 0.5") and labels[1] == "again"
    assert ax.get_xscale() == "log" and ax.get_yscale() == "log"
    # the slope -1/2 line read off passes through N at tau = 1 s (deg/h = 60 * N in deg/sqrt(h))
    dashed = [line for line in ax.get_lines() if line.get_linestyle() == "--"]
    (arw,) = dashed
    tau, sigma = arw.get_data()
    assert np.interp(0.0, np.log(tau), np.log(sigma)) == pytest.approx(math.log(0.5 * 60), abs=0.03)
