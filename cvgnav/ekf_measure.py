r"""The measurement side of the filter: the table comparison, its innovation gate and the update.

Measurement (only where the table angle alpha_T is logged)
    z = alpha_g - alpha_T = e + v, v ~ N(0, R), R = sigma_r^2 + sigma_T^2,
    H = [1, 0, ..., 0]. Prediction only elsewhere.

Innovation gate
    A reference sample whose normalised innovation squared y^2/S exceeds the
    chi2(1) quantile of ``gate_probability`` (23.93 by default) is not used:
    prediction only, flagged ``gated`` (:func:`innovation_gate`). A table
    glitch or a single wild gyro sample then costs one sample instead of
    pulling the state. With the diffuse prior of the first updates S is
    large and nothing is gated; the gate bites once P is small, which is
    right: before the filter knows the angle it cannot tell a glitch from
    the table offset. But a glitch on the very first reference sample is
    taken in, and then every good sample after it fails the gate: so after
    ``gate_max_consecutive`` consecutive gated reference samples (10) the
    state, not the samples, is taken to be off, and the gate stays open
    until an innovation passes it again. A burst of faults longer than that,
    or a lasting one (a table that jumps), is followed after that many
    samples, as without a gate.

Corrected output and its sigma
    alpha_hat = alpha_g - e_hat, whose error is (e_hat - e) + v_r: the
    readout noise v_r of this sample, not the table's. The measurement noise
    is n = v_r - v_T, and the update gives (Joseph form, K = P^- H^T S^-1)

    .. math::

        x - \hat x^+ = (I - K H)(x - \hat x^-) - K n,
        \qquad \mathrm{cov}(x - \hat x^+, v_r) = -K \sigma_r^2,
        \qquad K = P^+ H^T R^{-1}

    so the output variance is P_ee + sigma_r^2 - 2 K_e sigma_r^2 =
    P_ee + sigma_r^2 (1 - 2 P_ee / R) at an updated sample and P_ee +
    sigma_r^2 at a predicted one (:func:`corrected_angle_variance`). Without
    table noise R = sigma_r^2 and the first is sigma_r^2 - P_ee, the formula
    used before; with sigma_T = 0.2 deg and sigma_r = 0.087 deg that formula
    (R - P_ee, R + P_ee) gave 0.22 deg against an actual 0.088 deg. A
    smoothed estimate is orthogonal to every measurement, so cov(x - x_s,
    n_k) = -P_s H^T, of which v_r holds the share sigma_r^2 / R: the same
    formula with the smoothed P_ee.
"""

from __future__ import annotations

import numpy as np
from numba import njit

from cvgnav.ekf_model import ANGLE_ERROR_INDEX, EkfModel

__all__ = [
    "measurement_function",
    "measurement_jacobian",
    "innovation",
    "innovation_gate",
    "update",
    "corrected_angle_variance",
    "output_variance",
]


def measurement_jacobian(x: np.ndarray) -> np.ndarray:
    """H = dh/dx for z = alpha_g - alpha_T = e + v (filterpy's ``HJacobian``).

    Parameters
    ----------
    x : ndarray, shape (n,)
        State, SI.

    Returns
    -------
    ndarray, shape (1, n)
        1 at the angle error, 0 elsewhere.
    """
    H = np.zeros((1, np.asarray(x).shape[0]))
    H[0, ANGLE_ERROR_INDEX] = 1.0
    return H


def measurement_function(x: np.ndarray) -> np.ndarray:
    """h(x) = [e], the predicted measurement (filterpy's ``Hx``): a (1,) array, rad.

    Parameters
    ----------
    x : ndarray
        The (n,) state whose angle error the table comparison measures.
    """
    return np.asarray(x, float)[ANGLE_ERROR_INDEX : ANGLE_ERROR_INDEX + 1].copy()


def innovation(x: np.ndarray, P: np.ndarray, z: float, model: EkfModel) -> tuple[float, float]:
    """The innovation of a measurement and its variance, pure numpy.

    Parameters
    ----------
    x : ndarray, shape (n,)
        Prior state, SI.
    P : ndarray, shape (n, n)
        Its covariance.
    z : float
        alpha_g - alpha_T, rad.
    model : EkfModel
        The filter's model (R).

    Returns
    -------
    y : float
        z - h(x), rad.
    S : float
        H P H^T + R, rad^2.
    """
    H = measurement_jacobian(x)
    S = float((H @ P @ H.T)[0, 0] + model.measurement_variance)
    return float(z - measurement_function(x)[0]), S


def update(x: np.ndarray, P: np.ndarray, z: float, model: EkfModel) -> tuple[np.ndarray, np.ndarray, float, float]:
    r"""One measurement update, Joseph form, pure numpy.

    Parameters
    ----------
    x, P, z, model
        As in :func:`innovation`: prior state (n,) and covariance (n, n), the measurement, the model.

    Returns
    -------
    x, P : ndarray, shapes (n,) and (n, n)
        Posterior.
    y, S : float
        Innovation (rad) and its variance (rad^2).

    Notes
    -----
    .. math:: K = P H^T S^{-1},\; P^+ = (I - K H) P (I - K H)^T + K R K^T

    The Joseph form keeps P symmetric and positive even with the 1e7 ratio
    between the prior angle variance and R at the first update.
    """
    H = measurement_jacobian(x)
    R = model.measurement_variance
    y, S = innovation(x, P, z, model)
    K = (P @ H.T)[:, 0] / S
    x1 = x + K * y
    IKH = np.eye(x.shape[0]) - np.outer(K, H[0])
    P1 = IKH @ P @ IKH.T + R * np.outer(K, K)
    return x1, P1, y, S


@njit(cache=True)
def innovation_gate(y: float, S: float, threshold: float, run: float, max_run: float) -> tuple[bool, float]:
    """The innovation gate (module notes): whether a measurement is rejected, and the new gated run.

    Parameters
    ----------
    y : float
        Innovation z - h(x), rad.
    S : float
        Its variance H P H^T + R, rad^2 (> 0).
    threshold : float
        The gate on the normalised innovation squared (:attr:`EkfModel.gate_threshold`);
        inf: never.
    run : float
        Consecutive gated reference samples before this one.
    max_run : float
        :attr:`EkfModel.gate_max_consecutive`: from this run on the gate is open.

    Returns
    -------
    gated : bool
        y^2 > threshold * S and the run is shorter than ``max_run``.
    run : float
        The run after this sample: +1 when gated, 0 when y passes the
        gate, unchanged when an open gate lets a failing y through (the gate
        stays open until one passes).

    Notes
    -----
    Written as y^2 > threshold * S, so that every implementation takes the
    same decision to the last bit.
    """
    if y * y > threshold * S:
        if run < max_run:
            return True, run + 1.0
        return False, run
    return False, 0.0


# --- the corrected output ------------------------------------------------------------------------
def corrected_angle_variance(model: EkfModel, angle_error_variance: np.ndarray, updated: np.ndarray) -> np.ndarray:
    """Variance of the corrected minus the true case angle (module notes), rad^2.

    Parameters
    ----------
    model : EkfModel
        The filter's model (sigma_r and R).
    angle_error_variance : ndarray, shape (N,)
        P_ee of each sample, filtered or smoothed, rad^2.
    updated : ndarray of bool, shape (N,)
        Where the sample's measurement was used.

    Returns
    -------
    ndarray, shape (N,)
        P_ee + sigma_r^2 (1 - 2 P_ee / R) where updated, P_ee + sigma_r^2 elsewhere.
    """
    v = np.asarray(angle_error_variance, float)
    readout = model.readout_noise**2
    share = np.where(updated, 2.0 * readout / model.measurement_variance, 0.0)
    return np.maximum(v + readout - share * v, 0.0)


@njit(cache=True)
def output_variance(P_ee: float, updated: bool, readout_variance: float, measurement_variance: float) -> float:
    """One sample of :func:`corrected_angle_variance`, compiled (the kernel's), rad^2.

    Parameters
    ----------
    P_ee : float
        Posterior variance of the angle error, rad^2.
    updated : bool
        Whether the sample's measurement was used.
    readout_variance : float
        sigma_r^2, rad^2.
    measurement_variance : float
        R = sigma_r^2 + sigma_T^2, rad^2.

    Returns
    -------
    float
    """
    share = 2.0 * readout_variance / measurement_variance if updated else 0.0
    return max(P_ee + readout_variance - share * P_ee, 0.0)
