r"""The measurement side of the filter: the table comparison, its gate, the update and the corrected output.

Measurement (only where the table angle alpha_T is logged)
    z = alpha_g - alpha_T = h(x) + v, v = v_r - v_T ~ N(0, R), R = sigma_r^2 +
    sigma_T^2, with

    .. math::

        h(x) = e + s\,\alpha_T + (1 + s)\,\pi(\theta),\qquad
        \pi(\theta) = (p_c \sin 2\theta - p_s \cos 2\theta) / k

    (each term only when its state is on; without them h = e and H = [1, 0,
    ..., 0], the linear measurement of the four-state filter). Derivation:
    the readout's pattern angle is theta_m = theta - (delta/2) sin 2(theta -
    theta_g) for a pickoff gain asymmetry delta along theta_g (DESIGN-style
    derivation in docs/error_model.md), and the electronics scale it,
    alpha_g = -(1 + s)(theta_m - theta_m0)/k. So alpha_g = (1 + s)(alpha +
    e_u + pi(theta)), e_u the drift error, and with the state e = (1 + s) e_u
    (the angle error in indicated units, the table offset included; it is
    the old e when s = 0) the table comparison is e + s alpha_T + (1 + s) pi,
    with the table angle a known input (its noise enters through s v_T,
    second order). theta is the pattern angle extrapolated from the samples
    before, whose noise is not this sample's (:mod:`cvgnav.ekf_pickoff_angle`:
    at the sample's own, a spurious pickoff cancelled readout noise at low rates)
    (the pickoff error and the Bryan-factor error epsilon are not estimated together:
    :data:`cvgnav.ekf_model.EXCLUSIVE_OPTIONS`). :func:`measurement` gives h
    and H = dh/dx.

    The pickoff term is the readout's angle error: it is not integrated, and
    its amplitude does not change with the rate, while the damping drift's
    angle error falls as 1/Omega. At a constant rate both are a sinusoid in
    2 theta and cannot be told apart (either state absorbs the other); they
    separate only where the rate varies. The scale error likewise separates
    from the drift D only where the table angle is not linear in time.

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
    alpha_hat = (alpha_g - e_hat) / (1 + s_hat) - pi_hat(theta) (alpha_g - e_hat
    for the four states), an estimate of the table-frame case angle.
    Linearised, its error is a (x_hat - x) + b v_r, a = d alpha_hat / dx, b =
    1/(1 + s): it carries this sample's readout noise v_r but not the table's.
    The update (Joseph form, K = P^- H^T S^-1) gives

    .. math::

        x - \hat x^+ = (I - K H)(x - \hat x^-) - K n,
        \qquad \mathrm{cov}(\hat x^+ - x, v_r) = K \sigma_r^2 = P^+ H^T \sigma_r^2 / R

    so the output variance is

    .. math::

        a P a^T + b^2 \sigma_r^2 + 2 b\, a P H^T \sigma_r^2 / R

    at an updated sample, without the last term at a predicted one
    (:func:`output_moments`), with the row's own R (a fix's sigma_T,i): for the
    four states P_ee + sigma_r^2 (1 - 2 P_ee / R) and P_ee + sigma_r^2. A
    smoothed estimate is orthogonal to every measurement, so cov(x_s - x,
    n_k) = P_s H^T, of which v_r holds the share sigma_r^2 / R: the same
    formula with the smoothed P.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

from cvgnav.ekf_model import ANGLE_ERROR_INDEX, EkfModel, KernelConstants, StateIndex
from cvgnav.errors import InputError

__all__ = [
    "MEASUREMENT_SIDE_STATES",
    "measurement",
    "measurement_function",
    "measurement_jacobian",
    "innovation",
    "innovation_gate",
    "update",
    "output",
    "output_moments",
    "corrected_angle_variance",
    "measurement_row",
    "output_row",
    "output_row_variance",
    "quadratic",
]

MEASUREMENT_SIDE_STATES = ("scale_factor_error", "pickoff_error_cos", "pickoff_error_sin")
"""States that enter the measurement and the output (not only the process)."""


# --- h(x), H and the output, vectorised over samples (numpy) --------------------------------------
def _terms(model: EkfModel, x: np.ndarray, pattern_angle: np.ndarray):
    """(1 + s), pi(theta) and dpi/d(p_c, p_s) for states x (..., n), or None for absent terms."""
    ix = model.state_index()
    gain = 1.0 + x[..., ix.scale_factor_error] if ix.scale_factor_error >= 0 else None
    if ix.pickoff_error_cos < 0:
        return gain, None, None, None
    theta = np.asarray(pattern_angle, float)
    k = model.bryan_factor
    s2, c2 = np.sin(2.0 * theta), np.cos(2.0 * theta)
    pc, ps = x[..., ix.pickoff_error_cos], x[..., ix.pickoff_error_sin]
    return gain, (pc * s2 - ps * c2) / k, s2 / k, -c2 / k


def measurement(
    model: EkfModel, x: np.ndarray, *, pattern_angle: np.ndarray | float, table_angle: np.ndarray | float
) -> tuple[np.ndarray, np.ndarray]:
    """h(x) and H = dh/dx of the table comparison z = alpha_g - alpha_T (module notes).

    Parameters
    ----------
    model : EkfModel
        The filter's model.
    x : ndarray, shape (n,) or (N, n)
        State(s), SI.
    pattern_angle : float or ndarray, shape (N,)
        Measured pattern angle theta_in of the sample(s), rad.
    table_angle : float or ndarray, shape (N,)
        Table angle alpha_T, rad (read only with the scale-factor error).

    Returns
    -------
    h : ndarray, shape () or (N,)
        Predicted measurement, rad.
    H : ndarray, shape (n,) or (N, n)
        Its Jacobian.
    """
    x = np.asarray(x, float)
    ix = model.state_index()
    gain, pi, dpi_dc, dpi_ds = _terms(model, x, pattern_angle)
    h = x[..., ix.angle_error].copy()
    H = np.zeros(x.shape)
    H[..., ix.angle_error] = 1.0
    if gain is not None:
        h = h + x[..., ix.scale_factor_error] * np.asarray(table_angle, float)
        H[..., ix.scale_factor_error] = table_angle
    if pi is not None:
        g = 1.0 if gain is None else gain
        h = h + g * pi
        H[..., ix.pickoff_error_cos] = g * dpi_dc
        H[..., ix.pickoff_error_sin] = g * dpi_ds
        if gain is not None:
            H[..., ix.scale_factor_error] = H[..., ix.scale_factor_error] + pi
    return h, H


def output(
    model: EkfModel, x: np.ndarray, *, gyro_angle: np.ndarray | float, pattern_angle: np.ndarray | float
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The corrected angle, its Jacobian and its readout-noise gain (module notes).

    Parameters
    ----------
    model, x, pattern_angle
        As in :func:`measurement`.
    gyro_angle : float or ndarray, shape (N,)
        Indicated angle alpha_g, rad.

    Returns
    -------
    angle : ndarray, shape () or (N,)
        alpha_hat = (alpha_g - e)/(1 + s) - pi(theta), rad (alpha_g - e for the four states).
    a : ndarray, shape (n,) or (N, n)
        d alpha_hat / dx.
    b : ndarray, shape () or (N,)
        d alpha_hat / d alpha_g = 1/(1 + s): the weight of the readout noise.
    """
    x = np.asarray(x, float)
    ix = model.state_index()
    gain, pi, dpi_dc, dpi_ds = _terms(model, x, pattern_angle)
    residual = np.asarray(gyro_angle, float) - x[..., ix.angle_error]
    a = np.zeros(x.shape)
    if gain is None:
        angle, b = residual, np.ones(residual.shape)
        a[..., ix.angle_error] = -1.0
    else:
        angle, b = residual / gain, 1.0 / gain
        a[..., ix.angle_error] = -b
        a[..., ix.scale_factor_error] = -angle * b
    if pi is not None:
        angle = angle - pi
        a[..., ix.pickoff_error_cos] = -dpi_dc
        a[..., ix.pickoff_error_sin] = -dpi_ds
    return angle, a, b


def output_moments(
    model: EkfModel,
    x: np.ndarray,
    P: np.ndarray,
    *,
    gyro_angle: np.ndarray,
    pattern_angle: np.ndarray,
    table_angle: np.ndarray,
    updated: np.ndarray,
    measurement_variance: np.ndarray | None = None,
    stationary_updated: np.ndarray | None = None,
) -> tuple[np.ndarray, np.ndarray]:
    """The corrected angle and its variance over samples (module notes).

    Parameters
    ----------
    model : EkfModel
        The filter's model.
    x : ndarray, shape (N, n)
        States (filtered or smoothed), SI.
    P : ndarray, shape (N, n, n) or (N, n)
        Their covariances; the diagonals suffice for a model without
        :data:`MEASUREMENT_SIDE_STATES`, per-row reference variances or stationary updates.
    gyro_angle, pattern_angle, table_angle : ndarray, shape (N,)
        alpha_g, theta_in and alpha_T of the samples, rad (alpha_T NaN where not known).
    updated : ndarray of bool, shape (N,)
        Where the sample's table measurement was used.
    measurement_variance : ndarray, shape (N,), optional
        R of each row's table measurement, rad^2 (a fix's own sigma); default the model's R.
    stationary_updated : ndarray of bool, shape (N,), optional
        Where a stationary row's update was used (:mod:`cvgnav.ekf_efforts`;
        its R is sigma_r^2 and its H the held angle's).

    Returns
    -------
    angle : ndarray, shape (N,)
        rad.
    variance : ndarray, shape (N,)
        rad^2.
    """
    angle, a, b = output(model, x, gyro_angle=gyro_angle, pattern_angle=pattern_angle)
    P = np.asarray(P, float)
    still = np.zeros(np.shape(updated), bool) if stationary_updated is None else np.asarray(stationary_updated, bool)
    plain = measurement_variance is None and not np.any(still)
    if plain and not any(model.index(name) >= 0 for name in MEASUREMENT_SIDE_STATES):
        diagonal = P if P.ndim == 2 else np.einsum("nii->ni", P)
        return angle, corrected_angle_variance(model, diagonal[:, model.index("angle_error")], updated)
    if P.ndim != 3:
        raise InputError("the corrected angle's sigma of this model needs the full covariances (keep_full=True)")
    table = np.where(still, 0.0, np.nan_to_num(table_angle))
    _, H = measurement(model, x, pattern_angle=pattern_angle, table_angle=table)
    if np.any(still):
        H[still, model.index("held_angle")] = 1.0
    readout = model.readout_noise**2
    R = np.full(np.shape(updated), model.measurement_variance) if measurement_variance is None else measurement_variance
    R = np.where(still, readout, R)
    Pa = np.einsum("nij,nj->ni", P, a)
    used = np.asarray(updated, bool) | still
    cross = np.where(used, 2.0 * b * np.einsum("ni,ni->n", Pa, H) * readout / R, 0.0)
    return angle, np.maximum(np.einsum("ni,ni->n", a, Pa) + b * b * readout + cross, 0.0)


def corrected_angle_variance(model: EkfModel, angle_error_variance: np.ndarray, updated: np.ndarray) -> np.ndarray:
    """Variance of the corrected angle for the four-state output alpha_g - e (module notes), rad^2.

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


# --- filterpy's hooks and the pure numpy update ------------------------------------------------------
def measurement_jacobian(
    x: np.ndarray, model: EkfModel | None = None, pattern_angle: float = 0.0, table_angle: float = 0.0
) -> np.ndarray:
    """H = dh/dx as filterpy's ``HJacobian`` wants it, shape (1, n).

    Parameters
    ----------
    x : ndarray, shape (n,)
        State, SI.
    model : EkfModel, optional
        The model; None: the four-state measurement h = e (H = [1, 0, ..., 0]).
    pattern_angle, table_angle : float
        theta_in and alpha_T of the sample, rad (:func:`measurement`).

    Returns
    -------
    ndarray, shape (1, n)
    """
    if model is None:
        H = np.zeros((1, np.asarray(x).shape[0]))
        H[0, ANGLE_ERROR_INDEX] = 1.0
        return H
    return measurement(model, x, pattern_angle=pattern_angle, table_angle=table_angle)[1][None, :]


def measurement_function(
    x: np.ndarray, model: EkfModel | None = None, pattern_angle: float = 0.0, table_angle: float = 0.0
) -> np.ndarray:
    """h(x), the predicted measurement, as filterpy's ``Hx`` wants it: a (1,) array, rad.

    Parameters
    ----------
    x : ndarray, shape (n,)
        State, SI.
    model : EkfModel, optional
        The model; None: h = e.
    pattern_angle, table_angle : float
        theta_in and alpha_T of the sample, rad.
    """
    if model is None:
        return np.asarray(x, float)[ANGLE_ERROR_INDEX : ANGLE_ERROR_INDEX + 1].copy()
    return np.atleast_1d(measurement(model, x, pattern_angle=pattern_angle, table_angle=table_angle)[0])


def innovation(
    x: np.ndarray,
    P: np.ndarray,
    z: float,
    model: EkfModel,
    *,
    pattern_angle: float = 0.0,
    table_angle: float = 0.0,
    measurement_variance: float | None = None,
) -> tuple[float, float]:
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
    pattern_angle, table_angle : float
        theta_in and alpha_T of the sample, rad (:func:`measurement`).
    measurement_variance : float, optional
        R of this sample (a fix's own sigma_r^2 + sigma_T,i^2), rad^2; default the model's.

    Returns
    -------
    y : float
        z - h(x), rad.
    S : float
        H P H^T + R, rad^2.
    """
    h, H = measurement(model, x, pattern_angle=pattern_angle, table_angle=table_angle)
    R = model.measurement_variance if measurement_variance is None else measurement_variance
    return float(z - h), float(H @ P @ H + R)


def update(
    x: np.ndarray,
    P: np.ndarray,
    z: float,
    model: EkfModel,
    *,
    pattern_angle: float = 0.0,
    table_angle: float = 0.0,
    measurement_variance: float | None = None,
) -> tuple[np.ndarray, np.ndarray, float, float]:
    r"""One measurement update, Joseph form, pure numpy.

    Parameters
    ----------
    x, P, z, model, pattern_angle, table_angle, measurement_variance
        As in :func:`innovation`: prior state (n,) and covariance (n, n), the
        measurement, the model, the sample's theta_in and alpha_T, its R.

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
    h, H = measurement(model, x, pattern_angle=pattern_angle, table_angle=table_angle)
    R = model.measurement_variance if measurement_variance is None else measurement_variance
    y, S = float(z - h), float(H @ P @ H + R)  # as innovation() gives them
    K = P @ H / S
    IKH = np.eye(x.shape[0]) - np.outer(K, H)
    return x + K * y, IKH @ P @ IKH.T + R * np.outer(K, K), y, S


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


# --- the same, one sample at a time (compiled, for the kernel) --------------------------------------
@njit(cache=True)
def _pickoff(x, theta_in, const, ix):
    """(pi, dpi/dp_c, dpi/dp_s) of one sample; zeros without the pickoff states."""
    if ix.pickoff_error_cos < 0:
        return 0.0, 0.0, 0.0
    k = const.bryan_factor
    s2 = math.sin(2.0 * theta_in)
    c2 = math.cos(2.0 * theta_in)
    return (x[ix.pickoff_error_cos] * s2 - x[ix.pickoff_error_sin] * c2) / k, s2 / k, -c2 / k


@njit(cache=True)
def quadratic(P: np.ndarray, u: np.ndarray, v: np.ndarray) -> float:
    """u^T P v, compiled.

    Parameters
    ----------
    P : ndarray, shape (n, n)
        A matrix.
    u, v : ndarray, shape (n,)
        Vectors.

    Returns
    -------
    float
    """
    n = u.shape[0]
    acc = 0.0
    for a in range(n):
        row = 0.0
        for b in range(n):
            row += P[a, b] * v[b]
        acc += u[a] * row
    return acc


@njit(cache=True)
def measurement_row(
    x: np.ndarray, theta_in: float, table: float, const: KernelConstants, ix: StateIndex, H: np.ndarray
) -> float:
    """h(x) of one sample, with H (n,) written in place: :func:`measurement`, compiled.

    Parameters
    ----------
    x : ndarray, shape (n,)
        State, SI.
    theta_in, table : float
        The sample's measured pattern angle and table angle, rad.
    const : KernelConstants
        :meth:`EkfModel.kernel_constants`.
    ix : StateIndex
        :meth:`EkfModel.state_index`.
    H : ndarray, shape (n,)
        Overwritten with dh/dx.

    Returns
    -------
    float
        h(x), rad.
    """
    for j in range(H.shape[0]):
        H[j] = 0.0
    H[ix.angle_error] = 1.0
    h = x[ix.angle_error]
    gain = 1.0
    if ix.scale_factor_error >= 0:
        gain = 1.0 + x[ix.scale_factor_error]
        h += x[ix.scale_factor_error] * table
        H[ix.scale_factor_error] = table
    if ix.pickoff_error_cos >= 0:
        pi, dpi_dc, dpi_ds = _pickoff(x, theta_in, const, ix)
        h += gain * pi
        H[ix.pickoff_error_cos] = gain * dpi_dc
        H[ix.pickoff_error_sin] = gain * dpi_ds
        if ix.scale_factor_error >= 0:
            H[ix.scale_factor_error] += pi
    return h


@njit(cache=True)
def output_row(
    x: np.ndarray, gyro: float, theta_in: float, const: KernelConstants, ix: StateIndex, a: np.ndarray
) -> tuple[float, float]:
    """The corrected angle of one sample and b, with a (n,) written in place: :func:`output`, compiled.

    Parameters
    ----------
    x, const, ix
        As in :func:`measurement_row`.
    gyro, theta_in : float
        The sample's indicated angle and measured pattern angle, rad.
    a : ndarray, shape (n,)
        Overwritten with d alpha_hat / dx.

    Returns
    -------
    angle : float
        rad.
    b : float
        d alpha_hat / d alpha_g.
    """
    for j in range(a.shape[0]):
        a[j] = 0.0
    angle = gyro - x[ix.angle_error]
    b = 1.0
    a[ix.angle_error] = -1.0
    if ix.scale_factor_error >= 0:
        b = 1.0 / (1.0 + x[ix.scale_factor_error])
        angle = angle / (1.0 + x[ix.scale_factor_error])
        a[ix.angle_error] = -b
        a[ix.scale_factor_error] = -angle * b
    if ix.pickoff_error_cos >= 0:
        pi, dpi_dc, dpi_ds = _pickoff(x, theta_in, const, ix)
        angle -= pi
        a[ix.pickoff_error_cos] = -dpi_dc
        a[ix.pickoff_error_sin] = -dpi_ds
    return angle, b


@njit(cache=True)
def output_row_variance(
    P: np.ndarray, a: np.ndarray, b: float, H: np.ndarray, updated: bool, const: KernelConstants
) -> float:
    """Variance of one sample's corrected angle (module notes), compiled, rad^2.

    Parameters
    ----------
    P : ndarray, shape (n, n)
        Posterior covariance.
    a : ndarray, shape (n,)
        d alpha_hat / dx (:func:`output_row`).
    b : float
        d alpha_hat / d alpha_g.
    H : ndarray, shape (n,)
        dh/dx at the posterior (:func:`measurement_row`); read only when ``updated``.
    updated : bool
        Whether the sample's measurement was used.
    const : KernelConstants
        sigma_r^2 and R.

    Returns
    -------
    float
    """
    var = quadratic(P, a, a) + b * b * const.readout_variance
    if updated:
        var += 2.0 * b * quadratic(P, H, a) * const.readout_variance / const.measurement_variance
    return max(var, 0.0)
