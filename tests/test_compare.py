"""cvgnav compare: the three methods on one log, scored against the reference."""

import dataclasses
import json

import numpy as np
import pandas as pd
import pytest

from cvgnav.cli import main
from cvgnav.compare import compare_log
from cvgnav.logio import TurntableLog, write_log
from cvgnav.params import SEED_GYRO
from cvgnav.profiles import ConstantRate, ReferenceSegments, SineRate
from cvgnav.simulate import simulate
from cvgnav.units import DEG

SIGMA_DEG = SEED_GYRO.readout_noise / DEG


def log_of(profile, *, reference=None, duration=60.0, seed=1):
    res = simulate(
        SEED_GYRO,
        profile,
        duration=duration,
        sample_rate=500.0,
        reference=reference or ReferenceSegments(None),
        rng=np.random.default_rng(seed),
    )
    return res, TurntableLog.from_simulation(res)


def test_thesis_like_run_ekf_beats_the_thesis_method():
    _, log = log_of(ConstantRate(180.0 * DEG))
    table = compare_log(log).to_frame()
    ekf, thesis = table.loc["ekf"], table.loc["batch"]
    assert ekf["rms_vs_reference_deg"] < 1.1 * SIGMA_DEG
    # the thesis's line keeps the offset and the second-order scale-factor error: about 3.6x worse
    assert thesis["rms_vs_reference_deg"] > 3.0 * ekf["rms_vs_reference_deg"]
    assert ekf["vs_thesis"] == pytest.approx(thesis["rms_vs_reference_deg"] / ekf["rms_vs_reference_deg"])
    # forgiven a line, the thesis method is within a fraction of a percent: its sinusoid is right at 180 deg/s
    assert ekf["rms_detrended_deg"] < thesis["rms_detrended_deg"] < 1.01 * ekf["rms_detrended_deg"]
    assert table.loc["gyro (uncorrected)", "improvement"] == 1.0
    assert ekf["improvement"] > 5.0
    for method in ("batch", "lsq", "ekf"):
        assert abs(table.loc[method, "damping_mismatch_per_s"] - SEED_GYRO.damping_mismatch) < 1e-3


def test_varying_rate_ekf_beats_the_thesis_method_by_far():
    _, log = log_of(SineRate(120.0 * DEG, 90.0 * DEG, 10.0))
    table = compare_log(log).to_frame()
    assert table.loc["ekf", "rms_vs_reference_deg"] < 1.1 * SIGMA_DEG
    assert table.loc["ekf", "vs_thesis"] > 100.0
    assert "constant table rate" in table.loc["batch", "note"]


def test_rms_against_the_truth_where_the_reference_stops():
    res, log = log_of(SineRate(120.0 * DEG, 90.0 * DEG, 10.0), reference=ReferenceSegments(((0.0, 20.0),)))
    comparison = compare_log(log)
    table = comparison.to_frame()
    assert table.loc["ekf", "rms_vs_truth_deg"] < 1.5 * SIGMA_DEG
    ekf = next(s for s in comparison.scores if s.method == "ekf")
    assert ekf.sigma is not None and ekf.sigma.shape == res.time.shape


def test_cli_compare_and_correct(tmp_path, capsys):
    res, _ = log_of(ConstantRate(180.0 * DEG), duration=10.0)
    path = tmp_path / "run.csv"
    write_log(res, path)
    png = tmp_path / "overlay.png"
    assert main(["compare", str(path), "--plot", str(png)]) == 0
    out = capsys.readouterr().out
    assert "RMS vs ref" in out and "RMS vs truth" in out and "ekf" in out and png.stat().st_size > 10_000
    assert main(["compare", str(path), "--plot", str(png)]) == 2
    assert "exists" in capsys.readouterr().err
    out_csv, summary = tmp_path / "ekf.csv", tmp_path / "ekf.json"
    assert (
        main(["correct", str(path), "--method", "ekf", "--out", str(out_csv), "--summary", str(summary), "--smooth"])
        == 0
    )
    frame = pd.read_csv(out_csv)
    assert {"time_s", "corrected_angle_deg", "corrected_angle_sigma_deg", "lock_in"} <= set(frame.columns)
    data = json.loads(summary.read_text())
    assert data["method"] == "ekf" and data["smoothed"] is True
    assert abs(data["damping_mismatch_per_s"] - SEED_GYRO.damping_mismatch) < 3 * data["damping_mismatch_sigma_per_s"]


def test_cli_compare_refuses_a_log_without_reference(tmp_path, capsys):
    res = simulate(
        SEED_GYRO,
        ConstantRate(180.0 * DEG),
        duration=2.0,
        sample_rate=100.0,
        reference=ReferenceSegments(()),
        rng=np.random.default_rng(0),
    )
    path = tmp_path / "noref.csv"
    write_log(res, path)
    assert main(["compare", str(path)]) == 2
    err = capsys.readouterr().err
    assert "no reference samples" in err and "no loop efforts" in err and "Traceback" not in err


def off_scale_lines(ax):
    """Labels of the curves drawn in ``ax`` that leave its y range."""
    low, high = ax.get_ylim()
    hidden = []
    for line in ax.get_lines():
        y = np.asarray(line.get_ydata(), float)
        if y.size and not line.get_label().startswith("_") and np.nanmax(np.abs(y)) > max(abs(low), abs(high)):
            hidden.append(line.get_label())
    return hidden


def notes(ax):
    return "\n".join(text.get_text() for text in ax.texts)


@pytest.mark.parametrize(
    "profile", [ConstantRate(180.0 * DEG), SineRate(120.0 * DEG, 90.0 * DEG, 10.0)], ids=["constant", "sine"]
)
def test_every_panel_names_the_methods_off_its_scale(profile):
    _, log = log_of(profile, duration=20.0)
    comparison = compare_log(log)
    fig = comparison.figure()
    full, zoomed = fig.axes[:2]
    named = 0
    for ax in (full, zoomed):
        for label in off_scale_lines(ax):
            method = label.split(",")[0]
            assert method in notes(ax), (label, notes(ax))
            named += 1
        # a method not drawn at all is named in every panel
        for line in full.get_lines():
            if "not drawn" in line.get_label():
                assert line.get_label() in notes(ax)
                named += 1
    # the thesis method is off the zoomed scale in both runs (far off in the sine run): the notes are exercised
    assert named >= 1 and "thesis batch" in notes(zoomed)
    if profile.describe().startswith("sine"):
        assert "not drawn" in notes(full) and "not drawn" in notes(zoomed)


def test_a_panel_without_off_scale_methods_has_no_note():
    _, log = log_of(ConstantRate(180.0 * DEG), duration=20.0)
    comparison = compare_log(log)
    lsq_and_ekf = dataclasses.replace(comparison, scores=tuple(s for s in comparison.scores if s.method != "batch"))
    fig = lsq_and_ekf.figure()
    assert all(not ax.texts for ax in fig.axes)


def test_format_table_prints_rms_detrended():
    _, log = log_of(ConstantRate(180.0 * DEG), duration=20.0)
    comparison = compare_log(log)
    text = comparison.format_table()
    frame = comparison.to_frame()
    header = text.splitlines()[1].split("  ")
    assert "RMS detrended" in [h.strip() for h in header if h.strip()]
    for method in ("gyro (uncorrected)", "batch", "lsq", "ekf"):
        row = next(line for line in text.splitlines() if line.startswith(method))
        assert f"{frame.loc[method, 'rms_detrended_deg']:.4f}" in row
        # the columns that were there keep their numbers
        assert f"{frame.loc[method, 'rms_vs_reference_deg']:.4f}" in row
        assert f"{frame.loc[method, 'rms_vs_truth_deg']:.4f}" in row


# --- logs without a table reference (issue 12) ----------------------------------------------
def _no_reference(**kw):
    res = simulate(SEED_GYRO, duration=20.0, sample_rate=500.0, reference=ReferenceSegments(()),
                   rng=np.random.default_rng(3), **kw)  # fmt: skip
    return res, TurntableLog.from_simulation(res)


@pytest.mark.parametrize(
    "kind",
    [
        dict(profile=ConstantRate(180.0 * DEG), efforts=True),  # the loops' efforts, turning case
        dict(profile=ConstantRate(0.0), virtual_rate=ConstantRate(30.0 * DEG)),  # still bench, virtual precession
    ],
    ids=["efforts", "still-bench"],
)
def test_a_log_without_reference_is_scored_against_the_sidecar_truth(kind):
    res, log = _no_reference(**kind)
    assert not np.any(log.reference_mask)
    comparison = compare_log(log)
    assert comparison.scored_against == "truth"
    frame = comparison.to_frame()
    assert frame.loc["lsq", "note"] == "skipped: lsq needs reference samples and this log has none"
    assert np.isnan(frame.loc["lsq", "rms_vs_truth_deg"])
    assert frame["rms_vs_reference_deg"].isna().all()
    ekf = next(s for s in comparison.scores if s.method == "ekf").corrected
    # a second computation of the scores, from the simulator's arrays
    truth_rms = np.sqrt(np.mean((ekf - res.case_angle) ** 2))
    raw_rms = np.sqrt(np.mean((res.gyro_angle - res.case_angle) ** 2))
    assert frame.loc["ekf", "rms_vs_truth_deg"] == pytest.approx(truth_rms / DEG, rel=1e-12)
    assert frame.loc["ekf", "improvement"] == pytest.approx(raw_rms / truth_rms, rel=1e-12)
    batch = frame.loc["batch", "rms_vs_truth_deg"]
    assert frame.loc["ekf", "vs_thesis"] == pytest.approx(batch / frame.loc["ekf", "rms_vs_truth_deg"], rel=1e-12)
    assert frame.loc["ekf", "rms_vs_truth_deg"] < 1.1 * SIGMA_DEG < raw_rms / DEG
    text = comparison.format_table()
    assert "scored against the simulator's true case angle" in text and "RMS vs ref" not in text
    assert "skipped: lsq needs reference samples" in text
    fig = comparison.figure()
    assert "the log has no reference" in fig.axes[0].get_title()


def test_a_log_without_reference_or_truth_shows_the_estimates_only():
    _, log = _no_reference(profile=ConstantRate(180.0 * DEG), efforts=True)
    log = TurntableLog(log.frame, params=log.params, settings=log.settings)
    comparison = compare_log(log)
    assert comparison.scored_against is None
    frame = comparison.to_frame()
    assert frame["improvement"].isna().all() and "rms_vs_truth_deg" not in frame
    assert (
        abs(frame.loc["ekf", "damping_mismatch_per_s"] - SEED_GYRO.damping_mismatch)
        < 4 * (frame.loc["ekf", "damping_mismatch_sigma_per_s"])
    )
    assert "nothing to score the corrected angle against" in comparison.format_table()
    assert "nothing to score" in notes(comparison.figure().axes[0])


def test_cli_compare_a_simulated_log_without_reference(tmp_path, capsys):
    path = tmp_path / "eff.csv"
    args = ["simulate", "--efforts", "--reference", "none", "--duration", "10", "--out", str(path)]
    assert main(args) == 0
    capsys.readouterr()
    assert main(["compare", str(path)]) == 0
    out = capsys.readouterr().out
    assert "RMS vs truth" in out and "skipped: lsq" in out
