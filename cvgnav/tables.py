"""Encoding tables with pyarrow: the CSV and Parquet files behind :class:`cvgnav.outputs.TableWriter`.

A table goes out chunk by chunk through one :class:`TableSink`; each chunk is
encoded and written before the next, so memory is set by the chunk, not by
the table (issue 13: pyarrow's CSV writer is about 9 times faster than
``DataFrame.to_csv``, ``benchmarks/bench_io.py``).

CSV
    The header as pandas writes it (names quoted only where needed), then
    the rows from pyarrow's CSV writer. Its floats are the shortest text that
    parses back to the same float64, so ``pandas.read_csv`` and
    :func:`cvgnav.logio.read_log` give every value back exactly (-0.0 and
    subnormals included, ``tests/test_outputs.py``); a whole number gets
    ``.0`` (``1.0``, as ``to_csv`` writes it) so that a float column still
    reads as floats. NaN and missing values are empty fields, as ``to_csv``
    writes them; booleans are ``true``/``false`` (read back as booleans).
Parquet
    Float columns neither dictionary-encoded nor compressed (measured values
    do not repeat and do not compress: a dictionary only costs time and
    memory before it falls back, and Snappy kept 800 472 of 800 415 bytes of
    a log's angle column while taking a third of the write time,
    ``benchmarks/bench_io.py``), other columns Snappy; page checksums (which
    :mod:`cvgnav.logio` verifies), one row group per chunk, pages up to
    :data:`PARQUET_PAGE_BYTES` (larger pages and batches: fewer calls, the
    same values); min/max statistics on time and the non-float columns only.
    NaN in a float column is stored as null and reads back as NaN; the
    values read back are bit-identical. A table whose columns are known to
    hold no missing value (:func:`complete_table`: the stream's lean output,
    checked finite before it is written) has required fields instead, which
    spares the definition levels (a seventh of the writer's CPU on 24 h,
    issue 13); a reader sees the same values and types (pyarrow marks the
    fields ``not null``).

This module opens files where it is told; writing whole or not at all is
:mod:`cvgnav.outputs`' job.
"""

from __future__ import annotations

import csv
import io
from collections.abc import Mapping
from pathlib import Path
from typing import TYPE_CHECKING, TypeVar

import numpy as np

if TYPE_CHECKING:  # pragma: no cover
    import pandas as pd
    import pyarrow as pa

T = TypeVar("T")

CSV_BATCH_ROWS = 8192
"""Rows that pyarrow's CSV writer formats at a time (its default, 1024, is slower)."""
PARQUET_BATCH_ROWS = 1 << 18
"""Values pyarrow's Parquet writer encodes at a time (its default, 1024, costs 0.1 s of CPU per 24 h in calls)."""
PARQUET_PAGE_BYTES = 4 << 20
"""Data page size: a stream chunk's column (1.6 MB) is one page, one checksum and one write (0.15 s per 24 h)."""
LEAN_COLUMNS = (
    "time_s",
    "corrected_angle_deg",
    "corrected_angle_sigma_deg",
    "lock_in",
    "gated",
    "bias_rate_deg_s",
    "bias_rate_sigma_deg_s",
)
"""The default output table's columns (issue 13), each when the method gives it; the states on request."""


def estimate_columns() -> tuple[str, ...]:
    """The filter's state-estimate columns, in state-table order: in the default output too.

    DESIGN 5.2 names them ("for the filter, ``corrected_angle_sigma_deg`` and
    the state estimates"): a contract scripts rely on, so the lean default
    keeps each estimate and leaves out their sigmas, the innovations and the
    modelled error, which ``--states`` adds.

    Returns
    -------
    tuple of str
    """
    from cvgnav.ekf_states import STATES

    return tuple(spec.column for spec in STATES)


def lean_columns(rows: T, *, states: bool = False) -> T:
    """The columns of an output table to write: the lean ones (:data:`LEAN_COLUMNS`), or all with the states.

    Parameters
    ----------
    rows : pandas.DataFrame, pyarrow.Table or mapping of str to ndarray
        A method's output rows (``to_frame()``, or a chunk of them).
    states : bool
        Keep every column (the filter's states and their sigmas, innovations,
        modelled error, residual): ``--states``.

    Returns
    -------
    same type as ``rows``
        The columns of :data:`LEAN_COLUMNS`, then of :func:`estimate_columns`, that ``rows`` has, in that order
        (pyarrow and mappings: the same buffers, no copy); ``rows`` itself with ``states``.
    """
    if states:
        return rows
    names = list(rows.column_names) if hasattr(rows, "column_names") else list(rows.keys())
    keep = [name for name in LEAN_COLUMNS + estimate_columns() if name in names]
    if hasattr(rows, "column_names"):  # pyarrow
        return rows.select(keep)
    if hasattr(rows, "iloc"):  # pandas
        return rows[keep]
    return {name: rows[name] for name in keep}


def arrow_table(
    rows: pd.DataFrame | pa.Table | pa.RecordBatch | Mapping[str, np.ndarray], schema: pa.Schema | None = None
) -> pa.Table:
    """Rows as a pyarrow table, with the column types of ``schema`` when given.

    Parameters
    ----------
    rows : pandas.DataFrame, pyarrow.Table, pyarrow.RecordBatch or mapping of str to ndarray
        The rows; a mapping gives the columns in order, each of shape (N,),
        with NaN taken as a missing value (as from a frame).
    schema : pyarrow.Schema, optional
        The types fixed by a table's first chunk; later chunks are cast to it.

    Returns
    -------
    pyarrow.Table

    Raises
    ------
    ValueError
        The column names differ from ``schema``'s.
    """
    import pyarrow as pa

    if isinstance(rows, pa.RecordBatch):
        rows = pa.Table.from_batches([rows])
    if not isinstance(rows, pa.Table):
        import pandas as pd

        if isinstance(rows, pd.DataFrame):
            rows = pa.Table.from_pandas(rows, preserve_index=False)
        else:
            rows = pa.table({str(k): _arrow_array(np.asarray(v)) for k, v in rows.items()})
    if schema is not None and not rows.schema.equals(schema, check_metadata=False):
        if rows.schema.names != schema.names:
            raise ValueError(f"columns {rows.schema.names} after {schema.names}: the chunks of a table share columns")
        rows = rows.cast(schema)
    return rows


def complete_table(columns: Mapping[str, np.ndarray]) -> pa.Table:
    """Columns that hold no missing value as a pyarrow table of required (``not null``) fields, without a copy.

    Parameters
    ----------
    columns : mapping of str to ndarray
        Each of shape (N,): floats with no NaN (checked by the caller, e.g.
        :func:`cvgnav.validate.finite_columns`: they are wrapped as they are,
        NaN included) or flags.

    Returns
    -------
    pyarrow.Table
        The values and types of :func:`arrow_table` of ``columns``, every field required.
    """
    import pyarrow as pa

    arrays = [
        _bits(v) if v.dtype == bool else pa.array(v) if v.dtype.kind == "f" else pa.array(v, from_pandas=True)
        for v in columns.values()
    ]
    schema = pa.schema([pa.field(str(name), a.type, nullable=False) for name, a in zip(columns, arrays, strict=True)])
    return pa.Table.from_arrays(arrays, schema=schema)


def _bits(flags: np.ndarray) -> pa.Array:
    """Flags, shape (N,), as an arrow array packed by numpy (arrow's order, low bit first): 10 times faster."""
    import pyarrow as pa

    return pa.Array.from_buffers(pa.bool_(), flags.size, [None, pa.py_buffer(np.packbits(flags, bitorder="little"))])


def _arrow_array(x: np.ndarray) -> pa.Array:
    """One column as an arrow array, NaN as null; a float column without NaN wrapped without a copy or a scan.

    ``from_pandas=True`` builds a validity mask element by element (50 times
    the cost of wrapping the buffer); one reduction tells whether it is needed.
    """
    import pyarrow as pa

    if x.dtype.kind == "f" and x.ndim == 1 and x.size and not np.isnan(x.min()):
        return pa.array(x)
    return pa.array(x, from_pandas=True)


def _float_column(column: pa.ChunkedArray | pa.Array) -> pa.ChunkedArray | pa.Array:
    """A float column as CSV will show it: itself, or as text where some value is a whole number.

    pyarrow writes the shortest text that parses back to the same float64,
    but a whole number without a point (``1``), which a reader would take
    for an integer column. Where some value is whole, the column becomes
    that same text with ``.0`` added to the plain integers (``1.0``;
    ``1e+16`` stays), as ``to_csv`` writes them; nulls stay null.
    """
    import pyarrow as pa
    import pyarrow.compute as pc

    if isinstance(column, pa.ChunkedArray):
        chunks = [_float_column(chunk) for chunk in column.chunks]
        if all(pa.types.is_floating(chunk.type) for chunk in chunks):
            return column  # no whole number in it
        return pa.chunked_array([pc.cast(chunk, pa.string()) for chunk in chunks], type=pa.string())
    x = column.to_numpy(zero_copy_only=False)
    with np.errstate(invalid="ignore"):
        whole = np.isfinite(x) & (x == np.trunc(x))
    if not whole.any():
        return column  # pyarrow's writer formats it with the same text
    text = pc.cast(column, pa.string())
    some = pc.take(text, np.flatnonzero(whole))
    some = pc.if_else(pc.match_substring(some, "e"), some, pc.binary_join_element_wise(some, ".0", ""))
    return pc.replace_with_mask(text, pa.array(whole), some)


class TableSink:
    """An open CSV or Parquet file that takes a table's chunks (see the module notes for the encoding).

    Parameters
    ----------
    path : str or Path
        The file to write (created or truncated).
    kind : {"csv", "parquet"}
        The format.
    schema : pyarrow.Schema
        The columns and their types (from the first chunk).
    """

    def __init__(self, path: str | Path, kind: str, schema: pa.Schema):
        import pyarrow as pa

        self.schema = schema
        self._file = None
        if kind == "parquet":
            import pyarrow.parquet as pq

            coded = [f.name for f in schema if not pa.types.is_floating(f.type)]
            codecs = {f.name: "none" if pa.types.is_floating(f.type) else "snappy" for f in schema}
            # min/max statistics on time (a reader's range filter) and the coded columns only: on the float
            # columns they cost 0.7 s of the writer's CPU on 24 h and serve no query
            stats = [f.name for f in schema if not pa.types.is_floating(f.type) or f.name.startswith("time")]
            self._writer = pq.ParquetWriter(
                str(path), schema, use_dictionary=coded or False, write_page_checksum=True, compression=codecs,
                write_statistics=stats or False, write_batch_size=PARQUET_BATCH_ROWS, data_page_size=PARQUET_PAGE_BYTES,
            )  # fmt: skip
            return
        if kind != "csv":
            raise ValueError(f"unknown table format {kind!r}")
        import pyarrow.csv as pcsv

        header = io.StringIO()
        csv.writer(header, lineterminator="\n").writerow(schema.names)
        # numbers and booleans never hold a comma, a quote or a line break: no quotes then
        plain = all(
            pa.types.is_integer(f.type) or pa.types.is_floating(f.type) or pa.types.is_boolean(f.type) for f in schema
        )
        self._options = pcsv.WriteOptions(
            include_header=False, batch_size=CSV_BATCH_ROWS, quoting_style="none" if plain else "needed"
        )
        self._writer = None
        self._file = pa.OSFile(str(path), "wb")
        try:
            self._file.write(header.getvalue().encode("utf-8"))
        except BaseException:
            self._file.close()
            raise

    def write(self, table: pa.Table) -> None:
        """Encode and append one chunk.

        Parameters
        ----------
        table : pyarrow.Table
            Rows with the sink's schema (:func:`arrow_table`).
        """
        if self._file is None:
            self._writer.write_table(table)
            return
        import pyarrow as pa
        import pyarrow.csv as pcsv

        columns = [_float_column(c) if pa.types.is_floating(c.type) else c for c in table.columns]
        pcsv.write_csv(pa.table(columns, names=table.column_names), self._file, self._options)

    def close(self) -> None:
        """Finish the file (Parquet footer) and close it."""
        try:
            if self._writer is not None:
                self._writer.close()
        finally:
            if self._file is not None:
                self._file.close()
