"""Turntable log I/O (DESIGN 5.1): reading, repairing, and the simulator's sidecar files.

A log is a CSV or Parquet table with ``time_s`` and ``gyro_angle_deg``, and
optionally ``table_angle_deg`` (NaN outside reference segments) and
``pattern_angle_deg``; other columns are carried through untouched. Every
problem with a file is one :class:`~cvgnav.errors.InputError` line naming
the file, the row or the column; rows are counted from 1 for the first data
row (line 2 of a CSV file). Writing lives in :mod:`cvgnav.outputs`.

Sidecars. Beside a simulated log the simulator writes a ``.sim.json``
(format, gyro parameters, settings) and a truth table (true rate, case and
pattern angle, energy, quadrature), named by :func:`sidecar_paths`:
``run.csv`` gets ``run.sim.json`` and ``run.truth.csv``, ``run.parquet`` gets
``run.parquet.sim.json`` and ``run.parquet.truth.parquet``, so the logs of
one stem never share one. A Parquet log falls back to the old names
(``run.sim.json``, ``run.truth.parquet``) only when its own are absent and no
``run.csv`` owns them (:func:`find_sidecars`). Correction methods read only
the Bryan factor; :attr:`TurntableLog.truth` reads the truth file on first
use, so a damaged or huge truth file cannot stop a correction.

Repairs. Every reader, :func:`read_log` and the chunked :func:`iter_log_chunks`
of the streamed filter, checks the rows and passes them through one
:class:`cvgnav.repair.LogRepairer` (see :mod:`cvgnav.repair` for the rules):
wrapped angles unwrapped, a single glitch row skipped, timestamps made
seconds, the rest refused; the same numbers whatever the chunk size. What
was done is on :attr:`TurntableLog.repairs` (warning lines) and
:attr:`TurntableLog.repair_counts`, or on the exhausted :class:`LogChunks`.
Every reader takes ``columns=``, a :class:`cvgnav.columns.ColumnMap`: other names and units.
"""

from __future__ import annotations

import csv
import json
from collections.abc import Iterator
from functools import partial
from pathlib import Path

import numpy as np
import pandas as pd

from cvgnav import validate
from cvgnav.columns import ColumnMap
from cvgnav.errors import InputError
from cvgnav.log_frames import batch_rows, checked_rows, frame_of, parquet_labels
from cvgnav.params import SEED_GYRO, GyroParameters
from cvgnav.repair import LogRepairer, Rows
from cvgnav.units import DEG

REQUIRED = ("time_s", "gyro_angle_deg")
OPTIONAL = ("table_angle_deg", "pattern_angle_deg")
SIDECAR_FORMAT = "cvgnav-sim/1"
CSV_SUFFIXES = (".csv",)
PARQUET_SUFFIXES = (".parquet", ".pq")
DEFAULT_CHUNK_ROWS = 1_000_000
READ_ROWS = 65_536
"""Fewest rows read from the file at a time: a log is never parsed row by row (``peek_log(rows=1)``)."""


def _kind(path: Path) -> str:
    suffix = path.suffix.lower()
    if suffix in CSV_SUFFIXES:
        return "csv"
    if suffix in PARQUET_SUFFIXES:
        return "parquet"
    raise InputError(f"{path}: unknown log format {suffix or '(no suffix)'!r}; use .csv or .parquet")


def sidecar_paths(path: str | Path) -> tuple[Path, Path]:
    """Where the simulator's metadata and truth files of a log go (the names new files get).

    Parameters
    ----------
    path : str or Path
        The log.

    Returns
    -------
    meta : Path
        ``STEM.sim.json`` for a CSV log, ``NAME.sim.json`` (``run.parquet.sim.json``) for a Parquet log.
    truth : Path
        ``STEM.truth.csv`` for a CSV log, ``NAME.truth.parquet`` for a Parquet log.
    """
    path = Path(path)
    if path.suffix.lower() in PARQUET_SUFFIXES:
        return path.with_name(path.name + ".sim.json"), path.with_name(path.name + ".truth" + path.suffix)
    return _stem_sidecars(path)


def _stem_sidecars(path: Path) -> tuple[Path, Path]:
    """The names before CSV and Parquet sidecars were told apart: ``STEM.sim.json``, ``STEM.truth.SUFFIX``."""
    stem = path.with_suffix("")
    return stem.with_name(stem.name + ".sim.json"), stem.with_name(stem.name + ".truth" + path.suffix)


def find_sidecars(path: str | Path) -> tuple[Path | None, Path | None]:
    """The sidecar files to read for a log: today's names, else (Parquet only) the old ones.

    Parameters
    ----------
    path : str or Path
        The log.

    Returns
    -------
    meta, truth : Path or None
        The existing ``.sim.json`` and truth file, None where absent. A
        Parquet log falls back to ``STEM.sim.json`` and ``STEM.truth.parquet``
        only when its own ``NAME.sim.json`` is absent and no ``STEM.csv``
        exists (whose sidecar that would be). The truth is only looked for
        beside a ``.sim.json``.
    """
    path = Path(path)
    meta, truth = sidecar_paths(path)
    if not meta.is_file() and path.suffix.lower() in PARQUET_SUFFIXES and not path.with_suffix(".csv").exists():
        meta, truth = _stem_sidecars(path)
    if not meta.is_file():
        return None, None
    return meta, truth if truth.is_file() else None


_UNREAD = object()


class TurntableLog:
    """A turntable log in memory (read-only).

    Parameters
    ----------
    frame : pandas.DataFrame
        The log columns (DESIGN 5.1, degrees), float, other columns as read.
    path : Path, optional
        Where it was read from.
    params : GyroParameters, optional
        The simulated gyro, when the simulator wrote the log (sidecar).
    truth : pandas.DataFrame, optional
        The simulator's truth (for scoring only), when already in memory.
    settings : dict, optional
        The simulator's settings, when present.
    truth_path : Path, optional
        A truth file to load on first use of :attr:`truth` instead.
    repairs : tuple of str
        What the reader repaired, one warning line each (see :attr:`repairs`).
    repair_counts : dict of str to int, optional
        The counts of :attr:`repair_counts`.
    skipped_rows : tuple of int
        File rows (1 = first data row) the reader removed as glitches.
    """

    __slots__ = ("frame", "path", "params", "settings", "truth_path", "repairs", "repair_counts", "skipped_rows")
    __slots__ += ("_truth",)

    def __init__(
        self,
        frame: pd.DataFrame,
        path: Path | None = None,
        params: GyroParameters | None = None,
        truth: pd.DataFrame | None = None,
        settings: dict | None = None,
        *,
        truth_path: Path | None = None,
        repairs: tuple[str, ...] = (),
        repair_counts: dict[str, int] | None = None,
        skipped_rows: tuple[int, ...] = (),
    ):
        truth = _UNREAD if truth is None and truth_path is not None else truth
        given = (frame, path, params, settings, truth_path, tuple(repairs), dict(repair_counts or {}))
        for name, value in zip(self.__slots__, (*given, tuple(skipped_rows), truth), strict=True):
            object.__setattr__(self, name, value)

    def __setattr__(self, name, value):
        raise AttributeError(f"TurntableLog is read-only ({name})")

    def __reduce__(self):  # pickle and copy through the constructor (the slots are read-only)
        truth = None if self._truth is _UNREAD else self._truth
        named = {s: getattr(self, s) for s in ("truth_path", "repairs", "repair_counts", "skipped_rows")}
        return partial(TurntableLog, **named), (self.frame, self.path, self.params, truth, self.settings)

    def __repr__(self) -> str:
        return f"TurntableLog({self.name}, {len(self.frame)} rows, columns {list(self.frame.columns)})"

    @property
    def truth(self) -> pd.DataFrame | None:
        """The simulator's truth (for scoring only), or None; a truth file is read on first use.

        Raises
        ------
        InputError
            When the truth file cannot be read or does not match the log's rows.
        """
        if self._truth is _UNREAD:
            truth = _read_table(self.truth_path)
            if self.skipped_rows and len(truth) == len(self.frame) + len(self.skipped_rows):
                truth = truth.drop(index=truth.index[np.asarray(self.skipped_rows) - 1]).reset_index(drop=True)
            t = pd.to_numeric(truth.get("time_s", pd.Series(dtype=float)), errors="coerce").to_numpy(dtype=float)
            if "true_case_angle_deg" not in truth or t.shape != self.time.shape or not np.allclose(t, self.time):
                raise InputError(f"{self.truth_path}: truth file does not match the rows of {self.name}")
            object.__setattr__(self, "_truth", truth)
        return self._truth

    @property
    def name(self) -> str:
        """The log's path as text, or ``<memory>``."""
        return str(self.path) if self.path is not None else "<memory>"

    @property
    def time(self) -> np.ndarray:
        """Sample times, s."""
        return self.frame["time_s"].to_numpy(dtype=float)

    @property
    def gyro_angle(self) -> np.ndarray:
        """Indicated case angle, rad."""
        return self.frame["gyro_angle_deg"].to_numpy(dtype=float) * DEG

    @property
    def table_angle(self) -> np.ndarray:
        """Table reference angle, rad; NaN outside the reference segments."""
        if "table_angle_deg" not in self.frame:
            return np.full(len(self.frame), np.nan)
        return self.frame["table_angle_deg"].to_numpy(dtype=float) * DEG

    @property
    def reference_mask(self) -> np.ndarray:
        """True where the table angle is known."""
        return np.isfinite(self.table_angle)

    @property
    def has_pattern_angle(self) -> bool:
        """Whether the electronics logged the pattern angle."""
        return "pattern_angle_deg" in self.frame

    def pattern_angle(self, bryan_factor: float | None = None) -> np.ndarray:
        """Pattern angle theta, rad: the logged one, else -k * gyro_angle (theta_0 = 0).

        Parameters
        ----------
        bryan_factor : float, optional
            k for the derived angle; default :meth:`bryan_factor`.

        """
        if self.has_pattern_angle:
            return self.frame["pattern_angle_deg"].to_numpy(dtype=float) * DEG
        return -self.bryan_factor(bryan_factor) * self.gyro_angle

    def bryan_factor(self, override: float | None = None) -> float:
        """The Bryan factor: ``override``, else the simulated gyro's, else the seed gyro's (DESIGN 5.2).

        Parameters
        ----------
        override : float, optional
            ``--bryan-factor``.

        """
        if override is not None:
            return validate.bryan_factor(override)
        if self.params is not None:
            return self.params.bryan_factor
        return SEED_GYRO.bryan_factor

    def true_case_angle(self) -> np.ndarray | None:
        """The simulator's true case angle, rad, or None (reads the truth file on first use)."""
        truth = self.truth
        if truth is None:
            return None
        return truth["true_case_angle_deg"].to_numpy(dtype=float) * DEG

    @classmethod
    def from_simulation(cls, result) -> "TurntableLog":
        """Wrap a :class:`~cvgnav.simulate.SimulationResult` without touching disk.

        Parameters
        ----------
        result : SimulationResult
            A simulated run.
        """
        return cls(
            frame=result.to_frame(), params=result.params, truth=result.truth_frame(), settings=dict(result.settings)
        )


_FROM_SIDECAR = object()  # --- reading: LogChunks, read_log ---


class LogChunks:
    """The validated and repaired rows of a log, chunk by chunk, in bounded memory.

    An iterator of :class:`pandas.DataFrame` of ``chunk_rows`` rows (the last
    one shorter). Once exhausted, :attr:`repairs`, :attr:`repair_counts` and
    :attr:`skipped_rows` say what the reader did to the whole log; a refusal
    found late (too many glitches) is raised by the last ``next()``.

    Parameters
    ----------
    path : str or Path
        The log (CSV or Parquet).
    chunk_rows : int
        Rows per chunk yielded: the memory bound (plus one repair block).
    params : GyroParameters or None, optional
        The gyro whose physics floors the glitch bound (:func:`cvgnav.repair.physics_floor`);
        default the log's sidecar's, else the seed gyro's.
    block_rows : int, optional
        Rows per repair block, default :data:`cvgnav.repair.BLOCK_ROWS`.
    columns : ColumnMap, optional
        The log's names and units for the canonical columns (:mod:`cvgnav.columns`); default: canonical.
    """

    def __init__(
        self,
        path: str | Path,
        chunk_rows: int = DEFAULT_CHUNK_ROWS,
        *,
        params: GyroParameters | None | object = _FROM_SIDECAR,
        block_rows: int | None = None,
        columns: ColumnMap | None = None,
    ):
        self.path, self.columns, self.kind = Path(path), columns, _kind(Path(path))
        if not self.path.is_file():
            raise InputError(f"{self.path}: log file not found")
        if chunk_rows < 1:
            raise InputError(f"chunk_rows must be at least 1, got {chunk_rows}")
        self.chunk_rows = int(chunk_rows)
        if params is _FROM_SIDECAR:
            params = read_sidecar(self.path)[0]
        self._repairer = LogRepairer(str(self.path), params=params, block_rows=block_rows)
        self._time: dict = {}
        self._chunks = self._generate()

    def __iter__(self) -> "LogChunks":
        return self

    def __next__(self) -> pd.DataFrame:
        return next(self._chunks)

    @property
    def repairs(self) -> tuple[str, ...]:
        """What the reader repaired, one warning line each (complete once exhausted).

        Time conversion and first-sample turns, then each skipped glitch row
        (row, column, value; the first 20 by name), then one line per column
        with unwrapped jumps of a full turn.
        """
        note = self._time.get("note")
        return ((note,) if note else ()) + self._repairer.repairs

    @property
    def repair_counts(self) -> dict[str, int]:
        """Counts of what was repaired, every key always present.

        ``skipped_glitches`` (rows), ``unwrapped_gyro_angle``,
        ``unwrapped_table_angle``, ``unwrapped_pattern_angle`` (jumps of a
        full turn taken off) and ``converted_datetime_time`` (1 when
        ``time_s`` held timestamps).
        """
        counts = self._repairer.counts
        counts["converted_datetime_time"] = int("note" in self._time)
        return counts

    @property
    def skipped_rows(self) -> tuple[int, ...]:
        """File rows (1 = first data row) removed as glitches."""
        return self._repairer.skipped_rows

    def _raw(self) -> Iterator[pd.DataFrame | Rows]:
        """The file's chunks as read (:func:`cvgnav.log_frames.batch_rows`); errors: one line naming the file."""
        path, label = self.path, "CSV" if self.kind == "csv" else "Parquet"
        rows = max(self.chunk_rows, READ_ROWS)  # the repairer holds a whole block anyway
        try:
            if self.kind == "csv":
                with open(path, newline="", encoding="utf-8") as handle:  # pandas would rename a duplicate
                    header = [h.strip() for h in next(csv.reader(handle), None) or ()]
                if not header:
                    raise pd.errors.EmptyDataError("no header")
                self._duplicates(header)
                source = pd.read_csv(path, chunksize=rows, skipinitialspace=True)
            else:
                import pyarrow.parquet as pq  # checksums catch a damaged page; pre-buffered row groups stay in the pool

                parquet = pq.ParquetFile(path, page_checksum_verification=True, pre_buffer=False)  # (memory grows)
                labels = parquet_labels(parquet.schema_arrow) if self.columns is None else None
                source = (batch_rows(b, labels) for b in parquet.iter_batches(batch_size=rows))
            yield from source
        except InputError:
            raise
        except pd.errors.EmptyDataError:
            raise InputError(f"{path}: the file is empty (no header)") from None
        except Exception as exc:  # a damaged Parquet page: OSError or pyarrow's ArrowInvalid, named here
            known = (pd.errors.ParserError, UnicodeDecodeError, ValueError, OSError)
            if not (isinstance(exc, known) or type(exc).__module__.startswith("pyarrow")):
                raise
            message = str(exc).strip().splitlines()[0] if str(exc).strip() else type(exc).__name__
            raise InputError(f"{path}: cannot read {label} log: {message}") from None

    def _duplicates(self, columns: list[str]) -> None:
        for name in (c for c in columns if columns.count(c) > 1):
            raise InputError(f"{self.path}: column '{name}' appears twice")

    def _repaired(self) -> Iterator[Rows]:
        """The validated rows through the repairer, as it hands them back."""
        first_row, last_time = 1, None
        for chunk in self._raw():
            self._duplicates([str(c) for c in chunk.columns])
            mapped = chunk if self.columns is None else self.columns.apply(chunk, self.path, first_row)
            rows, values = checked_rows(mapped, self.path, first_row, last_time, REQUIRED, OPTIONAL, self._time)
            if len(chunk):
                last_time = float(values["time_s"][-1])
            first_row += len(chunk)
            yield from self._repairer.feed_rows(rows)
        if first_row == 1:
            raise InputError(f"{self.path}: the log has a header but no rows")
        yield from self._repairer.finish_rows()

    def _generate(self) -> Iterator[pd.DataFrame]:
        """Cut the repaired rows into chunks of ``chunk_rows`` rows."""
        out, out_rows = [], 0
        for rows in (r for r in self._repaired() if len(r)):
            out.append(rows)
            out_rows += len(rows)
            while out_rows >= self.chunk_rows:
                frame, rest = frame_of(out, self.chunk_rows)
                out, out_rows = ([rest] if len(rest) else []), len(rest)
                yield frame
        if out_rows:
            yield frame_of(out, out_rows)[0]


def iter_log_chunks(
    path: str | Path, chunk_rows: int = DEFAULT_CHUNK_ROWS, *, columns: ColumnMap | None = None
) -> LogChunks:
    """Read, validate and repair a log chunk by chunk, in bounded memory.

    Parameters
    ----------
    path : str or Path
        The log (CSV or Parquet).
    chunk_rows : int
        Rows per chunk.
    columns : ColumnMap, optional
        The log's names and units (:mod:`cvgnav.columns`); default: canonical.

    Returns
    -------
    LogChunks
        Chunks of ``chunk_rows`` repaired rows; its ``repairs`` are complete once it is exhausted.
    """
    return LogChunks(path, chunk_rows, columns=columns)


def peek_log(path: str | Path, rows: int = 1000, *, columns: ColumnMap | None = None) -> TurntableLog:
    """The first rows of a log (validated, repaired) with its sidecar: its columns and Bryan factor, cheaply.

    Parameters
    ----------
    path : str or Path
        The log.
    rows : int
        How many rows to read (at least one repair block is read behind them).
    columns : ColumnMap, optional
        The log's names and units (:mod:`cvgnav.columns`); default: canonical.

    Returns
    -------
    TurntableLog
        The first ``rows`` rows, without truth or repairs (those are the whole log's).
    """
    path = Path(path)
    params, settings = read_sidecar(path)
    first = next(LogChunks(path, rows, params=params, columns=columns))
    return TurntableLog(frame=first.reset_index(drop=True), path=path, params=params, settings=settings)


def has_reference_samples(
    path: str | Path, chunk_rows: int = DEFAULT_CHUNK_ROWS, *, columns: ColumnMap | None = None
) -> bool:
    """Whether any row of a log has a table angle (reads that column only).

    Parameters
    ----------
    path : str or Path
        The log.
    chunk_rows : int
        Rows read at a time.
    columns : ColumnMap, optional
        The log's names (:mod:`cvgnav.columns`); default: canonical.

    Returns
    -------
    bool
    """
    path, name = Path(path), "table_angle_deg" if columns is None else columns.source_column("table_angle_deg")
    try:
        if _kind(path) == "csv":
            header = pd.read_csv(path, nrows=0).columns
            if name not in header:
                return False
            chunks = pd.read_csv(path, usecols=[name], chunksize=chunk_rows)
            return any(pd.to_numeric(c[name], errors="coerce").notna().any() for c in chunks)
        import pyarrow.parquet as pq

        pf = pq.ParquetFile(path, page_checksum_verification=True, pre_buffer=False)
        if name not in pf.schema_arrow.names:
            return False
        return any(
            b.column(0).null_count < b.num_rows
            and np.isfinite(b.column(0).to_numpy(zero_copy_only=False).astype(float)).any()
            for b in pf.iter_batches(batch_size=chunk_rows, columns=[name])
        )
    except InputError:
        raise
    except Exception as exc:
        raise InputError(f"{path}: cannot read: {str(exc).splitlines()[0]}") from None


def read_log(path: str | Path, *, sidecar: bool = True, columns: ColumnMap | None = None) -> TurntableLog:
    """Read, validate and repair a turntable log (CSV or Parquet).

    Parameters
    ----------
    path : str or Path
        The log file.
    sidecar : bool
        Also attach the simulator's ``.sim.json`` (read now) and truth file
        (read on first use of ``log.truth``) when present (:func:`find_sidecars`).
    columns : ColumnMap, optional
        The log's names and units for the canonical columns (:mod:`cvgnav.columns`); default: canonical.

    Returns
    -------
    TurntableLog
        With ``repairs`` and ``repair_counts`` saying what was repaired
        (empty and zeros for a clean log).

    Raises
    ------
    InputError
        One line naming the file, row or column, for any bad input.
    """
    path = Path(path)
    params = settings = truth_path = None
    if sidecar:
        meta_path, truth_path = find_sidecars(path)
        if meta_path is not None:
            params, settings = _read_meta(meta_path)
    chunks = LogChunks(path, DEFAULT_CHUNK_ROWS, params=params, columns=columns)
    rows = Rows.concat([r for r in chunks._repaired() if len(r)])  # one frame built, not one per chunk
    frame = Rows(rows.data, pd.RangeIndex(len(rows)), rows.columns).frame()
    if len(frame) < 2:
        raise InputError(f"{path}: the log needs at least two rows, it has {len(frame)}")
    return TurntableLog(
        frame=frame,
        path=path,
        params=params,
        settings=settings,
        truth_path=truth_path,
        repairs=chunks.repairs,
        repair_counts=chunks.repair_counts,
        skipped_rows=chunks.skipped_rows,
    )


def read_sidecar(path: str | Path) -> tuple[GyroParameters | None, dict | None]:
    """The simulator's gyro parameters and settings beside a log, or (None, None).

    Parameters
    ----------
    path : str or Path
        The log (its sidecar is found by :func:`find_sidecars`).
    """
    meta_path, _ = find_sidecars(path)
    return (None, None) if meta_path is None else _read_meta(meta_path)


def _read_meta(path: Path) -> tuple[GyroParameters, dict]:
    try:
        meta = json.loads(path.read_text(encoding="utf-8"))
    except (OSError, UnicodeDecodeError, json.JSONDecodeError) as exc:
        raise InputError(f"{path}: cannot read simulator sidecar: {exc}") from None
    if not isinstance(meta, dict) or meta.get("format") != SIDECAR_FORMAT:
        raise InputError(f"{path}: not a cvgnav simulator sidecar (expected format {SIDECAR_FORMAT!r})")
    gyro, settings = meta.get("gyro", {}), meta.get("settings", {})
    if not isinstance(gyro, dict) or not isinstance(settings, dict):
        raise InputError(f"{path}: 'gyro' and 'settings' must be JSON objects")
    return GyroParameters.from_dict(gyro, source=str(path)), dict(settings)


def _read_table(path: Path) -> pd.DataFrame:
    try:
        if _kind(path) == "csv":
            return pd.read_csv(path)
        return pd.read_parquet(path)
    except InputError:
        raise
    except Exception as exc:
        raise InputError(f"{path}: cannot read: {str(exc).splitlines()[0]}") from None


# The writing half lives in cvgnav.outputs; these names stay importable from here for existing callers.
from cvgnav.outputs import WRITE_CHUNK_ROWS, TableWriter, _atomic_write, _ordinary_permissions  # noqa: E402, F401, I001
from cvgnav.outputs import check_writable, write_json, write_log, write_table  # noqa: E402, F401, I001
