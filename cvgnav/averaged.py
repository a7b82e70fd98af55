"""Averaged (slow-variable) dynamics of the whole-angle gyro, compiled.

State: pattern angle theta, energy E = a^2 + q^2, quadrature Q = 2 a q, and
the integrators of the amplitude and quadrature PI loops.

Notes
-----
Free dynamics (Lynch, IEEE Std 1431 Annex B; thesis eq. 3.8), in the sign
conventions of DESIGN 2.4, with R = sqrt(E^2 - Q^2):

.. math::

    \\dot E &= -\\tfrac{2}{\\tau} E - \\Delta(1/\\tau) \\cos 2(\\theta-\\theta_\\tau) R \\\\
    \\dot Q &= -\\tfrac{2}{\\tau} Q - \\Delta\\omega \\sin 2(\\theta-\\theta_\\omega) R \\\\
    \\dot\\theta &= -k\\Omega + \\tfrac12 \\Delta(1/\\tau) \\sin 2(\\theta-\\theta_\\tau) E/R
                   + \\tfrac12 \\Delta\\omega \\cos 2(\\theta-\\theta_\\omega) Q/R - k D

(D: constant drift of the indicated case angle.)

Control forces, averaged. Write the orbit as a cos(wt+phi) along the pattern
axis e and q sin(wt+phi) across it, a^2 = (E + R)/2.

* Amplitude loop: a force g (v . e) e along the pattern, in phase with the
  velocity (a negative damping of gain g, 1/s), grows a at g/2 and leaves q
  and theta alone, so it adds g a^2 to dE/dt and g Q / 2 to dQ/dt.
* Quadrature loop: a force u (x . e) across the pattern, in phase with the
  displacement along it (a stiffness coupling, like the frequency split),
  grows q at u a / (2 w), so it adds u a^2 / w to dQ/dt and u Q / (2 w) to
  dE/dt, and leaves theta alone.

Both are PI loops: g = K_p e_E + I_E with e_E = (E_ref - E)/E_ref and
dI_E/dt = K_i e_E; u / w = -(K_p p + I_Q) with p = Q/E and dI_Q/dt = K_i p.
Linearised, each error obeys s^2 + K_p s + K_i = 0, so K_i = w_n^2 and
K_p = 2 zeta w_n for a loop of natural frequency w_n = 2 pi * bandwidth.
The amplitude integrator starts at its steady state 2/tau.

Integration. The k*Omega term is integrated exactly: the solver carries
psi = theta + k alpha(t), with alpha(t) the exact table angle of the
profile, so rate steps cost no accuracy; RK4 handles the slow remainder.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from numba import njit

from cvgnav.errors import InputError
from cvgnav.params import GyroParameters

IDEAL, LOOP, OFF = 0, 1, 2
_MODES = {"ideal": IDEAL, "loop": LOOP, "off": OFF}


@dataclass(frozen=True)
class ControlLoops:
    """Amplitude and quadrature control of the averaged model.

    Parameters
    ----------
    amplitude, quadrature : {"ideal", "loop", "off"}
        ``ideal`` holds E (or Q = 0) exactly, ``loop`` closes a PI loop of
        the given bandwidth, ``off`` leaves the resonator free.
    amplitude_bandwidth, quadrature_bandwidth : float
        Natural frequency of each PI loop, Hz.
    damping_ratio : float
        Damping ratio zeta of both loops.
    """

    amplitude: str = "ideal"
    quadrature: str = "ideal"
    amplitude_bandwidth: float = 10.0
    quadrature_bandwidth: float = 10.0
    damping_ratio: float = 0.7

    def __post_init__(self):
        for name in ("amplitude", "quadrature"):
            if getattr(self, name) not in _MODES:
                raise InputError(f"{name} control must be one of {sorted(_MODES)}, got {getattr(self, name)!r}")
        for name in ("amplitude_bandwidth", "quadrature_bandwidth", "damping_ratio"):
            if not getattr(self, name) > 0:
                raise InputError(f"{name} must be positive, got {getattr(self, name)}")

    def gains(self) -> tuple[float, float, float, float]:
        """(K_p, K_i) of the amplitude loop, then of the quadrature loop."""
        wa = 2 * math.pi * self.amplitude_bandwidth
        wq = 2 * math.pi * self.quadrature_bandwidth
        z = self.damping_ratio
        return 2 * z * wa, wa * wa, 2 * z * wq, wq * wq

    def fastest_rate(self) -> float:
        """Largest loop rate, rad/s, that the integration step must resolve."""
        rates = [0.0]
        if self.amplitude == "loop":
            rates.append(2 * math.pi * self.amplitude_bandwidth * (1 + 2 * self.damping_ratio))
        if self.quadrature == "loop":
            rates.append(2 * math.pi * self.quadrature_bandwidth * (1 + 2 * self.damping_ratio))
        return max(rates)


def pack_parameters(params: GyroParameters, controls: ControlLoops, energy_ref: float) -> np.ndarray:
    """The parameter vector of the compiled kernels (order fixed by ``_rhs``)."""
    kpa, kia, kpq, kiq = controls.gains()
    return np.array(
        [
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
            float(_MODES[controls.amplitude]),
            float(_MODES[controls.quadrature]),
        ]
    )


@njit(cache=True)
def _rhs(theta, E, Q, IE, IQ, p, out):
    """Slow-state derivatives without the -k Omega term (see module notes).

    Writes (dpsi, dE, dQ, dIE, dIQ) into ``out``.
    """
    inv_tau, dmis, dw, th_tau, th_om, k, drift, eref = p[0], p[1], p[2], p[3], p[4], p[5], p[6], p[7]
    kpa, kia, kpq, kiq = p[8], p[9], p[10], p[11]
    amode, qmode = int(p[12]), int(p[13])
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
    dIE = 0.0
    dIQ = 0.0
    if amode == 1:
        err = (eref - E) / eref
        g = kpa * err + IE
        dE += g * a2
        dQ += 0.5 * g * Q
        dIE = kia * err
    if qmode == 1:
        pq = Q / E
        u_over_w = -(kpq * pq + IQ)
        dQ += u_over_w * a2
        dE += 0.5 * u_over_w * Q
        dIQ = kiq * pq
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
def integrate(alpha_half, n_sub, state0, p, bryan_factor, arw_increments):
    """RK4 over a uniform grid; returns the slow state at every sample.

    Parameters
    ----------
    alpha_half : ndarray, shape ((N-1) * n_sub * 2 + 1,)
        Exact table angle alpha (rad) on the half-substep grid.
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
    psi = state0[0] + k * alpha_half[0]
    s = np.empty(5)
    s[0] = psi
    s[1] = state0[1]
    s[2] = state0[2]
    s[3] = state0[3]
    s[4] = state0[4]
    out[0, :] = state0
    k1 = np.empty(5)
    k2 = np.empty(5)
    k3 = np.empty(5)
    k4 = np.empty(5)
    tmp = np.empty(5)
    h = p[14]  # RK4 substep, s
    j = 0
    for i in range(1, n_samples):
        for _ in range(n_sub):
            a0 = alpha_half[j]
            am = alpha_half[j + 1]
            a1 = alpha_half[j + 2]
            _rhs(s[0] - k * a0, s[1], s[2], s[3], s[4], p, k1)
            for m in range(5):
                tmp[m] = s[m] + 0.5 * h * k1[m]
            _rhs(tmp[0] - k * am, tmp[1], tmp[2], tmp[3], tmp[4], p, k2)
            for m in range(5):
                tmp[m] = s[m] + 0.5 * h * k2[m]
            _rhs(tmp[0] - k * am, tmp[1], tmp[2], tmp[3], tmp[4], p, k3)
            for m in range(5):
                tmp[m] = s[m] + h * k3[m]
            _rhs(tmp[0] - k * a1, tmp[1], tmp[2], tmp[3], tmp[4], p, k4)
            for m in range(5):
                s[m] += h / 6.0 * (k1[m] + 2.0 * k2[m] + 2.0 * k3[m] + k4[m])
            j += 2
        s[0] += arw_increments[i - 1]
        out[i, 0] = s[0] - k * alpha_half[j]
        out[i, 1] = s[1]
        out[i, 2] = s[2]
        out[i, 3] = s[3]
        out[i, 4] = s[4]
    return out


def derivatives(
    theta: float,
    energy: float,
    quadrature: float,
    rate: float,
    params: GyroParameters,
    controls: ControlLoops | None = None,
) -> tuple[float, float, float]:
    """Free averaged rates (dtheta/dt, dE/dt, dQ/dt) at one state, SI units.

    With ``controls`` None the resonator is free (no control forces); this
    is the form checked against the fast-variable model.
    """
    controls = controls or ControlLoops(amplitude="off", quadrature="off")
    p = np.append(pack_parameters(params, controls, energy), 1.0)
    out = np.empty(5)
    _rhs(theta, energy, quadrature, 2 * params.mean_decay_rate, 0.0, p, out)
    return out[0] - params.bryan_factor * rate, out[1], out[2]


def run(
    params: GyroParameters,
    alpha_of_t,
    sample_times: np.ndarray,
    *,
    controls: ControlLoops,
    theta0: float = 0.0,
    energy0: float = 1.0,
    quadrature0: float = 0.0,
    arw_increments: np.ndarray | None = None,
    substeps: int | None = None,
    block_samples: int = 1_000_000,
    progress: bool = True,
) -> np.ndarray:
    """Integrate the averaged model on a uniform sample grid.

    Parameters
    ----------
    params : GyroParameters
        The gyro (truth).
    alpha_of_t : callable
        Exact table angle alpha(t), rad, vectorised (a profile's ``angle``).
    sample_times : ndarray, shape (N,)
        Uniformly spaced sample times, s.
    controls : ControlLoops
        Amplitude and quadrature control.
    theta0, energy0, quadrature0 : float
        Initial pattern angle (rad), energy and quadrature (normalised units).
    arw_increments : ndarray, shape (N-1,), optional
        Random-walk increments of the pattern angle, rad.
    substeps : int, optional
        RK4 substeps per sample; by default enough to resolve the loops.
    block_samples : int
        Samples integrated per compiled call (bounds the memory of the grid).
    progress : bool
        Show a progress bar on runs longer than one block (on a terminal).

    Returns
    -------
    ndarray, shape (N, 5)
        (theta, E, Q, I_E, I_Q) at each sample.
    """
    t = np.asarray(sample_times, dtype=float)
    if t.ndim != 1 or t.size < 2:
        raise InputError("need at least two sample times")
    dt = float(t[1] - t[0])
    if not dt > 0 or not np.allclose(np.diff(t), dt, rtol=1e-9, atol=1e-12):
        raise InputError("the averaged simulator needs uniformly spaced, increasing sample times")
    if substeps is None:
        fastest = max(controls.fastest_rate(), abs(params.damping_mismatch), 2 * params.mean_decay_rate)
        substeps = max(1, int(math.ceil(fastest * dt / 0.25)))
    h = dt / substeps
    if arw_increments is None:
        arw_increments = np.zeros(t.size - 1)
    arw_increments = np.asarray(arw_increments, dtype=float)
    p = np.append(pack_parameters(params, controls, energy0), h)
    state = np.array(
        [theta0, energy0, quadrature0 if controls.quadrature != "ideal" else 0.0, 2 * params.mean_decay_rate, 0.0]
    )
    out = np.empty((t.size, 5))
    out[0] = state
    # Blocks bound the memory of the half-step grid and drive the progress bar; the state
    # (theta and the loop integrators) carries over exactly from block to block.
    starts = range(0, t.size - 1, block_samples)
    bar = None
    if progress and t.size > block_samples:
        from tqdm import tqdm

        bar = tqdm(total=t.size - 1, unit="sample", unit_scale=True, desc="averaged model", leave=False, disable=None)
    for i0 in starts:
        i1 = min(i0 + block_samples, t.size - 1)
        half_grid = t[i0] + 0.5 * h * np.arange((i1 - i0) * substeps * 2 + 1)
        alpha_half = np.asarray(alpha_of_t(half_grid), dtype=float)
        block = integrate(alpha_half, int(substeps), state, p, params.bryan_factor, arw_increments[i0:i1])
        out[i0 + 1 : i1 + 1] = block[1:]
        state = block[-1].copy()
        if bar is not None:
            bar.update(i1 - i0)
    if bar is not None:
        bar.close()
    return out
