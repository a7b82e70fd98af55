r"""Averaged (slow-variable) dynamics of the whole-angle gyro, compiled.

State: pattern angle theta, energy E = a^2 + q^2, quadrature Q = 2 a q, and
the integrators of the amplitude and quadrature PI loops.

Notes
-----
Free dynamics (Lynch, IEEE Std 1431 Annex B; thesis eq. 3.8), in the sign
conventions of DESIGN 2.4, with R = sqrt(E^2 - Q^2):

.. math::

    \dot E &= -\tfrac{2}{\tau} E - \Delta(1/\tau) \cos 2(\theta-\theta_\tau) R
              - D_4 \cos 4(\theta-\theta_{\tau 4}) R \\
    \dot Q &= -\tfrac{2}{\tau} Q - \Delta\omega \sin 2(\theta-\theta_\omega) R
              - \Delta\omega_4 \sin 4(\theta-\theta_{\omega 4}) R \\
    \dot\theta &= -k\Omega + \tfrac12 \Delta(1/\tau) \sin 2(\theta-\theta_\tau) E/R
                   + \tfrac12 D_4 \sin 4(\theta-\theta_{\tau 4}) E/R \\
               &\quad + \tfrac12 \Delta\omega \cos 2(\theta-\theta_\omega) Q/R
                   + \tfrac12 \Delta\omega_4 \cos 4(\theta-\theta_{\omega 4}) Q/R - k D

(D: constant drift of the indicated case angle; the 4-theta terms follow
from the fast model's anisotropy phasor, docs/error_model.md 1). With a
temperature profile, 1/tau, Delta(1/tau) and theta_tau are linear in the
temperature at each instant (``GyroParameters.temperature_terms``).

Control forces, averaged. Write the orbit as a cos(wt+phi) along the pattern
axis e and q sin(wt+phi) across it, a^2 = (E + R)/2.

* Amplitude loop: a force g (v . e) e along the pattern, in phase with the
  velocity (a negative damping of gain g, 1/s), grows a at g/2 and leaves q
  and theta alone, so it adds g a^2 to dE/dt and g Q / 2 to dQ/dt.
* Quadrature loop: a force u (x . e) n across the pattern, in phase with the
  displacement along it (a stiffness coupling, like the frequency split),
  grows q at u a / (2 w), so it adds u a^2 / w to dQ/dt and u Q / (2 w) to
  dE/dt, and leaves theta alone.
* Through real electronics (docs/error_model.md 2, 3) the loops see the
  pickoff signals M r: they hold the measured E_m = a^2 |M e|^2 + q^2 |M n|^2
  and null Q_m = det(M) Q, and steer the forces along the measured axis
  theta + epsilon, epsilon = arg(M e) - theta, with a force amplitude scaled by
  |M e|. The forcers scale the force's component along theta_f by 1 + gamma.
  The amplitude force then has a part across the pattern in phase with the
  velocity, of gain w_r = g |M e| (epsilon + (gamma/2) sin 2(theta_f - theta)),
  which turns the pattern at w_r / 2 (the rebalance force of rate mode), and
  its along part is scaled by 1 + gamma cos^2(theta - theta_f).

Both are PI loops: g = K_p e_E + I_E with e_E = (E_ref - E_m)/E_ref and
dI_E/dt = K_i e_E; u / w = -(K_p p + I_Q) with p = Q_m/E_m and dI_Q/dt = K_i p.
Linearised, each error obeys s^2 + K_p s + K_i = 0, so K_i = w_n^2 and
K_p = 2 zeta w_n for a loop of natural frequency w_n = 2 pi * bandwidth.
The amplitude integrator starts at its steady state 2/tau. ``ideal`` control
holds E (or Q = 0) exactly and applies no force, so the electronics' errors
do not reach the pattern through it.

A quadrature PI loop leaves a residual quadrature that follows the split's
drive through s / (s^2 + K_p s + K_i); while the pattern turns at -k Omega
the Q term of theta_dot then has the mean k Omega Delta w^2 / (2 K_i): a
scale-factor error -Delta w^2 / (2 K_i) of the indicated angle (-4.5 ppm for
the seed gyro at 10 Hz), which ideal control does not have (docs/fast_model.md).

Integration. The k*Omega term is integrated exactly: the solver carries
psi = theta + k alpha(t), with alpha(t) the exact table angle of the
profile, so rate steps cost no accuracy; RK4 handles the slow remainder.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np
from numba import njit

from cvgnav import validate
from cvgnav.errors import InputError
from cvgnav.params import GyroParameters
from cvgnav.readout import pickoff_matrix

IDEAL, LOOP, OFF = 0, 1, 2
_MODES = {"ideal": IDEAL, "loop": LOOP, "off": OFF}

MAX_LOOP_BANDWIDTH = 1e4
"""Largest accepted loop bandwidth, Hz (the fast model's digital loops need far less than f_r)."""
MAX_RK4_STEPS = 1e10
"""Largest number of RK4 substeps one averaged run may take (about ten minutes of one core)."""
HALF_GRID_ELEMENTS = 4_000_000
"""Largest half-substep grid held at once (32 MB), whatever the loop bandwidth."""


@dataclass(frozen=True)
class ControlLoops:
    """Amplitude and quadrature control of the averaged (and fast) model.

    Parameters
    ----------
    amplitude, quadrature : {"ideal", "loop", "off"}
        ``ideal`` holds E (or Q = 0) exactly, ``loop`` closes a PI loop of
        the given bandwidth, ``off`` leaves the resonator free.
    amplitude_bandwidth, quadrature_bandwidth : float
        Natural frequency of each PI loop, Hz, in (0, :data:`MAX_LOOP_BANDWIDTH`].
    damping_ratio : float
        Damping ratio zeta of both loops, in (0, 10].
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
        for name, high in (
            ("amplitude_bandwidth", MAX_LOOP_BANDWIDTH),
            ("quadrature_bandwidth", MAX_LOOP_BANDWIDTH),
            ("damping_ratio", 10.0),
        ):
            value = validate.finite(name, getattr(self, name), high=high)
            if not value > 0:
                raise InputError(f"{name} must be positive, got {value:g}")

    def gains(self) -> tuple[float, float, float, float]:
        """(K_p, K_i) of the amplitude loop, then of the quadrature loop.

        Returns
        -------
        (K_pa, K_ia, K_pq, K_iq) : tuple of float
            1/s and 1/s^2.
        """
        wa = 2 * math.pi * self.amplitude_bandwidth
        wq = 2 * math.pi * self.quadrature_bandwidth
        z = self.damping_ratio
        return 2 * z * wa, wa * wa, 2 * z * wq, wq * wq

    def fastest_rate(self) -> float:
        """Largest loop rate, rad/s, that the integration step must resolve.

        Returns
        -------
        float
        """
        rates = [0.0]
        if self.amplitude == "loop":
            rates.append(2 * math.pi * self.amplitude_bandwidth * (1 + 2 * self.damping_ratio))
        if self.quadrature == "loop":
            rates.append(2 * math.pi * self.quadrature_bandwidth * (1 + 2 * self.damping_ratio))
        return max(rates)


# Layout of the parameter vector of the compiled kernels (written once, here).
_P_LEN = 30
_P_STEP = 14


def pack_parameters(params: GyroParameters, controls: ControlLoops, energy_ref: float, step: float = 0.0) -> np.ndarray:
    """The parameter vector of the compiled kernels (order fixed by ``_rhs``).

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
    ndarray, shape (30,)
    """
    kpa, kia, kpq, kiq = controls.gains()
    m = pickoff_matrix(params.pickoff_gain_asymmetry, params.theta_pickoff, params.pickoff_misalignment)
    perfect_pickoff = params.pickoff_gain_asymmetry == 0.0 and params.pickoff_misalignment == 0.0
    p = np.zeros(_P_LEN)
    p[:_P_STEP] = [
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
    p[_P_STEP] = step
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
    return p


@njit(cache=True)
def _rhs(theta, E, Q, IE, IQ, temp, p, out):
    """Slow-state derivatives without the -k Omega term (see module notes).

    Writes (dpsi, dE, dQ, dIE, dIQ) into ``out``; ``temp`` is the temperature, degC.
    """
    dT = temp - p[25]
    inv_tau = p[0] + p[26] * dT
    dmis = p[1] + p[27] * dT
    th_tau = p[3] + p[28] * dT
    dw, th_om, k, drift, eref = p[2], p[4], p[5], p[6], p[7]
    kpa, kia, kpq, kiq = p[8], p[9], p[10], p[11]
    amode, qmode = int(p[12]), int(p[13])
    d4, th_tau4, dw4, th_om4 = p[15], p[16], p[17], p[18]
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
    # what the loops see through the pickoffs (module notes)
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
    if amode == 1:
        err = (eref - e_meas) / eref
        g = kpa * err + IE
        along = g * gain_e
        if gamma != 0.0:
            along *= 1.0 + gamma * math.cos(theta - th_f) ** 2
        dE += along * a2
        dQ += 0.5 * along * Q
        across = g * gain_e * (eps + 0.5 * gamma * math.sin(2.0 * (th_f - theta)))
        dpsi += 0.5 * across
        dIE = kia * err
    if qmode == 1:
        pq = q_meas / e_meas
        u_over_w = -(kpq * pq + IQ)
        uq = u_over_w * gain_e
        dE += 0.5 * uq * Q
        if gamma != 0.0:
            uq *= 1.0 + gamma * math.sin(theta - th_f) ** 2
        dQ += uq * a2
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
def integrate(
    alpha_half: np.ndarray,
    temp_half: np.ndarray,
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
    s = np.empty(5)
    s[0] = state0[0] + k * alpha_half[0]
    for m in range(1, 5):
        s[m] = state0[m]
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
            a0, am, a1 = alpha_half[j], alpha_half[j + 1], alpha_half[j + 2]
            t0, tm, t1 = temp_half[j], temp_half[j + 1], temp_half[j + 2]
            _rhs(s[0] - k * a0, s[1], s[2], s[3], s[4], t0, p, k1)
            for m in range(5):
                tmp[m] = s[m] + 0.5 * h * k1[m]
            _rhs(tmp[0] - k * am, tmp[1], tmp[2], tmp[3], tmp[4], tm, p, k2)
            for m in range(5):
                tmp[m] = s[m] + 0.5 * h * k2[m]
            _rhs(tmp[0] - k * am, tmp[1], tmp[2], tmp[3], tmp[4], tm, p, k3)
            for m in range(5):
                tmp[m] = s[m] + h * k3[m]
            _rhs(tmp[0] - k * a1, tmp[1], tmp[2], tmp[3], tmp[4], t1, p, k4)
            for m in range(5):
                s[m] += h / 6.0 * (k1[m] + 2.0 * k2[m] + 2.0 * k3[m] + k4[m])
            j += 2
        s[0] += arw_increments[i - 1]
        out[i, 0] = s[0] - k * alpha_half[j]
        for m in range(1, 5):
            out[i, m] = s[m]
    return out


def derivatives(
    theta: float,
    energy: float,
    quadrature: float,
    rate: float,
    params: GyroParameters,
    controls: ControlLoops | None = None,
    *,
    temperature_c: float | None = None,
) -> tuple[float, float, float]:
    """Averaged rates (dtheta/dt, dE/dt, dQ/dt) at one state, SI units.

    With ``controls`` None the resonator is free (no control forces); this
    is the form checked against the fast-variable model. With loops, the
    integrators are taken at the energy loop's steady state 2/tau and 0.

    Parameters
    ----------
    theta, energy, quadrature : float
        Pattern angle (rad), E and Q.
    rate : float
        Table rate Omega, rad/s.
    params : GyroParameters
        The gyro.
    controls : ControlLoops, optional
        Loops (default: none, the free resonator).
    temperature_c : float, optional
        Resonator temperature, degC (default the reference temperature).

    Returns
    -------
    (dtheta, dE, dQ) : tuple of float
    """
    controls = controls or ControlLoops(amplitude="off", quadrature="off")
    p = pack_parameters(params, controls, energy, 1.0)
    temp = params.reference_temperature if temperature_c is None else float(temperature_c)
    out = np.empty(5)
    _rhs(theta, energy, quadrature, 2 * params.mean_decay_rate, 0.0, temp, p, out)
    return out[0] - params.bryan_factor * rate, out[1], out[2]


def time_grid(duration: float, sample_rate: float, start: float = 0.0) -> np.ndarray:
    """Sample times start + i / f_s, i = 0 ... round(duration f_s), s.

    Built from the integer index, so no spacing error accumulates over a long
    run (24 h at 500 Hz is 43.2 M samples).

    Parameters
    ----------
    duration : float
        Length of the run, s (> 0).
    sample_rate : float
        f_s, Hz (> 0).
    start : float
        First sample time, s.

    Returns
    -------
    ndarray, shape (round(duration f_s) + 1,)
    """
    n = int(round(duration * sample_rate)) + 1
    t = np.arange(n, dtype=float)  # exact integers; divided in place (one array of memory)
    t /= sample_rate
    if start:
        t += start
    return t


def uniform_step(t: np.ndarray, *, chunk: int = 1 << 20) -> float:
    """The step of a uniform, increasing time grid, or InputError.

    Parameters
    ----------
    t : ndarray, shape (N,), N >= 2
        Sample times, s.
    chunk : int
        Samples checked at a time (bounds the temporary memory).

    Returns
    -------
    float
        dt = t[1] - t[0], s (within the tolerance of the mean step).

    Notes
    -----
    Every sample must lie within 1e-6 dt + 4 eps max|t| of t_0 + i dt: a
    millionth of a step (what the RK4 grid cares about) plus the rounding of
    the times themselves, which at 86 400 s is 2e-11 s, more than a spacing
    check with rtol 1e-9 of a 2 ms step allows.
    """
    t = np.asarray(t, dtype=float)
    if t.ndim != 1 or t.size < 2:
        raise InputError("need at least two sample times")
    dt = (t[-1] - t[0]) / (t.size - 1)
    if not (np.isfinite(dt) and dt > 0 and np.isfinite(t[0])):
        raise InputError("the averaged simulator needs finite, increasing sample times")
    tol = 1e-6 * dt + 4 * np.finfo(float).eps * max(abs(t[0]), abs(t[-1]))
    for i0 in range(0, t.size, chunk):
        i1 = min(i0 + chunk, t.size)
        deviation = np.abs(t[i0:i1] - (t[0] + np.arange(i0, i1) * dt))
        if not np.all(deviation <= tol):
            row = i0 + int(np.argmax(~(deviation <= tol)))
            raise InputError(
                f"the averaged simulator needs uniformly spaced, increasing sample times "
                f"(sample {row} at {t[row]!r} s is off the grid t0 + i * {dt:g} s)"
            )
    # the first step, as the RK4 grid has always used it (identical numbers on short runs)
    return float(t[1] - t[0])


def run(
    params: GyroParameters,
    alpha_of_t: Callable[[np.ndarray], np.ndarray],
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
    temperature_of_t: Callable[[np.ndarray], np.ndarray] | None = None,
) -> np.ndarray:
    """Integrate the averaged model on a uniform sample grid.

    Parameters
    ----------
    params : GyroParameters
        The gyro (truth).
    alpha_of_t : callable
        Exact table angle alpha(t), rad, vectorised (a profile's ``angle``).
    sample_times : ndarray, shape (N,)
        Uniformly spaced sample times, s (checked by :func:`uniform_step`).
    controls : ControlLoops
        Amplitude and quadrature control.
    theta0, energy0, quadrature0 : float
        Initial pattern angle (rad), energy and quadrature (normalised units).
    arw_increments : ndarray, shape (N-1,), optional
        Random-walk increments of the pattern angle, rad.
    substeps : int, optional
        RK4 substeps per sample; by default enough to resolve the loops.
    block_samples : int
        Samples integrated per compiled call at most (bounds the memory of the
        grid, together with :data:`HALF_GRID_ELEMENTS`).
    progress : bool
        Show a progress bar on runs longer than one block (on a terminal).
    temperature_of_t : callable, optional
        Resonator temperature (degC) at times t, vectorised; default the
        reference temperature throughout.

    Returns
    -------
    ndarray, shape (N, 5)
        (theta, E, Q, I_E, I_Q) at each sample.
    """
    t = np.asarray(sample_times, dtype=float)
    dt = uniform_step(t)
    energy0 = validate.finite("initial energy", energy0, low=1e-12, high=1e12)
    if not abs(validate.finite("initial quadrature", quadrature0)) < energy0:
        raise InputError(f"the initial quadrature |Q| must be below the energy E = {energy0:g}, got {quadrature0:g}")
    for name, value in (("substeps", substeps), ("block_samples", block_samples)):
        if value is not None and (isinstance(value, bool) or not isinstance(value, (int, np.integer)) or value < 1):
            raise InputError(f"{name} must be a positive integer, got {value!r}")
    if substeps is None:
        fastest = max(controls.fastest_rate(), abs(params.damping_mismatch), 2 * params.mean_decay_rate)
        substeps = max(1, int(math.ceil(fastest * dt / 0.25)))
    if substeps * (t.size - 1) > MAX_RK4_STEPS:
        raise InputError(
            f"the averaged model would need {substeps * (t.size - 1):.3g} RK4 steps (loop rate "
            f"{controls.fastest_rate():.3g} rad/s over {t[-1] - t[0]:g} s); lower the loop bandwidth or shorten the run"
        )
    h = dt / substeps
    if arw_increments is None:
        arw_increments = np.zeros(t.size - 1)
    arw_increments = np.asarray(arw_increments, dtype=float)
    p = pack_parameters(params, controls, energy0, h)
    temp0 = params.reference_temperature if temperature_of_t is None else float(temperature_of_t(t[:1])[0])
    state = np.array(
        [
            theta0,
            energy0,
            quadrature0 if controls.quadrature != "ideal" else 0.0,
            2 * float(params.temperature_terms(temp0)[0]),
            0.0,
        ]
    )
    out = np.empty((t.size, 5))
    out[0] = state
    # Blocks bound the memory of the half-step grid and drive the progress bar; the state
    # (theta and the loop integrators) carries over exactly from block to block.
    block = max(1, min(int(block_samples), HALF_GRID_ELEMENTS // (2 * substeps)))
    bar = None
    if progress and t.size > block:
        from tqdm import tqdm

        bar = tqdm(total=t.size - 1, unit="sample", unit_scale=True, desc="averaged model", leave=False, disable=None)
    for i0 in range(0, t.size - 1, block):
        i1 = min(i0 + block, t.size - 1)
        half_grid = t[i0] + 0.5 * h * np.arange((i1 - i0) * substeps * 2 + 1)
        alpha_half = np.asarray(alpha_of_t(half_grid), dtype=float)
        if temperature_of_t is None:
            temp_half = np.full(half_grid.shape, params.reference_temperature)
        else:
            temp_half = np.asarray(temperature_of_t(half_grid), dtype=float)
        chunk = integrate(alpha_half, temp_half, int(substeps), state, p, params.bryan_factor, arw_increments[i0:i1])
        out[i0 + 1 : i1 + 1] = chunk[1:]
        state = chunk[-1].copy()
        if bar is not None:
            bar.update(i1 - i0)
    if bar is not None:
        bar.close()
    return out
