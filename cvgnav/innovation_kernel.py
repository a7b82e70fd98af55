"""The consistency test's per-chunk pass over the rows, compiled (issue 13: a 24-hour stream's writer thread).

:class:`cvgnav.innovations.InnovationMonitor` needs, of each chunk, the
normalised innovations nu = y / sqrt(S) of the updates (the rows where nu is
finite) and the time, table angle, gyro angle and lock-in flag of those rows;
numpy makes them in a dozen passes (a division, a square root, a mask, five
gathers, two squares). :func:`updates` makes them in one loop without the
GIL, the same IEEE operations on the same values, so every sum taken of them
afterwards (numpy's, in numpy's order) is the number it was.
:func:`square_sum` is ``numpy.nansum(nu * nu)`` over all rows, the same way.

:class:`UpdateRows` keeps a stream's updates in two buffers that the gather
writes into (the last ``lags`` nu before the chunk's; the rows of the windows
not yet complete before the chunk's), so no chunk is concatenated or
allocated again. :func:`lag_sums` adds the lagged products sum_i nu_{i-k}
nu_i of the chunk for every lag in one pass, in the order of
``numpy.einsum("i,i->", a, b)`` for each (blocks of :data:`EINSUM_BLOCK`
products, each summed in two lanes with the products of a group of eight
nested, NumPy's baseline SIMD loop), so each sum is einsum's to the bit
(``tests/test_innovation_kernel.py``) at a third of its cost: einsum's loop
waits on one addition after another, this one adds the lags side by side.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

__all__ = ["updates", "square_sum", "lag_sums", "UpdateRows", "EINSUM_BLOCK"]

EINSUM_BLOCK = 8192
"""Products einsum sums at a time (NumPy's iterator buffer), each block's sum added to the running one."""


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


BLOCK = 256
"""Rows whose nu :func:`_gather_into` makes at a time, in one vectorised loop, before it keeps the finite ones."""


@njit(cache=True, nogil=True, error_model="numpy")  # y / 0 is inf, as in numpy
def _gather_into(innovation, variance, time, table, gyro, lock, head, nu, at, rows, column, window):  # pragma: no cover
    """:func:`_gather` writing nu to ``nu[at:]`` and nu^2, time, table, gyro, flag to ``rows[:, column:]``.

    nu = y / sqrt(S) without the test of S: a negative or NaN S gives NaN either way (not an update).
    With ``window`` > 0, time, table and gyro only at the first and last row of each window of that many
    (counted from ``rows[:, 0]``): all a window's row needs of them (:func:`cvgnav.innovations._windows_of`).
    """
    m = 0
    early = 0
    n = innovation.shape[0]
    block = np.empty(BLOCK)
    place = column % window if window > 0 else 0  # the next update's place in its window
    for b0 in range(0, n, BLOCK):
        size = min(n, b0 + BLOCK) - b0
        y, s = innovation[b0 : b0 + size], variance[b0 : b0 + size]
        for k in range(size):
            block[k] = y[k] / np.sqrt(s[k])
        for k in range(size):
            value = block[k]
            if math.isfinite(value):
                i = b0 + k
                if i < head:
                    early += 1
                nu[at + m] = value
                rows[0, column + m] = value * value
                if window == 0 or place == 0 or place == window - 1:
                    rows[1, column + m] = time[i]
                    rows[2, column + m] = table[i]
                    rows[3, column + m] = gyro[i]
                rows[4, column + m] = 1.0 if lock[i] else 0.0
                m += 1
                place += 1
                if place == window:
                    place = 0
    return m, early


@njit(cache=True, nogil=True)
def _lag_sums(joined, start, lags, out):  # pragma: no cover (compiled)
    size = joined.shape[0]
    n = size - start
    reverse = joined[::-1].copy()  # reverse[size - i + k] = joined[i - 1 - k]: the lags side by side
    acc0 = np.empty(lags)
    acc1 = np.empty(lags)
    total = np.zeros(lags)
    for s in range(0, n, EINSUM_BLOCK):
        e = min(n, s + EINSUM_BLOCK)
        acc0[:] = 0.0
        acc1[:] = 0.0
        j = s
        while e - j >= 8:  # einsum's unrolled loop: two lanes, four products nested in each
            i = start + j
            b0, b1, b2, b3 = joined[i], joined[i + 1], joined[i + 2], joined[i + 3]
            b4, b5, b6, b7 = joined[i + 4], joined[i + 5], joined[i + 6], joined[i + 7]
            w = reverse[size - i - 7 : size - i + lags]  # w[7 - d + k] = joined[i + d - 1 - k]
            for k in range(lags):
                acc0[k] = w[7 + k] * b0 + (w[5 + k] * b2 + (w[3 + k] * b4 + (w[1 + k] * b6 + acc0[k])))
                acc1[k] = w[6 + k] * b1 + (w[4 + k] * b3 + (w[2 + k] * b5 + (w[k] * b7 + acc1[k])))
            j += 8
        while j < e:  # its tail: pairs, the missing one a zero
            i = start + j
            for k in range(lags):
                acc0[k] = joined[i - 1 - k] * joined[i] + acc0[k]
                acc1[k] = (joined[i - k] * joined[i + 1] if j + 1 < e else 0.0) + acc1[k]
            j += 2
        for k in range(lags):
            total[k] = total[k] + (acc0[k] + acc1[k])
    for k in range(lags):
        out[k] += total[k]


def lag_sums(joined: np.ndarray, start: int, lags: int, out: np.ndarray) -> None:
    """Add ``einsum("i,i->", joined[start - k : -k], joined[start:])`` to ``out[k - 1]`` for k = 1 .. ``lags``.

    Parameters
    ----------
    joined : ndarray, shape (N,)
        The previous updates' last nu (``start`` of them), then the chunk's.
    start : int
        Where the chunk's begin; at least ``lags`` (every lag has a partner from there on).
    lags : int
        L.
    out : ndarray, shape (L,)
        The running sums, added to in place.

    Notes
    -----
    Each sum is einsum's to the bit: the same products, summed in the same
    order (the module notes); a float64 ``joined`` taken as it is.
    """
    if start < lags:
        raise ValueError(f"lag_sums: {start} values before the chunk, {lags} lags")
    if lags and joined.shape[0] > start:
        _lag_sums(_floats(joined), int(start), int(lags), out)


class UpdateRows:
    """A stream's updates, gathered into two buffers kept from chunk to chunk (:class:`InnovationMonitor`'s rows).

    Parameters
    ----------
    lags : int
        How many of the last nu to keep before the next chunk's (its lagged products).

    Notes
    -----
    ``_nu[lags - tail : lags]`` holds the last nu of the chunks before, the
    chunk's follow; ``_rows[:, :pending]`` the nu^2, time, table angle, gyro
    angle and lock-in flag of the updates not yet in a complete window, the
    chunk's follow. Both grow (doubling) when a chunk does not fit.
    """

    def __init__(self, lags: int):
        self.lags = lags
        self._nu = np.empty(lags)
        self._rows = np.empty((5, 0))
        self._tail = self._pending = self._new = 0

    def take(
        self,
        innovation: np.ndarray,
        innovation_variance: np.ndarray,
        time: np.ndarray,
        table_angle: np.ndarray,
        gyro_angle: np.ndarray,
        lock_in: np.ndarray,
        head: int = 0,
        window: int = 0,
    ) -> int:
        """Gather a chunk's updates after the rows kept (:func:`updates`'s values).

        Parameters
        ----------
        innovation, innovation_variance, time, table_angle, gyro_angle, lock_in : ndarray, shape (n,)
            As for :func:`updates`.
        head : int
            Count the updates among the first ``head`` rows too.
        window : int
            The windows' size once fixed (0: not yet): the time, table and gyro rows then hold the
            values of each window's first and last update only (what its row takes), the pending
            rows starting a window.

        Returns
        -------
        int
            How many of the chunk's updates are among its first ``head`` rows.
        """
        n = np.shape(innovation)[0]
        if self._nu.shape[0] < self.lags + n:
            grown = np.empty(self.lags + max(n, 2 * (self._nu.shape[0] - self.lags)))
            grown[: self.lags] = self._nu[: self.lags]
            self._nu = grown
        if self._rows.shape[1] < self._pending + n:
            grown = np.empty((5, max(self._pending + n, 2 * self._rows.shape[1])))
            grown[:, : self._pending] = self._rows[:, : self._pending]
            self._rows = grown
        lock = np.ascontiguousarray(lock_in)
        floats = (_floats(a) for a in (innovation, innovation_variance, time, table_angle, gyro_angle))
        self._new, early = _gather_into(*floats, lock, int(head), self._nu, self.lags, self._rows, self._pending,
                                        int(window))  # fmt: skip
        return int(early)

    @property
    def nu(self) -> np.ndarray:
        """The chunk's nu, shape (m,) (a view)."""
        return self._nu[self.lags : self.lags + self._new]

    @property
    def squares(self) -> np.ndarray:
        """The chunk's nu^2, shape (m,) (a view)."""
        return self._rows[0, self._pending : self._pending + self._new]

    @property
    def tail(self) -> np.ndarray:
        """The last nu of the chunks before this one (at most ``lags``; a view)."""
        return self._nu[self.lags - self._tail : self.lags]

    def add_lag_sums(self, out: np.ndarray) -> None:
        """Add the chunk's lagged products to ``out[k - 1]``, k = 1 .. ``lags``, as einsum sums them.

        Parameters
        ----------
        out : ndarray, shape (lags,)
            The running sums; lag k takes ``einsum(joined[first - k : -k], joined[first:])``,
            first = max(tail, k), joined the tail then the chunk's nu.
        """
        joined = self._nu[self.lags - self._tail : self.lags + self._new]
        shared = min(self._tail, self.lags)  # these lags start at the chunk's first update
        lag_sums(joined, self._tail, shared, out[:shared])
        for k in range(shared + 1, self.lags + 1):  # a run's first updates: a shorter sum per lag
            if k < joined.size:
                out[k - 1] += float(np.einsum("i,i->", joined[: joined.size - k], joined[k:]))

    def commit(self) -> None:
        """Keep the chunk's rows as pending and its last nu as the tail (after :meth:`add_lag_sums`)."""
        joined = self._nu[self.lags - self._tail : self.lags + self._new]
        last = joined[-self.lags :].copy() if self.lags else joined[:0]
        self._nu[self.lags - last.size : self.lags] = last
        self._tail = last.size
        self._pending += self._new
        self._new = 0

    def pending(self) -> dict[str, np.ndarray]:
        """The rows not yet in a complete window: ``nis``, ``time``, ``table``, ``gyro``, ``lock`` (views).

        Returns
        -------
        dict of str to ndarray
            Each of shape (pending,); taken with a ``window``, time, table and gyro only where a window begins or ends.
        """
        return dict(zip(("nis", "time", "table", "gyro", "lock"), self._rows[:, : self._pending], strict=True))

    def drop(self, count: int) -> None:
        """Forget the first ``count`` pending rows (taken into complete windows).

        Parameters
        ----------
        count : int
            At most the rows pending.
        """
        rest = self._pending - count
        self._rows[:, :rest] = self._rows[:, count : self._pending].copy()
        self._pending = rest
