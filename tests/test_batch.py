"""Tests of cvgnav.batch: the thesis's method against its own definition, lsq against the simulator's truth."""

from __future__ import annotations

import json
import math

import numpy as np
import pytest
from scipy import stats
from scipy.optimize import least_squares

from cvgnav import batch
from cvgnav.errors import InputError
from cvgnav.logio import TurntableLog
from cvgnav.params import SEED_GYRO
from cvgnav.profiles import ConstantRate, RateSteps, ReferenceSegments, SineRate
from cvgnav.simulate import simulate
from cvgnav.units import DEG, DEG_PER_H

SWEEP_RATES_DEG_S = (30, 45, 60, 90, 120, 180, 270, 360, 540, 720)
FS = 500.0


def sim_log(params=SEED_GYRO, profile=None, *, seed=1, duration=60.0, **kwargs) -> TurntableLog:
    result = simulate(
        params,
        profile or ConstantRate(180 * DEG),
        duration=duration,
        sample_rate=FS,
        rng=np.random.default_rng(seed),
        **kwargs,
    )
    return TurntableLog.from_simulation(result)


@pytest.fixture(scope="module")
def thesis_run():
    log = sim_log(seed=11)
    return log, batch.correct_thesis(log)


# --------------------------------------------------------------------------
# thesis method: step 2, the line
# --------------------------------------------------------------------------
def test_line_is_numpy_least_squares_to_1e12(thesis_run):
    log, _ = thesis_run
    z = log.gyro_angle
    dt = 1.0 / FS
    i = np.arange(1, z.size + 1)  # the thesis's i = 1..length(z)
    design = np.column_stack([dt * i, np.ones(z.size)])
    (a_ref, b_ref), *_ = np.linalg.lstsq(design, z, rcond=None)
    fit = batch.fit_line(dt * i, z)
    assert fit.slope == pytest.approx(a_ref, rel=1e-12)
    assert fit.intercept == pytest.approx(b_ref, rel=1e-12, abs=1e-12 * abs(z).max())
    np.testing.assert_allclose(fit(dt * i), design @ [a_ref, b_ref], rtol=0, atol=1e-12 * abs(z).max())


def test_line_residual_does_not_depend_on_the_time_origin(thesis_run):
    # Matlab's xdata = i*dt (i from 1); the log's time starts at 0: same err, b shifted by a*dt
    log, result = thesis_run
    t = log.time
    shifted = batch.fit_line(t + 1.0 / FS, log.gyro_angle)
    assert shifted.slope == pytest.approx(result.line_fit.slope, rel=1e-12)
    assert shifted.intercept == pytest.approx(result.line_fit.intercept - result.line_fit.slope / FS, abs=1e-9)
    np.testing.assert_allclose(log.gyro_angle - shifted(t + 1.0 / FS), result.error, atol=1e-9)


# --------------------------------------------------------------------------
# thesis method: step 4, the sinusoid is the least-squares optimum
# --------------------------------------------------------------------------
def _sin_cost(t, err, x):
    return 0.5 * float(np.sum((x[0] * np.sin(x[1] * t + x[2]) - err) ** 2))


def _profile_cost(t, err, w):
    """Least cost over (A, phi) at fixed w (a linear problem)."""
    basis = np.column_stack([np.sin(w * t), np.cos(w * t)])
    coef, *_ = np.linalg.lstsq(basis, err, rcond=None)
    return 0.5 * float(np.sum((basis @ coef - err) ** 2))


def _relative_gradient(t, err, fit):
    """|J^T r| per parameter over |J_j| |r|: zero at a stationary point."""
    a, w, phi = fit.amplitude, fit.angular_frequency, fit.phase
    tc = t - 0.5 * (t[0] + t[-1])  # gradient w.r.t. the centred-time parameters, well scaled
    arg = w * t + phi
    r = a * np.sin(arg) - err
    jac = np.column_stack([np.sin(arg), a * tc * np.cos(arg), a * np.cos(arg)])
    return np.abs(jac.T @ r) / (np.linalg.norm(jac, axis=0) * np.linalg.norm(r))


def test_sinusoid_has_zero_gradient(thesis_run):
    log, result = thesis_run
    g = _relative_gradient(log.time, result.error, result.sinusoid_fit)
    assert result.sinusoid_fit.converged
    assert np.all(g < 1e-9), g
    # the spectral start alone is not stationary: the iteration did the work
    start = batch.SinusoidFit(*result.sinusoid_fit.start, np.eye(3), 0.0, result.sinusoid_fit.start, True, 0)
    assert _relative_gradient(log.time, result.error, start).max() > 1e-6


def test_no_better_sinusoid_from_perturbed_starts(thesis_run):
    log, result = thesis_run
    t, err = log.time, result.error
    fit = result.sinusoid_fit
    best = fit.cost
    assert best == pytest.approx(_sin_cost(t, err, (fit.amplitude, fit.angular_frequency, fit.phase)), rel=1e-12)
    rng = np.random.default_rng(5)
    bin_w = 2 * math.pi / (t[-1] - t[0])
    for _ in range(12):
        x0 = (
            fit.amplitude * rng.uniform(0.5, 1.5),
            fit.angular_frequency + bin_w * rng.uniform(-0.5, 0.5),
            fit.phase + rng.uniform(-1.0, 1.0),
        )
        other = least_squares(
            lambda x: x[0] * np.sin(x[1] * t + x[2]) - err, x0, method="trf", xtol=1e-14, ftol=1e-14, gtol=1e-14
        )
        assert other.cost >= best * (1 - 1e-12)
    # and no frequency on a fine grid (A, phi optimal at each) does better
    grid = fit.angular_frequency + bin_w * np.linspace(-3, 3, 121)
    assert min(_profile_cost(t, err, w) for w in grid) >= best * (1 - 1e-12)


@pytest.fixture(scope="module")
def sweep():
    rows = {}
    for i, rate in enumerate(SWEEP_RATES_DEG_S):
        noisy = sim_log(profile=ConstantRate(rate * DEG), seed=100 + i)
        clean = sim_log(SEED_GYRO.replace(readout_noise=0.0), ConstantRate(rate * DEG), seed=0)
        rows[rate] = (noisy, batch.correct_thesis(noisy), clean, batch.correct_thesis(clean))
    return rows


@pytest.mark.parametrize("rate", SWEEP_RATES_DEG_S)
def test_sinusoid_converges_from_its_own_start_at_every_sweep_rate(sweep, rate):
    noisy, result, clean, clean_result = sweep[rate]
    for log, res in ((noisy, result), (clean, clean_result)):
        fit = res.sinusoid_fit
        assert fit.converged
        assert np.all(_relative_gradient(log.time, res.error, fit) < 1e-8)
        # the global optimum in frequency: nothing better from 0.5 to 2 times the fitted frequency
        grid = fit.angular_frequency * np.linspace(0.5, 2.0, 301)
        assert min(_profile_cost(log.time, res.error, w) for w in grid) >= fit.cost * (1 - 1e-12)
    assert not result.warnings


@pytest.mark.parametrize("rate", SWEEP_RATES_DEG_S)
def test_sequential_bias_is_the_line_absorbing_the_sinusoid(sweep, rate):
    # The noise-free fitted amplitude differs from the closed form Delta(1/tau)/(4 k^2 Omega) because the
    # line of step 2 takes the sinusoid's projection on [1, t]; running the thesis method on the closed-form
    # error itself predicts that bias up to second order in (lock-in rate / Omega), which the first-order
    # closed form leaves out.
    _, _, clean, res = sweep[rate]
    omega = rate * DEG
    amp = SEED_GYRO.error_amplitude(omega)
    k = SEED_GYRO.bryan_factor
    e = -amp * np.cos(2 * (-k * omega * clean.time - SEED_GYRO.theta_tau))
    predicted = batch.thesis_fit(clean.time, e, bryan_factor=k).sinusoid_fit.amplitude
    second_order = (SEED_GYRO.lock_in_rate / omega) ** 2
    assert abs(res.sinusoid_fit.amplitude - predicted) / amp < second_order
    assert abs(res.sinusoid_fit.amplitude / amp - 1) < 0.01  # under 1 % on 60 s records from 30 deg/s up


def test_thesis_recovers_synthetic_sinusoid_and_figure_of_merit_closed_form():
    rng = np.random.default_rng(2)
    t = np.arange(1, 30001) / FS
    amp, w, phi, sigma = 0.007, 2.3763, -0.1484, 0.0015
    z = 3.1 * t + 0.2 + amp * np.sin(w * t + phi) + sigma * rng.standard_normal(t.size)
    res = batch.thesis_fit(t, z)
    fit = res.sinusoid_fit
    sa, sw, sp = fit.sigmas
    assert abs(fit.amplitude - amp) < 4 * sa
    assert abs(fit.angular_frequency - w) < 4 * sw
    assert abs(fit.phase - phi) < 4 * sp
    # std(err)/std(err1) = sqrt(A^2/2 + sigma^2)/sigma for a sinusoid in white noise
    expected = math.sqrt(amp**2 / 2 + sigma**2) / sigma
    assert res.figure_of_merit == pytest.approx(expected, rel=4 / math.sqrt(t.size))
    np.testing.assert_allclose(res.corrected, z - res.approximation)
    np.testing.assert_allclose(res.residual, res.error - res.approximation)


def test_thesis_sigmas_are_calibrated():
    # Jacobian sigmas of (A, w, phi) against the scatter of 40 seeded records
    t = np.arange(1, 5001) / FS
    truth = np.array([0.007, 2.3763, -0.1484])
    rng = np.random.default_rng(7)
    z2 = []
    for _ in range(40):
        err = truth[0] * np.sin(truth[1] * t + truth[2]) + 0.002 * rng.standard_normal(t.size)
        fit = batch.fit_sinusoid(t, err)
        z2.append(((np.array([fit.amplitude, fit.angular_frequency, fit.phase]) - truth) / fit.sigmas) ** 2)
    total = np.sum(z2, axis=0)
    lo, hi = stats.chi2.ppf([0.001, 0.999], 40)
    assert np.all((total > lo) & (total < hi)), total


@pytest.mark.parametrize("rate_deg_s, theta0", [(180.0, 0.0), (-180.0, 0.0), (180.0, 0.7), (-150.0, -1.1)])
def test_thesis_sinusoid_gives_damping_mismatch_and_axis(rate_deg_s, theta0):
    log = sim_log(profile=ConstantRate(rate_deg_s * DEG), seed=21, theta0=theta0)
    res = batch.correct_thesis(log)
    p = SEED_GYRO
    assert abs(res.damping_mismatch - p.damping_mismatch) < 3 * res.damping_mismatch_sigma
    assert abs(res.theta_tau - p.theta_tau) < 3 * res.theta_tau_sigma
    assert -math.pi / 2 <= res.theta_tau < math.pi / 2


def test_readout_noise_lands_on_the_thesis_figure_of_merit():
    clean = batch.correct_thesis(sim_log(SEED_GYRO.replace(readout_noise=0.0), seed=0))
    s, r = np.std(clean.error, ddof=1), np.std(clean.residual, ddof=1)
    sigma = batch.noise_for_figure_of_merit(s, r, 3.7902)
    # the pure-sinusoid closed form behind params.THESIS_LIKE_READOUT_NOISE_DEG
    closed = SEED_GYRO.error_amplitude(180 * DEG) / math.sqrt(2 * (3.7902**2 - 1))
    assert sigma == pytest.approx(closed, rel=2e-3)
    noisy = batch.correct_thesis(sim_log(SEED_GYRO.replace(readout_noise=sigma), seed=3))
    # sampling scatter of a ratio of two standard deviations over 30001 samples is ~0.5 %
    assert noisy.figure_of_merit == pytest.approx(3.7902, rel=0.015)
    with pytest.raises(InputError, match="below"):
        batch.noise_for_figure_of_merit(1.0, 0.5, 3.79)


def test_thesis_warns_on_varying_rate_but_still_runs():
    log = sim_log(profile=SineRate(150 * DEG, 80 * DEG, 20.0), seed=4)
    res = batch.correct_thesis(log)
    assert any("constant table rate" in w for w in res.warnings)
    assert np.isfinite(res.figure_of_merit) and res.corrected.shape == log.time.shape
    steps = batch.correct_thesis(sim_log(profile=RateSteps((90 * DEG, 180 * DEG), 30.0), seed=4))
    assert any("constant table rate" in w for w in steps.warnings)


def test_thesis_rate_check_uses_the_gyro_without_reference():
    varying = sim_log(profile=SineRate(150 * DEG, 80 * DEG, 20.0), seed=4, reference=ReferenceSegments(()))
    assert any("gyro rate" in w for w in batch.correct_thesis(varying).warnings)
    for rate in (30.0, 180.0):  # the periodic error's own swing stays under the gyro tolerance
        steady = sim_log(profile=ConstantRate(rate * DEG), seed=4, reference=ReferenceSegments(()))
        assert batch.correct_thesis(steady).warnings == ()


def test_thesis_summary_and_frame(thesis_run):
    _, res = thesis_run
    summary = res.summary()
    for key in (
        "method",
        "figure_of_merit",
        "damping_mismatch_per_s",
        "damping_mismatch_sigma_per_s",
        "theta_tau_deg",
        "theta_tau_sigma_deg",
        "drift_deg_per_h",
        "drift_sigma_deg_per_h",
        "line_slope_deg_per_s",
        "line_intercept_deg",
        "sine_amplitude_deg",
        "sine_angular_frequency_rad_per_s",
        "sine_phase_rad",
    ):
        assert key in summary
    assert summary["method"] == "batch"
    assert summary["figure_of_merit"] == pytest.approx(np.std(res.error, ddof=1) / np.std(res.residual, ddof=1))
    json.dumps(summary, allow_nan=False)
    frame = res.to_frame()
    assert list(frame.columns[:2]) == ["time_s", "corrected_angle_deg"]
    np.testing.assert_allclose(frame["corrected_angle_deg"], (res.gyro_angle - res.approximation) / DEG)


def test_thesis_bad_input():
    t = np.arange(100) / FS
    z = np.sin(t)
    z[5] = np.nan
    with pytest.raises(InputError, match="finite"):
        batch.thesis_fit(t, z)
    with pytest.raises(InputError, match="samples"):
        batch.thesis_fit(t[:2], t[:2])


# --------------------------------------------------------------------------
# lsq
# --------------------------------------------------------------------------
def test_drift_integrals_exact_for_linear_pattern_angle():
    t = np.linspace(0.0, 10.0, 201)  # coarse: 2 theta moves 0.6 rad per sample
    theta0, c = 0.3, 6.0
    theta = theta0 + c * t
    i_s, i_c = batch.drift_integrals(t, theta)
    np.testing.assert_allclose(i_s, (np.cos(2 * theta0) - np.cos(2 * theta)) / (2 * c), atol=1e-12)
    np.testing.assert_allclose(i_c, (np.sin(2 * theta) - np.sin(2 * theta0)) / (2 * c), atol=1e-12)
    # a pattern angle wrapped to [-90, 90) deg, as a readout's atan2 gives it, integrates the same
    wrapped = (theta + np.pi / 2) % np.pi - np.pi / 2
    np.testing.assert_allclose(batch.drift_integrals(t, wrapped)[0], i_s, atol=1e-12)


PROFILES = {
    "constant": ConstantRate(180 * DEG),
    "stepped": RateSteps((60 * DEG, 200 * DEG, -120 * DEG), 20.0),
    "sinusoidal": SineRate(150 * DEG, 80 * DEG, 20.0),
}


@pytest.mark.parametrize("name", PROFILES)
def test_lsq_recovers_damping_mismatch_and_axis_within_3_sigma(name):
    params = SEED_GYRO.replace(drift=20 * DEG_PER_H)
    res = batch.correct_lsq(sim_log(params, PROFILES[name], seed=32, theta0=0.4))
    assert res.converged
    for key, truth in (
        ("damping_mismatch", params.damping_mismatch),
        ("theta_tau", params.theta_tau),
        ("drift", params.drift),
    ):
        assert abs(res.value(key) - truth) < 3 * res.sigma(key), key
    assert res.residual_std == pytest.approx(params.readout_noise, rel=0.02)
    if name != "constant":
        assert abs(res.value("scale_factor_error")) < 3 * res.sigma("scale_factor_error")


@pytest.mark.parametrize("name", PROFILES)
def test_lsq_is_exact_on_noise_free_runs(name):
    params = SEED_GYRO.replace(readout_noise=0.0, drift=20 * DEG_PER_H)
    res = batch.correct_lsq(sim_log(params, PROFILES[name], seed=0, theta0=-0.3))
    assert res.damping_mismatch == pytest.approx(params.damping_mismatch, rel=1e-6)
    assert res.theta_tau == pytest.approx(params.theta_tau, abs=1e-6)
    assert res.drift == pytest.approx(params.drift, abs=1e-3 * DEG_PER_H)
    assert res.residual_std < 1e-6 * DEG


def test_lsq_sigmas_are_calibrated():
    truth = SEED_GYRO.replace(drift=10 * DEG_PER_H)
    z2 = []
    for seed in range(30):
        res = batch.correct_lsq(sim_log(truth, PROFILES["stepped"], seed=seed, duration=30.0))
        z2.append(
            [
                ((res.value(k) - getattr(truth, k)) / res.sigma(k)) ** 2
                for k in ("damping_mismatch", "theta_tau", "drift")
            ]
        )
    total = np.sum(z2, axis=0)
    lo, hi = stats.chi2.ppf([0.001, 0.999], len(z2))
    assert np.all((total > lo) & (total < hi)), total


def test_lsq_with_reference_segments_and_no_pattern_column():
    theta0 = 0.5
    log = sim_log(
        profile=PROFILES["sinusoidal"], seed=8, theta0=theta0, reference=ReferenceSegments(((0.0, 15.0), (40.0, 60.0)))
    )
    res = batch.correct_lsq(log)
    assert res.n_reference < log.time.size
    assert abs(res.theta_tau - SEED_GYRO.theta_tau) < 3 * res.sigma("theta_tau")
    # without pattern_angle_deg, theta = -k alpha_g: theta_tau is relative to the first sample's pattern angle
    bare = TurntableLog(frame=log.frame.drop(columns=["pattern_angle_deg"]), params=log.params)
    rel = batch.correct_lsq(bare)
    assert rel.theta_tau_origin == "initial pattern angle"
    assert abs(rel.theta_tau - (SEED_GYRO.theta_tau - theta0)) < 3 * rel.sigma("theta_tau")
    assert rel.damping_mismatch == pytest.approx(res.damping_mismatch, rel=1e-6)
    # the corrected angle beats the raw gyro against the truth, also between the segments
    truth = log.true_case_angle()
    gap = ~log.reference_mask
    assert np.std(res.corrected[gap] - truth[gap]) < 0.25 * np.std(log.gyro_angle[gap] - truth[gap])


def test_lsq_reports_positive_mismatch_and_axis_in_range():
    # Q mismatch of the other sign: (Delta, theta_tau) = (-|Delta|, 15 deg) is (|Delta|, 105 deg = -75 deg)
    params = SEED_GYRO.replace(quality_factor_mismatch=-1000.0)
    res = batch.correct_lsq(sim_log(params, seed=12))
    assert params.damping_mismatch < 0
    assert res.damping_mismatch > 0
    assert abs(res.damping_mismatch - abs(params.damping_mismatch)) < 3 * res.sigma("damping_mismatch")
    assert abs(res.theta_tau - (-75 * DEG)) < 3 * res.sigma("theta_tau")
    summary = res.summary()
    assert 0 <= summary["damping_mismatch_per_s"] and -90 <= summary["theta_tau_deg"] < 90


def test_lsq_summary_frame_and_scale_warning():
    res = batch.correct_lsq(sim_log(seed=2))
    assert any("scale-factor error not fitted" in w for w in res.warnings)
    summary = res.summary()
    assert summary["method"] == "lsq" and summary["scale_factor_error_ppm"] is None
    for key in (
        "damping_mismatch_per_s",
        "damping_mismatch_sigma_per_s",
        "theta_tau_deg",
        "theta_tau_sigma_deg",
        "drift_deg_per_h",
        "drift_sigma_deg_per_h",
        "offset_deg",
    ):
        assert math.isfinite(summary[key])
    json.dumps(summary, allow_nan=False)
    frame = res.to_frame()
    assert list(frame.columns[:2]) == ["time_s", "corrected_angle_deg"]


def test_lsq_bad_input():
    log = sim_log(seed=1, duration=2.0, reference=ReferenceSegments(((0.0, 0.005),)))
    with pytest.raises(InputError, match="reference samples"):
        batch.correct_lsq(log)
    with pytest.raises(InputError, match="bryan"):
        batch.lsq_fit(log.time, log.gyro_angle, log.table_angle, log.pattern_angle(), 1.5)
