import numpy as np
import pytest

from cvgnav.params import SEED_GYRO
from cvgnav.profiles import ConstantRate, ReferenceSegments, SineRate
from cvgnav.simulate import simulate
from cvgnav.units import DEG, DEG_PER_H, DEG_PER_RT_H


def test_same_seed_same_numbers():
    a = simulate(SEED_GYRO, SineRate(90 * DEG, 60 * DEG, 4.0), duration=5, rng=np.random.default_rng(3))
    b = simulate(SEED_GYRO, SineRate(90 * DEG, 60 * DEG, 4.0), duration=5, rng=np.random.default_rng(3))
    c = simulate(SEED_GYRO, SineRate(90 * DEG, 60 * DEG, 4.0), duration=5, rng=np.random.default_rng(4))
    np.testing.assert_array_equal(a.gyro_angle, b.gyro_angle)
    assert not np.array_equal(a.gyro_angle, c.gyro_angle)


def test_readout_noise_and_quantisation(rng):
    noisy = SEED_GYRO.replace(readout_noise=0.05 * DEG, quality_factor_mismatch=0.0)
    r = simulate(noisy, ConstantRate(100 * DEG), duration=40, rng=rng)
    residual = r.indicated_error
    assert np.std(residual) == pytest.approx(0.05 * DEG, rel=0.02)
    # logged pattern angle and indicated angle agree exactly: theta = theta0 - k alpha_g
    np.testing.assert_allclose(r.measured_pattern_angle, -noisy.bryan_factor * r.gyro_angle, atol=1e-12)
    lsb = 0.01 * DEG
    q = simulate(noisy.replace(readout_noise=0.0, quantization=lsb), ConstantRate(100 * DEG), duration=2, rng=rng)
    steps = q.gyro_angle / lsb
    np.testing.assert_allclose(steps, np.round(steps), atol=1e-6)


def test_angle_random_walk_grows_as_sqrt_time():
    arw = 0.5 * DEG_PER_RT_H
    p = SEED_GYRO.replace(readout_noise=0.0, quality_factor_mismatch=0.0, angle_random_walk=arw)
    finals = []
    for seed in range(200):
        r = simulate(p, ConstantRate(50 * DEG), duration=100, sample_rate=10, rng=np.random.default_rng(seed))
        finals.append(r.indicated_error[-1])
    # var = ARW^2 t; the 200-run sample std is within ~15 % (3 sigma of its spread is 15 %)
    assert np.std(finals) == pytest.approx(arw * np.sqrt(100.0), rel=0.15)


def test_constant_drift_of_the_indicated_angle(rng):
    drift = 36.0 * DEG_PER_H
    p = SEED_GYRO.replace(readout_noise=0.0, quality_factor_mismatch=0.0, drift=drift)
    r = simulate(p, ConstantRate(120 * DEG), duration=100, sample_rate=50, rng=rng)
    assert np.polyfit(r.time, r.indicated_error, 1)[0] == pytest.approx(drift, rel=1e-6)


def test_reference_segments_in_the_log(rng):
    r = simulate(
        SEED_GYRO,
        ConstantRate(10 * DEG),
        duration=10,
        sample_rate=10,
        reference=ReferenceSegments.parse("2-4"),
        rng=rng,
    )
    frame = r.to_frame()
    inside = frame["table_angle_deg"].notna()
    assert frame.loc[inside, "time_s"].min() == pytest.approx(2.0)
    assert frame.loc[inside, "time_s"].max() == pytest.approx(4.0)
    np.testing.assert_allclose(frame.loc[inside, "table_angle_deg"], 10 * frame.loc[inside, "time_s"])
