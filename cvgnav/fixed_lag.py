r"""Fixed-lag smoothing for online use: at sample i, the smoothed estimate of sample i - L.

An online user can wait L samples for a better estimate than the filter's
but not for the end of the log. The fixed-lag estimate of sample j is the
RTS estimate given the samples up to j + L,

.. math:: x_{j|j+L} = x_j^+ + C_j (x_{j+1|j+L} - x_{j+1}^-),\qquad x_{j+L|j+L} = x_{j+L}^+

with the gains :math:`C_j` of :mod:`cvgnav.smoother`: an RTS pass over the
last L + 1 samples ending at the latest filtered one (exact: the RTS
recursion from j + L down to j reads nothing older than j). Each output
costs L compiled steps (:func:`cvgnav.smoother._rts_step`, about 0.5 us a
step here): at L = 100 some 20 000 samples a second, at 500 Hz forty times
real time. Memory: the last L + 1 samples of the kept filter run.

:func:`fixed_lag_smooth` does it offline over a kept run (for evaluation);
:class:`FixedLagSmoother` online, chunk by chunk or sample by sample, carrying
the filter state and the window. At the end of a log, :meth:`FixedLagSmoother.flush`
gives the last L samples smoothed on everything (their full RTS estimate), so
with L >= N the fixed-lag smoother is the RTS smoother.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass

import numpy as np
from numba import njit

from cvgnav.ekf_model import EkfModel
from cvgnav.ekf_run import FilterRun, FilterState, corrected_output, initial_state, run_filter
from cvgnav.errors import InputError
from cvgnav.smoother import KeptRun, SmoothedRun, _checked, _rts_step, _workspace

__all__ = ["fixed_lag_smooth", "FixedLagSmoother", "LaggedEstimates"]


@njit(cache=True)
def _fixed_lag(xs, Ps, xp, Pp, Fs, lag, first, x_out, P_out):
    """Rows first .. N - 1 - lag of x_out, P_out: sample j's estimate given samples up to j + lag."""
    N, n = xs.shape
    A, PpT, Ct, lu, piv, D, CD, dx = _workspace(n)
    xn = np.empty(n)
    Pn = np.empty((n, n))
    xpn = np.empty(n)
    Ppn = np.empty((n, n))
    Fn = np.empty((n, n))
    for j in range(first, N - lag):
        i = j + lag
        for a in range(n):
            xn[a] = xs[i, a]
            for b in range(n):
                Pn[a, b] = Ps[i, a, b]
        for k in range(i - 1, j - 1, -1):
            for a in range(n):
                xpn[a] = xp[k + 1, a]
                for b in range(n):
                    Ppn[a, b] = Pp[k + 1, a, b]
                    Fn[a, b] = Fs[k + 1, a, b]
            _rts_step(xs, Ps, k, xn, Pn, xpn, Ppn, Fn, A, PpT, Ct, lu, piv, D, CD, dx)
        for a in range(n):
            x_out[j - first, a] = xn[a]
            for b in range(n):
                P_out[j - first, a, b] = Pn[a, b]


def _lag(lag: int) -> int:
    if isinstance(lag, bool) or not isinstance(lag, (int, np.integer)) or lag < 0:
        raise InputError(f"the lag must be a whole number of samples >= 0, got {lag!r}")
    return int(lag)


def fixed_lag_smooth(run: KeptRun, lag: int) -> SmoothedRun:
    """Fixed-lag estimates over a filter run kept with ``keep_full=True`` (module notes), offline.

    Parameters
    ----------
    run : FilterRun
        A filter pass with its full covariances, priors and transition matrices.
    lag : int
        L, samples, >= 0 (0: the filter itself).

    Returns
    -------
    SmoothedRun
        Row j: the estimate of sample j given samples up to min(j + L, N - 1);
        the last L rows are the RTS estimates of the whole run (a flush at its end).
    """
    from cvgnav.smoother import rts

    lag = _lag(lag)
    if run.P is None or run.P_prior is None or run.x_prior is None or run.F is None:
        raise InputError("fixed_lag_smooth needs a filter run with keep_full=True")
    xs, Ps, xp, Pp, Fs = _checked(run.x, run.P, run.x_prior, run.P_prior, run.F)
    N = xs.shape[0]
    x, P = np.empty_like(xs), np.empty_like(Ps)
    due = max(N - lag, 0)
    _fixed_lag(xs, Ps, xp, Pp, Fs, lag, 0, x[:due], P[:due])
    tail = rts(xs[due:], Ps[due:], xp[due:], Pp[due:], Fs[due:])
    x[due:], P[due:] = tail.x, tail.P
    return SmoothedRun(x=x, P=P)


@dataclass(frozen=True, eq=False)
class LaggedEstimates:
    """The fixed-lag estimates a call gave, SI.

    Attributes
    ----------
    time : ndarray, shape (M,)
        Times of the samples they are of, s.
    x : ndarray, shape (M, n)
        The states.
    P : ndarray, shape (M, n, n)
        Their covariances.
    corrected_angle, corrected_angle_sigma : ndarray, shape (M,)
        The corrected angle of those samples and its 1 sigma, rad.
    """

    time: np.ndarray
    x: np.ndarray
    P: np.ndarray
    corrected_angle: np.ndarray
    corrected_angle_sigma: np.ndarray


_KEPT = ("x", "P", "x_prior", "P_prior", "F")
_ROWS = ("time", "gyro_angle", "pattern_angle", "table_angle", "updated", "pickoff_angle")


class FixedLagSmoother:
    """A filter that also gives, at each sample i, the smoothed estimate of sample i - L (module notes).

    Parameters
    ----------
    model : EkfModel
        The filter's model.
    lag : int
        L, samples, >= 0.
    state : FilterState, optional
        Where the filter starts; default the prior.

    Examples
    --------
    >>> smoother = FixedLagSmoother(model, lag=250)  # doctest: +SKIP
    >>> for inputs in chunks:  # doctest: +SKIP
    ...     out = smoother.feed(inputs)  # the samples now L old
    >>> last = smoother.flush()  # doctest: +SKIP
    """

    def __init__(self, model: EkfModel, lag: int, *, state: FilterState | None = None):
        self.model, self.lag = model, _lag(lag)
        self.state = state if state is not None else initial_state(model)
        n = model.dim
        self._window = {
            "x": np.empty((0, n)),
            "P": np.empty((0, n, n)),
            "x_prior": np.empty((0, n)),
            "P_prior": np.empty((0, n, n)),
            "F": np.empty((0, n, n)),
        }
        self._window.update({name: np.empty(0) for name in _ROWS})
        self._window["updated"] = np.empty(0, bool)
        self._run: FilterRun | None = None

    def feed(self, inputs: Mapping[str, np.ndarray]) -> LaggedEstimates:
        """Filter the next samples; return the estimates of those that are now L samples old.

        Parameters
        ----------
        inputs : mapping of str to ndarray
            ``time``, ``gyro_angle``, ``pattern_angle``, ``table_angle``, shape (M,), SI
            (:func:`cvgnav.ekf.filter_inputs`); M = 1 for one sample.

        Returns
        -------
        LaggedEstimates
            Of the samples i - L for each new sample i (none before the L + 1st sample).
        """
        run = run_filter(self.model, **{k: inputs[k] for k in _ROWS[:4]}, state=self.state, keep_full=True)
        self.state, self._run = run.final_state, run
        w = self._window
        for name in _KEPT + _ROWS:
            w[name] = np.concatenate([w[name], getattr(run, name)])
        due = max(w["x"].shape[0] - self.lag, 0)
        x = np.empty((due, self.model.dim))
        P = np.empty((due, self.model.dim, self.model.dim))
        _fixed_lag(*(w[name] for name in _KEPT), self.lag, 0, x, P)
        out = self._estimates(slice(0, due), x, P)
        for name in _KEPT + _ROWS:
            w[name] = w[name][due:].copy()
        return out

    def flush(self) -> LaggedEstimates:
        """The log has ended: the last L samples' estimates, given every sample (their RTS estimates).

        Returns
        -------
        LaggedEstimates
        """
        from cvgnav.smoother import rts

        w = self._window
        smoothed = rts(*(w[name] for name in _KEPT))
        out = self._estimates(slice(0, w["x"].shape[0]), smoothed.x, smoothed.P)
        for name in _KEPT + _ROWS:
            w[name] = w[name][:0]
        return out

    def _estimates(self, rows: slice, x: np.ndarray, P: np.ndarray) -> LaggedEstimates:
        w = self._window
        if self._run is None or x.shape[0] == 0:
            angle = sigma = np.empty(0)
        else:
            # the output of those rows: corrected_output reads the run's inputs and updates
            from dataclasses import replace

            part = replace(self._run, **{name: w[name][rows] for name in _ROWS})
            angle, sigma = corrected_output(part, SmoothedRun(x=x, P=P))
        return LaggedEstimates(
            time=w["time"][rows].copy(), x=x, P=P, corrected_angle=angle, corrected_angle_sigma=sigma
        )
