"""Compiled passes of the log repairer (:mod:`cvgnav.repair`): the same numbers, fewer passes (issue 13).

The repairer's block statistics sample every column's steps, and its
clean-block test needs the range of every column's steps. numpy builds a
temporary array for each operation; these passes build only their results.
Every number is the one numpy gives:

- a step reduced modulo P is ``d - P * rint(d / P)``: ``numpy.round`` with no
  decimals is ``rint``, ties to even;
- the arithmetic is the same IEEE operations in the same order (no fastmath);
- minima and maxima are only compared, never stored (the sign of a zero cannot matter).

The medians stay numpy's (its partition is vectorised). Both passes release
the GIL: the streamed reader runs them in its own thread.
"""

from __future__ import annotations

import numpy as np
from numba import njit

__all__ = ["sampled_steps", "step_ranges"]


@njit(cache=True, nogil=True)
def _reduce(d: float, period: float) -> float:
    return d - period * np.rint(d / period)


@njit(cache=True, nogil=True)
def sampled_steps(t: np.ndarray, x: np.ndarray, period: float, every: int) -> tuple[bool, np.ndarray, np.ndarray]:
    """The rates and step changes of :func:`cvgnav.repair_blocks._block_stats`, for a column without invalid samples.

    Parameters
    ----------
    t, x : numpy.ndarray
        Times (s, increasing) and angles (deg, finite), shape (n,), n >= 3.
    period : float
        The column's turn P, deg.
    every : int
        The stride of the sampled steps (steps 0, every, 2 every, ...).

    Returns
    -------
    finite : bool
        False when a rate is not finite (the arrays are then not filled: the caller uses numpy's path).
    v : numpy.ndarray
        ``abs(s) / dt[::every]``, s the steps ``x[1::every] - x[0:m:every]`` reduced modulo P (m = n - 1).
    dd : numpy.ndarray
        The reduced steps ``x[2::every] - x[1:m:every]`` less ``s`` (the changes of consecutive steps).
    """
    m = x.size - 1
    ns = (m + every - 1) // every  # len(x[1::every])
    nl = (m - 1 + every - 1) // every  # len(x[2::every])
    v, dd, finite = np.empty(ns), np.empty(nl), True
    for i in range(ns):
        j = i * every
        s = _reduce(x[j + 1] - x[j], period)
        v[i] = np.abs(s) / (t[j + 1] - t[j])
        finite &= np.isfinite(v[i])
        if i < nl:
            dd[i] = _reduce(x[j + 2] - x[j + 1], period) - s
    return finite, v, dd


@njit(cache=True, nogil=True)
def step_ranges(prior: np.ndarray, x: np.ndarray, limit: float) -> tuple[bool, float, float]:
    """Whether every value of ``concatenate([prior, x])`` is within +-limit, and the range of its steps.

    Parameters
    ----------
    prior, x : numpy.ndarray
        The carried samples and the window's, shapes (c,) and (w,).
    limit : float
        The largest magnitude allowed.

    Returns
    -------
    inside : bool
        Every value within +-limit (False for a NaN); the range is only meaningful when True.
    low, high : float
        The smallest and largest ``numpy.diff`` of the joined values (0.0, 0.0 with fewer than two).
    """
    c, n = prior.size, prior.size + x.size
    low, high, last = np.inf, -np.inf, 0.0
    for i in range(n):
        v = prior[i] if i < c else x[i - c]
        if not np.abs(v) <= limit:
            return False, 0.0, 0.0
        if i:
            d = v - last
            if d < low:
                low = d
            if d > high:
                high = d
        last = v
    if n < 2:
        return True, 0.0, 0.0
    return True, low, high
