"""Resonator temperature profiles over a run (``--temperature``, docs/error_model.md 5).

A :class:`TemperatureProfile` gives the resonator temperature (degC) at any
time; the simulators evaluate it where they need it (the averaged model on
its RK4 half-step grid, the fast model once per carrier period, the log on
every row as ``temperature_c``), so it drives the gyro's temperature
coefficients (``GyroParameters.temperature_terms``).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pandas as pd

from cvgnav import validate
from cvgnav.errors import InputError

MAX_DURATION = 1e7
"""Longest ramp accepted, s (the simulator's longest run)."""


@dataclass(frozen=True)
class TemperatureProfile:
    """Resonator temperature over a run, degC.

    Parameters
    ----------
    kind : {"constant", "ramp", "sine", "table"}
        ``constant``: ``values = (T,)``; ``ramp``: ``(T_start, T_end)`` reached
        at ``seconds`` (the end of the run when None) and held after;
        ``sine``: ``(mean, amplitude, period)``; ``table``: ``times`` and
        ``values`` interpolated linearly, the end values held outside.
    values : tuple of float
        See ``kind``.
    seconds : float, optional
        Ramp length, s.
    times : tuple of float
        Table times, s (``table`` only).
    source : str
        The specification, for the record.
    """

    kind: str
    values: tuple[float, ...]
    seconds: float | None = None
    times: tuple[float, ...] = ()
    source: str = ""

    def over(self, duration: float) -> "TemperatureProfile":
        """The profile with a ramp's length set to the run's, when it was left open.

        Parameters
        ----------
        duration : float
            Length of the run, s.

        Returns
        -------
        TemperatureProfile
        """
        if self.kind == "ramp" and self.seconds is None:
            return TemperatureProfile(self.kind, self.values, float(duration), source=self.source)
        return self

    def temperature(self, t: np.ndarray) -> np.ndarray:
        """Temperature at times t, degC.

        Parameters
        ----------
        t : ndarray
            Times, s.

        Returns
        -------
        ndarray, same shape as ``t``
        """
        t = np.asarray(t, dtype=float)
        v = self.values
        if self.kind == "constant":
            return np.full(t.shape, v[0])
        if self.kind == "ramp":
            length = self.seconds if self.seconds else 1.0
            return v[0] + (v[1] - v[0]) * np.clip(t / length, 0.0, 1.0)
        if self.kind == "sine":
            return v[0] + v[1] * np.sin(2 * math.pi * t / v[2])
        return np.interp(t, self.times, v)

    def extremes(self, grid) -> tuple[float, float]:
        """Lowest and highest temperature at the sample times of a grid, evaluated in blocks, degC.

        Parameters
        ----------
        grid : cvgnav.averaged.SampleGrid
            The sample times (``n`` and ``times(i0, i1)``).

        Returns
        -------
        (low, high) : tuple of float
        """
        low, high = math.inf, -math.inf
        for i0 in range(0, grid.n, 1 << 20):
            temp = self.temperature(grid.times(i0, min(i0 + (1 << 20), grid.n)))
            low, high = min(low, float(temp.min())), max(high, float(temp.max()))
        return low, high

    def describe(self) -> str:
        """The profile as it was given, for the settings record.

        Returns
        -------
        str
        """
        return self.source or f"{self.kind}:{','.join(f'{x:g}' for x in self.values)}"


def parse_temperature(spec: str) -> TemperatureProfile:
    """Parse a temperature profile of the command line (``--temperature``).

    Parameters
    ----------
    spec : str
        ``constant:T``, ``ramp:T_START,T_END`` (over the run) or
        ``ramp:T_START,T_END@SECONDS``, ``sine:MEAN,AMPLITUDE,PERIOD`` (degC
        and s), or the path of a CSV table with ``time_s`` and ``temperature_c``.

    Returns
    -------
    TemperatureProfile
    """
    kind, sep, rest = spec.partition(":")
    body, at, seconds = rest.partition("@")
    expected = {"constant": 1, "ramp": 2, "sine": 3}
    if sep and kind in expected:
        try:
            values = tuple(validate.finite("temperature", v, low=-1e4, high=1e4) for v in body.split(","))
            length = validate.finite("ramp length", seconds, low=1e-9, high=MAX_DURATION) if at else None
        except InputError as exc:
            raise InputError(f"bad temperature profile {spec!r}: {exc}") from None
        if len(values) != expected[kind] or (at and kind != "ramp"):
            forms = {"constant": "constant:T", "ramp": "ramp:T_START,T_END[@SECONDS]", "sine": "sine:MEAN,AMP,PERIOD"}
            raise InputError(f"bad temperature profile {spec!r}: expected {forms[kind]}")
        if kind == "sine" and not values[2] > 0:
            raise InputError(f"bad temperature profile {spec!r}: the period must be positive")
        return TemperatureProfile(kind, values, length, source=spec)
    path = Path(spec)
    if path.suffix.lower() == ".csv" or path.exists():
        return _temperature_table(path)
    raise InputError(
        f"bad temperature profile {spec!r}: expected constant:T, ramp:T_START,T_END[@SECONDS], "
        "sine:MEAN,AMPLITUDE,PERIOD or a CSV table (time_s, temperature_c)"
    )


def _temperature_table(path: Path) -> TemperatureProfile:
    try:
        frame = pd.read_csv(path)
    except FileNotFoundError:
        raise InputError(f"{path}: temperature table not found") from None
    except (OSError, pd.errors.ParserError, pd.errors.EmptyDataError, UnicodeDecodeError) as exc:
        raise InputError(f"{path}: cannot read temperature table: {str(exc).splitlines()[0]}") from None
    for name in ("time_s", "temperature_c"):
        if name not in frame.columns:
            raise InputError(f"{path}: temperature table has no column {name!r}")
        values = pd.to_numeric(frame[name], errors="coerce").to_numpy(dtype=float)
        bad = ~(np.isfinite(values) & (np.abs(values) <= 1e9))
        if bad.any():
            raise InputError(f"{path}: row {int(np.argmax(bad)) + 1}: column {name!r} is not a finite number")
    t = frame["time_s"].to_numpy(dtype=float)
    if t.size < 2 or not np.all(np.diff(t) > 0):
        raise InputError(f"{path}: a temperature table needs at least two rows with strictly increasing time_s")
    return TemperatureProfile(
        "table", tuple(frame["temperature_c"].to_numpy(dtype=float)), times=tuple(t), source=str(path)
    )
