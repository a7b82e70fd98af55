r"""Outputs for navigation filters: the bias rate, angle increments and the covariances between them.

A navigation filter that integrates the gyro as a propagated sensor needs,
besides the corrected angle and its marginal sigma, how the errors of the
filter's outputs at different times hang together: the corrected angle's
errors at two samples share the filter's state error, so an increment
over [t_i, t_j] is known better (or worse) than its two ends' sigmas say,
successive increments are correlated, and so are an increment and the bias
rate estimated at its start. Everything here is computed from one filter
pass with its full run kept (:func:`cvgnav.ekf_run.run_filter` with
``keep_full=True``: the prior and posterior covariances and the transition
Jacobians per sample). The derivation is in docs/navigation.md.

Errors (x_tilde = x - x_hat^+, the filter's posterior state error; v_r the
sample's readout noise; theta_m - theta = -k v_r, DESIGN 2.4)
    corrected angle:  y_hat - alpha = -a x_tilde + b v_r
    bias rate:        r_hat - r     = -g x_tilde - k r_theta v_r
    (a, b: :func:`cvgnav.ekf_measure.output`; g, r_theta:
    :func:`cvgnav.navigation_kernel.bias_rate_gradient`), so w = W x_tilde +
    beta v_r with W = -(a; g), beta = (b; -k r_theta).

Covariances
    Same sample: cov(w) = W P W^T + W c beta^T + beta c^T W^T + sigma_r^2
    beta beta^T, with c = cov(x_tilde, v_r) = -K sigma_r^2 where the row's
    table or stationary update took the noise in (K its gain), 0 otherwise.
    Two samples i < j: the error recursion x_tilde_m = U_m F_m
    x_tilde_{m-1} + (terms independent of everything before m), U_m the
    row's update factor (I - K H for one update, the product over a row's
    sequential updates: :func:`cvgnav.navigation_kernel.update_row`), gives
    cov(x_tilde_j, x_tilde_i) = Phi_{j,i} P_i and cov(x_tilde_j, v_r,i) =
    Phi_{j,i} c_i with Phi_{j,i} the product of U_m F_m over m in (i, j],
    while the readout noise of j is independent of x_tilde_i and of v_r,i;
    so cov(w_j, w_i) = W_j Phi_{j,i} (P_i W_i^T + c_i beta_i^T).

What the filter neglects, this neglects too: the one-step correlation of
the pattern-angle noise through the prediction (a term G dtheta of
relative size ~1e-4 here) and the linearisation of the nonlinear states.
The smoother's output has other error correlations and is not covered;
nor are increments across the chunks of a stream (one run per call).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import TYPE_CHECKING, Union

import numpy as np
import pandas as pd
from numpy.typing import ArrayLike

from cvgnav.ekf_run import FilterRun
from cvgnav.ekf_temperature import temperature_offsets
from cvgnav.errors import InputError
from cvgnav.navigation_kernel import RunArrays, error_rows, transition_products
from cvgnav.units import DEG

if TYPE_CHECKING:  # pragma: no cover
    from cvgnav.ekf import EkfCorrection

RunLike = Union[FilterRun, "EkfCorrection"]

__all__ = [
    "MAX_JOINT_SAMPLES",
    "BiasRate",
    "ErrorCovariance",
    "AngleIncrements",
    "bias_rate",
    "sample_indices",
    "error_covariance",
    "angle_increment",
    "angle_increments",
]

MAX_JOINT_SAMPLES = 4000
"""Most samples :func:`error_covariance` takes (its matrix is (2m)^2 floats): use :func:`angle_increments`."""


@dataclass(frozen=True, eq=False)
class BiasRate:
    """The estimated rate error of the indicated angle at each sample, SI.

    Attributes
    ----------
    time : ndarray, shape (N,)
        s.
    rate : ndarray, shape (N,)
        r_hat, rad/s: the indicated rate minus the true rate (:mod:`cvgnav.navigation_kernel`).
    sigma : ndarray, shape (N,)
        Its 1 sigma, rad/s.
    """

    time: np.ndarray
    rate: np.ndarray
    sigma: np.ndarray

    def to_frame(self) -> pd.DataFrame:
        """Columns ``time_s``, ``bias_rate_deg_s``, ``bias_rate_sigma_deg_s`` (DESIGN 5.2).

        Returns
        -------
        pandas.DataFrame
        """
        return pd.DataFrame(
            {"time_s": self.time, "bias_rate_deg_s": self.rate / DEG, "bias_rate_sigma_deg_s": self.sigma / DEG}
        )


@dataclass(frozen=True, eq=False)
class ErrorCovariance:
    """The joint covariance of the corrected angle's and the bias rate's errors at chosen samples, SI.

    Attributes
    ----------
    index : ndarray of int, shape (m,)
        The samples, increasing.
    time : ndarray, shape (m,)
        Their times, s.
    corrected_angle : ndarray, shape (m,)
        y_hat, rad.
    bias_rate : ndarray, shape (m,)
        r_hat, rad/s.
    covariance : ndarray, shape (2m, 2m)
        Of (y_hat - alpha at the m samples, then r_hat - r at the m samples):
        rad^2, rad^2/s and (rad/s)^2 blocks.
    """

    index: np.ndarray
    time: np.ndarray
    corrected_angle: np.ndarray
    bias_rate: np.ndarray
    covariance: np.ndarray

    @property
    def angle_covariance(self) -> np.ndarray:
        """Cov of the corrected angle's errors, rad^2, shape (m, m)."""
        m = self.index.size
        return self.covariance[:m, :m]

    @property
    def rate_covariance(self) -> np.ndarray:
        """Cov of the bias rate's errors, (rad/s)^2, shape (m, m)."""
        m = self.index.size
        return self.covariance[m:, m:]

    @property
    def angle_rate_covariance(self) -> np.ndarray:
        """cov(angle error at sample l, bias-rate error at sample l'), rad^2/s, shape (m, m)."""
        m = self.index.size
        return self.covariance[:m, m:]

    def increments(self) -> tuple[np.ndarray, np.ndarray]:
        """The increments y_hat[l + 1] - y_hat[l] and the covariance of their errors.

        Returns
        -------
        increment : ndarray, shape (m - 1,)
            rad.
        covariance : ndarray, shape (m - 1, m - 1)
            rad^2.
        """
        L = _difference_matrix(self.index.size)
        return np.diff(self.corrected_angle), L @ self.angle_covariance @ L.T


@dataclass(frozen=True, eq=False)
class AngleIncrements:
    """Increments of the corrected angle between successive samples of a list, with their error statistics, SI.

    Increment l runs from ``start_index[l]`` to ``end_index[l]`` (the next
    one starts where it ends).

    Attributes
    ----------
    start_index, end_index : ndarray of int, shape (m - 1,)
        The samples bounding each increment.
    start_time, end_time : ndarray, shape (m - 1,)
        Their times, s.
    increment : ndarray, shape (m - 1,)
        y_hat(end) - y_hat(start), rad.
    variance : ndarray, shape (m - 1,)
        Variance of its error, rad^2.
    successive_covariance : ndarray, shape (m - 2,)
        cov(error of increment l, error of increment l + 1), rad^2.
    start_bias_rate, start_bias_rate_sigma : ndarray, shape (m - 1,)
        r_hat at the start sample and its 1 sigma, rad/s.
    rate_covariance_start, rate_covariance_end : ndarray, shape (m - 1,)
        cov(error of the increment, error of r_hat at its start / at its end), rad^2/s.
    """

    start_index: np.ndarray
    end_index: np.ndarray
    start_time: np.ndarray
    end_time: np.ndarray
    increment: np.ndarray
    variance: np.ndarray
    successive_covariance: np.ndarray
    start_bias_rate: np.ndarray
    start_bias_rate_sigma: np.ndarray
    rate_covariance_start: np.ndarray
    rate_covariance_end: np.ndarray

    @property
    def sigma(self) -> np.ndarray:
        """1 sigma of each increment's error, rad, shape (m - 1,)."""
        return np.sqrt(self.variance)

    def to_frame(self) -> pd.DataFrame:
        """One row per increment, SI columns (the successive covariance NaN on the last row).

        Returns
        -------
        pandas.DataFrame
        """
        return pd.DataFrame(
            {
                "start_time_s": self.start_time,
                "end_time_s": self.end_time,
                "increment_rad": self.increment,
                "increment_sigma_rad": self.sigma,
                "next_increment_covariance_rad2": np.append(self.successive_covariance, np.nan),
                "start_bias_rate_rad_s": self.start_bias_rate,
                "start_bias_rate_sigma_rad_s": self.start_bias_rate_sigma,
                "rate_covariance_start_rad2_s": self.rate_covariance_start,
                "rate_covariance_end_rad2_s": self.rate_covariance_end,
            }
        )


# --- helpers -------------------------------------------------------------------------------------
def _difference_matrix(m: int) -> np.ndarray:
    L = np.zeros((max(m - 1, 0), m))
    rows = np.arange(m - 1)
    L[rows, rows] = -1.0
    L[rows, rows + 1] = 1.0
    return L


def _full_run(run) -> FilterRun:
    """The FilterRun of a run or of a result holding one (``.run``), checked to have its full run kept."""
    run = getattr(run, "run", run)
    if not isinstance(run, FilterRun):
        raise InputError(f"navigation outputs need a filter run (FilterRun or EkfCorrection), got {type(run).__name__}")
    if run.P is None or run.F is None or run.P_prior is None or run.x_prior is None:
        raise InputError(
            "navigation outputs need the filter's full run (priors and transitions): "
            "run_filter(..., keep_full=True) with the compiled backend"
        )
    return run


def _checked_indices(run: FilterRun, indices, *, minimum: int) -> np.ndarray:
    idx = np.asarray(indices)
    if idx.ndim != 1 or idx.size < minimum or not np.issubdtype(idx.dtype, np.integer):
        raise InputError(f"sample indices must be a 1-D array of at least {minimum} integers")
    idx = idx.astype(np.int64)
    n = run.time.size
    if idx[0] < 0 or idx[-1] >= n:
        raise InputError(f"sample indices must lie in 0 ... {n - 1}")
    if idx.size > 1 and not np.all(np.diff(idx) > 0):
        raise InputError("sample indices must be strictly increasing")
    return np.ascontiguousarray(idx)


def _arrays(run: FilterRun) -> RunArrays:
    """The kept run's arrays for the compiled rows (:class:`cvgnav.navigation_kernel.RunArrays`)."""
    extra = run.extra_innovation
    extra_variance = run.extra_innovation_variance
    effort = np.zeros(run.time.shape, bool) if extra is None else np.any(np.isfinite(extra[:, :2]), axis=1)
    still = run.stationary_updated
    return RunArrays(
        x=run.x,
        P=run.P,
        x_prior=run.x_prior,
        P_prior=run.P_prior,
        F=run.F,
        gyro=run.gyro_angle,
        theta=run.pattern_angle,
        table=np.nan_to_num(run.table_angle),
        table_updated=run.updated,
        reference_variance=run.reference_variance,
        innovation_variance=np.where(run.updated, run.innovation_variance, 1.0),
        effort_updated=effort,
        stationary_updated=still,
        temperature_offset=_temperature_offsets(run),
        stationary_variance=np.ones(run.time.shape)
        if extra_variance is None
        else np.where(still, extra_variance[:, 2], 1.0),
        pickoff_theta=run.pattern_angle if run.pickoff_angle is None else run.pickoff_angle,
    )


def _temperature_offsets(run: FilterRun) -> np.ndarray:
    """Each row's Delta T of the temperature coefficients, K (zeros without them; :mod:`cvgnav.ekf_temperature`)."""
    if run.model.index("damping_mismatch_temperature_cos") < 0 or run.temperature is None:
        return np.zeros(run.time.shape)
    return temperature_offsets(run.temperature, run.model.temperature_reference)[1]


def _rows(run: FilterRun, idx: np.ndarray):
    """(angle, rate, W, M, C) at the indices (:func:`cvgnav.navigation_kernel.error_rows`)."""
    m, n = idx.size, run.model.dim
    angle, rate = np.empty(m), np.empty(m)
    W, beta, M, C = np.empty((m, 2, n)), np.empty((m, 2)), np.empty((m, n, 2)), np.empty((m, 2, 2))
    model = run.model
    error_rows(_arrays(run), model.kernel_constants(), model.state_index(), idx, angle, rate, W, beta, M, C)
    return angle, rate, W, M, C


def _products(run: FilterRun, idx: np.ndarray) -> np.ndarray:
    """Phi between successive indices, shape (m - 1, n, n)."""
    model = run.model
    Phi = np.empty((max(idx.size - 1, 0), model.dim, model.dim))
    transition_products(_arrays(run), model.kernel_constants(), model.state_index(), idx, Phi)
    return Phi


# --- the API -----------------------------------------------------------------------------------
def bias_rate(run: RunLike) -> BiasRate:
    """The bias rate and its 1 sigma at every sample of a filter pass, the readout's shared noise included.

    Parameters
    ----------
    run : FilterRun or EkfCorrection
        A filter pass with its full run kept (``keep_full=True``).

    Returns
    -------
    BiasRate

    Notes
    -----
    sigma^2 = g P g^T + (dr/dtheta)^2 (k sigma_r)^2 - 2 k sigma_r^2 (dr/dtheta)
    g K, the last term only where the row's table or stationary update took
    the readout noise in (K its gain; :mod:`cvgnav.navigation_kernel`): the
    diagonal of :func:`error_covariance`.
    """
    run = _full_run(run)
    idx = np.arange(run.time.size, dtype=np.int64)
    _, rate, _, _, C = _rows(run, idx)
    return BiasRate(time=run.time, rate=rate, sigma=np.sqrt(np.maximum(C[:, 1, 1], 0.0)))


def sample_indices(run: RunLike, times: ArrayLike) -> np.ndarray:
    """The last sample at or before each time (what a navigation filter at that time has seen).

    Parameters
    ----------
    run : FilterRun or EkfCorrection
        A filter pass.
    times : array_like, shape (m,)
        s, not before the first sample.

    Returns
    -------
    ndarray of int, shape (m,)
    """
    run = getattr(run, "run", run)
    t = np.atleast_1d(np.asarray(times, dtype=float))
    if not np.all(np.isfinite(t)) or np.any(t < run.time[0]):
        raise InputError(f"times must be finite and not before the first sample ({run.time[0]:g} s)")
    return np.searchsorted(run.time, t, side="right").astype(np.int64) - 1


def error_covariance(run: RunLike, indices: ArrayLike) -> ErrorCovariance:
    """The joint covariance of the corrected angle's and the bias rate's errors at some samples (module notes).

    Parameters
    ----------
    run : FilterRun or EkfCorrection
        A filter pass with its full run kept (``keep_full=True``).
    indices : array_like of int, shape (m,)
        Strictly increasing sample indices, at most :data:`MAX_JOINT_SAMPLES`
        (:func:`sample_indices` from times).

    Returns
    -------
    ErrorCovariance
    """
    run = _full_run(run)
    idx = _checked_indices(run, indices, minimum=1)
    m = idx.size
    if m > MAX_JOINT_SAMPLES:
        raise InputError(f"{m} samples is more than the joint covariance takes ({MAX_JOINT_SAMPLES}): angle_increments")
    angle, rate, U, M, C = _rows(run, idx)
    Phi = _products(run, idx)
    joint = np.zeros((m, 2, m, 2))
    carried = np.empty((0, run.model.dim, 2))  # Phi_{l, l'} M_{l'} for every earlier l'
    for l in range(m):
        if l:
            carried = np.concatenate([carried, M[l - 1][None]])
            carried = np.einsum("ab,kbp->kap", Phi[l - 1], carried)
            cross = np.einsum("qa,kap->kqp", U[l], carried)  # cov(w_l, w_l')
            joint[l, :, :l, :] = cross.transpose(1, 0, 2)
            joint[:l, :, l, :] = cross.transpose(0, 2, 1)
        joint[l, :, l, :] = C[l]
    order = joint.transpose(1, 0, 3, 2).reshape(2 * m, 2 * m)  # (kind, sample) on both axes
    return ErrorCovariance(
        index=idx,
        time=run.time[idx],
        corrected_angle=angle,
        bias_rate=rate,
        covariance=0.5 * (order + order.T),
    )


def angle_increment(run: RunLike, start: int, end: int) -> tuple[float, float]:
    """The corrected angle's increment from sample ``start`` to sample ``end`` and the variance of its error.

    Parameters
    ----------
    run : FilterRun or EkfCorrection
        A filter pass with its full run kept.
    start, end : int
        Sample indices, start < end (:func:`sample_indices` from times).

    Returns
    -------
    increment : float
        rad.
    variance : float
        rad^2.
    """
    out = angle_increments(run, [start, end])
    return float(out.increment[0]), float(out.variance[0])


def angle_increments(run: RunLike, indices: ArrayLike) -> AngleIncrements:
    """Increments between successive samples of ``indices``, their variances and their first correlations.

    Linear in the number of indices (any length, unlike :func:`error_covariance`).

    Parameters
    ----------
    run : FilterRun or EkfCorrection
        A filter pass with its full run kept (``keep_full=True``).
    indices : array_like of int, shape (m,)
        Strictly increasing sample indices, m >= 2.

    Returns
    -------
    AngleIncrements
    """
    run = _full_run(run)
    idx = _checked_indices(run, indices, minimum=2)
    angle, rate, U, M, C = _rows(run, idx)
    Phi = _products(run, idx)
    # cov(w_{l+1}, w_l) and cov(w_{l+2}, w_l), (2, 2) blocks: U Phi M and U Phi Phi M
    lag1 = np.einsum("lqa,lab,lbp->lqp", U[1:], Phi, M[:-1])
    lag2 = np.einsum("lqa,lab,lbc,lcp->lqp", U[2:], Phi[1:], Phi[:-1], M[:-2])
    yy = C[:, 0, 0]
    variance = yy[1:] + yy[:-1] - 2.0 * lag1[:, 0, 0]
    # cov(y_{l+1} - y_l, y_{l+2} - y_{l+1})
    successive = lag1[1:, 0, 0] - yy[1:-1] - lag2[:, 0, 0] + lag1[:-1, 0, 0]
    rate_start = lag1[:, 0, 1] - C[:-1, 0, 1]  # cov(y_{l+1} - y_l, r_l)
    rate_end = C[1:, 0, 1] - lag1[:, 1, 0]  # cov(y_{l+1} - y_l, r_{l+1})
    return AngleIncrements(
        start_index=idx[:-1],
        end_index=idx[1:],
        start_time=run.time[idx[:-1]],
        end_time=run.time[idx[1:]],
        increment=np.diff(angle),
        variance=np.maximum(variance, 0.0),
        successive_covariance=successive,
        start_bias_rate=rate[:-1],
        start_bias_rate_sigma=np.sqrt(np.maximum(C[:-1, 1, 1], 0.0)),
        rate_covariance_start=rate_start,
        rate_covariance_end=rate_end,
    )
