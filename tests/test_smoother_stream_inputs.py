"""The streamed smoother reads every input the filter reads: temperature, efforts, stationary rows, own sigma.

Each log carries one kind of optional input (DESIGN 5.1) that switches on states of the filter; the
streamed smoother, over chunks small enough that several are crossed, must give the whole-log
smoother's table (``ekf.correct_log(..., smooth=True)``, :mod:`cvgnav.smoother_blocks`), and the
four-column smoother it replaced (the optional inputs dropped) must not: the test can fail.
"""

import numpy as np
import pandas as pd
import pyarrow as pa
import pytest

from cvgnav import ekf
from cvgnav.cli import main
from cvgnav.ekf_inputs import filter_inputs, screen_efforts
from cvgnav.errors import InputError
from cvgnav.logio import TurntableLog, write_log
from cvgnav.params import SEED_GYRO
from cvgnav.profiles import RateSteps, ReferenceSegments, SineRate
from cvgnav.simulate import simulate
from cvgnav.smoother_stream import INPUTS, StreamedSmoother, smooth_chunks, smooth_log
from cvgnav.temperature import TemperatureProfile
from cvgnav.units import DEG, DEG_PER_H

SINE = SineRate(120 * DEG, 90 * DEG, 10.0)
RAMP = TemperatureProfile("ramp", (20.0, 30.0), source="ramp:20,30")


def warm_gyro():
    """tests/test_temperature_states.py's gyro: Delta(1/tau), 1/tau +30 % and theta_tau +6 deg over 20 -> 30 degC."""
    g = SEED_GYRO
    return g.replace(
        reference_temperature=20.0,
        damping_mismatch_per_c=0.3 * g.damping_mismatch / 10.0,
        theta_tau_per_c=0.6 * DEG,
        mean_decay_rate_per_c=0.3 * g.mean_decay_rate / 10.0,
    )


def temperature_run(seed):
    """The temperature ramp of tests/test_temperature_states.py: 120 s at 200 Hz, reference 0-30 s and 60-70 s."""
    return simulate(
        warm_gyro(), SINE, duration=120.0, sample_rate=200.0, temperature=RAMP,
        reference=ReferenceSegments(((0.0, 30.0), (60.0, 70.0))), rng=np.random.default_rng(seed),
    )  # fmt: skip


def efforts_log():
    """The loops' efforts logged, the reference only over the first 3 s."""
    r = simulate(SEED_GYRO, SINE, duration=30.0, sample_rate=200.0, efforts=True,
                 reference=ReferenceSegments(((0.0, 3.0),)), rng=np.random.default_rng(5))  # fmt: skip
    return TurntableLog.from_simulation(r), None


def stationary_log():
    """tests/test_stationary.py's vehicle that stops (turns and stops of 8 s), reference 0-6 s; the efforts
    the simulator logs with the stationary flag left out (the flag the only optional input)."""
    profile = RateSteps((90 * DEG, 0.0, -60 * DEG, 0.0, 120 * DEG, 0.0), 8.0)
    r = simulate(SEED_GYRO.replace(drift=20 * DEG_PER_H), profile, duration=48.0, sample_rate=200.0, efforts=True,
                 reference=ReferenceSegments(((0.0, 6.0),)), rng=np.random.default_rng(2))  # fmt: skip
    frame = TurntableLog.from_simulation(r).frame.drop(columns=["amplitude_control_per_s", "quadrature_control_per_s"])
    assert 0.4 < frame["stationary"].mean() < 0.6
    return TurntableLog(frame=frame, params=r.params), None


def table_sigma_log():
    """tests/test_table_sigma.py's fixes: reference 0-10 s, then a fix of 0.3 deg (its own sigma) every 2 s."""
    r = simulate(SEED_GYRO, SineRate(120 * DEG, 90 * DEG, 7.0), duration=40.0, sample_rate=200.0,
                 reference=ReferenceSegments(((0.0, 10.0),)), rng=np.random.default_rng(3))  # fmt: skip
    frame = r.to_frame()
    rows = np.flatnonzero((r.time > 10.0) & np.isclose(np.mod(r.time + 1e-9, 2.0), 0.0, atol=1e-6))
    frame.loc[rows, "table_angle_deg"] = r.case_angle[rows] / DEG + 0.3 * np.random.default_rng(103).normal(
        size=rows.size
    )
    frame["table_sigma_deg"] = np.nan
    frame.loc[rows, "table_sigma_deg"] = 0.3
    return TurntableLog(frame=frame, params=r.params), None


def temperature_log():
    return TurntableLog.from_simulation(temperature_run(1)), None


LOGS = {
    # name: (log maker, the optional inputs it carries, a state only they switch on)
    "temperature": (temperature_log, {"temperature"}, "damping_mismatch_temperature_cos"),
    "efforts": (efforts_log, {"amplitude_effort", "quadrature_effort"}, "mean_decay"),
    "stationary": (stationary_log, {"stationary"}, "held_angle"),
    "table_sigma": (table_sigma_log, {"table_sigma"}, None),
}


def chunked(inputs, rows):
    n = inputs["time"].size
    for a in range(0, n, rows):
        yield {k: v[a : a + rows] for k, v in inputs.items()}


def streamed(inputs, model, rows=1100, block_rows=2500):
    tables = []
    done = smooth_chunks(chunked(inputs, rows), model, tables.append, block_rows=block_rows)
    return pa.concat_tables(tables).to_pandas(), done


def largest_difference(got, expected):
    """The largest difference of the float columns relative to max(|value|, 1e-12); the flags must be equal."""
    assert list(got.columns) == list(expected.columns)
    worst = 0.0
    for column in expected.columns:
        a, b = got[column].to_numpy(), expected[column].to_numpy()
        if a.dtype == bool:
            np.testing.assert_array_equal(a, b, err_msg=column)
            continue
        assert np.array_equal(np.isnan(a), np.isnan(b)), column
        ok = ~np.isnan(b)
        worst = max(worst, float(np.max(np.abs(a[ok] - b[ok]) / np.maximum(np.abs(b[ok]), 1e-12), initial=0.0)))
    return worst


@pytest.fixture(scope="module", params=list(LOGS))
def case(request):
    make, optional, state = LOGS[request.param]
    log, settings = make()
    whole = ekf.correct_log(log, settings=settings, smooth=True)
    inputs = screen_efforts(filter_inputs(log, whole.model.bryan_factor))[0]  # as ekf.correct screens them
    return request.param, log, whole, inputs, optional, state


def test_the_streamed_smoother_equals_the_whole_log_one_with_every_optional_input(case):
    name, _, whole, inputs, optional, state = case
    assert optional <= set(inputs)
    if state is not None:
        assert state in whole.model.state_names  # the input switched on states of the filter
    got, done = streamed(inputs, whole.model)
    assert done.chunks >= 5 and done.samples == len(whole.run.time)
    expected = whole.to_frame()
    assert largest_difference(got, expected) < 1e-9, name
    # without the optional inputs (the smoother before) the table is another one
    bare, _ = streamed({key: inputs[key] for key in INPUTS}, whole.model)
    moved = np.max(np.abs(bare["corrected_angle_deg"] - expected["corrected_angle_deg"]))
    assert moved > 0.1 * SEED_GYRO.readout_noise / DEG, (name, moved)  # measured 1.7e-2 to 0.49 deg


def test_a_chunk_without_an_optional_input_has_it_absent_and_a_new_one_is_refused(case):
    name, _, whole, inputs, optional, _ = case
    key = sorted(optional)[0]
    pieces = list(chunked(inputs, 3000))
    cut = len(pieces) // 2
    holed = dict(inputs)
    holed[key] = inputs[key].copy()
    holed[key][3000 * cut : 3000 * (cut + 1)] = np.nan  # a chunk's rows not logged
    expected, _ = streamed(holed, whole.model, rows=3000)
    pieces[cut] = {k: v for k, v in pieces[cut].items() if k != key}  # the same chunk without the column
    tables = []
    smooth_chunks(iter(pieces), whole.model, tables.append, block_rows=5000)
    assert largest_difference(pa.concat_tables(tables).to_pandas(), expected) == 0.0
    small = list(chunked(inputs, 100))
    first, second = small[0], next(c for c in small[1:] if np.any(~np.isnan(c[key])))  # one with values
    with StreamedSmoother(whole.model) as smoother:
        smoother.feed({k: v for k, v in first.items() if k != key})
        with pytest.raises(InputError, match=f"filter input {key} is in a later chunk but not in the first"):
            smoother.feed(second)
        with pytest.raises(InputError, match="not a filter input: table_sigma_deg"):
            smoother.feed(second | {"table_sigma_deg": second["time"]})


def score(r, angle, sigma, after=30.0):
    """RMS error after ``after`` s, of its 1 s means, over the readout noise; the fraction inside 1 sigma."""
    late = r.time > after
    err = (angle - r.case_angle)[late]
    seconds = err[: err.size // 200 * 200].reshape(-1, 200).mean(axis=1)
    floor = r.params.readout_noise
    return (
        np.sqrt(np.mean(err**2)) / floor,
        np.sqrt(np.mean(seconds**2)) / floor,
        float(np.mean(np.abs(err) < sigma[late])),
    )


def test_a_temperature_ramp_is_smoothed_at_the_floor_not_worse_than_the_filter():
    """Three seeds, scored after the first reference (30 s): the streamed smoother's RMS error is at most the
    filter's (measured 1.0094, 1.0026, 1.0101 x sigma_r against 1.0098, 1.0034, 1.0103), 1 s averages
    smaller (0.132-0.163 against 0.138-0.167 x sigma_r), about 68 % inside 1 sigma; without the
    temperature (the smoother before) 1.95x and 45 %."""
    for seed in (1, 2, 3):
        r = temperature_run(seed)
        log = TurntableLog.from_simulation(r)
        filtered = ekf.correct_log(log)
        inputs = screen_efforts(filter_inputs(log, filtered.model.bryan_factor))[0]
        got, _ = streamed(inputs, filtered.model, rows=4000, block_rows=10_000)
        smoothed = score(
            r, got["corrected_angle_deg"].to_numpy() * DEG, got["corrected_angle_sigma_deg"].to_numpy() * DEG
        )
        forward = score(r, filtered.corrected_angle, filtered.corrected_angle_sigma)
        assert smoothed[0] <= forward[0] and smoothed[0] < 1.05, (seed, smoothed, forward)
        assert smoothed[1] < forward[1], (seed, smoothed, forward)
        assert 0.62 < smoothed[2] < 0.74, (seed, smoothed)
        bare, _ = streamed({key: inputs[key] for key in INPUTS}, filtered.model, rows=4000, block_rows=10_000)
        dropped = score(
            r, bare["corrected_angle_deg"].to_numpy() * DEG, bare["corrected_angle_sigma_deg"].to_numpy() * DEG
        )
        assert dropped[0] > 1.5, (seed, dropped)  # what was measured before: the test can fail


def test_smooth_log_reads_the_temperature_column_of_the_file(tmp_path):
    """From a file (LogChunks, the efforts screened chunk by chunk): the whole-log smoother's table."""
    r = temperature_run(4)
    path = tmp_path / "ramp.parquet"
    write_log(r, path)
    whole = ekf.correct_log(TurntableLog.from_simulation(r), smooth=True)
    out = tmp_path / "smoothed.parquet"
    smooth_log(path, out, model=whole.model, chunk_rows=3500, states=True)
    got, expected = pd.read_parquet(out), whole.to_frame()
    assert set(got.columns) <= set(expected.columns)
    for column in got.columns:
        a, b = got[column].to_numpy(), expected[column].to_numpy()
        if a.dtype == bool:
            np.testing.assert_array_equal(a, b, err_msg=column)
        else:
            np.testing.assert_allclose(a, b, rtol=1e-9, atol=1e-12, err_msg=column, equal_nan=True)


def _smoothed_streamed_and_whole(path, tmp_path):
    """The tables of ``correct PATH --method ekf --smooth``, streamed and with ``--whole``."""
    tables = {}
    for name, extra in (("streamed", []), ("whole", ["--whole"])):
        out = tmp_path / f"{name}.csv"
        args = ["correct", str(path), "--method", "ekf", "--smooth", "--out", str(out)]
        assert main(args + ["--summary", str(tmp_path / f"{name}.json"), *extra]) == 0
        tables[name] = pd.read_csv(out)
    return tables["streamed"], tables["whole"]


def test_correct_smooth_streamed_gives_the_whole_logs_table_on_the_ramp(tmp_path):
    """``cvgnav correct LOG --method ekf --smooth`` (streamed) against ``--whole --smooth``: one table (the
    issue's log; the default chunk holds it, so the streamed filter's setup is the whole log's). Measured after
    30 s: 1.009x the floor and 67.8 % inside 1 sigma (before the fix 1.946x and 44.8 %)."""
    r = temperature_run(1)
    path = tmp_path / "ramp.csv"
    write_log(r, path)
    got, expected = _smoothed_streamed_and_whole(path, tmp_path)
    assert list(got.columns) == list(expected.columns)
    for column in expected.columns:
        np.testing.assert_allclose(got[column], expected[column], rtol=1e-9, atol=1e-12, err_msg=column)
    rms, _, inside = score(
        r, got["corrected_angle_deg"].to_numpy() * DEG, got["corrected_angle_sigma_deg"].to_numpy() * DEG
    )
    assert rms < 1.05 and 0.62 < inside < 0.74, (rms, inside)


def test_correct_smooth_streamed_on_a_log_without_reference_starts_from_the_streams_prior(tmp_path):
    """No reference at all, efforts logged: ``--smooth`` streamed gives ``--whole --smooth``'s table, sigma too.

    The streamed filter starts such a log from its own prior (the angle's wide sigma, relative to the first
    sample); the smoother started from the model's, and every sigma read 360 deg (the angles agreed).
    """
    r = simulate(
        SEED_GYRO, SineRate(120 * DEG, 90 * DEG, 10.0), duration=20.0, sample_rate=200.0,
        reference=ReferenceSegments(()), efforts=True, rng=np.random.default_rng(3),
    )  # fmt: skip
    path = tmp_path / "noref.csv"
    write_log(r, path)
    got, expected = _smoothed_streamed_and_whole(path, tmp_path)
    assert expected["corrected_angle_sigma_deg"].max() < 90.0  # the whole log's sigma is the prior's, not 360
    for column in expected.columns:
        np.testing.assert_allclose(got[column], expected[column], rtol=1e-9, atol=1e-12, err_msg=column)
