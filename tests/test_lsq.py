"""Tests of cvgnav.lsq: the linear solve against independent solves, the fit against the simulator's truth."""

from __future__ import annotations

import json
import math

import numpy as np
import pytest
from scipy import stats
from scipy.optimize import least_squares
from test_thesis import sim_log

from cvgnav import lsq, results
from cvgnav.errors import InputError
from cvgnav.logio import TurntableLog
from cvgnav.params import SEED_GYRO
from cvgnav.profiles import ConstantRate, RateSteps, ReferenceSegments, SineRate
from cvgnav.units import DEG, DEG_PER_H


def correct(log: TurntableLog, **kwargs) -> lsq.LsqResult:
    """The least squares with the simulator's Bryan factor, as the workflow resolves it."""
    return lsq.correct_lsq(log, bryan_factor=log.params.bryan_factor, **kwargs)


def test_drift_integrals_exact_for_linear_pattern_angle():
    t = np.linspace(0.0, 10.0, 201)  # coarse: 2 theta moves 0.6 rad per sample
    theta0, c = 0.3, 6.0
    theta = theta0 + c * t
    i_s, i_c = lsq.drift_integrals(t, theta)
    np.testing.assert_allclose(i_s, (np.cos(2 * theta0) - np.cos(2 * theta)) / (2 * c), atol=1e-12)
    np.testing.assert_allclose(i_c, (np.sin(2 * theta) - np.sin(2 * theta0)) / (2 * c), atol=1e-12)
    # a pattern angle wrapped to [-90, 90) deg, as a readout's atan2 gives it, integrates the same
    wrapped = (theta + np.pi / 2) % np.pi - np.pi / 2
    np.testing.assert_allclose(lsq.drift_integrals(t, wrapped)[0], i_s, atol=1e-12)


PROFILES = {
    "constant": ConstantRate(180 * DEG),
    "stepped": RateSteps((60 * DEG, 200 * DEG, -120 * DEG), 20.0),
    "sinusoidal": SineRate(150 * DEG, 80 * DEG, 20.0),
}


@pytest.mark.parametrize("name", PROFILES)
def test_lsq_recovers_damping_mismatch_and_axis_within_3_sigma(name):
    params = SEED_GYRO.replace(drift=20 * DEG_PER_H)
    res = correct(sim_log(params, PROFILES[name], seed=32, theta0=0.4))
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
    res = correct(sim_log(params, PROFILES[name], seed=0, theta0=-0.3))
    assert res.damping_mismatch == pytest.approx(params.damping_mismatch, rel=1e-6)
    assert res.theta_tau == pytest.approx(params.theta_tau, abs=1e-6)
    assert res.drift == pytest.approx(params.drift, abs=1e-3 * DEG_PER_H)
    assert res.residual_std < 1e-6 * DEG


def test_lsq_sigmas_are_calibrated():
    truth = SEED_GYRO.replace(drift=10 * DEG_PER_H)
    z2 = []
    for seed in range(30):
        res = correct(sim_log(truth, PROFILES["stepped"], seed=seed, duration=30.0))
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
    res = correct(log)
    assert res.n_reference < log.time.size
    assert abs(res.theta_tau - SEED_GYRO.theta_tau) < 3 * res.sigma("theta_tau")
    # without pattern_angle_deg, theta = -k alpha_g: theta_tau is relative to the first sample's pattern angle
    bare = TurntableLog(frame=log.frame.drop(columns=["pattern_angle_deg"]), params=log.params)
    rel = correct(bare)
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
    res = correct(sim_log(params, seed=12))
    assert params.damping_mismatch < 0
    assert res.damping_mismatch > 0
    assert abs(res.damping_mismatch - abs(params.damping_mismatch)) < 3 * res.sigma("damping_mismatch")
    assert abs(res.theta_tau - (-75 * DEG)) < 3 * res.sigma("theta_tau")
    summary = res.summary()
    assert 0 <= summary["damping_mismatch_per_s"] and -90 <= summary["theta_tau_deg"] < 90


def test_lsq_summary_frame_and_scale_warning():
    res = correct(sim_log(seed=2))
    assert any("scale-factor error not fitted" in w for w in res.warnings)
    summary = res.summary()
    assert summary["method"] == "lsq" and summary["scale_factor_error_ppm"] is None
    estimates = [key for key in results.COMMON_SUMMARY_KEYS if key.endswith(("_per_s", "_deg", "_per_h"))]
    assert len(estimates) == 6  # Delta(1/tau), theta_tau and the drift with their sigmas (DESIGN 5.2)
    for key in (*estimates, "offset_deg"):
        assert math.isfinite(summary[key])
    json.dumps(summary, allow_nan=False)
    frame = res.to_frame()
    assert list(frame.columns[:2]) == ["time_s", "corrected_angle_deg"]


def test_lsq_bad_input():
    log = sim_log(seed=1, duration=2.0, reference=ReferenceSegments(((0.0, 0.005),)))
    with pytest.raises(InputError, match="reference samples"):
        correct(log)
    with pytest.raises(InputError, match="bryan"):
        lsq.lsq_fit(log.time, log.gyro_angle, log.table_angle, log.pattern_angle(), 1.5)


# --------------------------------------------------------------------------
# the linear solve against independent solves of the same problem
# --------------------------------------------------------------------------
def _design(log: TurntableLog, fit_scale: bool):
    """The model's columns on the reference samples and the observation, written out from DESIGN 2.4."""
    k = log.params.bryan_factor
    ref = log.reference_mask
    i_s, i_c = lsq.drift_integrals(log.time, log.pattern_angle())
    t = log.time - log.time[0]
    columns = [-i_s / (2 * k), i_c / (2 * k), t, np.ones_like(t)] + ([log.table_angle] if fit_scale else [])
    return np.column_stack(columns)[ref], (log.gyro_angle - log.table_angle)[ref]


@pytest.mark.parametrize("name, fit_scale", [("constant", False), ("stepped", True), ("sinusoidal", True)])
def test_lsq_solution_is_the_normal_equations_and_the_nonlinear_optimum(name, fit_scale):
    log = sim_log(SEED_GYRO.replace(drift=20 * DEG_PER_H), PROFILES[name], seed=40, theta0=0.2)
    res = correct(log)
    assert ("scale_factor_error" in res.coefficient_names) == fit_scale
    a, b = _design(log, fit_scale)
    p = a.shape[1]
    # 1. the normal equations A^T A x = A^T b, columns scaled to unit norm, solved by Cholesky
    norms = np.linalg.norm(a, axis=0)
    an = a / norms
    chol = np.linalg.cholesky(an.T @ an)
    x = np.linalg.solve(chol.T, np.linalg.solve(chol, an.T @ b)) / norms
    r = a @ x - b
    cov = (r @ r) / (b.size - p) * np.linalg.inv(an.T @ an) / np.outer(norms, norms)
    sig = np.sqrt(np.diag(cov))
    # the coefficients agree to 1e-9 of their size (of their sigma for the offset, which is near zero)
    np.testing.assert_array_less(np.abs(res.coefficients - x), 1e-9 * np.maximum(np.abs(x), sig))
    np.testing.assert_allclose(res.coefficient_covariance, cov, rtol=1e-9, atol=0)
    assert res.residual_std == pytest.approx(np.std(r, ddof=p), rel=1e-9)

    # 2. Levenberg-Marquardt on the residual in the physical parameters (Delta, theta_tau, D, c_0[, s]),
    #    from a start far from the solution; its Jacobian gives the physical covariance directly
    def residual(q):
        c2, s2 = math.cos(2 * q[1]), math.sin(2 * q[1])
        return a @ np.concatenate([[q[0] * c2, q[0] * s2], q[2:]]) - b

    def jacobian(q):
        c2, s2 = math.cos(2 * q[1]), math.sin(2 * q[1])
        rotate = a[:, 0] * c2 + a[:, 1] * s2, 2 * q[0] * (a[:, 1] * c2 - a[:, 0] * s2)
        return np.column_stack([*rotate, a[:, 2:]])

    start = np.array([1.5 * SEED_GYRO.damping_mismatch, 0.5, 0.0, 0.0] + [0.0] * fit_scale)
    sol = least_squares(residual, start, jac=jacobian, method="lm", xtol=1e-15, ftol=1e-15, gtol=1e-15, x_scale="jac")
    q = sol.x
    q[1] = (q[1] + math.pi / 2) % math.pi - math.pi / 2
    jac = jacobian(q)
    cov_q = (sol.fun @ sol.fun) / (b.size - p) * np.linalg.inv(jac.T @ jac)
    sig_q = np.sqrt(np.diag(cov_q))
    np.testing.assert_array_less(np.abs(res.parameters - q), 1e-9 * np.maximum(np.abs(q), sig_q))
    # the delta-method covariance is the nonlinear problem's own, to 1e-9 of each entry's scale
    np.testing.assert_array_less(np.abs(res.covariance - cov_q), 1e-9 * np.outer(sig_q, sig_q))


def test_lsq_rank_deficient_design_is_said():
    # under a constant rate and an exact table the scale column is a line: forced in, it is undetermined
    res = correct(sim_log(seed=5), fit_scale=True)
    assert res.rank == 4 and not res.converged and res.summary()["converged"] is False
    assert any("determine only 4 of the 5" in w for w in res.warnings)
    free = correct(sim_log(seed=5), fit_scale=False)
    assert free.converged and free.rank == 4
    # the determined combinations are the same: the minimum-norm solve splits the drift between D and a scale
    # s (D ~ -s Omega), and the corrected angle moves only by s times the angle error, second order
    log = sim_log(seed=5)
    split = res.value("scale_factor_error")
    assert res.drift + split * 180 * DEG == pytest.approx(free.drift, rel=1e-6)
    bound = 2 * abs(split) * np.max(np.abs(log.gyro_angle - log.true_case_angle()))
    np.testing.assert_array_less(np.abs(res.corrected_angle - free.corrected_angle), bound)


# --------------------------------------------------------------------------
# the result interface, the calibration and the corrected angle's sigma
# --------------------------------------------------------------------------
def test_lsq_result_is_a_correction_result():
    log = sim_log(profile=PROFILES["stepped"], seed=3)
    res = correct(log)
    assert isinstance(res, results.CorrectionResult)
    summary = res.summary()
    assert set(results.COMMON_SUMMARY_KEYS) <= set(summary)
    assert summary["samples"] == summary["n_samples"] == log.time.size
    assert summary["reference_samples"] == summary["n_reference_samples"] == int(log.reference_mask.sum())
    assert summary["theta_tau_reference"] == results.PATTERN_ANGLE_LOGGED
    assert summary["theta_tau_origin"] == res.theta_tau_origin == "logged pattern angle"
    assert res.corrected is res.corrected_angle
    assert res.corrected_angle_sigma.shape == log.time.shape and np.all(res.corrected_angle_sigma > 0)
    frame = res.to_frame()
    np.testing.assert_allclose(frame["corrected_angle_sigma_deg"], res.corrected_angle_sigma / DEG)
    json.dumps(summary, allow_nan=False)
    # the physical parameters are (c, s) in polar form
    c, s = res.coefficients[:2]
    assert res.damping_mismatch == pytest.approx(math.hypot(c, s), rel=1e-15)
    assert math.cos(2 * res.theta_tau) * res.damping_mismatch == pytest.approx(c, rel=1e-12)
    assert res.value("damping_mismatch_sin") == s and res.sigma("drift") == math.sqrt(res.covariance[2, 2])
    # the calibration is Calibration.from_lsq's, and it holds the native (c, s, D) and their covariance
    from cvgnav.calibration import Calibration

    cal = res.calibration(log)
    direct = Calibration.from_lsq(res, log)
    np.testing.assert_array_equal(cal.estimate, direct.estimate)
    assert cal.states == ("damping_mismatch_cos", "damping_mismatch_sin", "drift") == res.coefficient_names[:3]
    np.testing.assert_allclose(cal.estimate, res.coefficients[:3], rtol=1e-12)
    np.testing.assert_allclose(cal.covariance, res.coefficient_covariance[:3, :3], rtol=1e-9)
    assert cal.bryan_factor == log.params.bryan_factor and cal.theta_reference == results.PATTERN_ANGLE_LOGGED


def test_lsq_corrected_angle_sigma_is_calibrated():
    # Twins: with no angle random walk the truth is the same for every seed, so the noise-free run's gyro
    # angle separates each noisy run's readout noise v from its parameter error (the J P J^T part).
    profile, reference = SineRate(150 * DEG, 80 * DEG, 20.0), ReferenceSegments(((0.0, 8.0), (20.0, 30.0)))
    kwargs = dict(profile=profile, duration=30.0, reference=reference, theta0=0.3)
    truth = SEED_GYRO.replace(drift=10 * DEG_PER_H)
    clean = sim_log(truth.replace(readout_noise=0.0), seed=0, **kwargs)
    at = np.searchsorted(clean.time, [0.0, 4.0, 14.0, 30.0])  # start, inside a segment, mid-gap, end
    total, parameter = [], []
    for seed in range(40):
        log = sim_log(truth, seed=seed, **kwargs)
        res = correct(log)
        gain = 1.0 + res.value("scale_factor_error")
        error = res.corrected_angle - log.true_case_angle()
        parameter_error = error - (log.gyro_angle - clean.gyro_angle) / gain
        parameter_sigma = np.sqrt(res.corrected_angle_sigma**2 - (res.residual_std / gain) ** 2)
        total.append((error[at] / res.corrected_angle_sigma[at]) ** 2)
        parameter.append((parameter_error[at] / parameter_sigma[at]) ** 2)
    lo, hi = stats.chi2.ppf([0.001, 0.999], 40)
    for z2 in (np.sum(total, axis=0), np.sum(parameter, axis=0)):
        assert np.all((z2 > lo) & (z2 < hi)), z2


@pytest.mark.parametrize("k", [0.0, 2.0, math.inf, "k"])
def test_lsq_refuses_a_bad_bryan_factor(k):
    log = sim_log(seed=1, duration=2.0)
    with pytest.raises(InputError, match="Bryan factor"):
        lsq.correct_lsq(log, bryan_factor=k)
