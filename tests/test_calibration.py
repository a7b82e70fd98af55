"""Calibrations that carry over (issue 6): save, apply without reference, refine in run."""

import json
import math

import numpy as np
import pytest

from cvgnav import ekf
from cvgnav.calibration import Calibration, apply_calibration, start_filter
from cvgnav.cli import main
from cvgnav.errors import InputError
from cvgnav.logio import TurntableLog, read_log
from cvgnav.params import SEED_GYRO
from cvgnav.profiles import RateSteps, ReferenceSegments, SineRate
from cvgnav.simulate import simulate
from cvgnav.units import DEG

GYRO = SEED_GYRO
NO_REFERENCE = ReferenceSegments(())


def _calibration_log(seed=1):
    sim = simulate(
        GYRO, RateSteps((60 * DEG, -90 * DEG, 150 * DEG), 20.0), duration=60, rng=np.random.default_rng(seed)
    )
    return TurntableLog.from_simulation(sim)


def _field_run(seed, reference=NO_REFERENCE):
    sim = simulate(
        GYRO, SineRate(120 * DEG, 80 * DEG, 7.0), duration=60, reference=reference, rng=np.random.default_rng(seed)
    )
    return sim, TurntableLog.from_simulation(sim)


@pytest.fixture(scope="module")
def calibration():
    log = _calibration_log()
    return Calibration.from_ekf(ekf.correct_log(log), log)


def test_calibration_carries_to_a_log_without_reference(calibration):
    """Different profile, no reference: RMS within 1.5 sigma_r over 60 s, sigma covers ~68 %."""
    coverage, ratios = [], []
    for seed in range(10, 16):
        sim, log = _field_run(seed)
        out = apply_calibration(log, calibration)
        err = out.corrected_angle - sim.case_angle
        ratios.append(math.sqrt(np.mean(err**2)) / GYRO.readout_noise)
        coverage.append(np.mean(np.abs(err) <= out.corrected_angle_sigma))
        raw = math.sqrt(np.mean((sim.gyro_angle - sim.case_angle) ** 2)) / GYRO.readout_noise
        assert raw > 5  # the uncorrected gyro is far off: the test can fail
    assert max(ratios) < 1.5
    # 6 runs x 30001 samples; the fraction within 1 sigma of a Gaussian is 0.683
    assert 0.64 < np.mean(coverage) < 0.72


def test_propagated_sigma_grows_with_the_calibration_covariance(calibration):
    sim, log = _field_run(20)
    tight = apply_calibration(log, calibration)
    loose = apply_calibration(log, calibration, inflation=30.0)
    # the parameter covariance enters the output sigma: wider calibration, wider sigma late in the run
    assert loose.corrected_angle_sigma[-1] > 1.2 * tight.corrected_angle_sigma[-1]
    np.testing.assert_allclose(loose.corrected_angle, tight.corrected_angle, atol=1e-3 * DEG)


def test_refining_a_wrong_prior_converges_to_the_truth(calibration):
    wrong_amp, wrong_theta = 1.6 * GYRO.damping_mismatch, GYRO.theta_tau + 25 * DEG
    cov = np.diag([0.01**2, 0.01**2, (5 * DEG / 3600) ** 2])
    wrong = Calibration(
        states=calibration.states,
        estimate=np.array([wrong_amp * math.cos(2 * wrong_theta), wrong_amp * math.sin(2 * wrong_theta), 0.0]),
        covariance=cov,
        bryan_factor=GYRO.bryan_factor,
        theta_reference="pattern_angle_deg",
        readout_noise=GYRO.readout_noise,
        method="ekf",
    )
    sim, log = _field_run(30, reference=ReferenceSegments(((0.0, 15.0),)))
    out = apply_calibration(log, wrong)
    refined = Calibration.from_ekf(out, log).summary()
    assert abs(refined["damping_mismatch_per_s"] - GYRO.damping_mismatch) < 3 * refined["damping_mismatch_sigma_per_s"]
    assert abs(refined["theta_tau_deg"] - GYRO.theta_tau / DEG) < 3 * refined["theta_tau_sigma_deg"]
    # and it did move: the prior was many sigma of the posterior away
    assert abs(wrong_amp - GYRO.damping_mismatch) > 10 * refined["damping_mismatch_sigma_per_s"]


def test_lsq_calibration_applies_too():
    from cvgnav.lsq import correct_lsq

    log = _calibration_log(2)
    cal = correct_lsq(log, bryan_factor=log.bryan_factor()).calibration(log)
    sim, field = _field_run(40)
    out = apply_calibration(field, cal)
    err = out.corrected_angle - sim.case_angle
    assert math.sqrt(np.mean(err**2)) < 1.5 * GYRO.readout_noise


def test_file_round_trip_and_refusals(tmp_path, calibration):
    path = calibration.save(tmp_path / "cal.json")
    again = Calibration.load(path)
    np.testing.assert_array_equal(again.estimate, calibration.estimate)
    np.testing.assert_array_equal(again.covariance, calibration.covariance)
    assert again.states == calibration.states and again.bryan_factor == calibration.bryan_factor
    with pytest.raises(InputError, match="already exists"):
        calibration.save(path)
    doc = json.loads(path.read_text())
    doc["version"] = 99
    (tmp_path / "v99.json").write_text(json.dumps(doc))
    with pytest.raises(InputError, match="version 99 is not known"):
        Calibration.load(tmp_path / "v99.json")
    (tmp_path / "other.json").write_text('{"hello": 1}')
    with pytest.raises(InputError, match="not a cvgnav calibration"):
        Calibration.load(tmp_path / "other.json")
    (tmp_path / "junk.json").write_text("[1, 2")
    with pytest.raises(InputError, match="not a cvgnav calibration"):
        Calibration.load(tmp_path / "junk.json")
    doc = json.loads(path.read_text())
    doc["covariance"] = [[1, 0, 0], [0, -1, 0], [0, 0, 1]]
    (tmp_path / "neg.json").write_text(json.dumps(doc))
    with pytest.raises(InputError, match="positive semi-definite"):
        Calibration.load(tmp_path / "neg.json")


def test_a_calibration_of_another_gyro_is_refused(calibration):
    _, log = _field_run(50)
    with pytest.raises(InputError, match="Bryan factor"):
        apply_calibration(log, calibration, bryan_factor=0.30)
    no_pattern = TurntableLog(frame=log.frame.drop(columns=["pattern_angle_deg"]), params=log.params)
    with pytest.raises(InputError, match="has no pattern_angle_deg"):
        apply_calibration(no_pattern, calibration)


def test_online_steps_equal_the_whole_log(calibration):
    sim, log = _field_run(60)
    sim_short = TurntableLog(frame=log.frame.iloc[:400].reset_index(drop=True), params=log.params)
    whole = apply_calibration(sim_short, calibration, settings=ekf.EkfSettings(readout_noise_deg=0.087))
    model, state = start_filter(calibration, readout_noise=0.087 * DEG)
    t, g, th, ta = sim_short.time, sim_short.gyro_angle, sim_short.pattern_angle(), sim_short.table_angle
    for i in range(t.size):
        state, out = ekf.step(state, model, time=t[i], gyro_angle=g[i], pattern_angle=th[i], table_angle=ta[i])
        assert out.corrected_angle == pytest.approx(whole.corrected_angle[i], abs=1e-12)
        assert out.corrected_angle_sigma == pytest.approx(whole.corrected_angle_sigma[i], rel=1e-10)


def test_command_line_save_apply_refuse(tmp_path, monkeypatch, capsys):
    monkeypatch.chdir(tmp_path)
    assert (
        main(
            ["simulate", "--profile", "steps:60,-90,150@20", "--duration", "60", "--seed", "1", "--out", "cal_run.csv"]
        )
        == 0
    )
    assert (
        main(
            [
                "simulate",
                "--profile",
                "sine:120,80,7",
                "--duration",
                "60",
                "--reference",
                "none",
                "--seed",
                "2",
                "--out",
                "field.csv",
            ]
        )
        == 0
    )
    assert (
        main(
            [
                "correct",
                "cal_run.csv",
                "--method",
                "ekf",
                "--out",
                "c.csv",
                "--summary",
                "c.json",
                "--save-calibration",
                "cal.json",
            ]
        )
        == 0
    )
    doc = json.loads((tmp_path / "cal.json").read_text())
    assert doc["format"] == "cvgnav-calibration" and doc["version"] == 1 and len(doc["covariance"]) == 3
    assert doc["source_log"] == "cal_run.csv" and len(doc["source_log_sha256"]) == 64
    capsys.readouterr()
    # without a calibration a log with no reference is refused, for both methods, saying what is missing
    for method in ("ekf", "lsq"):
        assert main(["correct", "field.csv", "--method", method, "--out", "f.csv", "--summary", "f.json"]) == 2
        assert "no reference samples" in capsys.readouterr().err
    assert not (tmp_path / "f.csv").exists()
    assert (
        main(
            [
                "correct",
                "field.csv",
                "--method",
                "ekf",
                "--calibration",
                "cal.json",
                "--out",
                "f.csv",
                "--summary",
                "f.json",
            ]
        )
        == 0
    )
    out = read_log_like(tmp_path / "f.csv")
    truth = read_log(tmp_path / "field.csv").true_case_angle() / DEG
    assert np.sqrt(np.mean((out["corrected_angle_deg"] - truth) ** 2)) < 1.5 * 0.087
    assert (
        main(
            [
                "correct",
                "field.csv",
                "--method",
                "ekf",
                "--calibration",
                "cal.json",
                "--bryan-factor",
                "0.3",
                "--out",
                "g.csv",
                "--summary",
                "g.json",
            ]
        )
        == 2
    )
    assert "Bryan factor" in capsys.readouterr().err
    assert (
        main(
            [
                "correct",
                "field.csv",
                "--method",
                "ekf",
                "--calibration",
                "field.csv",
                "--out",
                "g.csv",
                "--summary",
                "g.json",
            ]
        )
        == 2
    )
    assert "not a cvgnav calibration" in capsys.readouterr().err
    assert not (tmp_path / "g.csv").exists()
    # the thesis figures are for the batch fits: refused before anything is written
    assert (
        main(
            [
                "correct",
                "field.csv",
                "--method",
                "lsq",
                "--calibration",
                "cal.json",
                "--plots",
                "figs",
                "--out",
                "g.csv",
                "--summary",
                "g.json",
            ]
        )
        == 2
    )
    assert "--plots" in capsys.readouterr().err
    assert not (tmp_path / "figs").exists() and not (tmp_path / "g.csv").exists()


def read_log_like(path):
    import pandas as pd

    return pd.read_csv(path)


def test_the_calibration_layout_is_the_state_table():
    from cvgnav.calibration import REQUIRED_STATES, UNITS, filter_prior
    from cvgnav.ekf_model import STATES

    assert UNITS == {s.name: s.unit for s in STATES if s.parameter}
    assert "angle_error" not in UNITS and "held_angle" not in UNITS  # per-log states travel in no calibration
    assert REQUIRED_STATES == ("damping_mismatch_cos", "damping_mismatch_sin", "drift")
    # a calibration with the 4-theta harmonic switches it on, and its block lands by name
    names = ("damping_mismatch_cos", "damping_mismatch_sin", "drift", "harmonic4_cos", "harmonic4_sin")
    rng = np.random.default_rng(5)
    A = rng.normal(size=(5, 5)) * 1e-3
    cal = Calibration(
        states=names,
        estimate=np.array([0.01, -0.004, 1e-6, 0.002, 0.001]),
        covariance=A @ A.T,
        bryan_factor=GYRO.bryan_factor,
        theta_reference="pattern_angle_deg",
        readout_noise=GYRO.readout_noise,
        method="ekf",
    )
    settings, (x0, P0) = filter_prior(
        cal, ekf.EkfSettings(estimate_bryan_factor_error=True), has_reference=False, inflation=3.0
    )
    assert settings.harmonic4 and settings.estimate_bryan_factor_error
    layout = ekf.EkfModel.from_settings(settings, bryan_factor=GYRO.bryan_factor, readout_noise=1e-3).state_names
    assert layout == ("angle_error",) + names + ("bryan_factor_error",)
    np.testing.assert_array_equal(x0, np.concatenate([[0.0], cal.estimate, [0.0]]))
    np.testing.assert_allclose(P0[1:6, 1:6], 9.0 * cal.covariance, rtol=1e-15)
    # the angle: the floor of a log without reference; epsilon: the settings' prior, scaled like the whole
    # parameter block (as before the state table)
    assert P0[0, 0] == pytest.approx(1e-18) and P0[6, 6] == pytest.approx(9.0 * 0.01**2)
    assert not P0[0, 1:].any() and not P0[6, :6].any()


@pytest.mark.parametrize(
    "changes, message",
    [
        ({"states": ("drift", "damping_mismatch_cos", "damping_mismatch_sin")}, "must start with damping_mismatch_cos"),
        ({"bryan_factor": 2.0}, "calibration: the Bryan factor must lie in"),
        ({"theta_reference": "elsewhere"}, "theta_reference 'elsewhere' is not known"),
    ],
)
def test_refused_calibration_documents(changes, message):
    fields = dict(
        states=("damping_mismatch_cos", "damping_mismatch_sin", "drift"),
        estimate=np.zeros(3),
        covariance=np.eye(3),
        bryan_factor=0.38,
        theta_reference="first_sample",
        readout_noise=1e-3,
        method="ekf",
    )
    Calibration(**fields)  # the document itself is fine
    with pytest.raises(InputError, match=message):
        Calibration(**{**fields, **changes})
