"""The repairer's block statistics and steps (:mod:`cvgnav.repair`, whose module notes are the rules).

The step bound's statistics of a block (:func:`_block_stats`), each angle
column's state from block to block (:class:`_Track`) and its steps with their
bound (:class:`_Steps`). The medians and step ranges of a column without an
invalid sample run compiled (:mod:`cvgnav.repair_kernel`), with the same numbers.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from functools import partial

import numpy as np

from cvgnav.columns import _within

RATE_FACTOR, MIN_STATS_STEPS, STATS_SAMPLES = 10.0, 10, 20_000
COMPILED = True
"""Whether :func:`_block_stats` samples the steps of a column without invalid samples compiled (the same numbers;
False: numpy's path for every column, what tests/test_repair_fast.py compares against)."""
ANGLE_LIMIT_DEG = 1e9
"""Largest angle accepted, deg (2.8 million turns; float spacing there is 1e-7 deg)."""


def median(a: np.ndarray) -> float:
    """``numpy.median`` of a 1-D float array, the same number, from one partition (numpy's path is 4-7x slower).

    Parameters
    ----------
    a : numpy.ndarray
        The values, shape (n,); with a NaN, numpy's own median (NaN).
    """
    n = a.size
    if n == 0 or np.isnan(a).any():
        return float(np.median(a))
    h = n // 2
    p = np.partition(a, h)  # p[h] in its sorted place, the h smaller ones before it
    return float(p[h]) if n % 2 else (float(p[:h].max()) + float(p[h])) / 2.0  # numpy: the mean of the two


def _median_finite(a: np.ndarray) -> float:
    """:func:`median` of finite values (no NaN test), shape (n,), n >= 1; ``a`` is partitioned in place."""
    h = a.size // 2
    a.partition(h)
    return float(a[h]) if a.size % 2 else (float(a[:h].max()) + float(a[h])) / 2.0


def _reduce(d: np.ndarray, period: float) -> np.ndarray:
    return d - period * np.round(d / period)


class _Stats:
    """R (deg/s), the typical step dt (s) and the noise per sample sigma (deg); dt and sigma found on first use."""

    __slots__ = ("rate", "_dt", "_sigma")

    def __init__(self, rate: float, dt, sigma):  # dt, sigma: a float, or a callable that gives it
        self.rate, self._dt, self._sigma = rate, dt, sigma

    @property
    def dt(self) -> float:
        if callable(self._dt):
            self._dt = self._dt()
        return self._dt

    @property
    def dt_known(self) -> float | None:
        """The typical step when already found, else None."""
        return None if callable(self._dt) else self._dt

    @property
    def sigma(self) -> float:
        if callable(self._sigma):
            self._sigma = self._sigma()
        return self._sigma


def _noise(dd: np.ndarray, memo: dict) -> float:
    """The noise per sample from the changes of consecutive steps (finite, (n,), n >= 1; overwritten), once (memo)."""
    if "sigma" not in memo:
        mdd = _median_finite(dd)
        memo["sigma"] = 1.4826 * _median_finite(np.abs(np.subtract(dd, mdd, out=dd), out=dd)) / math.sqrt(6.0)
    return memo["sigma"]


def _dt_median(t: np.ndarray, cache: dict) -> float:
    if "dt_median" not in cache:
        cache["dt_median"] = _median_finite(np.diff(t))
    return cache["dt_median"]


def _block_stats(t: np.ndarray, x: np.ndarray, period: float, cache: dict) -> _Stats | None:
    """R, the typical step and the noise of a column over kept rows, from the steps between valid neighbours."""
    inside = _within(x, ANGLE_LIMIT_DEG)
    if (
        COMPILED and inside and x.size - 1 >= MIN_STATS_STEPS
    ):  # the sampled steps compiled: the same numbers, fewer arrays
        from cvgnav.repair_kernel import sampled_steps  # numba: imported when a log is repaired

        finite, v, dd = sampled_steps(t, x, period, max(1, (x.size - 1) // STATS_SAMPLES))
        if finite:  # else a rate is infinite: numpy's path below (a median may be NaN there)
            med = _median_finite(v)
            rate = 2.0 * med + RATE_FACTOR * 1.4826 * _median_finite(np.abs(np.subtract(v, med, out=v), out=v))
            dt = cache["dt_median"] if "dt_median" in cache else partial(_dt_median, t, cache)  # found when needed
            return _Stats(rate, dt, partial(_noise, dd, {}))  # sigma too: only a gap needs it
    if inside:  # every step: the times' steps are every such column's
        if "dt" not in cache:
            cache["dt"] = np.diff(t)
        dt, m = cache["dt"], x.size - 1
        every = max(1, m // STATS_SAMPLES)  # a fixed, evenly spread subset: the same for every chunking
        s = _reduce(x[1::every] - x[0:m:every], period)  # the steps at 0, every, 2 every, ...
        later = _reduce(x[2::every] - x[1:m:every], period)  # and the ones after them
        dd = later - s[: later.size]
    else:
        ok = np.abs(x) <= ANGLE_LIMIT_DEG  # False for NaN
        pair = ok[:-1] & ok[1:]
        p, q = np.flatnonzero(pair), np.flatnonzero(pair[:-1] & pair[1:])  # steps, and two steps in a row
        dt, m = t[p + 1] - t[p], p.size
        every = max(1, m // STATS_SAMPLES)
        i, j = p[::every], q[::every]
        s = _reduce(x[i + 1] - x[i], period)
        dd = _reduce(x[j + 2] - x[j + 1], period) - _reduce(x[j + 1] - x[j], period)
    if m < MIN_STATS_STEPS:
        return None
    v = np.abs(s) / dt[::every]
    med = median(v)
    sigma = 1.4826 * median(np.abs(dd - median(dd))) / math.sqrt(6.0) if dd.size else 0.0
    rate = 2.0 * med + RATE_FACTOR * 1.4826 * median(np.abs(v - med))
    if dt is not cache.get("dt"):
        return _Stats(rate, median(dt), sigma)
    if "dt_median" not in cache:
        cache["dt_median"] = median(dt)
    return _Stats(rate, cache["dt_median"], sigma)


def _slope(t: np.ndarray, u: np.ndarray, sigma: float) -> tuple[float, float]:
    """Least-squares rate and its 1 sigma from samples with white noise sigma."""
    tc = t - t.mean()
    ss = float(np.dot(tc, tc))
    return float(np.dot(tc, u - u.mean()) / ss), sigma / math.sqrt(ss)


@dataclass
class _Track:
    """One angle column's state carried from block to block."""

    name: str
    period: float
    floor: tuple[float, float]  # rate deg/s, step deg
    scale: float  # of the motion against the gyro's: k for the pattern angle, else 1
    ctx: dict = field(default_factory=dict)  # the last valid samples: t, x (raw), k (kept index), row, turns, g
    stats: _Stats | None = None
    seen: bool = False
    wraps: int = 0
    decided: int = -1  # the file row up to which runs are decided
    ambiguous: str | None = None
    loose: int = 0
    low: float = math.inf
    high: float = -math.inf

    def bound(self, dt):
        if self.stats is None:
            return np.full(np.shape(dt), np.inf)
        out, floor = np.maximum(dt, self.stats.dt), self.floor[0] * dt  # in place: the same numbers, fewer arrays
        out *= self.stats.rate
        floor += self.floor[1]
        return np.maximum(out, floor, out=out)


class _Steps:
    """Steps between a column's samples: d, reduced (s); ``quiet``: no gap, none beyond the bound; the arrays lazily."""

    def __init__(self, track: _Track, t: np.ndarray, x: np.ndarray, k: np.ndarray, memo: dict):
        if "dt" not in memo:  # shared by the columns with the same samples
            memo["dt"] = np.diff(t)
            memo["dt_range"] = (float(memo["dt"].min()), float(memo["dt"].max())) if t.size > 1 else (0.0, 0.0)
        self.track, self.k, self.dt, P, self._bound, self._gap = track, k, memo["dt"], track.period, None, None
        with np.errstate(all="ignore"):
            self.d = np.diff(x)
            low, high = self.d_range = (float(self.d.min()), float(self.d.max())) if self.d.size else (0.0, 0.0)
            self.small = high <= 0.49 * P and low >= -0.49 * P  # d reduces to itself (but for the sign of a zero)
            self.s = self.d if self.small else _reduce(self.d, P)
        st, (f0, f1), (lo, hi) = track.stats, track.floor, memo["dt_range"]
        self.quiet = st is not None and st.rate >= 0 and f0 >= 0 and k.size and k[-1] - k[0] == k.size - 1
        if self.quiet:  # the same products as bound(), at the smallest and the largest dt
            low, high = max(st.rate * st.dt, f0 * lo + f1), max(st.rate * max(hi, st.dt), f0 * hi + f1)
            within = self.d_range[1] <= low and self.d_range[0] >= -low if self.small else _within(self.s, low)
            self.quiet = high < P / 4 and within

    @property
    def bound(self) -> np.ndarray:
        if self._bound is None:
            self._bound = self.track.bound(self.dt)
        return self._bound

    @property
    def gap(self) -> np.ndarray:  # across a NaN gap (k skips a kept row), or the bound a quarter turn
        if self._gap is None:
            with np.errstate(all="ignore"):
                self._gap = self.bound >= self.track.period / 4
            if self.k.size and self.k[-1] - self.k[0] != self.k.size - 1:  # k increases: it skips somewhere
                self._gap |= np.diff(self.k) != 1
        return self._gap


def step_ranges(prior: np.ndarray, x: np.ndarray, limit: float, scratch: list) -> tuple[bool, float, float]:
    """Whether every value of ``concatenate([prior, x])`` is within +-limit, and the extremes of its steps.

    Parameters
    ----------
    prior, x : numpy.ndarray
        The carried samples and the window's, float64, shapes (c,) and (w,).
    limit : float
        The largest magnitude allowed.
    scratch : list
        Holds a float64 buffer for the steps, reused from call to call (grown when short).

    Returns
    -------
    inside : bool
        Every value within +-limit (False for a NaN); the extremes are only computed when True.
    low, high : float
        The smallest and largest ``numpy.diff`` of the joined values (0.0, 0.0 with fewer than two).
    """
    if not (_within(prior, limit) and _within(x, limit)):
        return False, 0.0, 0.0
    if prior.size + x.size < 2:
        return True, 0.0, 0.0
    low, high = math.inf, -math.inf
    if prior.size and (prior.size > 1 or x.size):  # the carried steps and the one onto the window
        d = np.diff(np.concatenate((prior, x[:1])))
        low, high = float(d.min()), float(d.max())
    if x.size > 1:
        if not scratch or scratch[0].size < x.size - 1:
            scratch[:] = [np.empty(x.size - 1)]
        d = np.subtract(x[1:], x[:-1], out=scratch[0][: x.size - 1])
        low, high = min(low, float(d.min())), max(high, float(d.max()))
    return True, low, high
