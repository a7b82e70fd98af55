r"""The compiled whole-log loop of the filter: predict, gate, update and the outputs, sample by sample.

:func:`run_kernel` runs the EKF over a chunk of samples in one compiled call:
the prediction of :mod:`cvgnav.ekf_process` (across a dropout the bridge of
:mod:`cvgnav.ekf_bridge`), the measurement, innovation gate and Joseph-form
update of :mod:`cvgnav.ekf_measure` (with short forms for the four-state
measurement H = e_ia, the same numbers to the bit and the old speed), the
corrected angle's variance and the lock-in flag. Its per-step functions are the ones the pure
numpy :func:`~cvgnav.ekf_process.predict` and :func:`~cvgnav.ekf_measure.update`
use or reproduce; the names of both modules are re-exported here.

Lock-in
    A pattern locked to a damping axis (|Omega| < Delta(1/tau)/(2k)) makes the
    gyro stand still. The filter keeps a block-averaged gyro rate over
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

from cvgnav.ekf_bridge import advance_rate_anchors, bridge_transition, is_dropout, rate_after_gap, rate_before_gap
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
from cvgnav.ekf_process import (
    linearize,
    predict,
    process,
    process_jacobian,
    process_noise,
    transition,
    transition_noise,
)

__all__ = [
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
    ),
)
KernelCarry.__doc__ = """The scalars the kernel carries from one sample to the next (SI; NaN before the first).

The fields of :class:`cvgnav.ekf.FilterState` of the same names.
"""


# --- the compiled whole-log kernel -----------------------------------------------
KernelOutputs = namedtuple(
    "KernelOutputs",
    (
        "x",
        "variance",
        "innovation",
        "innovation_variance",
        "lock_in",
        "updated",
        "gated",
        "corrected_angle_variance",
        "P",
        "x_prior",
        "P_prior",
        "F",
        "Q",
    ),
)
KernelOutputs.__doc__ = """The arrays the kernel writes, named as the fields of :class:`cvgnav.ekf.FilterRun`.

x, variance (N, n): posterior states and covariance diagonals; innovation,
innovation_variance (N,): y and S, NaN where not updated; lock_in, updated,
gated (N,) bool; corrected_angle_variance (N,): of the corrected output,
rad^2; P, x_prior, P_prior, F, Q: posterior covariances, priors, transition
and process-noise matrices (N, ...) when the full run is kept, else of length
0 (:data:`FULL_RUN_FIELDS`).
"""
FULL_RUN_FIELDS = ("P", "x_prior", "P_prior", "F", "Q")
"""The fields of :class:`KernelOutputs` filled only when the full run is kept."""


def allocate_outputs(samples: int, dim: int, *, keep_full: bool) -> KernelOutputs:
    """Empty output arrays for :func:`run_kernel`.

    Parameters
    ----------
    samples : int
        N.
    dim : int
        n, the number of states.
    keep_full : bool
        Size the :data:`FULL_RUN_FIELDS` for N samples (else 0).

    Returns
    -------
    KernelOutputs
    """
    full = samples if keep_full else 0
    return KernelOutputs(
        x=np.empty((samples, dim)),
        variance=np.empty((samples, dim)),
        innovation=np.empty(samples),
        innovation_variance=np.empty(samples),
        lock_in=np.empty(samples, dtype=np.bool_),
        updated=np.empty(samples, dtype=np.bool_),
        gated=np.empty(samples, dtype=np.bool_),
        corrected_angle_variance=np.empty(samples),
        P=np.empty((full, dim, dim)),
        x_prior=np.empty((full, dim)),
        P_prior=np.empty((full, dim, dim)),
        F=np.empty((full, dim, dim)),
        Q=np.empty((full, dim, dim)),
    )


@njit(cache=True)
def _joseph_update(x, P, H, y, S, R, tmp, Pn, K, HP, u):
    """Update in place: x += K y, P = (I - K H) P (I - K H)^T + K R K^T, K = P H^T / S.

    Written with the products H P and P H^T so that H = e_ia gives the
    four-state update's numbers to the last bit (``tmp``, ``Pn``: (n, n),
    ``K``, ``HP``, ``u``: (n,) scratch).
    """
    n = x.shape[0]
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
        u[a] = acc
    for a in range(n):
        for b in range(n):
            Pn[a, b] = tmp[a, b] - u[a] * K[b] + K[a] * R * K[b]
    for a in range(n):
        for b in range(n):
            P[a, b] = Pn[a, b]


@njit(cache=True)
def run_kernel(
    t: np.ndarray,
    theta: np.ndarray,
    gyro: np.ndarray,
    table: np.ndarray,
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
    t, theta, gyro, table : ndarray, shape (N,)
        Sample times (s), measured pattern angle, indicated angle and table
        angle (rad, NaN without reference); the measurement is gyro - table.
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
        The output arrays (:func:`allocate_outputs`).
    next_t, next_theta : ndarray, shape (M,)
        Samples after the chunk, s and rad (possibly none), for the rate
        after a dropout that ends near the chunk's end (:mod:`cvgnav.ekf_bridge`).

    Returns
    -------
    KernelCarry
        The scalars after the last sample.
    """
    N = t.shape[0]
    n = x.shape[0]
    F = np.empty((n, n))
    Q = np.empty((n, n))
    G = np.empty(2)
    Pn = np.empty((n, n))
    tmp = np.empty((n, n))
    H = np.empty(n)
    a_out = np.empty(n)
    K = np.empty(n)
    HP = np.empty(n)
    u = np.empty(n)
    R = const.measurement_variance
    readout = const.readout_variance
    window = const.lock_in_window
    margin = const.lock_in_margin
    ia = ix.angle_error
    ic = ix.damping_mismatch_cos
    i_s = ix.damping_mismatch_sin
    # without the measurement-side states H = e_ia and the output is alpha_g - e: the short forms
    simple = ix.scale_factor_error < 0 and ix.pickoff_error_cos < 0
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
    Ps_post, xs_prior, Ps_prior, Fs, Qs = out.P, out.x_prior, out.P_prior, out.F, out.Q
    for i in range(N):
        if not math.isnan(t_prev):
            dt = t[i] - t_prev
            dropout = is_dropout(dt, last_step, const.bridge_gap)
            last_step = dt
            if dropout:
                rate0, lag0 = rate_before_gap(t_prev, theta_prev, anchor_t, anchor_a, block_t, block_a)
                rate1, lag1 = rate_after_gap(i, t, theta, const.bridge_gap, next_t, next_theta)
                xn = bridge_transition(x, dt, theta_prev, theta[i], rate0, lag0, rate1, lag1, const, ix, psd, F, Q, G)
                anchor_t, anchor_a, block_t, block_a = np.nan, np.nan, t[i], theta[i]
            else:
                xn = transition(x, dt, theta_prev, theta[i], const, ix, F, G)
                transition_noise(dt, G, const, ix, psd, Q)
                anchor_t, anchor_a, block_t, block_a = advance_rate_anchors(
                    t[i], theta[i], anchor_t, anchor_a, block_t, block_a
                )
            # P = F P F^T + Q, written out: as a call (ekf_process.sandwich) the kernel ran 30 % slower
            for a in range(n):
                for b in range(n):
                    acc = 0.0
                    for c in range(n):
                        acc += F[a, c] * P[c, b]
                    tmp[a, b] = acc
            for a in range(n):
                for b in range(n):
                    acc = 0.0
                    for c in range(n):
                        acc += tmp[a, c] * F[b, c]
                    Pn[a, b] = acc + Q[a, b]
            for a in range(n):
                x[a] = xn[a]
                for b in range(n):
                    P[a, b] = Pn[a, b]
        else:
            block_time = t[i]
            block_angle = gyro[i]
            block_rate = np.nan
            anchor_t, anchor_a, block_t, block_a = advance_rate_anchors(
                t[i], theta[i], anchor_t, anchor_a, block_t, block_a
            )
            for a in range(n):
                for b in range(n):
                    F[a, b] = 1.0 if a == b else 0.0
                    Q[a, b] = 0.0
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
        if not math.isnan(table[i]):
            z = gyro[i] - table[i]
            if simple:
                y = z - x[ia]
                S = P[ia, ia] + R
            else:
                y = z - measurement_row(x, theta[i], table[i], const, ix, H)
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
                    _joseph_update(x, P, H, y, S, R, tmp, Pn, K, HP, u)
                innov[i] = y
                innov_var[i] = S
                updated[i] = True
        # lock-in flag: block-averaged gyro rate against the estimated lock-in rate
        if t[i] - block_time >= window:
            block_rate = (gyro[i] - block_angle) / (t[i] - block_time)
            block_time = t[i]
            block_angle = gyro[i]
        lock_rate = margin * math.sqrt(x[ic] * x[ic] + x[i_s] * x[i_s]) / (2.0 * const.bryan_factor)
        lock[i] = (not math.isnan(block_rate)) and abs(block_rate) < lock_rate
        for a in range(n):
            xs[i, a] = x[a]
            Pd[i, a] = P[a, a]
        # the corrected output's variance at the posterior (H there too, for the cross term)
        if simple:
            share = 2.0 * readout / R if updated[i] else 0.0
            out_var[i] = max(P[ia, ia] + readout - share * P[ia, ia], 0.0)
        else:
            _, b_out = output_row(x, gyro[i], theta[i], const, ix, a_out)
            if updated[i]:
                measurement_row(x, theta[i], table[i], const, ix, H)
            out_var[i] = output_row_variance(P, a_out, b_out, H, updated[i], const)
        if store_full:
            for a in range(n):
                for b in range(n):
                    Ps_post[i, a, b] = P[a, b]
        t_prev = t[i]
        theta_prev = theta[i]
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
    )
