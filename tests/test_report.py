"""cvgnav report: one self-contained HTML page, its evidence, and how a browser renders it."""

from __future__ import annotations

import base64
import io
import re
import shutil
import subprocess
from pathlib import Path
from types import SimpleNamespace

import numpy as np
import pytest
from PIL import Image

from cvgnav import report, report_figures
from cvgnav.cli import main
from cvgnav.compare import compare_log
from cvgnav.consistency import chi2_bounds, true_states
from cvgnav.errors import InputError
from cvgnav.logio import TurntableLog, read_log
from cvgnav.params import SEED_GYRO
from cvgnav.profiles import ConstantRate, ReferenceSegments
from cvgnav.simulate import simulate
from cvgnav.units import DEG

SAMPLE = Path(__file__).resolve().parents[1] / "data" / "sample_steps.csv"
IMAGE = re.compile(r'<img alt="([^"]*)" src="data:image/png;base64,([A-Za-z0-9+/=]+)">')
CHROMIUM = shutil.which("chromium") or ("/usr/bin/chromium" if Path("/usr/bin/chromium").exists() else None)


@pytest.fixture(scope="module")
def page(tmp_path_factory):
    out = tmp_path_factory.mktemp("report") / "report.html"
    assert main(["report", str(SAMPLE), "--out", str(out)]) == 0
    return out


def decoded_images(html_text):
    """(alt, PIL image) of every embedded PNG; fails on one that does not decode."""
    images = []
    for alt, data in IMAGE.findall(html_text):
        raw = base64.b64decode(data, validate=True)
        assert raw[:8] == b"\x89PNG\r\n\x1a\n", alt
        image = Image.open(io.BytesIO(raw))
        image.load()  # decodes the whole image
        images.append((alt, image))
    return images


def test_report_is_self_contained_and_complete(page, capsys):
    text = page.read_text()
    assert text.startswith("<!DOCTYPE html>")
    # nothing fetched from elsewhere: every image is inline
    assert not re.search(r'(src|href)="(http|//|file:)', text)
    images = decoded_images(text)
    assert len(images) == text.count("<img ") >= 6
    alts = [alt for alt, _ in images]
    for alt in (
        "the run",
        "methods compared",
        "corrected error with its sigma bands",
        "EKF convergence",
        "filter states with 3 sigma",
        "NIS over time against chi-square bounds",
        "innovation whiteness",
        "Allan deviation of raw and corrected outputs",
        "error rate against pattern angle",
    ):
        assert alt in alts
    assert all(image.size[0] >= 600 and image.size[1] >= 300 for _, image in images)
    for words in (
        "The log",
        "The gyro parameters",
        "the simulator's sidecar",
        "The corrections",
        "RMS detrended",
        "gyro (uncorrected)",
        "assumes a constant table rate",
        "simulator sidecar",
        "The error model it used",
        "angle_error, damping_mismatch_cos, damping_mismatch_sin, drift",
        "Verdict: consistent",
        "two-sided 95 % bounds",
        "Innovations white",
        "Ljung-Box",
        "IEEE 952 read-off",
        "The periodic bias against the pattern angle",
    ):
        assert words in text, words
    # a report is never written over an existing file
    assert main(["report", str(SAMPLE), "--out", str(page)]) == 2
    assert "already exists" in capsys.readouterr().err


def test_report_numbers_are_the_comparisons():
    log = read_log(SAMPLE)
    text = report.build_report(log).html
    frame = compare_log(log).to_frame()
    for method in ("lsq", "ekf"):
        assert f"{frame.loc[method, 'rms_detrended_deg']:.4g}" in text
        assert f"{frame.loc[method, 'rms_vs_truth_deg']:.4g}" in text


def test_report_refuses_a_log_without_reference(tmp_path, capsys):
    log = tmp_path / "noref.csv"
    log.write_text("time_s,gyro_angle_deg\n0,0\n0.1,1\n0.2,2\n")
    assert main(["report", str(log), "--out", str(tmp_path / "r.html")]) == 2
    assert "no reference samples" in capsys.readouterr().err
    assert not (tmp_path / "r.html").exists()


def test_report_without_sidecar_scores_against_the_reference():
    log = read_log(SAMPLE, sidecar=False)
    text = report.build_report(log).html
    assert "the seed gyro's values, not this log's truth" in text
    assert "the table reference, its longest segment (0 to 12 s)" in text
    assert len(decoded_images(text)) >= 6


# --- the evidence, against known sequences ---------------------------------------------------
def fake_filter(innovation, variance, time=None):
    """The public attributes the evidence reads, for a sequence of known statistics."""
    n = innovation.size
    run = SimpleNamespace(innovation=innovation, innovation_variance=variance, updated=np.ones(n, bool))
    return SimpleNamespace(run=run, time=np.arange(n) * 0.01 if time is None else time)


def test_nis_windows_of_a_consistent_and_of_an_overconfident_filter():
    rng = np.random.default_rng(5)
    variance = rng.uniform(0.5, 2.0, 20_000)
    y = rng.standard_normal(20_000) * np.sqrt(variance)
    good = report.nis_windows(fake_filter(y, variance), window=200)
    assert good.bounds == chi2_bounds(1, 200)
    assert good.mean.size == 100 and good.mean == pytest.approx(
        (y**2 / variance).reshape(100, 200).mean(axis=1), rel=1e-12
    )
    assert good.time[0] == pytest.approx(np.mean(np.arange(200) * 0.01))
    assert 0.88 <= good.fraction_inside <= 1.0 and good.test.inside
    bad = report.nis_windows(fake_filter(1.3 * y, variance), window=200)
    assert bad.fraction_inside < 0.2 and not bad.test.inside and bad.test.mean > bad.test.bounds[1]
    assert "above its two-sided 95 % bounds" in report._nis_verdict(bad, {})
    assert "NOT consistent" in report._nis_verdict(bad, {})
    # the filter's own test (summary key consistent) gives the verdict when the summary has it
    assert "Verdict: consistent</b> (the filter's consistency test" in report._nis_verdict(bad, {"consistent": True})


def test_whiteness_tells_white_from_correlated_innovations():
    rng = np.random.default_rng(6)
    white = report.innovation_whiteness(fake_filter(rng.standard_normal(5000), np.ones(5000)))
    assert white.band == pytest.approx(1.96 / np.sqrt(5000)) and white.lags.size == 50
    assert white.white and white.fraction_outside <= 0.12
    # AR(1) with phi = 0.5: r_k = 0.5^k
    e = rng.standard_normal(5000)
    ar = np.empty_like(e)
    ar[0] = e[0]
    for i in range(1, e.size):
        ar[i] = 0.5 * ar[i - 1] + e[i]
    coloured = report.innovation_whiteness(fake_filter(ar, np.ones(5000)))
    assert not coloured.white and coloured.ljung_box[1] < 1e-6
    assert white.ljung_box[1] > 0.05
    assert coloured.autocorrelation[:3] == pytest.approx([0.5, 0.25, 0.125], abs=0.05)


def test_evidence_needs_updates():
    few = fake_filter(np.ones(10), np.ones(10))
    with pytest.raises(InputError, match="at least 20 reference updates"):
        report.nis_windows(few)
    with pytest.raises(InputError, match="at least 20 reference updates"):
        report.innovation_whiteness(few)


def test_sidecar_truth_is_the_simulators():
    sim = simulate(SEED_GYRO, ConstantRate(180 * DEG), duration=5.0, sample_rate=200.0, rng=np.random.default_rng(2))
    log = TurntableLog.from_simulation(sim)
    result = next(s.result for s in compare_log(log).scores if s.method == "ekf")
    from_sidecar = report_figures.sidecar_true_states(log, result)
    assert np.allclose(from_sidecar, true_states(sim, result.model), rtol=0, atol=1e-12)
    # and the filter has found it: the last estimate of c, s within 3 sigma
    x, sd = result.states[-1], np.sqrt(result.state_variance[-1])
    assert np.all(np.abs(x[1:3] - from_sidecar[-1, 1:3]) < 3 * sd[1:3])
    bare = TurntableLog(log.frame)
    assert report_figures.sidecar_true_states(bare, result) is None


def test_allan_deviation_of_the_outputs():
    sim = simulate(
        SEED_GYRO,
        ConstantRate(180 * DEG),
        duration=20.0,
        sample_rate=100.0,
        reference=ReferenceSegments(((0.0, 8.0), (10.0, 11.0))),
        rng=np.random.default_rng(3),
    )
    log = TurntableLog.from_simulation(sim)
    comparison = compare_log(log)
    curves, terms, what = report_figures.output_allan_deviations(comparison)
    assert list(curves) == ["gyro (uncorrected)", "thesis batch", "least squares", "EKF"]
    assert "true case angle" in what
    # the corrected output's short-tau end is the readout noise: sigma(tau_0) = sqrt(3) Q / tau_0 (white angle noise)
    ekf = curves["EKF"]
    assert ekf.deviation[0] == pytest.approx(np.sqrt(3) * SEED_GYRO.readout_noise / ekf.tau[0], rel=0.1)
    assert terms["EKF"].angle_white_noise == pytest.approx(SEED_GYRO.readout_noise, rel=0.1)
    # without the truth: against the reference, on its longest segment
    reference_only = TurntableLog(log.frame)
    _, _, what = report_figures.output_allan_deviations(compare_log(reference_only))
    assert what == "the table reference, its longest segment (0 to 8 s)"
    short = TurntableLog(log.frame.iloc[:90])
    with pytest.raises(InputError, match="long enough"):
        report_figures.output_allan_deviations(compare_log(short))


# --- what a browser shows --------------------------------------------------------------------
def chromium(*args, tmp_path):
    command = [
        CHROMIUM,
        "--headless",
        "--no-sandbox",
        "--disable-gpu",
        "--disable-quic",
        "--no-first-run",
        "--disable-background-networking",
        "--disable-component-update",
        "--disable-sync",
        f"--user-data-dir={tmp_path / 'profile'}",
        *args,
    ]
    return subprocess.run(command, capture_output=True, text=True, timeout=180, check=False)


@pytest.mark.skipif(CHROMIUM is None, reason="chromium is not installed (.ci/run installs it with apt-get)")
def test_the_report_renders_in_headless_chromium(page, tmp_path):
    shot = tmp_path / "report.png"
    done = chromium(f"--screenshot={shot}", "--window-size=1200,3000", page.as_uri(), tmp_path=tmp_path)
    assert shot.exists(), done.stderr[-2000:]
    image = Image.open(shot)
    image.load()
    assert image.size == (1200, 3000)
    pixels = np.asarray(image.convert("RGB"), dtype=float)
    # not blank: the page's text, tables and figures cover a real part of the window
    assert (pixels.min(axis=-1) < 200).mean() > 0.02
    # the figures were drawn, not broken-image icons: the overview's gyro line (matplotlib C0) and the
    # shaded reference segments (gold) are on screen
    c0 = np.all(np.abs(pixels - [31, 119, 180]) < 40, axis=-1)
    gold = np.all(np.abs(pixels - [255, 245, 210]) < 20, axis=-1)
    assert c0.mean() > 1e-3 and gold.mean() > 1e-2

    dom = chromium("--dump-dom", page.as_uri(), tmp_path=tmp_path).stdout
    images = decoded_images(dom)
    assert len(images) == dom.count("<img ") == page.read_text().count("<img ") >= 6
    assert "Allan deviation of the raw and corrected outputs" in dom and "Verdict:" in dom


def test_whiteness_uses_the_shared_ljung_box():
    from scipy import stats

    from cvgnav.innovations import ljung_box

    rng = np.random.default_rng(8)
    y = rng.standard_normal(3000)
    y[1:] += 0.3 * y[:-1]  # MA(1): r_1 = 0.3 / 1.09, Q far above chi2(30)
    w = report.innovation_whiteness(fake_filter(y, np.full(3000, 2.0)), max_lag=30)
    assert w.ljung_box == ljung_box(w.autocorrelation, w.samples)
    # a second computation, lag by lag from the definition
    nu = y / np.sqrt(2.0)
    nu = nu - nu.mean()
    n = nu.size
    q = 0.0
    for k in range(1, 31):
        r = float(np.sum(nu[:-k] * nu[k:]) / np.sum(nu * nu))
        q += r * r / (n - k)
    q *= n * (n + 2)
    assert w.ljung_box[0] == pytest.approx(q, rel=1e-12)
    assert w.ljung_box[1] == pytest.approx(stats.chi2.sf(q, 30), rel=1e-9)
    assert not w.white


# --- logs without a table reference (issue 12) ----------------------------------------------
def test_report_of_a_log_with_efforts_and_no_reference(tmp_path, capsys):
    log = tmp_path / "eff.csv"
    assert main(["simulate", "--efforts", "--reference", "none", "--duration", "10", "--out", str(log)]) == 0
    out = tmp_path / "r.html"
    assert main(["report", str(log), "--out", str(out)]) == 0
    text = out.read_text()
    assert "no table reference in this log: scored against the simulator&#x27;s true case angle" in text
    assert "RMS vs ref, deg" not in text and "RMS vs truth, deg" in text
    assert "skipped: lsq needs reference samples" in text
    assert "amplitude-effort</b> updates" in text and "amplitude-effort updates, " in text
    assert "sidecar truth: the log has no reference" in text
    assert len(decoded_images(text)) == text.count("<img ") >= 8


def test_report_of_a_still_bench_with_virtual_precession():
    sim = simulate(SEED_GYRO, ConstantRate(0.0), duration=20.0, rng=np.random.default_rng(4),
                   virtual_rate=ConstantRate(30 * DEG), reference=ReferenceSegments(()))  # fmt: skip
    log = TurntableLog.from_simulation(sim)
    text = report.build_report(log).html
    assert "stationary-row</b> updates" in text and "stationary-row updates, " in text
    frame = compare_log(log).to_frame()
    assert f"{frame.loc['ekf', 'rms_vs_truth_deg']:.4g}" in text
    assert frame.loc["ekf", "rms_vs_truth_deg"] < 1.1 * SEED_GYRO.readout_noise / DEG
    # without the sidecar truth there is nothing to score against: the report says so and still renders
    bare = report.build_report(TurntableLog(log.frame)).html
    assert "nothing to score the corrected angle against" in bare
    assert "No Allan deviation" in bare and len(decoded_images(bare)) >= 6
