"""cvgnav.monte_carlo: Monte Carlo on the averaged or the fast model, the same numbers on any engine."""

import importlib.util
import multiprocessing
from concurrent.futures import ProcessPoolExecutor

import numpy as np
import pytest
from scipy import stats

from cvgnav import consistency
from cvgnav.cli import main
from cvgnav.ekf_model import active_states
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
