"""Turntable rate profiles and reference segments.

A profile gives the case rate Omega(t) (rad/s) and the exact case angle
alpha(t) = integral of Omega from 0 to t (rad), both vectorised over time.
The simulators use the exact angle for the k*Omega term, so rate steps cost
no integration error.

Reference segments are the stretches of a run during which the turntable
angle is written to the log (``table_angle_deg``).
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pandas as pd
from scipy.interpolate import PchipInterpolator

from cvgnav.errors import InputError
from cvgnav.units import DEG


class Profile:
    """A turntable profile: ``rate(t)`` in rad/s and ``angle(t)`` in rad, t in s."""

    def rate(self, t: np.ndarray) -> np.ndarray:  # pragma: no cover - interface
        raise NotImplementedError

    def angle(self, t: np.ndarray) -> np.ndarray:  # pragma: no cover - interface
        raise NotImplementedError

    def acceleration(self, t: np.ndarray) -> np.ndarray:
        """Angular acceleration, rad/s^2 (numerical unless a profile knows better)."""
        t = np.asarray(t, dtype=float)
        h = 1e-4
        return (self.rate(t + h) - self.rate(t - h)) / (2 * h)

    def describe(self) -> str:  # pragma: no cover - interface
        raise NotImplementedError


@dataclass(frozen=True)
class ConstantRate(Profile):
    """Constant rate Omega, rad/s."""

    rate_value: float

    def rate(self, t):
        return np.full_like(np.asarray(t, dtype=float), self.rate_value)

    def angle(self, t):
        return self.rate_value * np.asarray(t, dtype=float)

    def acceleration(self, t):
        return np.zeros_like(np.asarray(t, dtype=float))

    def describe(self) -> str:
        return f"constant:{self.rate_value / DEG:g}"


@dataclass(frozen=True)
class RateSteps(Profile):
    """Rates held in turn for ``step_duration`` s each; the last one is held to the end."""

    rates: tuple[float, ...]
    step_duration: float

    def __post_init__(self):
        if not self.rates:
            raise InputError("steps profile needs at least one rate")
        if not self.step_duration > 0:
            raise InputError(f"steps profile: step duration must be positive, got {self.step_duration}")

    def _index(self, t):
        idx = np.floor(np.asarray(t, dtype=float) / self.step_duration).astype(np.int64)
        return np.clip(idx, 0, len(self.rates) - 1)

    def rate(self, t):
        return np.asarray(self.rates, dtype=float)[self._index(t)]

    def angle(self, t):
        t = np.asarray(t, dtype=float)
        rates = np.asarray(self.rates, dtype=float)
        starts = np.concatenate([[0.0], np.cumsum(rates[:-1] * self.step_duration)])
        idx = self._index(t)
        return starts[idx] + rates[idx] * (t - idx * self.step_duration)

    def acceleration(self, t):
        return np.zeros_like(np.asarray(t, dtype=float))

    def describe(self) -> str:
        return "steps:" + ",".join(f"{r / DEG:g}" for r in self.rates) + f"@{self.step_duration:g}"


@dataclass(frozen=True)
class SineRate(Profile):
    """Omega(t) = mean + amplitude * sin(2 pi t / period), rad/s."""

    mean: float
    amplitude: float
    period: float

    def __post_init__(self):
        if not self.period > 0:
            raise InputError(f"sine profile: period must be positive, got {self.period}")

    def rate(self, t):
        t = np.asarray(t, dtype=float)
        return self.mean + self.amplitude * np.sin(2 * np.pi * t / self.period)

    def angle(self, t):
        t = np.asarray(t, dtype=float)
        w = 2 * np.pi / self.period
        return self.mean * t + self.amplitude * (1.0 - np.cos(w * t)) / w

    def acceleration(self, t):
        t = np.asarray(t, dtype=float)
        w = 2 * np.pi / self.period
        return self.amplitude * w * np.cos(w * t)

    def describe(self) -> str:
        return f"sine:{self.mean / DEG:g},{self.amplitude / DEG:g},{self.period:g}"


@dataclass(frozen=True, eq=False)
class TabulatedProfile(Profile):
    """A user-supplied table of rate (linear between points) or angle (PCHIP).

    Outside the table the first or last rate is held.
    """

    times: np.ndarray
    values: np.ndarray
    kind: str  # "rate" or "angle"
    source: str = "table"

    def __post_init__(self):
        t = np.asarray(self.times, dtype=float)
        if t.size < 2:
            raise InputError(f"{self.source}: a profile table needs at least two rows")
        if not np.all(np.diff(t) > 0):
            row = int(np.argmax(~(np.diff(t) > 0))) + 2
            raise InputError(f"{self.source}: row {row}: time_s must be strictly increasing")
        if self.kind == "angle":
            object.__setattr__(self, "_spline", PchipInterpolator(t, np.asarray(self.values, float)))
        else:
            v = np.asarray(self.values, dtype=float)
            cum = np.concatenate([[0.0], np.cumsum(0.5 * (v[1:] + v[:-1]) * np.diff(t))])
            object.__setattr__(self, "_cum", cum)

    def rate(self, t):
        t = np.asarray(t, dtype=float)
        if self.kind == "angle":
            tc = np.clip(t, self.times[0], self.times[-1])
            return self._spline.derivative()(tc)
        return np.interp(t, self.times, self.values)

    def angle(self, t):
        t = np.asarray(t, dtype=float)
        t0, t1 = self.times[0], self.times[-1]
        if self.kind == "angle":
            tc = np.clip(t, t0, t1)
            base = self._spline(tc) - self._spline(t0)
            r0, r1 = self.rate(np.array([t0, t1]))
            return base + np.where(t < t0, (t - t0) * r0, 0.0) + np.where(t > t1, (t - t1) * r1, 0.0)
        v = np.asarray(self.values, dtype=float)
        tc = np.clip(t, t0, t1)
        idx = np.clip(np.searchsorted(self.times, tc, side="right") - 1, 0, len(v) - 2)
        dt = tc - self.times[idx]
        slope = (v[idx + 1] - v[idx]) / (self.times[idx + 1] - self.times[idx])
        inside = self._cum[idx] + v[idx] * dt + 0.5 * slope * dt * dt
        return inside + np.where(t < t0, (t - t0) * v[0], 0.0) + np.where(t > t1, (t - t1) * v[-1], 0.0)

    def describe(self) -> str:
        return f"{self.source} ({self.kind} table, {len(self.times)} rows)"

    @classmethod
    def from_csv(cls, path: str | Path) -> "TabulatedProfile":
        """Read ``time_s`` and either ``rate_deg_s`` or ``angle_deg`` from a CSV file."""
        path = Path(path)
        try:
            frame = pd.read_csv(path)
        except FileNotFoundError:
            raise InputError(f"{path}: profile table not found") from None
        except (OSError, pd.errors.ParserError, pd.errors.EmptyDataError, UnicodeDecodeError) as exc:
            raise InputError(f"{path}: cannot read profile table: {str(exc).splitlines()[0]}") from None
        if "time_s" not in frame.columns:
            raise InputError(f"{path}: profile table has no column 'time_s'")
        if "rate_deg_s" in frame.columns:
            kind, column = "rate", "rate_deg_s"
        elif "angle_deg" in frame.columns:
            kind, column = "angle", "angle_deg"
        else:
            raise InputError(f"{path}: profile table needs a column 'rate_deg_s' or 'angle_deg'")
        for name in ("time_s", column):
            values = pd.to_numeric(frame[name], errors="coerce")
            bad = ~np.isfinite(values.to_numpy(dtype=float))
            if bad.any():
                row = int(np.argmax(bad)) + 1
                raise InputError(f"{path}: row {row}: column '{name}' is not a finite number")
        return cls(
            times=frame["time_s"].to_numpy(dtype=float),
            values=frame[column].to_numpy(dtype=float) * DEG,
            kind=kind,
            source=str(path),
        )


def parse_profile(spec: str) -> Profile:
    """Parse a profile specification of the command line.

    Parameters
    ----------
    spec : str
        ``constant:RATE``, ``steps:R1,R2,...@SECONDS``,
        ``sine:MEAN,AMPLITUDE,PERIOD`` (deg/s and s), or the path of a CSV
        table with ``time_s`` and ``rate_deg_s`` or ``angle_deg``.
    """
    kind, sep, rest = spec.partition(":")
    try:
        if sep and kind == "constant":
            return ConstantRate(float(rest) * DEG)
        if sep and kind == "steps":
            rates, at, seconds = rest.partition("@")
            if not at:
                raise ValueError("missing '@SECONDS'")
            return RateSteps(tuple(float(r) * DEG for r in rates.split(",")), float(seconds))
        if sep and kind == "sine":
            parts = [float(p) for p in rest.split(",")]
            if len(parts) != 3:
                raise ValueError("expected MEAN,AMPLITUDE,PERIOD")
            return SineRate(parts[0] * DEG, parts[1] * DEG, parts[2])
    except ValueError as exc:
        if isinstance(exc, InputError):
            raise
        raise InputError(f"bad profile {spec!r}: {exc}") from None
    path = Path(spec)
    if path.suffix.lower() == ".csv" or path.exists():
        return TabulatedProfile.from_csv(path)
    raise InputError(
        f"bad profile {spec!r}: expected constant:RATE, steps:R1,R2,...@SECONDS, "
        "sine:MEAN,AMPLITUDE,PERIOD or a CSV table"
    )


@dataclass(frozen=True)
class ReferenceSegments:
    """Time intervals [start, end] (s) during which the table angle is logged.

    ``None`` for ``intervals`` means the whole run.
    """

    intervals: tuple[tuple[float, float], ...] | None = None

    def mask(self, t: np.ndarray) -> np.ndarray:
        """Boolean mask of the samples inside a reference segment."""
        t = np.asarray(t, dtype=float)
        if self.intervals is None:
            return np.ones(t.shape, dtype=bool)
        inside = np.zeros(t.shape, dtype=bool)
        for start, end in self.intervals:
            inside |= (t >= start) & (t <= end)
        return inside

    def describe(self) -> str:
        if self.intervals is None:
            return "all"
        if not self.intervals:
            return "none"
        return ",".join(f"{a:g}-{b:g}" for a, b in self.intervals)

    @classmethod
    def parse(cls, spec: str) -> "ReferenceSegments":
        """Parse ``all``, ``none`` or ``START-END[,START-END...]`` (seconds)."""
        spec = spec.strip()
        if spec == "all":
            return cls(None)
        if spec == "none":
            return cls(())
        intervals = []
        for part in spec.split(","):
            start, sep, end = part.partition("-")
            try:
                a, b = float(start), float(end)
            except ValueError:
                a = b = float("nan")
            if not sep or not (np.isfinite(a) and np.isfinite(b)) or b < a:
                raise InputError(f"bad reference segment {part!r}: expected START-END in seconds with START <= END")
            intervals.append((a, b))
        return cls(tuple(intervals))
