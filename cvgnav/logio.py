"""Turntable log I/O (DESIGN 5.1), with the simulator's sidecar files.

A log is a CSV or Parquet table with ``time_s`` and ``gyro_angle_deg``, and
optionally ``table_angle_deg`` (NaN outside reference segments) and
``pattern_angle_deg``; other columns are carried through untouched.

When the simulator writes ``run.csv`` it also writes, beside it,
``run.sim.json`` (format version, gyro parameters, simulation settings) and
``run.truth.csv`` (the true rate, case angle, pattern angle, energy and
quadrature), so that experiments can score against truth. Correction methods
never read the truth; they read only the Bryan factor from the sidecar.

Every problem with a file is one :class:`~cvgnav.errors.InputError` line
naming the file, the row or the column. Rows are counted from 1 for the
first data row (line 2 of a CSV file).

Outputs are written to a temporary file beside the target and renamed, so
a failure never leaves a half-written file, and an existing file is never
replaced unless ``force`` is given.
"""

from __future__ import annotations

import json
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pandas as pd

from cvgnav.errors import InputError
from cvgnav.params import SEED_GYRO, GyroParameters
from cvgnav.units import DEG

REQUIRED = ("time_s", "gyro_angle_deg")
OPTIONAL = ("table_angle_deg", "pattern_angle_deg")
SIDECAR_FORMAT = "cvgnav-sim/1"
CSV_SUFFIXES = (".csv",)
PARQUET_SUFFIXES = (".parquet", ".pq")
DEFAULT_CHUNK_ROWS = 1_000_000


def _kind(path: Path) -> str:
    suffix = path.suffix.lower()
    if suffix in CSV_SUFFIXES:
        return "csv"
    if suffix in PARQUET_SUFFIXES:
        return "parquet"
    raise InputError(f"{path}: unknown log format {suffix or '(no suffix)'!r}; use .csv or .parquet")


def sidecar_paths(path: str | Path) -> tuple[Path, Path]:
    """Paths of the simulator's metadata and truth files beside a log."""
    path = Path(path)
    stem = path.with_suffix("")
    return stem.with_name(stem.name + ".sim.json"), stem.with_name(stem.name + ".truth" + path.suffix)


@dataclass(frozen=True, eq=False)
class TurntableLog:
    """A turntable log in memory.

    Attributes
    ----------
    frame : pandas.DataFrame
        The log columns (DESIGN 5.1, degrees), float, other columns as read.
    path : Path or None
        Where it was read from.
    params : GyroParameters or None
        The simulated gyro, when the simulator wrote the log (sidecar).
    truth : pandas.DataFrame or None
        The simulator's truth, when present (for scoring only).
    settings : dict or None
        The simulator's settings, when present.
    """

    frame: pd.DataFrame
    path: Path | None = None
    params: GyroParameters | None = None
    truth: pd.DataFrame | None = None
    settings: dict | None = None

    @property
    def name(self) -> str:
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
        return "pattern_angle_deg" in self.frame

    def pattern_angle(self, bryan_factor: float | None = None) -> np.ndarray:
        """Pattern angle theta, rad: the logged one, else -k * gyro_angle (theta_0 = 0)."""
        if self.has_pattern_angle:
            return self.frame["pattern_angle_deg"].to_numpy(dtype=float) * DEG
        return -self.bryan_factor(bryan_factor) * self.gyro_angle

    def bryan_factor(self, override: float | None = None) -> float:
        """The Bryan factor: ``override``, else the simulated gyro's, else the seed gyro's (DESIGN 5.2)."""
        if override is not None:
            if not 0.0 < override <= 1.0:
                raise InputError(f"--bryan-factor must lie in (0, 1], got {override}")
            return float(override)
        if self.params is not None:
            return self.params.bryan_factor
        return SEED_GYRO.bryan_factor

    def true_case_angle(self) -> np.ndarray | None:
        """The simulator's true case angle, rad, or None."""
        if self.truth is None:
            return None
        return self.truth["true_case_angle_deg"].to_numpy(dtype=float) * DEG

    @classmethod
    def from_simulation(cls, result) -> "TurntableLog":
        """Wrap a :class:`~cvgnav.simulate.SimulationResult` without touching disk."""
        return cls(
            frame=result.to_frame(), params=result.params, truth=result.truth_frame(), settings=dict(result.settings)
        )


# --- reading -----------------------------------------------------------------


def _validate_chunk(
    chunk: pd.DataFrame, path: Path, first_row: int, last_time: float | None, columns: list[str]
) -> pd.DataFrame:
    """Check one chunk; returns it with the log columns as float."""
    for name in REQUIRED:
        if name not in columns:
            raise InputError(f"{path}: missing required column '{name}' (columns: {', '.join(columns)})")
    out = chunk.copy()
    for name in REQUIRED + OPTIONAL:
        if name not in chunk:
            continue
        raw = chunk[name]
        values = pd.to_numeric(raw, errors="coerce").to_numpy(dtype=float)
        missing = raw.isna().to_numpy()
        unparsable = np.isnan(values) & ~missing
        if unparsable.any():
            i = int(np.argmax(unparsable))
            raise InputError(f"{path}: row {first_row + i}, column '{name}': {raw.iloc[i]!r} is not a number")
        if np.isinf(values).any():
            i = int(np.argmax(np.isinf(values)))
            raise InputError(f"{path}: row {first_row + i}, column '{name}': infinite value")
        if name in REQUIRED + ("pattern_angle_deg",) and missing.any():
            i = int(np.argmax(missing))
            raise InputError(f"{path}: row {first_row + i}, column '{name}': empty value")
        out[name] = values
    t = out["time_s"].to_numpy()
    if t.size:
        steps = np.diff(np.concatenate([[last_time], t])) if last_time is not None else np.diff(t)
        bad = ~(steps > 0)
        if bad.any():
            i = int(np.argmax(bad)) + (0 if last_time is not None else 1)
            raise InputError(f"{path}: row {first_row + i}, column 'time_s': time is not strictly increasing")
    return out


def _check_csv_header(path: Path) -> None:
    """Refuse duplicate column names (pandas would silently rename them)."""
    import csv

    with open(path, newline="", encoding="utf-8") as handle:
        header = next(csv.reader(handle), None)
    if header is None:
        raise pd.errors.EmptyDataError("no header")
    names = [h.strip() for h in header]
    for name in names:
        if names.count(name) > 1:
            raise InputError(f"{path}: column '{name}' appears twice")


def iter_log_chunks(path: str | Path, chunk_rows: int = DEFAULT_CHUNK_ROWS) -> Iterator[pd.DataFrame]:
    """Read and validate a log chunk by chunk, in bounded memory.

    Yields
    ------
    pandas.DataFrame
        Consecutive validated chunks of at most ``chunk_rows`` rows.
    """
    path = Path(path)
    kind = _kind(path)
    if not path.is_file():
        raise InputError(f"{path}: log file not found")
    first_row, last_time, total = 1, None, 0
    try:
        if kind == "csv":
            _check_csv_header(path)
            source = pd.read_csv(path, chunksize=chunk_rows, skipinitialspace=True)
        else:
            import pyarrow.parquet as pq

            source = (batch.to_pandas() for batch in pq.ParquetFile(path).iter_batches(batch_size=chunk_rows))
        for chunk in source:
            columns = [str(c) for c in chunk.columns]
            if len(set(columns)) != len(columns):
                dup = next(c for c in columns if columns.count(c) > 1)
                raise InputError(f"{path}: column '{dup}' appears twice")
            chunk = _validate_chunk(chunk, path, first_row, last_time, columns)
            if len(chunk):
                last_time = float(chunk["time_s"].iloc[-1])
            first_row += len(chunk)
            total += len(chunk)
            yield chunk
    except InputError:
        raise
    except pd.errors.EmptyDataError:
        raise InputError(f"{path}: the file is empty (no header)") from None
    except (pd.errors.ParserError, UnicodeDecodeError, ValueError, OSError) as exc:
        message = str(exc).strip().splitlines()[0] if str(exc).strip() else type(exc).__name__
        label = "CSV" if kind == "csv" else "Parquet"
        raise InputError(f"{path}: cannot read {label} log: {message}") from None
    except Exception as exc:  # pyarrow's own errors
        if type(exc).__module__.startswith("pyarrow"):
            raise InputError(f"{path}: cannot read Parquet log: {str(exc).splitlines()[0]}") from None
        raise
    if total == 0:
        raise InputError(f"{path}: the log has a header but no rows")


def peek_log(path: str | Path, rows: int = 1000) -> TurntableLog:
    """The first rows of a log (validated) with its sidecar: its columns and Bryan factor, cheaply."""
    path = Path(path)
    first = next(iter_log_chunks(path, rows))
    params, settings = read_sidecar(path)
    return TurntableLog(frame=first.reset_index(drop=True), path=path, params=params, settings=settings)


def has_reference_samples(path: str | Path, chunk_rows: int = DEFAULT_CHUNK_ROWS) -> bool:
    """Whether any row of a log has a table angle (reads that column only)."""
    path = Path(path)
    try:
        if _kind(path) == "csv":
            header = pd.read_csv(path, nrows=0).columns
            if "table_angle_deg" not in header:
                return False
            chunks = pd.read_csv(path, usecols=["table_angle_deg"], chunksize=chunk_rows)
            return any(pd.to_numeric(c["table_angle_deg"], errors="coerce").notna().any() for c in chunks)
        import pyarrow.parquet as pq

        pf = pq.ParquetFile(path)
        if "table_angle_deg" not in pf.schema_arrow.names:
            return False
        return any(
            b.column(0).null_count < b.num_rows
            and np.isfinite(b.column(0).to_numpy(zero_copy_only=False).astype(float)).any()
            for b in pf.iter_batches(batch_size=chunk_rows, columns=["table_angle_deg"])
        )
    except InputError:
        raise
    except Exception as exc:
        raise InputError(f"{path}: cannot read: {str(exc).splitlines()[0]}") from None


def read_log(path: str | Path, *, sidecar: bool = True) -> TurntableLog:
    """Read and validate a turntable log (CSV or Parquet).

    Parameters
    ----------
    path : str or Path
        The log file.
    sidecar : bool
        Also read the simulator's ``.sim.json`` and truth file when present.

    Returns
    -------
    TurntableLog

    Raises
    ------
    InputError
        One line naming the file, row or column, for any bad input.
    """
    path = Path(path)
    chunks = list(iter_log_chunks(path))
    frame = pd.concat(chunks, ignore_index=True) if len(chunks) > 1 else chunks[0].reset_index(drop=True)
    if len(frame) < 2:
        raise InputError(f"{path}: the log needs at least two rows, it has {len(frame)}")
    params = truth = settings = None
    meta_path, truth_path = sidecar_paths(path)
    if sidecar and meta_path.is_file():
        params, settings = read_sidecar(path)
        if truth_path.is_file():
            truth = _read_table(truth_path)
            if len(truth) != len(frame) or not np.allclose(truth["time_s"].to_numpy(float), frame["time_s"].to_numpy()):
                raise InputError(f"{truth_path}: truth file does not match the rows of {path}")
    return TurntableLog(frame=frame, path=path, params=params, truth=truth, settings=settings)


def read_sidecar(path: str | Path) -> tuple[GyroParameters | None, dict | None]:
    """The simulator's gyro parameters and settings beside a log, or (None, None)."""
    meta_path, _ = sidecar_paths(path)
    if not meta_path.is_file():
        return None, None
    return _read_meta(meta_path)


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


# --- writing -----------------------------------------------------------------


# The writing half lives in cvgnav.outputs; these names stay importable from here for existing callers.
from cvgnav.outputs import (  # noqa: E402, F401
    WRITE_CHUNK_ROWS,
    TableWriter,
    _atomic_write,
    _ordinary_permissions,
    check_writable,
    write_json,
    write_log,
    write_table,
)
