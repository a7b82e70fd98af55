"""Rauch-Tung-Striebel smoother over a kept filter run (offline).

The filter (:func:`cvgnav.ekf.run_filter` with ``keep_full=True``) keeps every
posterior, prior and transition matrix; the backward pass here turns them into
the smoothed estimate of every sample given the whole log. It needs all N
covariances in memory (N n^2 floats), so it is not available to the streamed
correction.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Protocol

import numpy as np

from cvgnav.errors import InputError

__all__ = ["KeptRun", "SmoothedRun", "rts_smooth", "rts"]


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
    r"""Rauch-Tung-Striebel smoother over a filter run kept with ``keep_full=True``.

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
    .. math::

        C_k = P_k^+ F_{k+1}^T (P_{k+1}^-)^{-1},\quad
        x_k^s = x_k^+ + C_k (x_{k+1}^s - x_{k+1}^-),\quad
        P_k^s = P_k^+ + C_k (P_{k+1}^s - P_{k+1}^-) C_k^T

    (Bar-Shalom, Li and Kirubarajan 2001, 8.6). The model is linear in the
    state unless epsilon is estimated, so this is the exact smoother of the
    linearised model.
    """
    if run.P is None or run.P_prior is None:
        raise InputError("rts_smooth needs a filter run with keep_full=True")
    return rts(run.x, run.P, run.x_prior, run.P_prior, run.F)


def rts(xs: np.ndarray, Ps: np.ndarray, xp: np.ndarray, Pp: np.ndarray, Fs: np.ndarray) -> SmoothedRun:
    """The RTS backward pass on arrays (:func:`rts_smooth` notes).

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
        Fs[k] maps the posterior at k - 1 to the prior at k.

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
