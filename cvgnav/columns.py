"""Column and unit mapping: read a log written with other names and units (DESIGN 5.1).

Real logs name their columns their own way and keep angles in radians or
time in milliseconds. A small TOML file says which column is which; the
readers (:func:`cvgnav.logio.read_log`, :func:`cvgnav.logio.iter_log_chunks`
and the streamed filter on top of it) rename and rescale each chunk as it is
read, before the checks and repairs of :mod:`cvgnav.repair`, so that every
method sees the canonical columns in their units. Columns not named in the
mapping are carried through untouched. The first stage of the repairs lives
here too: :func:`validate_columns` (and :func:`validate_chunk`, its frame)
checks each chunk's columns, and :class:`Rows` holds a chunk's rows as numpy
columns for :class:`cvgnav.repair.LogRepairer`.

File format
-----------
::

    [columns]
    time = "t"                                    # a name: the canonical unit (s)
    gyro_angle = { name = "angle_rad", unit = "rad" }
    table_angle = { name = "encoder", unit = "deg" }
    pattern_angle = { name = "theta", unit = "rad" }
    table_sigma = { name = "fix_sigma", unit = "rad" }
    temperature = { name = "temp", unit = "K" }

=================  ====================  ============================
key                canonical column      units (first: the default)
=================  ====================  ============================
``time``           ``time_s``            ``s``, ``ms``, ``datetime``
``gyro_angle``     ``gyro_angle_deg``    ``deg``, ``rad``
``table_angle``    ``table_angle_deg``   ``deg``, ``rad``
``pattern_angle``  ``pattern_angle_deg`` ``deg``, ``rad``
``table_sigma``    ``table_sigma_deg``   ``deg``, ``rad``
``temperature``    ``temperature_c``     ``C``, ``K``
=================  ====================  ============================

``datetime`` leaves the column's timestamps (ISO 8601 text, or Parquet
timestamps) for the reader, which makes them seconds from the first sample.
Every key is optional; a key left out means the file already has the
canonical column (or, for an optional one, does not have it). Refused, one
:class:`~cvgnav.errors.InputError` line each: an unknown key, a unit that is
not allowed for its key, two keys naming one column, a mapped column that is
absent from the log, and a log that has both a mapped column and the
canonical column it becomes.
"""

from __future__ import annotations

import math
import os
import tomllib
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pandas as pd

from cvgnav.errors import InputError

__all__ = [
    "CANONICAL",
    "TIME_LIMIT_S",
    "ColumnMap",
    "ColumnSpec",
    "load_column_map",
    "validate_arrays",
    "validate_chunk",
    "validate_columns",
]

_DEG_PER_RAD = 180.0 / math.pi
CANONICAL: dict[str, tuple[str, dict[str, tuple[float, float] | None]]] = {
    "time": ("time_s", {"s": (1.0, 0.0), "ms": (1e-3, 0.0), "datetime": None}),
    "gyro_angle": ("gyro_angle_deg", {"deg": (1.0, 0.0), "rad": (_DEG_PER_RAD, 0.0)}),
    "table_angle": ("table_angle_deg", {"deg": (1.0, 0.0), "rad": (_DEG_PER_RAD, 0.0)}),
    "pattern_angle": ("pattern_angle_deg", {"deg": (1.0, 0.0), "rad": (_DEG_PER_RAD, 0.0)}),
    "table_sigma": ("table_sigma_deg", {"deg": (1.0, 0.0), "rad": (_DEG_PER_RAD, 0.0)}),
    "temperature": ("temperature_c", {"C": (1.0, 0.0), "K": (1.0, -273.15)}),
}
"""Mapping key -> (canonical column, allowed units -> (scale, offset) to the canonical unit, None: as is)."""


@dataclass(frozen=True)
class ColumnSpec:
    """One mapped column.

    Attributes
    ----------
    key : str
        The mapping key (``time``, ``gyro_angle``, ...).
    name : str
        The column's name in the log.
    unit : str
        Its unit in the log (one of :data:`CANONICAL`'s for the key).
    """

    key: str
    name: str
    unit: str

    @property
    def canonical(self) -> str:
        """The DESIGN 5.1 column it becomes."""
        return CANONICAL[self.key][0]

    @property
    def conversion(self) -> tuple[float, float] | None:
        """(scale, offset) to the canonical unit, or None when the values pass as they are."""
        conversion = CANONICAL[self.key][1][self.unit]
        return None if conversion == (1.0, 0.0) else conversion


@dataclass(frozen=True)
class ColumnMap:
    """Which log column is which canonical column, and in what unit (module notes).

    Attributes
    ----------
    specs : tuple of ColumnSpec
        The mapped columns.
    source : str
        Where the mapping came from, for the messages.
    """

    specs: tuple[ColumnSpec, ...]
    source: str = "column map"

    @classmethod
    def from_dict(cls, data: dict, *, source: str = "column map") -> ColumnMap:
        """Check and build a mapping from its TOML document.

        Parameters
        ----------
        data : dict
            The parsed document: one table ``columns`` of key -> name or ``{name, unit}``.
        source : str
            Where it came from, for the messages.

        Returns
        -------
        ColumnMap

        Raises
        ------
        InputError
            An unknown key, a unit not allowed for its key, two keys naming one column.
        """
        extra = [k for k in data if k != "columns"]
        if extra or not isinstance(data.get("columns"), dict):
            what = f"unknown table or key {extra[0]!r}" if extra else "no [columns] table"
            raise InputError(f"{source}: {what}; expected only a [columns] table")
        specs, seen = [], {}
        for key, value in data["columns"].items():
            if key not in CANONICAL:
                raise InputError(f"{source}: unknown column key {key!r}; known: {', '.join(CANONICAL)}")
            units = CANONICAL[key][1]
            if isinstance(value, str):
                value = {"name": value}
            if not isinstance(value, dict) or not isinstance(value.get("name"), str) or not value["name"].strip():
                raise InputError(f"{source}: {key} must be a column name or {{ name = ..., unit = ... }}")
            unknown = [k for k in value if k not in ("name", "unit")]
            if unknown:
                raise InputError(f"{source}: {key}: unknown field {unknown[0]!r}; expected name and unit")
            unit = value.get("unit", next(iter(units)))
            if unit not in units:
                raise InputError(f"{source}: {key}: unit {unit!r} is not one of {', '.join(units)}")
            name = value["name"].strip()
            if name in seen:
                raise InputError(f"{source}: {key} and {seen[name]} both name column {name!r}")
            seen[name] = key
            specs.append(ColumnSpec(key, name, unit))
        return cls(tuple(specs), source)

    def check_columns(self, columns: list[str], path: str | Path) -> None:
        """Refuse a log whose header does not fit the mapping.

        Parameters
        ----------
        columns : list of str
            The log's column names.
        path : str or Path
            The log, for the messages.

        Raises
        ------
        InputError
            A mapped column absent, or a canonical column present beside the column mapped onto it.
        """
        for spec in self.specs:
            if spec.name not in columns:
                raise InputError(
                    f"{path}: column '{spec.name}' ({spec.key} in {self.source}) is not in the log "
                    f"(columns: {', '.join(columns)})"
                )
            if spec.canonical != spec.name and spec.canonical in columns:
                raise InputError(
                    f"{path}: the log has both '{spec.canonical}' and '{spec.name}', which {self.source} maps onto it"
                )

    def apply(self, chunk: pd.DataFrame, path: str | Path, first_row: int) -> pd.DataFrame:
        """Rename and rescale the mapped columns of one chunk to the canonical ones.

        Parameters
        ----------
        chunk : pandas.DataFrame
            Rows as read.
        path : str or Path
            The log, for the messages.
        first_row : int
            File row of the chunk's first row (1 = first data row).

        Returns
        -------
        pandas.DataFrame
            The chunk with canonical names, in canonical units; other columns untouched.

        Raises
        ------
        InputError
            As :meth:`check_columns`, or text that is not a number in a column to rescale.
        """
        self.check_columns([str(c) for c in chunk.columns], path)
        out = chunk.rename(columns={s.name: s.canonical for s in self.specs})
        for spec in self.specs:
            if spec.conversion is None:
                continue
            raw = chunk[spec.name]
            where = f"column '{spec.name}' ({spec.key}, {spec.unit})"
            if pd.api.types.is_datetime64_any_dtype(raw) or pd.api.types.is_timedelta64_dtype(raw):
                raise InputError(f"{path}: {where} holds timestamps, not numbers")
            if isinstance(raw.dtype, np.dtype) and raw.dtype.kind in "fiu":  # to_numeric would keep them
                values = raw.to_numpy(dtype=float)
            else:
                values = pd.to_numeric(raw, errors="coerce").to_numpy(dtype=float)
                bad = np.isnan(values) & ~raw.isna().to_numpy()
                if bad.any():
                    i = int(np.argmax(bad))
                    raise InputError(f"{path}: row {first_row + i}, {where}: {raw.iloc[i]!r} is not a number")
            scale, offset = spec.conversion
            out[spec.canonical] = values * scale + offset
        return out

    def source_column(self, canonical: str) -> str:
        """The log's name of a canonical column (itself when not mapped).

        Parameters
        ----------
        canonical : str
            A DESIGN 5.1 column name.

        Returns
        -------
        str
        """
        return next((s.name for s in self.specs if s.canonical == canonical), canonical)


def load_column_map(path: str | Path) -> ColumnMap:
    """Read a column mapping from a TOML file (module notes).

    Parameters
    ----------
    path : str or Path
        The TOML file.

    Returns
    -------
    ColumnMap

    Raises
    ------
    InputError
        An unreadable file, bad TOML, or a mapping :meth:`ColumnMap.from_dict` refuses.
    """
    path = Path(path)
    try:
        data = tomllib.loads(path.read_text(encoding="utf-8"))
    except FileNotFoundError:
        raise InputError(f"{path}: column map not found") from None
    except (OSError, UnicodeDecodeError) as exc:
        raise InputError(f"{path}: cannot read column map: {exc}") from None
    except tomllib.TOMLDecodeError as exc:
        raise InputError(f"{path}: not valid TOML: {exc}") from None
    return ColumnMap.from_dict(data, source=str(path))


TIME_LIMIT_S = 1e12
"""Largest |time_s| accepted, s (31 700 years: Unix times fit, 1e300 does not)."""
FLOAT_MAX = float(np.finfo(float).max)
"""The largest finite float: every value within it is finite."""


def _within(x: np.ndarray, limit: float) -> bool:
    """Whether every value is within +-limit (two reductions, no array; False when one is NaN)."""
    return x.size == 0 or bool(x.max() <= limit and x.min() >= -limit)


# --- a log's rows as arrays ----------------------------------------------------------


def _array(column: pd.Series):
    return column.to_numpy() if isinstance(column.dtype, np.dtype) else column.array


def _concat(parts: list):
    """One column from its pieces, of the dtype ``pandas.concat`` gives."""
    if all(isinstance(p, np.ndarray) and p.dtype == parts[0].dtype for p in parts):
        return np.concatenate(parts)
    joined = pd.concat([pd.Series(p, copy=False) for p in parts], ignore_index=True)
    return joined.to_numpy() if isinstance(joined.dtype, np.dtype) else joined.array


class Rows:
    """Rows of a log as columns: what the repairer works on, a frame built once when handed out.

    Parameters
    ----------
    data : dict
        Column label -> values, shape (rows,): a numpy array (the log's columns: float64) or a
        pandas extension array, in the frame's column order.
    index : pandas.Index
        The rows' labels, as read.
    columns : pandas.Index
        The column labels, as read.
    """

    __slots__ = ("data", "index", "columns")

    def __init__(self, data: dict, index: pd.Index, columns: pd.Index):
        self.data, self.index, self.columns = data, index, columns

    @classmethod
    def of(cls, frame: pd.DataFrame, values: dict[str, np.ndarray] | None = None) -> Rows:
        """The rows of a frame, with ``values`` (e.g. the validated columns) in place of its own.

        Parameters
        ----------
        frame : pandas.DataFrame
            The rows.
        values : dict of str to numpy.ndarray, optional
            Columns that replace the frame's of the same name, shape (rows,).
        """
        values = values or {}
        data = {c: values[c] if c in values else _array(frame[c]) for c in frame.columns}
        return cls(data, frame.index, frame.columns)

    def __len__(self) -> int:
        return len(self.index)

    def take(self, rows) -> Rows:
        """The rows selected by a slice or a boolean mask (numpy indexing; a slice gives views).

        Parameters
        ----------
        rows : slice or numpy.ndarray of bool
            Which rows.
        """
        return Rows({c: v[rows] for c, v in self.data.items()}, self.index[rows], self.columns)

    @staticmethod
    def concat(parts: list[Rows]) -> Rows:
        """The rows of several pieces one after the other (as ``pandas.concat`` would join frames).

        Parameters
        ----------
        parts : list of Rows
            At least one, with the same columns.
        """
        if len(parts) == 1:
            return parts[0]
        data = {c: _concat([p.data[c] for p in parts]) for c in parts[0].data}
        return Rows(data, parts[0].index.append([p.index for p in parts[1:]]), parts[0].columns)

    def frame(self) -> pd.DataFrame:
        """The rows as a new DataFrame (its own copy of the values)."""
        return pd.DataFrame(self.data, index=self.index, columns=self.columns)


# --- the checks of every chunk (the first stage of cvgnav.repair) -----------------------


def _numbers(raw: pd.Series, path, first_row: int, name: str) -> np.ndarray:
    """A column as floats; refuses text that is not a number and timestamps in an angle column."""
    if pd.api.types.is_datetime64_any_dtype(raw) or pd.api.types.is_timedelta64_dtype(raw):
        raise InputError(f"{path}: column '{name}' holds timestamps, not numbers")
    if isinstance(raw.dtype, np.dtype) and raw.dtype.kind in "fiu":  # numbers already: to_numeric would keep them
        return raw.to_numpy(dtype=float)
    values = pd.to_numeric(raw, errors="coerce").to_numpy(dtype=float)
    unparsable = np.isnan(values) & ~raw.isna().to_numpy()
    if unparsable.any():
        i = int(np.argmax(unparsable))
        raise InputError(f"{path}: row {first_row + i}, column '{name}': {raw.iloc[i]!r} is not a number")
    return values


_ZONE = r"\d:\d\d(?::\d\d(?:\.\d*)?)?\s*(?:Z|[+-]\d\d(?::?\d\d)?)$"


def _iso_stamps(raw: pd.Series, path, first_row: int) -> tuple[pd.Series, bool]:
    """ISO 8601 text as timestamps (naive, or UTC when zoned); refuses text that is neither, or mixed zones."""
    text = raw.astype("string").str.strip()
    given = text.notna().to_numpy()
    zoned = text.str.contains(_ZONE, regex=True, na=False).to_numpy()
    if zoned.any() and not zoned[given].all():
        i = int(np.argmax(given & ~zoned))
        raise InputError(
            f"{path}: row {first_row + i}, column 'time_s': {raw.iloc[i]!r} has no time zone, unlike row 1"
        )
    stamps = pd.to_datetime(text, format="ISO8601", utc=bool(zoned.any()), errors="coerce")
    bad = stamps.isna().to_numpy() & given
    if bad.any():
        i = int(np.argmax(bad))
        raise InputError(
            f"{path}: row {first_row + i}, column 'time_s': {raw.iloc[i]!r} is not a number (nor an ISO 8601 time)"
        )
    return (stamps.dt.tz_localize(None) if zoned.any() else stamps), bool(zoned.any())


def _time_seconds(raw: pd.Series, path, first_row: int, state: dict) -> np.ndarray:
    """``time_s`` as float seconds: timestamps become seconds from the log's first one (UTC when zoned)."""
    stamps, zoned = None, False
    if pd.api.types.is_timedelta64_dtype(raw):
        return raw.dt.total_seconds().to_numpy(dtype=float)
    if pd.api.types.is_datetime64_any_dtype(raw):
        zoned = getattr(raw.dt, "tz", None) is not None
        stamps = raw.dt.tz_convert("UTC").dt.tz_localize(None) if zoned else raw
    elif not pd.api.types.is_numeric_dtype(raw) and state.get("kind", ("timestamps",))[0] == "timestamps":
        first = pd.to_numeric(raw.dropna().iloc[:1], errors="coerce")  # text: timestamps if the first is no number
        if first.size and np.isnan(first.iloc[0]):
            stamps, zoned = _iso_stamps(raw, path, first_row)
    kind = ("timestamps" if stamps is not None else "numbers", zoned)
    if state.setdefault("kind", kind) != kind:
        raise InputError(f"{path}: from row {first_row}, column 'time_s' holds {kind[0]}, unlike the rows before")
    if stamps is None:
        return _numbers(raw, path, first_row, "time_s")
    ns = stamps.to_numpy(dtype="datetime64[ns]")
    valid = ~np.isnat(ns)
    if "origin" not in state and valid.any():
        state["origin"] = ns[valid][0]
        first = pd.Timestamp(state["origin"]).isoformat() + (" UTC" if zoned else "")
        state["note"] = f"time_s: timestamps converted to seconds from the first sample ({first})"
    return ((ns - state.get("origin", ns[0])) / np.timedelta64(1, "s")).astype(float)


def validate_columns(
    chunk: pd.DataFrame,
    path: str | os.PathLike,
    first_row: int,
    last_time: float | None,
    required: tuple[str, ...],
    optional: tuple[str, ...],
    time_state: dict,
) -> dict[str, np.ndarray]:
    """Check one chunk of a log; return its log columns as float arrays (``time_s`` in seconds).

    Parameters
    ----------
    chunk : pandas.DataFrame
        Rows as read.
    path : str or Path
        The log, for the messages.
    first_row : int
        File row of the chunk's first row (1 = first data row).
    last_time : float or None
        ``time_s`` of the row before the chunk, s.
    required, optional : tuple of str
        The log's columns (``time_s`` first); required ones must be present and never empty.
    time_state : dict
        Carried from chunk to chunk (empty at first): a timestamp column's kind and origin, and
        ``note``, the warning line of its conversion.

    Returns
    -------
    dict of str to numpy.ndarray
        Each of those columns the chunk has, float64, shape (rows,), in the chunk's column order
        of ``required + optional``.
    """
    columns = [str(c) for c in chunk.columns]
    for name in required:
        if name not in columns:
            raise InputError(f"{path}: missing required column '{name}' (columns: {', '.join(columns)})")
    out = {}
    for name in [c for c in required + optional if c in chunk]:
        raw = chunk[name]
        values = _time_seconds(raw, path, first_row, time_state) if name == "time_s" else None
        values = _numbers(raw, path, first_row, name) if values is None else values
        out[name] = _finite(values, path, first_row, name, required)
    return _times_checked(out, path, first_row, last_time)


def validate_arrays(
    data: dict[str, np.ndarray],
    path: str | os.PathLike,
    first_row: int,
    last_time: float | None,
    required: tuple[str, ...],
    optional: tuple[str, ...],
    time_state: dict,
) -> dict[str, np.ndarray]:
    """:func:`validate_columns` of a chunk whose every column is a float64 array (a Parquet batch), without a frame.

    Parameters
    ----------
    data : dict of str to numpy.ndarray
        Column name -> values, float64, shape (rows,), in the file's order.
    path, first_row, last_time, required, optional, time_state
        As for :func:`validate_columns`.

    Returns
    -------
    dict of str to numpy.ndarray
        What :func:`validate_columns` returns for the frame of these columns: the same arrays, checked.
    """
    for name in required:
        if name not in data:
            raise InputError(f"{path}: missing required column '{name}' (columns: {', '.join(data)})")
    if time_state.setdefault("kind", ("numbers", False)) != ("numbers", False):  # as _time_seconds on numbers
        raise InputError(f"{path}: from row {first_row}, column 'time_s' holds numbers, unlike the rows before")
    out = {name: _finite(data[name], path, first_row, name, required) for name in required + optional if name in data}
    return _times_checked(out, path, first_row, last_time)


def _finite(values: np.ndarray, path, first_row: int, name: str, required: tuple[str, ...]) -> np.ndarray:
    """The values, refused when infinite (any column) or NaN (a required column or the pattern angle)."""
    if not _within(values, FLOAT_MAX):  # not every value finite
        for bad, what in ((np.isinf(values), "infinite value"), (np.isnan(values), "empty value (or NaN)")):
            if bad.any() and (what[0] == "i" or name in required + ("pattern_angle_deg",)):
                raise InputError(f"{path}: row {first_row + int(np.argmax(bad))}, column '{name}': {what}")
    return values


def _times_checked(out: dict[str, np.ndarray], path, first_row: int, last_time: float | None) -> dict:
    """``out``, once its ``time_s`` is within :data:`TIME_LIMIT_S` and strictly increasing from ``last_time``."""
    t = out["time_s"]
    huge = np.zeros(0, dtype=np.int64) if _within(t, TIME_LIMIT_S) else np.flatnonzero(np.abs(t) > TIME_LIMIT_S)
    if huge.size:
        raise InputError(
            f"{path}: row {first_row + huge[0]}, column 'time_s': {t[huge[0]]:g} s is out of range "
            f"(|t| <= {TIME_LIMIT_S:g} s)"
        )
    if (last_time is None or not t.size or t[0] > last_time) and bool((t[1:] > t[:-1]).all()):
        return out  # finite times (checked): a step is positive exactly when the later time is larger
    steps = np.diff(np.r_[last_time, t]) if last_time is not None else np.diff(t)
    bad = np.flatnonzero(~(steps > 0)) if steps.size and not steps.min() > 0 else np.zeros(0, dtype=np.int64)
    if bad.size:
        row = first_row + int(bad[0]) + (0 if last_time is not None else 1)
        raise InputError(f"{path}: row {row}, column 'time_s': time is not strictly increasing")
    return out


def validate_chunk(
    chunk: pd.DataFrame,
    path: str | os.PathLike,
    first_row: int,
    last_time: float | None,
    required: tuple[str, ...],
    optional: tuple[str, ...],
    time_state: dict,
) -> pd.DataFrame:
    """Check one chunk of a log; return it with the log's columns as float (``time_s`` in seconds).

    Parameters
    ----------
    chunk : pandas.DataFrame
        Rows as read.
    path : str or Path
        The log, for the messages.
    first_row : int
        File row of the chunk's first row (1 = first data row).
    last_time : float or None
        ``time_s`` of the row before the chunk, s.
    required, optional : tuple of str
        The log's columns (``time_s`` first); required ones must be present and never empty.
    time_state : dict
        Carried from chunk to chunk, as for :func:`validate_columns`.

    Returns
    -------
    pandas.DataFrame
        A copy with those columns as float64 (the arrays of :func:`validate_columns`).
    """
    values = validate_columns(chunk, path, first_row, last_time, required, optional, time_state)
    out = chunk.copy()
    for name, column in values.items():
        out[name] = column
    return out
