"""The readout-noise estimate on the actual sample times: uniform, jittered and gappy logs against the truth."""

import math

import numpy as np
import pytest

from cvgnav import ekf
from cvgnav.errors import InputError
from cvgnav.noise import estimate_readout_noise, normalized_second_differences
from cvgnav.params import SEED_GYRO
from cvgnav.profiles import ConstantRate, RateSteps, SineRate
from cvgnav.simulate import simulate
from cvgnav.units import DEG

SIGMA = SEED_GYRO.readout_noise
FINE = 10_000.0  # Hz: the simulation grid the irregular logs are drawn from


def _todays_estimate(a):
    """The estimate as it was before the sample times were used (uniform second differences)."""
    d2 = np.diff(a, 2)
    sigma0 = 1.4826 * np.median(np.abs(d2 - np.median(d2))) / math.sqrt(6.0)
    keep = np.abs(d2) <= 5.0 * math.sqrt(6.0) * sigma0
    return float(np.sqrt(np.mean(d2[keep] ** 2) / 6.0))


def _irregular_log(profile, *, dt, seed, duration=60.0, gaps=True):
    """Samples at t_i = t_{i-1} + dt (1 + 0.3 U), with dropouts of 0.5-3 s every 3-10 s (seeded)."""
    rng = np.random.default_rng(seed)
    res = simulate(SEED_GYRO, profile, duration=duration, sample_rate=FINE, rng=rng)
    t = np.cumsum(dt * (1.0 + 0.3 * rng.uniform(size=int(duration / dt))))
    t = t[t < duration - 0.1]
    keep = np.ones(t.size, bool)
    start = rng.uniform(3.0, 10.0)
    while gaps and start < duration:
        length = rng.uniform(0.5, 3.0)
        keep &= ~((t > start) & (t < start + length))
        start += length + rng.uniform(3.0, 10.0)
    rows = np.unique(np.rint(t[keep] * FINE).astype(int))
    return res.time[rows], res.gyro_angle[rows]


def test_uniform_logs_give_todays_number():
    for seed, profile in enumerate((ConstantRate(180.0 * DEG), SineRate(120.0 * DEG, 90.0 * DEG, 10.0))):
        res = simulate(SEED_GYRO, profile, duration=60.0, sample_rate=500.0, rng=np.random.default_rng(seed))
        today = _todays_estimate(res.gyro_angle)
        assert estimate_readout_noise(res.gyro_angle) == pytest.approx(today, rel=1e-14)
        assert estimate_readout_noise(res.gyro_angle, res.time) == pytest.approx(today, rel=1e-12)
        assert ekf.estimate_readout_noise is estimate_readout_noise  # still importable from the filter


@pytest.mark.parametrize(
    "profile,dt",
    [
        (SineRate(120.0 * DEG, 90.0 * DEG, 10.0), 2e-3),
        (SineRate(120.0 * DEG, 90.0 * DEG, 10.0), 1e-2),
        (ConstantRate(1000.0 * DEG), 1e-2),
    ],
    ids=["sine-500Hz", "sine-100Hz", "1000dps-100Hz"],
)
def test_jittered_and_gappy_logs_against_monte_carlo(profile, dt):
    estimates, uniform = [], []
    for seed in range(6):
        t, a = _irregular_log(profile, dt=dt, seed=seed)
        assert np.max(np.diff(t)) > 0.5 and np.ptp(np.diff(t)[np.diff(t) < 2 * dt]) > 0.2 * dt  # gaps and jitter
        estimates.append(estimate_readout_noise(a, t))
        uniform.append(estimate_readout_noise(a))
    ratio = np.array(estimates) / SIGMA
    assert np.all(np.abs(ratio - 1.0) < 0.05), ratio
    assert abs(np.mean(ratio) - 1.0) < 0.02
    if dt == 1e-2:  # the uniform assumption is visibly wrong there: the test can tell the two apart
        assert np.min(np.array(uniform) / SIGMA) > 1.2


def test_the_weights_cancel_a_line_and_keep_the_noise_variance():
    rng = np.random.default_rng(5)
    t = np.cumsum(rng.uniform(0.5e-3, 5e-3, size=200_000))
    line = 3.0e3 * t + 1.0e4  # rad: thousands of radians, turning fast
    assert np.max(np.abs(normalized_second_differences(line, t))) < 1e-9
    noise = 1e-3 * rng.standard_normal(t.size)
    u = normalized_second_differences(noise, t)
    assert np.mean(u * u) == pytest.approx(1e-6, rel=0.02)  # 2e5 samples: relative SE about 0.5 %
    assert estimate_readout_noise(line + noise, t) == pytest.approx(1e-3, rel=0.02)


def test_glitches_and_rate_steps_do_not_move_the_estimate():
    profile = RateSteps((180.0 * DEG, -60.0 * DEG, 400.0 * DEG, 30.0 * DEG), 10.0)
    t, a = _irregular_log(profile, dt=2e-3, seed=9, duration=40.0)
    a = a.copy()
    a[[1000, 5000, 9000]] += np.array([1000.0, -5.0, 20.0]) * DEG
    assert estimate_readout_noise(a, t) == pytest.approx(SIGMA, rel=0.05)


def test_bad_inputs_are_refused():
    a = np.zeros(20)
    with pytest.raises(InputError, match="at least 10 samples"):
        estimate_readout_noise(a[:5])
    with pytest.raises(InputError, match="one length"):
        estimate_readout_noise(a, np.arange(19.0))
    with pytest.raises(InputError, match="strictly increasing"):
        estimate_readout_noise(a, np.r_[np.arange(10.0), np.arange(10.0)])
    with pytest.raises(InputError, match="no measurable noise"):
        estimate_readout_noise(a, np.arange(20.0))
