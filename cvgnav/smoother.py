r"""Rauch-Tung-Striebel smoother over a kept filter run (offline), compiled.

The filter (:func:`cvgnav.ekf.run_filter` with ``keep_full=True``) keeps every
posterior, prior and transition matrix; the backward pass here turns them into
the smoothed estimate of every sample given the whole log:

.. math::

    C_k = P_k^+ F_{k+1}^T (P_{k+1}^-)^{-1},\quad
    x_k^s = x_k^+ + C_k (x_{k+1}^s - x_{k+1}^-),\quad
    P_k^s = P_k^+ + C_k (P_{k+1}^s - P_{k+1}^-) C_k^T

(Bar-Shalom, Li and Kirubarajan 2001, 8.6). The recursion is one compiled
loop (:func:`rts_backward`, numba) with its few n x n temporaries allocated
once; it reads only the posteriors, the priors and the transition matrices
(never Q), and solves with :math:`P_{k+1}^-` by an LU factorisation with
partial pivoting, the algorithm of ``numpy.linalg.solve``. The former python
loop stays as :func:`rts_reference`, the second implementation the tests
and ``benchmarks/bench_smoother.py`` compare it against.

:func:`rts_backward` also takes a chunk of a longer run with the smoothed
estimate and the prior of the sample after it, so the backward pass can run
chunk by chunk from the end of a log (:mod:`cvgnav.smoother_stream`) with
the whole log's numbers.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Protocol

import numpy as np
from numba import njit

from cvgnav.errors import InputError

__all__ = ["KeptRun", "SmoothedRun", "rts_smooth", "rts", "rts_backward", "rts_reference"]


class KeptRun(Protocol):
    """What the smoother reads of a filter run (a :class:`cvgnav.ekf.FilterRun` kept in full)."""

    x: np.ndarray
    P: np.ndarray | None
    x_prior: np.ndarray | None
    P_prior: np.ndarray | None
    F: np.ndarray | None


@dataclass(frozen=True, eq=False)
class SmoothedRun:
    """RTS-smoothed states, SI.

    Attributes
    ----------
    x : ndarray, shape (N, n)
        Smoothed states.
    P : ndarray, shape (N, n, n)
        Their covariances.
    """

    x: np.ndarray
    P: np.ndarray

    @property
    def variance(self) -> np.ndarray:
        """Diagonal of the smoothed covariances, shape (N, n)."""
        return np.einsum("nii->ni", self.P).copy()


def rts_smooth(run: KeptRun) -> SmoothedRun:
    """Rauch-Tung-Striebel smoother over a filter run kept with ``keep_full=True`` (module notes).

    Parameters
    ----------
    run : FilterRun
        A filter pass with its full covariances, priors and transition
        matrices (``keep_full=True``).

    Returns
    -------
    SmoothedRun

    Notes
    -----
    The model is linear in the state unless epsilon is estimated, so this is
    the exact smoother of the linearised model.
    """
    if run.P is None or run.P_prior is None or run.x_prior is None or run.F is None:
        raise InputError("rts_smooth needs a filter run with keep_full=True")
    return rts(run.x, run.P, run.x_prior, run.P_prior, run.F)


def _checked(xs, Ps, xp, Pp, Fs) -> list[np.ndarray]:
    arrays = [np.ascontiguousarray(a, dtype=float) for a in (xs, Ps, xp, Pp, Fs)]
    N, n = arrays[0].shape if arrays[0].ndim == 2 else (-1, -1)
    shapes = [(N, n), (N, n, n), (N, n), (N, n, n), (N, n, n)]
    if N < 0 or any(a.shape != s for a, s in zip(arrays, shapes, strict=True)):
        raise InputError(
            "the smoother needs x (N, n), P (N, n, n), x_prior (N, n), P_prior (N, n, n) and F (N, n, n), "
            f"got {', '.join(str(a.shape) for a in arrays)}"
        )
    return arrays


def rts(xs: np.ndarray, Ps: np.ndarray, xp: np.ndarray, Pp: np.ndarray, Fs: np.ndarray) -> SmoothedRun:
    """The RTS backward pass on arrays (module notes), compiled.

    Parameters
    ----------
    xs : ndarray, shape (N, n)
        Filtered (posterior) states.
    Ps : ndarray, shape (N, n, n)
        Their covariances.
    xp : ndarray, shape (N, n)
        Predicted (prior) states at each sample.
    Pp : ndarray, shape (N, n, n)
        Their covariances.
    Fs : ndarray, shape (N, n, n)
        Fs[k] maps the posterior at k - 1 to the prior at k (Fs[0] is not read).

    Returns
    -------
    SmoothedRun
    """
    xs, Ps, xp, Pp, Fs = _checked(xs, Ps, xp, Pp, Fs)
    x = np.empty_like(xs)
    P = np.empty_like(Ps)
    rts_backward(xs, Ps, xp, Pp, Fs, x, P)
    return SmoothedRun(x=x, P=P)


def rts_backward(
    xs: np.ndarray,
    Ps: np.ndarray,
    xp: np.ndarray,
    Pp: np.ndarray,
    Fs: np.ndarray,
    x_out: np.ndarray,
    P_out: np.ndarray,
    after: tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray] | None = None,
) -> None:
    """The RTS backward pass over a run or one chunk of it, into given arrays (module notes).

    Parameters
    ----------
    xs, Ps, xp, Pp, Fs : ndarray
        As for :func:`rts`, shapes (N, n), (N, n, n), (N, n), (N, n, n), (N, n, n).
    x_out : ndarray, shape (N, n)
        Filled with the smoothed states (may be ``xs`` itself: it is read before written).
    P_out : ndarray, shape (N, n, n)
        Filled with their covariances (may be ``Ps`` itself).
    after : (x_s, P_s, x_prior, P_prior, F), optional
        For a chunk followed by more samples: the smoothed state (n,) and
        covariance (n, n) of the next sample, its prior (n,), (n, n) and the
        transition matrix (n, n) into it. Without it the last sample is the
        end of the log (its smoothed estimate is its filtered one).
    """
    N, n = xs.shape
    if N == 0:
        return
    if after is None:
        x_out[N - 1] = xs[N - 1]
        P_out[N - 1] = Ps[N - 1]
        _rts_loop(xs, Ps, xp, Pp, Fs, x_out, P_out, N - 2, x_out[N - 1], P_out[N - 1], xp[N - 1], Pp[N - 1], Fs[N - 1])
        return
    x_next, P_next, xp_next, Pp_next, F_next = (np.ascontiguousarray(a, dtype=float) for a in after)
    _rts_loop(xs, Ps, xp, Pp, Fs, x_out, P_out, N - 1, x_next, P_next, xp_next, Pp_next, F_next)


@njit(cache=True)
def _lu_solve(A, B, lu, piv, X):
    """X = A^-1 B by LU with partial pivoting (row interchanges, as LAPACK's getrf/getrs)."""
    n = A.shape[0]
    m = B.shape[1]
    for i in range(n):
        for j in range(n):
            lu[i, j] = A[i, j]
        for j in range(m):
            X[i, j] = B[i, j]
    for c in range(n):
        p = c
        big = abs(lu[c, c])
        for r in range(c + 1, n):
            if abs(lu[r, c]) > big:
                big = abs(lu[r, c])
                p = r
        piv[c] = p
        if p != c:
            for j in range(n):
                lu[c, j], lu[p, j] = lu[p, j], lu[c, j]
            for j in range(m):
                X[c, j], X[p, j] = X[p, j], X[c, j]
        d = lu[c, c]
        for r in range(c + 1, n):
            f = lu[r, c] / d
            lu[r, c] = f
            for j in range(c + 1, n):
                lu[r, j] -= f * lu[c, j]
            for j in range(m):
                X[r, j] -= f * X[c, j]
    for j in range(m):
        for r in range(n - 1, -1, -1):
            s = X[r, j]
            for q in range(r + 1, n):
                s -= lu[r, q] * X[q, j]
            X[r, j] = s / lu[r, r]


@njit(cache=True)
def _workspace(n):
    """The temporaries of :func:`_rts_step` for n states, allocated once per pass."""
    return (
        np.empty((n, n)),  # A = F_{k+1} P_k^T
        np.empty((n, n)),  # (P_{k+1}^-)^T
        np.empty((n, n)),  # C_k^T = (P_{k+1}^-)^-T A
        np.empty((n, n)),  # LU factors
        np.empty(n, np.int64),  # pivots
        np.empty((n, n)),  # P_{k+1}^s - P_{k+1}^-
        np.empty((n, n)),  # C_k D
        np.empty(n),  # x_{k+1}^s - x_{k+1}^-
    )


@njit(cache=True, inline="always")
def _rts_step(xs, Ps, k, xn, Pn, xpn, Ppn, Fn, A, PpT, Ct, lu, piv, D, CD, dx):
    """One RTS step: (xn, Pn), the smoothed sample k + 1, become sample k's, in place (module notes).

    ``xs[k]``, ``Ps[k]`` are sample k's posterior; ``xpn``, ``Ppn`` and ``Fn``
    sample k + 1's prior and transition; the rest is :func:`_workspace`.
    """
    n = xs.shape[1]
    for i in range(n):
        for j in range(n):
            s = 0.0
            for m in range(n):
                s += Fn[i, m] * Ps[k, j, m]
            A[i, j] = s
            PpT[i, j] = Ppn[j, i]
    _lu_solve(PpT, A, lu, piv, Ct)
    for i in range(n):
        dx[i] = xn[i] - xpn[i]
        for j in range(n):
            D[i, j] = Pn[i, j] - Ppn[i, j]
    for i in range(n):
        s = 0.0
        for j in range(n):
            s += Ct[j, i] * dx[j]
        xn[i] = xs[k, i] + s
    for i in range(n):
        for j in range(n):
            s = 0.0
            for m in range(n):
                s += Ct[m, i] * D[m, j]
            CD[i, j] = s
    for i in range(n):
        for j in range(n):
            s = 0.0
            for m in range(n):
                s += CD[i, m] * Ct[m, j]
            Pn[i, j] = Ps[k, i, j] + s
    for i in range(n):
        for j in range(i, n):
            v = 0.5 * (Pn[i, j] + Pn[j, i])
            Pn[i, j] = v
            Pn[j, i] = v


@njit(cache=True)
def _rts_loop(xs, Ps, xp, Pp, Fs, x, P, start, x_next, P_next, xp_next, Pp_next, F_next):
    """Smooth samples start, start - 1, ..., 0; sample start + 1's quantities given (x_next ... F_next).

    x[k], P[k] may alias xs[k], Ps[k]: both are read before they are written.
    """
    n = xs.shape[1]
    A, PpT, Ct, lu, piv, D, CD, dx = _workspace(n)
    xn = x_next.copy()
    Pn = P_next.copy()
    xpn = xp_next.copy()
    Ppn = Pp_next.copy()
    Fn = F_next.copy()
    for k in range(start, -1, -1):
        _rts_step(xs, Ps, k, xn, Pn, xpn, Ppn, Fn, A, PpT, Ct, lu, piv, D, CD, dx)
        for i in range(n):
            xpn[i] = xp[k, i]
            x[k, i] = xn[i]
            for j in range(n):
                Ppn[i, j] = Pp[k, i, j]
                Fn[i, j] = Fs[k, i, j]
                P[k, i, j] = Pn[i, j]


def rts_reference(xs: np.ndarray, Ps: np.ndarray, xp: np.ndarray, Pp: np.ndarray, Fs: np.ndarray) -> SmoothedRun:
    """The RTS backward pass as a python loop over numpy (the former :func:`rts`), for checking.

    Parameters
    ----------
    xs, Ps, xp, Pp, Fs : ndarray
        As for :func:`rts`.

    Returns
    -------
    SmoothedRun
    """
    N = xs.shape[0]
    x = xs.copy()
    P = Ps.copy()
    for k in range(N - 2, -1, -1):
        C = np.linalg.solve(Pp[k + 1].T, (Ps[k] @ Fs[k + 1].T).T).T
        x[k] = xs[k] + C @ (x[k + 1] - xp[k + 1])
        Pk = Ps[k] + C @ (P[k + 1] - Pp[k + 1]) @ C.T
        P[k] = 0.5 * (Pk + Pk.T)
    return SmoothedRun(x=x, P=P)
