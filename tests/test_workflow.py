"""The correction workflow: one policy for every command, every method run once."""

from __future__ import annotations

import numpy as np
import pytest

from cvgnav import workflow
from cvgnav.errors import InputError
from cvgnav.logio import TurntableLog
from cvgnav.params import SEED_GYRO
from cvgnav.profiles import ConstantRate, ReferenceSegments
from cvgnav.results import COMMON_SUMMARY_KEYS, CorrectionResult
from cvgnav.simulate import simulate
from cvgnav.units import DEG


@pytest.fixture(scope="module")
def log():
    run = simulate(
        SEED_GYRO, ConstantRate(180 * DEG), duration=20.0, sample_rate=200.0, rng=np.random.default_rng(4), seed=4
    )
    return TurntableLog.from_simulation(run)


@pytest.fixture(scope="module")
def log_without_reference():
    run = simulate(
        SEED_GYRO,
        ConstantRate(180 * DEG),
        duration=10.0,
        sample_rate=200.0,
        reference=ReferenceSegments.parse("none"),
        rng=np.random.default_rng(5),
        seed=5,
    )
    return TurntableLog.from_simulation(run)


def test_bryan_factor_sources(log, log_without_reference):
    assert workflow.resolve_bryan_factor(log) == (SEED_GYRO.bryan_factor, "simulator sidecar")
    assert workflow.resolve_bryan_factor(log, 0.3) == (0.3, "--bryan-factor")
    bare = TurntableLog(frame=log.frame, params=None, truth=None, settings={})
    assert workflow.resolve_bryan_factor(bare) == (SEED_GYRO.bryan_factor, "seed gyro (default)")
    for bad in (0.0, -0.3, 1.5, 1e-300, float("nan"), float("inf")):
        with pytest.raises(InputError, match="Bryan factor"):
            workflow.resolve_bryan_factor(log, bad)


@pytest.mark.parametrize(
    "choices, streamed",
    [
        (workflow.Choices(method="ekf"), True),
        (workflow.Choices(method="ekf", smooth=True), True),
        (workflow.Choices(method="lsq"), True),
        (workflow.Choices(method="batch"), False),
        (workflow.Choices(method="lsq", plots=True), False),
        (workflow.Choices(method="ekf", stream=False), False),
    ],
)
def test_every_method_that_can_streams_by_default(choices, streamed):
    assert workflow.streams(choices) is streamed


@pytest.mark.parametrize(
    "choices, message",
    [
        (workflow.Choices(method="ekf", plots=True), "--plots"),
        (workflow.Choices(method="batch", save_calibration=True), "no physical calibration"),
        (workflow.Choices(method="batch", stream=True), "--stream is for --method ekf or lsq"),
        (workflow.Choices(method="lsq", stream=True, plots=True), "--plots draws from the whole log"),
        (workflow.Choices(method="ekf", stream=True, chunk_rows=0), "--chunk-rows"),
        (workflow.Choices(method="nonsense"), "unknown method"),
        (workflow.Choices(method="ekf", calibration_inflation=float("inf")), "--calibration-inflation"),
        (workflow.Choices(method="ekf", bryan_factor=2.0), "Bryan factor"),
    ],
)
def test_meaningless_choices_are_refused_before_any_work(choices, message):
    with pytest.raises(InputError, match=message):
        workflow.check_choices(choices)


def test_filter_settings_only_tune_the_filter(log):
    from cvgnav.ekf import EkfSettings

    with pytest.raises(InputError, match="--ekf settings tune the filter"):
        workflow.correct(log, workflow.Choices(method="lsq", settings=EkfSettings()))


@pytest.mark.parametrize("method", ["lsq", "ekf"])
def test_no_reference_is_refused_with_one_message(log_without_reference, method):
    with pytest.raises(InputError, match="no reference samples"):
        workflow.correct(log_without_reference, workflow.Choices(method=method))
    result = workflow.run_methods(log_without_reference, methods=(method,))[method]
    assert isinstance(result, InputError) and "no reference samples" in str(result)


@pytest.mark.parametrize("method", workflow.METHODS)
@pytest.mark.parametrize("scale", [0.0, 1e-300, 1e-4])
def test_a_dead_gyro_under_a_turning_table_is_refused(log, method, scale):
    """A gyro column that does not follow the table (a sensor logging zeros, a unit error) is refused."""
    frame = log.frame.copy()
    frame["gyro_angle_deg"] = frame["gyro_angle_deg"] * scale
    dead = TurntableLog(frame, params=log.params)
    with pytest.raises(InputError, match="dead or disconnected"):
        workflow.correct(dead, workflow.Choices(method=method))
    with pytest.raises(InputError, match="dead or disconnected"):
        workflow.run_methods(dead, methods=(method,))


@pytest.mark.parametrize("method", workflow.METHODS)
def test_a_constant_gyro_angle_is_refused_without_reference_too(log_without_reference, method):
    frame = log_without_reference.frame.copy()
    frame["gyro_angle_deg"] = 12.0
    dead = TurntableLog(frame, params=log_without_reference.params)
    with pytest.raises(InputError, match="on every one of its"):
        workflow.correct(dead, workflow.Choices(method=method))


def test_a_gyro_that_follows_the_table_at_any_sane_scale_is_not_refused(log):
    """The rule is far from a real gyro: one at half its scale (a wrong k) is still a reading, fitted."""
    frame = log.frame.copy()
    frame["gyro_angle_deg"] = frame["gyro_angle_deg"] * 0.5
    half = TurntableLog(frame, params=log.params)
    assert workflow.correct(half, workflow.Choices(method="lsq")).summary["method"] == "lsq"


def test_every_method_speaks_the_same_language(log):
    results = workflow.run_methods(log)
    assert list(results) == ["batch", "lsq", "ekf"]
    for name, result in results.items():
        assert isinstance(result, CorrectionResult), name
        summary = result.summary()
        missing = [key for key in COMMON_SUMMARY_KEYS if key not in summary]
        assert not missing, f"{name} summary lacks {missing}"
        assert summary["method"] == name
        assert summary["samples"] == log.time.size
        assert result.corrected_angle.shape == log.time.shape
        frame = result.to_frame()
        np.testing.assert_allclose(frame["corrected_angle_deg"].to_numpy(), result.corrected_angle / DEG)


def test_the_bryan_factor_reaches_every_method(log):
    """compare --bryan-factor used to miss the thesis method (a bug): every method gets the same k."""
    k1, k2 = SEED_GYRO.bryan_factor, 0.3
    one = workflow.run_methods(log, bryan_factor=k1)
    two = workflow.run_methods(log, bryan_factor=k2)
    for name in ("batch", "lsq", "ekf"):
        assert two[name].summary()["bryan_factor"] == pytest.approx(k2), name
    # the case-angle error's amplitude is A = Delta(1/tau)/(4 k^2 Omega) at w = 2 k Omega, so the
    # same fitted sinusoid (A, w) implies Delta(1/tau) = 2 k w A: proportional to the k given
    ratio = two["batch"].summary()["damping_mismatch_per_s"] / one["batch"].summary()["damping_mismatch_per_s"]
    assert ratio == pytest.approx(k2 / k1, rel=1e-9)


def test_compare_and_report_run_each_method_once(log, monkeypatch):
    import matplotlib

    matplotlib.use("Agg")
    from cvgnav import ekf, lsq, report, thesis

    calls = {"batch": 0, "lsq": 0, "ekf": 0}

    def counting(name, function):
        def wrapped(*args, **kwargs):
            calls[name] += 1
            return function(*args, **kwargs)

        return wrapped

    monkeypatch.setattr(thesis, "correct_thesis", counting("batch", thesis.correct_thesis))
    monkeypatch.setattr(lsq, "correct_lsq", counting("lsq", lsq.correct_lsq))
    monkeypatch.setattr(ekf, "correct_log", counting("ekf", ekf.correct_log))
    page = report.build_report(log)
    assert calls == {"batch": 1, "lsq": 1, "ekf": 1}
    assert "EKF convergence" in page.html


def test_a_calibration_travels_through_the_workflow(log, log_without_reference):
    first = workflow.correct(log, workflow.Choices(method="ekf", save_calibration=True))
    assert first.calibration is not None
    applied = workflow.correct(
        log_without_reference,
        workflow.Choices(method="lsq", calibration=first.calibration, calibration_source="cal.json"),
    )
    assert applied.summary["calibration"] == "cal.json"
    assert applied.summary["calibration_refined"] is False
    truth = log_without_reference.true_case_angle()
    error = applied.result.corrected_angle - truth
    error -= error.mean()
    assert np.sqrt(np.mean(error**2)) < 2 * SEED_GYRO.readout_noise
    with pytest.raises(InputError, match="filter's job"):
        workflow.correct(log, workflow.Choices(method="lsq", calibration=first.calibration))


def test_a_gated_reference_sample_is_named_in_a_warning(log):
    """A table glitch the innovation gate keeps out is counted in the summary and named (time, value)."""
    frame = log.frame.copy()
    row = len(frame) * 3 // 4
    frame.loc[row, "table_angle_deg"] += 5.0
    glitched = TurntableLog(frame, params=log.params)
    correction = workflow.correct(glitched, workflow.Choices(method="ekf"))
    assert correction.summary["gated_samples"] == 1
    lines = [w for w in correction.warnings if "innovation gate" in w]
    assert len(lines) == 1 and f"time_s {frame['time_s'][row]:.6g}" in lines[0]
    clean = workflow.correct(log, workflow.Choices(method="ekf"))
    assert not any("innovation gate" in w for w in clean.warnings)


def test_a_log_with_efforts_and_no_reference_is_corrected_by_the_filter_not_by_lsq():
    """The amplitude effort measures the bias phasor without a turntable (issue 12): the filter takes the
    log, lsq (which needs the table angle) refuses it with the one no-reference message."""
    run = simulate(
        SEED_GYRO.replace(effort_noise=1e-4),
        ConstantRate(90 * DEG),
        duration=10.0,
        sample_rate=200.0,
        reference=ReferenceSegments.parse("none"),
        efforts=True,
        rng=np.random.default_rng(6),
        seed=6,
    )
    log = TurntableLog.from_simulation(run)
    correction = workflow.correct(log, workflow.Choices(method="ekf"))
    truth = run.case_angle / DEG
    error = correction.result.corrected_angle / DEG - truth
    assert np.std(error) < 1.1 * SEED_GYRO.readout_noise / DEG
    assert "ekf" in workflow.run_methods(log, methods=("ekf",)) and not isinstance(
        workflow.run_methods(log, methods=("ekf",))["ekf"], InputError
    )
    with pytest.raises(InputError, match="no reference samples"):
        workflow.correct(log, workflow.Choices(method="lsq"))
