"""Tests of cvgnav.thesis: the thesis's method against its own definition and the closed forms of DESIGN 2.4."""

from __future__ import annotations

import json
import math

import numpy as np
import pytest
from scipy import stats
from scipy.optimize import least_squares

from cvgnav import results, thesis
from cvgnav.errors import InputError
from cvgnav.logio import TurntableLog
from cvgnav.params import SEED_GYRO
from cvgnav.profiles import ConstantRate, RateSteps, ReferenceSegments, SineRate
from cvgnav.simulate import simulate
from cvgnav.units import DEG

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


def correct(log: TurntableLog, k: float | None = None) -> thesis.ThesisResult:
    """The thesis method with the simulator's Bryan factor, as the workflow resolves it, or ``k``."""
    return thesis.correct_thesis(log, bryan_factor=log.params.bryan_factor if k is None else k)


@pytest.fixture(scope="module")
def thesis_run():
    log = sim_log(seed=11)
    return log, correct(log)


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
    fit = thesis.fit_line(dt * i, z)
    assert fit.slope == pytest.approx(a_ref, rel=1e-12)
    assert fit.intercept == pytest.approx(b_ref, rel=1e-12, abs=1e-12 * abs(z).max())
    np.testing.assert_allclose(fit(dt * i), design @ [a_ref, b_ref], rtol=0, atol=1e-12 * abs(z).max())


def test_line_residual_does_not_depend_on_the_time_origin(thesis_run):
    # Matlab's xdata = i*dt (i from 1); the log's time starts at 0: same err, b shifted by a*dt
    log, result = thesis_run
    t = log.time
    shifted = thesis.fit_line(t + 1.0 / FS, log.gyro_angle)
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
    start = thesis.SinusoidFit(*result.sinusoid_fit.start, np.eye(3), 0.0, result.sinusoid_fit.start, True, 0)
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
        rows[rate] = (noisy, correct(noisy), clean, correct(clean))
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
    predicted = thesis.thesis_fit(clean.time, e, bryan_factor=k).sinusoid_fit.amplitude
    second_order = (SEED_GYRO.lock_in_rate / omega) ** 2
    assert abs(res.sinusoid_fit.amplitude - predicted) / amp < second_order
    assert abs(res.sinusoid_fit.amplitude / amp - 1) < 0.01  # under 1 % on 60 s records from 30 deg/s up


def test_thesis_recovers_synthetic_sinusoid_and_figure_of_merit_closed_form():
    rng = np.random.default_rng(2)
    t = np.arange(1, 30001) / FS
    amp, w, phi, sigma = 0.007, 2.3763, -0.1484, 0.0015
    z = 3.1 * t + 0.2 + amp * np.sin(w * t + phi) + sigma * rng.standard_normal(t.size)
    res = thesis.thesis_fit(t, z)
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
        fit = thesis.fit_sinusoid(t, err)
        z2.append(((np.array([fit.amplitude, fit.angular_frequency, fit.phase]) - truth) / fit.sigmas) ** 2)
    total = np.sum(z2, axis=0)
    lo, hi = stats.chi2.ppf([0.001, 0.999], 40)
    assert np.all((total > lo) & (total < hi)), total


@pytest.mark.parametrize("rate_deg_s, theta0", [(180.0, 0.0), (-180.0, 0.0), (180.0, 0.7), (-150.0, -1.1)])
def test_thesis_sinusoid_gives_damping_mismatch_and_axis(rate_deg_s, theta0):
    log = sim_log(profile=ConstantRate(rate_deg_s * DEG), seed=21, theta0=theta0)
    res = correct(log)
    p = SEED_GYRO
    assert abs(res.damping_mismatch - p.damping_mismatch) < 3 * res.damping_mismatch_sigma
    assert abs(res.theta_tau - p.theta_tau) < 3 * res.theta_tau_sigma
    assert -math.pi / 2 <= res.theta_tau < math.pi / 2


def test_readout_noise_lands_on_the_thesis_figure_of_merit():
    clean = correct(sim_log(SEED_GYRO.replace(readout_noise=0.0), seed=0))
    s, r = np.std(clean.error, ddof=1), np.std(clean.residual, ddof=1)
    sigma = thesis.noise_for_figure_of_merit(s, r, 3.7902)
    # the pure-sinusoid closed form behind params.THESIS_LIKE_READOUT_NOISE_DEG
    closed = SEED_GYRO.error_amplitude(180 * DEG) / math.sqrt(2 * (3.7902**2 - 1))
    assert sigma == pytest.approx(closed, rel=2e-3)
    noisy = correct(sim_log(SEED_GYRO.replace(readout_noise=sigma), seed=3))
    # sampling scatter of a ratio of two standard deviations over 30001 samples is ~0.5 %
    assert noisy.figure_of_merit == pytest.approx(3.7902, rel=0.015)
    with pytest.raises(InputError, match="below"):
        thesis.noise_for_figure_of_merit(1.0, 0.5, 3.79)


def test_thesis_warns_on_varying_rate_but_still_runs():
    log = sim_log(profile=SineRate(150 * DEG, 80 * DEG, 20.0), seed=4)
    res = correct(log)
    assert any("constant table rate" in w for w in res.warnings)
    assert np.isfinite(res.figure_of_merit) and res.corrected.shape == log.time.shape
    steps = correct(sim_log(profile=RateSteps((90 * DEG, 180 * DEG), 30.0), seed=4))
    assert any("constant table rate" in w for w in steps.warnings)


def test_thesis_rate_check_uses_the_gyro_without_reference():
    varying = sim_log(profile=SineRate(150 * DEG, 80 * DEG, 20.0), seed=4, reference=ReferenceSegments(()))
    assert any("gyro rate" in w for w in correct(varying).warnings)
    for rate in (30.0, 180.0):  # the periodic error's own swing stays under the gyro tolerance
        steady = sim_log(profile=ConstantRate(rate * DEG), seed=4, reference=ReferenceSegments(()))
        assert correct(steady).warnings == ()


def test_thesis_summary_and_frame(thesis_run):
    _, res = thesis_run
    summary = res.summary()
    for key in (
        *results.COMMON_SUMMARY_KEYS,
        "figure_of_merit",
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
        thesis.thesis_fit(t, z)
    with pytest.raises(InputError, match="samples"):
        thesis.thesis_fit(t[:2], t[:2])


# --------------------------------------------------------------------------
# the result interface and the Bryan factor
# --------------------------------------------------------------------------
def test_thesis_result_is_a_correction_result(thesis_run):
    log, res = thesis_run
    assert isinstance(res, results.CorrectionResult)
    summary = res.summary()
    assert set(results.COMMON_SUMMARY_KEYS) <= set(summary)
    assert summary["samples"] == summary["n_samples"] == log.time.size
    assert summary["bryan_factor"] == log.params.bryan_factor
    assert summary["theta_tau_reference"] == results.PATTERN_ANGLE_LOGGED
    assert res.corrected is res.corrected_angle and res.corrected_angle.shape == res.time.shape
    assert res.corrected_angle_sigma is None
    assert res.calibration(log) is None
    # without the pattern column theta = -k alpha_g: theta_tau relative to the first sample's pattern angle
    bare = TurntableLog(frame=log.frame.drop(columns=["pattern_angle_deg"]), params=log.params)
    assert correct(bare).summary()["theta_tau_reference"] == results.FIRST_SAMPLE


def test_thesis_damping_mismatch_follows_the_bryan_factor_given(thesis_run):
    # Delta(1/tau) = 2 k w A (DESIGN 2.4 with w = 2 k Omega): A and w are the record's, k is the caller's, so
    # for one record the estimate is proportional to the k given (not to k^2: the fitted w already holds one k)
    log, res = thesis_run
    k = log.params.bryan_factor
    for other in (0.30, 0.52):
        scaled = correct(log, other)
        assert scaled.bryan_factor == other
        assert scaled.sinusoid_fit.amplitude == res.sinusoid_fit.amplitude
        assert scaled.sinusoid_fit.angular_frequency == res.sinusoid_fit.angular_frequency
        assert scaled.damping_mismatch / res.damping_mismatch == pytest.approx(other / k, rel=1e-12)
        assert scaled.damping_mismatch_sigma / res.damping_mismatch_sigma == pytest.approx(other / k, rel=1e-12)
        assert scaled.summary()["bryan_factor"] == other
    # at the record's own k the fitted frequency is the pattern's, 2 sqrt((k Omega)^2 - (Delta/2)^2) (Adler), so
    # that 2 k w A is the closed form A = Delta(1/tau)/(4 k^2 Omega) solved for Delta
    fit = res.sinusoid_fit
    assert abs(fit.angular_frequency - 2 * abs(SEED_GYRO.mean_precession_rate(180 * DEG))) < 3 * fit.sigmas[1]
    assert abs(res.damping_mismatch - SEED_GYRO.damping_mismatch) < 3 * res.damping_mismatch_sigma


@pytest.mark.parametrize("k", [0.0, -0.38, 1.5, math.nan, "k"])
def test_thesis_refuses_a_bad_bryan_factor(thesis_run, k):
    log, _ = thesis_run
    with pytest.raises(InputError, match="Bryan factor"):
        thesis.correct_thesis(log, bryan_factor=k)
    with pytest.raises(InputError, match="Bryan factor"):
        thesis.thesis_fit(log.time, log.gyro_angle, bryan_factor=k)
