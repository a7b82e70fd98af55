"""cvgnav.monte_carlo: Monte Carlo on the averaged or the fast model, the same numbers on any engine."""

import importlib.util
import multiprocessing
from concurrent.futures import ProcessPoolExecutor

import numpy as np
import pytest
from scipy import stats

from cvgnav import consistency
from cvgnav.cli import main
from cvgnav.ekf_model import EkfSettings, active_states
from cvgnav.errors import InputError
from cvgnav.monte_carlo import MonteCarloSpec, run_monte_carlo
from cvgnav.params import SEED_GYRO
from cvgnav.profiles import ConstantRate, RateSteps, ReferenceSegments, SineRate
from cvgnav.simulate import simulate
from cvgnav.units import DEG, DEG_PER_H

TINY = {"duration": 2.0, "sample_rate": 50.0, "epoch_stride": 5, "profile": SineRate(120 * DEG, 60 * DEG, 2.0)}
FAST = {"model": "fast", "truth_from_prior": False, **TINY}


def test_a_spec_names_a_simulator_it_has():
    assert MonteCarloSpec().model == "averaged"
    assert MonteCarloSpec(**FAST).model == "fast"
    with pytest.raises(InputError, match="Monte Carlo model must be one of averaged, fast, got 'pendulum'"):
        MonteCarloSpec(model="pendulum")
    # the fast model carries the drift (docs/fast_model.md): a truth with one, drawn or given, is a fast-model truth
    assert MonteCarloSpec(model="fast").truth_from_prior
    assert MonteCarloSpec(**{**FAST, "params": SEED_GYRO.replace(drift=DEG_PER_H)}).params.drift == DEG_PER_H
    with pytest.raises(InputError, match="runs must be an integer >= 1, got 0"):
        run_monte_carlo(MonteCarloSpec(**TINY), runs=0)


def test_the_averaged_model_gives_the_consistency_runners_numbers_bit_for_bit():
    spec = {**TINY, "reference": ReferenceSegments(((0.0, 1.0),))}
    ours = run_monte_carlo(MonteCarloSpec(**spec), runs=5, seed=7, progress=False)
    theirs = consistency.run_monte_carlo(consistency.MonteCarloSpec(**spec), runs=5, seed=7, progress=False)
    np.testing.assert_array_equal(ours.nees, theirs.nees)
    np.testing.assert_array_equal(ours.nis, theirs.nis)
    np.testing.assert_array_equal(ours.damping_mismatch_error, theirs.damping_mismatch_error)
    np.testing.assert_array_equal(ours.theta_tau_error, theirs.theta_tau_error)
    assert (ours.dim, ours.seed) == (theirs.dim, theirs.seed)


@pytest.fixture(scope="module")
def fast_serial():
    return run_monte_carlo(MonteCarloSpec(**FAST), runs=4, seed=3, progress=False)


def test_the_fast_model_runs_are_the_same_on_a_pool_of_two(fast_serial):
    spec = MonteCarloSpec(**FAST)
    with ProcessPoolExecutor(max_workers=2, mp_context=multiprocessing.get_context("spawn")) as pool:
        pooled = run_monte_carlo(spec, runs=4, seed=3, executor=pool, progress=False)
    np.testing.assert_array_equal(pooled.nees, fast_serial.nees)
    np.testing.assert_array_equal(pooled.nis, fast_serial.nis)
    np.testing.assert_array_equal(pooled.theta_tau_error, fast_serial.theta_tau_error)


@pytest.mark.skipif(
    importlib.util.find_spec("distributed") is None,
    reason="dask.distributed is not installed (pip install -e '.[dask]')",
)
def test_the_fast_model_runs_are_the_same_on_a_two_worker_dask_cluster(fast_serial):
    from dask.distributed import Client, LocalCluster

    with LocalCluster(n_workers=2, processes=True, host="127.0.0.1", threads_per_worker=1, dashboard_address=None) as c:
        with Client(c, set_as_default=False) as client:
            result = run_monte_carlo(
                MonteCarloSpec(**FAST), runs=4, seed=3, executor=client.get_executor(pure=False), progress=False
            )
    np.testing.assert_array_equal(result.nees, fast_serial.nees)
    np.testing.assert_array_equal(result.nis, fast_serial.nis)


def test_the_fast_model_is_simulated_not_the_averaged_one(fast_serial):
    averaged = run_monte_carlo(MonteCarloSpec(**{**FAST, "model": "averaged"}), runs=4, seed=3, progress=False)
    assert fast_serial.nees.shape == averaged.nees.shape
    assert not np.array_equal(fast_serial.nees, averaged.nees)  # another simulator, other samples


def test_the_filter_is_consistent_on_fast_model_runs_of_the_seed_gyro():
    """Seeded: the pooled NIS of 20 fast-model runs of the seed gyro sits in its chi2 band; theta_tau unbiased."""
    spec = MonteCarloSpec(**FAST)
    result = run_monte_carlo(spec, runs=20, seed=5, progress=False)
    pooled = result.nis[np.isfinite(result.nis)]
    lo, hi = stats.chi2.ppf([0.025, 0.975], pooled.size) / pooled.size
    assert lo <= pooled.mean() <= hi
    assert abs(result.theta_tau_error.mean()) < 3 / np.sqrt(20)


def test_the_command_writes_the_same_fast_model_table_for_one_and_two_workers(tmp_path, capsys):
    spec = tmp_path / "spec.toml"
    spec.write_text(
        'duration = 1.0\nsample_rate = 50.0\nepoch_stride = 5\nprofile = "sine:120,60,2"\nmodel = "fast"\n'
        "truth_from_prior = false\n"
    )
    tables = []
    for workers in ("1", "2"):
        out = tmp_path / f"w{workers}.csv"
        assert (
            main(["montecarlo", str(spec), "--runs", "3", "--seed", "2", "--out", str(out), "--workers", workers]) == 0
        )
        tables.append(out.read_bytes())
    assert tables[0] == tables[1]
    assert capsys.readouterr().out.count("at 50 Hz (fast model)") == 2


@pytest.mark.parametrize("drift", [500.0, 5.0])
def test_the_fast_model_simulates_the_constant_drift_as_the_averaged_one_does(drift):
    """The indicated angle's drift, fast against averaged (180 deg/s, 4 s): the same slope to 1 % of the drift."""
    gyro = SEED_GYRO.replace(drift=drift * DEG_PER_H, readout_noise=0.0)
    slopes, angles = {}, {}
    for model in ("averaged", "fast"):
        kw = dict(duration=4.0, sample_rate=100.0, rng=np.random.default_rng(0), model=model)
        run = simulate(gyro, ConstantRate(180 * DEG), **kw)
        kw["rng"] = np.random.default_rng(0)
        without = simulate(gyro.replace(drift=0.0), ConstantRate(180 * DEG), **kw)
        angles[model] = (run.gyro_angle, without.gyro_angle)
        slopes[model] = np.polyfit(run.time, run.gyro_angle - without.gyro_angle, 1)[0]
    # the drift of the indicated angle (0.3 % more over 4 s: the pattern turns with it, the periodic error moves)
    assert slopes["averaged"] == pytest.approx(drift * DEG_PER_H, rel=1e-2)
    assert slopes["fast"] == pytest.approx(slopes["averaged"], rel=1e-2)  # measured 4e-7 (500 deg/h), 4e-5 (5)
    # directly: fast minus averaged indicated angle drifts no more with the drift than without it
    (fast_on, fast_off), (avg_on, avg_off) = angles["fast"], angles["averaged"]
    excess = np.polyfit(run.time, (fast_on - avg_on) - (fast_off - avg_off), 1)[0]
    assert abs(excess) < 1e-2 * drift * DEG_PER_H


def test_the_filter_is_consistent_on_fast_model_runs_with_the_truth_from_the_prior():
    """Seeded: 20 fast-model runs whose truth (drift included) is drawn from the prior: NEES and NIS in their bands.

    Before the fast model carried the drift this failed (20 % of the epochs inside the NEES band, NEES near 58).
    """
    result = run_monte_carlo(MonteCarloSpec(**{**FAST, "truth_from_prior": True}), runs=20, seed=11, progress=False)
    assert "drift" in [state.name for state in active_states(MonteCarloSpec().settings)]  # the NEES scores it
    assert result.nees_fraction_inside() >= 0.90, (result.nees_bounds(), result.average_nees)
    assert result.nis_fraction_inside() >= 0.90


# --- the loops' efforts logged: the NEES of every state the filter then carries ---------------
STEPS = RateSteps((0.0, 120 * DEG, 0.0, -90 * DEG), 2.0)  # still 0-2 s and 4-6 s: the held angle from the first row
EFFORTS = {"params": SEED_GYRO.replace(effort_noise=1e-3), "profile": STEPS, "duration": 8.0, "sample_rate": 50.0,
           "epoch_stride": 5, "efforts": True}  # fmt: skip
EPOCHS = (2.0, 4.0, 6.0, 7.9)  # s


def expected_at_epochs(result, epochs=EPOCHS):
    """The run-average NEES expected given the fixed truths at ``epochs`` (n in the Bayesian setting)."""
    return result.average_expected_nees[[int(np.searchsorted(result.time, t)) for t in epochs]]


def nees_at_epochs(result, epochs=EPOCHS):
    """The average NEES at ``epochs`` and its band: 95 % for the family of epochs (Bonferroni, 1 - 0.05 / E each).

    The epochs of one run share its truth, so a fraction of epochs inside a band is no test with a known
    false-alarm rate; a few epochs, each at 1 - 0.05 / E, are (at most 5 % for a consistent filter).
    """
    index = [int(np.searchsorted(result.time, t)) for t in epochs]
    return result.average_nees[index], result.nees_bounds(1.0 - 0.05 / len(epochs))


def test_the_nees_of_every_state_with_the_efforts_and_a_reference_at_first():
    """60 runs, truth from the prior, efforts (noise 1e-3, estimated), reference 0-3 s: 11 states, NEES in its band.

    The truth of every state whose prior the data do not wash out is drawn from that prior: (c, s), D, the
    offset, and the rates of (c, s) and d (cvgnav.monte_carlo_truth: an unlogged 1 K/s ramp). With the rates'
    truth fixed at 0 the NEES sat below the band (9.0-9.6): the linear filter's expected NEES for fixed truths,
    n - tr(P0^-1 P) + (x - m)^T P0^-1 P P0^-1 (x - m), is n less the share of the rates' prior still left (P/P0
    0.2-1 for the rates at these epochs), and c, s, D and the angle error turned conservative with them. The
    states with a fixed truth (d, (c_w, s_w)) keep less than 1e-5 of their prior here, so they cost nothing.

    Measured (seed 2026): 10.63, 10.32, 9.69, 9.93 at the epochs, band (9.55, 12.57); seeds 0-9 pass too
    (10.12-12.56); 200 runs (seed 1) average 10.7-11.3 at every epoch.
    """
    result = run_monte_carlo(MonteCarloSpec(**EFFORTS, reference=ReferenceSegments(((0.0, 3.0),))), runs=60,
                             seed=2026, progress=False)  # fmt: skip
    assert result.dim == 11  # angle, c, s, D, d, its rate, (c, s)'s rates, c_w, s_w, the held angle
    values, (lo, hi) = nees_at_epochs(result)
    # the fixed truths (d, c_w, s_w) cost nothing: the NEES the linear filter expects given them is n (to 1e-5)
    assert np.abs(expected_at_epochs(result) - result.dim).max() < 1e-4
    assert np.all((values >= lo) & (values <= hi)), (values, lo, hi)
    assert result.nis_fraction_inside() >= 0.90
    for z in (result.damping_mismatch_error, result.theta_tau_error):
        assert abs(np.mean(z)) < 3 / np.sqrt(z.size) and 0.75 < np.std(z) < 1.25


def test_the_nees_with_the_actuator_gain_error():
    """400 runs with g = 0.05 and its states (13): the band is tight (+-5 %) and the NEES stays in it.

    Measured (seed 1): 12.99, 12.82, 12.91, 12.75 at the epochs, band (12.37, 13.65); seeds 0-9: 9 pass, seed 0
    has 12.11 at 2 s (the mean over the ten seeds 12.87, 1 % below n: the effort offsets' truth g (c, s) is
    parallel to (c, s), not drawn from their own prior, and at 2 s, before the table turns, they keep 98 % of it;
    taken as fixed truths, cvgnav.monte_carlo_truth.expected_nees puts the NEES at 12.77 there, n from 4 s on).
    """
    spec = MonteCarloSpec(**{**EFFORTS, "params": EFFORTS["params"].replace(actuator_gain_error=0.05)},
                          reference=ReferenceSegments(((0.0, 3.0),)),
                          settings=EkfSettings(estimate_actuator_gain_error=True))  # fmt: skip
    result = run_monte_carlo(spec, runs=400, seed=1, progress=False)
    assert result.dim == 13
    values, (lo, hi) = nees_at_epochs(result)
    assert np.all((values >= lo) & (values <= hi)), (values, lo, hi)


def test_the_nees_without_any_reference():
    """No reference at all, efforts on a sine (no still rows: 10 states), the angle from the first sample.

    Measured (seed 3): 9.56, 9.07, 9.76, 9.84 at the epochs, band (8.62, 11.50); seeds 0-7 all pass (9.07-11.02;
    2-4 % below n = 10 on average: the walks of the filter, absent from the truth).
    """
    spec = MonteCarloSpec(**{**EFFORTS, "profile": SineRate(120 * DEG, 90 * DEG, 4.0)}, reference=ReferenceSegments(()))
    result = run_monte_carlo(spec, runs=60, seed=3, progress=False)
    assert result.dim == 10
    values, (lo, hi) = nees_at_epochs(result)
    assert np.abs(expected_at_epochs(result) - result.dim).max() < 1e-4  # d, c_w, s_w: fixed truths, learnt at once
    assert np.all((values >= lo) & (values <= hi)), (values, lo, hi)
    assert np.all(np.isnan(result.nis))  # no table comparison to score


@pytest.mark.xfail(strict=True, reason="no reference, case at rest in lock-in: the NEES is far above n (report H9)")
def test_the_nees_without_any_reference_with_still_rows():
    """Known failure: no reference, still rows, truth from the prior (Delta(1/tau) up to 0.2 1/s, in lock-in at rest).

    300 runs: average NEES 29 +- 5 at 0.7 s, 14 +- 4 at 1.4 s (n = 9), from runs flagged locked in on the still
    segment (theta_tau near theta_0 or theta_0 + 90 deg; one run 1364); 9.2, 8.9, 9.0 from 2.8 s on. With a
    reference at first the same truths give 8.7 at 0.7 s. Here (seed 0, 11 states with the rates drawn from their
    prior): 22.1, 12.8, 9.7, 9.9 (band 9.55-12.57; before the rates were drawn, 9 states: 21.7, 9.5, 7.6, 8.5).
    """
    result = run_monte_carlo(MonteCarloSpec(**EFFORTS, reference=ReferenceSegments(())), runs=60, seed=0,
                             progress=False)  # fmt: skip
    values, (lo, hi) = nees_at_epochs(result, (0.7, 1.4, 4.0, 7.9))
    assert np.all((values >= lo) & (values <= hi)), (values, lo, hi)
