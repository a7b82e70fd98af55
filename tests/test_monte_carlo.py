"""cvgnav.monte_carlo: Monte Carlo on the averaged or the fast model, the same numbers on any engine."""

import multiprocessing
from concurrent.futures import ProcessPoolExecutor

import numpy as np
import pytest
from scipy import stats

from cvgnav import consistency
from cvgnav.cli import main
from cvgnav.errors import InputError
from cvgnav.monte_carlo import MonteCarloSpec, run_monte_carlo
from cvgnav.profiles import ReferenceSegments, SineRate
from cvgnav.units import DEG

TINY = {"duration": 2.0, "sample_rate": 50.0, "epoch_stride": 5, "profile": SineRate(120 * DEG, 60 * DEG, 2.0)}


def test_a_spec_names_a_simulator_it_has():
    assert MonteCarloSpec().model == "averaged"
    assert MonteCarloSpec(model="fast").model == "fast"
    with pytest.raises(InputError, match="Monte Carlo model must be one of averaged, fast, got 'pendulum'"):
        MonteCarloSpec(model="pendulum")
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
    return run_monte_carlo(MonteCarloSpec(model="fast", **TINY), runs=4, seed=3, progress=False)


def test_the_fast_model_runs_are_the_same_on_a_pool_of_two(fast_serial):
    spec = MonteCarloSpec(model="fast", **TINY)
    with ProcessPoolExecutor(max_workers=2, mp_context=multiprocessing.get_context("spawn")) as pool:
        pooled = run_monte_carlo(spec, runs=4, seed=3, executor=pool, progress=False)
    np.testing.assert_array_equal(pooled.nees, fast_serial.nees)
    np.testing.assert_array_equal(pooled.nis, fast_serial.nis)
    np.testing.assert_array_equal(pooled.theta_tau_error, fast_serial.theta_tau_error)


def test_the_fast_model_is_simulated_not_the_averaged_one(fast_serial):
    averaged = run_monte_carlo(MonteCarloSpec(**TINY), runs=4, seed=3, progress=False)
    assert fast_serial.nees.shape == averaged.nees.shape
    assert not np.array_equal(fast_serial.nees, averaged.nees)  # another simulator, other samples


def test_the_filter_is_consistent_on_fast_model_runs_of_the_seed_gyro():
    """Seeded: the pooled NIS of 20 fast-model runs of the seed gyro sits in its chi2 band; theta_tau unbiased."""
    spec = MonteCarloSpec(model="fast", truth_from_prior=False, **TINY)
    result = run_monte_carlo(spec, runs=20, seed=5, progress=False)
    pooled = result.nis[np.isfinite(result.nis)]
    lo, hi = stats.chi2.ppf([0.025, 0.975], pooled.size) / pooled.size
    assert lo <= pooled.mean() <= hi
    assert abs(result.theta_tau_error.mean()) < 3 / np.sqrt(20)


def test_the_command_writes_the_same_fast_model_table_for_one_and_two_workers(tmp_path, capsys):
    spec = tmp_path / "spec.toml"
    spec.write_text('duration = 1.0\nsample_rate = 50.0\nepoch_stride = 5\nprofile = "sine:120,60,2"\nmodel = "fast"\n')
    tables = []
    for workers in ("1", "2"):
        out = tmp_path / f"w{workers}.csv"
        assert (
            main(["montecarlo", str(spec), "--runs", "3", "--seed", "2", "--out", str(out), "--workers", workers]) == 0
        )
        tables.append(out.read_bytes())
    assert tables[0] == tables[1]
    assert capsys.readouterr().out.count("at 50 Hz (fast model)") == 2
