"""Model selection: the error model chosen from the reference data by forward BIC, and its evidence."""

import json
import math

import numpy as np
import pytest

from cvgnav import ekf, model_selection
from cvgnav.cli import main
from cvgnav.ekf_states import STATES
from cvgnav.errors import InputError
from cvgnav.logio import TurntableLog, write_log
from cvgnav.params import SEED_GYRO
from cvgnav.profiles import ConstantRate, RateSteps, SineRate
from cvgnav.simulate import simulate
from cvgnav.units import DEG

K = SEED_GYRO.bryan_factor
PROFILES = {
    "constant": ConstantRate(180 * DEG),
    "steps": RateSteps((90 * DEG, -180 * DEG, 270 * DEG), 10.0),
    "sine": SineRate(120 * DEG, 90 * DEG, 10.0),
}


def _log(params=SEED_GYRO, profile="sine", seed=0, duration=30.0, sample_rate=200.0, pattern_angle=True):
    res = simulate(
        params, PROFILES[profile], duration=duration, sample_rate=sample_rate, rng=np.random.default_rng(seed)
    )
    frame = res.to_frame() if pattern_angle else res.to_frame().drop(columns=["pattern_angle_deg"])
    return TurntableLog(frame=frame, params=res.params), res


def _floor_ratio(corr, res):
    late = res.time > 5.0
    return float(np.sqrt(np.mean((corr.corrected_angle - res.case_angle)[late] ** 2)) / res.params.readout_noise)


def test_the_candidates_come_from_the_state_table():
    groups = model_selection.option_groups()
    options = [spec.option for spec in STATES if spec.option is not None and not spec.automatic]
    assert list(groups.values()) == list(dict.fromkeys(options))
    assert {"harmonic4", "bryan_factor_error"} <= set(groups)
    # every optional row of the table is in exactly one group, but the log-driven ones in none
    for spec in STATES:
        if spec.option is not None:
            assert sum(spec.option == knob for knob in groups.values()) == (0 if spec.automatic else 1)
    assert not {"amplitude_effort", "quadrature_effort", "stationary_updates"} & set(groups.values())
    everything = model_selection.model_name(tuple(groups))
    assert model_selection.parse_model(everything) == tuple(groups)
    assert model_selection.parse_model("base") == ()
    assert model_selection.parse_model("bryan_factor_error+base+harmonic4") == ("harmonic4", "bryan_factor_error")
    assert model_selection.parse_model("base+estimate_bryan_factor_error") == ("bryan_factor_error",)
    with pytest.raises(InputError, match="'harmonic3' is not a state group"):
        model_selection.parse_model("base+harmonic3")


def test_the_model_setting_from_the_command_line_and_its_conflicts():
    s = ekf.EkfSettings.from_pairs(["model=Base + Harmonic4"])
    assert s.model == "base+harmonic4"
    resolved = model_selection.resolve_settings(s)
    assert resolved.harmonic4 and not resolved.estimate_bryan_factor_error
    assert ekf.EkfSettings().model == "auto" and model_selection.is_auto(ekf.EkfSettings())
    assert not model_selection.is_auto(ekf.EkfSettings(harmonic4=True))  # a knob on: an explicit choice
    with pytest.raises(InputError, match="model=base leaves out harmonic4"):
        model_selection.resolve_settings(ekf.EkfSettings(model="base", harmonic4=True))
    with pytest.raises(InputError, match="model"):
        ekf.EkfSettings(model="")
    with pytest.raises(InputError, match="not a state group"):
        ekf.assemble_filter(bryan_factor=K, theta_origin=0.0, readout_noise=1e-3, settings=ekf.EkfSettings(model="x"))


def test_an_explicit_list_is_the_old_knob():
    log, _ = _log(seed=3)
    knob = ekf.correct_log(log, settings=ekf.EkfSettings(harmonic4=True))
    listed = ekf.correct_log(log, settings=ekf.EkfSettings(model="base+harmonic4"))
    assert listed.model.state_names == knob.model.state_names
    np.testing.assert_array_equal(listed.corrected_angle, knob.corrected_angle)
    s = listed.summary()
    assert s["error_model"] == list(knob.model.state_names)
    assert (
        s["error_model_evidence"]["selection"] == "explicit" and s["error_model_evidence"]["model"] == "base+harmonic4"
    )


@pytest.mark.parametrize("profile", ["constant", "steps", "sine"])
def test_the_ideal_resonator_chooses_the_base_model(profile):
    for seed in (0, 1, 2):
        log, res = _log(profile=profile, seed=seed)
        auto = ekf.correct_log(log)
        base = ekf.correct_log(log, settings=ekf.EkfSettings(model="base"))
        s = auto.summary()
        assert s["error_model"] == ["angle_error", "damping_mismatch_cos", "damping_mismatch_sin", "drift"]
        evidence = s["error_model_evidence"]
        assert evidence["winner"] == "base" and evidence["selection"] == "auto" and evidence["whole_log"]
        # forward search from base: one run per group, and the base model's BIC is the lowest
        groups = model_selection.option_groups()
        assert set(evidence["candidates"]) == {"base"} | {f"base+{g}" for g in groups}
        bics = {name: c["bic"] for name, c in evidence["candidates"].items()}
        assert min(bics, key=bics.get) == "base"
        # the chosen model's numbers are the base model's, to the bit
        np.testing.assert_array_equal(auto.corrected_angle, base.corrected_angle)
        np.testing.assert_array_equal(auto.corrected_angle_sigma, base.corrected_angle_sigma)
        assert _floor_ratio(auto, res) < 1.05


def test_the_criterion_is_the_innovation_likelihood_with_a_bic_penalty():
    log, _ = _log(seed=5)
    corr = ekf.correct_log(log)
    # the base candidate ran without the gate; the default gate gates nothing on an ideal log
    run = ekf.correct_log(log, settings=ekf.EkfSettings(model="base", gate_probability=1.0)).run
    y, S = run.innovation[run.updated], run.innovation_variance[run.updated]
    ll = float(np.sum(-0.5 * (np.log(2 * math.pi * S) + y * y / S)))
    base = corr.summary()["error_model_evidence"]["candidates"]["base"]
    assert base["log_likelihood"] == pytest.approx(ll, rel=1e-12)
    assert base["bic"] == pytest.approx(-2 * ll + 4 * math.log(y.size), rel=1e-12)
    assert model_selection.innovation_log_likelihood(y, -S)[0] == -math.inf


def test_a_4theta_harmonic_is_chosen_and_corrected():
    params = SEED_GYRO.replace(damping_harmonic4=0.004, theta_tau4=10 * DEG)
    for profile in ("constant", "sine"):
        log, res = _log(params, profile=profile, seed=1)
        auto = ekf.correct_log(log)
        s = auto.summary()
        assert s["error_model_evidence"]["winner"] == "base+harmonic4"
        assert "harmonic4_cos" in s["error_model"] and "bryan_factor_error" not in s["error_model"]
        # the search went on from the harmonic and stopped there
        assert "base+harmonic4+bryan_factor_error" in s["error_model_evidence"]["candidates"]
        assert s["consistent"] is True
        assert _floor_ratio(auto, res) <= 1.05
        # the estimate is the simulator's harmonic, in the filter's phasor (docs/error_model.md 1)
        assert s["harmonic4_per_s"] == pytest.approx(0.004, rel=0.1)
        forced = ekf.correct_log(log, settings=ekf.EkfSettings(model="base"))
        assert forced.summary()["consistent"] is False
        assert any("data support model=base+harmonic4" in w for w in forced.warnings)


@pytest.mark.parametrize("profile", ["constant", "steps", "sine"])
def test_a_bryan_factor_half_a_percent_off_is_chosen_and_corrected(profile):
    log, res = _log(profile=profile, seed=2, pattern_angle=False)
    auto = ekf.correct_log(log, bryan_factor=1.005 * K)
    s = auto.summary()
    assert s["error_model_evidence"]["winner"] == "base+bryan_factor_error"
    assert s["error_model"][-1] == "bryan_factor_error" and s["consistent"] is True
    assert _floor_ratio(auto, res) <= 1.05
    # epsilon = k_true / k_given - 1 (cvgnav.consistency.true_states)
    assert s["bryan_factor_error"] == pytest.approx(1 / 1.005 - 1, abs=3 * s["bryan_factor_error_sigma"])
    forced = ekf.correct_log(log, bryan_factor=1.005 * K, settings=ekf.EkfSettings(model="base"))
    assert _floor_ratio(forced, res) > _floor_ratio(auto, res) + 0.02 and forced.summary()["consistent"] is False
    assert any("a Bryan factor that does not fit" in w for w in forced.warnings)


def test_the_selection_prefix():
    ref = np.ones(300_000, bool)
    assert model_selection.selection_prefix(ref) == model_selection.SELECTION_REFERENCE_SAMPLES
    assert model_selection.selection_prefix(ref[:1000]) == 1000
    sparse = np.zeros(3_000_000, bool)
    sparse[::10] = True  # 100 000 reference samples within the first million rows: the row cap
    assert model_selection.selection_prefix(sparse) == model_selection.SELECTION_MAX_SAMPLES
    mixed = np.r_[np.zeros(7, bool), np.ones(10, bool), np.zeros(5, bool)]
    assert model_selection.selection_prefix(mixed) == mixed.size


def test_a_long_log_selects_on_its_prefix(monkeypatch):
    monkeypatch.setattr(model_selection, "SELECTION_REFERENCE_SAMPLES", 1500)
    params = SEED_GYRO.replace(damping_harmonic4=0.004)
    log, res = _log(params, seed=4)
    corr = ekf.correct_log(log)
    evidence = corr.summary()["error_model_evidence"]
    assert evidence["samples"] == 1500 and evidence["reference_samples"] == 1500 and not evidence["whole_log"]
    assert evidence["winner"] == "base+harmonic4"
    # the chosen model then filters the whole log
    assert corr.run.time.size == res.time.size
    whole = ekf.correct_log(log, settings=ekf.EkfSettings(model="base+harmonic4"))
    np.testing.assert_array_equal(corr.corrected_angle, whole.corrected_angle)


def test_a_prior_fixes_the_model():
    log, _ = _log(seed=6)
    cal = ekf.correct_log(log)
    x0, P0 = cal.parameter_estimate()
    again = ekf.correct_log(log, prior=(x0, P0))
    assert again.summary()["error_model_evidence"]["selection"] == "explicit"
    assert again.model.state_names == cal.model.state_names


def test_the_command_line_reports_the_choice(tmp_path, capsys):
    res = simulate(SEED_GYRO, PROFILES["sine"], duration=20, sample_rate=100, rng=np.random.default_rng(8))
    path = tmp_path / "run.csv"
    write_log(res, path)
    summary = tmp_path / "s.json"
    args = ["correct", str(path), "--method", "ekf", "--out", str(tmp_path / "o.csv"), "--summary", str(summary)]
    assert main(args + ["--ekf", "model=auto"]) == 0
    s = json.loads(summary.read_text())
    assert s["error_model"] == ["angle_error", "damping_mismatch_cos", "damping_mismatch_sin", "drift"]
    assert s["error_model_evidence"]["winner"] == "base" and s["consistent"] is True
    assert s["setting_model"] == "auto"
    capsys.readouterr()
    bad = ["--ekf", "model=base+harmonic3", "--force"]
    assert main(args + bad) == 2
    err = capsys.readouterr().err
    assert "harmonic3" in err and "Traceback" not in err and len(err.strip().splitlines()) == 1
