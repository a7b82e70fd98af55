"""The four-state loop (cvgnav.ekf_kernel_four) against the general one (ekf_kernel.filter_rows), to the bit."""

from __future__ import annotations

import numpy as np
import pytest

from cvgnav import ekf, ekf_kernel, ekf_kernel_four
from cvgnav.ekf_kernel_io import KernelInputs, allocate_outputs, kernel_inputs
from cvgnav.ekf_process import MAX_TRANSITION_ROWS
from cvgnav.ekf_run import initial_state
from cvgnav.params import SEED_GYRO
from cvgnav.profiles import RateSteps, ReferenceSegments
from cvgnav.simulate import simulate
from cvgnav.units import DEG


def _general(inputs, const, ix, psd, x, P, carry, out, next_t, next_theta):
    """filter_rows in scratch of run_kernel's shapes: the loop every model runs."""
    n = x.shape[0]
    mats = np.empty((ekf_kernel.SCRATCH_MATRICES, n, n))
    vecs = np.empty((ekf_kernel.SCRATCH_VECTORS, n))
    small = np.empty(ekf_kernel.SCRATCH_SCALARS)
    ints = np.empty((2, max(n, MAX_TRANSITION_ROWS)), np.int64)
    return ekf_kernel.filter_rows(
        inputs, const, ix, psd, x, P, carry, False, out, next_t, next_theta, inputs.theta, mats, vecs, small, ints
    )


def _log(seed: int):
    """Rate steps (two in lock-in), reference segments, dropouts, per-row reference sigmas, wild samples."""
    rng = np.random.default_rng(seed)
    log = simulate(
        SEED_GYRO, RateSteps(tuple(r * DEG for r in (90.0, 0.0, 150.0, 0.5, -100.0, 40.0)), 4.0), duration=24.0,
        sample_rate=500.0, reference=ReferenceSegments(((0.0, 6.0), (9.0, 14.0), (17.0, 24.0))), rng=rng,
    )  # fmt: skip
    t = log.time
    keep = ~(((t > 4.0) & (t < 4.4)) | ((t > 15.0) & (t < 15.9)) | ((t > 20.0) & (t < 20.1)))
    keep[rng.choice(t.size, 40, replace=False)] = False  # single missing samples: steps of 2 dt, not bridged
    gyro = log.gyro_angle.copy()
    gyro[rng.choice(np.flatnonzero(np.isfinite(log.table_angle)), 12, replace=False)] += 3.0 * DEG  # gated
    sigma = np.where(rng.random(t.size) < 0.2, rng.uniform(0.0, 0.5 * DEG, t.size), np.nan)
    stationary = (rng.random(t.size) < 0.01).astype(float)  # logged, but no held-angle state in this model
    return kernel_inputs(
        t[keep], gyro[keep], log.measured_pattern_angle[keep], log.table_angle[keep],
        table_sigma=sigma[keep], stationary=stationary[keep],
    )  # fmt: skip


def _chunk(inputs: KernelInputs, a: int, b: int) -> KernelInputs:
    return KernelInputs(*(field[a:b] for field in inputs))


def _run(inputs, model, bounds, loop):
    """Run ``loop`` chunk by chunk (the carry and the rows after each chunk handed on): outputs, x, P, carries."""
    state = initial_state(model)
    x, P, carry = state.x.copy(), state.P.copy(), state.kernel_carry()
    const, ix, psd = model.kernel_constants(), model.state_index(), model.process_psd()
    outs, carries = [], []
    for a, b in zip(bounds[:-1], bounds[1:], strict=True):
        out = allocate_outputs(b - a, model.dim, keep_full=False)
        ahead = (inputs.t[b : b + 20], inputs.theta[b : b + 20])
        carry = loop(_chunk(inputs, a, b), const, ix, psd, x, P, carry, out, *ahead)
        outs.append(out)
        carries.append(tuple(carry))
    return outs, x, P, carries


@pytest.mark.parametrize("seed", [1, 2])
@pytest.mark.parametrize("cuts", [(), (1, 3001, 3002, 7777)])
def test_four_state_loop_gives_the_general_loops_numbers_to_the_bit(seed, cuts):
    inputs = _log(seed)
    model = ekf.EkfModel.from_settings(
        ekf.EkfSettings(), bryan_factor=SEED_GYRO.bryan_factor, readout_noise=SEED_GYRO.readout_noise, theta_origin=0.3
    )
    ix = model.state_index()
    assert ekf_kernel_four.is_four_state(ix, model.dim)
    assert np.count_nonzero(np.diff(inputs.t) > model.kernel_constants().bridge_gap) >= 2, "dropouts to bridge"
    bounds = (0, *cuts, inputs.t.size)

    def four(inputs, const, ix, psd, x, P, carry, out, next_t, next_theta):
        n = x.shape[0]
        mats = np.empty((ekf_kernel.SCRATCH_MATRICES, n, n))
        vecs = np.empty((ekf_kernel.SCRATCH_VECTORS, n))
        small, ints = np.empty(ekf_kernel.SCRATCH_SCALARS), np.empty((2, max(n, MAX_TRANSITION_ROWS)), np.int64)
        return ekf_kernel_four.four_state_rows(
            inputs, const, ix, psd, x, P, carry, out, next_t, next_theta, mats, vecs, small, ints
        )

    fast, x_fast, P_fast, carry_fast = _run(inputs, model, bounds, four)
    slow, x_slow, P_slow, carry_slow = _run(inputs, model, bounds, _general)
    gated = sum(int(np.count_nonzero(out.gated)) for out in slow)
    assert gated >= 10, "the wild samples should be gated"
    assert sum(int(np.count_nonzero(out.lock_in)) for out in slow) > 0, "two steps are in lock-in"
    for a, b in zip(fast, slow, strict=True):
        for name in a._fields:
            np.testing.assert_array_equal(getattr(a, name), getattr(b, name), err_msg=name, strict=True)
    np.testing.assert_array_equal(x_fast, x_slow)
    np.testing.assert_array_equal(P_fast, P_slow)
    np.testing.assert_array_equal(np.array(carry_fast), np.array(carry_slow))


def test_run_kernel_takes_the_four_state_loop_only_for_the_four_state_model():
    settings = ekf.EkfSettings()
    four = ekf.EkfModel.from_settings(settings, bryan_factor=0.3, readout_noise=1e-3)
    assert ekf_kernel_four.is_four_state(four.state_index(), four.dim)
    for extra in (dict(harmonic4=True), dict(estimate_scale_factor_error=True), dict(estimate_pickoff_error=True)):
        model = ekf.EkfModel.from_settings(ekf.EkfSettings(**extra), bryan_factor=0.3, readout_noise=1e-3)
        assert not ekf_kernel_four.is_four_state(model.state_index(), model.dim), extra


def test_four_state_loop_reproduces_filterpy():
    """The lean run (the four-state loop) against filterpy's EKF: states and variances to 1e-12."""
    model = ekf.EkfModel.from_settings(
        ekf.EkfSettings(), bryan_factor=SEED_GYRO.bryan_factor, readout_noise=SEED_GYRO.readout_noise
    )
    inputs = _log(3)
    kw = dict(time=inputs.t, gyro_angle=inputs.gyro, pattern_angle=inputs.theta, table_angle=inputs.table)
    kw["table_sigma"] = np.sqrt(inputs.table_variance)
    fast = ekf.run_filter(model, **kw)
    ref = ekf.run_filter(model, backend="filterpy", **kw)
    assert np.array_equal(fast.updated, ref.updated) and np.array_equal(fast.gated, ref.gated)
    scale = np.maximum(np.abs(ref.x), np.sqrt(ref.variance))
    assert np.max(np.abs(fast.x - ref.x) / scale) < 1e-12
    assert np.max(np.abs(fast.variance - ref.variance) / ref.variance) < 1e-12


def test_bias_integrals_take_the_mean_phase_from_the_end_phase_more_accurately():
    """sin and cos of the mean phase from the end's: 1e-16 at the phases of a day's log, where the mean rounds."""
    from cvgnav.ekf_process import _bias_integrals

    rng = np.random.default_rng(5)
    for scale, direct_at_least in ((1.0, 0.0), (1e5, 1e-13)):
        phi0 = rng.uniform(-scale, scale, 2000)
        phi1 = phi0 + rng.normal(0.0, 0.02, phi0.size)
        dt = 0.002
        got = np.array([_bias_integrals(a, b, dt)[:2] for a, b in zip(phi0, phi1, strict=True)])
        m = (phi0.astype(np.longdouble) + phi1.astype(np.longdouble)) / 2  # exact in extended precision
        h = (phi1.astype(np.longdouble) - phi0.astype(np.longdouble)) / 2
        sinc = np.sin(h) / h
        exact = np.stack([dt * np.sin(m) * sinc, dt * np.cos(m) * sinc], axis=1)
        assert float(np.max(np.abs(got - exact))) < 4e-16 * dt
        mean = 0.5 * (phi0 + phi1)  # the mean phase in double: sin of it is off by up to half its ulp
        direct = np.max(np.abs(np.sin(mean) - np.sin(m)))
        assert float(direct) >= direct_at_least


@pytest.mark.parametrize("settings", [{}, {"harmonic4": True}])
def test_outputs_without_the_state_variances_are_the_same(settings):
    """allocate_outputs(variance=False): neither loop stores the variances, every other output is the same."""
    model = ekf.EkfModel.from_settings(
        ekf.EkfSettings(**settings), bryan_factor=SEED_GYRO.bryan_factor, readout_noise=SEED_GYRO.readout_noise
    )
    inputs = _log(4)
    state = initial_state(model)
    const, ix, psd, empty = model.kernel_constants(), model.state_index(), model.process_psd(), np.empty(0)
    runs = []
    for variance in (True, False):
        out = allocate_outputs(inputs.t.size, model.dim, keep_full=False, variance=variance)
        x, P = state.x.copy(), state.P.copy()
        ekf_kernel.run_kernel(inputs, const, ix, psd, x, P, state.kernel_carry(), False, out, empty, empty)
        runs.append((out, x, P))
    (full, x1, P1), (lean, x2, P2) = runs
    assert lean.variance.shape == (0, model.dim) and full.variance.shape == (inputs.t.size, model.dim)
    for name in full._fields:
        if name != "variance":
            np.testing.assert_array_equal(getattr(full, name), getattr(lean, name), err_msg=name)
    np.testing.assert_array_equal(x1, x2)
    np.testing.assert_array_equal(P1, P2)
