"""Consistency statistics and the Monte Carlo runner: the EKF's covariance tells the truth."""

import re
from concurrent.futures import ProcessPoolExecutor, ThreadPoolExecutor

import numpy as np
import pytest
from scipy import stats

from cvgnav import consistency as cs
from cvgnav import ekf, innovations
from cvgnav.errors import InputError
from cvgnav.logio import TurntableLog
from cvgnav.params import SEED_GYRO
from cvgnav.profiles import ConstantRate, RateSteps, ReferenceSegments, SineRate
from cvgnav.simulate import simulate
from cvgnav.units import DEG

SPEC = cs.MonteCarloSpec(duration=20.0, sample_rate=100.0)


def test_chi2_bounds_closed_forms():
    lo, hi = cs.chi2_bounds(1)
    assert lo == pytest.approx(0.000982069, rel=1e-5) and hi == pytest.approx(5.023886, rel=1e-6)
    lo, hi = cs.chi2_bounds(4, 50)
    assert lo == pytest.approx(stats.chi2.ppf(0.025, 200) / 50) and hi == pytest.approx(stats.chi2.ppf(0.975, 200) / 50)
    assert lo < 4 < hi
    with pytest.raises(InputError):
        cs.chi2_bounds(0)


def test_nees_against_a_direct_inverse():
    rng = np.random.default_rng(0)
    A = rng.normal(size=(6, 3, 3))
    P = A @ A.transpose(0, 2, 1) + np.eye(3)
    e = rng.normal(size=(6, 3))
    direct = np.einsum("ni,nij,nj->n", e, np.linalg.inv(P), e)
    assert np.allclose(cs.nees(e, P), direct, rtol=1e-12)


def test_quality_factor_mismatch_inverts_the_damping_mismatch():
    for d in (0.0, 1e-4, 0.0139665, 0.3):
        p = SEED_GYRO.replace(quality_factor_mismatch=cs.quality_factor_mismatch_for(SEED_GYRO, d))
        assert p.damping_mismatch == pytest.approx(d, rel=1e-12, abs=1e-18)


def test_monte_carlo_nees_inside_the_chi2_bounds_truth_from_prior():
    result = cs.run_monte_carlo(SPEC, runs=60, seed=2024)
    lo, hi = result.nees_bounds()
    assert result.runs == 60 and result.dim == 4
    assert result.nees_fraction_inside() >= 0.90, (lo, hi, result.average_nees)
    assert result.nis_fraction_inside() >= 0.90
    # the estimated parameters scatter like their reported sigma
    for z in (result.damping_mismatch_error, result.theta_tau_error):
        assert abs(np.mean(z)) < 3 / np.sqrt(z.size) and 0.75 < np.std(z) < 1.25


def test_monte_carlo_nees_on_the_seed_gyro():
    # the thesis's gyro, theta_tau drawn at random: the diffuse prior makes the very first
    # epochs over-cautious (NEES below the band), which the 90 % criterion must absorb
    spec = cs.MonteCarloSpec(
        duration=20.0, sample_rate=100.0, truth_from_prior=False, profile=SineRate(120 * DEG, 90 * DEG, 10.0)
    )
    result = cs.run_monte_carlo(spec, runs=50, seed=7)
    assert result.nees_fraction_inside() >= 0.90


def test_an_overconfident_filter_fails_the_nees_test():
    # the test has teeth: tell the filter the readout noise is half what it is
    spec = cs.MonteCarloSpec(
        duration=20.0,
        sample_rate=100.0,
        settings=ekf.EkfSettings(readout_noise_deg=0.5 * SEED_GYRO.readout_noise / DEG),
    )
    result = cs.run_monte_carlo(spec, runs=50, seed=2024)
    assert result.nees_fraction_inside() < 0.2
    assert np.mean(result.average_nees) > result.nees_bounds()[1]


def test_monte_carlo_is_deterministic_whatever_the_executor():
    serial = cs.run_monte_carlo(SPEC, runs=6, seed=99)
    with ThreadPoolExecutor(max_workers=3) as pool:
        threads = cs.run_monte_carlo(SPEC, runs=6, seed=99, executor=pool)
    with ProcessPoolExecutor(max_workers=2) as pool:
        procs = cs.run_monte_carlo(SPEC, runs=6, seed=99, executor=pool)
    for other in (threads, procs):
        assert np.array_equal(serial.nees, other.nees)
        assert np.array_equal(serial.nis, other.nis, equal_nan=True)
    different = cs.run_monte_carlo(SPEC, runs=6, seed=100)
    assert not np.array_equal(serial.nees, different.nees)
    # run i is child i of the root seed: the first runs of a larger experiment are the same runs
    assert np.array_equal(cs.run_monte_carlo(SPEC, runs=3, seed=99).nees, serial.nees[:3])


def test_nis_on_one_long_run():
    res = simulate(
        SEED_GYRO,
        SineRate(120 * DEG, 90 * DEG, 10.0),
        duration=300.0,
        sample_rate=200.0,
        reference=ReferenceSegments(None),
        rng=np.random.default_rng(31),
    )
    # the filter's R is the true readout noise here: with 60 000 updates the band on the mean NIS
    # is +-1.1 %, finer than the +-0.7 % (2 sigma) accuracy of the noise estimated from the log
    known = ekf.EkfSettings(readout_noise_deg=SEED_GYRO.readout_noise / DEG)
    corr = ekf.correct_log(TurntableLog.from_simulation(res), settings=known)
    test = cs.nis_test(corr.run.innovation, corr.run.innovation_variance, window=500)
    assert test.updates == res.time.size
    assert test.inside, (test.mean, test.bounds)
    assert test.window_fraction_inside >= 0.90
    # and fails when the filter's R is wrong by 20 %
    bad = ekf.correct_log(
        TurntableLog.from_simulation(res),
        settings=ekf.EkfSettings(readout_noise_deg=0.8 * SEED_GYRO.readout_noise / DEG),
    )
    assert not cs.nis_test(bad.run.innovation, bad.run.innovation_variance).inside
    # with the estimated noise the NIS is right to the estimator's accuracy
    auto = ekf.correct_log(TurntableLog.from_simulation(res))
    assert abs(cs.nis_test(auto.run.innovation, auto.run.innovation_variance).mean - 1.0) < 0.03


def test_true_states_follow_the_model_layout():
    from cvgnav.consistency import true_states

    params = SEED_GYRO.replace(drift=2.0 * DEG / 3600)
    res = simulate(
        params, SineRate(120 * DEG, 90 * DEG, 10.0), duration=5.0, sample_rate=100.0, rng=np.random.default_rng(4)
    )
    settings = ekf.EkfSettings(harmonic4=True, estimate_bryan_factor_error=True)
    model = ekf.EkfModel.from_settings(settings, bryan_factor=0.9 * params.bryan_factor, readout_noise=1e-3)
    truth = true_states(res, model, pattern_angle_logged=False, table_offset=0.01)
    assert truth.shape == (res.time.size, model.dim)
    column = dict(zip(model.state_names, truth.T, strict=True))
    # the angle error is the indicated minus the true case angle, without the readout noise
    noise = res.gyro_angle - res.case_angle - 0.01 - column["angle_error"]
    assert abs(np.std(noise) / params.readout_noise - 1) < 0.1 and abs(
        np.mean(noise)
    ) < 4 * params.readout_noise / np.sqrt(noise.size)
    th = params.theta_tau - res.pattern_angle[0]  # relative to the first sample: no pattern angle logged
    assert column["damping_mismatch_cos"][0] == pytest.approx(params.damping_mismatch * np.cos(2 * th), rel=1e-14)
    assert column["damping_mismatch_sin"][-1] == pytest.approx(params.damping_mismatch * np.sin(2 * th), rel=1e-14)
    assert np.all(column["drift"] == params.drift) and not column["harmonic4_cos"].any()
    assert column["bryan_factor_error"][0] == pytest.approx(1 / 0.9 - 1, rel=1e-14)
    logged = true_states(res, model)
    assert not logged[:, model.index("bryan_factor_error")].any()


# --- the running consistency test of one run (cvgnav.innovations) ------------------------------
def _white(n, rng, gaps=50):
    y = rng.standard_normal(n + gaps)
    y[rng.choice(n + gaps, gaps, replace=False)] = np.nan  # samples without reference
    t = np.arange(n + gaps) * 0.01
    return {
        "time": t,
        "gyro_angle": 2.0 * t,
        "table_angle": 2.0 * t,
        "innovation": 3e-3 * y,
        "innovation_variance": np.full(n + gaps, 9e-6),
        "lock_in": np.zeros(n + gaps, bool),
    }


def test_window_count_is_binomial():
    assert cs.window_count(np.ones(0), 20, level=0.01) == (0, 0)
    means = np.r_[np.ones(95), np.full(5, 3.0)]
    outside, allowed = cs.window_count(means, 500, level=0.01)
    assert outside == 5 and allowed == int(stats.binom.ppf(0.99, 100, 0.05))
    rng = np.random.default_rng(3)
    y = rng.standard_normal(50_000)
    test = cs.nis_test(y, np.ones_like(y), window=500, level=0.01)
    assert test.windows_consistent and test.window_fraction_inside == 1 - test.windows_outside / 100


def test_the_monitor_is_the_direct_formulas_whatever_the_chunks():
    rng = np.random.default_rng(11)
    assert [innovations.window_size(n) for n in (19, 600, 5000, 12_499, 12_500, 10**7)] == [20, 20, 240, 500, 500, 500]
    for n in (30, 601, 5000, 30_001):
        data = _white(n, rng)
        whole = innovations.InnovationMonitor()
        whole.add(**data)
        a = whole.result()
        chunked = innovations.InnovationMonitor()
        for part in np.array_split(np.arange(n + 50), 7):
            chunked.add(**{key: value[part] for key, value in data.items()})
        b = chunked.result()
        nu = data["innovation"] / np.sqrt(data["innovation_variance"])
        nu = nu[np.isfinite(nu)]
        assert a.updates == b.updates == n
        assert a.mean_nis == pytest.approx(np.mean(nu * nu), rel=1e-13)
        assert b.mean_nis == pytest.approx(a.mean_nis, rel=1e-13)
        w = innovations.window_size(n)
        m = n // w
        np.testing.assert_allclose(a.window_nis, (nu[: m * w] ** 2).reshape(m, w).mean(axis=1), rtol=1e-13)
        np.testing.assert_array_equal(a.window_nis, b.window_nis)
        np.testing.assert_allclose(a.window_table_rate, 2.0, rtol=1e-12)
        c = nu - nu.mean()
        lags = np.arange(1, min(20, n // 5) + 1)
        r = np.array([np.dot(c[:-k], c[k:]) for k in lags]) / np.dot(c, c)
        np.testing.assert_allclose(a.autocorrelation, r, rtol=0, atol=1e-13)
        np.testing.assert_allclose(b.autocorrelation, r, rtol=0, atol=1e-13)
        q = n * (n + 2) * np.sum(r * r / (n - lags))
        assert a.ljung_box == pytest.approx(q, rel=1e-9)
        assert a.whiteness_p_value == pytest.approx(stats.chi2.sf(q, lags.size), rel=1e-9)
    empty = innovations.InnovationMonitor().result()
    assert empty.updates == 0 and empty.consistent is None and empty.summary()["mean_nis"] is None


def test_the_mean_nis_bounds_know_the_readout_noise_was_estimated():
    # the constants of the bounds' degrees of freedom, by Monte Carlo on white noise
    from cvgnav.noise import estimate_readout_noise

    rng = np.random.default_rng(5)
    n, runs = 4000, 600
    same, other, estimate = [], [], []
    for _ in range(runs):
        v, w = rng.standard_normal(n), rng.standard_normal(n)
        s2 = estimate_readout_noise(v) ** 2
        estimate.append(s2)
        same.append(np.mean(v * v) / s2)
        other.append(np.mean(w * w) / s2)
    # the sample variances of 600 draws are good to about 6 % (1 sigma)
    assert n * np.var(estimate) == pytest.approx(innovations.READOUT_NOISE_VARIANCE, rel=0.25)
    assert n * np.var(same) == pytest.approx(
        2 + innovations.READOUT_NOISE_VARIANCE - 2 * innovations.READOUT_NOISE_COVARIANCE, rel=0.25
    )
    assert n * np.var(other) == pytest.approx(2 + innovations.READOUT_NOISE_VARIANCE, rel=0.25)
    # and the monitor's bounds are those of that variance
    data = _white(n, rng, gaps=0)
    given, estimated, elsewhere = (innovations.InnovationMonitor(noise_samples=m) for m in (None, n, 10**9))
    for monitor in (given, estimated, elsewhere):
        monitor.add(**data)
    assert given.result().mean_nis_bounds == pytest.approx(cs.chi2_bounds(1, n, probability=1 - 0.01 / 4))
    lo, hi = estimated.result().mean_nis_bounds
    dof = 2 / (2 / n + innovations.READOUT_NOISE_VARIANCE / n - 4 / n)
    assert (lo, hi) == pytest.approx((stats.chi2.ppf(0.00125, dof) / dof, stats.chi2.ppf(0.99875, dof) / dof))


def test_the_gate_count_is_a_part_of_the_test():
    rng = np.random.default_rng(2)
    data = _white(20_000, rng, gaps=0)
    gated = np.zeros(20_000, bool)
    for count, passes in ((0, True), (1, True), (40, False)):
        gated[:count] = True
        monitor = innovations.InnovationMonitor(gate_probability=1 - 1e-6)
        monitor.add(**data, gated=gated)
        test = monitor.result()
        assert test.parts["gate"] is passes and test.gated == count
        assert test.gated_allowed == int(stats.binom.ppf(1 - 0.01 / 4, 20_000 + count, 1e-6))


def _ideal_consistency(runs, duration, sample_rate, seed0):
    outcomes = []
    for j, profile in enumerate(
        (
            ConstantRate(180 * DEG),
            RateSteps((90 * DEG, -180 * DEG, 270 * DEG), duration / 3),
            SineRate(120 * DEG, 90 * DEG, 10.0),
        )
    ):
        for i in range(runs):
            res = simulate(
                SEED_GYRO,
                profile,
                duration=duration,
                sample_rate=sample_rate,
                rng=np.random.default_rng(seed0 + 1000 * j + i),
            )
            s = ekf.correct_log(TurntableLog.from_simulation(res)).summary()
            outcomes.append((s["consistent"], s["error_model_evidence"]["winner"]))
    return outcomes


def test_ideal_resonator_logs_are_consistent():
    # 12 seeded runs at the 1 % level: one false alarm would already be a 11 % event
    outcomes = _ideal_consistency(4, 20.0, 200.0, seed0=500)
    assert sum(not ok for ok, _ in outcomes) <= 1
    assert all(winner == "base" for _, winner in outcomes)


@pytest.mark.slow
def test_the_false_alarm_rate_on_ideal_resonator_logs():
    # 40 seeded runs of each profile, the seed gyro for 60 s at 500 Hz (docs/model_selection.md): measured
    # 120 of 120 consistent, base chosen in all
    outcomes = _ideal_consistency(40, 60.0, 500.0, seed0=10_000)
    assert sum(ok for ok, _ in outcomes) >= 0.95 * len(outcomes)
    assert all(winner == "base" for _, winner in outcomes)


@pytest.mark.parametrize(("amplitude", "rate"), [("loop", 10), ("loop", 20), ("loop", 30), ("ideal", 20)])
def test_a_quadrature_off_run_in_its_dead_zone_is_not_consistent(amplitude, rate):
    from cvgnav.averaged import ControlLoops

    res = simulate(
        SEED_GYRO,
        ConstantRate(rate * DEG),
        duration=30.0,
        sample_rate=200.0,
        controls=ControlLoops(amplitude, "off"),
        rng=np.random.default_rng(rate),
    )
    corr = ekf.correct_log(TurntableLog.from_simulation(res))
    assert corr.summary()["consistent"] is False
    assert any(w.startswith("a dead zone:") and "quadrature" in w for w in corr.warnings)
    assert any("does not describe this log" in w for w in corr.warnings)


def test_a_4theta_harmonic_under_the_base_model_is_not_consistent():
    params = SEED_GYRO.replace(damping_harmonic4=0.002)
    res = simulate(params, ConstantRate(180 * DEG), duration=60.0, sample_rate=500.0, rng=np.random.default_rng(1))
    log = TurntableLog.from_simulation(res)
    forced = ekf.correct_log(log, settings=ekf.EkfSettings(model="base"))
    # only 3.5 % above the noise floor, and still caught
    late = res.time > 5
    rms = np.sqrt(np.mean((forced.corrected_angle - res.case_angle)[late] ** 2)) / params.readout_noise
    assert rms < 1.05 and forced.summary()["consistent"] is False
    assert ekf.correct_log(log).summary()["consistent"] is True


@pytest.mark.parametrize("scale", [0.8, 1.25])
def test_a_wrong_readout_noise_is_not_consistent(scale):
    res = simulate(SEED_GYRO, duration=20.0, sample_rate=200.0, rng=np.random.default_rng(3))
    settings = ekf.EkfSettings(readout_noise_deg=scale * SEED_GYRO.readout_noise / DEG)
    test = ekf.correct_log(TurntableLog.from_simulation(res), settings=settings).consistency
    assert test.consistent is False and not test.parts["mean_nis"]
    right = ekf.EkfSettings(readout_noise_deg=SEED_GYRO.readout_noise / DEG)
    assert ekf.correct_log(TurntableLog.from_simulation(res), settings=right).consistency.consistent is True


def test_a_column_in_the_wrong_unit_is_named():
    res = simulate(SEED_GYRO, duration=20.0, sample_rate=200.0, rng=np.random.default_rng(4))
    frame = res.to_frame()
    frame["gyro_angle_deg"] *= DEG  # radians written as degrees
    corr = ekf.correct_log(TurntableLog(frame=frame, params=res.params))
    assert corr.summary()["consistent"] is False
    (unit,) = [w for w in corr.warnings if "wrong unit" in w]
    assert float(re.search(r"moves ([0-9.]+) times", unit).group(1)) == pytest.approx(DEG, rel=0.01)
    assert "gyro_angle_deg in radians" in unit
    assert not any(w.startswith("lock-in:") for w in corr.warnings)


def test_true_states_carry_the_damping_harmonic():
    params = SEED_GYRO.replace(damping_harmonic4=0.003, theta_tau4=10 * DEG)
    res = simulate(params, duration=2.0, sample_rate=100.0, theta0=0.2, rng=np.random.default_rng(4))
    model = ekf.EkfModel.from_settings(
        ekf.EkfSettings(harmonic4=True), bryan_factor=params.bryan_factor, readout_noise=1e-3
    )
    column = dict(zip(model.state_names, cs.true_states(res, model).T, strict=True))
    assert column["harmonic4_cos"][0] == pytest.approx(0.003 * np.cos(40 * DEG), rel=1e-14)
    relative = dict(zip(model.state_names, cs.true_states(res, model, pattern_angle_logged=False).T, strict=True))
    th4 = 10 * DEG - res.pattern_angle[0]
    assert relative["harmonic4_sin"][0] == pytest.approx(0.003 * np.sin(4 * th4), rel=1e-14)


def test_the_held_angle_truth_is_each_segments_first_case_angle():
    stationary = np.array([0, 1, 1, 0, 0, 1, 1, 1, 0])
    angle = np.arange(9.0) * 0.1
    expected = [0.0, 0.1, 0.1, 0.1, 0.1, 0.5, 0.5, 0.5, 0.5]
    np.testing.assert_array_equal(cs.held_angle_truth(stationary, angle), expected)
    # a log that starts still holds its first angle from the first row
    np.testing.assert_array_equal(cs.held_angle_truth(np.array([1, 1, 0]), np.array([0.3, 0.3, 0.4])), [0.3] * 3)


def test_a_long_run_with_efforts_converges_to_the_truth_of_every_state():
    """true_states against the filter itself: 30 s with efforts, g = 0.05, a temperature ramp, still segments.

    Every one of the 11 states ends within 4 sigma of its truth (measured |z| <= 1.32 at 30 s, seed 3);
    a truth without the (1 + g) of d or with g (c, s) of the wrong sign is hundreds of sigma off.
    """
    from cvgnav.simulate import parse_temperature

    p = SEED_GYRO.replace(effort_noise=1e-3, actuator_gain_error=0.05, mean_decay_rate_per_c=2e-4)
    profile = RateSteps((0.0, 120 * DEG, 0.0, -90 * DEG, 0.0, 150 * DEG), 5.0)
    ramp = parse_temperature("ramp:20,40")
    res = simulate(p, profile, duration=30.0, sample_rate=100.0, rng=np.random.default_rng(3), efforts=True,
                   reference=ReferenceSegments(((0.0, 12.0),)), temperature=ramp)  # fmt: skip
    settings = ekf.EkfSettings(estimate_actuator_gain_error=True, effort_noise_per_s=1e-3)
    run = ekf.correct(
        time=res.time, gyro_angle=res.gyro_angle, pattern_angle=res.measured_pattern_angle,
        table_angle=res.table_angle, bryan_factor=p.bryan_factor, settings=settings,
        amplitude_effort=res.efforts[:, 0], quadrature_effort=res.efforts[:, 1], stationary=res.stationary,
    ).run  # fmt: skip
    names = run.model.state_names
    assert {"mean_decay", "mean_decay_rate", "effort_offset_cos", "frequency_mismatch_sin", "held_angle"} <= set(names)
    truth = cs.true_states(res, run.model)
    z = dict(zip(names, (run.x[-1] - truth[-1]) / np.sqrt(run.variance[-1]), strict=True))
    assert all(abs(v) < 4 for v in z.values()), z
    column = dict(zip(names, truth[-1], strict=True))
    sigma = dict(zip(names, np.sqrt(run.variance[-1]), strict=True))
    # the truths are the physical ones: d's rate is the ramp's (1 + g) 2 d(1/tau)/dt, the held angle 150 deg
    assert column["mean_decay_rate"] == pytest.approx(1.05 * 2 * 2e-4 * 20 / 30, rel=1e-6)
    assert column["held_angle"] == pytest.approx(150 * DEG, rel=1e-12)
    i = names.index("mean_decay")
    assert abs(run.x[-1, i] - column["mean_decay"] / 1.05) > 100 * sigma["mean_decay"]  # the comparison can fail
    i = names.index("effort_offset_cos")
    assert abs(run.x[-1, i] + column["effort_offset_cos"]) > 10 * sigma["effort_offset_cos"]
