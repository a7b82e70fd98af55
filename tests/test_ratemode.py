"""Rate (force-rebalance) mode against its closed forms (cvgnav.ratemode notes, thesis 2.2)."""

import numpy as np
import pytest
from scipy import signal

from cvgnav import ratemode
from cvgnav.params import SEED_GYRO
from cvgnav.profiles import ConstantRate, RateSteps
from cvgnav.units import DEG


@pytest.mark.parametrize("reference_angle", [0.0, 30 * DEG])
def test_rate_reading_is_proportional_with_the_closed_form_bias(reference_angle):
    rates = np.array([-200.0, -10.0, 10.0, 100.0, 300.0]) * DEG
    t = np.arange(0, 1.0, 0.01)
    readings = []
    for rate in rates:
        r = ratemode.simulate_rate_mode(SEED_GYRO, ConstantRate(rate), t, reference_angle=reference_angle)
        readings.append(r.measured_rate[t > 0.5].mean())
        assert np.ptp(r.pattern_angle[t > 0.5]) < 1e-6  # the pattern is held
    slope, intercept = np.polyfit(rates, readings, 1)
    bias = ratemode.rate_bias(SEED_GYRO, reference_angle)
    assert slope == pytest.approx(1.0, abs=1e-5)
    assert intercept == pytest.approx(bias, rel=1e-3)


def _time_constant(result, t_step):
    y, t = result.measured_rate, result.time
    before = y[(t > t_step - 0.5) & (t < t_step)].mean()
    after = y[-100:].mean()
    frac = (y - before) / (after - before)
    return t[np.argmax((frac > 1 - np.exp(-1)) & (t > t_step))] - t_step


def test_bandwidth_closed_loop_is_the_loop_and_open_loop_is_tau():
    """Thesis 2.2: nulling the node vibration widens the bandwidth from ~1/(2 pi tau) to the loop's."""
    p = SEED_GYRO.replace(quality_factor_mismatch=0.0, frequency_mismatch=0.0)
    prof = RateSteps((0.0, 2.0 * DEG), 0.5)
    t = np.arange(0, 0.8, 1e-4)
    closed = ratemode.simulate_rate_mode(p, prof, t, bandwidth=20.0)
    # the PI loop's reading follows (K_p s + K_i) / (s^2 + K_p s + K_i), w_n = 2 pi 20 Hz, zeta = 0.7
    wn, zeta = 2 * np.pi * 20.0, 0.7
    tt, yy = signal.step(
        signal.lti([2 * zeta * wn, wn * wn], [1, 2 * zeta * wn, wn * wn]), T=np.linspace(0, 0.1, 100001)
    )
    expected = tt[np.argmax(yy > 1 - np.exp(-1))]
    # to within one carrier period, the update interval of the digital loop
    assert _time_constant(closed, 0.5) == pytest.approx(expected, abs=1 / p.resonant_frequency)
    t = np.arange(0, 15 * p.tau, 0.01)
    opened = ratemode.simulate_rate_mode(p, RateSteps((0.0, 2.0 * DEG), 1.0), t, open_loop=True)
    assert _time_constant(opened, 1.0) == pytest.approx(p.tau, rel=0.05)
    assert opened.measured_rate[-100:].mean() == pytest.approx(2.0 * DEG, rel=0.02)
