"""cvgnav.monte_carlo: Monte Carlo on the averaged or the fast model, the same numbers on any engine."""

import importlib.util
import multiprocessing
from concurrent.futures import ProcessPoolExecutor

import numpy as np
import pytest
from scipy import stats

from cvgnav import consistency
from cvgnav.cli import main
from cvgnav.errors import InputError
from cvgnav.monte_carlo import MonteCarloSpec, run_monte_carlo
from cvgnav.params import SEED_GYRO
from cvgnav.profiles import ConstantRate, ReferenceSegments, SineRate
from cvgnav.simulate import simulate
from cvgnav.units import DEG, DEG_PER_H

TINY = {"duration": 2.0, "sample_rate": 50.0, "epoch_stride": 5, "profile": SineRate(120 * DEG, 60 * DEG, 2.0)}
FAST = {"model": "fast", "truth_from_prior": False, **TINY}


def test_a_spec_names_a_simulator_it_has():
    assert MonteCarloSpec().model == "averaged"
    assert MonteCarloSpec(**FAST).model == "fast"
    with pytest.raises(InputError, match="Monte Carlo model must be one of averaged, fast, got 'pendulum'"):
        MonteCarloSpec(model="pendulum")
    with pytest.raises(InputError, match="the fast model does not simulate the gyro's constant drift yet"):
        MonteCarloSpec(model="fast")  # truth_from_prior draws a drift
    with pytest.raises(InputError, match="truth_from_prior = false and a gyro with drift 0"):
        MonteCarloSpec(**{**FAST, "params": SEED_GYRO.replace(drift=DEG_PER_H)})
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


@pytest.mark.xfail(strict=True, reason="known bug: the fast model ignores GyroParameters.drift (cvgnav/fast.py); "
                   "when fixed, drop the refusal in MonteCarloSpec and this xfail")  # fmt: skip
def test_the_fast_model_simulates_the_constant_drift_as_the_averaged_one_does():
    gyro = SEED_GYRO.replace(drift=500 * DEG_PER_H, readout_noise=0.0)
    slopes = {}
    for model in ("averaged", "fast"):
        run = simulate(gyro, ConstantRate(180 * DEG), duration=4.0, sample_rate=100.0, rng=np.random.default_rng(0),
                       model=model)  # fmt: skip
        without = simulate(gyro.replace(drift=0.0), ConstantRate(180 * DEG), duration=4.0, sample_rate=100.0,
                           rng=np.random.default_rng(0), model=model)  # fmt: skip
        slopes[model] = np.polyfit(run.time, run.gyro_angle - without.gyro_angle, 1)[0]
    # the drift of the indicated angle (0.23 % more: the pattern turns with it, the periodic error moves)
    assert slopes["averaged"] == pytest.approx(500 * DEG_PER_H, rel=1e-2)
    assert slopes["fast"] == pytest.approx(slopes["averaged"], rel=1e-2)
