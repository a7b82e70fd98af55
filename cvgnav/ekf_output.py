"""The corrected output of a filter pass, filtered or smoothed: the angle and its 1 sigma (DESIGN 2.6, issue 13).

Split from :mod:`cvgnav.ekf_run`, which re-exports these names.
"""

from __future__ import annotations

from typing import TYPE_CHECKING

import numpy as np

from cvgnav.ekf_measure import MEASUREMENT_SIDE_STATES, corrected_angle_variance, output_moments
from cvgnav.errors import InputError

if TYPE_CHECKING:  # pragma: no cover
    from cvgnav.ekf_model import EkfModel
    from cvgnav.ekf_run import FilterRun
    from cvgnav.smoother import SmoothedRun

__all__ = ["corrected_angle_sigma", "corrected_output", "row_variances"]


def _pickoff_angle(run: FilterRun) -> np.ndarray:
    """The pattern angles of the run's pickoff term (its ``pickoff_angle``, else the measured ones)."""
    return run.pattern_angle if run.pickoff_angle is None else run.pickoff_angle


def corrected_angle_sigma(model: EkfModel, variance: np.ndarray, updated: np.ndarray) -> np.ndarray:
    """1 sigma of the corrected minus the true case angle of the four-state output (module notes), rad.

    Parameters
    ----------
    model : EkfModel
        The filter's model (R); without the measurement-side states
        (:data:`cvgnav.ekf_measure.MEASUREMENT_SIDE_STATES`), whose output
        needs the full covariances (:func:`corrected_output`).
    variance : ndarray, shape (N, n)
        Diagonal of the state covariance (filtered or smoothed).
    updated : ndarray of bool, shape (N,)
        Where a measurement update was applied.

    Returns
    -------
    ndarray, shape (N,)
        sqrt(P_ee + sigma_r^2 (1 - 2 P_ee / R)) at updated samples, sqrt(P_ee + sigma_r^2) elsewhere.
    """
    if any(model.index(name) >= 0 for name in MEASUREMENT_SIDE_STATES):
        raise InputError("this model's corrected-angle sigma needs the full covariances: use corrected_output")
    return np.sqrt(corrected_angle_variance(model, variance[:, model.index("angle_error")], updated))


def corrected_output(run: FilterRun, smoothed: SmoothedRun | None = None) -> tuple[np.ndarray, np.ndarray]:
    """The corrected angle and its 1 sigma of a filter pass, filtered or smoothed, rad.

    Parameters
    ----------
    run : FilterRun
        The filter pass.
    smoothed : SmoothedRun, optional
        Its RTS pass (:func:`cvgnav.smoother.rts_smooth`); the output then uses the smoothed states.

    Returns
    -------
    angle, sigma : ndarray, shape (N,)
    """
    if smoothed is None:
        return run.corrected_angle, run.corrected_angle_sigma
    angle, variance = output_moments(
        run.model,
        smoothed.x,
        smoothed.P,
        gyro_angle=run.gyro_angle,
        pattern_angle=_pickoff_angle(run),
        table_angle=run.table_angle,
        updated=run.updated,
        **row_variances(run.model, run.table_variance, run.stationary_updated),
    )
    return angle, np.sqrt(variance)


def row_variances(model: EkfModel, table_variance: np.ndarray | None, stationary_updated: np.ndarray | None) -> dict:
    """The per-row keywords of :func:`cvgnav.ekf_measure.output_moments` (none when nothing is per row).

    Parameters
    ----------
    model : EkfModel
        The filter's model (sigma_r, R).
    table_variance : ndarray, shape (N,), or None
        Each row's own reference variance, rad^2 (NaN: the model's).
    stationary_updated : ndarray of bool, shape (N,), or None
        Where a stationary update was used.

    Returns
    -------
    dict
    """
    out = {}
    if table_variance is not None and np.any(np.isfinite(table_variance)):
        own = model.readout_noise**2 + table_variance
        out["measurement_variance"] = np.where(np.isnan(table_variance), model.measurement_variance, own)
    if stationary_updated is not None and np.any(stationary_updated):
        out["stationary_updated"] = stationary_updated
    return out
