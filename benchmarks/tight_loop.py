"""The kernel's limit: the four-state filter written as one tight loop, for ``bench_ekf.py`` (issue 13).

The same mathematics as :func:`cvgnav.ekf_kernel.run_kernel` on the four-state model (angle error,
Delta(1/tau) cos and sin, drift; H = e_ia) for a log without dropouts, in the same order of operations, but
with n = 4 known when compiled, the state and covariance in local arrays and nothing the log does not need:
no rate anchors for dropouts, no optional states, no structure found at run time. What the kernel costs
above it is the price of its generality. It also checks the kernel: both give the same numbers.

Since the kernel runs the four-state model in a loop of its own (``cvgnav.ekf_kernel_four``, which also
takes the row's bias-rate sine and cosine from the transition's, a sincos a row fewer than here), the
kernel meets this limit; ``bench_ekf.py`` prints the general loop beside it.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

from cvgnav.ekf_measure import innovation_gate
from cvgnav.ekf_process import _bias_integrals


@njit(cache=True, nogil=True)
def four_state_loop(t, theta, gyro, table, x0, P0, const, psd, xs, Pd, innov, innov_var, out_var, rate, rate_var, lock):
    """Filter the rows (no dropouts, reference variance the model's); the outputs are written in place."""
    x = x0.copy()
    P = P0.copy()
    f = np.empty(4)
    T = np.empty(4)
    V = np.empty(4)
    K = np.empty(4)
    tmp = np.empty((4, 4))
    k = const.bryan_factor
    origin = const.theta_origin
    R = const.measurement_variance
    readout = const.readout_variance
    sig2 = const.theta_noise * const.theta_noise
    w = -0.5 / k
    run = 0.0
    t_prev = theta_prev = np.nan
    block_time = block_angle = block_rate = np.nan
    for i in range(t.shape[0]):
        if not math.isnan(t_prev):
            dt = t[i] - t_prev
            a0 = origin + 1.0 * (theta_prev - origin)
            a1 = origin + 1.0 * (theta[i] - origin)
            Is, Ic, dIs_dm, dIs_dh, dIc_dm, dIc_dh = _bias_integrals(2.0 * a0, 2.0 * a1, dt)
            c, s = x[1], x[2]
            bias = c * Is - s * Ic
            d_dm = c * dIs_dm - s * dIc_dm
            d_dh = c * dIs_dh - s * dIc_dh
            gs = w * (d_dm * 1.0 - d_dh * 1.0) + w * (d_dm * 1.0 + d_dh * 1.0)
            f[0], f[1], f[2], f[3] = 1.0, w * Is, -w * Ic, dt
            x[0] = x[0] + w * bias + x[3] * dt
            q0 = psd[0] * dt + sig2 * gs * gs
            for b in range(4):  # P = F P F^T + Q, F the identity but in row 0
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
                P[0, b] = T[b]
                P[b, 0] = V[b]
            acc = 0.0
            for c_ in range(4):
                acc += T[c_] * f[c_]
            P[0, 0] = acc + q0
        else:
            block_time = t[i]
            block_angle = theta[i] / k
        updated = False
        innov[i] = np.nan
        innov_var[i] = np.nan
        if not math.isnan(table[i]):
            y = gyro[i] - table[i] - x[0]
            S = P[0, 0] + R
            gated, run = innovation_gate(y, S, const.gate_threshold, run, const.gate_max_consecutive)
            if not gated:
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
                updated = True
        if t[i] - block_time >= const.lock_in_window:
            block_rate = (theta[i] / k - block_angle) / (t[i] - block_time)
            block_time = t[i]
            block_angle = theta[i] / k
        lock_rate = const.lock_in_margin * math.sqrt(x[1] * x[1] + x[2] * x[2]) / (2.0 * k)
        lock[i] = (not math.isnan(block_rate)) and abs(block_rate) < lock_rate
        for a in range(4):
            xs[i, a] = x[a]
            Pd[i, a] = P[a, a]
        share = 2.0 * readout / R if updated else 0.0
        out_var[i] = max(P[0, 0] + readout - share * P[0, 0], 0.0)
        a = origin + 1.0 * (theta[i] - origin)
        s2 = math.sin(2.0 * a)
        c2 = math.cos(2.0 * a)
        g1, g2 = w * s2, -w * c2
        rate[i] = w * (x[1] * s2 - x[2] * c2) + x[3]
        rate_theta = w * (2.0 * (x[1] * c2 + x[2] * s2)) * 1.0
        var = 0.0
        for j, gj in ((1, g1), (2, g2), (3, 1.0)):
            if gj != 0.0:
                var += gj * (P[j, 0] * 0.0 + P[j, 1] * g1 + P[j, 2] * g2 + P[j, 3] * 1.0)
        var = max(var + rate_theta * rate_theta * sig2, 0.0)
        if updated:
            cross = 0.0 * K[0] + g1 * K[1] + g2 * K[2] + 1.0 * K[3]
            var = max(var + -2.0 * k * readout * rate_theta * cross, 0.0)
        rate_var[i] = var
        t_prev = t[i]
        theta_prev = theta[i]
    return x, P


def run_four_state(model, inputs, state) -> dict:
    """:func:`four_state_loop` on ``inputs`` (:class:`cvgnav.ekf_kernel.KernelInputs`) from ``state``: its outputs."""
    n = inputs.t.size
    out = dict(
        x=np.empty((n, 4)), variance=np.empty((n, 4)), innovation=np.empty(n), innovation_variance=np.empty(n),
        corrected_angle_variance=np.empty(n), bias_rate=np.empty(n), bias_rate_variance=np.empty(n),
        lock_in=np.empty(n, bool),
    )  # fmt: skip
    four_state_loop(
        inputs.t, inputs.theta, inputs.gyro, inputs.table, state.x, state.P, model.kernel_constants(),
        model.process_psd(), *out.values(),
    )  # fmt: skip
    return out
