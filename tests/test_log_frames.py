"""A chunk's frame from the repairer's pieces with one copy: the frame the two-copy path built (issue 13)."""

from __future__ import annotations

import numpy as np
import pandas as pd
import pytest

from cvgnav.columns import Rows
from cvgnav.log_frames import frame_of


def pieces(sizes, *, text: bool = False) -> list[Rows]:
    rng = np.random.default_rng(len(sizes))
    out, start = [], 0
    for n in sizes:
        frame = pd.DataFrame(
            {"time_s": start + np.arange(n, dtype=float), "gyro_angle_deg": rng.normal(size=n)},
            index=pd.RangeIndex(start, start + n),
        )
        frame["table_angle_deg"] = np.where(rng.random(n) < 0.5, np.nan, rng.normal(size=n))
        if text:
            frame["note"] = "x"
        out.append(Rows.of(frame))
        start += n
    return out


@pytest.mark.parametrize(("sizes", "rows"), [((5, 7), 12), ((5, 7, 3), 9), ((4, 4, 4), 4), ((10,), 6), ((3, 9), 3)])
@pytest.mark.parametrize("text", [False, True])
def test_the_frame_and_the_rest_are_the_two_copy_paths(sizes, rows, text):
    parts = pieces(sizes, text=text)
    joined = Rows.concat(parts)
    expected, expected_rest = joined.take(slice(0, rows)).frame(), joined.take(slice(rows, None))
    frame, rest = frame_of(parts, rows)
    pd.testing.assert_frame_equal(frame, expected, check_exact=True)
    assert frame.index.equals(expected.index) and type(frame.index) is type(expected.index)
    assert len(rest) == len(expected_rest) and rest.index.equals(expected_rest.index)
    for name, values in expected_rest.data.items():
        np.testing.assert_array_equal(rest.data[name], values)
    for part in parts:  # a copy: the pieces may be reused
        assert not any(np.shares_memory(frame[c].to_numpy(), v) for c, v in part.data.items() if c in frame)


def _parquet(tmp_path, name, frame, **kwargs):
    path = tmp_path / name
    frame.to_parquet(path, **kwargs)
    return path


def _chunks(path, chunk_rows, monkeypatch, *, through_pandas: bool):
    """Every chunk of a log and its repairs, read as Rows of pyarrow's arrays or (patched) through pandas."""
    import cvgnav.logio as logio
    from cvgnav.logio import LogChunks

    if through_pandas:
        monkeypatch.setattr(logio, "parquet_labels", lambda schema: None)
    chunks = LogChunks(path, chunk_rows, params=None, block_rows=200)
    out = list(chunks)
    monkeypatch.undo()
    return out, chunks.repairs, chunks.repair_counts


def _log(n=1500, seed=3):
    rng = np.random.default_rng(seed)
    t = np.arange(n) * 0.002
    gyro = 180.0 * t + 0.05 * rng.standard_normal(n)
    table = np.where((t > 1.0) & (t < 1.5), np.nan, 180.0 * t)
    return pd.DataFrame({"time_s": t, "gyro_angle_deg": gyro, "table_angle_deg": table, "extra": rng.random(n)})


@pytest.mark.parametrize("kind", ["floats", "nulls", "index", "text", "ints"])
def test_parquet_batches_as_rows_give_the_frames_pandas_gave(tmp_path, monkeypatch, kind):
    """A Parquet log read as Rows of its arrays: the chunks, their index and labels, the repairs of the pandas path."""
    import pyarrow as pa
    import pyarrow.parquet as pq

    from cvgnav.log_frames import parquet_labels

    frame = _log()
    frame.loc[700, "gyro_angle_deg"] += 500.0  # a glitch, skipped
    kwargs = {"index": kind == "index"}
    if kind == "text":
        frame["note"] = "x"
    if kind == "ints":
        frame["count"] = np.arange(len(frame))
    if kind == "nulls":  # arrow nulls, not NaN, in the table column
        table = pa.Table.from_pandas(frame, preserve_index=False)
        mask = pa.array(np.isnan(frame["table_angle_deg"].to_numpy()))
        column = pa.array(frame["table_angle_deg"].to_numpy(), mask=mask.to_numpy(zero_copy_only=False))
        table = table.set_column(2, "table_angle_deg", column)
        path = tmp_path / "nulls.parquet"
        pq.write_table(table, path)
        assert pq.ParquetFile(path).metadata.row_group(0).column(2).statistics.null_count > 0
    else:
        path = _parquet(tmp_path, f"{kind}.parquet", frame, **kwargs)
    fast = parquet_labels(pq.ParquetFile(path).schema_arrow) is not None
    assert fast == (kind in ("floats", "nulls"))  # another type or a stored index: through pandas
    got, want = (_chunks(path, 333, monkeypatch, through_pandas=p) for p in (False, True))
    assert len(got[0]) == len(want[0]) and got[1:] == want[1:] and got[2]["skipped_glitches"] == 1
    for a, b in zip(got[0], want[0], strict=True):
        pd.testing.assert_frame_equal(a, b, check_exact=True)
        assert type(a.index) is type(b.index) and a.columns.dtype == b.columns.dtype


def test_parquet_rows_are_checked_as_frames_are(tmp_path, monkeypatch):
    """The checks of Rows (validate_arrays) refuse what validate_columns refuses, with the same line."""
    from cvgnav.errors import InputError

    cases = {
        "inf": ("gyro_angle_deg", 10, np.inf),
        "nan": ("gyro_angle_deg", 12, np.nan),
        "back": ("time_s", 400, 0.1),
        "huge": ("time_s", 5, 1e13),
    }
    for name, (column, row, value) in cases.items():
        frame = _log()
        frame.loc[row, column] = value
        path = _parquet(tmp_path, f"{name}.parquet", frame, index=False)
        messages = []
        for through_pandas in (False, True):
            with pytest.raises(InputError) as caught:
                _chunks(path, 333, monkeypatch, through_pandas=through_pandas)
            messages.append(str(caught.value))
        assert messages[0] == messages[1], name
    frame = _log().drop(columns="gyro_angle_deg")
    path = _parquet(tmp_path, "missing.parquet", frame, index=False)
    with pytest.raises(InputError, match="missing required column 'gyro_angle_deg'"):
        _chunks(path, 333, monkeypatch, through_pandas=False)
