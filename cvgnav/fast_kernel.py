r"""Compiled core of the fast-variable model: step map, force synthesis, the carrier-clocked loop.

``cvgnav.fast`` sets up a run (options, initial orbit, parameter vectors) and
drives :func:`integrate` over blocks of carrier periods; everything that runs
per integration step or per period is here, compiled with numba.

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
from typing import TYPE_CHECKING

import numpy as np
from numba import njit

from cvgnav.readout import pendulum_variables, unwrap_pattern_angle

if TYPE_CHECKING:  # pragma: no cover
    from cvgnav.fast import FastOptions
    from cvgnav.params import GyroParameters

WHOLE_ANGLE, RATE_CLOSED, RATE_OPEN = 0, 1, 2
MODES = {"whole_angle": WHOLE_ANGLE, "rate": RATE_CLOSED, "rate_open_loop": RATE_OPEN}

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
N_CARRY = 36 + N_OUT


def resonator_vector(params: GyroParameters, options: FastOptions) -> np.ndarray:
    """Parameter vector of :func:`step_matrices` and :func:`integrate` (the layout they read).

    Parameters
    ----------
    params : GyroParameters
        The gyro.
    options : FastOptions
        For the centripetal and angular-acceleration switches.

    Returns
    -------
    ndarray, shape (19,)
        (w, 1/tau, Delta(1/tau), Delta w, theta_tau, theta_w, k, k', use_accel,
        D_4, theta_tau4, Delta w_4, theta_w4, theta (0, set per period),
        T_ref, d(1/tau)/dT, d Delta(1/tau)/dT, d theta_tau/dT, D (the drift, rad/s)).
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
            params.drift,
        ]
    )


@njit(cache=True)
def _matmul4(a, b, out):
    for i in range(4):
        for j in range(4):
            acc = 0.0
            for m in range(4):
                acc += a[i, m] * b[m, j]
            out[i, j] = acc


@njit(cache=True)
def step_matrices(
    p: np.ndarray, rate: float, accel: float, h: float, phi: np.ndarray, gam: np.ndarray, drift: float = 0.0
) -> None:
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
    drift : float
        D, rad/s: the gyro's constant drift, a precession -k D of the pattern
        carried as the Coriolis coupling 2k (Omega + D) (the centripetal term
        keeps Omega); docs/fast_model.md derives it.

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
    # the drift turns the pattern at -k D for any E, Q (the averaged model's term): the Coriolis force's
    # turn is -k Omega exactly for any orbit (docs/error_model.md 8), so D joins Omega there and only there
    coriolis = rate + drift if drift != 0.0 else rate
    a = np.zeros((4, 4))
    a[0, 2] = w
    a[1, 3] = w
    a[2, 0] = -kxx / w
    a[2, 1] = -(kxy - ka) / w
    a[2, 2] = -dxx
    a[2, 3] = -(dxy - 2.0 * k * coriolis)
    a[3, 0] = -(kxy + ka) / w
    a[3, 1] = -kyy / w
    a[3, 2] = -(dxy + 2.0 * k * coriolis)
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
def force_coefficients(
    cx: float,
    sx: float,
    cy: float,
    sy: float,
    axis: float,
    g: float,
    u: float,
    wr: float,
    wref: float,
    isotropic: bool,
) -> tuple:
    """Cos and sin coefficients of (f_x, f_y) for the next period.

    Parameters
    ----------
    cx, sx, cy, sy : float
        Measured demodulated components C_x, S_x, C_y, S_y.
    axis : float
        Axis e = (cos axis, sin axis) the forces are steered along, rad.
    g : float
        Amplitude gain, 1/s: the force g (v.e) e.
    u : float
        Quadrature gain, rad^2/s^2: the force u (x.e) n.
    wr : float
        Rebalance (or virtual-precession) gain, 1/s: the force wr (v.e) n.
    wref : float
        Reference angular frequency, rad/s.
    isotropic : bool
        Amplitude force g v instead of g (v.e) e.

    Returns
    -------
    (fcx, fsx, fcy, fsy) : tuple of float
        f_x = fcx cos phi_r + fsx sin phi_r, f_y likewise.

    Notes
    -----
    With (x.e) = C_e cos phi_r + S_e sin phi_r and (v.e) = wref (S_e cos phi_r - C_e sin phi_r).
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
    cycle_virtual: np.ndarray,
    carry: np.ndarray,
    sample_times: np.ndarray,
    sample_offset: int,
    out: tuple,
) -> None:
    """Run the pendulum and its electronics over one block of periods; the compiled loop.

    Parameters
    ----------
    p : ndarray, shape (19,)
        Resonator vector of :func:`resonator_vector`.
    ctrl : ndarray, shape (26,)
        Electronics vector of :func:`cvgnav.fast.run` (E_ref, loop gains, modes, pickoff
        matrix, forcer asymmetry and axis, ideal flags, 1 / (1 + actuator gain error)).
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
    cycle_virtual : ndarray, shape (C + 1,), or empty
        Commanded virtual precession rate of the pattern over each period and
        the one after the block, rad/s: the force 2 Omega_v (v.e) n set at the
        end of a period acts over the next (empty: none).
    carry : ndarray, shape (47,)
        In and out: the state carried between blocks (orbit, phase, loops,
        histories, last outputs; laid out by ``cvgnav.fast._initial_carry``).
    sample_times : ndarray, shape (M,)
        Increasing times (s) of samples ``sample_offset`` ... ``sample_offset + M - 1``
        of the run: a window that holds at least the samples this block reaches.
    sample_offset : int
        Index in the run of ``sample_times[0]``.
    out : tuple of ndarray
        (samples (M, 11), cycle_time (R,), cycles (R, 11), trajectory (S, 5)):
        written in place (the window's rows as far as the block reaches, the
        run's index in ``carry[22]``); R is 0 unless every period is recorded.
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
    act = ctrl[25]  # applied / commanded force: 1 / (1 + actuator gain error)
    virtual = cycle_virtual.shape[0] > 0
    harmonics = p[9] != 0.0 or p[11] != 0.0
    thermal = p[15] != 0.0 or p[16] != 0.0 or p[17] != 0.0
    drift = p[18]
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
    m_end = sample_offset + sample_times.shape[0]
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
            step_matrices(pv, rate, acc, h, phi, gam, drift)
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
        wr_force = wr
        if virtual:
            # virtual precession: the rebalance force with w_r = 2 Omega_v turns the pattern at Omega_v
            wr_force = wr + 2.0 * cycle_virtual[j + 1]
        fcx, fsx, fcy, fsy = force_coefficients(cx, sx, cy, sy, axis, g_force, u_force, wr_force, wref, isotropic)
        if gamma != 0.0:
            pc = gamma * (fax * fcx + fay * fcy)
            ps = gamma * (fax * fsx + fay * fsy)
            fcx, fcy, fsx, fsy = fcx + pc * fax, fcy + pc * fay, fsx + ps * fax, fsy + ps * fay
        if act != 1.0:
            fcx, fsx, fcy, fsy = act * fcx, act * fsx, act * fcy, act * fsy
        if quad_ideal:
            # next period's demodulated Q/E = this one + free growth + kick: choose the kick to make it 0
            pt = t_quad / t_energy
            if n_q >= 1:
                gr_before = gr_last
                gr_last = pt - p_hist - kick_hist
            # the growth of the next period: extrapolated, or over the first period the closed form at t = 0
            # (cvgnav.fast._ideal_rates, held in gr_last until a growth is measured)
            growth = _extrapolate(gr_last, gr_before, n_q - 1) if n_q >= 1 else gr_last
            kick = -(pt + growth)
            n_q = min(n_q + 1, 3)
            p_hist = pt
            kick_hist = kick
            # the effort: the growth rate cancelled at this period's stamp, between the last one measured
            # (centred T/2 before it) and the next one extrapolated (T/2 after), not the kick (T/2 ahead,
            # and with the catch-up of the residual pt)
            uw = -0.5 * (gr_last + growth) / T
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
            # the effort: the decay rate at this period's stamp, between the last ratio measured (centred
            # T/2 before it) and the next one extrapolated (T/2 after)
            g = -0.5 * (lr_last + lr_next) / T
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
        while k_out < m_end and sample_times[k_out - sample_offset] <= t_mid:
            frac = (sample_times[k_out - sample_offset] - t_prev) / (t_mid - t_prev)
            for col in range(N_OUT):
                samples[k_out - sample_offset, col] = prev[col] + frac * (cur[col] - prev[col])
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
