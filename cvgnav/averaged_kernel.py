r"""Compiled core of the averaged model: the slow-state derivatives, RK4, the loops' efforts.

``cvgnav.averaged`` packs the parameter vector (:data:`P_LEN` entries, laid
out by :func:`pack_parameters`) and drives :func:`integrate`
over blocks of samples; the equations are in its module notes and in
docs/error_model.md 8 (the control-force terms, the efforts, the virtual
precession).

Integration. The k Omega term and the commanded virtual precession are
integrated exactly: the solver carries psi = theta + k alpha(t) - beta(t),
with alpha(t) the exact table angle of the profile and beta(t) the virtual
angle the ideal virtual force turns the pattern by (the integral of the
commanded rate over 1 + g, the actuator gain error), so rate steps cost no
accuracy; RK4 handles the slow remainder.
"""

from __future__ import annotations

import math
from typing import TYPE_CHECKING

import numpy as np
from numba import njit

from cvgnav.readout import pickoff_matrix

if TYPE_CHECKING:  # pragma: no cover
    from cvgnav.averaged import ControlLoops
    from cvgnav.params import GyroParameters

P_LEN = 31
"""Length of the parameter vector."""
P_STEP = 14
"""Index of the RK4 substep in the parameter vector (the entries before it are the resonator and the loops)."""
N_RHS = 9
"""Length of the output of :func:`rhs`."""
IDEAL, LOOP, OFF = 0, 1, 2
MODES = {"ideal": IDEAL, "loop": LOOP, "off": OFF}
"""Codes of the loop modes in the parameter vector."""


def pack_parameters(params: GyroParameters, controls: ControlLoops, energy_ref: float, step: float = 0.0) -> np.ndarray:
    """The parameter vector of the compiled kernels (order fixed by ``cvgnav.averaged_kernel.rhs``).

    Parameters
    ----------
    params : GyroParameters
        The gyro (truth).
    controls : ControlLoops
        Loop modes and gains.
    energy_ref : float
        E_ref the amplitude loop holds.
    step : float
        RK4 substep h, s.

    Returns
    -------
    ndarray, shape (31,)
    """
    kpa, kia, kpq, kiq = controls.gains()
    m = pickoff_matrix(params.pickoff_gain_asymmetry, params.theta_pickoff, params.pickoff_misalignment)
    perfect_pickoff = params.pickoff_gain_asymmetry == 0.0 and params.pickoff_misalignment == 0.0
    p = np.zeros(P_LEN)
    p[:P_STEP] = [
        params.mean_decay_rate,
        params.damping_mismatch,
        params.frequency_mismatch_rad,
        params.theta_tau,
        params.theta_omega,
        params.bryan_factor,
        params.drift,
        energy_ref,
        kpa,
        kia,
        kpq,
        kiq,
        float(MODES[controls.amplitude]),
        float(MODES[controls.quadrature]),
    ]
    p[P_STEP] = step
    p[15:19] = [params.damping_harmonic4, params.theta_tau4, params.frequency_harmonic4_rad, params.theta_omega4]
    p[19:23] = m.ravel()
    p[23:25] = [params.forcer_gain_asymmetry, params.theta_forcer]
    p[25:29] = [
        params.reference_temperature,
        params.mean_decay_rate_per_c,
        params.damping_mismatch_per_c,
        params.theta_tau_per_c,
    ]
    p[29] = 0.0 if perfect_pickoff else 1.0
    p[30] = 1.0 / (1.0 + params.actuator_gain_error)
    return p


@njit(cache=True)
def rhs(
    theta: float, E: float, Q: float, IE: float, IQ: float, temp: float, vrate: float, p: np.ndarray, out: np.ndarray
) -> None:
    """Slow-state derivatives without the -k Omega term and the exact virtual part (module notes).

    Parameters
    ----------
    theta, E, Q : float
        Pattern angle (rad), energy and quadrature.
    IE, IQ : float
        Integrators of the amplitude (1/s) and quadrature (1/s) PI loops.
    temp : float
        Resonator temperature, degC.
    vrate : float
        Commanded virtual precession rate of the pattern, rad/s (0: none).
    p : ndarray, shape (:data:`P_LEN`,)
        Parameter vector of :func:`pack_parameters`.
    out : ndarray, shape (:data:`N_RHS`,)
        Out: (dpsi, dE, dQ, dIE, dIQ), then the amplitude loop's output g
        (1/s, 0 unless a PI loop), the quadrature loop's output u / w
        (rad/s, likewise), and dE, dQ of everything but the ideal loops
        (what an ideal loop cancels).
    """
    dT = temp - p[25]
    inv_tau = p[0] + p[26] * dT
    dmis = p[1] + p[27] * dT
    th_tau = p[3] + p[28] * dT
    dw, th_om, k, drift, eref = p[2], p[4], p[5], p[6], p[7]
    kpa, kia, kpq, kiq = p[8], p[9], p[10], p[11]
    amode, qmode = int(p[12]), int(p[13])
    d4, th_tau4, dw4, th_om4 = p[15], p[16], p[17], p[18]
    act = p[30]  # applied / commanded force: 1 / (1 + actuator gain error)
    r2 = E * E - Q * Q
    root = math.sqrt(r2) if r2 > 1e-300 else 1e-150
    a2 = 0.5 * (E + root)
    s_tau = math.sin(2.0 * (theta - th_tau))
    c_tau = math.cos(2.0 * (theta - th_tau))
    s_om = math.sin(2.0 * (theta - th_om))
    c_om = math.cos(2.0 * (theta - th_om))
    dE = -2.0 * inv_tau * E - dmis * c_tau * root
    dQ = -2.0 * inv_tau * Q - dw * s_om * root
    dpsi = 0.5 * dmis * s_tau * E / root + 0.5 * dw * c_om * Q / root - k * drift
    if d4 != 0.0:
        dE -= d4 * math.cos(4.0 * (theta - th_tau4)) * root
        dpsi += 0.5 * d4 * math.sin(4.0 * (theta - th_tau4)) * E / root
    if dw4 != 0.0:
        dQ -= dw4 * math.sin(4.0 * (theta - th_om4)) * root
        dpsi += 0.5 * dw4 * math.cos(4.0 * (theta - th_om4)) * Q / root
    # what the loops see through the pickoffs (cvgnav.averaged notes)
    e_meas = E
    q_meas = Q
    gain_e = 1.0
    eps = 0.0
    if p[29] != 0.0:
        c = math.cos(theta)
        s = math.sin(theta)
        mex = p[19] * c + p[20] * s
        mey = p[21] * c + p[22] * s
        mnx = -p[19] * s + p[20] * c
        mny = -p[21] * s + p[22] * c
        gain_e = math.sqrt(mex * mex + mey * mey)
        eps = math.atan2(-s * mex + c * mey, c * mex + s * mey)
        e_meas = a2 * gain_e * gain_e + (E - a2) * (mnx * mnx + mny * mny)
        q_meas = (p[19] * p[22] - p[20] * p[21]) * Q
    gamma, th_f = p[23], p[24]
    dIE = 0.0
    dIQ = 0.0
    g = 0.0
    u_over_w = 0.0
    if vrate != 0.0:
        # virtual precession: the force 2 vrate (v . e_m) n_m, through the forcers (docs/error_model.md 8)
        wv = 2.0 * vrate * gain_e * act
        across = wv
        along = -wv * eps
        if gamma != 0.0:
            across *= 1.0 + gamma * math.sin(theta - th_f) ** 2
            along += 0.5 * wv * gamma * math.sin(2.0 * (th_f - theta))
        dpsi += 0.5 * across * a2 / root - act * vrate  # act * vrate: the part psi carries exactly
        dE += along * a2
        dQ += 0.5 * along * Q
    if amode == 1:
        err = (eref - e_meas) / eref
        g = kpa * err + IE
        along = g * gain_e * act
        if gamma != 0.0:
            along *= 1.0 + gamma * math.cos(theta - th_f) ** 2
        dE += along * a2
        dQ += 0.5 * along * Q
        across = g * gain_e * act * (eps + 0.5 * gamma * math.sin(2.0 * (th_f - theta)))
        dpsi += 0.5 * across
        dIE = kia * err
    if qmode == 1:
        pq = q_meas / e_meas
        u_over_w = -(kpq * pq + IQ)
        uq = u_over_w * gain_e * act
        dE += 0.5 * uq * Q
        if gamma != 0.0:
            uq *= 1.0 + gamma * math.sin(theta - th_f) ** 2
        dQ += uq * a2
        dIQ = kiq * pq
    out[5] = g
    out[6] = u_over_w
    out[7] = dE
    out[8] = dQ
    if amode == 0:
        dE = 0.0
    if qmode == 0:
        dQ = 0.0
    out[0] = dpsi
    out[1] = dE
    out[2] = dQ
    out[3] = dIE
    out[4] = dIQ


@njit(cache=True)
def integrate(
    alpha_half: np.ndarray,
    temp_half: np.ndarray,
    beta_half: np.ndarray,
    vrate_half: np.ndarray,
    n_sub: int,
    state0: np.ndarray,
    p: np.ndarray,
    bryan_factor: float,
    arw_increments: np.ndarray,
) -> np.ndarray:
    """RK4 over a uniform grid; returns the slow state at every sample.

    Parameters
    ----------
    alpha_half : ndarray, shape ((N-1) * n_sub * 2 + 1,)
        Exact table angle alpha (rad) on the half-substep grid.
    temp_half : ndarray, same shape as ``alpha_half``
        Resonator temperature (degC) on the same grid.
    beta_half, vrate_half : ndarray, same shape as ``alpha_half``, or empty
        Virtual angle beta (rad, module notes) and commanded virtual rate
        (rad/s) on the same grid; empty arrays: no virtual precession.
    n_sub : int
        RK4 substeps per sample interval.
    state0 : ndarray, shape (5,)
        (theta, E, Q, I_E, I_Q) at the first sample.
    p : ndarray
        Parameter vector of :func:`pack_parameters`.
    bryan_factor : float
        k, to map alpha to the pattern angle.
    arw_increments : ndarray, shape (N-1,)
        Random-walk increments of the pattern angle (rad) added at the end
        of each sample interval.

    Returns
    -------
    ndarray, shape (N, 5)
        (theta, E, Q, I_E, I_Q) at each sample, theta in rad.
    """
    n_samples = arw_increments.shape[0] + 1
    out = np.empty((n_samples, 5))
    k = bryan_factor
    virtual = beta_half.shape[0] > 0
    s = np.empty(5)
    s[0] = state0[0] + k * alpha_half[0]
    if virtual:
        s[0] -= beta_half[0]
    for m in range(1, 5):
        s[m] = state0[m]
    out[0, :] = state0
    k1 = np.empty(N_RHS)
    k2 = np.empty(N_RHS)
    k3 = np.empty(N_RHS)
    k4 = np.empty(N_RHS)
    tmp = np.empty(5)
    h = p[P_STEP]  # RK4 substep, s
    j = 0
    for i in range(1, n_samples):
        for _ in range(n_sub):
            a0, am, a1 = alpha_half[j], alpha_half[j + 1], alpha_half[j + 2]
            t0, tm, t1 = temp_half[j], temp_half[j + 1], temp_half[j + 2]
            th0 = s[0] - k * a0
            v0 = vm = v1 = 0.0
            if virtual:
                th0 += beta_half[j]
                v0, vm, v1 = vrate_half[j], vrate_half[j + 1], vrate_half[j + 2]
            rhs(th0, s[1], s[2], s[3], s[4], t0, v0, p, k1)
            for m in range(5):
                tmp[m] = s[m] + 0.5 * h * k1[m]
            thm = tmp[0] - k * am
            if virtual:
                thm += beta_half[j + 1]
            rhs(thm, tmp[1], tmp[2], tmp[3], tmp[4], tm, vm, p, k2)
            for m in range(5):
                tmp[m] = s[m] + 0.5 * h * k2[m]
            thm = tmp[0] - k * am
            if virtual:
                thm += beta_half[j + 1]
            rhs(thm, tmp[1], tmp[2], tmp[3], tmp[4], tm, vm, p, k3)
            for m in range(5):
                tmp[m] = s[m] + h * k3[m]
            th1 = tmp[0] - k * a1
            if virtual:
                th1 += beta_half[j + 2]
            rhs(th1, tmp[1], tmp[2], tmp[3], tmp[4], t1, v1, p, k4)
            for m in range(5):
                s[m] += h / 6.0 * (k1[m] + 2.0 * k2[m] + 2.0 * k3[m] + k4[m])
            j += 2
        s[0] += arw_increments[i - 1]
        out[i, 0] = s[0] - k * alpha_half[j]
        if virtual:
            out[i, 0] += beta_half[j]
        for m in range(1, 5):
            out[i, m] = s[m]
    return out


@njit(cache=True)
def efforts(states: np.ndarray, temps: np.ndarray, vrates: np.ndarray, p: np.ndarray) -> np.ndarray:
    """The loops' efforts at each sample: what each loop cancels, or its PI output.

    Parameters
    ----------
    states : ndarray, shape (M, 5)
        (theta, E, Q, I_E, I_Q) at the samples (:func:`integrate`).
    temps : ndarray, shape (M,)
        Resonator temperature, degC.
    vrates : ndarray, shape (M,), or empty
        Commanded virtual precession rate, rad/s (empty: none).
    p : ndarray
        Parameter vector of :func:`pack_parameters`.

    Returns
    -------
    ndarray, shape (M, 2)
        Amplitude effort (1/s): -dE/E of everything else for an ideal loop,
        the output g for a PI loop, 0 when off; quadrature effort (rad/s):
        -dQ/E of everything else for an ideal loop, u / w for a PI loop, 0
        when off (docs/error_model.md 8).
    """
    m = states.shape[0]
    out = np.empty((m, 2))
    buf = np.empty(N_RHS)
    amode, qmode = int(p[12]), int(p[13])
    virtual = vrates.shape[0] > 0
    for i in range(m):
        theta, E = states[i, 0], states[i, 1]
        rhs(theta, E, states[i, 2], states[i, 3], states[i, 4], temps[i], vrates[i] if virtual else 0.0, p, buf)
        out[i, 0] = buf[5] if amode == 1 else (-buf[7] / E if amode == 0 else 0.0)
        out[i, 1] = buf[6] if qmode == 1 else (-buf[8] / E if qmode == 0 else 0.0)
    return out
