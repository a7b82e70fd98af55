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


@pytest.mark.parametrize(
    "asymmetry, axis, misalignment, a, q, theta",
    [(0.01, 0.3, 0.0, 1.0, 0.0, 0.7), (-0.2, -1.0, 0.05, 1.0, 0.3, -0.4), (0.0, 0.0, 0.1, 0.8, -0.1, 1.3)],
)
def test_pickoffs_distort_the_signals_before_demodulation(asymmetry, axis, misalignment, a, q, theta):
    """Demodulating M r gives what measured_pendulum predicts from (theta, E, Q) and M, for any orbit."""
    omega, n = 2 * math.pi * 4000.0, 64
    t = np.arange(3 * n) / (4000.0 * n)
    pos, _ = _orbit(a, q, theta, 0.0, omega, t)
    m = readout.pickoff_matrix(asymmetry, axis, misalignment)
    seen = pos @ m.T
    cx, sx, cy, sy = readout.slow_variables(seen[:, 0], seen[:, 1], omega * t, n)
    demod = readout.pendulum_frame(cx, sx, cy, sy)
    predicted = readout.measured_pendulum(np.array([theta]), np.array([a * a + q * q]), np.array([2 * a * q]), m)
    assert demod["theta"][0] == pytest.approx(predicted["theta"][0], abs=1e-12)
    assert demod["energy"][0] == pytest.approx(predicted["energy"][0], rel=1e-12)
    assert demod["quadrature"][0] == pytest.approx(predicted["quadrature"][0], abs=1e-12)
    # Q scales with det M (an area), E with the gains along the axes
    assert predicted["quadrature"][0] == pytest.approx(np.linalg.det(m) * 2 * a * q, abs=1e-12)


def test_pickoff_angle_error_exact_form_and_its_expansion():
    """theta_m - theta = -atan2((d/2) sin 2(theta - theta_g), 1 + (d/2) cos 2(theta - theta_g)) for a line orbit."""
    theta = np.linspace(-3, 3, 601)
    delta, axis = 0.1, 0.4
    m = readout.pickoff_matrix(delta, axis, 0.0)
    err = readout.pickoff_angle_error(theta, m)
    u = 2 * (theta - axis)
    np.testing.assert_allclose(err, -np.arctan2(0.5 * delta * np.sin(u), 1 + 0.5 * delta * np.cos(u)), atol=1e-15)
    # first and second order: -(d/2) sin u + (d^2/8) sin 2u, third-order remainder
    np.testing.assert_allclose(err, -0.5 * delta * np.sin(u) + delta**2 / 8 * np.sin(2 * u), atol=delta**3 / 20)
    # misalignment alone: atan2(sin(theta + mu), cos theta) - theta = mu cos^2 theta + O(mu^2)
    mu = 0.01
    err = readout.pickoff_angle_error(theta, readout.pickoff_matrix(0.0, 0.0, mu))
    np.testing.assert_allclose(err, np.arctan2(np.sin(theta + mu), np.cos(theta)) - theta, atol=1e-12)
    np.testing.assert_allclose(err, mu * np.cos(theta) ** 2, atol=mu**2)
    # a perfect readout has none
    assert np.abs(readout.pickoff_angle_error(theta, readout.pickoff_matrix(0.0, 0.0, 0.0))).max() < 1e-15
