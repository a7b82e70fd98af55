"""Fast-variable model: the two-dimensional pendulum at the carrier, with its electronics.

The resonator (DESIGN 2.2, thesis eqs. 2.11 and 3.6), mass normalised,

.. math::

    \\ddot x - 2k\\Omega\\dot y - \\epsilon k\\dot\\Omega y + d_{xx}\\dot x + d_{xy}\\dot y
        + (k_{xx} - k'\\Omega^2) x + k_{xy} y = f_x \\\\
    \\ddot y + 2k\\Omega\\dot x + \\epsilon k\\dot\\Omega x + d_{xy}\\dot x + d_{yy}\\dot y
        + k_{xy} x + (k_{yy} - k'\\Omega^2) y = f_y

with d and k of DESIGN 2.2, the angular-acceleration term switched by
epsilon (``angular_acceleration``) and the centripetal term by k'
(``centripetal_factor``; both off by default, as in the thesis).

Electronics, closed in fast variables as a digital controller clocked at
the carrier (one update per reference period T = N h):

* the readout demodulates x and y against the PLL reference and integrates
  over one period (``cvgnav.readout``), giving C_x, S_x, C_y, S_y and from
  them E, Q, theta and the phase error delta;
* the phase-locked loop is a numerically controlled oscillator whose
  frequency is w_0 + K_p delta + integral(K_i delta);
* the amplitude loop applies a force g (v . e) e along the pattern axis e,
  in phase with the velocity along it (negative damping of gain g, 1/s),
  g = K_p e_E + integral(K_i e_E), e_E = (E_ref - E)/E_ref;
* the quadrature loop applies a force u (x . e) n across the pattern, in
  phase with the displacement along it, u / w = -(K_p Q/E + integral(K_i Q/E));
* in rate (force-rebalance) mode a force w_r (v . e) n across the pattern,
  in phase with the velocity, holds the pattern at theta_ref:
  w_r = -2 (K_p (theta - theta_ref) + integral(K_i (theta - theta_ref))).
  Its averaged effect is dtheta/dt = w_r / 2 (the Coriolis force is the same
  force with w_r = -2 k Omega), so the rate reading is w_r / (2k).

The velocity and displacement along e are synthesised from the demodulated
components, (x . e) = C_e cos phi_r + S_e sin phi_r, as the electronics do,
so the forces stay right when the PLL has a phase error. These are the
forces whose averaged effect ``cvgnav.averaged`` assumes; the tests hold the
two models to each other.

Integration: exact discretisation
---------------------------------
Between control updates the resonator is linear with constant coefficients
(Omega is held at its exact mean over each period, computed from the
profile's exact angle), and the DAC holds each force sample for one step h,
so the step map is exact:

.. math::

    z_{n+1} = \\Phi z_n + \\Gamma f_n, \\quad \\Phi = e^{A h},
    \\quad \\Gamma = \\int_0^h e^{A s}\\,ds\\,B

computed by a Taylor series (|A h| ~ 2 pi / N, 16 terms: error below 1e-16)
whenever Omega changes. There is no truncation error to trade against step
size, unlike RK4, whose numerical damping at 64 steps per cycle would alone
be of the order of the damping mismatch being studied; and a step costs
about 40 floating-point operations, so a compiled loop runs tens of millions
of steps per second. The force samples are taken at mid-step and divided by
sinc(w h / 2), which removes the DAC's half-step delay and gain loss at the
carrier.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import pandas as pd
from numba import njit

from cvgnav.averaged import ControlLoops
from cvgnav.errors import InputError
from cvgnav.params import GyroParameters
from cvgnav.profiles import Profile
from cvgnav.readout import pendulum_variables, unwrap_pattern_angle

WHOLE_ANGLE, RATE_CLOSED, RATE_OPEN = 0, 1, 2
_MODES = {"whole_angle": WHOLE_ANGLE, "rate": RATE_CLOSED, "rate_open_loop": RATE_OPEN}

#: Columns of the per-sample and per-cycle outputs of the compiled loop.
OUTPUT_COLUMNS = (
    "theta",  # pattern angle, rad (unwrapped)
    "energy",  # E
    "quadrature",  # Q
    "phase_error",  # PLL phase error delta, rad
    "pll_frequency",  # reference angular frequency, rad/s
    "amplitude_gain",  # g, 1/s
    "quadrature_gain",  # u / w, 1/s
    "rebalance_gain",  # w_r, 1/s (rate mode)
)
N_OUT = len(OUTPUT_COLUMNS)


@dataclass(frozen=True)
class FastOptions:
    """Settings of the fast-variable model that the averaged model does not have.

    Parameters
    ----------
    steps_per_cycle : int
        Integration steps (and readout samples) per carrier period, N.
    pll_bandwidth : float
        Natural frequency of the phase-locked loop, Hz.
    pll_damping : float
        Damping ratio of the PLL.
    angular_acceleration : bool
        Keep the k dOmega/dt terms of thesis eq. 2.11.
    centripetal_factor : float
        k' of the centripetal term k' Omega^2 of thesis eq. 2.11 (0: dropped).
    mode : {"whole_angle", "rate", "rate_open_loop"}
        Whole-angle (rate-integrating) operation, force rebalance, or the
        open-loop rate mode (drive along the fixed axis theta_ref, node free).
    rate_bandwidth : float
        Natural frequency of the force-rebalance loop, Hz.
    reference_angle : float
        theta_ref: the pattern angle held in rate mode, rad.
    energy : float
        E_ref = a^2 the amplitude loop holds (and the initial energy).
    amplitude_force : {"pattern", "isotropic"}
        Amplitude force g (v . e) e along the pattern (what ``cvgnav.averaged``
        assumes), or g v, a negative damping of both axes, which sustains
        the energy without damping the quadrature-to-energy ratio.
    """

    steps_per_cycle: int = 64
    pll_bandwidth: float = 50.0
    pll_damping: float = 0.7
    angular_acceleration: bool = False
    centripetal_factor: float = 0.0
    mode: str = "whole_angle"
    rate_bandwidth: float = 20.0
    reference_angle: float = 0.0
    energy: float = 1.0
    amplitude_force: str = "pattern"

    def __post_init__(self):
        if self.amplitude_force not in ("pattern", "isotropic"):
            raise InputError(f"amplitude_force must be 'pattern' or 'isotropic', got {self.amplitude_force!r}")
        if int(self.steps_per_cycle) != self.steps_per_cycle or self.steps_per_cycle < 8:
            raise InputError(f"steps_per_cycle must be an integer >= 8, got {self.steps_per_cycle}")
        if self.mode not in _MODES:
            raise InputError(f"mode must be one of {sorted(_MODES)}, got {self.mode!r}")
        for name in ("pll_bandwidth", "pll_damping", "rate_bandwidth", "energy"):
            if not getattr(self, name) > 0:
                raise InputError(f"{name} must be positive, got {getattr(self, name)}")


@dataclass(frozen=True, eq=False)
class FastResult:
    """Output of :func:`run`: readout at the sample times, optional diagnostics.

    Attributes
    ----------
    time : ndarray, shape (M,)
        Sample times, s.
    samples : ndarray, shape (M, 8)
        Readout at the sample times, columns :data:`OUTPUT_COLUMNS`.
    cycle_time : ndarray, shape (C,)
        Centre time of each readout period, s (empty unless recorded).
    cycles : ndarray, shape (C, 8)
        Readout of each period (empty unless recorded).
    trajectory : ndarray, shape (S, 5)
        (t, x, y, vx, vy) of the first S steps (empty unless recorded).
    steps : int
        Integration steps taken.
    """

    time: np.ndarray
    samples: np.ndarray
    cycle_time: np.ndarray
    cycles: np.ndarray
    trajectory: np.ndarray
    steps: int

    def column(self, name: str) -> np.ndarray:
        """One readout column at the sample times."""
        return self.samples[:, OUTPUT_COLUMNS.index(name)]

    def to_frame(self) -> pd.DataFrame:
        """Readout at the sample times as a frame (SI units)."""
        frame = pd.DataFrame(self.samples, columns=list(OUTPUT_COLUMNS))
        frame.insert(0, "time_s", self.time)
        return frame


# --- compiled core ---------------------------------------------------------------


@njit(cache=True)
def _matmul4(a, b, out):
    for i in range(4):
        for j in range(4):
            acc = 0.0
            for m in range(4):
                acc += a[i, m] * b[m, j]
            out[i, j] = acc


@njit(cache=True)
def step_matrices(p, rate, accel, h, phi, gam):
    """Exact step map of the free resonator over h at a constant rate.

    Parameters
    ----------
    p : ndarray
        (w, 1/tau, Delta(1/tau), Delta w, theta_tau, theta_w, k, k', use_accel).
    rate, accel : float
        Omega (rad/s) and dOmega/dt (rad/s^2), constant over the step.
    h : float
        Step, s.
    phi : ndarray, shape (4, 4)
        Out: e^{A h} on the scaled state (x, y, vx / w, vy / w).
    gam : ndarray, shape (4, 2)
        Out: integral of e^{A s} B over [0, h], force (f_x, f_y) per unit mass in.

    Notes
    -----
    Taylor series of the matrix exponential to 16 terms; |A h| is about
    2 pi / N, so the truncation is far below round-off for N >= 16.
    """
    w, inv_tau, dmis, dw, th_tau, th_om, k, kc, use_acc = p[0], p[1], p[2], p[3], p[4], p[5], p[6], p[7], p[8]
    dxx = 2.0 * inv_tau + dmis * math.cos(2.0 * th_tau)
    dyy = 2.0 * inv_tau - dmis * math.cos(2.0 * th_tau)
    dxy = dmis * math.sin(2.0 * th_tau)
    kxx = w * w - w * dw * math.cos(2.0 * th_om) - kc * rate * rate
    kyy = w * w + w * dw * math.cos(2.0 * th_om) - kc * rate * rate
    kxy = -w * dw * math.sin(2.0 * th_om)
    ka = k * accel * use_acc
    a = np.zeros((4, 4))
    a[0, 2] = w
    a[1, 3] = w
    a[2, 0] = -kxx / w
    a[2, 1] = -(kxy - ka) / w
    a[2, 2] = -dxx
    a[2, 3] = -(dxy - 2.0 * k * rate)
    a[3, 0] = -(kxy + ka) / w
    a[3, 1] = -kyy / w
    a[3, 2] = -(dxy + 2.0 * k * rate)
    a[3, 3] = -dyy
    m = a * h
    term = np.eye(4)
    tmp = np.empty((4, 4))
    psi = np.eye(4)
    for i in range(4):
        for j in range(4):
            phi[i, j] = term[i, j]
    for n in range(1, 17):
        _matmul4(term, m, tmp)
        for i in range(4):
            for j in range(4):
                term[i, j] = tmp[i, j] / n
                phi[i, j] += term[i, j]
                psi[i, j] += term[i, j] / (n + 1)
    for i in range(4):
        gam[i, 0] = h * psi[i, 2] / w
        gam[i, 1] = h * psi[i, 3] / w


@njit(cache=True)
def _forces(cx, sx, cy, sy, axis, g, u, wr, wref, isotropic):
    """Cos and sin coefficients of (f_x, f_y) for the next period.

    Amplitude force g (v.e) e, quadrature force u (x.e) n, rebalance force
    wr (v.e) n, with (x.e) = C_e cos + S_e sin and (v.e) = wref (S_e cos - C_e sin).
    """
    ce_ = math.cos(axis)
    se_ = math.sin(axis)
    c_e = cx * ce_ + cy * se_
    s_e = sx * ce_ + sy * se_
    along_c = g * wref * s_e
    along_s = -g * wref * c_e
    across_c = wr * wref * s_e + u * c_e
    across_s = -wr * wref * c_e + u * s_e
    fcx = along_c * ce_ - across_c * se_
    fsx = along_s * ce_ - across_s * se_
    fcy = along_c * se_ + across_c * ce_
    fsy = along_s * se_ + across_s * ce_
    if isotropic:
        # g v instead of g (v.e) e: remove the along-pattern part, add g v.
        fcx += g * wref * (sx - s_e * ce_)
        fsx += -g * wref * (cx - c_e * ce_)
        fcy += g * wref * (sy - s_e * se_)
        fsy += -g * wref * (cy - c_e * se_)
    return fcx, fsx, fcy, fsy


@njit(cache=True)
def integrate(
    p,
    ctrl,
    n_steps_per_cycle,
    h,
    cycle_rate,
    cycle_accel,
    state0,
    slow0,
    arw,
    sample_times,
    record_cycles,
    record_steps,
):
    """Run the pendulum and its electronics; the compiled loop.

    Parameters
    ----------
    p : ndarray, shape (9,)
        Resonator parameters, see :func:`step_matrices`.
    ctrl : ndarray, shape (17,)
        (E_ref, K_pa, K_ia, K_pq, K_iq, K_pp, K_ip, K_pr, K_ir, amplitude on,
        quadrature on, mode, theta_ref, I_E0, I_Q0, theta0, isotropic amplitude force).
    n_steps_per_cycle : int
        N.
    h : float
        Step, s (the period is T = N h).
    cycle_rate, cycle_accel : ndarray, shape (C,)
        Mean table rate over each period (rad/s) and acceleration (rad/s^2).
    state0 : ndarray, shape (4,)
        (x, y, vx, vy) at t = 0.
    slow0 : ndarray, shape (4,)
        (C_x, S_x, C_y, S_y) of the initial orbit, for the first period's forces.
    arw : ndarray, shape (C,)
        Pattern-angle random-walk increment applied after each period, rad.
    sample_times : ndarray, shape (M,)
        Increasing times (s) at which the readout is reported.
    record_cycles : bool
        Also return the readout of every period.
    record_steps : int
        Number of initial steps whose state is returned.

    Returns
    -------
    samples : ndarray, shape (M, 8)
    cycle_time : ndarray, shape (C or 0,)
    cycles : ndarray, shape (C or 0, 8)
    trajectory : ndarray, shape (record_steps, 5)
    """
    N = n_steps_per_cycle
    n_cycles = cycle_rate.shape[0]
    T = N * h
    w0 = p[0]
    eref, kpa, kia, kpq, kiq, kpp, kip, kpr, kir = (
        ctrl[0],
        ctrl[1],
        ctrl[2],
        ctrl[3],
        ctrl[4],
        ctrl[5],
        ctrl[6],
        ctrl[7],
        ctrl[8],
    )
    amp_on = ctrl[9] > 0.5
    quad_on = ctrl[10] > 0.5
    mode = int(ctrl[11])
    theta_ref = ctrl[12]
    isotropic = ctrl[16] > 0.5
    ie = ctrl[13]
    iq = ctrl[14]
    ip = 0.0
    ir = 0.0
    g = ie if amp_on else 0.0
    uw = -iq if quad_on else 0.0
    wr = 0.0
    wref = w0
    phase = 0.0

    n_out = N_OUT
    m_samples = sample_times.shape[0]
    samples = np.empty((m_samples, n_out))
    n_rec = n_cycles if record_cycles else 0
    cycle_time = np.empty(n_rec)
    cycles = np.empty((n_rec, n_out))
    traj = np.empty((record_steps, 5))

    prev = np.empty(n_out)
    cur = np.empty(n_out)
    e0, q0, _, _, th_init, _ = pendulum_variables(slow0[0], slow0[1], slow0[2], slow0[3])
    theta_prev = ctrl[15]
    theta_last_meas = theta_prev
    prev[0] = theta_prev
    prev[1] = e0
    prev[2] = q0
    prev[3] = 0.0
    prev[4] = w0
    prev[5] = g
    prev[6] = uw
    prev[7] = wr
    t_prev = 0.0
    k_out = 0
    while k_out < m_samples and sample_times[k_out] <= 0.0:
        for c in range(n_out):
            samples[k_out, c] = prev[c]
        k_out += 1

    axis = theta_ref if mode == RATE_OPEN else theta_prev
    fcx, fsx, fcy, fsy = _forces(slow0[0], slow0[1], slow0[2], slow0[3], axis, g, uw * w0, wr, wref, isotropic)

    phi = np.empty((4, 4))
    gam = np.empty((4, 2))
    last_rate = np.nan
    last_acc = np.nan
    x = state0[0]
    y = state0[1]
    ux = state0[2] / w0
    uy = state0[3] / w0
    step = 0
    for j in range(n_cycles):
        rate = cycle_rate[j]
        acc = cycle_accel[j]
        if rate != last_rate or acc != last_acc:
            step_matrices(p, rate, acc, h, phi, gam)
            last_rate = rate
            last_acc = acc
        p00, p01, p02, p03 = phi[0, 0], phi[0, 1], phi[0, 2], phi[0, 3]
        p10, p11, p12, p13 = phi[1, 0], phi[1, 1], phi[1, 2], phi[1, 3]
        p20, p21, p22, p23 = phi[2, 0], phi[2, 1], phi[2, 2], phi[2, 3]
        p30, p31, p32, p33 = phi[3, 0], phi[3, 1], phi[3, 2], phi[3, 3]
        g00, g01, g10, g11 = gam[0, 0], gam[0, 1], gam[1, 0], gam[1, 1]
        g20, g21, g30, g31 = gam[2, 0], gam[2, 1], gam[3, 0], gam[3, 1]
        # Force samples at mid-step, divided by the DAC's sinc: rotate the
        # coefficients by w h / 2 once per period instead of every step.
        half = 0.5 * wref * h
        comp = half / math.sin(half)
        ch = math.cos(half) * comp
        sh = math.sin(half) * comp
        fcx_m, fsx_m = fcx * ch + fsx * sh, fsx * ch - fcx * sh
        fcy_m, fsy_m = fcy * ch + fsy * sh, fsy * ch - fcy * sh
        c = math.cos(phase)
        s = math.sin(phase)
        cd = math.cos(wref * h)
        sd = math.sin(wref * h)
        acx = 0.0
        asx = 0.0
        acy = 0.0
        asy = 0.0
        for _ in range(N):
            fx = fcx_m * c + fsx_m * s
            fy = fcy_m * c + fsy_m * s
            xn = p00 * x + p01 * y + p02 * ux + p03 * uy + g00 * fx + g01 * fy
            yn = p10 * x + p11 * y + p12 * ux + p13 * uy + g10 * fx + g11 * fy
            uxn = p20 * x + p21 * y + p22 * ux + p23 * uy + g20 * fx + g21 * fy
            uyn = p30 * x + p31 * y + p32 * ux + p33 * uy + g30 * fx + g31 * fy
            x = xn
            y = yn
            ux = uxn
            uy = uyn
            cn = c * cd - s * sd
            s = s * cd + c * sd
            c = cn
            acx += x * c
            asx += x * s
            acy += y * c
            asy += y * s
            if step < record_steps:
                traj[step, 0] = (step + 1) * h
                traj[step, 1] = x
                traj[step, 2] = y
                traj[step, 3] = ux * w0
                traj[step, 4] = uy * w0
            step += 1
        phase += wref * T
        phase -= 2.0 * math.pi * math.floor(phase / (2.0 * math.pi))
        scale = 2.0 / N
        cx = acx * scale
        sx = asx * scale
        cy = acy * scale
        sy = asy * scale
        energy, quad, _, _, th, delta = pendulum_variables(cx, sx, cy, sy)
        theta = unwrap_pattern_angle(th, theta_prev)
        theta_prev = theta
        # --- controllers (one update per period) ---
        ip += kip * delta * T
        wref = w0 + kpp * delta + ip
        if amp_on:
            err = (eref - energy) / eref
            ie += kia * err * T
            g = kpa * err + ie
        if quad_on:
            pq = quad / energy
            iq += kiq * pq * T
            uw = -(kpq * pq + iq)
        if mode == RATE_CLOSED:
            eth = theta - theta_ref
            eth -= math.pi * math.floor(eth / math.pi + 0.5)
            ir += kir * eth * T
            wr = -2.0 * (kpr * eth + ir)
        # The forces act over the next period, centred T - h/2 after the
        # centre of this measurement: steer them to where the pattern will
        # be, or the lagging amplitude force drags the pattern (a scale-factor
        # error of g/2 times the delay, 1e-4 for the seed gyro).
        rate_est = (theta - theta_last_meas) / T
        theta_last_meas = theta
        axis = theta_ref if mode == RATE_OPEN else theta + rate_est * (T - 0.5 * h)
        fcx, fsx, fcy, fsy = _forces(cx, sx, cy, sy, axis, g, uw * w0, wr, wref, isotropic)
        # Angle random walk: turn the whole orbit (pattern) by the increment.
        da = arw[j]
        if da != 0.0:
            cr = math.cos(da)
            sr = math.sin(da)
            x, y = cr * x - sr * y, sr * x + cr * y
            ux, uy = cr * ux - sr * uy, sr * ux + cr * uy
            theta_prev += da
            theta_last_meas += da
        # --- outputs ---
        # The boxcar over samples h, ..., N h is centred at (N + 1) h / 2; for
        # a turning pattern the 2w products of the ramp leak into C and S as a
        # further h / 2 (checked to 1e-9 rad on an ideal resonator, test_fast).
        t_mid = j * T + 0.5 * (N + 2) * h
        cur[0] = theta
        cur[1] = energy
        cur[2] = quad
        cur[3] = delta
        cur[4] = wref
        cur[5] = g
        cur[6] = uw
        cur[7] = wr
        if record_cycles:
            cycle_time[j] = t_mid
            for col in range(n_out):
                cycles[j, col] = cur[col]
        while k_out < m_samples and sample_times[k_out] <= t_mid:
            frac = (sample_times[k_out] - t_prev) / (t_mid - t_prev)
            for col in range(n_out):
                samples[k_out, col] = prev[col] + frac * (cur[col] - prev[col])
            k_out += 1
        for col in range(n_out):
            prev[col] = cur[col]
        t_prev = t_mid
    while k_out < m_samples:
        for col in range(n_out):
            samples[k_out, col] = prev[col]
        k_out += 1
    return samples, cycle_time, cycles, traj


# --- drivers ---------------------------------------------------------------------


def resonator_vector(params: GyroParameters, options: FastOptions) -> np.ndarray:
    """Parameter vector of :func:`step_matrices` (order fixed there)."""
    return np.array(
        [
            params.omega,
            params.mean_decay_rate,
            params.damping_mismatch,
            params.frequency_mismatch_rad,
            params.theta_tau,
            params.theta_omega,
            params.bryan_factor,
            float(options.centripetal_factor),
            1.0 if options.angular_acceleration else 0.0,
        ]
    )


def initial_orbit(theta0: float, energy: float, quadrature_ratio: float, omega: float):
    """State and slow variables of the orbit a cos(wt) e + q sin(wt) n at t = 0.

    Parameters
    ----------
    theta0 : float
        Pattern angle, rad.
    energy : float
        E = a^2 + q^2.
    quadrature_ratio : float
        q / a.
    omega : float
        Carrier angular frequency, rad/s.

    Returns
    -------
    state : ndarray, shape (4,)
        (x, y, vx, vy).
    slow : ndarray, shape (4,)
        (C_x, S_x, C_y, S_y).
    """
    a = math.sqrt(energy / (1.0 + quadrature_ratio**2))
    q = quadrature_ratio * a
    ce, se = math.cos(theta0), math.sin(theta0)
    state = np.array([a * ce, a * se, -q * omega * se, q * omega * ce])
    slow = np.array([a * ce, -q * se, a * se, q * ce])
    return state, slow


def run(
    params: GyroParameters,
    profile: Profile,
    sample_times: np.ndarray,
    *,
    controls: ControlLoops | None = None,
    options: FastOptions | None = None,
    theta0: float = 0.0,
    quadrature_ratio: float = 0.0,
    rng: np.random.Generator | None = None,
    record_cycles: bool = False,
    record_steps: int = 0,
) -> FastResult:
    """Simulate the pendulum with its control loops and readout.

    Parameters
    ----------
    params : GyroParameters
        The gyro (truth). Its ``angle_random_walk`` turns the pattern by a
        random increment after each period (needs ``rng``).
    profile : Profile
        Table rate profile.
    sample_times : ndarray, shape (M,)
        Increasing times >= 0 (s) at which the readout is reported; the
        per-period readout is linearly interpolated to them (decimation).
    controls : ControlLoops, optional
        Amplitude and quadrature loops. ``ideal`` means a loop of the given
        bandwidth here: the fast model has no way of holding E or Q exactly.
        Default: both loops closed at the default bandwidths.
    options : FastOptions, optional
        Steps per cycle, PLL, optional terms, operating mode.
    theta0 : float
        Initial pattern angle, rad.
    quadrature_ratio : float
        Initial q / a.
    rng : numpy.random.Generator, optional
        Needed only when the gyro has an angle random walk.
    record_cycles : bool
        Keep the readout of every period (memory: 8 doubles per period).
    record_steps : int
        Keep the state of the first ``record_steps`` integration steps.

    Returns
    -------
    FastResult
    """
    controls = controls or ControlLoops()
    options = options or FastOptions()
    t = np.asarray(sample_times, dtype=float)
    if t.ndim != 1 or t.size < 1 or t[0] < 0 or np.any(np.diff(t) <= 0):
        raise InputError("sample times must be a non-empty, strictly increasing array of times >= 0")
    n = int(options.steps_per_cycle)
    period = 1.0 / params.resonant_frequency
    h = period / n
    n_cycles = max(1, int(math.ceil((t[-1] - 0.5 * (n + 2) * h) / period)) + 1)
    if n_cycles * n > 2**62:
        raise InputError("run too long for the fast model")
    edges = np.arange(n_cycles + 1) * period
    alpha = np.asarray(profile.angle(edges), dtype=float)
    cycle_rate = np.diff(alpha) / period
    if options.angular_acceleration:
        cycle_accel = np.asarray(profile.acceleration(edges[:-1] + 0.5 * period), dtype=float)
    else:
        cycle_accel = np.zeros(n_cycles)
    if params.angle_random_walk > 0:
        if rng is None:
            raise InputError("a gyro with angle random walk needs an explicit rng")
        arw = -params.bryan_factor * params.angle_random_walk * math.sqrt(period) * rng.standard_normal(n_cycles)
    else:
        arw = np.zeros(n_cycles)
    kpa, kia, kpq, kiq = controls.gains()
    wp = 2 * math.pi * options.pll_bandwidth
    wr = 2 * math.pi * options.rate_bandwidth
    z = 0.7 if options.pll_damping is None else options.pll_damping
    amp_on = controls.amplitude != "off"
    quad_on = controls.quadrature != "off"
    mode = _MODES[options.mode]
    e_ref = float(options.energy)
    state0, slow0 = initial_orbit(theta0, e_ref, quadrature_ratio, params.omega)
    ctrl = np.array(
        [
            e_ref,
            kpa,
            kia,
            kpq,
            kiq,
            2 * z * wp,
            wp * wp,
            2 * controls.damping_ratio * wr,
            wr * wr,
            1.0 if amp_on else 0.0,
            1.0 if quad_on else 0.0,
            float(mode),
            float(options.reference_angle),
            2 * params.mean_decay_rate if amp_on else 0.0,
            0.0,
            float(theta0),
            1.0 if options.amplitude_force == "isotropic" else 0.0,
        ]
    )
    samples, cycle_time, cycles, traj = integrate(
        resonator_vector(params, options),
        ctrl,
        n,
        h,
        cycle_rate,
        cycle_accel,
        state0,
        slow0,
        arw,
        t,
        bool(record_cycles),
        int(record_steps),
    )
    return FastResult(
        time=t, samples=samples, cycle_time=cycle_time, cycles=cycles, trajectory=traj, steps=n_cycles * n
    )


def simulate_slow_states(
    params: GyroParameters,
    profile: Profile,
    time: np.ndarray,
    *,
    controls: ControlLoops | None = None,
    theta0: float = 0.0,
    quadrature_ratio: float = 0.0,
    rng: np.random.Generator | None = None,
    options: FastOptions | None = None,
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Pattern angle, energy and quadrature read out at the sample times.

    The hook of :func:`cvgnav.simulate.simulate` with ``model="fast"``; see
    :func:`run` for the parameters.

    Returns
    -------
    theta, energy, quadrature : ndarray, shape (M,)
        Measured pattern angle (rad, continuous), E and Q.
    """
    result = run(
        params,
        profile,
        time,
        controls=controls,
        options=options,
        theta0=theta0,
        quadrature_ratio=quadrature_ratio,
        rng=rng,
    )
    return result.column("theta"), result.column("energy"), result.column("quadrature")
