"""Consistency statistics and the Monte Carlo runner: the EKF's covariance tells the truth."""

from concurrent.futures import ProcessPoolExecutor, ThreadPoolExecutor

import numpy as np
import pytest
from scipy import stats

from cvgnav import consistency as cs
from cvgnav import ekf
from cvgnav.errors import InputError
from cvgnav.logio import TurntableLog
from cvgnav.params import SEED_GYRO
from cvgnav.profiles import ReferenceSegments, SineRate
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
