"""The kernel's loop for the four-state model, the states' positions known when compiled (issue 13).

The default model of a log with a turntable reference and no extra column is
the four-state one: angle error e, the damping-mismatch phasor (c, s) and
the drift D (positions 0 to 3, :mod:`cvgnav.ekf_states`), measured through
H = e_ia. :func:`four_state_rows` is :func:`cvgnav.ekf_kernel.filter_rows`
for that model, written with those positions as constants: F differs from
the identity in row 0 only and is kept as that row; the prediction, the
Joseph update and the bias rate's gradient are the general loop's sums with
their zero terms written out, in the same order, so that the numbers are the
general loop's to the last bit (``tests/test_kernel_four.py`` compares them
on logs with dropouts, gated rows, per-row reference sigmas and chunks).
A dropout is bridged by the general helpers (:mod:`cvgnav.ekf_bridge`).
The sine and cosine of a step's end phase 2 theta_1, which the transition
takes its mean phase's from (:func:`cvgnav.ekf_process._bias_integrals_at_end`),
serve that row's bias rate too: two sine-cosine pairs a row, one of a large angle.

The general loop finds the model's structure at run time, row by row, and
runs its sums over n; on the 24 h benchmark log this loop takes 0.5x its
time (215 ns a row against 109, the machine otherwise idle).
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

from cvgnav.ekf_bridge import advance_rate_anchors, bridge_transition_into, is_dropout, rate_after_gap, rate_before_gap
from cvgnav.ekf_kernel import WITHOUT_REFERENCE_COUNTING, KernelCarry  # ekf_kernel imports this module last
from cvgnav.ekf_kernel_io import KernelInputs, KernelOutputs
from cvgnav.ekf_measure import innovation_gate
from cvgnav.ekf_model import KernelConstants, StateIndex
from cvgnav.ekf_pickoff_angle import pattern_angle_before
from cvgnav.ekf_process import MAX_TRANSITION_ROWS, _bias_integrals_at_end, predict_covariance, transition_rows

__all__ = ["is_four_state", "four_state_rows"]


@njit(cache=True)
def is_four_state(ix: StateIndex, n: int) -> bool:
    """Whether the model is the four-state one, in the positions :func:`four_state_rows` is written for.

    Parameters
    ----------
    ix : StateIndex
        :meth:`cvgnav.ekf_model.EkfModel.state_index`.
    n : int
        The number of states.

    Returns
    -------
    bool
        n = 4 with (e, c, s, D) at 0 to 3: then no other state is present.
    """
    return (
        n == 4
        and ix.angle_error == 0
        and ix.damping_mismatch_cos == 1
        and ix.damping_mismatch_sin == 2
        and (ix.drift == 3)
    )


@njit(cache=True, nogil=True, **WITHOUT_REFERENCE_COUNTING)
def four_state_rows(
    inputs: KernelInputs,
    const: KernelConstants,
    ix: StateIndex,
    psd: np.ndarray,
    x: np.ndarray,
    P: np.ndarray,
    carry: KernelCarry,
    out: KernelOutputs,
    next_t: np.ndarray,
    next_theta: np.ndarray,
    mats: np.ndarray,
    vecs: np.ndarray,
    small: np.ndarray,
    ints: np.ndarray,
) -> KernelCarry:
    """:func:`cvgnav.ekf_kernel.filter_rows` for the four-state model (:func:`is_four_state`), without the full run.

    Parameters
    ----------
    inputs, const, ix, psd, x, P, carry, out, next_t, next_theta
        As in :func:`cvgnav.ekf_kernel.run_kernel` (``out``'s full-run fields are not written).
    mats, vecs, small, ints
        Scratch as in :func:`cvgnav.ekf_kernel.filter_rows`, overwritten.

    Returns
    -------
    KernelCarry
        As in :func:`cvgnav.ekf_kernel.run_kernel`.
    """
    t, theta, gyro, table = inputs.t, inputs.theta, inputs.gyro, inputs.table
    table_var, stationary = inputs.table_variance, inputs.stationary
    N = t.shape[0]
    F, Q, tmp, bridge_work = mats[0], mats[1], mats[3], mats[4:8]
    K, x_next, x_step, f = vecs[2], vecs[6], vecs[8], vecs[7]
    m = MAX_TRANSITION_ROWS
    T_rows, V_rows = vecs[9 : 9 + m], vecs[9 + m : 9 + 2 * m]
    T, V = T_rows[0], V_rows[0]
    G = small[0:2]
    rows = ints[1]
    count = transition_rows(ix, rows)
    k = const.bryan_factor
    origin = const.theta_origin
    theta_var = const.theta_noise * const.theta_noise
    R_default = const.measurement_variance
    readout = const.readout_variance
    window = const.lock_in_window
    margin = const.lock_in_margin
    w = -0.5 / k
    t_prev = carry.time
    theta_prev = carry.pattern_angle
    anchor_t, anchor_a = carry.rate_anchor_time, carry.rate_anchor_angle
    block_t, block_a = carry.rate_block_time, carry.rate_block_angle
    last_step = carry.last_step
    block_time = carry.lock_in_block_time
    block_angle = carry.lock_in_block_angle
    block_rate = carry.lock_in_block_rate
    gate_run = carry.gate_run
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
    rates, rate_vars = out.bias_rate, out.bias_rate_variance
    keep_variance = Pd.shape[0] > 0
    s_end = c_end = 0.0
    for i in range(N):
        end_known = False
        if not math.isnan(t_prev):
            dt = t[i] - t_prev
            dropout = is_dropout(dt, last_step, const.bridge_gap)
            last_step = dt
            if dropout:  # the general bridge, then P = F P F^T + Q on F's rows
                rate0, lag0 = rate_before_gap(t_prev, theta_prev, anchor_t, anchor_a, block_t, block_a)
                rate1, lag1 = rate_after_gap(i, t, theta, const.bridge_gap, next_t, next_theta)
                bridge_transition_into(
                    x, dt, theta_prev, theta[i], rate0, lag0, rate1, lag1, const, ix, psd, F, Q, G, x_next,
                    bridge_work, x_step,
                )  # fmt: skip
                anchor_t, anchor_a, block_t, block_a = np.nan, np.nan, t[i], theta[i]
                predict_covariance(F, P, Q, rows, count, T_rows, V_rows)
                for a in range(4):
                    x[a] = x_next[a]
            else:
                # ekf_process.transition_into, transition_noise and predict_covariance with F's row 0 as f
                a0 = origin + 1.0 * (theta_prev - origin)
                a1 = origin + 1.0 * (theta[i] - origin)
                # sin and cos of 2 a1 serve the row's bias rate too (the same argument, bit for bit)
                s_end, c_end = math.sin(2.0 * a1), math.cos(2.0 * a1)
                end_known = True
                Is, Ic, dIs_dm, dIs_dh, dIc_dm, dIc_dh = _bias_integrals_at_end(2.0 * a0, 2.0 * a1, s_end, c_end, dt)
                c, s = x[1], x[2]
                bias = c * Is - s * Ic
                d_dm = c * dIs_dm - s * dIc_dm
                d_dh = c * dIs_dh - s * dIc_dh
                gs = w * (d_dm * 1.0 - d_dh * 1.0) + w * (d_dm * 1.0 + d_dh * 1.0)
                f[0], f[1], f[2], f[3] = 1.0, w * Is, -w * Ic, dt
                x[0] = x[0] + w * bias + x[3] * dt
                for b in range(4):
                    acc = 0.0
                    for c_ in range(4):
                        acc += f[c_] * P[c_, b]
                    T[b] = acc
                    acc = 0.0
                    for c_ in range(4):
                        acc += P[b, c_] * f[c_]
                    V[b] = acc
                for b in range(1, 4):
                    P[b, b] += psd[b] * dt
                    P[0, b] = T[b] + 0.0
                    P[b, 0] = V[b] + 0.0
                acc = 0.0
                for c_ in range(4):
                    acc += T[c_] * f[c_]
                P[0, 0] = acc + (psd[0] * dt + theta_var * gs * gs)
                anchor_t, anchor_a, block_t, block_a = advance_rate_anchors(
                    t[i], theta[i], anchor_t, anchor_a, block_t, block_a
                )
        else:
            block_time = t[i]
            block_angle = theta[i] / k
            block_rate = np.nan
            anchor_t, anchor_a, block_t, block_a = advance_rate_anchors(
                t[i], theta[i], anchor_t, anchor_a, block_t, block_a
            )
        updated[i] = False
        gated[i] = False
        innov[i] = np.nan
        innov_var[i] = np.nan
        R = R_default if math.isnan(table_var[i]) else readout + table_var[i]
        if not math.isnan(table[i]):
            y = gyro[i] - table[i] - x[0]
            S = P[0, 0] + R
            gated[i], gate_run = innovation_gate(y, S, const.gate_threshold, gate_run, const.gate_max_consecutive)
            if not gated[i]:  # Joseph form with H = e_0
                for a in range(4):
                    K[a] = P[a, 0] / S
                    x[a] += K[a] * y
                for a in range(4):
                    for b in range(4):
                        tmp[a, b] = P[a, b] - K[a] * P[0, b]
                for a in range(4):
                    for b in range(4):
                        P[a, b] = tmp[a, b] - tmp[a, 0] * K[b] + K[a] * R * K[b]
                innov[i] = y
                innov_var[i] = S
                updated[i] = True
        if t[i] - block_time >= window:
            block_rate = (theta[i] / k - block_angle) / (t[i] - block_time)
            block_time = t[i]
            block_angle = theta[i] / k
        lock_rate = margin * math.sqrt(x[1] * x[1] + x[2] * x[2]) / (2.0 * k)
        lock[i] = (not math.isnan(block_rate)) and abs(block_rate) < lock_rate
        for a in range(4):
            xs[i, a] = x[a]
            if keep_variance:  # not when a stream's lean output needs none (allocate_outputs)
                Pd[i, a] = P[a, a]
        share = 2.0 * readout / R if updated[i] else 0.0
        out_var[i] = max(P[0, 0] + readout - share * P[0, 0], 0.0)
        # navigation_kernel.bias_rate_moments with g = (0, w sin 2a, -w cos 2a, 1)
        if end_known:
            s2, c2 = s_end, c_end
        else:
            a = origin + 1.0 * (theta[i] - origin)
            s2 = math.sin(2.0 * a)
            c2 = math.cos(2.0 * a)
        g1, g2 = w * s2, -w * c2
        rate = w * (x[1] * s2 - x[2] * c2) + x[3]
        rate_theta = w * (2.0 * (x[1] * c2 + x[2] * s2)) * 1.0
        var = 0.0
        if g1 != 0.0:
            var += g1 * (0.0 + P[1, 0] * 0.0 + P[1, 1] * g1 + P[1, 2] * g2 + P[1, 3] * 1.0)
        if g2 != 0.0:
            var += g2 * (0.0 + P[2, 0] * 0.0 + P[2, 1] * g1 + P[2, 2] * g2 + P[2, 3] * 1.0)
        var += 1.0 * (0.0 + P[3, 0] * 0.0 + P[3, 1] * g1 + P[3, 2] * g2 + P[3, 3] * 1.0)
        var = max(var + rate_theta * rate_theta * theta_var, 0.0)
        if updated[i]:
            cross = 0.0 + 0.0 * K[0] + g1 * K[1] + g2 * K[2] + 1.0 * K[3]
            var = max(var + -2.0 * k * readout * rate_theta * cross, 0.0)
        rates[i] = rate
        rate_vars[i] = var
        t_prev = t[i]
        theta_prev = theta[i]
    was_still = stationary[N - 1] == 1.0 if N > 0 else carry.stationary_previous == 1.0  # filter_rows' was_still
    still_flag = 1.0 if was_still else 0.0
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
        amplitude_gate_run=carry.amplitude_gate_run,
        quadrature_gate_run=carry.quadrature_gate_run,
        stationary_gate_run=carry.stationary_gate_run,
        stationary_previous=still_flag,
        pattern_angle_before=pattern_angle_before(theta, carry),
        temperature=carry.temperature,
    )
