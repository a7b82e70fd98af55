"""Column and unit mapping: read a log written with other names and units (DESIGN 5.1).

Real logs name their columns their own way and keep angles in radians or
time in milliseconds. A small TOML file says which column is which; the
readers (:func:`cvgnav.logio.read_log`, :func:`cvgnav.logio.iter_log_chunks`
and the streamed filter on top of it) rename and rescale each chunk as it is
read, before the checks and repairs of :mod:`cvgnav.repair`, so that every
method sees the canonical columns in their units. Columns not named in the
mapping are carried through untouched.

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
import tomllib
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pandas as pd

from cvgnav.errors import InputError

__all__ = ["CANONICAL", "ColumnMap", "ColumnSpec", "load_column_map"]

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
