"""The command line: outputs, one-line errors with exit status 2, nothing overwritten."""

import json
import subprocess
import sys

import pandas as pd
import pytest

from cvgnav.cli import main


def run(*args, cwd):
    return subprocess.run([sys.executable, "-m", "cvgnav.cli", *args], cwd=cwd, capture_output=True, text=True)


def test_simulate_writes_a_log_and_its_sidecars(tmp_path, monkeypatch, capsys):
    monkeypatch.chdir(tmp_path)
    assert (
        main(
            [
                "simulate",
                "--profile",
                "steps:60,-120@5",
                "--duration",
                "10",
                "--sample-rate",
                "100",
                "--reference",
                "0-5",
                "--noise-deg",
                "0.01",
                "--seed",
                "3",
                "--out",
                "run.csv",
            ]
        )
        == 0
    )
    frame = pd.read_csv(tmp_path / "run.csv")
    assert list(frame.columns) == ["time_s", "gyro_angle_deg", "table_angle_deg", "pattern_angle_deg"]
    assert len(frame) == 1001
    assert frame["table_angle_deg"].notna().sum() == 501
    meta = json.loads((tmp_path / "run.sim.json").read_text())
    assert meta["settings"]["seed"] == 3 and meta["gyro"]["errors"]["readout_noise_deg"] == 0.01
    assert (tmp_path / "run.truth.csv").is_file()


@pytest.mark.parametrize(
    "args, message",
    [
        (["simulate", "--profile", "warp:9", "--out", "x.csv"], "bad profile 'warp:9'"),
        (["simulate", "--reference", "5-1", "--out", "x.csv"], "bad reference segment"),
        (["simulate", "--params", "nope.toml", "--out", "x.csv"], "nope.toml: cannot read gyro parameters"),
        (["simulate", "--out", "x.txt"], "unknown log format"),
        (["simulate", "--duration", "-3", "--out", "x.csv"], "must be a positive number"),
        (
            ["correct", "missing.csv", "--method", "batch", "--out", "o.csv", "--summary", "s.json"],
            "missing.csv: log file not found",
        ),
    ],
)
def test_bad_input_is_one_line_and_status_2(tmp_path, args, message):
    proc = run(*args, cwd=tmp_path)
    assert proc.returncode == 2
    assert message in proc.stderr
    assert "Traceback" not in proc.stderr
    assert len(proc.stderr.strip().splitlines()) == 1
    assert not (tmp_path / "x.csv").exists()


def test_existing_output_is_not_overwritten(tmp_path):
    (tmp_path / "run.csv").write_text("mine")
    proc = run("simulate", "--duration", "1", "--out", "run.csv", cwd=tmp_path)
    assert proc.returncode == 2 and "already exists" in proc.stderr
    assert (tmp_path / "run.csv").read_text() == "mine"
    assert not (tmp_path / "run.sim.json").exists()


def test_params_table_and_toml(tmp_path, monkeypatch, capsys):
    monkeypatch.chdir(tmp_path)
    assert main(["params"]) == 0
    out = capsys.readouterr().out
    assert "damping lock-in rate" in out and "1.06" in out
    assert main(["params", "--write", "gyro.toml"]) == 0
    assert main(["params", "--params", "gyro.toml"]) == 0
    assert main(["simulate", "--params", "gyro.toml", "--duration", "1", "--out", "a.csv"]) == 0


def test_help_names_every_command():
    proc = subprocess.run([sys.executable, "-m", "cvgnav.cli", "--help"], capture_output=True, text=True)
    assert proc.returncode == 0
    for command in ("simulate", "correct", "compare", "report", "params", "demo"):
        assert command in proc.stdout


def test_demo_runs_and_never_reuses_a_folder(tmp_path, monkeypatch, capsys):
    monkeypatch.chdir(tmp_path)
    assert main(["demo"]) == 0
    out = capsys.readouterr().out
    assert "figure of merit" in out and "ekf" in out
    demo = tmp_path / "cvgnav-demo"
    for name in (
        "thesis_run.csv",
        "varying_run.csv",
        "compare_thesis_run.png",
        "compare_varying_run.png",
        "periodic_error.png",
        "thesis_figures/fig3_7_measurement_correction.png",
    ):
        assert (demo / name).is_file(), name
    assert main(["demo"]) == 0
    assert (tmp_path / "cvgnav-demo-2" / "thesis_run.csv").is_file()


def test_ekf_knobs_from_the_command_line(tmp_path, monkeypatch, capsys):
    import json

    monkeypatch.chdir(tmp_path)
    assert main(["simulate", "--duration", "10", "--sample-rate", "100", "--out", "run.csv"]) == 0
    assert (
        main(
            [
                "correct",
                "run.csv",
                "--method",
                "ekf",
                "--ekf",
                "readout_noise_deg=0.05",
                "--ekf",
                "harmonic4=true",
                "--out",
                "o.csv",
                "--summary",
                "s.json",
            ]
        )
        == 0
    )
    summary = json.loads((tmp_path / "s.json").read_text())
    assert summary["setting_readout_noise_deg"] == 0.05 and summary["setting_harmonic4"] is True
    assert "harmonic4_cos_per_s" in pd.read_csv(tmp_path / "o.csv").columns
    capsys.readouterr()
    for bad, message in (
        (["--ekf", "nonsense=1"], "expected KEY=VALUE"),
        (["--ekf", "harmonic4=maybe"], "true or false"),
        (["--ekf", "readout_noise_deg=abc"], "is not a number"),
    ):
        assert main(["correct", "run.csv", "--method", "ekf", *bad, "--out", "p.csv", "--summary", "p.json"]) == 2
        assert message in capsys.readouterr().err
    assert not (tmp_path / "p.csv").exists()


def test_simulate_onto_its_own_profile_table_names_the_table(tmp_path, capsys):
    """The refusal names the file the user gave (the profile table), not a sidecar derived from it."""
    table = tmp_path / "p.csv"
    table.write_text("time_s,rate_deg_s\n0,10\n5,20\n10,30\n")
    before = table.read_bytes()
    for force in ([], ["--force"]):
        assert main(["simulate", "--profile", str(table), "--duration", "5", "--out", str(table), *force]) == 2
        err = capsys.readouterr().err.strip()
        assert (
            err.startswith("cvgnav: error:") and f"{table}: is an input of this run" in err and ".sim.json" not in err
        )
    assert table.read_bytes() == before and sorted(p.name for p in tmp_path.iterdir()) == ["p.csv"]
