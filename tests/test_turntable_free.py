"""The turntable-free calibration study (experiments/turntable_free.py): its findings hold on seeded logs."""

import importlib.util
import math
import sys
from pathlib import Path

import numpy as np
import pandas as pd
import pytest

from cvgnav.units import DEG, DEG_PER_H

PATH = Path(__file__).resolve().parents[1] / "experiments" / "turntable_free.py"


@pytest.fixture(scope="module")
def study():
    spec = importlib.util.spec_from_file_location("turntable_free", PATH)
    module = importlib.util.module_from_spec(spec)
    sys.modules["turntable_free"] = module  # dataclasses look their module up there
    spec.loader.exec_module(module)
    yield module
    del sys.modules["turntable_free"]


def test_efforts_without_any_reference_reach_the_floor_and_the_truth(study):
    """No table at all, the efforts logged (seed 4, not one the filter was tuned on): RMS <= 1.1 sigma_r and
    Delta(1/tau), theta_tau, Delta f, theta_omega, 2/tau within 3 of their sigma (measured 1.00, |z| < 2)."""
    efforts = next(s for s in study.SCHEMES if s.name == "efforts")
    sim, out = study.run_log(efforts, study.GYRO, seed=4, duration=60.0)
    errors = study.errors_over_time(sim, out)
    assert study._rms_floor(errors) <= 1.10
    assert math.sqrt(np.mean((sim.gyro_angle - sim.case_angle) ** 2)) / sim.params.readout_noise > 5  # can fail
    s, p = out.summary(), study.GYRO
    assert s["reference_samples"] == 0
    for key, sigma, truth in (
        ("damping_mismatch_per_s", "damping_mismatch_sigma_per_s", p.damping_mismatch),
        ("theta_tau_deg", "theta_tau_sigma_deg", p.theta_tau / DEG),
        ("frequency_mismatch_hz", "frequency_mismatch_sigma_hz", p.frequency_mismatch),
        ("theta_omega_deg", "theta_omega_sigma_deg", p.theta_omega / DEG),
        ("mean_decay_per_s", "mean_decay_sigma_per_s", 2 * p.mean_decay_rate),
    ):
        assert abs(s[key] - truth) < 3 * s[sigma], key
    # the curves: the final estimate's error is the summary's (the filter's last posterior)
    assert errors["damping_rel_error"].iloc[-1] == pytest.approx(s["damping_mismatch_per_s"] / p.damping_mismatch - 1)
    assert abs(errors["theta_tau_error_deg"].iloc[-1] - (s["theta_tau_deg"] - p.theta_tau / DEG)) < 1e-9


def test_the_efforts_do_not_see_a_drift_the_still_bench_does(study):
    """A 5 deg/h drift: without any reference the efforts leave it to its prior (the angle walks off, RMS over
    30-60 s measured 1.23 on seed 1), the still bench's stationary rows pin it (1.00, D 5.03 +- 0.15 deg/h)."""
    gyro = study.GYRO.replace(drift=5 * DEG_PER_H)
    schemes = {s.name: s for s in study.SCHEMES}
    sim, out = study.run_log(schemes["efforts"], gyro, seed=1, duration=60.0)
    errors = study.errors_over_time(sim, out)
    assert study._rms_floor(errors, 30.0) > 1.15 and study._rms_floor(errors, 30.0) > study._rms_floor(errors, 0, 10)
    assert abs(out.summary()["drift_deg_per_h"]) < 0.1  # its prior mean, 0
    sim, out = study.run_log(schemes["bench"], gyro, seed=1, duration=60.0)
    s = out.summary()
    assert study._rms_floor(study.errors_over_time(sim, out)) < 1.05
    assert abs(s["drift_deg_per_h"] - 5.0) < 4 * s["drift_sigma_deg_per_h"] and s["drift_sigma_deg_per_h"] < 0.5


def test_an_actuator_gain_error_scales_the_turntable_free_calibration_and_a_short_reference_finds_it(study):
    """g = 5 %: with no reference Delta(1/tau) comes out (1 + g) times the truth (measured +4.9 %, RMS 1.17);
    with a reference 0-30 s and g estimated, g = 0.0487 +- 0.0011 and Delta(1/tau) within 0.07 %, RMS 0.99
    (and the consistency test cannot see g without a reference: the first run is consistent, 64 sigma off)."""
    gyro = study.GYRO.replace(actuator_gain_error=0.05)
    no_ref = next(s for s in study.SCHEMES if s.name == "efforts")
    sim, out = study.run_log(no_ref, gyro, seed=1, duration=60.0)
    row = study._summary_row(sim, out, study.errors_over_time(sim, out), 0.0)
    assert abs(row["damping_rel_error"] - 0.05) < 0.005 and row["damping_z"] > 10 and row["rms_over_floor"] > 1.1
    assert row["consistent"] is True  # the effort's innovations are white: g is invisible without a reference
    with_ref = study.Scheme("efforts_ref30_g", "", "30s", True)
    settings = study.ekf.EkfSettings(estimate_actuator_gain_error=True)
    sim, out = study.run_log(with_ref, gyro, seed=1, duration=60.0, settings=settings)
    row = study._summary_row(sim, out, study.errors_over_time(sim, out), 30.0)
    s = out.summary()
    assert abs(s["actuator_gain_error"] - 0.05) < 4 * s["actuator_gain_error_sigma"] and abs(row["damping_z"]) < 3
    assert abs(row["damping_rel_error"]) < 0.005 and row["rms_over_floor"] <= 1.05


def test_time_to_accuracy_is_the_first_time_the_errors_stay_inside(study):
    t = np.arange(10) * 1.0
    frame = pd.DataFrame({
        "time_s": t,
        "damping_rel_error": [0.5, 0.005, 0.02, 0.005, 0.005, 0.001, 0.0, 0.0, 0.0, 0.0],
        "theta_tau_error_deg": [3.0, 0.1, 0.1, 0.1, 0.6, 0.1, 0.1, 0.1, 0.1, 0.1],
        "damping_rel_sigma": [np.inf, 0.02, 0.02, 0.009, 0.008, 0.007, 0.006, 0.005, 0.004, 0.003],
        "theta_tau_sigma_deg": [np.inf, 1.0, 0.4, 0.4, 0.3, 0.2, 0.2, 0.2, 0.2, 0.2],
    })  # fmt: skip
    assert study.time_to_accuracy(frame) == (5.0, 3.0)  # left the target at t = 4; sigma inside from t = 3
    frame.loc[9, "theta_tau_error_deg"] = 1.0
    assert math.isnan(study.time_to_accuracy(frame)[0])  # not inside at the end: never


def test_the_quick_bench_part_writes_its_table_and_figure(study, tmp_path, capsys):
    """(d) end to end: the bench reaches 1 % / 0.5 deg sooner the faster the pattern is driven."""
    assert study.main(["--quick", "--parts", "d", "--out", str(tmp_path)]) == 0
    table = pd.read_csv(tmp_path / "d.csv")
    assert {"d.md", "d.png", "d_cases.csv"} <= {p.name for p in tmp_path.iterdir()}
    for scheme in ("bench", "bench_bare"):
        times = table[table["scheme"] == scheme].sort_values("virtual_rate_deg_s")["time_to_target_s"].to_numpy()
        assert np.all(np.isfinite(times)) and np.all(np.diff(times) < 0)
    assert "time_to_target_s" in capsys.readouterr().out
    with pytest.raises(SystemExit):
        study.main(["--parts", "e"])


def _temperature_200hz(study, seed, settings=None):
    """Part (c)'s log with efforts at 200 Hz (temperature unlogged, reference 0-30 s): RMS 30 s on, inside 1 sigma."""
    gyro = study.GYRO.replace(**study.TEMPERATURE_COEFFICIENTS)
    scheme = study.Scheme("reference_30s_efforts", "", "30s", True)
    sim, out = study.run_log(scheme, gyro, seed=seed, duration=120.0, temperature=study.TEMPERATURE,
                             sample_rate=200.0, settings=settings)  # fmt: skip
    late = sim.time >= 30.0
    err = (out.corrected_angle - sim.case_angle)[late]
    inside = float(np.mean(np.abs(err) < out.corrected_angle_sigma[late]))
    return study._rms_floor(study.errors_over_time(sim, out), 30.0), inside, out.summary()


def test_at_200_hz_the_rates_of_c_s_carry_the_ramp_and_leave_the_drift_known(study):
    """Issue 12 at 200 Hz (seed 3): (c, s) follow the ramp through their rate states, their own walk stays at
    its default (a walk raised from the efforts leaked into D: docs/model_selection.md 3, sigma_D 4.3 deg/h and
    RMS 1.112 before the rates); measured RMS 1.007, 68.4 % inside 1 sigma, D -0.59 +- 0.73 deg/h (truth 0)."""
    rms, inside, s = _temperature_200hz(study, 3)
    assert s["error_model_evidence"]["walk_scales"]["damping_mismatch"] == 1.0
    assert s["drift_sigma_deg_per_h"] < 1.5 and abs(s["drift_deg_per_h"]) < 3 * s["drift_sigma_deg_per_h"]
    assert rms <= 1.15 and 0.6 <= inside <= 0.8


@pytest.mark.parametrize("seed", [1, 2])
def test_at_200_hz_every_seed_reaches_the_issue_target(study, seed):
    """Seeds 1 and 2 (3 above): RMS 30 s on <= 1.15 sigma_r, sigma honest (1.283 and 1.004 before the (c, s)
    rate states; measured 1.005 and 1.002, 68.7 % and 68.5 % inside 1 sigma)."""
    rms, inside, _ = _temperature_200hz(study, seed)
    assert rms <= 1.15 and 0.6 <= inside <= 0.8


def test_the_readme_bench_self_calibration_corrects_a_field_run(tmp_path):
    """The README's four commands, as a user types them: a still bench with virtual precession saves a
    calibration that corrects a field run with no reference to the floor.

    Before the scale-factor group was kept off a still table (model_selection._table_turns), auto added
    it on the bench and its meaningless s (1.6 %) made the field run 90 deg off; and the calibration's
    symmetry check, relative to each element, refused the bench's covariance. Measured: 0.0873 deg
    (1.00x the 0.087 deg floor), 68 % inside 1 sigma.
    """
    from cvgnav import cli

    def run(*args):
        assert cli.main([str(a) for a in args]) == 0

    bench, field = tmp_path / "bench.csv", tmp_path / "field.csv"
    run("simulate", "--stationary", "--virtual-rate", "constant:20", "--efforts", "--duration", 120, "--seed", 3,
        "--out", bench)  # fmt: skip
    run("correct", bench, "--method", "ekf", "--out", tmp_path / "b.csv", "--summary", tmp_path / "b.json",
        "--save-calibration", tmp_path / "cal.json")  # fmt: skip
    run("simulate", "--profile", "sine:90,60,30", "--duration", 60, "--reference", "none", "--seed", 4, "--out", field)
    run("correct", field, "--method", "ekf", "--calibration", tmp_path / "cal.json", "--out", tmp_path / "f.csv",
        "--summary", tmp_path / "f.json")  # fmt: skip
    truth = pd.read_csv(tmp_path / "field.truth.csv")
    out = pd.read_csv(tmp_path / "f.csv")
    error = out["corrected_angle_deg"] - truth["true_case_angle_deg"]
    assert math.sqrt(np.mean(error**2)) < 1.1 * 0.087
    assert 0.55 < np.mean(np.abs(error) < out["corrected_angle_sigma_deg"]) < 0.85
