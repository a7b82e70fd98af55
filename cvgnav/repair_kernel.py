"""Compiled passes of the log repairer (:mod:`cvgnav.repair`): the same numbers, fewer passes (issue 13).

The repairer's block statistics sample every column's steps: numpy builds
a temporary array for each operation, this pass builds only its results.
Every number is the one numpy gives:

- a step reduced modulo P is ``d - P * rint(d / P)``: ``numpy.round`` with no
  decimals is ``rint``, ties to even;
- the arithmetic is the same IEEE operations in the same order (no fastmath).

The medians stay numpy's (its partition is vectorised). The pass releases
the GIL: the streamed reader runs it in its own thread.
"""

from __future__ import annotations

import numpy as np
from numba import njit

__all__ = ["sampled_steps"]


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
