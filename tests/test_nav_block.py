"""The filterpy block: a filterpy filter built from it alone is cvgnav's filter (to 1e-9), at any offset."""

import doctest

import numpy as np
import pytest
from filterpy.kalman import ExtendedKalmanFilter

from cvgnav import nav_block
from cvgnav.ekf_model import EkfModel, EkfSettings
from cvgnav.ekf_run import run_filter
from cvgnav.errors import InputError
from cvgnav.nav_block import GyroBlock, block_diag
from cvgnav.params import SEED_GYRO
from cvgnav.profiles import ReferenceSegments, SineRate
from cvgnav.simulate import simulate
from cvgnav.units import DEG


@pytest.fixture(scope="module")
def log():
    sim = simulate(
        SEED_GYRO,
        SineRate(120 * DEG, 90 * DEG, 8.0),
        duration=12.0,
        sample_rate=100.0,
        reference=ReferenceSegments(((0.0, 6.0),)),
        rng=np.random.default_rng(7),
    )
    return sim.time, sim.gyro_angle, sim.measured_pattern_angle, sim.table_angle


def _model(**settings):
    return EkfModel.from_settings(
        EkfSettings(**settings), bryan_factor=SEED_GYRO.bryan_factor, readout_noise=SEED_GYRO.readout_noise
    )


def _filterpy_run(block, t, gyro, theta, table, *, extra=0, column=True):
    """A plain filterpy EKF whose state is `extra` random-walk states, then the block."""
    n = extra + block.dim
    kf = ExtendedKalmanFilter(dim_x=n, dim_z=1)
    head = np.zeros((extra, 1))
    kf.x = np.vstack([head, block.x0()]) if column else np.concatenate([head[:, 0], block.x0()[:, 0]])
    kf.P = block_diag(np.eye(extra) * 4.0, block.P0()) if extra else block.P0()
    kf.R = block.R()
    xs, Ps = np.empty((t.size, n)), np.empty((t.size, n, n))
    for i in range(t.size):
        if i:
            f, Fb, Qb = block.linearize(kf.x, t[i] - t[i - 1], theta[i - 1], theta[i])
            kf.F = block.place(np.eye(n), Fb)
            kf.Q = block.place(np.eye(n) * 1e-3, Qb) if extra else Qb
            kf.predict()
            assert np.allclose(np.ravel(kf.x)[block.slice], f, rtol=1e-12, atol=1e-15)  # x = F x is f(x)
        if np.isfinite(table[i]):
            kf.update(
                gyro[i] - table[i], block.HJacobian, block.hx, args=(theta[i], table[i]), hx_args=(theta[i], table[i])
            )
        assert np.shape(kf.x) == ((n, 1) if column else (n,))  # no broadcasting into (n, n)
        xs[i], Ps[i] = np.ravel(kf.x), kf.P
    return xs, Ps


@pytest.mark.parametrize("extra, column", [(0, True), (0, False), (2, True)])
def test_filterpy_filter_of_the_block_is_cvgnavs_filter(log, extra, column):
    t, gyro, theta, table = log
    model = _model()
    run = run_filter(model, time=t, gyro_angle=gyro, pattern_angle=theta, table_angle=table, keep_full=True)
    assert not run.gated.any() and run.updated.sum() > 500  # the block does not gate: none to gate here
    block = GyroBlock(model, offset=extra)
    assert block.linear and block.names == model.state_names
    xs, Ps = _filterpy_run(block, t, gyro, theta, table, extra=extra, column=column)
    s = block.slice
    sigma = np.sqrt(run.variance)
    assert np.max(np.abs(xs[:, s] - run.x) / sigma) < 1e-9
    scale = np.sqrt(run.variance[:, :, None] * run.variance[:, None, :])
    assert np.max(np.abs(Ps[:, s, s] - run.P) / scale) < 1e-9
    # the corrected angle and its sigma from the block's own output
    k = t.size - 1
    assert block.corrected_angle(xs[k], gyro[k], theta[k]) == pytest.approx(run.corrected_angle[k], abs=1e-12)
    sig = block.corrected_angle_sigma(xs[k], Ps[k], gyro[k], theta[k], updated=bool(run.updated[k]))
    assert sig == pytest.approx(run.corrected_angle_sigma[k], rel=1e-9)
    j = int(np.flatnonzero(run.updated)[-1])
    sig = block.corrected_angle_sigma(xs[j], Ps[j], gyro[j], theta[j], updated=True)
    assert sig == pytest.approx(run.corrected_angle_sigma[j], rel=1e-9)


def test_the_block_moves_with_its_offset_and_measures_the_gyro_error(log):
    t, _, theta, _ = log
    block = GyroBlock(_model(estimate_scale_factor_error=True), offset=3)
    assert not block.linear  # the scale-factor error multiplies the drift: F x is not f(x)
    rng = np.random.default_rng(3)
    xb = np.array([0.01, 0.012, -0.004, 1e-5, 2e-3])
    x = np.concatenate([rng.normal(size=3), xb])
    psi = 0.7
    # h_b and its Jacobian against finite differences, the reference's derivative too
    H = block.H(x, theta[5], psi)
    assert H.shape == (1, 8) and np.all(H[0, :3] == 0)
    for j in range(3, 8):
        dx = np.zeros(8)
        dx[j] = 1e-7
        numeric = (block.h(x + dx, theta[5], psi) - block.h(x - dx, theta[5], psi)) / 2e-7
        assert H[0, j] == pytest.approx(numeric, rel=1e-6, abs=1e-9)
    numeric = (block.h(x, theta[5], psi + 1e-6) - block.h(x, theta[5], psi - 1e-6)) / 2e-6
    assert block.dh_dreference(x) == pytest.approx(numeric, rel=1e-8)
    # the block's process reads only its part, wherever it sits
    f3, F3, Q3 = block.linearize(x, 0.01, theta[5], theta[6])
    f0, F0, Q0 = block.at(0).linearize(xb, 0.01, theta[5], theta[6])
    assert np.array_equal(f3, f0) and np.array_equal(F3, F0) and np.array_equal(Q3, Q0)
    with pytest.raises(InputError, match="depends on the state"):
        block.F(0.01, theta[5], theta[6])
    big = block_diag(np.eye(3), F3)
    assert np.array_equal(block.place(np.eye(8), F3), big)


def test_bad_input_is_one_clear_line():
    block = GyroBlock(_model(), offset=1)
    with pytest.raises(InputError, match="no gyro block"):
        block.part(np.zeros(3))
    with pytest.raises(InputError, match="step must be positive"):
        block.linearize(np.zeros(5), 0.0, 0.0, 0.0)
    with pytest.raises(InputError, match="offset"):
        GyroBlock(_model(), offset=-1)
    with pytest.raises(InputError, match="EkfModel"):
        GyroBlock("model")
    with pytest.raises(InputError, match="sigma"):
        block.R(-1.0)
    with pytest.raises(InputError, match="square"):
        block_diag(np.zeros((2, 3)))
    with pytest.raises(InputError, match="held_angle"):
        GyroBlock(_model(stationary_updates=True))


def test_reference_sigma_enters_R():
    block = GyroBlock(_model(table_noise_deg=0.1))
    assert block.R()[0, 0] == pytest.approx(SEED_GYRO.readout_noise**2 + (0.1 * DEG) ** 2)
    assert block.R(0.3 * DEG)[0, 0] == pytest.approx(SEED_GYRO.readout_noise**2 + (0.3 * DEG) ** 2)
    assert block.R(0.0)[0, 0] == pytest.approx(SEED_GYRO.readout_noise**2)


def test_docstring_example_runs():
    failures, tried = doctest.testmod(nav_block, raise_on_error=False)
    assert tried > 0 and failures == 0


def test_heading_notebook_tells_the_truth(tmp_path, monkeypatch):
    """The heading notebook's story: the filter with the block is consistent over 50 drives, the other is not."""
    import json
    from pathlib import Path

    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    monkeypatch.chdir(tmp_path)
    path = Path(__file__).resolve().parents[1] / "notebooks" / "heading_navigation.ipynb"
    namespace = {"__name__": "__notebook__"}
    for cell in json.loads(path.read_text())["cells"]:
        if cell["cell_type"] == "code":
            exec("".join(cell["source"]), namespace)
    figures = len(plt.get_fignums())
    plt.close("all")
    assert figures >= 1
    table, low, high = namespace["table"], namespace["low"], namespace["high"]
    assert namespace["args"].seeds >= 50
    block, corrected, alone = table.loc["block"], table.loc["corrected"], table.loc["cvgnav alone"]
    assert namespace["consistent"]
    assert low <= block.mean_nees <= high and block.epochs_in_band >= 0.9
    assert 0.6 < block.inside_1sigma < 0.76
    # fed as a white heading measurement, the corrected angle makes the heading filter over-confident
    assert corrected.mean_nees > 3 * high and corrected.epochs_in_band < 0.2 and corrected.inside_1sigma < 0.6
    # the same information (fixes and stops) in both: the block's heading is as accurate
    assert block.heading_rms_deg <= 1.02 * min(corrected.heading_rms_deg, alone.heading_rms_deg)
    # the corrected angle by itself is honest sample by sample
    assert low <= alone.mean_nees <= high
