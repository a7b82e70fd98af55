"""Turntable rate profiles and reference segments.

A profile gives the case rate Omega(t) (rad/s) and the exact case angle
alpha(t) = integral of Omega from 0 to t (rad), both vectorised over time.
The simulators use the exact angle for the k*Omega term, so rate steps cost
no integration error.

Reference segments are the stretches of a run during which the turntable
angle is written to the log (``table_angle_deg``).

Every value is range-checked where it enters (one line each): rates finite
and within :data:`MAX_RATE_DEG_S`, so that the angle stays finite for any
duration the simulator can hold; durations and periods finite, within
[:data:`MIN_PERIOD_S`, :data:`MAX_TIME_S`]; table times within
:data:`MAX_TIME_S`.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pandas as pd
from scipy.interpolate import PchipInterpolator

from cvgnav import validate
from cvgnav.errors import InputError
from cvgnav.units import DEG

MAX_RATE_DEG_S = 1e6
"""Largest |rate| of a profile, deg/s: 24 h at it is 8.6e10 deg, finite and resolved to 1e-5 deg."""
MIN_PERIOD_S = 1e-6
"""Shortest step duration or sine period, s."""
MAX_TIME_S = 1e12
"""Largest step duration, period or table time, s."""


def _rate(name: str, value: float) -> float:
    """A rate in rad/s checked in deg/s: finite, |rate| <= MAX_RATE_DEG_S."""
    return validate.finite(name, float(value) / DEG, low=-MAX_RATE_DEG_S, high=MAX_RATE_DEG_S) * DEG


def _duration(name: str, value: float) -> float:
    """A duration or period, s: finite, within [MIN_PERIOD_S, MAX_TIME_S]."""
    return validate.finite(name, value, low=MIN_PERIOD_S, high=MAX_TIME_S)


class Profile:
    """A turntable profile: ``rate(t)`` in rad/s and ``angle(t)`` in rad, t in s."""

    def rate(self, t: np.ndarray) -> np.ndarray:  # pragma: no cover - interface
        """Table (case) rate Omega(t), rad/s.

        Parameters
        ----------
        t : ndarray
            Times, s.
        """
        raise NotImplementedError

    def angle(self, t: np.ndarray) -> np.ndarray:  # pragma: no cover - interface
        """Case angle alpha(t), the integral of Omega from 0, rad.

        Parameters
        ----------
        t : ndarray
            Times, s.
        """
        raise NotImplementedError

    def acceleration(self, t: np.ndarray) -> np.ndarray:
        """Angular acceleration, rad/s^2 (numerical unless a profile knows better).

        Parameters
        ----------
        t : ndarray
            Times, s.
        """
        t = np.asarray(t, dtype=float)
        h = 1e-4
        return (self.rate(t + h) - self.rate(t - h)) / (2 * h)

    def describe(self) -> str:  # pragma: no cover - interface
        """The profile as the command line writes it."""
        raise NotImplementedError


@dataclass(frozen=True)
class ConstantRate(Profile):
    """Constant rate Omega, rad/s."""

    rate_value: float

    def __post_init__(self):
        _rate("constant profile: the rate (deg/s)", self.rate_value)

    def rate(self, t):
        """Omega(t), rad/s.

        Parameters
        ----------
        t : ndarray
            Times, s.
        """
        return np.full_like(np.asarray(t, dtype=float), self.rate_value)

    def angle(self, t):
        """alpha(t), rad.

        Parameters
        ----------
        t : ndarray
            Times, s.
        """
        return self.rate_value * np.asarray(t, dtype=float)

    def acceleration(self, t):
        """dOmega/dt, rad/s^2.

        Parameters
        ----------
        t : ndarray
            Times, s.
        """
        return np.zeros_like(np.asarray(t, dtype=float))

    def describe(self) -> str:
        """The profile as the command line writes it."""
        return f"constant:{self.rate_value / DEG:g}"


@dataclass(frozen=True)
class RateSteps(Profile):
    """Rates held in turn for ``step_duration`` s each; the last one is held to the end."""

    rates: tuple[float, ...]
    step_duration: float

    def __post_init__(self):
        if not self.rates:
            raise InputError("steps profile needs at least one rate")
        for i, rate in enumerate(self.rates, start=1):
            _rate(f"steps profile: rate {i} (deg/s)", rate)
        _duration("steps profile: the step duration (s)", self.step_duration)

    def _index(self, t):
        idx = np.floor(np.asarray(t, dtype=float) / self.step_duration).astype(np.int64)
        return np.clip(idx, 0, len(self.rates) - 1)

    def rate(self, t):
        """Omega(t), rad/s.

        Parameters
        ----------
        t : ndarray
            Times, s.
        """
        return np.asarray(self.rates, dtype=float)[self._index(t)]

    def angle(self, t):
        """alpha(t), rad.

        Parameters
        ----------
        t : ndarray
            Times, s.
        """
        t = np.asarray(t, dtype=float)
        rates = np.asarray(self.rates, dtype=float)
        starts = np.concatenate([[0.0], np.cumsum(rates[:-1] * self.step_duration)])
        idx = self._index(t)
        return starts[idx] + rates[idx] * (t - idx * self.step_duration)

    def acceleration(self, t):
        """dOmega/dt, rad/s^2.

        Parameters
        ----------
        t : ndarray
            Times, s.
        """
        return np.zeros_like(np.asarray(t, dtype=float))

    def describe(self) -> str:
        """The profile as the command line writes it."""
        return "steps:" + ",".join(f"{r / DEG:g}" for r in self.rates) + f"@{self.step_duration:g}"


@dataclass(frozen=True)
class SineRate(Profile):
    """Omega(t) = mean + amplitude * sin(2 pi t / period), rad/s."""

    mean: float
    amplitude: float
    period: float

    def __post_init__(self):
        _rate("sine profile: the mean rate (deg/s)", self.mean)
        _rate("sine profile: the amplitude (deg/s)", self.amplitude)
        _rate("sine profile: mean + amplitude (deg/s)", abs(self.mean) + abs(self.amplitude))
        _duration("sine profile: the period (s)", self.period)

    def rate(self, t):
        """Omega(t), rad/s.

        Parameters
        ----------
        t : ndarray
            Times, s.
        """
        t = np.asarray(t, dtype=float)
        return self.mean + self.amplitude * np.sin(2 * np.pi * t / self.period)

    def angle(self, t):
        """alpha(t), rad.

        Parameters
        ----------
        t : ndarray
            Times, s.
        """
        t = np.asarray(t, dtype=float)
        w = 2 * np.pi / self.period
        return self.mean * t + self.amplitude * (1.0 - np.cos(w * t)) / w

    def acceleration(self, t):
        """dOmega/dt, rad/s^2.

        Parameters
        ----------
        t : ndarray
            Times, s.
        """
        t = np.asarray(t, dtype=float)
        w = 2 * np.pi / self.period
        return self.amplitude * w * np.cos(w * t)

    def describe(self) -> str:
        """The profile as the command line writes it."""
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
        v = np.asarray(self.values, dtype=float)
        if t.size < 2 or v.shape != t.shape:
            raise InputError(f"{self.source}: a profile table needs at least two rows of time and value")
        bad_time, bad_value = ~(np.abs(t) <= MAX_TIME_S), ~np.isfinite(v)
        if bad_time.any():
            row = int(np.argmax(bad_time)) + 1
            raise InputError(f"{self.source}: row {row}: time_s must be finite, within +-{MAX_TIME_S:g} s")
        if bad_value.any():
            raise InputError(f"{self.source}: row {int(np.argmax(bad_value)) + 1}: the {self.kind} must be finite")
        if not np.all(np.diff(t) > 0):
            row = int(np.argmax(~(np.diff(t) > 0))) + 2
            raise InputError(f"{self.source}: row {row}: time_s must be strictly increasing")
        if self.kind == "angle":
            spline = PchipInterpolator(t, v)
            object.__setattr__(self, "_spline", spline)
            # the rate is the spline's derivative, a quadratic per interval: its extremes are at knots or vertices
            vertices = spline.derivative(2).roots(extrapolate=False)  # NaN where it is 0 on a whole interval
            rates = spline.derivative()(np.concatenate([t, vertices[np.isfinite(vertices)]]))
        else:
            cum = np.concatenate([[0.0], np.cumsum(0.5 * (v[1:] + v[:-1]) * np.diff(t))])
            object.__setattr__(self, "_cum", cum)
            rates = v
        fast = float(np.max(np.abs(rates))) / DEG
        if not fast <= MAX_RATE_DEG_S:
            raise InputError(f"{self.source}: the table's rate reaches {fast:g} deg/s; at most {MAX_RATE_DEG_S:g}")

    def rate(self, t):
        """Omega(t), rad/s.

        Parameters
        ----------
        t : ndarray
            Times, s.
        """
        t = np.asarray(t, dtype=float)
        if self.kind == "angle":
            tc = np.clip(t, self.times[0], self.times[-1])
            return self._spline.derivative()(tc)
        return np.interp(t, self.times, self.values)

    def angle(self, t):
        """alpha(t), rad.

        Parameters
        ----------
        t : ndarray
            Times, s.
        """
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
        """The profile as the command line writes it."""
        return f"{self.source} ({self.kind} table, {len(self.times)} rows)"

    @classmethod
    def from_csv(cls, path: str | Path) -> "TabulatedProfile":
        """Read ``time_s`` and either ``rate_deg_s`` or ``angle_deg`` from a CSV file.

        Parameters
        ----------
        path : str or Path
            The table.
        """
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
    if sep and kind in ("constant", "steps", "sine"):
        try:
            return _parse_inline(kind, rest)
        except ValueError as exc:  # an InputError too: say which profile
            raise InputError(f"bad profile {spec!r}: {exc}") from None
    path = Path(spec)
    if path.suffix.lower() == ".csv" or path.exists():
        return TabulatedProfile.from_csv(path)
    raise InputError(
        f"bad profile {spec!r}: expected constant:RATE, steps:R1,R2,...@SECONDS, "
        "sine:MEAN,AMPLITUDE,PERIOD or a CSV table"
    )


def _parse_inline(kind: str, rest: str) -> Profile:
    """``constant``, ``steps`` or ``sine`` from the text after the colon (deg/s and s)."""
    if kind == "constant":
        return ConstantRate(float(rest) * DEG)
    if kind == "steps":
        rates, at, seconds = rest.partition("@")
        if not at:
            raise ValueError("missing '@SECONDS'")
        return RateSteps(tuple(float(r) * DEG for r in rates.split(",")), float(seconds))
    parts = [float(p) for p in rest.split(",")]
    if len(parts) != 3:
        raise ValueError("expected MEAN,AMPLITUDE,PERIOD")
    return SineRate(parts[0] * DEG, parts[1] * DEG, parts[2])


@dataclass(frozen=True)
class ReferenceSegments:
    """Time intervals [start, end] (s) during which the table angle is logged.

    ``None`` for ``intervals`` means the whole run.
    """

    intervals: tuple[tuple[float, float], ...] | None = None

    def mask(self, t: np.ndarray) -> np.ndarray:
        """Boolean mask of the samples inside a reference segment.

        Parameters
        ----------
        t : ndarray
            Sample times, s.
        """
        t = np.asarray(t, dtype=float)
        if self.intervals is None:
            return np.ones(t.shape, dtype=bool)
        inside = np.zeros(t.shape, dtype=bool)
        for start, end in self.intervals:
            inside |= (t >= start) & (t <= end)
        return inside

    def describe(self) -> str:
        """The segments as the command line writes them."""
        if self.intervals is None:
            return "all"
        if not self.intervals:
            return "none"
        return ",".join(f"{a:g}-{b:g}" for a, b in self.intervals)

    @classmethod
    def parse(cls, spec: str) -> "ReferenceSegments":
        """Parse the command line's reference segments.

        Parameters
        ----------
        spec : str
            ``all``, ``none`` or ``START-END[,START-END...]`` (seconds).
        """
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
