"""The fast model's logged efforts against the averaged closed form: at t = 0, their timing, the k/w terms.

Before, the fast model logged 0 for both ideal efforts at t = 0 (no carrier period had passed) and a
Monte Carlo with efforts on it gave an average NEES near 1e6 (docs/monte_carlo.md 5); the ideal
amplitude effort lagged its stamp by half a period and the quadrature effort (the kick) led it by half
a period. The closed form is ``cvgnav.averaged.loop_efforts`` (DESIGN 5.1, docs/error_model.md 8).
"""

import math

import numpy as np
import pytest

from cvgnav import averaged, fast
from cvgnav.averaged import ControlLoops
from cvgnav.params import SEED_GYRO
from cvgnav.profiles import ConstantRate, SineRate
from cvgnav.units import DEG

OUT = fast.OUTPUT_COLUMNS
AMP, QUAD = OUT.index("amplitude_gain"), OUT.index("quadrature_gain")
PERIOD = 1.0 / SEED_GYRO.resonant_frequency
SINE = SineRate(120 * DEG, 90 * DEG, 4.0)


def _closed(p, theta):
    """The ideal efforts at Q = 0: 2/tau + Delta(1/tau) cos 2(theta - theta_tau), Delta w sin 2(theta - theta_w)."""
    amplitude = 2 * p.mean_decay_rate + p.damping_mismatch * np.cos(2 * (theta - p.theta_tau))
    return amplitude, p.frequency_mismatch_rad * np.sin(2 * (theta - p.theta_omega))


def test_the_first_effort_row_is_the_rate_the_ideal_loops_cancel_at_t0():
    """Row t = 0 is the averaged closed form exactly (was 0, 0); the first periods follow it too.

    Before: the first period's amplitude effort was 2/tau alone (0.0139 off) and the quadrature effort of
    the first two periods half and twice the rate (0.31 rad/s off); now 2.5e-3 and 1.4e-4 at most over the
    first 30 periods (the electronics' start-up, 2.5e-3 1/s at the second period falling to 1e-4 by 10 ms,
    and the quadrature's k/w terms, below).
    """
    r = fast.run(SEED_GYRO, SINE, np.arange(40) * PERIOD, theta0=0.3, record_cycles=True)
    state0 = np.array([[0.3, 1.0, 0.0, 0.0, 0.0]])
    closed0 = averaged.loop_efforts(SEED_GYRO, ControlLoops(), state0, np.array([SEED_GYRO.reference_temperature]))
    np.testing.assert_allclose(r.samples[0, [AMP, QUAD]], closed0[0], rtol=1e-12)
    assert closed0[0, 0] > 0.8 and abs(closed0[0, 1]) > 0.1  # far from the zeros logged before
    amplitude, quadrature = _closed(SEED_GYRO, r.cycles[:30, OUT.index("true_theta")])
    assert np.abs(r.cycles[:30, AMP] - amplitude).max() < 5e-3
    assert np.abs(r.cycles[:30, QUAD] - quadrature).max() < 5e-4


@pytest.mark.parametrize("rate_deg_s", [-180.0, 180.0])
def test_the_ideal_efforts_are_stamped_at_the_period_centre(rate_deg_s):
    """Constant rate, one whole 2 theta cycle: the efforts' phasors against the closed form, across them.

    A delay dt turns the phasor by 2 k Omega dt: T/2 is 3e-4 at 180 deg/s, what both efforts had before
    (across 2.95e-4 for the amplitude, Delta f = 0; 2.9e-4 for the quadrature). Now 1e-6 and 9e-6.
    The amplitude's phasor is checked with Delta f = 0: the frequency split moves it by 1.5e-3 (docs/monte_carlo.md 5).
    """
    rate = rate_deg_s * DEG
    for p, column, axis, size in (
        (SEED_GYRO.replace(frequency_mismatch=0.0), AMP, SEED_GYRO.theta_tau, SEED_GYRO.damping_mismatch),
        (SEED_GYRO, QUAD, SEED_GYRO.theta_omega, SEED_GYRO.frequency_mismatch_rad),
    ):
        t = np.arange(0.01, 0.01 + math.pi / (p.bryan_factor * abs(rate)), 0.001)  # one whole 2 theta cycle
        r = fast.run(p, ConstantRate(rate), t)
        psi = 2 * (r.column("true_theta") - axis)
        x = np.column_stack([np.ones_like(psi), np.cos(psi), np.sin(psi)])
        mean, a, b = np.linalg.lstsq(x, r.samples[:, column], rcond=None)[0]
        along, across = (a, b) if column == AMP else (b, -a)  # cos 2(theta - theta_tau), sin 2(theta - theta_w)
        assert abs(along / size - 1) < 2e-5 and abs(across / size) < 3e-5, (along / size - 1, across / size)


@pytest.mark.parametrize("rate_deg_s", [-180.0, 180.0])
def test_the_quadrature_effort_carries_the_damped_coriolis_term(rate_deg_s):
    """The mean of the ideal quadrature effort over whole 2 theta cycles is -(2/tau)(k/w) Omega.

    Closed form: with z = x + i y, z'' + (2/tau) z' + 2 i k Omega z' + w^2 z = 0 has the circular modes
    e^{i lambda t}, lambda = -(k Omega - i/tau) +- sqrt((k Omega - i/tau)^2 + w^2), whose decay rates
    1/tau -+ k Omega/(tau w) differ: a line orbit turns elliptic at (2/tau) k Omega / w in Q/E, which the
    ideal loop cancels. The averaged model (and the filter's effort model) have no such term:
    -3.95e-5 rad/s at 180 deg/s (2e-4 of Delta w).
    """
    p, rate = SEED_GYRO, rate_deg_s * DEG
    t = np.arange(0.01, 0.01 + math.pi / (p.bryan_factor * abs(rate)), 0.001)  # one whole 2 theta cycle
    r = fast.run(p, ConstantRate(rate), t)
    psi = 2 * (r.column("true_theta") - p.theta_omega)
    x = np.column_stack([np.ones_like(psi), np.cos(psi), np.sin(psi)])
    mean = np.linalg.lstsq(x, r.samples[:, QUAD], rcond=None)[0][0]
    closed = -2 * p.mean_decay_rate * p.bryan_factor / p.omega * rate
    assert mean == pytest.approx(closed, rel=0.03)  # measured 0.3 % (180 deg/s)
