"""Readout (DESIGN 2.3): demodulation and pendulum variables against closed forms."""

import math

import numpy as np
import pytest

from cvgnav import readout


def _orbit(a, q, theta, delta, omega, t):
    """a cos(wt + delta) e + q sin(wt + delta) n, and its velocity."""
    e = np.array([math.cos(theta), math.sin(theta)])
    n = np.array([-math.sin(theta), math.cos(theta)])
    ph = omega * t + delta
    pos = np.outer(a * np.cos(ph), e) + np.outer(q * np.sin(ph), n)
    vel = np.outer(-a * omega * np.sin(ph), e) + np.outer(q * omega * np.cos(ph), n)
    return pos, vel


@pytest.mark.parametrize("a, q, theta, delta", [(1.0, 0.0, 0.3, 0.0), (2.0, 0.5, -1.2, 0.2), (0.7, -0.2, 1.4, -0.4)])
def test_demodulation_recovers_pendulum_variables(a, q, theta, delta):
    omega, n = 2 * math.pi * 4000.0, 64
    t = np.arange(5 * n) / (4000.0 * n)
    pos, _ = _orbit(a, q, theta, delta, omega, t)
    cx, sx, cy, sy = readout.slow_variables(pos[:, 0], pos[:, 1], omega * t, n)
    frame = readout.pendulum_frame(cx, sx, cy, sy)
    np.testing.assert_allclose(frame["energy"], a * a + q * q, rtol=1e-12)
    np.testing.assert_allclose(frame["quadrature"], 2 * a * q, rtol=1e-12, atol=1e-14)
    np.testing.assert_allclose(frame["theta"], theta, atol=1e-12)
    np.testing.assert_allclose(frame["phase_error"], delta, atol=1e-12)
    np.testing.assert_allclose(frame["amplitude"], a, rtol=1e-12)
    np.testing.assert_allclose(frame["quadrature_amplitude"], q, atol=1e-12)
    # the compiled scalar version gives the same numbers
    e, qq, _, _, th, dl = readout.pendulum_variables(cx[0], sx[0], cy[0], sy[0])
    assert e == pytest.approx(frame["energy"][0], rel=1e-14)
    assert th == pytest.approx(theta, abs=1e-12) and dl == pytest.approx(delta, abs=1e-12)
    aa, qa = readout.amplitude_and_quadrature(e, qq)
    assert aa == pytest.approx(a, rel=1e-12) and qa == pytest.approx(q, abs=1e-12)


def test_cycle_averages_agree_with_demodulation():
    """The reference-free quadratic forms of DESIGN 2.4 give the same E, Q, theta."""
    omega, n = 2 * math.pi * 4000.0, 64
    t = np.arange(3 * n) / (4000.0 * n)
    pos, vel = _orbit(1.3, 0.4, 0.9, 0.1, omega, t)
    avg = readout.cycle_averages(pos[:, 0], pos[:, 1], vel[:, 0], vel[:, 1], omega, n)
    np.testing.assert_allclose(avg["energy"], 1.3**2 + 0.4**2, rtol=1e-12)
    np.testing.assert_allclose(avg["quadrature"], 2 * 1.3 * 0.4, rtol=1e-12)
    np.testing.assert_allclose(avg["theta"], 0.9, atol=1e-12)


def test_unwrap_pattern_angle_is_continuous_modulo_pi():
    assert readout.unwrap_pattern_angle(-1.5, 1.5) == pytest.approx(-1.5 + math.pi)
    assert readout.unwrap_pattern_angle(0.2, 0.1) == pytest.approx(0.2)
    assert readout.unwrap_pattern_angle(0.2, 0.1 - 3 * math.pi) == pytest.approx(0.2 - 3 * math.pi)
