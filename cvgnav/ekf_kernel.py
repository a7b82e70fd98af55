r"""The compiled whole-log loop of the filter: predict, gate, update and the outputs, sample by sample.

:func:`run_kernel` runs the EKF over a chunk of samples (one
:class:`KernelInputs`, the stable interface of compiled callers) in one compiled call:
the prediction of :mod:`cvgnav.ekf_process` (across a dropout the bridge of
:mod:`cvgnav.ekf_bridge`), the efforts and stationary rows of
:mod:`cvgnav.ekf_efforts`, the measurement, innovation gate and Joseph-form
update of :mod:`cvgnav.ekf_measure` (with short forms for the four-state
measurement H = e_ia, the same numbers to the bit), the row's own reference
variance, the corrected angle's variance, the bias rate and the lock-in flag.
Its per-step functions are the ones the pure numpy
:func:`~cvgnav.ekf_process.predict` and :func:`~cvgnav.ekf_measure.update` use or
reproduce; the names of both modules are re-exported here.

Lock-in
    A pattern locked to a damping axis (|Omega| < Delta(1/tau)/(2k)) makes the
    gyro stand still. The filter keeps the pattern's block-averaged precession
    rate over k (theta / k: the gyro rate, plus any commanded virtual
    precession, which turns the pattern on a still case) over
    ``lock_in_window`` and flags samples where it is below
    ``lock_in_margin * Delta_hat/(2k)``: in that zone the correction rests on
    sin 2(theta - theta_tau) = 2 k Omega / Delta alone and is flagged, not
    trusted.

The compiled functions address the state through
:class:`cvgnav.ekf_model.StateIndex` and the model's scalars through
:class:`cvgnav.ekf_model.KernelConstants`, both generated from the state
table; :func:`predict` and :func:`update` are the pure numpy step that the
kernel must reproduce.
"""

from __future__ import annotations

import math
from collections import namedtuple

import numpy as np
from numba import njit
from numba.core.options import DefaultOptions

from cvgnav.ekf_bridge import advance_rate_anchors, bridge_transition_into, is_dropout, rate_after_gap, rate_before_gap
from cvgnav.ekf_efforts import effort_updates, reset_held_angle, stationary_row
from cvgnav.ekf_kernel_io import (
    FULL_RUN_FIELDS,
    INPUT_COLUMNS,
    KernelInputs,
    KernelOutputs,
    allocate_outputs,
    kernel_inputs,
)
from cvgnav.ekf_measure import (
    innovation,
    innovation_gate,
    measurement_function,
    measurement_jacobian,
    measurement_row,
    output_row,
    output_row_variance,
    quadratic,
    update,
)
from cvgnav.ekf_model import KernelConstants, StateIndex
from cvgnav.ekf_pickoff_angle import drift_angle, pattern_angle_before, pickoff_angles
from cvgnav.ekf_process import (
    MAX_TRANSITION_ROWS,
    linearize,
    predict,
    predict_covariance,
    process,
    process_jacobian,
    process_noise,
    transition_into,
    transition_noise,
    transition_rows,
)
from cvgnav.ekf_temperature import effective_state, temperature_step, transition_at_temperature
from cvgnav.navigation_kernel import bias_rate_moments, bias_rate_moments_at, bias_rate_readout_cross

__all__ = [
    "KernelInputs",
    "kernel_inputs",
    "INPUT_COLUMNS",
    "KernelCarry",
    "KernelOutputs",
    "FULL_RUN_FIELDS",
    "allocate_outputs",
    "linearize",
    "process",
    "process_jacobian",
    "process_noise",
    "measurement_function",
    "measurement_jacobian",
    "predict",
    "innovation",
    "update",
    "innovation_gate",
    "run_kernel",
    "filter_rows",
    "SCRATCH_MATRICES",
    "SCRATCH_VECTORS",
    "SCRATCH_SCALARS",
]

KernelCarry = namedtuple(
    "KernelCarry",
    (
        "time",
        "pattern_angle",
        "rate_anchor_time",
        "rate_anchor_angle",
        "rate_block_time",
        "rate_block_angle",
        "last_step",
        "lock_in_block_time",
        "lock_in_block_angle",
        "lock_in_block_rate",
        "gate_run",
        "amplitude_gate_run",
        "quadrature_gate_run",
        "stationary_gate_run",
        "stationary_previous",
        "pattern_angle_before",
        "temperature",
    ),
)
KernelCarry.__doc__ = """The scalars the kernel carries from one sample to the next (SI; NaN before the first).

The fields of :class:`cvgnav.ekf.FilterState` of the same names: the gated runs of the
extra measurements (:data:`cvgnav.ekf_efforts.EXTRA_MEASUREMENTS`), whether the last row
was stationary (1.0; 0.0 or NaN: not), for the held angle's reset, the pattern angle of
the row before the last, for the pickoff term (:mod:`cvgnav.ekf_pickoff_angle`), and the last
logged temperature (degC; NaN: none yet), held over rows without one (:mod:`cvgnav.ekf_temperature`).
"""


@njit(cache=True)
def _joseph_update(x, P, H, y, S, R, K, HP, u, nonzero):
    """Update in place: x += K y, P = (I - K H) P (I - K H)^T + K R K^T, K = P H^T / S.

    Written with the products H P and P H^T so that H = e_ia gives the
    four-state update's numbers to the last bit; the sums run over H's
    nonzero entries only (the others add exact zeros) and P is written in one
    pass, each entry as (P - K HP) - u K + K R K in the dense form's order
    (``K``, ``HP``, ``u``: (n,) scratch; ``nonzero``: (n,) int scratch).
    """
    n = x.shape[0]
    m = 0
    for c in range(n):
        if H[c] != 0.0:
            nonzero[m] = c
            m += 1
    for a in range(n):
        acc = 0.0
        row = 0.0
        for j in range(m):
            c = nonzero[j]
            acc += P[a, c] * H[c]
            row += H[c] * P[c, a]
        K[a] = acc / S
        HP[a] = row
    for a in range(n):
        x[a] += K[a] * y
    for a in range(n):  # u = (P - K HP) H^T
        acc = 0.0
        for j in range(m):
            c = nonzero[j]
            acc += (P[a, c] - K[a] * HP[c]) * H[c]
        u[a] = acc
    for a in range(n):
        for b in range(n):
            P[a, b] = P[a, b] - K[a] * HP[b] - u[a] * K[b] + K[a] * R * K[b]


@njit(cache=True)
def _readout_cross_variance(P, a, b, H, R, readout):
    """The output variance after an update that holds v_r: a P a^T + b^2 sigma_r^2 + 2 b a P H^T sigma_r^2 / R."""
    return max(quadratic(P, a, a) + b * b * readout + 2.0 * b * quadratic(P, H, a) * readout / R, 0.0)


@njit(cache=True, nogil=True)  # a streamed run reads and writes in threads meanwhile (cvgnav.pipeline)
def run_kernel(
    inputs: KernelInputs,
    const: KernelConstants,
    ix: StateIndex,
    psd: np.ndarray,
    x: np.ndarray,
    P: np.ndarray,
    carry: KernelCarry,
    store_full: bool,
    out: KernelOutputs,
    next_t: np.ndarray,
    next_theta: np.ndarray,
) -> KernelCarry:
    """Filter a chunk of samples (compiled); ``x``, ``P`` and ``out`` are written in place.

    Parameters
    ----------
    inputs : KernelInputs
        The rows (:func:`kernel_inputs`): times, pattern, indicated and table
        angles, the row's reference variance, the efforts, the stationary
        flag. The table measurement is gyro - table.
    const : KernelConstants
        :meth:`EkfModel.kernel_constants`.
    ix : StateIndex
        :meth:`EkfModel.state_index`.
    psd : ndarray, shape (n,)
        :meth:`EkfModel.process_psd`.
    x, P : ndarray, shapes (n,) and (n, n)
        State and covariance after the previous sample; overwritten.
    carry : KernelCarry
        Scalars after the previous sample.
    store_full : bool
        Fill the :data:`FULL_RUN_FIELDS` of ``out``.
    out : KernelOutputs
        The output arrays (:func:`allocate_outputs`; its extra innovations
        NaN and extra gates False where the kernel writes nothing).
    next_t, next_theta : ndarray, shape (M,)
        Samples after the chunk, s and rad (possibly none), for the rate
        after a dropout that ends near the chunk's end (:mod:`cvgnav.ekf_bridge`).

    Returns
    -------
    KernelCarry
        The scalars after the last sample.

    Notes
    -----
    Per row: predict (or bridge; the held angle's reset at a stationary
    segment's first row is part of the transition), the efforts
    (:func:`cvgnav.ekf_efforts.effort_updates`), then the one update that
    holds the row's readout noise (the table comparison with R = sigma_r^2 +
    sigma_T,i^2, else a stationary row's), then the outputs: the corrected
    angle's variance and the bias rate with its variance
    (:func:`cvgnav.navigation_kernel.bias_rate_row`, plus the readout noise
    that row's update shares with theta, :func:`~cvgnav.navigation_kernel.bias_rate_readout_cross`).
    """
    n = x.shape[0]
    # the scratch in four allocations (the loop allocates nothing; the online step brings its own)
    mats = np.empty((SCRATCH_MATRICES, n, n))
    vecs = np.empty((SCRATCH_VECTORS, n))
    small = np.empty(SCRATCH_SCALARS)
    ints = np.empty((2, max(n, MAX_TRANSITION_ROWS)), np.int64)
    # the pickoff term at theta extrapolated from the two rows before, its noise not this row's (ekf_pickoff_angle)
    theta = inputs.theta
    th_m = theta if ix.pickoff_error_cos < 0 else pickoff_angles(inputs.t, theta, carry, const.bridge_gap)
    if not store_full and ekf_kernel_four.is_four_state(ix, n):  # the same numbers, the positions compiled in
        return ekf_kernel_four.four_state_rows(
            inputs, const, ix, psd, x, P, carry, out, next_t, next_theta, mats, vecs, small, ints
        )
    return filter_rows(
        inputs, const, ix, psd, x, P, carry, store_full, out, next_t, next_theta, th_m, mats, vecs, small, ints
    )


WITHOUT_REFERENCE_COUNTING = {"_nrt": False} if hasattr(DefaultOptions, "_nrt") else {}
"""numba's option for code without reference counting: private (``_nrt``), so used only where numba has it."""
SCRATCH_MATRICES = 8
"""(n, n) scratch matrices of :func:`filter_rows`: F, Q, two for the updates, four for a bridge."""
SCRATCH_VECTORS = 9 + 2 * MAX_TRANSITION_ROWS
"""(n,) scratch vectors of :func:`filter_rows`."""
SCRATCH_SCALARS = 5
"""Scratch scalars of :func:`filter_rows`."""


# without reference counting: every array is the caller's, and an array passed to a call in the loop
# would be counted in and out with two atomic operations (they were half the kernel's time)
@njit(cache=True, nogil=True, **WITHOUT_REFERENCE_COUNTING)
def filter_rows(
    inputs: KernelInputs,
    const: KernelConstants,
    ix: StateIndex,
    psd: np.ndarray,
    x: np.ndarray,
    P: np.ndarray,
    carry: KernelCarry,
    store_full: bool,
    out: KernelOutputs,
    next_t: np.ndarray,
    next_theta: np.ndarray,
    th_m: np.ndarray,
    mats: np.ndarray,
    vecs: np.ndarray,
    small: np.ndarray,
    ints: np.ndarray,
) -> KernelCarry:
    """:func:`run_kernel`'s loop in the caller's scratch, compiled without reference counting (it allocates nothing).

    Parameters
    ----------
    inputs, const, ix, psd, x, P, carry, store_full, out, next_t, next_theta
        As in :func:`run_kernel`.
    th_m : ndarray, shape (N,)
        The pattern angles the pickoff term is evaluated at (``inputs.theta`` without the pickoff states;
        :func:`cvgnav.ekf_pickoff_angle.pickoff_angles`).
    mats : ndarray, shape (:data:`SCRATCH_MATRICES`, n, n)
    vecs : ndarray, shape (:data:`SCRATCH_VECTORS`, n)
    small : ndarray, shape (:data:`SCRATCH_SCALARS`,)
    ints : ndarray of int64, shape (2, max(n, :data:`~cvgnav.ekf_process.MAX_TRANSITION_ROWS`))
        Scratch, overwritten.

    Returns
    -------
    KernelCarry
        As in :func:`run_kernel`.
    """
    t, theta, gyro, table = inputs.t, inputs.theta, inputs.gyro, inputs.table
    table_var, stationary = inputs.table_variance, inputs.stationary
    amp_effort, quad_effort = inputs.amplitude_effort, inputs.quadrature_effort
    N = t.shape[0]
    n = x.shape[0]
    m = MAX_TRANSITION_ROWS
    F, Q, Pn, tmp = mats[0], mats[1], mats[2], mats[3]
    H, a_out, K, HP, u, g_rate, x_next = vecs[0], vecs[1], vecs[2], vecs[3], vecs[4], vecs[5], vecs[6]
    x_eff = vecs[7]  # the state with the phasor at the row's temperature (cvgnav.ekf_temperature)
    x_step, bridge_work = vecs[8], mats[4:8]  # the bridge's sub-steps (cvgnav.ekf_bridge)
    T_rows, V_rows = vecs[9 : 9 + m], vecs[9 + m : 9 + 2 * m]
    G, runs = small[0:2], small[2:5]
    nonzero, rows = ints[0], ints[1]
    count = transition_rows(ix, rows)
    theta_var = const.theta_noise * const.theta_noise
    R_default = const.measurement_variance
    readout = const.readout_variance
    window = const.lock_in_window
    margin = const.lock_in_margin
    ia = ix.angle_error
    ic = ix.damping_mismatch_cos
    i_s = ix.damping_mismatch_sin
    ih = ix.held_angle
    tcoef = ix.damping_mismatch_temperature_cos >= 0
    temperature, held_T, T0 = inputs.temperature, carry.temperature, const.temperature_reference
    step_dT = row_dT = 0.0
    # without the measurement-side states H = e_ia and the output is alpha_g - e: the short forms
    simple = ix.scale_factor_error < 0 and ix.pickoff_error_cos < 0
    efforts = ix.mean_decay >= 0 or ix.frequency_mismatch_cos >= 0
    t_prev = carry.time
    theta_prev = carry.pattern_angle
    anchor_t, anchor_a = carry.rate_anchor_time, carry.rate_anchor_angle
    block_t, block_a = carry.rate_block_time, carry.rate_block_angle
    last_step = carry.last_step
    block_time = carry.lock_in_block_time
    block_angle = carry.lock_in_block_angle
    block_rate = carry.lock_in_block_rate
    gate_run = carry.gate_run
    runs[0], runs[1], runs[2] = carry.amplitude_gate_run, carry.quadrature_gate_run, carry.stationary_gate_run
    was_still = carry.stationary_previous == 1.0
    xs, Pd, innov, innov_var, lock, updated, gated, out_var = (
        out.x,
        out.variance,
        out.innovation,
        out.innovation_variance,
        out.lock_in,
        out.updated,
        out.gated,
        out.corrected_angle_variance,
    )
    Ps_post, xs_prior, Ps_prior, Fs, Qs = out.P, out.x_prior, out.P_prior, out.F, out.Q
    x_innov, x_innov_var, x_gated = out.extra_innovation, out.extra_innovation_variance, out.extra_gated
    rates, rate_vars = out.bias_rate, out.bias_rate_variance  # a tuple's field read in the loop counts a reference
    keep_variance = Pd.shape[0] > 0
    for i in range(N):
        if tcoef:
            held_T, step_dT, row_dT = temperature_step(held_T, temperature[i], T0)
        still = ih >= 0 and stationary[i] == 1.0
        reset = still and not was_still
        was_still = stationary[i] == 1.0
        if not math.isnan(t_prev):
            dt = t[i] - t_prev
            dropout = is_dropout(dt, last_step, const.bridge_gap)
            last_step = dt
            th0, th1 = drift_angle(theta_prev, x, ix), drift_angle(theta[i], x, ix)  # the pickoff's error removed
            if dropout:
                rate0, lag0 = rate_before_gap(t_prev, theta_prev, anchor_t, anchor_a, block_t, block_a)
                rate1, lag1 = rate_after_gap(i, t, theta, const.bridge_gap, next_t, next_theta)
                if tcoef:  # at the step's temperature, then the chain rule (cvgnav.ekf_temperature)
                    effective_state(x, step_dT, ix, x_eff, False)
                    bridge_transition_into(
                        x_eff,
                        dt,
                        th0,
                        th1,
                        rate0,
                        lag0,
                        rate1,
                        lag1,
                        const,
                        ix,
                        psd,
                        F,
                        Q,
                        G,
                        x_next,
                        bridge_work,
                        x_step,
                    )
                    transition_at_temperature(x, step_dT, ix, F, x_next)
                else:
                    bridge_transition_into(
                        x, dt, th0, th1, rate0, lag0, rate1, lag1, const, ix, psd, F, Q, G, x_next, bridge_work, x_step
                    )
                anchor_t, anchor_a, block_t, block_a = np.nan, np.nan, t[i], theta[i]
            else:
                if tcoef:
                    effective_state(x, step_dT, ix, x_eff, False)
                    transition_into(x_eff, dt, th0, th1, const, ix, F, G, x_next)
                    transition_at_temperature(x, step_dT, ix, F, x_next)
                else:
                    transition_into(x, dt, th0, th1, const, ix, F, G, x_next)
                transition_noise(dt, G, const, ix, psd, Q)
                anchor_t, anchor_a, block_t, block_a = advance_rate_anchors(
                    t[i], theta[i], anchor_t, anchor_a, block_t, block_a
                )
            if reset:
                reset_held_angle(x_next, F, Q, ix, const.held_angle_variance)
            # P = F P F^T + Q on the rows where F is not the identity (the dense product's numbers)
            predict_covariance(F, P, Q, rows, count, T_rows, V_rows)
            for a in range(n):
                x[a] = x_next[a]
        else:
            block_time = t[i]
            block_angle = theta[i] / const.bryan_factor
            block_rate = np.nan
            anchor_t, anchor_a, block_t, block_a = advance_rate_anchors(
                t[i], theta[i], anchor_t, anchor_a, block_t, block_a
            )
            for a in range(n):
                for b in range(n):
                    F[a, b] = 1.0 if a == b else 0.0
                    Q[a, b] = 0.0
            if reset:  # the first row: the prior's held angle is forgotten in place
                x[ih] = 0.0
                for a in range(n):
                    P[ih, a] = 0.0
                    P[a, ih] = 0.0
                P[ih, ih] = const.held_angle_variance
        if store_full:
            for a in range(n):
                xs_prior[i, a] = x[a]
                for b in range(n):
                    Ps_prior[i, a, b] = P[a, b]
                    Fs[i, a, b] = F[a, b]
                    Qs[i, a, b] = Q[a, b]
        updated[i] = False
        gated[i] = False
        innov[i] = np.nan
        innov_var[i] = np.nan
        if efforts and t[i] >= const.effort_start:  # the loops have settled (cvgnav.ekf_effort_floor)
            effort_updates(
                x, P, theta[i], amp_effort[i], quad_effort[i], const, ix, runs,
                x_innov[i], x_innov_var[i], x_gated[i], H, tmp, Pn, K, HP, row_dT,
            )  # fmt: skip
        R = R_default if math.isnan(table_var[i]) else readout + table_var[i]
        if not math.isnan(table[i]):
            z = gyro[i] - table[i]
            if simple:
                y = z - x[ia]
                S = P[ia, ia] + R
            else:
                y = z - measurement_row(x, th_m[i], table[i], const, ix, H)
                S = quadratic(P, H, H) + R
            gated[i], gate_run = innovation_gate(y, S, const.gate_threshold, gate_run, const.gate_max_consecutive)
            if not gated[i]:
                if simple:
                    # Joseph form with H = e_ia: (I - K H) P (I - K H)^T + K R K^T
                    for a in range(n):
                        K[a] = P[a, ia] / S
                        x[a] += K[a] * y
                    for a in range(n):
                        for b in range(n):
                            tmp[a, b] = P[a, b] - K[a] * P[ia, b]
                    for a in range(n):
                        for b in range(n):
                            P[a, b] = tmp[a, b] - tmp[a, ia] * K[b] + K[a] * R * K[b]
                else:
                    _joseph_update(x, P, H, y, S, R, K, HP, u, nonzero)
                innov[i] = y
                innov_var[i] = S
                updated[i] = True
        still_updated = False
        if still and math.isnan(table[i]):
            y = gyro[i] - stationary_row(x, th_m[i], const, ix, H)
            S = quadratic(P, H, H) + readout
            x_gated[i, 2], runs[2] = innovation_gate(y, S, const.gate_threshold, runs[2], const.gate_max_consecutive)
            if not x_gated[i, 2]:
                _joseph_update(x, P, H, y, S, readout, K, HP, u, nonzero)  # ekf_efforts.scalar_update's numbers
                x_innov_var[i, 2] = S
                x_innov[i, 2] = y
                still_updated = True
        # lock-in flag: the pattern's block-averaged precession (theta / k: the gyro rate, plus any
        # commanded virtual precession, which turns the pattern on a still case) against the lock-in rate
        if t[i] - block_time >= window:
            block_rate = (theta[i] / const.bryan_factor - block_angle) / (t[i] - block_time)
            block_time = t[i]
            block_angle = theta[i] / const.bryan_factor
        cl, sl = x[ic], x[i_s]
        if tcoef:
            cl += x[ix.damping_mismatch_temperature_cos] * row_dT
            sl += x[ix.damping_mismatch_temperature_sin] * row_dT
        lock_rate = margin * math.sqrt(cl * cl + sl * sl) / (2.0 * const.bryan_factor)
        lock[i] = (not math.isnan(block_rate)) and abs(block_rate) < lock_rate
        for a in range(n):
            xs[i, a] = x[a]
            if keep_variance:  # not when a stream's lean output needs none (allocate_outputs)
                Pd[i, a] = P[a, a]
        # the corrected output's variance at the posterior (H there too, for the cross term)
        if simple and not still_updated:
            share = 2.0 * readout / R if updated[i] else 0.0
            out_var[i] = max(P[ia, ia] + readout - share * P[ia, ia], 0.0)
        else:
            _, b_out = output_row(x, gyro[i], th_m[i], const, ix, a_out)
            if still_updated:
                stationary_row(x, th_m[i], const, ix, H)
                out_var[i] = _readout_cross_variance(P, a_out, b_out, H, readout, readout)
            elif updated[i]:
                measurement_row(x, th_m[i], table[i], const, ix, H)
                out_var[i] = _readout_cross_variance(P, a_out, b_out, H, R, readout)
            else:
                out_var[i] = output_row_variance(P, a_out, b_out, H, False, const)
        # the bias rate (cvgnav.navigation_kernel), with the readout noise the row's v_r update shares with theta
        if tcoef:
            rate, rate_var, rate_theta = bias_rate_moments_at(
                x, P, theta[i], theta_var, const, ix, g_rate, row_dT, x_eff
            )
        else:
            rate, rate_var, rate_theta = bias_rate_moments(x, P, theta[i], theta_var, const, ix, g_rate)
        if updated[i] or still_updated:  # K is that update's gain (the efforts' came before it)
            rate_var = max(rate_var + bias_rate_readout_cross(g_rate, rate_theta, K, const), 0.0)
        rates[i] = rate
        rate_vars[i] = rate_var
        if store_full:
            for a in range(n):
                for b in range(n):
                    Ps_post[i, a, b] = P[a, b]
        t_prev = t[i]
        theta_prev = theta[i]
    before = pattern_angle_before(theta, carry)
    still_flag = 1.0 if was_still else 0.0  # no inline control flow among numba's many keywords
    return KernelCarry(
        time=t_prev,
        pattern_angle=theta_prev,
        rate_anchor_time=anchor_t,
        rate_anchor_angle=anchor_a,
        rate_block_time=block_t,
        rate_block_angle=block_a,
        last_step=last_step,
        lock_in_block_time=block_time,
        lock_in_block_angle=block_angle,
        lock_in_block_rate=block_rate,
        gate_run=gate_run,
        amplitude_gate_run=runs[0],
        quadrature_gate_run=runs[1],
        stationary_gate_run=runs[2],
        stationary_previous=still_flag,
        pattern_angle_before=before,
        temperature=held_T,
    )


from cvgnav import ekf_kernel_four  # noqa: E402 (it imports KernelCarry from here)
