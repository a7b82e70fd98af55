"""The consistency test's per-chunk pass over the rows, compiled (issue 13: a 24-hour stream's writer thread).

:class:`cvgnav.innovations.InnovationMonitor` needs, of each chunk, the
normalised innovations nu = y / sqrt(S) of the updates (the rows where nu is
finite) and the time, table angle, gyro angle and lock-in flag of those rows;
numpy makes them in a dozen passes (a division, a square root, a mask, five
gathers, two squares). :func:`updates` makes them in one loop without the
GIL, the same IEEE operations on the same values, so every sum taken of them
afterwards (numpy's, in numpy's order) is the number it was.
:func:`square_sum` is ``numpy.nansum(nu * nu)`` over all rows, the same way.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

__all__ = ["updates", "square_sum"]


@njit(cache=True, nogil=True, error_model="numpy")  # y / 0 is inf, as in numpy
def _gather(innovation, variance, time, table, gyro, lock, head, out):  # pragma: no cover (compiled)
    m = 0
    early = 0
    for i in range(innovation.shape[0]):
        nu = innovation[i] / math.sqrt(variance[i]) if variance[i] >= 0.0 else math.nan
        if math.isfinite(nu):
            if i < head:
                early += 1
            out[0, m] = nu
            out[1, m] = nu * nu
            out[2, m] = time[i]
            out[3, m] = table[i]
            out[4, m] = gyro[i]
            out[5, m] = lock[i]
            m += 1
    return m, early


@njit(cache=True, nogil=True, error_model="numpy")  # y / 0 is inf, as in numpy
def _squares(innovation, variance, out):  # pragma: no cover (compiled)
    for i in range(innovation.shape[0]):
        nu = innovation[i] / math.sqrt(variance[i]) if variance[i] >= 0.0 else math.nan
        square = nu * nu
        out[i] = 0.0 if math.isnan(square) else square


def _floats(a) -> np.ndarray:
    return np.ascontiguousarray(a, dtype=float)


def updates(
    innovation: np.ndarray,
    innovation_variance: np.ndarray,
    time: np.ndarray,
    table_angle: np.ndarray,
    gyro_angle: np.ndarray,
    lock_in: np.ndarray,
    head: int = 0,
) -> tuple[np.ndarray, int]:
    """The updates of a chunk: their nu, nu^2, time, table angle, gyro angle and lock-in flag, in one pass.

    Parameters
    ----------
    innovation, innovation_variance : ndarray, shape (n,)
        y and S, NaN where not updated.
    time, table_angle, gyro_angle : ndarray, shape (n,)
        The rows' time (s) and angles (rad).
    lock_in : ndarray of bool, shape (n,)
        The lock-in flag (taken as floats).
    head : int
        Count the updates among the first ``head`` rows too.

    Returns
    -------
    rows : ndarray, shape (6, m)
        nu, nu^2, time, table, gyro and the flag (1.0 or 0.0) of the m updates, in row order:
        ``(y / sqrt(S))[keep]``, its square, ``time[keep]`` ... with keep where nu is finite.
    early : int
        How many of them are among the first ``head`` rows.
    """
    y, s = _floats(innovation), _floats(innovation_variance)
    out = np.empty((6, y.shape[0]))
    floats = (_floats(a) for a in (time, table_angle, gyro_angle, lock_in))
    m, early = _gather(y, s, *floats, int(head), out)
    return out[:, :m], int(early)


def square_sum(innovation: np.ndarray, innovation_variance: np.ndarray) -> float:
    """``float(numpy.nansum(nu * nu))`` with nu = y / sqrt(S): the squares made in one pass, summed by numpy.

    Parameters
    ----------
    innovation, innovation_variance : ndarray, shape (n,)
        y and S, NaN where not updated.

    Returns
    -------
    float
    """
    y = _floats(innovation)
    out = np.empty(y.shape[0])
    _squares(y, _floats(innovation_variance), out)
    return float(np.sum(out))
