"""The augmented-state EKF: model against closed forms, fast path against filterpy, performance on simulated logs."""

import math

import numpy as np
import pandas as pd
import pytest
from scipy.integrate import quad

from cvgnav import ekf, ekf_run, results
from cvgnav.consistency import true_states
from cvgnav.errors import InputError
from cvgnav.logio import TurntableLog
from cvgnav.params import SEED_GYRO
from cvgnav.profiles import ConstantRate, RateSteps, ReferenceSegments, SineRate
from cvgnav.simulate import simulate
from cvgnav.units import DEG

SIGMA = SEED_GYRO.readout_noise
K = SEED_GYRO.bryan_factor
PROFILES = {
    "constant": ConstantRate(180.0 * DEG),
    "steps": RateSteps((180.0 * DEG, 60.0 * DEG, -120.0 * DEG, 30.0 * DEG), 15.0),
    "sine": SineRate(120.0 * DEG, 90.0 * DEG, 10.0),
}


def full_model(**changes):
    settings = ekf.EkfSettings(harmonic4=True, estimate_bryan_factor_error=True, **changes)
    return ekf.EkfModel.from_settings(settings, bryan_factor=K, readout_noise=SIGMA, theta_origin=0.3)


def sim(profile, *, duration=60.0, rate=500.0, reference=None, seed=7, params=SEED_GYRO):
    return simulate(
        params,
        profile,
        duration=duration,
        sample_rate=rate,
        reference=reference or ReferenceSegments(None),
        rng=np.random.default_rng(seed),
    )


# --- the model ------------------------------------------------------------------------------
@pytest.mark.parametrize("dt,theta0,theta1", [(0.002, 0.4, 0.3976), (0.05, -1.0, -0.9), (1.3, 2.0, 3.7)])
def test_jacobians_match_finite_differences(dt, theta0, theta1):
    model = full_model()
    rng = np.random.default_rng(0)
    for _ in range(5):
        x = np.array([1e-3, 0.014, -0.007, 1e-5, 0.002, -0.001, 0.003]) * rng.uniform(0.5, 1.5, 7)
        F, G = ekf.process_jacobian(x, dt=dt, theta0=theta0, theta1=theta1, model=model)
        Fn = np.empty_like(F)
        for j in range(x.size):
            h = 1e-4 * max(abs(x[j]), 1e-3)  # central differences: truncation O(h^2), round-off O(eps/h)
            xp, xm = x.copy(), x.copy()
            xp[j] += h
            xm[j] -= h
            Fn[:, j] = (
                ekf.process(xp, dt=dt, theta0=theta0, theta1=theta1, model=model)
                - ekf.process(xm, dt=dt, theta0=theta0, theta1=theta1, model=model)
            ) / (2 * h)
        scale = np.maximum(np.abs(Fn), 1e-12)
        assert np.max(np.abs(F - Fn) / scale) < 1e-6
        # the input Jacobian with respect to the two pattern-angle samples
        h = 1e-5
        for j, (a, b) in enumerate(
            [((theta0 + h, theta1), (theta0 - h, theta1)), ((theta0, theta1 + h), (theta0, theta1 - h))]
        ):
            num = (
                ekf.process(x, dt=dt, theta0=a[0], theta1=a[1], model=model)[0]
                - ekf.process(x, dt=dt, theta0=b[0], theta1=b[1], model=model)[0]
            ) / (2 * h)
            assert G[j] == pytest.approx(num, rel=1e-6)
        H = ekf.measurement_jacobian(x)
        assert H.shape == (1, x.size) and H[0, 0] == 1.0 and np.all(H[0, 1:] == 0.0)


def test_process_integrates_the_drift_exactly_for_a_linear_pattern_angle():
    model = ekf.EkfModel.from_settings(ekf.EkfSettings(harmonic4=True), bryan_factor=K, readout_noise=SIGMA)
    x = np.array([0.0, 0.012, -0.005, 2e-6, 0.003, 0.001])
    dt, th0, th1 = 0.7, 0.2, -1.5  # a long step: the sinc factor matters

    def rate(t):
        th = th0 + (th1 - th0) * t / dt
        return (
            -(x[1] * math.sin(2 * th) - x[2] * math.cos(2 * th) + x[4] * math.sin(4 * th) - x[5] * math.cos(4 * th))
            / (2 * K)
            + x[3]
        )

    exact, _ = quad(rate, 0.0, dt, epsabs=1e-15, epsrel=1e-13)
    assert ekf.process(x, dt=dt, theta0=th0, theta1=th1, model=model)[0] == pytest.approx(exact, rel=1e-11)


def test_drift_model_against_the_averaged_simulator_without_noise():
    # with no noise and the true parameters, the prediction alone tracks the simulator's error
    params = SEED_GYRO.replace(readout_noise=0.0, drift=3.0 * ekf.DEG_PER_H)
    res = sim(SineRate(60.0 * DEG, 40.0 * DEG, 7.0), duration=20.0, rate=200.0, params=params)
    model = ekf.EkfModel.from_settings(ekf.EkfSettings(), bryan_factor=K, readout_noise=SIGMA)
    truth = true_states(res, model)
    x = truth[0].copy()
    e = [x[0]]
    for i in range(1, res.time.size):
        x = ekf.process(
            x,
            dt=res.time[i] - res.time[i - 1],
            theta0=res.pattern_angle[i - 1],
            theta1=res.pattern_angle[i],
            model=model,
        )
        e.append(x[0])
    amplitude = np.ptp(truth[:, 0])
    assert amplitude > 0.1 * DEG
    assert np.max(np.abs(np.array(e) - truth[:, 0])) < 1e-5 * amplitude


# --- implementations against each other --------------------------------------------------------
def _irregular_inputs(n=1500, seed=3):
    rng = np.random.default_rng(seed)
    res = sim(
        SineRate(100.0 * DEG, 60.0 * DEG, 5.0),
        duration=10.0,
        rate=200.0,
        seed=seed,
        reference=ReferenceSegments(((0.0, 3.0), (5.0, 6.0))),
    )
    keep = np.sort(rng.choice(res.time.size, size=n, replace=False))
    return dict(
        time=res.time[keep],
        gyro_angle=res.gyro_angle[keep],
        pattern_angle=res.measured_pattern_angle[keep],
        table_angle=res.table_angle[keep],
    )


def _max_rel(a, b):
    x = np.max(np.abs(a.x - b.x) / np.maximum(np.abs(b.x), np.sqrt(b.variance)))
    P = np.max(np.abs(a.P - b.P) / np.sqrt(np.einsum("nii,njj->nij", b.P, b.P)))
    return max(x, P)


@pytest.mark.parametrize("backend", ["filterpy", "numpy"])
def test_compiled_path_reproduces_filterpy(backend):
    model = ekf.EkfModel.from_settings(ekf.EkfSettings(), bryan_factor=K, readout_noise=SIGMA)
    inputs = _irregular_inputs()
    fast = ekf.run_filter(model, keep_full=True, **inputs)
    ref = ekf.run_filter(model, backend=backend, **inputs)
    assert _max_rel(fast, ref) < 1e-12
    both = fast.updated & ref.updated
    assert np.array_equal(fast.updated, ref.updated) and both.sum() > 500
    assert np.max(np.abs(fast.innovation[both] - ref.innovation[both]) / np.sqrt(ref.innovation_variance[both])) < 1e-9
    assert np.array_equal(fast.lock_in, ref.lock_in)


def test_compiled_path_reproduces_filterpy_with_every_optional_state():
    # with the nonlinear epsilon state (phases 2 theta (1 + eps) of tens of radians) round-off is
    # amplified: filterpy itself moves by 1.5e-11 when the pattern angles move by one ulp. The
    # compiled path and the pure numpy one must each be within that conditioning of filterpy
    # (measured 1.2e-11 and 6.3e-12; which of them is nearer is the round-off's luck)
    model = full_model(bryan_factor_error_prior_sigma=1e-4)
    inputs = _irregular_inputs()
    fast = ekf.run_filter(model, keep_full=True, **inputs)
    ref = ekf.run_filter(model, backend="filterpy", **inputs)
    alt = ekf.run_filter(model, backend="numpy", **inputs)
    conditioning = 0.0
    for direction in (np.inf, -np.inf):
        nudged = dict(inputs, pattern_angle=np.nextafter(inputs["pattern_angle"], direction))
        conditioning = max(conditioning, _max_rel(ekf.run_filter(model, backend="filterpy", **nudged), ref))
    assert 1e-13 < conditioning < 1e-10
    assert _max_rel(fast, ref) <= conditioning
    assert _max_rel(alt, ref) <= conditioning


def _lock_in_inputs():
    # 0.5 deg/s is inside the seed gyro's lock-in zone (1.05 deg/s): the flag is on for ten seconds
    res = sim(RateSteps((180.0 * DEG, 0.5 * DEG, 90.0 * DEG), 10.0), duration=30.0, rate=200.0, seed=12)
    return dict(
        time=res.time, gyro_angle=res.gyro_angle, pattern_angle=res.measured_pattern_angle, table_angle=res.table_angle
    )


@pytest.mark.parametrize("backend", ["filterpy", "numpy"])
def test_python_paths_flag_lock_in_by_themselves(backend, monkeypatch):
    model = ekf.EkfModel.from_settings(ekf.EkfSettings(), bryan_factor=K, readout_noise=SIGMA)
    inputs = _lock_in_inputs()
    fast = ekf.run_filter(model, keep_full=True, **inputs)
    # the python paths must not touch the compiled kernel, the flag included
    monkeypatch.setattr(ekf_run, "run_kernel", lambda *a, **k: pytest.fail("the kernel was called"))
    ref = ekf.run_filter(model, backend=backend, **inputs)
    assert _max_rel(fast, ref) < 1e-12
    assert 200 < fast.lock_in.sum() < fast.lock_in.size - 200  # both values occur: the comparison can fail
    assert np.array_equal(fast.lock_in, ref.lock_in)
    # the carried lock-in block is the same named state whichever implementation ran the first chunk
    first = ekf.run_filter(model, backend=backend, **{k: v[:3001] for k, v in inputs.items()})
    monkeypatch.undo()
    second = ekf.run_filter(model, state=first.final_state, **{k: v[3001:] for k, v in inputs.items()})
    assert np.array_equal(np.concatenate([first.lock_in, second.lock_in]), fast.lock_in)
    for name in ("time", "pattern_angle", "lock_in_block_time", "lock_in_block_angle", "lock_in_block_rate"):
        assert getattr(second.final_state, name) == getattr(fast.final_state, name), name


def test_online_steps_and_chunks_give_the_whole_log_numbers():
    model = ekf.EkfModel.from_settings(ekf.EkfSettings(), bryan_factor=K, readout_noise=SIGMA)
    inputs = _irregular_inputs(n=400)
    whole = ekf.run_filter(model, **inputs)
    state = ekf.initial_state(model)
    for i in range(400):
        state, out = ekf.step(
            state,
            model,
            time=inputs["time"][i],
            gyro_angle=inputs["gyro_angle"][i],
            pattern_angle=inputs["pattern_angle"][i],
            table_angle=inputs["table_angle"][i],
        )
        assert out.corrected_angle == whole.corrected_angle[i]
        assert out.corrected_angle_sigma == whole.corrected_angle_sigma[i]
        assert np.array_equal(out.x, whole.x[i]) and out.lock_in == whole.lock_in[i]
    assert np.array_equal(state.P, whole.final_state.P)
    first = ekf.run_filter(model, **{k: v[:137] for k, v in inputs.items()})
    second = ekf.run_filter(model, state=first.final_state, **{k: v[137:] for k, v in inputs.items()})
    assert np.array_equal(np.vstack([first.x, second.x]), whole.x)
    with pytest.raises(InputError, match="time must increase"):
        ekf.step(state, model, time=inputs["time"][-1], gyro_angle=0.0, pattern_angle=0.0)


def test_rts_smoother_matches_filterpy():
    from filterpy.kalman import KalmanFilter

    model = ekf.EkfModel.from_settings(ekf.EkfSettings(), bryan_factor=K, readout_noise=SIGMA)
    inputs = _irregular_inputs(n=600)
    run = ekf.run_filter(model, keep_full=True, **inputs)
    mine = ekf.rts_smooth(run)
    kf = KalmanFilter(dim_x=model.dim, dim_z=1)
    xs, Ps, _, _ = kf.rts_smoother(run.x.copy(), run.P.copy(), Fs=run.F, Qs=run.Q)
    scale = np.sqrt(np.einsum("nii->ni", Ps))
    assert np.max(np.abs(mine.x - xs) / scale) < 1e-8
    assert np.max(np.abs(mine.P - Ps) / np.sqrt(np.einsum("nii,njj->nij", Ps, Ps))) < 1e-8
    assert np.all(mine.variance <= run.variance * (1 + 1e-9))


# --- on simulated logs ------------------------------------------------------------------------
@pytest.mark.parametrize("name", sorted(PROFILES))
def test_reference_throughout_reaches_the_readout_noise(name):
    res = sim(PROFILES[name])
    corr = ekf.correct_log(TurntableLog.from_simulation(res))
    err = corr.corrected_angle - res.case_angle
    after = res.time > 5.0
    ratio = np.sqrt(np.mean(err[after] ** 2)) / SIGMA
    assert ratio < 1.1
    raw = np.sqrt(np.mean(res.indicated_error[after] ** 2)) / SIGMA
    assert raw > 3.0  # the bias was there to correct
    s = corr.summary()
    assert abs(s["damping_mismatch_per_s"] - SEED_GYRO.damping_mismatch) < 3 * s["damping_mismatch_sigma_per_s"]
    assert abs(s["theta_tau_deg"] - 15.0) < 3 * s["theta_tau_sigma_deg"]
    assert abs(s["drift_deg_per_h"]) < 3 * s["drift_sigma_deg_per_h"]
    # the reported sigma covers the error like a 1-sigma bound
    assert 0.64 < np.mean(np.abs(err[after]) < corr.corrected_angle_sigma[after]) < 0.72


@pytest.mark.parametrize("name", sorted(PROFILES))
def test_reference_in_the_first_third_only(name):
    res = sim(PROFILES[name], reference=ReferenceSegments(((0.0, 20.0),)))
    corr = ekf.correct_log(TurntableLog.from_simulation(res))
    err = corr.corrected_angle - res.case_angle
    late = res.time > 20.0
    assert np.sqrt(np.mean(err[late] ** 2)) / SIGMA < 1.5
    s = corr.summary()
    assert abs(s["damping_mismatch_per_s"] - SEED_GYRO.damping_mismatch) < 3 * s["damping_mismatch_sigma_per_s"]
    assert abs(s["theta_tau_deg"] - 15.0) < 3 * s["theta_tau_sigma_deg"]
    # the output is continuous where the reference stops: no jump beyond the noise
    i = np.searchsorted(res.time, 20.0, side="right")
    jump = np.abs(np.diff(corr.states[i - 50 : i + 50, 0]))
    assert np.max(jump) < 0.05 * SIGMA
    frame = corr.to_frame()
    assert frame["normalized_innovation"].isna().sum() == np.count_nonzero(res.time > 20.0)


def test_smoothing_helps_before_convergence_and_keeps_the_noise_level():
    res = sim(PROFILES["steps"], duration=30.0, reference=ReferenceSegments(((0.0, 10.0),)))
    log = TurntableLog.from_simulation(res)
    filt = ekf.correct_log(log)
    smooth = ekf.correct_log(log, smooth=True)
    early = res.time < 2.0
    e_f = filt.states[early, 0] - true_states(res, filt.model)[early, 0]
    e_s = smooth.states[early, 0] - true_states(res, filt.model)[early, 0]
    assert np.sqrt(np.mean(e_s**2)) < 0.5 * np.sqrt(np.mean(e_f**2))
    err = smooth.corrected_angle - res.case_angle
    assert np.sqrt(np.mean(err**2)) / SIGMA < 1.1
    assert smooth.summary()["smoothed"] is True


def test_zero_damping_mismatch_gives_no_nan_and_no_lock_in():
    params = SEED_GYRO.replace(quality_factor_mismatch=0.0)
    res = sim(
        RateSteps((180.0 * DEG, 0.5 * DEG, 90.0 * DEG), 10.0),
        duration=30.0,
        rate=200.0,
        params=params,
        reference=ReferenceSegments(((0.0, 15.0),)),
    )
    corr = ekf.correct_log(TurntableLog.from_simulation(res))
    frame = corr.to_frame()
    assert not frame.drop(columns="normalized_innovation").isna().any().any()
    assert np.all(np.isfinite(frame["normalized_innovation"][res.time <= 15.0]))
    err = corr.corrected_angle - res.case_angle
    assert np.sqrt(np.mean(err**2)) / SIGMA < 1.1
    s = corr.summary()
    assert all(np.isfinite(v) for v in (s["damping_mismatch_per_s"], s["theta_tau_deg"], s["theta_tau_sigma_deg"]))
    assert s["damping_mismatch_per_s"] < 3 * s["damping_mismatch_sigma_per_s"]
    assert not frame["lock_in"].any()
    assert any("undetermined" in w for w in corr.warnings)


def test_rates_inside_the_lock_in_zone_are_flagged():
    # 0.5 deg/s is inside the seed gyro's lock-in zone (1.05 deg/s)
    res = sim(RateSteps((180.0 * DEG, 0.5 * DEG, 90.0 * DEG), 10.0), duration=30.0, rate=200.0)
    corr = ekf.correct_log(TurntableLog.from_simulation(res))
    lock = corr.to_frame()["lock_in"].to_numpy()
    t = res.time
    inside = (t > 10.0 + 2 * corr.settings.lock_in_window_s) & (t < 20.0)
    outside = (t < 10.0) | (t > 20.0 + 2 * corr.settings.lock_in_window_s)
    assert lock[inside].all() and not lock[outside].any()
    assert any("lock-in" in w for w in corr.warnings)
    assert corr.summary()["lock_in_samples"] == lock.sum()


def test_irregular_sampling_and_gaps():
    res = sim(PROFILES["sine"], duration=30.0, rate=500.0)
    rng = np.random.default_rng(11)
    keep = np.sort(rng.choice(res.time.size, size=res.time.size // 3, replace=False))
    keep = keep[(res.time[keep] < 12.0) | (res.time[keep] > 12.5)]  # a half-second gap
    frame = res.to_frame().iloc[keep].reset_index(drop=True)
    log = TurntableLog(frame=frame, params=res.params)
    corr = ekf.correct_log(log, settings=ekf.EkfSettings(readout_noise_deg=SIGMA / DEG))
    err = corr.corrected_angle - res.case_angle[keep]
    assert np.sqrt(np.mean(err[res.time[keep] > 5.0] ** 2)) / SIGMA < 1.1


def test_readout_noise_is_estimated_from_the_log():
    res = sim(PROFILES["steps"], duration=30.0, reference=ReferenceSegments(()))
    assert ekf.estimate_readout_noise(res.gyro_angle) == pytest.approx(SIGMA, rel=0.03)


def test_the_correction_is_a_correction_result():
    res = sim(PROFILES["steps"], duration=10.0, rate=200.0)
    log = TurntableLog.from_simulation(res)
    corr = ekf.correct_log(log, settings=ekf.EkfSettings(harmonic4=True))
    assert isinstance(corr, results.CorrectionResult)
    assert corr.method == "ekf" and np.array_equal(corr.time, res.time)
    s = corr.summary()
    assert set(results.COMMON_SUMMARY_KEYS) <= set(s)
    assert s["theta_tau_reference"] == results.PATTERN_ANGLE_LOGGED and s["samples"] == res.time.size
    cal = corr.calibration(log)
    assert cal.states == ("damping_mismatch_cos", "damping_mismatch_sin", "drift", "harmonic4_cos", "harmonic4_sin")
    x, P = corr.parameter_estimate()
    np.testing.assert_array_equal(cal.estimate, x[1:])
    np.testing.assert_array_equal(cal.covariance, 0.5 * (P[1:, 1:] + P[1:, 1:].T))


def test_assemble_filter_takes_the_readout_noise_from_where_it_is_given():
    gyro = sim(PROFILES["constant"], duration=2.0, rate=200.0).gyro_angle
    given = ekf.assemble_filter(bryan_factor=K, theta_origin=0.1, readout_noise=2e-3, gyro_angle=gyro)
    assert given.model.readout_noise == 2e-3 and not given.readout_noise_estimated
    assert given.settings.readout_noise_deg == pytest.approx(2e-3 / DEG, rel=1e-15)
    knob = ekf.assemble_filter(bryan_factor=K, theta_origin=0.1, settings=ekf.EkfSettings(readout_noise_deg=0.1))
    assert knob.model.readout_noise == 0.1 * DEG and not knob.readout_noise_estimated
    estimated = ekf.assemble_filter(bryan_factor=K, theta_origin=0.1, gyro_angle=gyro)
    assert estimated.readout_noise_estimated
    assert estimated.model.readout_noise == ekf.estimate_readout_noise(gyro)
    assert estimated.model.theta_origin == 0.1 and estimated.state.time != estimated.state.time  # NaN: not started
    np.testing.assert_array_equal(estimated.state.P, estimated.model.initial_covariance())
    with pytest.raises(InputError, match="readout noise is unknown"):
        ekf.assemble_filter(bryan_factor=K, theta_origin=0.0)
    with pytest.raises(InputError, match="Bryan factor must lie in"):
        ekf.assemble_filter(bryan_factor=0.0, theta_origin=0.0, readout_noise=1e-3)
    with pytest.raises(InputError, match="prior must have shapes"):
        ekf.assemble_filter(bryan_factor=K, theta_origin=0.0, readout_noise=1e-3, prior=(np.zeros(3), np.eye(3)))


def test_the_old_names_stay_importable_from_the_filter_module():
    import importlib

    from cvgnav import consistency, filterpy_ekf

    for name in ekf.__all__:
        assert getattr(ekf, name) is not None, name
    assert ekf.true_states is consistency.true_states
    assert ekf.ReferenceEkf is filterpy_ekf.GyroErrorEkf
    namespace = {}
    exec("from cvgnav.ekf import *", namespace)
    assert set(ekf.__all__) <= set(namespace)
    with pytest.raises(AttributeError):
        importlib.import_module("cvgnav.ekf").no_such_name  # noqa: B018


def test_without_pattern_angle_column_theta_tau_is_relative_to_the_start():
    res = simulate(
        SEED_GYRO, ConstantRate(180.0 * DEG), duration=30.0, sample_rate=500.0, theta0=0.4, rng=np.random.default_rng(5)
    )
    frame = res.to_frame().drop(columns="pattern_angle_deg")
    corr = ekf.correct_log(TurntableLog(frame=frame, params=res.params))
    s = corr.summary()
    assert s["theta_tau_reference"] == "first_sample"
    assert abs(s["theta_tau_deg"] - (15.0 - 0.4 / DEG)) < 3 * s["theta_tau_sigma_deg"]


def test_outputs_carry_the_contract_columns_and_keys():
    res = sim(PROFILES["constant"], duration=5.0, rate=200.0)
    corr = ekf.correct_log(TurntableLog.from_simulation(res), settings=ekf.EkfSettings(harmonic4=True))
    frame = corr.to_frame()
    for col in (
        "time_s",
        "corrected_angle_deg",
        "corrected_angle_sigma_deg",
        "angle_error_deg",
        "angle_error_sigma_deg",
        "damping_mismatch_cos_per_s",
        "damping_mismatch_cos_sigma_per_s",
        "damping_mismatch_sin_per_s",
        "drift_deg_per_h",
        "drift_sigma_deg_per_h",
        "harmonic4_cos_per_s",
        "normalized_innovation",
        "lock_in",
    ):
        assert col in frame.columns
    assert len(frame) == res.time.size
    s = corr.summary()
    for key in (
        "damping_mismatch_per_s",
        "damping_mismatch_sigma_per_s",
        "theta_tau_deg",
        "theta_tau_sigma_deg",
        "drift_deg_per_h",
        "drift_sigma_deg_per_h",
        "method",
        "setting_readout_noise_deg",
    ):
        assert key in s
    assert s["method"] == "ekf" and s["damping_mismatch_per_s"] >= 0 and -90 <= s["theta_tau_deg"] < 90
    # flat values, but for the error model (DESIGN 5.2: the names of the states used) and its evidence
    assert s["error_model"] == list(corr.model.state_names) and isinstance(s["error_model_evidence"], dict)
    flat = {key: value for key, value in s.items() if not key.startswith("error_model")}
    assert pd.Series(flat).map(lambda v: isinstance(v, (int, float, str, bool))).all()
    assert s["gated_samples"] == 0 and "gated" in frame.columns


def test_bad_inputs_are_refused():
    res = sim(PROFILES["constant"], duration=2.0, rate=100.0, reference=ReferenceSegments(()))
    with pytest.raises(InputError, match="no reference samples.*the EKF needs turntable reference"):
        ekf.correct_log(TurntableLog.from_simulation(res))
    with pytest.raises(InputError, match=r"readout_noise_deg must lie in \[1e-09, 90\]"):
        ekf.EkfSettings(readout_noise_deg=0.0)
    with pytest.raises(InputError, match="drift_walk_deg_per_h_per_rt_h must lie in"):
        ekf.EkfSettings(drift_walk_deg_per_h_per_rt_h=-1.0)
    with pytest.raises(InputError, match="drift_walk_deg_per_h_per_rt_h must be a finite number"):
        ekf.EkfSettings(drift_walk_deg_per_h_per_rt_h=math.nan)
    model = ekf.EkfModel.from_settings(ekf.EkfSettings(), bryan_factor=K, readout_noise=SIGMA)
    with pytest.raises(InputError, match="prior must have shapes"):
        ekf.initial_state(model, np.zeros(3))
    with pytest.raises(InputError, match="strictly increasing"):
        ekf.run_filter(
            model, time=np.array([0.0, 0.0]), gyro_angle=np.zeros(2), pattern_angle=np.zeros(2), table_angle=np.zeros(2)
        )


def test_prior_from_a_calibration_corrects_a_log_without_reference():
    # issue 6 builds on this: a saved (x, P) is the prior; no reference at all in the second log
    first = ekf.correct_log(TurntableLog.from_simulation(sim(PROFILES["constant"], duration=30.0, seed=1)))
    x, P = first.parameter_estimate()
    x[0], P[0, :], P[:, 0] = 0.0, 0.0, 0.0
    P[0, 0] = 1e-12  # the second log starts at gyro = table = 0
    res = sim(PROFILES["sine"], duration=30.0, seed=2, reference=ReferenceSegments(()))
    corr = ekf.correct_log(TurntableLog.from_simulation(res), prior=(x, P))
    err = corr.corrected_angle - res.case_angle
    assert np.sqrt(np.mean(err**2)) / SIGMA < 1.5
    assert 0.6 < np.mean(np.abs(err) < corr.corrected_angle_sigma) < 0.76


# --- the corrected angle's sigma (the readout noise is in the output, the table's is not) ----------
def test_without_table_noise_the_sigma_is_the_old_formula():
    model = ekf.EkfModel.from_settings(ekf.EkfSettings(), bryan_factor=K, readout_noise=SIGMA)
    run = ekf.run_filter(model, **_irregular_inputs())
    R, v = model.measurement_variance, run.variance[:, 0]
    assert R == SIGMA**2 and run.updated.any() and not run.updated.all()
    old = np.sqrt(np.where(run.updated, R - v, R + v))
    np.testing.assert_allclose(run.corrected_angle_sigma, old, rtol=1e-12)
    np.testing.assert_allclose(ekf.corrected_angle_sigma(model, run.variance, run.updated), old, rtol=1e-12)


@pytest.mark.parametrize("backend", ["filterpy", "numpy"])
def test_every_implementation_gives_the_same_sigma_with_table_noise(backend):
    model = ekf.EkfModel.from_settings(ekf.EkfSettings(table_noise_deg=0.2), bryan_factor=K, readout_noise=SIGMA)
    inputs = _irregular_inputs()
    fast = ekf.run_filter(model, **inputs)
    ref = ekf.run_filter(model, backend=backend, **inputs)
    np.testing.assert_allclose(fast.corrected_angle_sigma, ref.corrected_angle_sigma, rtol=1e-12)
    # the table's noise is not in the output: between updates sqrt(P_ee + sigma_r^2), not sqrt(P_ee + R)
    predicted = ~fast.updated
    np.testing.assert_allclose(fast.corrected_angle_sigma[predicted], np.sqrt(fast.variance[predicted, 0] + SIGMA**2))


def _coverage(seed, *, table_noise_deg, duration, reference, smooth=False):
    """Fraction of samples after 5 s whose corrected-angle error is inside 1 sigma, and the same for the old formula."""
    res = simulate(
        SEED_GYRO,
        PROFILES["sine"],
        duration=duration,
        sample_rate=500.0,
        reference=ReferenceSegments(reference),
        table_noise=table_noise_deg * DEG,
        rng=np.random.default_rng(seed),
    )
    settings = ekf.EkfSettings(table_noise_deg=table_noise_deg, readout_noise_deg=SIGMA / DEG)
    corr = ekf.correct_log(TurntableLog.from_simulation(res), settings=settings, smooth=smooth)
    late = res.time > 5.0
    err = np.abs(corr.corrected_angle - res.case_angle)[late]
    R, v = corr.model.measurement_variance, corr.state_variance[:, 0]
    old = np.sqrt(np.where(corr.run.updated, R - v, R + v))[late]
    return np.mean(err < corr.corrected_angle_sigma[late]), np.mean(err < old)


@pytest.mark.parametrize("table_noise_deg", [0.0, 0.2])
def test_the_sigma_covers_the_error_with_and_without_table_noise(table_noise_deg):
    reference = ((0.0, 20.0), (40.0, 45.0))
    inside, old_inside = np.array(
        [
            _coverage(100 + seed, table_noise_deg=table_noise_deg, duration=60.0, reference=reference)
            for seed in range(4)
        ]
    ).T
    assert 0.62 < min(inside) and max(inside) < 0.74, inside
    if table_noise_deg:  # the formula without the table-noise term was far too cautious (measured 0.988)
        assert min(old_inside) > 0.95


def test_the_smoothed_sigma_covers_the_error_with_table_noise():
    # the smoothed estimate is orthogonal to every measurement: the same formula with the smoothed P_ee
    reference = ((0.0, 10.0), (20.0, 25.0))
    inside = [
        _coverage(200 + seed, table_noise_deg=0.2, duration=30.0, reference=reference, smooth=True)[0]
        for seed in range(2)
    ]
    assert 0.62 < min(inside) and max(inside) < 0.74, inside
