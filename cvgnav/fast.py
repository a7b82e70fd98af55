r"""Fast-variable model: the two-dimensional pendulum at the carrier, with its electronics.

The resonator (DESIGN 2.2, thesis eqs. 2.11 and 3.6), mass normalised,

.. math::

    \ddot x - 2k\Omega\dot y - \epsilon k\dot\Omega y + d_{xx}\dot x + d_{xy}\dot y
        + (k_{xx} - k'\Omega^2) x + k_{xy} y = f_x \\
    \ddot y + 2k\Omega\dot x + \epsilon k\dot\Omega x + d_{xy}\dot x + d_{yy}\dot y
        + k_{xy} x + (k_{yy} - k'\Omega^2) y = f_y

with d and k of DESIGN 2.2 (``GyroParameters.pendulum_coefficients``: the
4-theta harmonics enter the anisotropy phasors at the true pattern angle,
and a temperature profile moves 1/tau, Delta(1/tau) and theta_tau), the
angular-acceleration term switched by epsilon (``angular_acceleration``) and
the centripetal term by k' (``centripetal_factor``; both off by default).

Electronics, closed in fast variables as a digital controller clocked at
the carrier (one update per reference period T = N h):

* the pickoffs read M (x, y) (``cvgnav.readout.pickoff_matrix``); the readout
  demodulates them against the PLL reference and integrates over one period,
  giving C_x, S_x, C_y, S_y and from them E, Q, theta and the phase error
  delta (the true orbit is demodulated too, for the truth columns);
* the phase-locked loop is a numerically controlled oscillator whose
  frequency is w_0 + K_p delta + integral(K_i delta);
* the amplitude loop applies a force g (v . e) e along the measured pattern
  axis e, in phase with the velocity along it (negative damping of gain g),
  g = K_p e_E + integral(K_i e_E), e_E = (E_ref - E)/E_ref;
* the quadrature loop applies a force u (x . e) n across the pattern, in
  phase with the displacement along it, u / w = -(K_p Q/E + integral(K_i Q/E));
* in rate (force-rebalance) mode a force w_r (v . e) n across the pattern,
  in phase with the velocity, holds the pattern at theta_ref:
  w_r = -2 (K_p (theta - theta_ref) + integral(K_i (theta - theta_ref))).
  Its averaged effect is dtheta/dt = w_r / 2 (the Coriolis force is the same
  force with w_r = -2 k Omega), so the rate reading is w_r / (2k);
* the forcers apply (I + gamma a a^T) f, a = (cos theta_f, sin theta_f).

The velocity and displacement along e are synthesised from the measured
demodulated components, (x . e) = C_e cos phi_r + S_e sin phi_r, as the
electronics do. These are the forces whose averaged effect ``cvgnav.averaged``
assumes; the tests hold the two models to each other.

Ideal control (``"ideal"``) is exact and applies no force: after each period
the orbit is scaled so that the next period's demodulated energy is E_ref
(the per-period decay ratio is extrapolated from the last two periods, so
E is held to about 1e-12), and a quadrature component is added so that the
next period's demodulated Q is 0. The reported efforts are the rates they
cancel (DESIGN 5.1): -ln(E ratio)/T = 2/tau + Delta(1/tau) cos 2(theta - theta_tau)
and the quadrature kick per period over T. In open-loop rate mode the
amplitude must act along the drive axis, so ``ideal`` is the PI loop there.

Integration: exact discretisation
---------------------------------
Between control updates the resonator is linear with constant coefficients
(Omega is held at its exact mean over each period, computed from the
profile's exact angle), and the DAC holds each force sample for one step h,
so the step map is exact:

.. math::

    z_{n+1} = \Phi z_n + \Gamma f_n, \quad \Phi = e^{A h},
    \quad \Gamma = \int_0^h e^{A s}\,ds\,B

computed by a Taylor series (|A h| ~ 2 pi / N, 16 terms: error below 1e-16)
whenever Omega (or a temperature- or pattern-dependent coefficient) changes.
A step costs about 40 floating-point operations. The force samples are taken
at mid-step and divided by sinc(w h / 2), which removes the DAC's half-step
delay and gain loss at the carrier. The run is processed in blocks of
cycles with the whole state carried over, so memory is bounded by the log,
not by the number of cycles.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np
import pandas as pd
from numba import njit

from cvgnav import validate
from cvgnav.averaged import ControlLoops
from cvgnav.errors import InputError
from cvgnav.params import GyroParameters
from cvgnav.profiles import Profile
from cvgnav.readout import pendulum_variables, pickoff_matrix, unwrap_pattern_angle

WHOLE_ANGLE, RATE_CLOSED, RATE_OPEN = 0, 1, 2
_MODES = {"whole_angle": WHOLE_ANGLE, "rate": RATE_CLOSED, "rate_open_loop": RATE_OPEN}

#: Columns of the per-sample and per-cycle outputs of the compiled loop.
OUTPUT_COLUMNS = (
    "theta",  # measured pattern angle, rad (unwrapped): what the electronics read
    "energy",  # measured E
    "quadrature",  # measured Q
    "phase_error",  # PLL phase error delta, rad
    "pll_frequency",  # reference angular frequency, rad/s
    "amplitude_gain",  # g, 1/s (ideal: the decay rate cancelled)
    "quadrature_gain",  # u / w, 1/s (ideal: the quadrature rate cancelled)
    "rebalance_gain",  # w_r, 1/s (rate mode)
    "true_theta",  # pattern angle of the physical orbit, rad (unwrapped)
    "true_energy",  # E of the physical orbit
    "true_quadrature",  # Q of the physical orbit
)
N_OUT = len(OUTPUT_COLUMNS)
_N_CARRY = 36 + N_OUT


@dataclass(frozen=True)
class FastOptions:
    """Settings of the fast-variable model that the averaged model does not have.

    Parameters
    ----------
    steps_per_cycle : int
        Integration steps (and readout samples) per carrier period, N (8 to 4096).
    pll_bandwidth : float
        Natural frequency of the phase-locked loop, Hz.
    pll_damping : float
        Damping ratio of the PLL, in (0, 10].
    angular_acceleration : bool
        Keep the k dOmega/dt terms of thesis eq. 2.11.
    centripetal_factor : float
        k' of the centripetal term k' Omega^2 of thesis eq. 2.11 (0: dropped), |k'| <= 10.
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
    block_cycles : int
        Carrier periods integrated per compiled call (bounds the memory).

    Notes
    -----
    Every loop is updated once per carrier period, so its bandwidth must be
    small against f_r: :func:`run` refuses a loop whose rate 2 pi B (1 + 2 zeta)
    exceeds a tenth of the update rate.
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
    block_cycles: int = 1 << 20

    def __post_init__(self):
        if self.amplitude_force not in ("pattern", "isotropic"):
            raise InputError(f"amplitude_force must be 'pattern' or 'isotropic', got {self.amplitude_force!r}")
        for name, low, high in (("steps_per_cycle", 8, 4096), ("block_cycles", 1, 1 << 24)):
            value = getattr(self, name)
            if isinstance(value, bool) or not isinstance(value, (int, np.integer)) or not low <= value <= high:
                raise InputError(f"{name} must be an integer from {low} to {high}, got {value!r}")
        if self.mode not in _MODES:
            raise InputError(f"mode must be one of {sorted(_MODES)}, got {self.mode!r}")
        for name, low, high in (
            ("pll_bandwidth", 0.0, 1e6),
            ("pll_damping", 0.0, 10.0),
            ("rate_bandwidth", 0.0, 1e6),
            ("energy", 1e-12, 1e12),
        ):
            if not validate.finite(name, getattr(self, name), high=high) > low:
                raise InputError(f"{name} must be positive, got {getattr(self, name)!r}")
        validate.finite("centripetal_factor", self.centripetal_factor, low=-10.0, high=10.0)
        validate.finite("reference_angle", self.reference_angle, low=-4 * math.pi, high=4 * math.pi)


@dataclass(frozen=True, eq=False)
class FastResult:
    """Output of :func:`run`: readout at the sample times, optional diagnostics.

    Attributes
    ----------
    time : ndarray, shape (M,)
        Sample times, s.
    samples : ndarray, shape (M, 11)
        Readout at the sample times, columns :data:`OUTPUT_COLUMNS`.
    cycle_time : ndarray, shape (C,)
        Centre time of each readout period, s (empty unless recorded).
    cycles : ndarray, shape (C, 11)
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
        """One readout column at the sample times.

        Parameters
        ----------
        name : str
            One of :data:`OUTPUT_COLUMNS`.

        Returns
        -------
        ndarray, shape (M,)
        """
        return self.samples[:, OUTPUT_COLUMNS.index(name)]

    def to_frame(self) -> pd.DataFrame:
        """Readout at the sample times as a frame (SI units).

        Returns
        -------
        pandas.DataFrame
            ``time_s`` and :data:`OUTPUT_COLUMNS`.
        """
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
def step_matrices(p: np.ndarray, rate: float, accel: float, h: float, phi: np.ndarray, gam: np.ndarray) -> None:
    """Exact step map of the free resonator over h at a constant rate.

    Parameters
    ----------
    p : ndarray
        (w, 1/tau, Delta(1/tau), Delta w, theta_tau, theta_w, k, k', use_accel,
        D_4, theta_tau4, Delta w_4, theta_w4, pattern angle theta), see
        :func:`resonator_vector`; the 4-theta entries are optional.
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
    if p.shape[0] > 13:
        # 4-theta harmonics: anisotropy phasors D_4 e^{i(4 theta_tau4 - 2 theta)}, Delta w_4 e^{i(4 theta_w4 - 2 theta)}
        ph_d, ph_k = 4.0 * p[10] - 2.0 * p[13], 4.0 * p[12] - 2.0 * p[13]
        dxx += p[9] * math.cos(ph_d)
        dyy -= p[9] * math.cos(ph_d)
        dxy += p[9] * math.sin(ph_d)
        kxx -= w * p[11] * math.cos(ph_k)
        kyy += w * p[11] * math.cos(ph_k)
        kxy -= w * p[11] * math.sin(ph_k)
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
def _extrapolate(last, before, count):
    """Next value of a slowly varying per-period quantity: linear from two, constant from one."""
    if count >= 2:
        return 2.0 * last - before
    return last


@njit(cache=True)
def integrate(
    p: np.ndarray,
    ctrl: np.ndarray,
    n_steps_per_cycle: int,
    h: float,
    j0: int,
    cycle_rate: np.ndarray,
    cycle_accel: np.ndarray,
    cycle_temp: np.ndarray,
    arw: np.ndarray,
    carry: np.ndarray,
    sample_times: np.ndarray,
    out: tuple,
) -> None:
    """Run the pendulum and its electronics over one block of periods; the compiled loop.

    Parameters
    ----------
    p : ndarray, shape (18,)
        Resonator vector of :func:`resonator_vector`.
    ctrl : ndarray, shape (25,)
        Electronics vector of :func:`run` (E_ref, loop gains, modes, pickoff
        matrix, forcer asymmetry and axis).
    n_steps_per_cycle : int
        N.
    h : float
        Step, s (the period is T = N h).
    j0 : int
        Index of the block's first period in the run.
    cycle_rate, cycle_accel, cycle_temp : ndarray, shape (C,)
        Mean table rate over each period (rad/s), acceleration (rad/s^2) and
        temperature (degC).
    arw : ndarray, shape (C,)
        Pattern-angle random-walk increment applied after each period, rad.
    carry : ndarray, shape (47,)
        In and out: the state carried between blocks (orbit, phase, loops,
        histories, last outputs; laid out by :func:`_initial_carry`).
    sample_times : ndarray, shape (M,)
        Increasing times (s) at which the readout is reported.
    out : tuple of ndarray
        (samples (M, 11), cycle_time (R,), cycles (R, 11), trajectory (S, 5)):
        written in place; R is 0 unless every period is recorded.
    """
    samples, cycle_time, cycles, traj = out
    N = n_steps_per_cycle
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
    amp_loop, quad_loop, mode, theta_ref = ctrl[9] > 0.5, ctrl[10] > 0.5, int(ctrl[11]), ctrl[12]
    isotropic = ctrl[16] > 0.5
    m00, m01, m10, m11 = ctrl[17], ctrl[18], ctrl[19], ctrl[20]
    gamma, fax, fay = ctrl[21], math.cos(ctrl[22]), math.sin(ctrl[22])
    amp_ideal, quad_ideal = ctrl[23] > 0.5, ctrl[24] > 0.5
    harmonics = p[9] != 0.0 or p[11] != 0.0
    thermal = p[15] != 0.0 or p[16] != 0.0 or p[17] != 0.0
    x, y, ux, uy, phase, wref = carry[0], carry[1], carry[2], carry[3], carry[4], carry[5]
    ip, ie, iq, ir, g, uw, wr = carry[6], carry[7], carry[8], carry[9], carry[10], carry[11], carry[12]
    theta_prev, theta_last, true_prev, true_last = carry[13], carry[14], carry[15], carry[16]
    fcx, fsx, fcy, fsy = carry[17], carry[18], carry[19], carry[20]
    t_prev, k_out, step = carry[21], int(carry[22]), int(carry[23])
    e_hist, s2_hist, lr_last, lr_before, n_e = carry[24], carry[25], carry[26], carry[27], int(carry[28])
    p_hist, kick_hist, gr_last, gr_before, n_q = carry[29], carry[30], carry[31], carry[32], int(carry[33])
    last_rate, last_acc = carry[34], carry[35]
    prev = carry[36:].copy()
    cur = np.empty(N_OUT)
    pv = p[:14].copy()
    phi = np.empty((4, 4))
    gam = np.empty((4, 2))
    m_samples = sample_times.shape[0]
    record = cycle_time.shape[0] > 0
    n_traj = traj.shape[0]
    for j in range(cycle_rate.shape[0]):
        rate = cycle_rate[j]
        acc = cycle_accel[j]
        if thermal or harmonics or rate != last_rate or acc != last_acc:
            if thermal:
                dtemp = cycle_temp[j] - p[14]
                pv[1] = p[1] + p[15] * dtemp
                pv[2] = p[2] + p[16] * dtemp
                pv[4] = p[4] + p[17] * dtemp
            # the harmonics' pattern angle: the true one, steered to this period's centre
            pv[13] = true_prev + (true_prev - true_last) / T * (T - h)
            step_matrices(pv, rate, acc, h, phi, gam)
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
            if step < n_traj:
                traj[step, 0] = (step + 1) * h
                traj[step, 1] = x
                traj[step, 2] = y
                traj[step, 3] = ux * w0
                traj[step, 4] = uy * w0
            step += 1
        phase += wref * T
        phase -= 2.0 * math.pi * math.floor(phase / (2.0 * math.pi))
        scale = 2.0 / N
        # the physical orbit (truth) and what the pickoffs show the electronics
        tcx, tsx, tcy, tsy = acx * scale, asx * scale, acy * scale, asy * scale
        cx, sx = m00 * tcx + m01 * tcy, m00 * tsx + m01 * tsy
        cy, sy = m10 * tcx + m11 * tcy, m10 * tsx + m11 * tsy
        t_energy, t_quad, _, _, t_th, _ = pendulum_variables(tcx, tsx, tcy, tsy)
        true_last = true_prev
        true_prev = unwrap_pattern_angle(t_th, true_prev)
        energy, quad, _, _, th, delta = pendulum_variables(cx, sx, cy, sy)
        theta = unwrap_pattern_angle(th, theta_prev)
        theta_prev = theta
        # --- controllers (one update per period) ---
        ip += kip * delta * T
        wref = w0 + kpp * delta + ip
        if amp_loop:
            err = (eref - energy) / eref
            ie += kia * err * T
            g = kpa * err + ie
        if quad_loop:
            pq = quad / energy
            iq += kiq * pq * T
            uw = -(kpq * pq + iq)
        if mode == RATE_CLOSED:
            eth = theta - theta_ref
            eth -= math.pi * math.floor(eth / math.pi + 0.5)
            ir += kir * eth * T
            wr = -2.0 * (kpr * eth + ir)
        # The forces act over the next period, centred T - h after the centre
        # of this measurement (stamped (N + 2) h / 2 into the period, below;
        # the next period's mid-step samples centre at N h / 2 into it): steer
        # them to where the pattern will be, or the lagging amplitude force
        # drags the pattern (a scale-factor error of g/2 times the delay).
        rate_est = (theta - theta_last) / T
        theta_last = theta
        axis = theta_ref if mode == RATE_OPEN else theta + rate_est * (T - h)
        # ideal control applies no force: its g and u/w are reported efforts only
        g_force = g if amp_loop else 0.0
        u_force = uw * w0 if quad_loop else 0.0
        fcx, fsx, fcy, fsy = _forces(cx, sx, cy, sy, axis, g_force, u_force, wr, wref, isotropic)
        if gamma != 0.0:
            pc = gamma * (fax * fcx + fay * fcy)
            ps = gamma * (fax * fsx + fay * fsy)
            fcx, fcy, fsx, fsy = fcx + pc * fax, fcy + pc * fay, fsx + ps * fax, fsy + ps * fay
        if quad_ideal:
            # next period's demodulated Q/E = this one + free growth + kick: choose the kick to make it 0
            pt = t_quad / t_energy
            if n_q >= 1:
                gr_before = gr_last
                gr_last = pt - p_hist - kick_hist
            kick = -(pt + (_extrapolate(gr_last, gr_before, n_q - 1) if n_q >= 1 else 0.0))
            n_q = min(n_q + 1, 3)
            p_hist = pt
            kick_hist = kick
            uw = kick / T
            # with (C, S) = (x, u) at this instant, Q = 2 (x u_y - y u_x): moving x by b (u_y, -u_x)
            # and u by b (-y, x) changes Q by 2 b E and leaves E, R, S unchanged to first order
            b = 0.5 * kick
            x, y, ux, uy = x + b * uy, y - b * ux, ux - b * y, uy + b * x
        if amp_ideal:
            # next period's demodulated E = s^2 * rho * this one: choose s for E_ref
            if n_e >= 1:
                lr_before = lr_last
                lr_last = math.log(t_energy / (s2_hist * e_hist))
            lr_next = _extrapolate(lr_last, lr_before, n_e - 1) if n_e >= 1 else lr_last
            s2 = eref / (t_energy * math.exp(lr_next))
            n_e = min(n_e + 1, 3)
            e_hist = t_energy
            s2_hist = s2
            g = -lr_last / T
            sc = math.sqrt(s2)
            x, y, ux, uy = sc * x, sc * y, sc * ux, sc * uy
            # the forces were made from this period's orbit; the next one's is E_ref on average
            sf = math.sqrt(eref / t_energy)
            fcx, fsx, fcy, fsy = sf * fcx, sf * fsx, sf * fcy, sf * fsy
        # Angle random walk: turn the whole orbit (pattern) by the increment.
        da = arw[j]
        if da != 0.0:
            cr = math.cos(da)
            sr = math.sin(da)
            x, y = cr * x - sr * y, sr * x + cr * y
            ux, uy = cr * ux - sr * uy, sr * ux + cr * uy
            theta_prev += da
            theta_last += da
            true_prev += da
            true_last += da
        # --- outputs ---
        # The boxcar over samples h, ..., N h is centred at (N + 1) h / 2; for
        # a turning pattern the 2w products of the ramp leak into C and S as a
        # further h / 2 (checked to 1e-9 rad on an ideal resonator, test_fast).
        t_mid = (j0 + j) * T + 0.5 * (N + 2) * h
        cur[0] = theta
        cur[1] = energy
        cur[2] = quad
        cur[3] = delta
        cur[4] = wref
        cur[5] = g
        cur[6] = uw
        cur[7] = wr
        cur[8] = true_prev
        cur[9] = t_energy
        cur[10] = t_quad
        if record:
            cycle_time[j0 + j] = t_mid
            for col in range(N_OUT):
                cycles[j0 + j, col] = cur[col]
        while k_out < m_samples and sample_times[k_out] <= t_mid:
            frac = (sample_times[k_out] - t_prev) / (t_mid - t_prev)
            for col in range(N_OUT):
                samples[k_out, col] = prev[col] + frac * (cur[col] - prev[col])
            k_out += 1
        for col in range(N_OUT):
            prev[col] = cur[col]
        t_prev = t_mid
    carry[0], carry[1], carry[2], carry[3], carry[4], carry[5] = x, y, ux, uy, phase, wref
    carry[6], carry[7], carry[8], carry[9], carry[10], carry[11], carry[12] = ip, ie, iq, ir, g, uw, wr
    carry[13], carry[14], carry[15], carry[16] = theta_prev, theta_last, true_prev, true_last
    carry[17], carry[18], carry[19], carry[20] = fcx, fsx, fcy, fsy
    carry[21], carry[22], carry[23] = t_prev, k_out, step
    carry[24], carry[25], carry[26], carry[27], carry[28] = e_hist, s2_hist, lr_last, lr_before, n_e
    carry[29], carry[30], carry[31], carry[32], carry[33] = p_hist, kick_hist, gr_last, gr_before, n_q
    carry[34], carry[35] = last_rate, last_acc
    carry[36:] = prev


# --- drivers ---------------------------------------------------------------------


def resonator_vector(params: GyroParameters, options: FastOptions) -> np.ndarray:
    """Parameter vector of :func:`step_matrices` and :func:`integrate` (order fixed there).

    Parameters
    ----------
    params : GyroParameters
        The gyro.
    options : FastOptions
        For the centripetal and angular-acceleration switches.

    Returns
    -------
    ndarray, shape (18,)
        (w, 1/tau, Delta(1/tau), Delta w, theta_tau, theta_w, k, k', use_accel,
        D_4, theta_tau4, Delta w_4, theta_w4, theta (0, set per period),
        T_ref, d(1/tau)/dT, d Delta(1/tau)/dT, d theta_tau/dT).
    """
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
            params.damping_harmonic4,
            params.theta_tau4,
            params.frequency_harmonic4_rad,
            params.theta_omega4,
            0.0,
            params.reference_temperature,
            params.mean_decay_rate_per_c,
            params.damping_mismatch_per_c,
            params.theta_tau_per_c,
        ]
    )


def initial_orbit(theta0: float, energy: float, quadrature_ratio: float, omega: float) -> tuple[np.ndarray, np.ndarray]:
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


def _initial_carry(params, ctrl, state0, slow0, theta0, isotropic, mode, decay_rate) -> np.ndarray:
    """The carried state at t = 0 (layout read and written by :func:`integrate`)."""
    m = ctrl[17:21].reshape(2, 2)
    meas = np.concatenate([m @ slow0[[0, 2]], m @ slow0[[1, 3]]])  # (C_x, C_y, S_x, S_y) measured
    cx, cy, sx, sy = meas
    e0, q0, _, _, th_m, _ = pendulum_variables(cx, sx, cy, sy)
    th_m = unwrap_pattern_angle(th_m, theta0)
    te0, tq0, _, _, _, _ = pendulum_variables(slow0[0], slow0[1], slow0[2], slow0[3])
    w0 = params.omega
    g = ctrl[13] if ctrl[9] > 0.5 else 0.0
    uw = -ctrl[14] if ctrl[10] > 0.5 else 0.0
    axis = ctrl[12] if mode == RATE_OPEN else th_m
    forces = _forces(cx, sx, cy, sy, axis, g, uw * w0, 0.0, w0, isotropic)
    carry = np.zeros(_N_CARRY)
    carry[0:4] = [state0[0], state0[1], state0[2] / w0, state0[3] / w0]
    carry[5] = w0
    carry[7], carry[10], carry[11] = ctrl[13], g, uw
    carry[13:17] = [th_m, th_m, theta0, theta0]
    carry[17:21] = forces
    carry[26] = carry[27] = -2.0 * decay_rate / params.resonant_frequency  # ln of one period's E ratio
    carry[34:36] = np.nan
    carry[36:] = [th_m, e0, q0, 0.0, w0, g, uw, 0.0, theta0, te0, tq0]
    return carry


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
    temperature_of_t: Callable[[np.ndarray], np.ndarray] | None = None,
    progress: bool = False,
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
        Amplitude and quadrature control: ``ideal`` holds E (Q = 0) exactly
        without a force (module notes), ``loop`` closes the PI loop, ``off``
        leaves the resonator free. Default both ideal.
    options : FastOptions, optional
        Steps per cycle, PLL, optional terms, operating mode.
    theta0 : float
        Initial pattern angle, rad.
    quadrature_ratio : float
        Initial q / a (ignored with ideal quadrature control).
    rng : numpy.random.Generator, optional
        Needed only when the gyro has an angle random walk.
    record_cycles : bool
        Keep the readout of every period (memory: 11 doubles per period).
    record_steps : int
        Keep the state of the first ``record_steps`` integration steps.
    temperature_of_t : callable, optional
        Resonator temperature (degC) at times t, vectorised; default the
        gyro's reference temperature.
    progress : bool
        Show a progress bar over the blocks (on a terminal).

    Returns
    -------
    FastResult
    """
    controls = controls or ControlLoops()
    options = options or FastOptions()
    t = np.asarray(sample_times, dtype=float)
    if t.ndim != 1 or t.size < 1 or not np.all(np.isfinite(t)) or t[0] < 0 or np.any(np.diff(t) <= 0):
        raise InputError("sample times must be a non-empty, strictly increasing array of finite times >= 0")
    theta0 = validate.finite("theta0", theta0, low=-4 * math.pi, high=4 * math.pi)
    quadrature_ratio = validate.finite("quadrature ratio q/a", quadrature_ratio, low=-0.999, high=0.999)
    n = int(options.steps_per_cycle)
    period = 1.0 / params.resonant_frequency
    h = period / n
    mode = _MODES[options.mode]
    _check_loop_rates(params, controls, options)
    n_cycles = max(1, int(math.ceil((t[-1] - 0.5 * (n + 2) * h) / period)) + 1)
    if n_cycles * n > 2**62 or int(record_steps) < 0:
        raise InputError("run too long for the fast model (or a negative record_steps)")
    if record_cycles and n_cycles > 50_000_000:
        raise InputError(f"record_cycles over {n_cycles} periods would hold {n_cycles * 96 / 1e9:.1f} GB")
    if params.angle_random_walk > 0 and rng is None:
        raise InputError("a gyro with angle random walk needs an explicit rng")
    amp_ideal = controls.amplitude == "ideal" and mode != RATE_OPEN
    amp_loop = controls.amplitude == "loop" or (controls.amplitude == "ideal" and mode == RATE_OPEN)
    quad_ideal = controls.quadrature == "ideal"
    kpa, kia, kpq, kiq = controls.gains()
    wp = 2 * math.pi * options.pll_bandwidth
    wr = 2 * math.pi * options.rate_bandwidth
    e_ref = float(options.energy)
    state0, slow0 = initial_orbit(theta0, e_ref, 0.0 if quad_ideal else quadrature_ratio, params.omega)
    temp0 = params.reference_temperature if temperature_of_t is None else float(temperature_of_t(np.zeros(1))[0])
    decay0 = float(params.temperature_terms(temp0)[0])
    pick = pickoff_matrix(params.pickoff_gain_asymmetry, params.theta_pickoff, params.pickoff_misalignment)
    ctrl = np.array(
        [
            e_ref,
            kpa,
            kia,
            kpq,
            kiq,
            2 * options.pll_damping * wp,
            wp * wp,
            2 * controls.damping_ratio * wr,
            wr * wr,
            1.0 if amp_loop else 0.0,
            1.0 if controls.quadrature == "loop" else 0.0,
            float(mode),
            float(options.reference_angle),
            2 * decay0 if amp_loop else 0.0,
            0.0,
            float(theta0),
            1.0 if options.amplitude_force == "isotropic" else 0.0,
            *pick.ravel(),
            params.forcer_gain_asymmetry,
            params.theta_forcer,
            1.0 if amp_ideal else 0.0,
            1.0 if quad_ideal else 0.0,
        ]
    )
    pvec = resonator_vector(params, options)
    carry = _initial_carry(
        params, ctrl, state0, slow0, float(theta0), options.amplitude_force == "isotropic", mode, decay0
    )
    samples = np.empty((t.size, N_OUT))
    first = int(np.searchsorted(t, 0.0, side="right"))  # samples at t = 0 read the initial state
    samples[:first] = carry[36:]
    carry[22] = first
    n_rec = n_cycles if record_cycles else 0
    out = (np.empty(n_rec), np.empty((n_rec, N_OUT)), np.empty((int(record_steps), 5)))
    block = int(options.block_cycles)
    bar = None
    if progress and n_cycles > block:
        from tqdm import tqdm

        bar = tqdm(total=n_cycles * n, unit="step", unit_scale=True, desc="fast model", leave=False, disable=None)
    for b0 in range(0, n_cycles, block):
        b1 = min(b0 + block, n_cycles)
        edges = np.arange(b0, b1 + 1) * period
        cycle_rate = np.diff(np.asarray(profile.angle(edges), dtype=float)) / period
        centres = edges[:-1] + 0.5 * period
        if options.angular_acceleration:
            cycle_accel = np.asarray(profile.acceleration(centres), dtype=float)
        else:
            cycle_accel = np.zeros(b1 - b0)
        if temperature_of_t is None:
            cycle_temp = np.full(b1 - b0, params.reference_temperature)
        else:
            cycle_temp = np.asarray(temperature_of_t(centres), dtype=float)
        if params.angle_random_walk > 0:
            scale = -params.bryan_factor * params.angle_random_walk * math.sqrt(period)
            arw = scale * rng.standard_normal(b1 - b0)
        else:
            arw = np.zeros(b1 - b0)
        integrate(pvec, ctrl, n, h, b0, cycle_rate, cycle_accel, cycle_temp, arw, carry, t, (samples, *out))
        if bar is not None:
            bar.update((b1 - b0) * n)
    if bar is not None:
        bar.close()
    samples[int(carry[22]) :] = carry[36:]
    return FastResult(time=t, samples=samples, cycle_time=out[0], cycles=out[1], trajectory=out[2], steps=n_cycles * n)


def _check_loop_rates(params: GyroParameters, controls: ControlLoops, options: FastOptions) -> None:
    """Refuse a loop too fast for a controller updated once per carrier period (FastOptions notes)."""
    limit = 0.1 * params.resonant_frequency * 2 * math.pi
    loops = [("PLL bandwidth", options.pll_bandwidth, options.pll_damping)]
    if controls.amplitude == "loop":
        loops.append(("amplitude loop bandwidth", controls.amplitude_bandwidth, controls.damping_ratio))
    if controls.quadrature == "loop":
        loops.append(("quadrature loop bandwidth", controls.quadrature_bandwidth, controls.damping_ratio))
    if options.mode == "rate":
        loops.append(("rate loop bandwidth", options.rate_bandwidth, controls.damping_ratio))
    for name, bandwidth, zeta in loops:
        if 2 * math.pi * bandwidth * (1 + 2 * zeta) > limit:
            raise InputError(
                f"{name} {bandwidth:g} Hz is too fast for the fast model's digital loops, updated once per "
                f"carrier period: keep 2 pi B (1 + 2 zeta) below f_r / 10 ({limit:g} rad/s)"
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
    temperature_of_t: Callable[[np.ndarray], np.ndarray] | None = None,
) -> dict[str, np.ndarray]:
    """True and measured slow states at the sample times.

    The hook of :func:`cvgnav.simulate.simulate` with ``model="fast"``.

    Parameters
    ----------
    params, profile, time, controls, theta0, quadrature_ratio, rng, options, temperature_of_t
        As for :func:`run` (``time`` is its ``sample_times``).

    Returns
    -------
    dict of ndarray, shape (M,)
        ``theta``, ``energy``, ``quadrature``: the physical orbit's pattern
        angle (rad, continuous), E and Q; ``measured_theta``: the pattern
        angle the electronics read through the pickoffs (rad).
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
        temperature_of_t=temperature_of_t,
        progress=True,
    )
    return {
        "theta": result.column("true_theta"),
        "energy": result.column("true_energy"),
        "quadrature": result.column("true_quadrature"),
        "measured_theta": result.column("theta"),
    }
