"""cvgnav montecarlo: the spec, the engines (serial, process pool, a real dask cluster), the same bytes from each."""

import importlib.util
import math
import subprocess
import sys
from pathlib import Path

import numpy as np
import pandas as pd
import pytest
from scipy import stats

import cvgnav.study as montecarlo
from cvgnav.cli import main
from cvgnav.ekf_model import EkfSettings
from cvgnav.errors import InputError
from cvgnav.monte_carlo import MonteCarloSpec, run_monte_carlo
from cvgnav.params import SEED_GYRO
from cvgnav.profiles import ConstantRate, ReferenceSegments, SineRate
from cvgnav.units import DEG

SMALL = 'duration = 2.0\nsample_rate = 50.0\nepoch_stride = 5\nprofile = "sine:120,60,2"\n'
HAS_DASK = importlib.util.find_spec("dask") is not None and importlib.util.find_spec("distributed") is not None


def write(folder: Path, text: str, name: str = "spec.toml") -> Path:
    path = folder / name
    path.write_text(text, encoding="utf-8")
    return path


def one_line_error(capsys, argv) -> str:
    assert main(argv) == 2
    err = capsys.readouterr().err.strip()
    assert "\n" not in err and "Traceback" not in err, err
    return err


# --- the spec --------------------------------------------------------------------------------


def test_every_key_of_a_spec_reaches_the_experiment(tmp_path):
    (tmp_path / "gyro.toml").write_text(SEED_GYRO.replace(bryan_factor=0.35).to_toml())
    (tmp_path / "rate.csv").write_text("time_s,rate_deg_s\n0,90\n10,90\n")
    spec = montecarlo.read_spec(
        write(
            tmp_path,
            'gyro = "gyro.toml"\nprofile = "rate.csv"\nduration = 5\nsample_rate = 200.0\nreference = "0-2,3-4"\n'
            'truth_from_prior = false\nepoch_stride = 4\nmodel = "averaged"\n'
            "[ekf]\nreadout_noise_deg = 0.05\nharmonic4 = true\n",
        )
    )
    assert spec.params == SEED_GYRO.replace(bryan_factor=0.35)
    assert spec.profile.rate(np.array([1.0]))[0] == pytest.approx(90 * DEG)
    assert (spec.duration, spec.sample_rate, spec.epoch_stride, spec.truth_from_prior) == (5.0, 200.0, 4, False)
    assert spec.reference == ReferenceSegments(((0.0, 2.0), (3.0, 4.0)))
    assert spec.settings == EkfSettings(readout_noise_deg=0.05, harmonic4=True)
    assert montecarlo.spec_inputs(tmp_path / "spec.toml") == [
        tmp_path / n for n in ("spec.toml", "gyro.toml", "rate.csv")
    ]
    inline = montecarlo.spec_from_dict({"gyro": {"resonator": {"bryan_factor": 0.35}}, "profile": "sine:100,20,5"})
    assert inline.params.bryan_factor == 0.35 and inline.profile == SineRate(100 * DEG, 20 * DEG, 5.0)
    assert montecarlo.spec_from_dict({}) == MonteCarloSpec()  # every key optional


@pytest.mark.parametrize(
    ("text", "message"),
    [
        ("durration = 3\n", r"unknown key 'durration' \(the keys: gyro, profile, duration"),
        ("[ekf]\nreadout_noise = 0.1\n", r"unknown key 'readout_noise' in \[ekf\] \(the knobs: readout_noise_deg"),
        ('duration = "long"\n', "duration must be a positive number, got 'long'"),
        ("duration = -1\n", "duration must be a positive number, got -1"),
        ("sample_rate = true\n", "sample_rate must be a positive number, got True"),
        ("epoch_stride = 0\n", "epoch_stride must be an integer >= 1, got 0"),
        ("epoch_stride = 2.5\n", "epoch_stride must be an integer >= 1, got 2.5"),
        ("truth_from_prior = 1\n", "truth_from_prior must be true or false, got 1"),
        ('model = "pendulum"\n', "model must be one of averaged, fast, got 'pendulum'"),
        ('reference = "5-1"\n', "bad reference segment '5-1'"),
        ('profile = "constant:fast"\n', "bad profile 'constant:fast'"),
        ("[ekf]\nharmonic4 = 1\n", "ekf.harmonic4 must be true or false, got 1"),
        (
            "[ekf]\nangle_prior_sigma_deg = -3\n",
            r"angle_prior_sigma_deg must (be a finite number >= 0|lie in \(0, .*\], got -3)",
        ),
        ("duration = 0.01\nsample_rate = 100\n", r"= 1 samples per run; need at least 2 x epoch_stride"),
        ("duration = 1e9\n", "samples per run; need at least"),
        ('gyro = "missing.toml"\n', "missing.toml: cannot read gyro parameters"),
        ("[gyro.resonator]\nq = 5\n", r"spec.toml \[gyro\]"),
        ("duration = \n", "not valid TOML"),
        ('model = "slow"\n', r"spec.toml: .*model"),
    ],
)
def test_a_bad_spec_is_one_line_naming_the_file(tmp_path, capsys, text, message):
    path = write(tmp_path, text)
    with pytest.raises(InputError, match=message):
        montecarlo.read_spec(path)
    err = one_line_error(capsys, ["montecarlo", str(path), "--out", str(tmp_path / "r.parquet")])
    assert err.startswith("cvgnav: error: ") and message.split(" ")[0].strip("\\") in err
    assert sorted(p.name for p in tmp_path.iterdir()) == sorted({"spec.toml"})


def test_the_spec_names_the_simulator(tmp_path):
    fast = montecarlo.read_spec(write(tmp_path, SMALL + 'model = "fast"\ntruth_from_prior = false\n'))
    assert fast.model == "fast" and not fast.truth_from_prior
    assert montecarlo.read_spec(write(tmp_path, SMALL)).model == "averaged"


# --- the table and the summary ------------------------------------------------------------------


@pytest.fixture(scope="module")
def small_result():
    spec = montecarlo.spec_from_dict({"duration": 2.0, "sample_rate": 50.0, "epoch_stride": 5, "reference": "0-1"})
    return spec, run_monte_carlo(spec, runs=12, seed=4, progress=False)


def test_the_table_has_one_row_per_run_computed_as_the_result_says(small_result):
    spec, result = small_result
    frame = montecarlo.results_frame(result)
    assert list(frame["run"]) == list(range(12)) and set(frame["seed"]) == {4}
    # the runs' means average to the result's epoch averages (a second way of computing them)
    assert frame["mean_nees"].mean() == pytest.approx(result.average_nees.mean(), rel=1e-12)
    np.testing.assert_array_equal(frame["final_nees"], result.nees[:, -1])
    cdf = stats.chi2.cdf(result.nees, result.dim)
    np.testing.assert_allclose(frame["nees_fraction_inside"], ((cdf >= 0.025) & (cdf <= 0.975)).mean(axis=1))
    updated = np.isfinite(result.nis)
    assert 0 < updated.sum(axis=1).min() < result.nis.shape[1]  # the reference ends at 1 s: some epochs not updated
    np.testing.assert_array_equal(frame["nis_updates"], updated.sum(axis=1))
    np.testing.assert_allclose(frame["mean_nis"], [row[np.isfinite(row)].mean() for row in result.nis], rtol=1e-12)
    cdf1 = stats.chi2.cdf(np.where(updated, result.nis, 0.0), 1)
    expect = [((c[u] >= 0.025) & (c[u] <= 0.975)).mean() for c, u in zip(cdf1, updated, strict=True)]
    np.testing.assert_allclose(frame["nis_fraction_inside"], expect)
    np.testing.assert_array_equal(frame["damping_mismatch_error_sigma"], result.damping_mismatch_error)
    np.testing.assert_array_equal(frame["theta_tau_error_sigma"], result.theta_tau_error)


def test_the_summary_gives_each_statistic_with_its_chi2_band(small_result):
    spec, result = small_result
    lines = montecarlo.summary_table(result, spec).splitlines()
    assert lines[0] == (
        "Monte Carlo: 12 runs of 2 s at 50 Hz (averaged model), profile constant:180, reference 0-1, seed 4, 4 states"
    )
    rows = {line.split("  ")[0]: line for line in lines[2:]}
    lo, hi = (stats.chi2.ppf(p, 12 * 4) / 12 for p in (0.025, 0.975))
    assert f"{result.average_nees.mean():.4f}" in rows["average NEES (n = 4)"]
    assert f"[{lo:.4f}, {hi:.4f}]" in rows["average NEES (n = 4)"]
    assert f"{100 * result.nees_fraction_inside():.1f} % of 21 epochs" in rows["average NEES (n = 4)"]
    pooled = result.nis[np.isfinite(result.nis)]
    k = pooled.size
    assert f" {pooled.mean():.4f} " in rows["pooled NIS"] and f"{k} updates" in rows["pooled NIS"]
    assert f"[{stats.chi2.ppf(0.025, k) / k:.4f}, {stats.chi2.ppf(0.975, k) / k:.4f}]" in rows["pooled NIS"]
    half = stats.norm.ppf(0.975) / math.sqrt(12)
    assert f"[{-half:.4f}, {half:.4f}]" in rows["theta_tau error / sigma"]


def test_a_consistent_filter_scores_inside_its_bands():
    """Seeded: with the truth drawn from the filter's prior the NIS of 40 runs sits in its band."""
    spec = montecarlo.spec_from_dict({"duration": 4.0, "sample_rate": 100.0, "epoch_stride": 4})
    result = run_monte_carlo(spec, runs=40, seed=11, progress=False)
    pooled = result.nis[np.isfinite(result.nis)]
    lo, hi = stats.chi2.ppf([0.025, 0.975], pooled.size) / pooled.size
    assert lo <= pooled.mean() <= hi
    frame = montecarlo.results_frame(result)
    assert 0.85 <= frame["nis_fraction_inside"].mean() <= 1.0  # about 0.95 per run when consistent
    assert abs(frame["theta_tau_error_sigma"].mean()) < 3 / math.sqrt(40)


# --- the engines: the same bytes ---------------------------------------------------------------------


def run_cli(tmp_path, name, *engine):
    spec = tmp_path / "spec.toml"
    if not spec.exists():
        write(tmp_path, SMALL)
    out = tmp_path / name
    assert main(["montecarlo", str(spec), "--runs", "6", "--seed", "9", "--out", str(out), *engine]) == 0
    return out.read_bytes()


@pytest.fixture(scope="module")
def serial_bytes(tmp_path_factory):
    folder = tmp_path_factory.mktemp("serial")
    return {suffix: run_cli(folder, f"serial{suffix}") for suffix in (".parquet", ".csv")}


def test_one_and_two_workers_write_the_serial_table_byte_for_byte(tmp_path, serial_bytes, capsys):
    assert run_cli(tmp_path, "w1.parquet", "--workers", "1") == serial_bytes[".parquet"]
    assert run_cli(tmp_path, "w2.parquet", "--workers", "2") == serial_bytes[".parquet"]
    assert run_cli(tmp_path, "w2.csv", "--workers", "2") == serial_bytes[".csv"]
    out = capsys.readouterr().out
    assert out.count("average NEES (n = 4)") == 3 and f"wrote {tmp_path / 'w2.csv'}" in out
    frame = pd.read_parquet(tmp_path / "w2.parquet")
    assert len(frame) == 6 and list(frame["run"]) == list(range(6))


@pytest.mark.skipif(not HAS_DASK, reason="dask.distributed is not installed (pip install -e '.[dask]')")
def test_a_two_worker_dask_cluster_writes_the_serial_table_byte_for_byte(tmp_path, serial_bytes):
    from dask.distributed import LocalCluster

    with LocalCluster(
        n_workers=2, processes=True, host="127.0.0.1", threads_per_worker=1, dashboard_address=None
    ) as cluster:
        address = cluster.scheduler_address
        assert address.startswith("tcp://127.0.0.1:")
        assert run_cli(tmp_path, "dask.parquet", "--scheduler", address) == serial_bytes[".parquet"]
        assert run_cli(tmp_path, "dask.csv", "--scheduler", address) == serial_bytes[".csv"]


def test_an_unreachable_scheduler_is_one_line_and_writes_nothing(tmp_path, capsys, monkeypatch):
    if not HAS_DASK:
        pytest.skip("dask.distributed is not installed (pip install -e '.[dask]')")
    import socket

    monkeypatch.setattr(montecarlo, "CONNECT_TIMEOUT_S", 1)
    with socket.socket() as s:  # a port nobody listens on
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]
    spec = write(tmp_path, SMALL)
    err = one_line_error(
        capsys,
        ["montecarlo", str(spec), "--out", str(tmp_path / "r.parquet"), "--scheduler", f"tcp://127.0.0.1:{port}"],
    )
    assert f"--scheduler tcp://127.0.0.1:{port}: cannot connect to a dask scheduler" in err
    assert sorted(p.name for p in tmp_path.iterdir()) == ["spec.toml"]


def test_without_dask_the_scheduler_option_says_how_to_install_it(tmp_path, capsys, monkeypatch):
    monkeypatch.setitem(sys.modules, "dask.distributed", None)  # import fails as if not installed
    spec = write(tmp_path, SMALL)
    err = one_line_error(capsys, ["montecarlo", str(spec), "--out", str(tmp_path / "r.parquet"), "--scheduler", "x"])
    assert err == "cvgnav: error: --scheduler needs dask.distributed: pip install -e '.[dask]'"
    assert sorted(p.name for p in tmp_path.iterdir()) == ["spec.toml"]


def test_the_command_refuses_before_any_work(tmp_path, capsys):
    spec = write(tmp_path, SMALL)
    (tmp_path / "r.parquet").write_text("mine")
    err = one_line_error(capsys, ["montecarlo", str(spec), "--out", str(tmp_path / "r.parquet")])
    assert "r.parquet: already exists; not overwritten (use --force" in err
    assert "unknown table format '.txt'" in one_line_error(
        capsys, ["montecarlo", str(spec), "--out", str(tmp_path / "r.txt")]
    )
    table = tmp_path / "rate.csv"
    table.write_text("time_s,rate_deg_s\n0,90\n10,90\n")
    write(tmp_path, 'profile = "rate.csv"\n', "table.toml")
    assert "rate.csv: is an input of this run" in one_line_error(
        capsys, ["montecarlo", str(tmp_path / "table.toml"), "--out", str(table), "--force"]
    )
    assert (tmp_path / "r.parquet").read_text() == "mine" and table.read_text().startswith("time_s,rate_deg_s")
    with pytest.raises(SystemExit) as caught:
        main(["montecarlo", str(spec), "--out", "x.parquet", "--workers", "2", "--scheduler", "tcp://a:1"])
    assert caught.value.code == 2 and "not allowed with argument" in capsys.readouterr().err
    with pytest.raises(InputError, match="give --workers or --scheduler, not both"):
        with montecarlo.engine(workers=2, scheduler="tcp://a:1"):
            pass


def test_the_command_is_listed_and_the_help_imports_no_science():
    code = (
        "import sys, cvgnav.cli as c\n"
        "c.build_parser()\n"
        "science = ('scipy', 'pandas', 'numba', 'matplotlib', 'dask', 'cvgnav.consistency', 'cvgnav.monte_carlo')\n"
        "print(sorted(m for m in science if m in sys.modules))"
    )
    proc = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert proc.stdout.strip() == "[]", proc.stdout
    proc = subprocess.run([sys.executable, "-m", "cvgnav.cli", "--help"], capture_output=True, text=True, check=True)
    assert "montecarlo" in proc.stdout


def test_the_default_experiment_and_a_spec_without_keys_agree(tmp_path):
    spec = montecarlo.read_spec(write(tmp_path, "# the defaults\n"))
    assert spec == MonteCarloSpec() and spec.profile == ConstantRate(180 * DEG)


def test_a_failure_cancels_the_queued_runs_instead_of_waiting_for_them():
    import time

    with pytest.raises(KeyboardInterrupt):
        with montecarlo.engine(workers=1) as pool:
            futures = [pool.submit(time.sleep, 0.5) for _ in range(8)]
            raise KeyboardInterrupt  # as Ctrl-C in the middle of a study
    deadline = time.monotonic() + 120  # the pool's manager thread cancels them (wait() is not told of it)
    while not all(f.done() for f in futures) and time.monotonic() < deadline:
        time.sleep(0.05)
    assert futures[-1].cancelled() and sum(f.cancelled() for f in futures) >= 5  # at most 3 reached the worker
