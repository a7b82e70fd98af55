"""The python reference paths of :func:`cvgnav.ekf_run.run_filter`: filterpy's EKF or pure numpy, sample by sample.

They reproduce the compiled kernel (:func:`cvgnav.ekf_kernel.run_kernel`) to
1e-12 with their own implementations of every step: the prediction
(:func:`cvgnav.ekf_process.predict` or filterpy's ``predict()``), the extra
measurements (:class:`cvgnav.ekf_efforts.ExtraMeasurements`, or
:meth:`cvgnav.filterpy_ekf.GyroErrorEkf.update_extra`), the table update, the
lock-in flag (:class:`cvgnav.ekf_lock_in.LockInMonitor`) and the corrected
angle's variance (:func:`cvgnav.ekf_measure.output_moments`).
"""

from __future__ import annotations

import math

import numpy as np

from cvgnav.ekf_bridge import advance_rate_anchors, is_dropout, rate_after_gap, rate_before_gap
from cvgnav.ekf_efforts import EXTRA_MEASUREMENTS
from cvgnav.ekf_extras import ExtraMeasurements
from cvgnav.ekf_kernel import KernelInputs, predict
from cvgnav.ekf_lock_in import LockInMonitor
from cvgnav.ekf_measure import innovation, innovation_gate, measurement, output_moments, update
from cvgnav.ekf_model import EkfModel
from cvgnav.ekf_pickoff_angle import drift_angle, pattern_angle_before, run_pickoff_angles
from cvgnav.ekf_run import ANCHOR_FIELDS, FilterRun, FilterState, input_fields, row_variances
from cvgnav.ekf_temperature import temperature_step
from cvgnav.navigation_kernel import (
    bias_rate_gradient,
    bias_rate_moments_at,
    bias_rate_readout_cross,
    bias_rate_row_into,
)

__all__ = ["run_python", "extras_runs"]


def extras_runs(state: FilterState) -> list[float]:
    """The gated runs of the extra measurements a state carries, in :data:`EXTRA_MEASUREMENTS` order.

    Parameters
    ----------
    state : FilterState
        The carried state.

    Returns
    -------
    list of float
    """
    return [state.amplitude_gate_run, state.quadrature_gate_run, state.stationary_gate_run]


def _bias_rate(model: EkfModel, x: np.ndarray, P: np.ndarray, theta: float, gain: np.ndarray | None, offset: float):
    """The row's bias rate and its variance (:mod:`cvgnav.navigation_kernel`), the v_r update's share with theta."""
    const, ix = model.kernel_constants(), model.state_index()
    g = np.empty(model.dim)
    if ix.damping_mismatch_temperature_cos >= 0:  # at the row's temperature (cvgnav.ekf_temperature)
        rate, var, rate_theta = bias_rate_moments_at(
            x, P, theta, const.theta_noise**2, const, ix, g, offset, np.empty(model.dim)
        )
    else:
        rate, var = bias_rate_row_into(x, P, theta, const.theta_noise**2, const, ix, g)
        if gain is not None:
            _, rate_theta = bias_rate_gradient(x, theta, const, ix, g)
    if gain is not None:
        var = max(var + bias_rate_readout_cross(g, rate_theta, np.ascontiguousarray(gain, float), const), 0.0)
    return rate, var


def run_python(
    model: EkfModel, inputs: KernelInputs, state: FilterState, backend: str, ahead: tuple[np.ndarray, np.ndarray]
) -> FilterRun:
    """The reference loop: filterpy or pure numpy steps, and the python lock-in flag.

    Parameters
    ----------
    model : EkfModel
        The filter's model.
    inputs : KernelInputs
        The rows (:func:`cvgnav.ekf_kernel.kernel_inputs`), checked.
    state : FilterState
        Where to start.
    backend : {"filterpy", "numpy"}
        :class:`cvgnav.filterpy_ekf.GyroErrorEkf` or the pure numpy steps.
    ahead : (ndarray, ndarray)
        The lookahead times and pattern angles (:func:`cvgnav.ekf_run.run_filter`).

    Returns
    -------
    FilterRun
    """
    t, gyro, theta, table = inputs.t, inputs.gyro, inputs.theta, inputs.table
    N = t.shape[0]
    n = model.dim
    xs = np.empty((N, n))
    Ps = np.empty((N, n, n))
    innov = np.full(N, np.nan)
    innov_var = np.full(N, np.nan)
    extra = np.full((N, 3), np.nan)
    extra_var = np.full((N, 3), np.nan)
    extra_gated = np.zeros((N, 3), dtype=bool)
    updated = np.zeros(N, dtype=bool)
    gated = np.zeros(N, dtype=bool)
    lock = np.zeros(N, dtype=bool)
    rate = np.empty(N)
    rate_var = np.empty(N)
    x, P = state.x.copy(), state.P.copy()
    R_rows = np.where(
        np.isnan(inputs.table_variance), model.measurement_variance, model.readout_noise**2 + inputs.table_variance
    )
    kf = None
    if backend == "filterpy":
        from cvgnav.filterpy_ekf import GyroErrorEkf

        kf = GyroErrorEkf(
            model, x, P, gate_run=state.gate_run, extra_runs=extras_runs(state), temperature=state.temperature
        )
    monitor = LockInMonitor(
        model,
        block_time=state.lock_in_block_time,
        block_angle=state.lock_in_block_angle,
        block_rate=state.lock_in_block_rate,
    )
    extras = ExtraMeasurements(model, state)
    t_prev, theta_prev, gate_run = state.time, state.pattern_angle, state.gate_run
    anchors = (state.rate_anchor_time, state.rate_anchor_angle, state.rate_block_time, state.rate_block_angle)
    last_step = state.last_step
    th_m = run_pickoff_angles(model, t, theta, state)  # the pickoff term's pattern angles
    held, T0 = state.temperature, model.temperature_reference
    step_dT = row_dT = 0.0
    # the loops' efforts from the model's effort_start on (cvgnav.ekf_effort_floor)
    efforts = np.column_stack([inputs.amplitude_effort, inputs.quadrature_effort])
    efforts[t < model.effort_start] = np.nan
    for i in range(N):
        if model.index("damping_mismatch_temperature_cos") >= 0:
            held, step_dT, row_dT = temperature_step(held, float(inputs.temperature[i]), T0)
        reset = extras.starts_segment(inputs.stationary[i])
        if math.isnan(t_prev):
            anchors = advance_rate_anchors(t[i], theta[i], *anchors)
            if reset:
                x, P = extras.forget_held_angle(x, P)
                if kf is not None:
                    kf.x, kf.P = x.copy(), P.copy()
            if kf is not None:
                kf.set_temperature(inputs.temperature[i])
        else:
            u = (t[i] - t_prev, theta_prev, theta[i])
            dropout, last_step = is_dropout(u[0], last_step, model.bridge_gap), u[0]
            if dropout:  # bridged on the rates beside it
                u += rate_before_gap(t_prev, theta_prev, *anchors)
                u += rate_after_gap(i, t, theta, model.bridge_gap, *ahead)
                anchors = (math.nan, math.nan, t[i], theta[i])
            else:
                anchors = advance_rate_anchors(t[i], theta[i], *anchors)
            if kf is not None:
                kf.predict(u, temperature=inputs.temperature[i])
                if reset:
                    kf.x, kf.P = extras.forget_held_angle(kf.x, kf.P)
            else:
                th0, th1 = (drift_angle(a, x, model.state_index()) for a in u[1:3])  # the pickoff's error removed
                x, P = predict(
                    x, P, dt=u[0], theta0=th0, theta1=th1, model=model, edges=u[3:] or None, temperature=step_dT
                )
                if reset:
                    x, P = extras.forget_held_angle(x, P)
        if kf is not None:
            kf.pattern_angle, kf.pickoff_angle = theta[i], th_m[i]
            for j, z in enumerate(efforts[i]):
                if extras.uses(j, z):
                    extra[i, j], extra_var[i, j], extra_gated[i, j] = kf.update_extra(EXTRA_MEASUREMENTS[j], z)
        else:
            for j, z in enumerate(efforts[i]):
                if extras.uses(j, z):
                    x, P, extra[i, j], extra_var[i, j], extra_gated[i, j] = extras.update(j, x, P, z, theta[i], row_dT)
        z = gyro[i] - table[i]
        sample = {"pattern_angle": th_m[i], "table_angle": table[i]}
        if kf is not None and np.isfinite(z):
            kf.update(z, table_angle=table[i], R=None if np.isnan(inputs.table_variance[i]) else R_rows[i])
            gated[i], updated[i] = kf.gated, not kf.gated
            if updated[i]:
                innov[i], innov_var[i] = float(kf.y[0]), float(kf.S[0, 0])
        elif np.isfinite(z):
            y, S = innovation(x, P, z, model, **sample, measurement_variance=R_rows[i])
            gated[i], gate_run = innovation_gate(y, S, model.gate_threshold, gate_run, model.gate_max_consecutive)
            if not gated[i]:
                gain = P @ measurement(model, x, **sample)[1] / S  # K, for the bias rate's readout share
                x, P, innov[i], innov_var[i] = update(x, P, z, model, **sample, measurement_variance=R_rows[i])
                updated[i] = True
        if extras.uses(2, inputs.stationary[i]) and not np.isfinite(table[i]):
            if kf is not None:
                extra[i, 2], extra_var[i, 2], extra_gated[i, 2] = kf.update_extra("stationary", gyro[i])
            else:
                x, P, extra[i, 2], extra_var[i, 2], extra_gated[i, 2] = extras.update(2, x, P, gyro[i], th_m[i])
                gain = extras.gain
        if kf is not None:
            x, P = kf.x.copy(), kf.P.copy()
            gain = kf.K[:, 0].copy()
        used = updated[i] or np.isfinite(extra[i, 2])
        rate[i], rate_var[i] = _bias_rate(model, x, P, theta[i], gain if used else None, row_dT)
        lock[i] = monitor.flag(t[i], theta[i] / model.bryan_factor, x, row_dT)  # the pattern's precession
        xs[i] = x
        Ps[i] = P
        t_prev, theta_prev = t[i], theta[i]
    runs = kf.extra_runs if kf is not None else extras.runs
    final = FilterState(
        x=x,
        P=P,
        time=float(t_prev),
        pattern_angle=float(theta_prev),
        **dict(zip(ANCHOR_FIELDS, map(float, anchors), strict=True)),
        last_step=float(last_step),
        lock_in_block_time=float(monitor.block_time),
        lock_in_block_angle=float(monitor.block_angle),
        lock_in_block_rate=float(monitor.block_rate),
        gate_run=float(kf.gate_run if kf is not None else gate_run),
        amplitude_gate_run=float(runs[0]),
        quadrature_gate_run=float(runs[1]),
        stationary_gate_run=float(runs[2]),
        stationary_previous=extras.previous,
        pattern_angle_before=float(pattern_angle_before(theta, state.kernel_carry())),
        temperature=float(kf.temperature if kf is not None else held),
    )
    still_updated = np.isfinite(extra[:, 2])
    _, output_variance = output_moments(
        model,
        xs,
        Ps,
        gyro_angle=gyro,
        pattern_angle=th_m,
        table_angle=table,
        updated=updated,
        **row_variances(model, inputs.table_variance, still_updated),
    )
    return FilterRun(
        **input_fields(inputs),
        x=xs,
        variance=np.einsum("nii->ni", Ps).copy(),
        corrected_angle_variance=output_variance,
        innovation=innov,
        innovation_variance=innov_var,
        updated=updated,
        lock_in=lock,
        gated=gated,
        model=model,
        final_state=final,
        P=Ps,
        extra_innovation=extra,
        extra_innovation_variance=extra_var,
        extra_gated=extra_gated,
        bias_rate=rate,
        bias_rate_variance=rate_var,
        pickoff_angle=th_m,
    )
