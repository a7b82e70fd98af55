"""The per-effect study (experiments/effects_study.py): its story holds on seeded cases, its table and figure."""

import dataclasses
import importlib.util
import math
import sys
from pathlib import Path

import pandas as pd
import pytest

PATH = Path(__file__).resolve().parents[1] / "experiments" / "effects_study.py"


@pytest.fixture(scope="module")
def study():
    spec = importlib.util.spec_from_file_location("effects_study", PATH)
    module = importlib.util.module_from_spec(spec)
    sys.modules["effects_study"] = module  # dataclasses look their module up there
    spec.loader.exec_module(module)
    yield module
    del sys.modules["effects_study"]


def effect(study, name):
    return next(e for e in study.EFFECTS if e.name == name)


def test_a_large_4theta_harmonic_is_chosen_by_auto_and_corrected_to_the_floor(study):
    row = study.run_case(effect(study, "harmonic4"), 3e-3, seed=0)
    assert row["auto_model"] == "base+harmonic4"
    assert row["auto_right"] is True
    assert row["default_rms_over_floor"] <= 1.1
    assert row["explicit_rms_over_floor"] <= 1.1
    assert row["base_rms_over_floor"] > 2.0  # the effect is real: the four-state filter pays for it


def test_a_bryan_factor_off_is_found_without_a_logged_pattern_angle(study):
    row = study.run_case(effect(study, "bryan_factor"), 1e-2, seed=1)
    assert "bryan_factor_error" in row["auto_model"]
    assert row["default_rms_over_floor"] <= 1.1
    assert row["base_rms_over_floor"] > 3.0


def test_an_effect_no_state_describes_is_flagged(study):
    row = study.run_case(effect(study, "dead_zone"), 0.03, seed=0)  # dead zone 14 deg/s x 2, rates down to 30 deg/s
    assert row["flagged"] is True
    assert row["default_rms_over_floor"] > 2.0
    assert math.isnan(row["explicit_rms_over_floor"])


def test_thresholds_are_the_smallest_magnitudes_where_half_the_seeds_detect(study):
    rows = []
    for magnitude, right, flagged in ((0.0, 0.0, 0.0), (1.0, 0.0, 0.0), (2.0, 0.5, 0.0), (4.0, 1.0, 1.0)):
        base_flagged = 0.5 if magnitude > 1 else 0.0
        rows.append(
            {"effect": "harmonic4", "magnitude": magnitude, "unit": "1/s", "base_rms_over_floor": 1.0 + magnitude,
             "default_rms_over_floor": 1.0, "explicit_rms_over_floor": 1.0, "auto_model": "base",
             "auto_right_fraction": right, "flagged_fraction": flagged, "base_flagged_fraction": base_flagged,
             "explicit_flagged_fraction": 0.0, "seeds": 2}
        )  # fmt: skip
    limits = study.thresholds(pd.DataFrame(rows)).set_index("effect")
    assert limits.loc["harmonic4", "select_at"] == 2.0
    assert limits.loc["harmonic4", "flag_at"] == 4.0
    assert limits.loc["harmonic4", "detected_at"] == 2.0
    assert limits.loc["harmonic4", "base_flag_at"] == 2.0
    assert limits.loc["harmonic4", "base_at_largest"] == 5.0
    assert limits.loc["harmonic4", "default_worst"] == 1.0


def test_quick_run_writes_the_tables_and_the_figure(study, tmp_path, capsys):
    assert study.main(["--quick", "--effects", "pickoff_gain", "--out", str(tmp_path)]) == 0
    printed = capsys.readouterr().out
    assert "pickoff_gain" in printed and "base+pickoff_error" in printed
    table = pd.read_csv(tmp_path / "effects.csv")
    assert list(table["magnitude"]) == [0.0, 1e-4, 1e-3, 1e-2]
    largest = table.iloc[-1]
    assert largest["auto_model"] == "base+pickoff_error"
    assert largest["default_rms_over_floor"] <= 1.1 < 2.0 < largest["base_rms_over_floor"]
    assert (tmp_path / "effects.png").stat().st_size > 10_000
    assert (tmp_path / "thresholds.md").read_text().startswith("| effect")
    assert (tmp_path / "effects.md").read_text().startswith("## pickoff_gain: pickoff gain asymmetry")


def test_more_readout_noise_raises_the_detection_threshold(study, tmp_path):
    harmonic4 = dataclasses.replace(effect(study, "harmonic4"), magnitudes=(6.69e-05, 1.73e-4, 4.48e-4, 1.16e-3))
    table = study.sensitivity((harmonic4,), seeds=(0,), noise_factors=(0.5, 2.0), first_references=(30.0,))
    table = table.set_index("noise_factor")
    quiet, noisy = table.loc[0.5, "detected_at"], table.loc[2.0, "detected_at"]
    assert math.isfinite(quiet) and math.isfinite(noisy)
    assert quiet < noisy  # the 4-theta term must stand out of the noise to be chosen
    study.plot_sensitivity(table.reset_index(), tmp_path / "sensitivity.png")
    assert (tmp_path / "sensitivity.png").stat().st_size > 10_000
