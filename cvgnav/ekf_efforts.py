r"""The loops' efforts and stationary rows as measurements: h, H and the per-row updates.

Besides the table comparison (:mod:`cvgnav.ekf_measure`) a row may carry three
more measurements, each a sequential scalar update (Joseph form) of the
same state, applied in this order: the amplitude effort, the quadrature
effort, then the one measurement that holds the row's readout noise (the
table comparison, else the stationary one). The efforts' noise is
independent of the readout noise, so their updates leave the corrected
angle's cross term with v_r to the last update alone, and the output
variance of :mod:`cvgnav.ekf_measure` holds exactly (with that update's H and R).

Amplitude effort (``amplitude_control_per_s``, 1/s; docs/error_model.md 8)
    The loop holding the energy cancels the decay rate 2/tau + Delta(1/tau)
    cos 2(theta - theta_tau) (+ D4 cos 4(theta - theta_tau4)) and logs (1 + g)
    times it, g the actuator gain error:

    .. math::

        z_a = (1 + g)\,(2/\tau + c \cos 2\theta + s \sin 2\theta
              + c_4 \cos 4\theta + s_4 \sin 4\theta) + n_a
            = d + (c + \delta_c) \cos 2\theta + (s + \delta_s) \sin 2\theta + \dots

    with d = (1 + g) 2/tau (state ``mean_decay``), (c, s) the drift's damping
    phasor (the drift is 1/2 (c sin 2 theta - s cos 2 theta): the effort sees
    the same phasor in quadrature), (delta_c, delta_s) = g (c, s) (states
    ``effort_offset_cos/sin``, optional; without them g = 0 is assumed, and
    g (c4, s4) is neglected) and theta the measured pattern angle; linear in
    the state (with g itself a state the EKF was spuriously sure of g:
    docs/ekf.md). g = (delta . (c, s)) / |(c, s)|^2 is reported, the reported
    d and Delta omega divided by 1 + g. With the temperature coefficients the
    phasor and d are those at the row's temperature (:mod:`cvgnav.ekf_temperature`).
Quadrature effort (``quadrature_control_per_s``, rad/s)
    .. math::

        z_q = (1 + g)\,(c_\omega \sin 2\theta - s_\omega \cos 2\theta) + n_q,
        \qquad (c_\omega, s_\omega) = \Delta\omega\,(\cos 2\theta_\omega, \sin 2\theta_\omega)

    (Delta omega = 2 pi Delta f, rad/s; the states ``frequency_mismatch_cos/sin``
    hold (1 + g)(c_w, s_w): nothing else sees them).
Their variance
    R = sigma_n^2 + (h_theta^2 + G P G^T) sigma_theta^2 (+ 1e-24): the white
    noise of the logged effort (``EkfSettings.effort_noise_per_s``, else
    estimated from the column) and the measured pattern angle's noise
    sigma_theta = k sigma_r through the slope of h (the effort is a function
    of the true angle: z = h(x, theta_m - delta) = h(x, theta_m) - h_theta(x) delta).
    The slope is that of the true state, h_theta(x) = h_theta(x_hat) + G (x - x_hat)
    with G = d h_theta / dx = dH/dtheta (:func:`slope_gradient`; h_theta is
    linear in the state), and delta is independent of the prior's error, so
    E[h_theta(x)^2] = h_theta(x_hat)^2 + G P G^T. Without the second term a
    diffuse prior, whose phasor is 0 and so its slope, made the first rows
    look noise-free (R ~ 1e-16 against ~3e-10 (1/s)^2 on the seed gyro at
    200 Hz): the filter fitted (c, s, d) to the first samples' angle noise and
    was 10-30 sigma off for the first 2 s, and a drift learnt on a 0-3 s
    reference then carried that error (tests/test_effort_start.py). The slope term is correlated with the
    readout noise of the same row; that correlation is neglected (it is below
    3 % of R for sigma_n >= 1e-4 1/s on the seed gyro).
Stationary rows (``stationary`` = 1)
    The case does not turn: its angle alpha is a constant alpha_s of the
    segment, unknown. With the held angle h_s = (1 + s) alpha_s (indicated
    units, state ``held_angle``) the indicated angle is

    .. math:: z_s = \alpha_g = h_s + e + (1 + s)\,\pi(\theta) + v_r,\qquad R = \sigma_r^2

    (the table comparison's h with alpha_T = 0, plus h_s). At the first row of
    each segment the held angle is reset to a diffuse prior inside that row's
    transition (x_h = 0, F_h = 0, Q_hh = ``held_angle_prior_sigma_deg``^2; the
    smoother sees it); the next rows measure the change of e (D and the
    periodic bias). A row with a table reference uses the table (both hold v_r).
"""

from __future__ import annotations

import math
from typing import TYPE_CHECKING

import numpy as np
from numba import njit

from cvgnav.ekf_measure import innovation_gate, measurement_row, quadratic
from cvgnav.ekf_model import KernelConstants, StateIndex
from cvgnav.ekf_temperature import effective_state, temperature_jacobian

if TYPE_CHECKING:  # pragma: no cover
    pass

__all__ = [
    "EXTRA_MEASUREMENTS",
    "THETA_VARIANCE_FLOOR",
    "amplitude_effort_row",
    "quadrature_effort_row",
    "slope_gradient",
    "stationary_row",
    "reset_held_angle",
    "scalar_update",
    "effort_updates",
]
_NUMPY_SIDE = ("effort_measurement", "stationary_measurement", "ExtraMeasurements")
"""Names of :mod:`cvgnav.ekf_extras` (the numpy side) that this module still gives."""

EXTRA_MEASUREMENTS = ("amplitude_effort", "quadrature_effort", "stationary")
"""The columns of the kernel's extra innovations (``FilterRun.extra_innovation``), in order."""

THETA_VARIANCE_FLOOR = 1e-24
"""Added to every effort variance so that an ideal (noise-free) loop still has R > 0."""


# --- one row, compiled --------------------------------------------------------------------------
@njit(cache=True)
def amplitude_effort_row(x: np.ndarray, theta: float, ix: StateIndex, H: np.ndarray) -> tuple[float, float]:
    """h(x) of the amplitude effort and dh/dtheta, with H (n,) written in place (module notes).

    Parameters
    ----------
    x : ndarray, shape (n,)
        State, SI.
    theta : float
        Measured pattern angle, rad.
    ix : StateIndex
        :meth:`EkfModel.state_index` (needs ``mean_decay``).
    H : ndarray, shape (n,)
        Overwritten with dh/dx.

    Returns
    -------
    h : float
        Predicted effort, 1/s.
    slope : float
        dh/dtheta, 1/s/rad.
    """
    for j in range(H.shape[0]):
        H[j] = 0.0
    c2, s2 = math.cos(2.0 * theta), math.sin(2.0 * theta)
    cc, ss = x[ix.damping_mismatch_cos], x[ix.damping_mismatch_sin]
    rate = x[ix.mean_decay] + cc * c2 + ss * s2
    slope = 2.0 * (ss * c2 - cc * s2)
    H[ix.mean_decay] = 1.0
    H[ix.damping_mismatch_cos] = c2
    H[ix.damping_mismatch_sin] = s2
    if ix.harmonic4_cos >= 0:
        c4, s4 = math.cos(4.0 * theta), math.sin(4.0 * theta)
        a4, b4 = x[ix.harmonic4_cos], x[ix.harmonic4_sin]
        rate += a4 * c4 + b4 * s4
        slope += 4.0 * (b4 * c4 - a4 * s4)
        H[ix.harmonic4_cos] = c4
        H[ix.harmonic4_sin] = s4
    if ix.effort_offset_cos >= 0:
        dc, ds = x[ix.effort_offset_cos], x[ix.effort_offset_sin]
        rate += dc * c2 + ds * s2
        slope += 2.0 * (ds * c2 - dc * s2)
        H[ix.effort_offset_cos] = c2
        H[ix.effort_offset_sin] = s2
    return rate, slope


@njit(cache=True)
def quadrature_effort_row(x: np.ndarray, theta: float, ix: StateIndex, H: np.ndarray) -> tuple[float, float]:
    """h(x) of the quadrature effort and dh/dtheta, with H (n,) written in place (module notes).

    Parameters
    ----------
    x, theta, ix, H
        As in :func:`amplitude_effort_row` (needs ``frequency_mismatch_cos/sin``).

    Returns
    -------
    h : float
        Predicted effort, rad/s.
    slope : float
        dh/dtheta, rad/s/rad.
    """
    for j in range(H.shape[0]):
        H[j] = 0.0
    c2, s2 = math.cos(2.0 * theta), math.sin(2.0 * theta)
    cw, sw = x[ix.frequency_mismatch_cos], x[ix.frequency_mismatch_sin]
    H[ix.frequency_mismatch_cos] = s2
    H[ix.frequency_mismatch_sin] = -c2
    return cw * s2 - sw * c2, 2.0 * (cw * c2 + sw * s2)


@njit(cache=True)
def slope_gradient(which: int, theta: float, offset: float, ix: StateIndex, G: np.ndarray) -> None:
    r"""G = d(dh/dtheta)/dx = dH/dtheta of an effort, written in place (module notes: the slope's variance G P G^T).

    Parameters
    ----------
    which : int
        0: the amplitude effort, 1: the quadrature effort (:data:`EXTRA_MEASUREMENTS`).
    theta : float
        Measured pattern angle, rad.
    offset : float
        The row's Delta T, K (the temperature coefficients' entries, as in
        :func:`cvgnav.ekf_temperature.temperature_jacobian`; ignored without them).
    ix : StateIndex
        :meth:`EkfModel.state_index`.
    G : ndarray, shape (n,)
        Overwritten.

    Notes
    -----
    The slopes of :func:`amplitude_effort_row` and :func:`quadrature_effort_row`
    are linear in the state, so G does not depend on it:

    .. math:: h_\theta = 2 (s \cos 2\theta - c \sin 2\theta) + 4 (b_4 \cos 4\theta - a_4 \sin 4\theta),
              \qquad h_\theta^{(q)} = 2 (c_\omega \cos 2\theta + s_\omega \sin 2\theta).
    """
    for j in range(G.shape[0]):
        G[j] = 0.0
    c2, s2 = math.cos(2.0 * theta), math.sin(2.0 * theta)
    if which == 1:
        G[ix.frequency_mismatch_cos] = 2.0 * c2
        G[ix.frequency_mismatch_sin] = 2.0 * s2
        return
    G[ix.damping_mismatch_cos] = -2.0 * s2
    G[ix.damping_mismatch_sin] = 2.0 * c2
    if ix.harmonic4_cos >= 0:
        G[ix.harmonic4_cos] = -4.0 * math.sin(4.0 * theta)
        G[ix.harmonic4_sin] = 4.0 * math.cos(4.0 * theta)
    if ix.effort_offset_cos >= 0:
        G[ix.effort_offset_cos] = -2.0 * s2
        G[ix.effort_offset_sin] = 2.0 * c2
    if ix.damping_mismatch_temperature_cos >= 0:
        temperature_jacobian(G, offset, ix, True)


@njit(cache=True)
def stationary_row(x: np.ndarray, theta: float, const: KernelConstants, ix: StateIndex, H: np.ndarray) -> float:
    """h(x) = h_s + e + (1 + s) pi(theta) of a stationary row's indicated angle, H written in place.

    Parameters
    ----------
    x, theta, ix, H
        As in :func:`amplitude_effort_row` (needs ``held_angle``).
    const : KernelConstants
        :meth:`EkfModel.kernel_constants`.

    Returns
    -------
    float
        Predicted indicated angle, rad.
    """
    h = measurement_row(x, theta, 0.0, const, ix, H)
    H[ix.held_angle] = 1.0
    return h + x[ix.held_angle]


@njit(cache=True)
def reset_held_angle(x: np.ndarray, F: np.ndarray, Q: np.ndarray, ix: StateIndex, variance: float) -> None:
    """Make this step's transition forget the held angle: x_h = 0, F_h = 0, Q_hh = ``variance`` (in place).

    Parameters
    ----------
    x : ndarray, shape (n,)
        The predicted state (its held angle is set to 0).
    F, Q : ndarray, shape (n, n)
        The step's transition and process noise (their held-angle row and
        column are replaced).
    ix : StateIndex
        The indices (needs ``held_angle``).
    variance : float
        The diffuse prior variance, rad^2.
    """
    h = ix.held_angle
    x[h] = 0.0
    for j in range(x.shape[0]):
        F[h, j] = 0.0
        Q[h, j] = 0.0
        Q[j, h] = 0.0
    Q[h, h] = variance


@njit(cache=True)
def scalar_update(
    x: np.ndarray,
    P: np.ndarray,
    H: np.ndarray,
    y: float,
    R: float,
    tmp: np.ndarray,
    Pn: np.ndarray,
    K: np.ndarray,
    HP: np.ndarray,
) -> float:
    """One scalar Joseph-form update in place; returns S = H P H^T + R.

    x += K y, P = (I - K H) P (I - K H)^T + K R K^T with K = P H^T / S (the
    Joseph form keeps P symmetric and positive through the sequence of
    updates of a row). ``tmp``, ``Pn`` (n, n) and ``K``, ``HP`` (n,) are scratch.

    Parameters
    ----------
    x : ndarray, shape (n,)
        State, updated.
    P : ndarray, shape (n, n)
        Covariance, updated.
    H : ndarray, shape (n,)
        dh/dx.
    y : float
        Innovation.
    R : float
        Measurement variance.
    tmp, Pn, K, HP : ndarray
        Scratch.

    Returns
    -------
    float
        S, the innovation variance before the update.
    """
    n = x.shape[0]
    S = quadratic(P, H, H) + R
    for a in range(n):
        acc = 0.0
        row = 0.0
        for c in range(n):
            acc += P[a, c] * H[c]
            row += H[c] * P[c, a]
        K[a] = acc / S
        HP[a] = row
    for a in range(n):
        x[a] += K[a] * y
    for a in range(n):
        for b in range(n):
            tmp[a, b] = P[a, b] - K[a] * HP[b]
    for a in range(n):
        acc = 0.0
        for c in range(n):
            acc += tmp[a, c] * H[c]
        HP[a] = acc
    for a in range(n):
        for b in range(n):
            Pn[a, b] = tmp[a, b] - HP[a] * K[b] + K[a] * R * K[b]
    for a in range(n):
        for b in range(n):
            P[a, b] = Pn[a, b]
    return S


@njit(cache=True)
def effort_updates(
    x: np.ndarray,
    P: np.ndarray,
    theta: float,
    amplitude: float,
    quadrature: float,
    const: KernelConstants,
    ix: StateIndex,
    runs: np.ndarray,
    innov: np.ndarray,
    innov_var: np.ndarray,
    gated: np.ndarray,
    H: np.ndarray,
    tmp: np.ndarray,
    Pn: np.ndarray,
    K: np.ndarray,
    HP: np.ndarray,
    offset: float = 0.0,
) -> None:
    """The amplitude and the quadrature effort of one row, gated, each a scalar update (in place).

    Parameters
    ----------
    x, P : ndarray, shapes (n,) and (n, n)
        The state before the row's measurements; updated.
    theta : float
        Measured pattern angle, rad.
    amplitude, quadrature : float
        The logged efforts (1/s, rad/s); NaN where not logged, or without the states.
    const, ix
        :meth:`EkfModel.kernel_constants` and :meth:`EkfModel.state_index`.
    runs : ndarray, shape (3,)
        Gated runs of the three extra measurements (:data:`EXTRA_MEASUREMENTS`), updated.
    innov, innov_var : ndarray, shape (3,)
        y and S of the two efforts, written where used (left as they are, NaN
        from :func:`cvgnav.ekf_kernel.allocate_outputs`, elsewhere).
    gated : ndarray of bool, shape (3,)
        Written where an effort was gated.
    H, tmp, Pn, K, HP : ndarray
        Scratch of shapes (n,), (n, n), (n, n), (n,), (n,).
    offset : float
        The row's Delta T, K (with the temperature coefficients, :mod:`cvgnav.ekf_temperature`).
    """
    theta_var = const.theta_noise * const.theta_noise
    for j in range(2):
        if j == 0:
            z = amplitude
            if math.isnan(z) or ix.mean_decay < 0:
                continue
            if ix.damping_mismatch_temperature_cos >= 0:  # at the row's temperature (K is scratch here)
                effective_state(x, offset, ix, K, True)
                h, slope = amplitude_effort_row(K, theta, ix, H)
                temperature_jacobian(H, offset, ix, True)
            else:
                h, slope = amplitude_effort_row(x, theta, ix, H)
            white = const.amplitude_effort_variance
        else:
            z = quadrature
            if math.isnan(z) or ix.frequency_mismatch_cos < 0:
                continue
            h, slope = quadrature_effort_row(x, theta, ix, H)
            white = const.quadrature_effort_variance
        slope_gradient(j, theta, offset, ix, HP)  # HP is scratch until the update
        R = white + (slope * slope + quadratic(P, HP, HP)) * theta_var + THETA_VARIANCE_FLOOR
        y = z - h
        S = quadratic(P, H, H) + R
        rejected, runs[j] = innovation_gate(y, S, const.gate_threshold, runs[j], const.gate_max_consecutive)
        if rejected:
            gated[j] = True
        else:
            innov_var[j] = scalar_update(x, P, H, y, R, tmp, Pn, K, HP)
            innov[j] = y


def __getattr__(name: str):
    """The numpy side's names (:mod:`cvgnav.ekf_extras`, which builds on this module), imported on first use."""
    if name in _NUMPY_SIDE:
        from cvgnav import ekf_extras

        return getattr(ekf_extras, name)
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
