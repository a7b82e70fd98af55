r"""Demodulating readout of the whole-angle gyro (DESIGN 2.3, thesis 3.1 and 3.7).

The electronics see the two pick-offs x(t), y(t) at the carrier. They
demodulate each against the reference cos phi_r, sin phi_r of the phase-locked
loop, low-pass filter the products, and obtain the four slow variables

.. math::

    x = C_x \cos\varphi_r + S_x \sin\varphi_r, \qquad
    y = C_y \cos\varphi_r + S_y \sin\varphi_r .

The low-pass filter here is the boxcar over exactly one reference period
(integrate and dump): with ``N`` equally spaced samples per period the
discrete sums of cos^2, sin^2 and cos sin are N/2, N/2 and 0 exactly, so a
pure carrier is demodulated without ripple.

From the slow variables (thesis eq. 3.7, DESIGN 2.3), all rotation
invariant except R and S:

.. math::

    E &= C_x^2 + S_x^2 + C_y^2 + S_y^2 = a^2 + q^2 \\
    Q &= 2 (C_x S_y - C_y S_x) = 2 a q \\
    R &= C_x^2 + S_x^2 - C_y^2 - S_y^2, \qquad S = 2 (C_x C_y + S_x S_y) \\
    \theta &= \tfrac12 \operatorname{atan2}(S, R) \\
    \delta &= -\tfrac12 \operatorname{atan2}\big(2 (C_x S_x + C_y S_y),\;
               C_x^2 - S_x^2 + C_y^2 - S_y^2\big)

with the orbit written as a cos(phi_r + delta) along the pattern axis
e = (cos theta, sin theta) and q sin(phi_r + delta) across it,
n = (-sin theta, cos theta). delta is the phase of the oscillation ahead of
the reference: the phase detector of the PLL. (The thesis writes phi' with
the opposite sign because its eq. 3.1 swaps the roles of C and S.)

Pickoff errors (docs/error_model.md 2). The electronics demodulate the
pickoff signals r_m = M r, not the displacement r itself, with

.. math::

    M = \begin{pmatrix} 1 & 0 \ \sin\mu & \cos\mu \end{pmatrix}
        \left(I + \tfrac{\delta}{2} P(2\theta_g)\right), \qquad
    P(\phi) = \begin{pmatrix} \cos\phi & \sin\phi \ \sin\phi & -\cos\phi \end{pmatrix}

(gain 1 + delta/2 along theta_g and 1 - delta/2 across it; the y pickoff
turned by mu towards x). Demodulation is linear, so the measured slow
variables are M applied to (C_x, C_y) and to (S_x, S_y). For a line orbit
(q = 0) along e the measured pattern lies along M e, so exactly

.. math::

    \theta_m - \theta = \arg\big((M e)_x + i (M e)_y\big) - \theta
    \;\overset{\mu = 0}{=}\; -\operatorname{atan2}\big(\tfrac{\delta}{2}\sin 2(\theta-\theta_g),\,
        1 + \tfrac{\delta}{2}\cos 2(\theta-\theta_g)\big)

which is -(delta/2) sin 2(theta - theta_g) + (delta^2/8) sin 4(theta - theta_g)
+ O(delta^3); the misalignment alone gives atan2(sin(theta + mu), cos theta) - theta
= mu cos^2 theta + O(mu^2).

All functions are plain numba-compiled scalar functions, so the compiled
fast-variable loop (``cvgnav.fast``) and vectorised post-processing use the
same formulas. :func:`measured_pattern_angle` and :func:`indicated_angle` are
the simulators' readout chain: the pattern angle the electronics read, then the
indicated case angle with its scale factor, readout noise and quantisation.
"""

from __future__ import annotations

import math
from typing import TYPE_CHECKING

import numpy as np
from numba import njit

if TYPE_CHECKING:  # pragma: no cover
    from cvgnav.params import GyroParameters


@njit(cache=True)
def pendulum_variables(cx: float, sx: float, cy: float, sy: float) -> tuple:
    """Pendulum variables from the four demodulated slow variables.

    Parameters
    ----------
    cx, sx, cy, sy : float
        Slow variables C_x, S_x, C_y, S_y (displacement units).

    Returns
    -------
    tuple of float
        (E, Q, R, S, theta, delta): energy a^2 + q^2, quadrature 2 a q,
        R, S (displacement^2), pattern angle theta in [-pi/2, pi/2) (rad)
        and PLL phase error delta (rad).

    Notes
    -----
    Thesis eq. 3.7 in the naming of DESIGN 2.3; see the module docstring.
    """
    energy = cx * cx + sx * sx + cy * cy + sy * sy
    quad = 2.0 * (cx * sy - cy * sx)
    r = cx * cx + sx * sx - cy * cy - sy * sy
    s = 2.0 * (cx * cy + sx * sy)
    theta = 0.5 * math.atan2(s, r)
    delta = -0.5 * math.atan2(2.0 * (cx * sx + cy * sy), cx * cx - sx * sx + cy * cy - sy * sy)
    return energy, quad, r, s, theta, delta


@njit(cache=True)
def amplitude_and_quadrature(energy: float, quad: float) -> tuple:
    r"""Amplitude a and quadrature q of the orbit from E and Q.

    Parameters
    ----------
    energy, quad : float
        E = a^2 + q^2 and Q = 2 a q.

    Returns
    -------
    tuple of float
        (a, q), a >= |q|, q with the sign of Q.

    Notes
    -----
    Thesis eq. 3.7: :math:`a^2 = (E + \sqrt{E^2 - Q^2})/2`,
    :math:`q^2 = (E - \sqrt{E^2 - Q^2})/2`.
    """
    root = math.sqrt(max(energy * energy - quad * quad, 0.0))
    a = math.sqrt(0.5 * (energy + root))
    q = math.copysign(math.sqrt(max(0.5 * (energy - root), 0.0)), quad)
    return a, q


@njit(cache=True)
def unwrap_pattern_angle(theta: float, previous: float) -> float:
    """The representative of theta (mod pi) closest to ``previous``, rad.

    theta is defined modulo pi (a standing wave and its opposite are the same
    pattern), so the continuous pattern angle is kept by adding multiples of
    pi; valid while the pattern turns by less than pi/2 between two calls.

    Parameters
    ----------
    theta : float
        Pattern angle, rad (any representative).
    previous : float
        The continuous pattern angle at the last call, rad.

    Returns
    -------
    float
        theta + m pi, the nearest to ``previous``.
    """
    return theta + math.pi * math.floor((previous - theta) / math.pi + 0.5)


def slow_variables(
    x: np.ndarray, y: np.ndarray, phase: np.ndarray, samples_per_period: int
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    r"""Demodulate sampled pick-offs, integrate and dump over each period.

    Parameters
    ----------
    x, y : ndarray, shape (M,)
        Pick-off displacements at uniformly spaced sample times.
    phase : ndarray, shape (M,)
        Reference phase phi_r at the same times, rad.
    samples_per_period : int
        N, samples in one reference period; M is cut to a multiple of N.

    Returns
    -------
    tuple of ndarray, each shape (M // N,)
        C_x, S_x, C_y, S_y: one value per period,
        :math:`C_x = \frac{2}{N}\sum x_n \cos\varphi_n` and likewise.
    """
    n = int(samples_per_period)
    m = (len(x) // n) * n
    c = np.cos(phase[:m]).reshape(-1, n)
    s = np.sin(phase[:m]).reshape(-1, n)
    xs = np.asarray(x[:m], dtype=float).reshape(-1, n)
    ys = np.asarray(y[:m], dtype=float).reshape(-1, n)
    scale = 2.0 / n
    return (
        scale * (xs * c).sum(axis=1),
        scale * (xs * s).sum(axis=1),
        scale * (ys * c).sum(axis=1),
        scale * (ys * s).sum(axis=1),
    )


def pendulum_frame(cx: np.ndarray, sx: np.ndarray, cy: np.ndarray, sy: np.ndarray) -> dict[str, np.ndarray]:
    """Vectorised :func:`pendulum_variables` (and a, q) on arrays of slow variables.

    Parameters
    ----------
    cx, sx, cy, sy : ndarray, shape (M,)
        Slow variables C_x, S_x, C_y, S_y (displacement units).

    Returns
    -------
    dict of ndarray
        ``energy``, ``quadrature``, ``r``, ``s``, ``theta`` (unwrapped, rad),
        ``phase_error`` (rad), ``amplitude``, ``quadrature_amplitude``.
    """
    cx, sx, cy, sy = (np.asarray(v, dtype=float) for v in (cx, sx, cy, sy))
    energy = cx**2 + sx**2 + cy**2 + sy**2
    quad = 2.0 * (cx * sy - cy * sx)
    r = cx**2 + sx**2 - cy**2 - sy**2
    s = 2.0 * (cx * cy + sx * sy)
    theta = 0.5 * np.unwrap(np.arctan2(s, r))
    delta = -0.5 * np.arctan2(2.0 * (cx * sx + cy * sy), cx**2 - sx**2 + cy**2 - sy**2)
    root = np.sqrt(np.maximum(energy**2 - quad**2, 0.0))
    return {
        "energy": energy,
        "quadrature": quad,
        "r": r,
        "s": s,
        "theta": theta,
        "phase_error": delta,
        "amplitude": np.sqrt(0.5 * (energy + root)),
        "quadrature_amplitude": np.sign(quad) * np.sqrt(np.maximum(0.5 * (energy - root), 0.0)),
    }


def cycle_averages(
    x: np.ndarray, y: np.ndarray, vx: np.ndarray, vy: np.ndarray, omega: float, samples_per_period: int
) -> dict[str, np.ndarray]:
    """E, Q, R, S and theta from cycle-averaged quadratic forms of the state.

    The reference-free check of DESIGN 2.4: over each period,
    E = <x^2 + y^2> + <vx^2 + vy^2>/w^2, R = <x^2 - y^2> + <vx^2 - vy^2>/w^2,
    S = 2(<xy> + <vx vy>/w^2), Q = 2<x vy - y vx>/w.

    Parameters
    ----------
    x, y, vx, vy : ndarray, shape (M,)
        State samples (displacement, velocity) uniformly spaced in time.
    omega : float
        Carrier angular frequency w, rad/s.
    samples_per_period : int
        Samples per period N.

    Returns
    -------
    dict of ndarray, each shape (M // N,)
        ``energy``, ``quadrature``, ``r``, ``s``, ``theta`` (unwrapped, rad).
    """
    n = int(samples_per_period)
    m = (len(x) // n) * n

    def mean(v):
        return np.asarray(v[:m], dtype=float).reshape(-1, n).mean(axis=1)

    w2 = omega * omega
    energy = mean(x * x + y * y) + mean(vx * vx + vy * vy) / w2
    r = mean(x * x - y * y) + mean(vx * vx - vy * vy) / w2
    s = 2.0 * (mean(x * y) + mean(vx * vy) / w2)
    quad = 2.0 * mean(x * vy - y * vx) / omega
    return {"energy": energy, "quadrature": quad, "r": r, "s": s, "theta": 0.5 * np.unwrap(np.arctan2(s, r))}


def pickoff_matrix(asymmetry: float, axis: float, misalignment: float) -> np.ndarray:
    """The pickoff matrix M: measured pickoff signals r_m = M r (module notes).

    Parameters
    ----------
    asymmetry : float
        delta: gain 1 + delta/2 along ``axis``, 1 - delta/2 across it.
    axis : float
        theta_g, rad.
    misalignment : float
        mu, rad: the y pickoff reads along (sin mu, cos mu).

    Returns
    -------
    ndarray, shape (2, 2)
        M (the identity for a perfect readout).
    """
    c, s = math.cos(2.0 * axis), math.sin(2.0 * axis)
    gains = np.array(
        [[1.0 + 0.5 * asymmetry * c, 0.5 * asymmetry * s], [0.5 * asymmetry * s, 1.0 - 0.5 * asymmetry * c]]
    )
    tilt = np.array([[1.0, 0.0], [math.sin(misalignment), math.cos(misalignment)]])
    return tilt @ gains


def pickoff_angle_error(theta: np.ndarray, matrix: np.ndarray) -> np.ndarray:
    """Exact measured-minus-true pattern angle of a line orbit (q = 0), rad.

    Parameters
    ----------
    theta : ndarray
        True pattern angle, rad.
    matrix : ndarray, shape (2, 2)
        Pickoff matrix M of :func:`pickoff_matrix`.

    Returns
    -------
    ndarray
        arg(M e) - theta, wrapped to [-pi/2, pi/2), same shape as ``theta``.
    """
    theta = np.asarray(theta, dtype=float)
    c, s = np.cos(theta), np.sin(theta)
    mx = matrix[0, 0] * c + matrix[0, 1] * s
    my = matrix[1, 0] * c + matrix[1, 1] * s
    # angle of M e relative to e: atan2(n . Me, e . Me)
    err = np.arctan2(-s * mx + c * my, c * mx + s * my)
    return (err + 0.5 * math.pi) % math.pi - 0.5 * math.pi


def measured_pendulum(
    theta: np.ndarray, energy: np.ndarray, quadrature: np.ndarray, matrix: np.ndarray
) -> dict[str, np.ndarray]:
    """What the electronics read from a true orbit (theta, E, Q) through the pickoffs.

    The orbit a cos(phi) e + q sin(phi) n (a, q from E and Q, thesis 3.7) has
    slow variables C = a e and S = q n; the pickoffs see M C and M S, whose
    pendulum variables are returned (exact for any q, any M).

    Parameters
    ----------
    theta, energy, quadrature : ndarray, shape (N,)
        True pattern angle (rad, continuous), E and Q.
    matrix : ndarray, shape (2, 2)
        Pickoff matrix M.

    Returns
    -------
    dict of ndarray
        As :func:`pendulum_frame`, with ``theta`` continuous and within pi/2
        of the true angle.
    """
    theta = np.asarray(theta, dtype=float)
    energy, quadrature = np.asarray(energy, dtype=float), np.asarray(quadrature, dtype=float)
    root = np.sqrt(np.maximum(energy**2 - quadrature**2, 0.0))
    a = np.sqrt(0.5 * (energy + root))
    q = np.sign(quadrature) * np.sqrt(np.maximum(0.5 * (energy - root), 0.0))
    c, s = np.cos(theta), np.sin(theta)
    cx, cy, sx, sy = a * c, a * s, -q * s, q * c
    m = matrix
    frame = pendulum_frame(
        m[0, 0] * cx + m[0, 1] * cy,
        m[0, 0] * sx + m[0, 1] * sy,
        m[1, 0] * cx + m[1, 1] * cy,
        m[1, 0] * sx + m[1, 1] * sy,
    )
    wrapped = 0.5 * np.arctan2(frame["s"], frame["r"])
    frame["theta"] = theta + ((wrapped - theta + 0.5 * math.pi) % math.pi - 0.5 * math.pi)
    return frame


def measured_pattern_angle(
    pattern_angle: np.ndarray, energy: np.ndarray, quadrature: np.ndarray, params: GyroParameters
) -> np.ndarray:
    """The pattern angle the electronics read through the pickoffs (docs/error_model.md 2), rad.

    Parameters
    ----------
    pattern_angle, energy, quadrature : ndarray, shape (N,)
        True theta (rad), E and Q.
    params : GyroParameters
        For the pickoff gain asymmetry, its axis and the misalignment.

    Returns
    -------
    ndarray, shape (N,)
        theta_m (the true angle itself for perfect pickoffs).
    """
    if params.pickoff_gain_asymmetry == 0.0 and params.pickoff_misalignment == 0.0:
        return np.asarray(pattern_angle, dtype=float)
    matrix = pickoff_matrix(params.pickoff_gain_asymmetry, params.theta_pickoff, params.pickoff_misalignment)
    return measured_pendulum(pattern_angle, energy, quadrature, matrix)["theta"]


def indicated_angle(
    pattern_angle: np.ndarray,
    theta0: float,
    params: GyroParameters,
    rng: np.random.Generator,
    virtual_angle: np.ndarray | None = None,
) -> tuple[np.ndarray, np.ndarray]:
    """Indicated case angle and logged pattern angle from the measured pattern angle.

    Parameters
    ----------
    pattern_angle : ndarray, shape (N,)
        theta_m, the pattern angle the electronics read, rad.
    theta0 : float
        theta_m at the first sample, rad.
    params : GyroParameters
        Scale-factor error, readout noise and quantisation.
    rng : numpy.random.Generator
        Source of the readout noise.
    virtual_angle : ndarray, shape (N,), optional
        beta, the commanded virtual precession's angle of the pattern, rad (removed).

    Returns
    -------
    gyro_angle, logged_pattern_angle : ndarray, shape (N,)
        rad.

    Notes
    -----
    alpha_g = -(1 + sigma)(theta_m - theta_m0 - beta)/k, then white readout noise and
    quantisation; the logged pattern angle is theta_m0 - k alpha_g / (1 + sigma) + beta,
    so the two columns agree exactly (a scale-factor error of the angle
    computation, not of the pattern angle).
    """
    k = params.bryan_factor
    gain = 1.0 + params.scale_factor_error
    turned = pattern_angle - theta0 if virtual_angle is None else (pattern_angle - theta0) - virtual_angle
    gyro = -turned / k
    if params.scale_factor_error != 0.0:
        gyro = gain * gyro
    if params.readout_noise > 0:
        gyro = gyro + params.readout_noise * rng.standard_normal(gyro.shape)
    if params.quantization > 0:
        gyro = np.round(gyro / params.quantization) * params.quantization
    logged = theta0 - k * gyro / gain
    return gyro, logged if virtual_angle is None else logged + virtual_angle
