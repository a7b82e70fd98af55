"""Repair or refuse (issue 10): every fault of a real log, on the whole-log and the chunked reader.

Each test corrupts a simulated log in a known way and checks that the reader
gives back the clean log (unwrapped to the exact values, or with the glitch
row gone and every other row identical), says so in a warning that names the
column and row, and does the same chunk by chunk; or that it refuses with one
line.
"""

import numpy as np
import pandas as pd
import pytest

import cvgnav.repair as repair
from cvgnav.errors import InputError
from cvgnav.logio import LogChunks, find_sidecars, read_log, sidecar_paths, write_log
from cvgnav.params import SEED_GYRO
from cvgnav.profiles import ConstantRate, RateSteps, ReferenceSegments, SineRate
from cvgnav.simulate import simulate
from cvgnav.units import DEG

ANGLES = ["gyro_angle_deg", "table_angle_deg", "pattern_angle_deg"]


@pytest.fixture(scope="module")
def sim():
    """10 001 samples at 500 Hz, 180 deg/s, the table known over 0-8 s and 12-20 s."""
    return simulate(
        SEED_GYRO,
        ConstantRate(180 * DEG),
        duration=20.0,
        sample_rate=500.0,
        reference=ReferenceSegments.parse("0-8,12-20"),
        rng=np.random.default_rng(101),
    )


@pytest.fixture(scope="module")
def clean(sim):
    return sim.to_frame()


def _write(frame, tmp_path, name="bad.csv"):
    path = tmp_path / name
    if path.suffix == ".csv":
        frame.to_csv(path, index=False)
    else:
        frame.to_parquet(path, index=False)
    return path


def _read_every_way(path):
    """The repaired frame and repairs from the whole-log reader and chunks of 7 and 1000 rows: all equal."""
    whole = read_log(path)
    for chunk_rows in (7, 1000):
        chunks = LogChunks(path, chunk_rows)
        pieces = list(chunks)
        assert all(len(p) == chunk_rows for p in pieces[:-1])
        pd.testing.assert_frame_equal(pd.concat(pieces, ignore_index=True), whole.frame, check_exact=True)
        assert chunks.repairs == whole.repairs and chunks.repair_counts == whole.repair_counts
        assert chunks.skipped_rows == whole.skipped_rows
    return whole


def _full_turn_jumps(values, period):
    """How many times a series wrapped to [0, period) changes turn between consecutive valid samples."""
    turn = np.floor(values / period)
    valid = np.isfinite(values)
    return int(np.count_nonzero(np.diff(turn[valid])))


WRAPS = [
    ("gyro_angle_deg", 360.0, 0.0),
    ("gyro_angle_deg", 360.0, -180.0),
    ("table_angle_deg", 360.0, 0.0),
    ("table_angle_deg", 360.0, -180.0),
    ("pattern_angle_deg", 180.0, 0.0),
]


@pytest.mark.parametrize("column, period, low", WRAPS)
def test_wrapped_angles_are_unwrapped_to_the_clean_values(tmp_path, clean, column, period, low):
    bad = clean.copy()
    bad[column] = np.mod(clean[column] - low, period) + low
    jumps = _full_turn_jumps(clean[column].to_numpy() - low, period)
    assert jumps > 5
    log = _read_every_way(_write(bad, tmp_path))
    np.testing.assert_allclose(log.frame[column], clean[column], rtol=0, atol=1e-9)
    others = [c for c in clean.columns if c != column]
    pd.testing.assert_frame_equal(log.frame[others], clean[others], check_exact=True)
    key = repair.COUNT_KEYS[column]
    # across the table's 4 s gap the turn count changes by two turns at once: one jump
    assert log.repair_counts[key] == jumps
    assert any(line.startswith(f"{column}: unwrapped {jumps} jump(s) of a full turn") for line in log.repairs)
    assert log.repair_counts["skipped_glitches"] == 0


def test_clean_logs_are_not_touched(tmp_path, clean):
    log = _read_every_way(_write(clean, tmp_path, "clean.parquet"))
    pd.testing.assert_frame_equal(log.frame, clean, check_exact=True)
    assert log.repairs == () and set(log.repair_counts.values()) == {0}
    sample = read_log("data/sample_steps.csv")  # steps of 90, -180, 270 deg/s at 50 Hz: fast, not wrapped
    assert sample.repairs == ()


@pytest.mark.parametrize(
    "column, row, value",
    [
        ("gyro_angle_deg", 5001, "+1000"),
        ("gyro_angle_deg", 5001, "1e300"),
        ("gyro_angle_deg", 1, "+1000"),
        ("gyro_angle_deg", 10001, "-1000"),
        ("table_angle_deg", 3001, "+1000"),
        ("pattern_angle_deg", 7001, "-700"),
    ],
)
def test_one_glitch_is_skipped_and_named(tmp_path, clean, column, row, value):
    bad = clean.copy()
    i = row - 1
    bad.loc[i, column] = float(value) if not value.startswith(("+", "-")) else bad.loc[i, column] + float(value)
    log = _read_every_way(_write(bad, tmp_path))
    expected = clean.drop(index=i).reset_index(drop=True)
    pd.testing.assert_frame_equal(log.frame, expected, check_exact=True)
    assert log.skipped_rows == (row,) and log.repair_counts["skipped_glitches"] == 1
    (line,) = log.repairs
    assert line.startswith(f"{column}: row {row}: {bad.loc[i, column]:.6g} deg is an outlier") and "skipped" in line


def test_a_glitch_on_a_wrapped_column(tmp_path, clean):
    bad = clean.copy()
    bad["gyro_angle_deg"] = np.mod(clean["gyro_angle_deg"], 360.0)
    bad.loc[4321, "gyro_angle_deg"] += 1000.0
    log = _read_every_way(_write(bad, tmp_path))
    expected = clean.drop(index=4321).reset_index(drop=True)
    np.testing.assert_allclose(log.frame["gyro_angle_deg"], expected["gyro_angle_deg"], rtol=0, atol=1e-9)
    assert log.skipped_rows == (4322,) and log.repair_counts["unwrapped_gyro_angle"] > 5


def test_glitch_and_wrap_decisions_do_not_depend_on_block_edges(tmp_path, clean, monkeypatch):
    """With blocks of 500 rows, faults sit on and beside block edges; chunks of 7 and 1000 still agree."""
    monkeypatch.setattr(repair, "BLOCK_ROWS", 500)
    bad = clean.copy()
    for column, period in (("gyro_angle_deg", 360.0), ("table_angle_deg", 360.0), ("pattern_angle_deg", 180.0)):
        bad[column] = np.mod(clean[column], period)
    rows = [499, 1000, 1498, 2999, 6500, 9999]  # 0-based: last of a block, first of one, ...
    for i in rows:
        bad.loc[i, "gyro_angle_deg"] += 1000.0
    log = _read_every_way(_write(bad, tmp_path))
    expected = clean.drop(index=rows).reset_index(drop=True)
    for column in ANGLES[:2]:
        np.testing.assert_allclose(log.frame[column], expected[column], rtol=0, atol=1e-9)
    # the pattern angle starts just below 0 and first wraps after 1330 rows: beyond the first block of 500,
    # so its logged first turn (179.997 deg) is kept; unwrapped from there it is the clean angle plus one turn
    np.testing.assert_allclose(log.frame["pattern_angle_deg"], expected["pattern_angle_deg"] + 180.0, rtol=0, atol=1e-9)
    assert log.skipped_rows == tuple(i + 1 for i in rows)


def test_the_truth_loses_the_skipped_rows_too(tmp_path, sim):
    path = tmp_path / "run.csv"
    write_log(sim, path)
    frame = pd.read_csv(path)
    frame.loc[999, "gyro_angle_deg"] += 1000.0
    frame.to_csv(path, index=False)
    log = read_log(path)
    truth = log.true_case_angle()
    assert truth.size == len(log.frame) == len(frame) - 1
    np.testing.assert_allclose(truth, np.delete(sim.case_angle, 999), rtol=1e-15, atol=1e-15)


def _corrupt(clean, kind):
    bad = clean.copy()
    if kind == "two rows":
        bad.loc[5000:5001, "gyro_angle_deg"] += 1000.0
        return bad, "rows 5001-5002, column 'gyro_angle_deg': 2 consecutive rows off the track"
    if kind == "jump":
        bad.loc[5000:, "gyro_angle_deg"] += 100.0
        return bad, "row 5001, column 'gyro_angle_deg': the angle jumps by 100"
    if kind == "1e300 pair":
        bad.loc[4000:4001, "table_angle_deg"] = 1e300
        return bad, "rows 4001-4002, column 'table_angle_deg': 2 consecutive rows"
    if kind == "1e300 alone":
        bad.loc[3999, "table_angle_deg"] = np.nan
        bad.loc[4001:, "table_angle_deg"] = np.nan
        bad.loc[4000, "table_angle_deg"] = 1e300  # one table sample alone: nothing to compare it with
        return bad, r"row 4001, column 'table_angle_deg': 1e\+300 is out of range"
    if kind == "nan gyro":
        bad.loc[4000, "gyro_angle_deg"] = np.nan
        return bad, "row 4001, column 'gyro_angle_deg': empty value"
    if kind == "inf table":
        bad.loc[4000, "table_angle_deg"] = np.inf
        return bad, "row 4001, column 'table_angle_deg': infinite value"
    if kind == "1e300 time":
        bad.loc[10000, "time_s"] = 1e300
        return bad, "row 10001, column 'time_s': 1e\\+300 s is out of range"
    if kind == "too many":
        rows = np.arange(11) * 900 + 17
        bad.loc[rows, "gyro_angle_deg"] += 1000.0
        return bad, "11 rows are outliers .* more than the 10 \\(0.1 %\\)"
    raise AssertionError(kind)


@pytest.mark.parametrize(
    "kind", ["two rows", "jump", "1e300 pair", "1e300 alone", "nan gyro", "inf table", "1e300 time", "too many"]
)
def test_what_cannot_be_repaired_is_refused_in_one_line(tmp_path, clean, kind):
    bad, message = _corrupt(clean, kind)
    for suffix, chunk_rows in ((".csv", 7), (".parquet", 1000)):
        path = _write(bad, tmp_path, f"bad{suffix}")
        for read in (read_log, lambda p: list(LogChunks(p, chunk_rows))):  # noqa: B023 (called at once)
            with pytest.raises(InputError, match=message) as info:
                read(path)
            assert "\n" not in str(info.value) and str(path) in str(info.value)


def test_ten_glitches_in_ten_thousand_rows_are_still_repaired(tmp_path, clean):
    bad = clean.copy()
    rows = np.arange(10) * 997 + 11
    bad.loc[rows, "gyro_angle_deg"] += 1000.0
    log = _read_every_way(_write(bad, tmp_path))
    assert log.skipped_rows == tuple(rows + 1)
    pd.testing.assert_frame_equal(log.frame, clean.drop(index=rows).reset_index(drop=True), check_exact=True)


def _stepped_table(tmp_path, *, wrapped, gap, duration=20.0):
    """60 deg/s, then 150 deg/s from half-way; the table is logged outside ``gap``."""
    sim = simulate(
        SEED_GYRO,
        RateSteps((60 * DEG, 150 * DEG), duration / 2),
        duration=duration,
        sample_rate=200.0,
        reference=ReferenceSegments(((0.0, gap[0]), (gap[1], duration))),
        rng=np.random.default_rng(5),
    )
    clean = sim.to_frame()
    frame = clean.copy()
    if wrapped:
        frame["table_angle_deg"] = np.mod(clean["table_angle_deg"], 360.0)
    return clean, _write(frame, tmp_path, f"steps_{wrapped}_{gap[0]}.csv")


def test_a_gap_across_a_rate_change_is_unwrapped_by_the_gyro(tmp_path):
    # the edges (60 and 150 deg/s) predict 3 s later only to +-135 deg; the gyro, whose error grows at
    # most at the lock-in rate (1.05 deg/s), to +-5 deg
    clean, path = _stepped_table(tmp_path, wrapped=True, gap=(8.5, 11.5))
    log = _read_every_way(path)
    np.testing.assert_allclose(log.frame["table_angle_deg"], clean["table_angle_deg"], rtol=0, atol=1e-9)
    assert log.repair_counts["unwrapped_table_angle"] == _full_turn_jumps(clean["table_angle_deg"].to_numpy(), 360)


def test_an_ambiguous_gap_in_a_wrapped_table_is_refused(tmp_path):
    # 60 s without the table, across the rate change: neither the edges nor the gyro (+-63 deg) can tell the turns
    _, path = _stepped_table(tmp_path, wrapped=True, gap=(20.0, 80.0), duration=100.0)
    for read in (read_log, lambda p: list(LogChunks(p, 7))):
        with pytest.raises(InputError, match=r"rows 4001-16001, column 'table_angle_deg': the column wraps") as info:
            read(path)
        assert "cannot be told" in str(info.value) and "\n" not in str(info.value)


def test_the_same_gaps_are_fine_when_the_table_does_not_wrap(tmp_path):
    for gap, duration in (((8.5, 11.5), 20.0), ((20.0, 80.0), 100.0)):
        clean, path = _stepped_table(tmp_path, wrapped=False, gap=gap, duration=duration)
        log = read_log(path)
        pd.testing.assert_frame_equal(log.frame, clean, check_exact=True)
        assert log.repairs == ()


def test_a_gap_at_a_constant_rate_is_unwrapped_across(tmp_path):
    clean, path = _stepped_table(tmp_path, wrapped=True, gap=(12.0, 16.0))
    log = _read_every_way(path)
    np.testing.assert_allclose(log.frame["table_angle_deg"], clean["table_angle_deg"], rtol=0, atol=1e-9)


def _stamped(clean, zone):
    import pyarrow as pa

    base = pd.Timestamp("2026-03-29 01:59:50", tz=zone)  # Berlin: across the spring change of the clocks
    stamps = base + pd.to_timedelta(np.round(clean["time_s"].to_numpy() * 1e9).astype(np.int64), unit="ns")
    kind = pa.timestamp("ns", tz=zone)
    table = pa.table({"time_s": pa.array(stamps, type=kind), **{c: clean[c].to_numpy() for c in clean.columns[1:]}})
    return table


@pytest.mark.parametrize("zone", [None, "Europe/Berlin"])
def test_timestamp_time_in_parquet_becomes_seconds(tmp_path, clean, zone):
    import pyarrow.parquet as pq

    path = tmp_path / "stamped.parquet"
    table = _stamped(clean, zone)
    assert str(table.schema.field("time_s").type).startswith("timestamp[ns")
    pq.write_table(table, path)
    log = _read_every_way(path)
    np.testing.assert_allclose(log.time, clean["time_s"], rtol=0, atol=1e-9)
    pd.testing.assert_frame_equal(log.frame.drop(columns="time_s"), clean.drop(columns="time_s"), check_exact=True)
    assert log.repair_counts["converted_datetime_time"] == 1
    assert log.repairs[0].startswith("time_s: timestamps converted to seconds from the first sample (2026-03-2")


def test_iso_text_time_in_csv_becomes_seconds(tmp_path, clean):
    frame = clean.copy()
    stamps = pd.Timestamp("2026-01-01T12:00:00+01:00") + pd.to_timedelta(clean["time_s"], unit="s")
    frame["time_s"] = stamps.map(lambda s: s.isoformat())
    log = _read_every_way(_write(frame, tmp_path, "iso.csv"))
    np.testing.assert_allclose(log.time, clean["time_s"], rtol=0, atol=1e-6)
    assert "2026-01-01T11:00:00 UTC" in log.repairs[0]


@pytest.mark.parametrize(
    "text, message",
    [
        ("time_s,gyro_angle_deg\n2026-01-01T00:00:00,1\nlater,2\n", r"row 2, column 'time_s': 'later' is not a number"),
        (
            "time_s,gyro_angle_deg\n2026-01-01T00:00:00Z,1\n2026-01-01T00:00:01,2\n",
            "row 2, column 'time_s'.*no time zone",
        ),
        ("time_s,gyro_angle_deg\n0,2026-01-01\n1,2\n", r"row 1, column 'gyro_angle_deg': '2026-01-01' is not a number"),
    ],
)
def test_other_non_numeric_times_are_refused(tmp_path, text, message):
    path = tmp_path / "t.csv"
    path.write_text(text)
    with pytest.raises(InputError, match=message):
        read_log(path)


def test_a_timestamp_angle_column_is_refused(tmp_path, clean):
    frame = clean.iloc[:50].copy()
    frame["gyro_angle_deg"] = pd.Timestamp("2026-01-01") + pd.to_timedelta(frame["time_s"], unit="s")
    with pytest.raises(InputError, match="column 'gyro_angle_deg' holds timestamps"):
        read_log(_write(frame, tmp_path, "stamp.parquet"))


@pytest.mark.parametrize("checksums", [False, True])
def test_a_damaged_parquet_page_is_refused(tmp_path, clean, checksums):
    import pyarrow as pa
    import pyarrow.parquet as pq

    path = tmp_path / "run.parquet"
    pq.write_table(pa.Table.from_pandas(clean, preserve_index=False), path, write_page_checksum=checksums)
    data = bytearray(path.read_bytes())
    column = pq.ParquetFile(path).metadata.row_group(0).column(1)  # gyro_angle_deg
    middle = column.data_page_offset + (column.total_compressed_size // 2)
    data[middle : middle + 64] = b"\xff" * 64
    path.write_bytes(bytes(data))
    for read in (read_log, lambda p: list(LogChunks(p, 1000))):
        with pytest.raises(InputError, match="cannot read Parquet log") as info:
            read(path)
        assert str(info.value).startswith(f"{path}: ") and "\n" not in str(info.value)


def test_a_damaged_truth_file_does_not_stop_a_correction(tmp_path, sim):
    path = tmp_path / "run.csv"
    write_log(sim, path)
    _, truth = sidecar_paths(path)
    truth.write_text("time_s,true_case_angle_deg\n0,0\n")  # damaged: one row
    log = read_log(path)  # what correct does: the truth is not read
    assert log.params == sim.params and log.truth_path == truth
    with pytest.raises(InputError, match="truth file does not match the rows"):
        log.true_case_angle()  # what compare and report do
    truth.write_bytes(b"\x00\xff garbage")
    with pytest.raises(InputError, match=f"{truth}: "):
        _ = read_log(path).truth


def test_csv_and_parquet_of_one_stem_keep_their_own_sidecars(tmp_path, sim):
    other = simulate(
        SEED_GYRO.replace(bryan_factor=0.3),
        SineRate(100 * DEG, 20 * DEG, 5.0),
        duration=2.0,
        sample_rate=100.0,
        rng=np.random.default_rng(2),
    )
    write_log(sim, tmp_path / "run.csv")
    write_log(other, tmp_path / "run.parquet")
    names = sorted(p.name for p in tmp_path.iterdir() if not p.name.startswith("."))
    assert names == [
        "run.csv",
        "run.parquet",
        "run.parquet.sim.json",
        "run.parquet.truth.parquet",
        "run.sim.json",
        "run.truth.csv",
    ]
    assert read_log(tmp_path / "run.csv").params == sim.params
    parquet = read_log(tmp_path / "run.parquet")
    assert parquet.params.bryan_factor == 0.3
    np.testing.assert_allclose(parquet.true_case_angle(), other.case_angle, rtol=1e-15, atol=1e-15)


def test_parquet_logs_with_the_old_sidecar_names_are_still_read(tmp_path, sim):
    log = tmp_path / "old.parquet"
    write_log(sim, log)
    meta, truth = sidecar_paths(log)
    meta.rename(tmp_path / "old.sim.json")
    truth.rename(tmp_path / "old.truth.parquet")
    assert find_sidecars(log) == (tmp_path / "old.sim.json", tmp_path / "old.truth.parquet")
    read = read_log(log)
    assert read.params == sim.params
    np.testing.assert_allclose(read.true_case_angle(), sim.case_angle, rtol=1e-15, atol=1e-15)
    # ... unless a CSV log of the same stem owns those names
    sim.to_frame().to_csv(tmp_path / "old.csv", index=False)
    assert find_sidecars(log) == (None, None)
    assert read_log(log).params is None


def test_the_fast_median_is_numpys_to_the_bit():
    """repair.median (one partition) against numpy.median: odd and even sizes, ties, infinities, NaN."""
    rng = np.random.default_rng(7)
    for size in [*range(1, 40), 20_000, 20_001]:
        a = rng.normal(size=size)
        if size > 3:
            a[rng.integers(0, size, size // 3)] = a[0]  # ties
        for values in (a, np.abs(a), np.r_[a, np.inf], np.r_[-np.inf, a], np.r_[a, np.nan]):
            got, want = repair.median(values), float(np.median(values))
            assert (np.isnan(got) and np.isnan(want)) or got == want, (size, got, want)


@pytest.mark.parametrize("suffix", [".csv", ".parquet"])
def test_other_columns_keep_their_values_and_types_whatever_the_chunks(tmp_path, clean, suffix):
    """Text (with empty cells), integers, booleans and floats beside the log, through a glitch and a wrap."""
    frame = clean.copy()
    n = len(frame)
    frame["note"] = pd.Series([f"n{i}" if i % 5 else None for i in range(n)], dtype=object)
    frame["count"] = np.arange(n) * 3
    frame["flag"] = np.arange(n) % 3 == 0
    frame["temperature_c"] = np.where(np.arange(n) % 50 == 0, np.nan, 20.0)
    frame["gyro_angle_deg"] = np.mod(frame["gyro_angle_deg"], 360.0)
    frame.loc[4321, "pattern_angle_deg"] += 50.0
    path = _write(frame, tmp_path, "extra" + suffix)
    log = _read_every_way(path)
    written = pd.read_csv(path) if suffix == ".csv" else pd.read_parquet(path)
    expected = written.drop(index=4321).reset_index(drop=True)
    others = ["note", "count", "flag", "temperature_c"]
    pd.testing.assert_frame_equal(log.frame[others], expected[others], check_exact=True)
    assert log.skipped_rows == (4322,) and log.repair_counts["unwrapped_gyro_angle"] > 0
    np.testing.assert_array_equal(log.frame["time_s"], clean["time_s"].drop(index=4321))
