"""Streaming EKF correction: bounded memory, the whole-log numbers, nothing left on failure."""

import numpy as np
import pandas as pd
import pytest

from cvgnav import ekf
from cvgnav.cli import main
from cvgnav.errors import InputError
from cvgnav.logio import TurntableLog, read_log, write_log
from cvgnav.params import SEED_GYRO
from cvgnav.profiles import ConstantRate, ReferenceSegments, SineRate
from cvgnav.simulate import simulate
from cvgnav.stream import correct_stream
from cvgnav.units import DEG

NO_REFERENCE = ReferenceSegments(())


@pytest.fixture
def log_path(tmp_path):
    sim = simulate(
        SEED_GYRO,
        SineRate(120 * DEG, 80 * DEG, 6.0),
        duration=20,
        sample_rate=200,
        reference=ReferenceSegments(((0.0, 8.0),)),
        rng=np.random.default_rng(4),
    )
    path = tmp_path / "run.csv"
    write_log(sim, path)
    return path


@pytest.mark.parametrize("suffix", [".csv", ".parquet"])
def test_streamed_output_is_the_whole_log_output(tmp_path, log_path, suffix):
    settings = ekf.EkfSettings(readout_noise_deg=0.087)
    whole = ekf.correct_log(read_log(log_path), settings=settings)
    out = tmp_path / f"streamed{suffix}"
    res = correct_stream(log_path, out, settings=settings, chunk_rows=777, progress=False, states=True)
    streamed = pd.read_csv(out) if suffix == ".csv" else pd.read_parquet(out)
    expected = whole.to_frame()
    assert list(streamed.columns) == list(expected.columns)
    np.testing.assert_allclose(streamed["corrected_angle_deg"], expected["corrected_angle_deg"], rtol=0, atol=1e-12)
    np.testing.assert_allclose(streamed["corrected_angle_sigma_deg"], expected["corrected_angle_sigma_deg"], rtol=1e-12)
    s, w = res.summary(), whole.summary()
    for key in ("damping_mismatch_per_s", "theta_tau_deg", "drift_deg_per_h", "samples", "reference_samples"):
        assert s[key] == pytest.approx(w[key], rel=1e-12), key
    assert s["mean_nis"] == pytest.approx(w["mean_nis"], rel=1e-9)


def test_chunk_size_does_not_change_the_numbers(tmp_path, log_path):
    settings = ekf.EkfSettings(readout_noise_deg=0.087)
    a = correct_stream(log_path, tmp_path / "a.csv", settings=settings, chunk_rows=100, progress=False, states=True)
    b = correct_stream(log_path, tmp_path / "b.csv", settings=settings, chunk_rows=3001, progress=False, states=True)
    pd.testing.assert_frame_equal(pd.read_csv(tmp_path / "a.csv"), pd.read_csv(tmp_path / "b.csv"))
    assert a.summary()["damping_mismatch_per_s"] == b.summary()["damping_mismatch_per_s"]


def test_failure_leaves_nothing(tmp_path):
    bad = tmp_path / "bad.csv"
    rows = "".join(f"{0.01 * i},{i}\n" for i in range(50)) + "0.2,7\n"  # time goes back at row 51
    bad.write_text("time_s,gyro_angle_deg,table_angle_deg\n" + rows.replace("\n", ",0\n"))
    with pytest.raises(InputError, match="row 51"):
        correct_stream(bad, tmp_path / "o.csv", chunk_rows=20, progress=False)
    assert sorted(p.name for p in tmp_path.iterdir()) == ["bad.csv"]


def test_command_line_stream(tmp_path, log_path, capsys):
    out, summary = tmp_path / "o.csv", tmp_path / "s.json"
    assert (
        main(
            [
                "correct",
                str(log_path),
                "--method",
                "ekf",
                "--stream",
                "--chunk-rows",
                "500",
                "--out",
                str(out),
                "--summary",
                str(summary),
            ]
        )
        == 0
    )
    truth = read_log(log_path).true_case_angle() / DEG
    corrected = pd.read_csv(out)["corrected_angle_deg"].to_numpy()
    assert np.sqrt(np.mean((corrected - truth) ** 2)) < 1.5 * 0.087
    capsys.readouterr()
    assert (
        main(
            [
                "correct",
                str(log_path),
                "--method",
                "ekf",
                "--stream",
                "--smooth",
                "--out",
                str(tmp_path / "x.csv"),
                "--summary",
                str(tmp_path / "x.json"),
            ]
        )
        == 0
    )  # the smoother streams too since issue 13 (cvgnav.workflow_stream)
    smoothed = pd.read_csv(tmp_path / "x.csv")["corrected_angle_deg"].to_numpy()
    assert np.sqrt(np.mean((smoothed - truth) ** 2)) < 1.5 * 0.087


def test_streamed_calibration_equals_the_whole_log(tmp_path, log_path):
    from cvgnav.calibration import Calibration, apply_calibration

    cal_log = read_log(log_path)
    cal = Calibration.from_ekf(ekf.correct_log(cal_log), cal_log)
    cal.save(tmp_path / "cal.json")
    sim = simulate(
        SEED_GYRO,
        SineRate(-90 * DEG, 40 * DEG, 4.0),
        duration=10,
        sample_rate=200,
        reference=ReferenceSegments(()),
        rng=np.random.default_rng(9),
    )
    field = tmp_path / "field.parquet"
    write_log(sim, field)
    assert (
        main(
            [
                "correct",
                str(field),
                "--method",
                "ekf",
                "--stream",
                "--chunk-rows",
                "333",
                "--calibration",
                str(tmp_path / "cal.json"),
                "--ekf",
                "readout_noise_deg=0.087",
                "--out",
                str(tmp_path / "o.csv"),
                "--summary",
                str(tmp_path / "o.json"),
            ]
        )
        == 0
    )
    whole = apply_calibration(read_log(field), cal, settings=ekf.EkfSettings(readout_noise_deg=0.087))
    streamed = pd.read_csv(tmp_path / "o.csv")
    np.testing.assert_allclose(streamed["corrected_angle_deg"], whole.corrected_angle / DEG, rtol=0, atol=1e-12)
    np.testing.assert_allclose(streamed["corrected_angle_sigma_deg"], whole.corrected_angle_sigma / DEG, rtol=1e-12)


def test_the_streamed_result_is_a_correction_result(tmp_path, log_path):
    from cvgnav import results

    settings = ekf.EkfSettings(readout_noise_deg=0.087)
    out = tmp_path / "o.csv"
    res = correct_stream(log_path, out, settings=settings, chunk_rows=1000, progress=False)
    # every member of the protocol is there (looked up statically: before Python 3.12, isinstance on a
    # runtime protocol evaluates the properties, and these refuse on purpose)
    import inspect

    for member in ("method", "warnings", "time", "corrected_angle", "corrected_angle_sigma", "to_frame", "summary"):
        inspect.getattr_static(res, member)
    assert callable(res.calibration)
    assert res.method == "ekf" and res.out == out
    s = res.summary()
    assert set(results.COMMON_SUMMARY_KEYS) <= set(s) and s["streamed"] is True
    # the samples are on disk: asking for them in memory is refused with the file's name
    for attribute in ("time", "corrected_angle", "corrected_angle_sigma"):
        with pytest.raises(InputError, match=f"streamed correction keeps no samples in memory.*{out.name}"):
            getattr(res, attribute)
    with pytest.raises(InputError, match=str(out.name)):
        res.to_frame()
    # its calibration is the whole log's
    log = read_log(log_path)
    cal, whole = res.calibration(), ekf.correct_log(log, settings=settings).calibration(log)
    assert res.source.path == log_path and res.source.has_pattern_angle and len(res.source.frame) == 0
    assert cal.source_log == whole.source_log == str(log_path) and cal.source_log_sha256 == whole.source_log_sha256
    assert cal.states == whole.states
    np.testing.assert_allclose(cal.estimate, whole.estimate, rtol=1e-12, atol=0)
    np.testing.assert_allclose(cal.covariance, whole.covariance, rtol=1e-10, atol=1e-30)


def test_a_calibration_is_applied_by_the_stream_itself(tmp_path, log_path):
    from cvgnav.calibration import Calibration, apply_calibration, filter_prior

    cal_log = read_log(log_path)
    cal = Calibration.from_ekf(ekf.correct_log(cal_log), cal_log)
    sim = simulate(
        SEED_GYRO,
        SineRate(-90 * DEG, 40 * DEG, 4.0),
        duration=10,
        sample_rate=200,
        reference=ReferenceSegments(((7.0, 10.0),)),  # none in the first chunk: the column is scanned
        rng=np.random.default_rng(9),
    )
    field = tmp_path / "field.csv"
    write_log(sim, field)
    settings = ekf.EkfSettings(readout_noise_deg=0.087)
    own = correct_stream(field, tmp_path / "a.csv", settings=settings, calibration=cal, chunk_rows=500, progress=False)
    given, prior = filter_prior(cal, settings, has_reference=True)
    outside = correct_stream(field, tmp_path / "b.csv", settings=given, prior=prior, chunk_rows=500, progress=False)
    pd.testing.assert_frame_equal(pd.read_csv(tmp_path / "a.csv"), pd.read_csv(tmp_path / "b.csv"))
    whole = apply_calibration(read_log(field), cal, settings=settings)
    a = pd.read_csv(tmp_path / "a.csv")
    np.testing.assert_allclose(a["corrected_angle_deg"], whole.corrected_angle / DEG, rtol=0, atol=1e-12)
    assert own.summary()["reference_samples"] == outside.summary()["reference_samples"] > 500
    with pytest.raises(InputError, match="calibration or a prior, not both"):
        correct_stream(field, tmp_path / "c.csv", calibration=cal, prior=prior, progress=False)
    with pytest.raises(InputError, match="Bryan factor"):
        correct_stream(field, tmp_path / "c.csv", calibration=cal, bryan_factor=0.3, progress=False)
    assert not (tmp_path / "c.csv").exists()


def test_a_log_without_reference_leaves_nothing(tmp_path):
    path = tmp_path / "none.csv"
    write_log(
        simulate(SEED_GYRO, duration=5, sample_rate=100, reference=NO_REFERENCE, rng=np.random.default_rng(2)), path
    )
    before = sorted(p.name for p in tmp_path.iterdir())
    with pytest.raises(InputError, match="no reference samples"):
        correct_stream(path, tmp_path / "o.csv", chunk_rows=100, progress=False)
    assert sorted(p.name for p in tmp_path.iterdir()) == before


def _summary_agrees(streamed, whole):
    s, w = streamed.summary(), whole.summary()
    assert s["error_model"] == w["error_model"]
    assert s["error_model_evidence"] == w["error_model_evidence"]
    for key in (
        "consistent",
        "nis_window",
        "nis_windows",
        "nis_windows_outside",
        "nis_windows_allowed",
        "whiteness_lags",
    ):
        assert s[key] == w[key], key
    for key in ("mean_nis", "mean_nis_low", "mean_nis_high", "whiteness_p_value"):
        assert s[key] == pytest.approx(w[key], rel=1e-9), key
    np.testing.assert_array_equal(streamed.consistency.window_nis, whole.consistency.window_nis)


def test_the_stream_chooses_the_model_and_tests_it_as_the_whole_log(tmp_path, log_path):
    settings = ekf.EkfSettings(readout_noise_deg=0.087)
    whole = ekf.correct_log(read_log(log_path), settings=settings)
    res = correct_stream(log_path, tmp_path / "o.csv", settings=settings, chunk_rows=777, progress=False)
    assert res.summary()["error_model_evidence"]["winner"] == "base" and res.summary()["consistent"] is True
    _summary_agrees(res, whole)


def test_a_harmonic_chosen_on_a_prefix_that_spans_chunks(tmp_path, monkeypatch):
    from cvgnav import model_selection

    monkeypatch.setattr(model_selection, "SELECTION_REFERENCE_SAMPLES", 1200)  # within the third chunk of 500
    sim = simulate(
        SEED_GYRO.replace(damping_harmonic4=0.004),
        SineRate(120 * DEG, 80 * DEG, 6.0),
        duration=20,
        sample_rate=200,
        rng=np.random.default_rng(7),
    )
    path = tmp_path / "h4.csv"
    write_log(sim, path)
    settings = ekf.EkfSettings(readout_noise_deg=0.087)
    whole = ekf.correct_log(read_log(path), settings=settings)
    res = correct_stream(path, tmp_path / "o.csv", settings=settings, chunk_rows=500, progress=False)
    evidence = res.summary()["error_model_evidence"]
    assert evidence["winner"] == "base+harmonic4" and evidence["samples"] == 1200 and not evidence["whole_log"]
    _summary_agrees(res, whole)
    streamed = pd.read_csv(tmp_path / "o.csv")
    assert "harmonic4_cos_per_s" in streamed.columns
    np.testing.assert_allclose(streamed["corrected_angle_deg"], whole.corrected_angle / DEG, rtol=0, atol=1e-12)
    # an explicit model that misses the harmonic: the same verdict and the same hint as the whole log
    base = settings.replace(model="base")
    res = correct_stream(path, tmp_path / "b.csv", settings=base, chunk_rows=500, progress=False)
    whole = ekf.correct_log(read_log(path), settings=base)
    # the stream also names the gated samples, which the whole-log path leaves to the workflow
    kept = tuple(w for w in res.warnings if "innovation gate" not in w)
    assert res.summary()["consistent"] is False and kept == whole.warnings
    assert any("data support model=base+harmonic4" in w for w in res.warnings)
    _summary_agrees(res, whole)


def test_the_stream_refuses_a_dead_gyro_and_names_gated_samples(tmp_path):
    """The streamed filter applies the whole-log rules: a dead gyro refused with nothing written, a
    table glitch the gate keeps out named (time and table angle) in a warning, the lean table by default."""
    run = simulate(
        SEED_GYRO, ConstantRate(180 * DEG), duration=10.0, sample_rate=200.0, rng=np.random.default_rng(3), seed=3
    )
    frame = TurntableLog.from_simulation(run).frame.copy()
    row = len(frame) * 3 // 4
    frame.loc[row, "table_angle_deg"] += 0.6  # 7 sigma: within the reader's step bound, the gate's to catch
    path = tmp_path / "glitch.csv"
    frame.to_csv(path, index=False)
    result = correct_stream(path, tmp_path / "o.csv", bryan_factor=SEED_GYRO.bryan_factor, chunk_rows=500)
    lines = [w for w in result.warnings if "innovation gate" in w]
    assert result.gated_samples == 1 and len(lines) == 1 and f"time_s {frame['time_s'][row]:.6g}" in lines[0]
    assert "angle_error_sigma_deg" not in pd.read_csv(tmp_path / "o.csv").columns
    frame["gyro_angle_deg"] = 0.0
    dead = tmp_path / "dead.csv"
    frame.to_csv(dead, index=False)
    with pytest.raises(InputError, match="dead or disconnected"):
        correct_stream(dead, tmp_path / "d.csv", bryan_factor=SEED_GYRO.bryan_factor, chunk_rows=500)
    assert not (tmp_path / "d.csv").exists()


# --- the output path: arrays, not frames; the writer in a thread (issue 13) --------------------


@pytest.mark.parametrize("states", [False, True])
def test_output_columns_are_the_frames_columns(log_path, states):
    from cvgnav.stream import output_columns
    from cvgnav.tables import lean_columns

    correction = ekf.correct_log(read_log(log_path), settings=ekf.EkfSettings(readout_noise_deg=0.087))
    expected = lean_columns(correction.to_frame(), states=states)
    got = output_columns(correction, states=states)
    assert list(got) == list(expected.columns)
    for name, values in got.items():
        assert values.dtype == expected[name].dtype, name
        np.testing.assert_array_equal(values, expected[name].to_numpy(), err_msg=name)  # bit for bit, NaN where NaN


@pytest.mark.parametrize("suffix", [".csv", ".parquet"])
def test_a_write_error_in_the_writer_thread_is_raised_and_leaves_nothing(tmp_path, log_path, monkeypatch, suffix):
    from cvgnav import tables
    from cvgnav.outputs import OutputError

    calls = []
    write = tables.TableSink.write

    def failing(self, table):
        calls.append(table.num_rows)
        if len(calls) == 3:
            raise OSError(28, "No space left on device")
        write(self, table)

    monkeypatch.setattr(tables.TableSink, "write", failing)
    out = tmp_path / f"o{suffix}"
    with pytest.raises(OutputError, match="No space left on device; nothing was written"):
        correct_stream(log_path, out, settings=ekf.EkfSettings(readout_noise_deg=0.087), chunk_rows=500, progress=False)
    assert 3 <= len(calls) < 4000 // 500  # raised by a later chunk's write, not after the whole log
    assert sorted(p.name for p in tmp_path.iterdir()) == ["run.csv", "run.sim.json", "run.truth.csv"]


def test_the_background_writer_writes_in_order_and_drops_the_rest_on_an_error():
    from cvgnav.pipeline import BackgroundWriter

    seen = []
    with BackgroundWriter(seen.append, depth=1) as background:
        for i in range(50):
            background.write(i)
    assert seen == list(range(50))

    def broken(item):
        if item == 2:
            raise ValueError("chunk 2")
        seen.append(item)

    seen.clear()
    with pytest.raises(ValueError, match="chunk 2"):
        with BackgroundWriter(broken, depth=1) as background:
            for i in range(50):
                background.write(i)
    assert seen == [0, 1]
    seen.clear()
    with pytest.raises(KeyError):
        with BackgroundWriter(seen.append, depth=1) as background:
            background.write(0)
            raise KeyError("the caller's error wins")
    assert seen in ([], [0])


def test_finite_columns_takes_arrays_as_frames():
    from cvgnav import validate

    t = np.arange(5.0)
    for x in (np.array([0.0, 1.0, np.inf, 2.0, 3.0]), np.array([0.0, np.nan, 1.0, 2.0, 3.0])):
        messages = []
        for table in ({"time_s": t, "a": x}, pd.DataFrame({"time_s": t, "a": x})):
            with pytest.raises(InputError) as caught:
                validate.finite_columns(table, "o.parquet")
            messages.append(str(caught.value))
        assert messages[0] == messages[1]
        row = int(np.flatnonzero(~np.isfinite(x))[0])
        assert f"in column a (row {row + 1} at time_s = {row:g}; 1 such rows)" in messages[0]
    validate.finite_columns({"time_s": t, "a": np.array([0.0, np.nan, 1, 2, 3])}, "o", absent=["a"])
    with pytest.raises(InputError, match="inf in column a"):
        validate.finite_columns({"time_s": t, "a": np.array([0.0, np.nan, np.inf, 2, 3])}, "o", absent=["a"])
    validate.finite_columns({"time_s": t, "flag": np.array([True] * 5)}, "o")


def test_prefetch_keeps_order_and_raises_where_the_loop_would():
    import contextlib
    import threading

    from cvgnav.pipeline import prefetch

    assert list(prefetch(range(100), depth=2)) == list(range(100))

    def failing():
        yield from range(5)
        raise InputError("row 51")

    seen = []
    with pytest.raises(InputError, match="row 51"):
        for item in prefetch(failing()):
            seen.append(item)
    assert seen == list(range(5))  # every item before the error

    produced = []

    def endless():
        for i in range(10**9):
            produced.append(i)
            yield i

    with pytest.raises(KeyError):
        with contextlib.closing(prefetch(endless(), depth=1)) as ahead:
            for item in ahead:
                if item == 3:
                    raise KeyError("the caller's error")
    assert len(produced) <= 3 + 3  # the thread stopped (one in the queue, one being produced)
    assert not any(t.name == "cvgnav-reader" for t in threading.enumerate())
