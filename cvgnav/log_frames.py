"""A log's rows on their way through the reader, with few copies (issue 13).

:class:`cvgnav.logio.LogChunks` reads a Parquet log of float64 columns as
:class:`~cvgnav.columns.Rows` of pyarrow's arrays (:func:`batch_rows`; no frame
per batch), checks them (:func:`checked_rows`), cuts the repaired blocks into
chunks of ``chunk_rows`` rows, and :func:`frame_of` builds each chunk's frame.
"""

from __future__ import annotations

import numpy as np
import pandas as pd

from cvgnav.columns import Rows, validate_arrays, validate_columns

__all__ = ["batch_rows", "checked_rows", "frame_of", "parquet_labels"]


def parquet_labels(schema: "pyarrow.Schema") -> pd.Index | None:  # noqa: F821 (pyarrow: imported on use)
    """The column labels ``to_pandas`` gives the batches of a Parquet schema of float64 columns only.

    Parameters
    ----------
    schema : pyarrow.Schema
        The file's.

    Returns
    -------
    pandas.Index or None
        The labels; None for a schema with another type, a repeated name or a stored index
        (its batches go through pandas).
    """
    import pyarrow as pa

    names, meta = schema.names, schema.pandas_metadata or {}
    if len(set(names)) < len(names) or meta.get("index_columns") or not all(map(pa.types.is_float64, schema.types)):
        return None
    empty = schema.empty_table().to_pandas(split_blocks=True)
    plain = isinstance(empty.index, pd.RangeIndex) and empty.index.name is None and list(empty.columns) == names
    return empty.columns if plain and all(d == np.float64 for d in empty.dtypes) else None


def batch_rows(batch: "pyarrow.RecordBatch", labels: pd.Index | None) -> pd.DataFrame | Rows:  # noqa: F821
    """A Parquet batch as :class:`Rows` of its float64 arrays, or as ``to_pandas`` gives it.

    Parameters
    ----------
    batch : pyarrow.RecordBatch
        The rows read.
    labels : pandas.Index or None
        :func:`parquet_labels` of its schema; None: a frame.

    Returns
    -------
    Rows or pandas.DataFrame
        The arrays as pyarrow decoded them (a null as NaN, as ``to_pandas``), index ``RangeIndex(rows)``.
    """
    if labels is None:
        return batch.to_pandas(split_blocks=True)
    data = {name: column.to_numpy(zero_copy_only=False) for name, column in zip(labels, batch.columns, strict=True)}
    return Rows(data, pd.RangeIndex(batch.num_rows), labels)


def checked_rows(chunk: pd.DataFrame | Rows, *checks) -> tuple[Rows, dict[str, np.ndarray]]:
    """One chunk's rows and its checked log columns.

    :func:`~cvgnav.columns.validate_columns` of a frame, or :func:`~cvgnav.columns.validate_arrays`
    of :class:`Rows` (whose arrays are the rows' own).

    Parameters
    ----------
    chunk : pandas.DataFrame or Rows
        The rows read (renamed and rescaled by a column map).
    *checks
        ``path, first_row, last_time, required, optional, time_state`` of :func:`validate_columns`.

    Returns
    -------
    rows : Rows
        The chunk's rows, the checked columns in place of its own.
    values : dict of str to numpy.ndarray
        The checked log columns.
    """
    if isinstance(chunk, Rows):
        return chunk, validate_arrays(chunk.data, *checks)
    values = validate_columns(chunk, *checks)
    return Rows.of(chunk, values), values


def frame_of(parts: list[Rows], rows: int) -> tuple[pd.DataFrame, Rows]:
    """The first ``rows`` rows of the pieces as a new frame, and the rest (views).

    Parameters
    ----------
    parts : list of Rows
        The pieces, in order, with the same columns.
    rows : int
        How many rows go into the frame (at most the pieces' total).

    Returns
    -------
    frame : pandas.DataFrame
        Those rows, their own copy.
    rest : Rows
        The rows after them (views into the pieces; none when they fill the frame).

    Notes
    -----
    ``Rows.concat(parts).take(slice(0, rows)).frame()`` with one copy instead of
    two when every column is float64 (a log's columns): the pieces are copied
    straight into the frame's one block (pandas would join them, then stack the
    joined columns into it).
    """
    data = parts[0].data
    if len(parts) == 1 or not all(
        isinstance(v, np.ndarray) and v.dtype == np.float64 for p in parts for v in p.data.values()
    ):
        joined = Rows.concat(parts)
        return joined.take(slice(0, rows)).frame(), joined.take(slice(rows, None))
    block, start = np.empty((len(data), rows)), 0
    index = parts[0].index.append([p.index for p in parts[1:]])
    rest = []
    for part in parts:
        size = min(len(part), rows - start)
        if size > 0:
            for j, values in enumerate(part.data.values()):
                block[j, start : start + size] = values[:size]
            start += size
        if size < len(part):
            rest.append(part.take(slice(max(size, 0), None)))
    frame = pd.DataFrame(block.T, index=index[:rows], columns=parts[0].columns, copy=False)
    return frame, (Rows.concat(rest) if rest else parts[-1].take(slice(len(parts[-1]), None)))
