"""The public filterpy adapter: filterpy's conventions, its documented example, the compiled path's numbers."""

import doctest

import numpy as np
import pytest

from cvgnav import ekf, filterpy_ekf
from cvgnav.ekf_kernel import process, process_jacobian, process_noise
from cvgnav.ekf_model import EkfModel, EkfSettings
from cvgnav.errors import InputError
from cvgnav.filterpy_ekf import GyroErrorEkf
from cvgnav.params import SEED_GYRO
from cvgnav.profiles import ReferenceSegments, SineRate
from cvgnav.simulate import simulate
from cvgnav.units import DEG

K, SIGMA = SEED_GYRO.bryan_factor, SEED_GYRO.readout_noise


def test_the_docstring_example_runs():
    result = doctest.testmod(filterpy_ekf, optionflags=doctest.ELLIPSIS)
    assert result.attempted >= 10 and result.failed == 0


def test_predict_sets_F_and_Q_at_the_estimate_then_predicts():
    model = EkfModel.from_settings(
        EkfSettings(harmonic4=True, estimate_bryan_factor_error=True), bryan_factor=K, readout_noise=SIGMA
    )
    x0 = np.array([1e-3, 0.014, -0.007, 1e-5, 0.002, -0.001, 0.003])
    kf = GyroErrorEkf(model, x0, model.initial_covariance() * 1e-4)
    P0 = kf.P.copy()
    u = (0.01, 0.4, 0.38)
    kf.predict(u)
    F, _ = process_jacobian(x0, dt=u[0], theta0=u[1], theta1=u[2], model=model)
    Q = process_noise(x0, dt=u[0], theta0=u[1], theta1=u[2], model=model)
    np.testing.assert_array_equal(kf.F, F)
    np.testing.assert_array_equal(kf.Q, Q)
    np.testing.assert_array_equal(kf.x, process(x0, dt=u[0], theta0=u[1], theta1=u[2], model=model))
    np.testing.assert_allclose(kf.P, F @ P0 @ F.T + Q, rtol=1e-13, atol=0)
    assert kf.x.shape == (7,) and kf.x_prior.shape == (7,)
    np.testing.assert_array_equal(kf.x_prior, kf.x)
    # an update with a scalar z: 1-D state, (1,) innovation, Joseph form from filterpy
    prior = kf.x.copy()
    kf.update(prior[0] + 1e-3)
    assert kf.x.shape == (7,) and kf.y.shape == (1,) and kf.S.shape == (1, 1)
    assert kf.y[0] == pytest.approx(1e-3, rel=1e-12)
    assert kf.corrected_angle_sigma(updated=True) < SIGMA < kf.corrected_angle_sigma(updated=False)
    # no measurement: filterpy keeps the prior
    kf.predict((0.01, 0.38, 0.36))
    before = kf.x.copy()
    kf.update(None)
    np.testing.assert_array_equal(kf.x, before)


def test_an_engineers_loop_gives_the_compiled_numbers():
    res = simulate(
        SEED_GYRO,
        SineRate(100 * DEG, 60 * DEG, 5.0),
        duration=8.0,
        sample_rate=200.0,
        reference=ReferenceSegments(((0.0, 3.0), (5.0, 6.0))),
        rng=np.random.default_rng(8),
    )
    keep = np.sort(np.random.default_rng(1).choice(res.time.size, 900, replace=False))  # irregular sampling
    t, gyro, theta, table = (a[keep] for a in (res.time, res.gyro_angle, res.measured_pattern_angle, res.table_angle))
    glitch = np.flatnonzero(np.isfinite(table))[250]
    table[glitch] += 2.0 * DEG  # the adapter's update gates it as the kernel does
    model = EkfModel.from_settings(EkfSettings(), bryan_factor=K, readout_noise=SIGMA)
    kf = GyroErrorEkf(model)
    xs, corrected, sigma = [], [], []
    for i in range(t.size):
        if i:
            kf.predict(u=(t[i] - t[i - 1], theta[i - 1], theta[i]))
        if np.isfinite(table[i]):
            kf.update(gyro[i] - table[i])
        xs.append(kf.x.copy())
        corrected.append(kf.corrected_angle(gyro[i]))
        sigma.append(kf.corrected_angle_sigma(updated=kf.updated))
        assert kf.gated == (i == glitch)
    run = ekf.run_filter(model, time=t, gyro_angle=gyro, pattern_angle=theta, table_angle=table)
    assert np.flatnonzero(run.gated).tolist() == [glitch]
    scale = np.maximum(np.abs(run.x), np.sqrt(run.variance))
    assert np.max(np.abs(np.array(xs) - run.x) / scale) < 1e-12
    np.testing.assert_allclose(corrected, run.corrected_angle, rtol=1e-15, atol=0)  # angles of ~15 rad
    np.testing.assert_allclose(sigma, run.corrected_angle_sigma, rtol=1e-10)
    assert np.isfinite(table).sum() > 200 and (~np.isfinite(table)).sum() > 200


def test_bad_prior_is_refused():
    model = EkfModel.from_settings(EkfSettings(), bryan_factor=K, readout_noise=SIGMA)
    with pytest.raises(InputError, match="prior must have shapes"):
        GyroErrorEkf(model, np.zeros(3))
