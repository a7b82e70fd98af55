"""Low rates near lock-in: the pickoff term must not cancel the readout noise (cvgnav.ekf_pickoff_angle).

At 2.5-4 deg/s the pattern angle sweeps only part of a cycle; with the pickoff term evaluated
at the sample's own noisy theta, ``model=auto`` chose harmonic4 + pickoff_error on ideal logs,
came out below the readout-noise floor (it subtracted noise) and inconsistent.
"""

import numpy as np
import pandas as pd
import pytest

from cvgnav import ekf
from cvgnav.ekf_pickoff_angle import drift_angle, pickoff_angles, run_pickoff_angles
from cvgnav.logio import TurntableLog, read_log
from cvgnav.params import SEED_GYRO
from cvgnav.profiles import ConstantRate, ReferenceSegments, SineRate
from cvgnav.simulate import simulate
from cvgnav.stream import correct_stream
from cvgnav.units import DEG

K = SEED_GYRO.bryan_factor
PICKOFF = SEED_GYRO.replace(pickoff_gain_asymmetry=0.002, theta_pickoff=20 * DEG)


def _sim(params, profile, *, seed, duration=60.0, sample_rate=500.0, reference=None):
    return simulate(
        params,
        profile,
        duration=duration,
        sample_rate=sample_rate,
        reference=reference,
        rng=np.random.default_rng(seed),
    )


def _floor_ratio(corr, res):
    late = res.time > 5.0
    return float(np.sqrt(np.mean((corr.corrected_angle - res.case_angle)[late] ** 2)) / res.params.readout_noise)


@pytest.mark.parametrize(("rate", "seed"), [(2.5, 1), (3.0, 1), (3.0, 2), (4.0, 3)])
def test_ideal_low_rate_logs_keep_the_base_model_at_the_floor(rate, seed):
    # 60 s at 500 Hz: theta sweeps 56-90 deg, a part of a 2 theta cycle (the case that failed)
    res = _sim(SEED_GYRO, ConstantRate(rate * DEG), seed=seed)
    corr = ekf.correct_log(TurntableLog(frame=res.to_frame(), params=res.params))
    s = corr.summary()
    assert s["error_model_evidence"]["model"] == "base"
    assert s["consistent"] is True
    assert 0.95 < _floor_ratio(corr, res) <= 1.05
    assert s["damping_mismatch_per_s"] == pytest.approx(SEED_GYRO.damping_mismatch, rel=0.01)


def test_a_real_pickoff_asymmetry_at_a_low_varying_rate_is_still_found():
    res = _sim(PICKOFF, SineRate(4 * DEG, 2.5 * DEG, 40.0), seed=1, duration=120.0)
    corr = ekf.correct_log(TurntableLog(frame=res.to_frame(), params=res.params))
    s = corr.summary()
    assert "pickoff_error" in s["error_model_evidence"]["model"]
    assert "harmonic4" not in s["error_model_evidence"]["model"]
    assert s["consistent"] is True
    assert _floor_ratio(corr, res) <= 1.05
    delta, sigma = s["pickoff_gain_asymmetry"], s["pickoff_gain_asymmetry_sigma"]
    assert abs(delta - 0.002) < 3 * sigma < 0.001


def test_the_pickoff_angle_is_extrapolated_from_the_rows_before_and_its_noise_is_not_the_rows_own():
    res = _sim(SEED_GYRO, ConstantRate(3 * DEG), seed=5, duration=20.0)
    model = ekf.EkfModel.from_settings(
        ekf.EkfSettings(estimate_pickoff_error=True), bryan_factor=K, readout_noise=SEED_GYRO.readout_noise
    )
    theta = res.measured_pattern_angle
    th = run_pickoff_angles(model, res.time, theta, ekf.initial_state(model))
    assert th[0] == theta[0] and th[1] == theta[0]
    dt = np.diff(res.time)
    np.testing.assert_allclose(th[2:], theta[1:-1] + (theta[1:-1] - theta[:-2]) * dt[1:] / dt[:-1], rtol=0, atol=1e-15)
    # no lag: against the true pattern angle it is as good on average as the logged one
    assert abs(np.mean(th[2:] - res.pattern_angle[2:])) < 3 * np.sqrt(5.0) * K * SEED_GYRO.readout_noise / np.sqrt(
        th.size
    )
    # the logged theta carries the indicated angle's readout noise: -k n, correlation -1 with n;
    # the previous row's carries none of it (seeded: |r| < 4/sqrt(N))
    n = theta - res.pattern_angle
    mine = (th - res.pattern_angle)[1:] - np.mean((th - res.pattern_angle)[1:])
    own = n[1:] - n[1:].mean()
    assert np.corrcoef(own, n[1:])[0, 1] == pytest.approx(1.0)
    assert abs(np.corrcoef(mine, own)[0, 1]) < 4 / np.sqrt(own.size)
    # a dropout: the first row after it takes its own theta; chunks give the whole log's angles
    t = res.time.copy()
    t[3000:] += 2.0
    whole = pickoff_angles(t, theta, ekf.initial_state(model).kernel_carry(), model.bridge_gap)
    assert whole[3000] == theta[3000]  # the first row after the dropout: its own, then the gap's mean rate
    assert whole[3001] == theta[3000] + (theta[3000] - theta[2999]) * ((t[3001] - t[3000]) / (t[3000] - t[2999]))
    run = ekf.run_filter(model, time=t[:3000], gyro_angle=res.gyro_angle[:3000], pattern_angle=theta[:3000],
                         table_angle=res.table_angle[:3000])  # fmt: skip
    rest = pickoff_angles(t[3000:], theta[3000:], run.final_state.kernel_carry(), model.bridge_gap)
    np.testing.assert_array_equal(np.concatenate([run.pickoff_angle, rest]), whole)
    # a model without the pickoff states reads theta itself
    base = ekf.EkfModel.from_settings(ekf.EkfSettings(), bryan_factor=K, readout_noise=SEED_GYRO.readout_noise)
    assert run_pickoff_angles(base, res.time, theta, ekf.initial_state(base)) is theta


def test_the_pickoff_model_streamed_in_chunks_gives_the_whole_log_numbers(tmp_path):
    res = _sim(PICKOFF, SineRate(60 * DEG, 50 * DEG, 8.0), seed=2, duration=30.0, sample_rate=200.0,
               reference=ReferenceSegments(((0.0, 12.0), (20.0, 24.0))))  # fmt: skip
    frame = res.to_frame()
    keep = ~((res.time > 15.0) & (res.time < 16.5))  # a dropout, bridged
    path = tmp_path / "log.csv"
    frame[keep].to_csv(path, index=False)
    settings = ekf.EkfSettings(readout_noise_deg=0.087, model="base+pickoff_error")
    whole = ekf.correct_log(read_log(path), settings=settings)
    out = tmp_path / "streamed.csv"
    streamed_result = correct_stream(path, out, settings=settings, chunk_rows=777, progress=False, states=True)
    streamed = pd.read_csv(out)
    expected = whole.to_frame()
    np.testing.assert_allclose(streamed["corrected_angle_deg"], expected["corrected_angle_deg"], rtol=0, atol=1e-12)
    np.testing.assert_allclose(streamed["corrected_angle_sigma_deg"], expected["corrected_angle_sigma_deg"], rtol=1e-12)
    s, w = streamed_result.summary(), whole.summary()
    assert s["pickoff_gain_asymmetry"] == pytest.approx(w["pickoff_gain_asymmetry"], rel=1e-12)


@pytest.mark.parametrize("backend", ["filterpy", "numpy", "online"])
def test_every_path_evaluates_the_pickoff_term_alike_across_a_dropout(backend):
    res = _sim(PICKOFF, SineRate(60 * DEG, 50 * DEG, 8.0), seed=3, duration=12.0, sample_rate=100.0,
               reference=ReferenceSegments(((0.0, 6.0), (9.0, 12.0))))  # fmt: skip
    keep = ~((res.time > 7.0) & (res.time < 8.0))
    t, gyro, theta, table = (a[keep] for a in (res.time, res.gyro_angle, res.measured_pattern_angle, res.table_angle))
    model = ekf.EkfModel.from_settings(
        ekf.EkfSettings(estimate_pickoff_error=True, harmonic4=True), bryan_factor=K, readout_noise=0.087 * DEG
    )
    run = ekf.run_filter(model, time=t, gyro_angle=gyro, pattern_angle=theta, table_angle=table, keep_full=True)
    if backend == "online":  # online, the rate after the gap is unknown: ekf_run.step's numbers
        from cvgnav.online import OnlineFilter

        kf, state, steps = OnlineFilter(model), ekf.initial_state(model), []
        angle = np.array([kf.step(t[i], gyro[i], theta[i], table[i]) for i in range(t.size)])
        for i in range(t.size):
            state, out = ekf.step(state, model, time=t[i], gyro_angle=gyro[i], pattern_angle=theta[i],
                                  table_angle=table[i])  # fmt: skip
            steps.append(out.corrected_angle)
        np.testing.assert_allclose(angle, steps, rtol=0, atol=1e-12)
        before = t < 7.0  # and the whole log's before the dropout
        np.testing.assert_allclose(angle[before], run.corrected_angle[before], rtol=0, atol=1e-12)
        return
    other = ekf.run_filter(model, time=t, gyro_angle=gyro, pattern_angle=theta, table_angle=table, backend=backend)
    np.testing.assert_array_equal(other.pickoff_angle, run.pickoff_angle)
    assert np.max(np.abs(other.x - run.x) / np.sqrt(run.variance)) < 1e-10
    np.testing.assert_allclose(other.corrected_angle, run.corrected_angle, rtol=0, atol=1e-12)
    np.testing.assert_allclose(other.corrected_angle_sigma, run.corrected_angle_sigma, rtol=1e-10, atol=1e-9 * DEG)


def test_the_drift_angle_removes_the_pickoffs_angle_error_from_the_logged_theta():
    # the simulator's readout: theta_m = theta - (delta/2) sin 2(theta - theta_g) + v (docs/error_model.md 2)
    delta, theta_g = 0.01, 20 * DEG
    params = SEED_GYRO.replace(pickoff_gain_asymmetry=delta, theta_pickoff=theta_g)
    res = _sim(params, SineRate(60 * DEG, 40 * DEG, 8.0), seed=7, duration=20.0)
    model = ekf.EkfModel.from_settings(
        ekf.EkfSettings(estimate_pickoff_error=True), bryan_factor=K, readout_noise=SEED_GYRO.readout_noise
    )
    ix = model.state_index()
    x = np.zeros(model.dim)
    x[ix.pickoff_error_cos], x[ix.pickoff_error_sin] = delta / 2 * np.cos(2 * theta_g), delta / 2 * np.sin(2 * theta_g)
    pickoff = np.sin(2 * (res.pattern_angle - theta_g))
    raw = res.measured_pattern_angle - res.pattern_angle
    fixed = np.array([drift_angle(a, x, ix) for a in res.measured_pattern_angle]) - res.pattern_angle
    assert np.corrcoef(raw, pickoff)[0, 1] < -0.5  # the pickoff's error: delta/2 = 2.9 k sigma_r here
    assert abs(np.corrcoef(fixed, pickoff)[0, 1]) < 4 / np.sqrt(raw.size)
    assert np.std(fixed) == pytest.approx(K * SEED_GYRO.readout_noise, rel=0.03)
    base = ekf.EkfModel.from_settings(ekf.EkfSettings(), bryan_factor=K, readout_noise=SEED_GYRO.readout_noise)
    assert drift_angle(0.3, np.zeros(base.dim), base.state_index()) == 0.3
