r"""The estimated bias rate of one sample, compiled: the rate error of the indicated angle and its variance.

Bias rate
---------
The filter's process (:mod:`cvgnav.ekf_process`) integrates, between
samples, the rate of the angle error e (indicated minus true case angle, in
indicated units):

.. math::

    r(x, \theta) = \dot e
      = w\,(1 + s_f)\,B(a) + D,\qquad w = -\frac{1}{2k},

    B(a) = c \sin 2a - s \cos 2a + c_4 \sin 4a - s_4 \cos 4a,\qquad
    a = \theta_o + (1 + \varepsilon)(\theta - \theta_o)

with theta the measured pattern angle of the sample (rad), theta_o the
model's ``theta_origin``, and each optional term only when its state is on
(c4, s4: ``harmonic4``; epsilon: ``bryan_factor_error``; s_f:
``scale_factor_error``, whose (1 + s_f) multiplies the bias term because e
is counted in indicated units). It is the limit of the transition's
(f_e(x) - e)/dt as dt -> 0 (:func:`cvgnav.ekf_process.transition` with
theta_0 = theta_1 = theta; ``tests/test_navigation.py`` checks it against a
finite difference of the transition). Sign: r > 0 when the indicated angle
runs ahead of the true case angle, so the true rate is the indicated rate
minus r. The pickoff states (p_c, p_s) do not enter r: the pickoff error is
a readout error of the angle, not integrated.

Variance
--------
Linearised about the estimate, the error of r_hat = r(x_hat, theta_m) is
g (x_hat - x) + r_theta (theta_m - theta), g = dr/dx, r_theta = dr/dtheta:

.. math::

    \sigma_r^2 = g P g^T + r_\theta^2 \sigma_\theta^2,\qquad
    r_\theta = w (1 + s_f)(1 + \varepsilon) B'(a),\quad
    B'(a) = 2(c \cos 2a + s \sin 2a) + 4(c_4 \cos 4a + s_4 \sin 4a)

with the full covariance P (cross terms included) and sigma_theta^2 the
variance of the measured pattern angle: the readout noise in pattern-angle
units, (k sigma_r)^2 = ``KernelConstants.theta_noise ** 2`` (theta = -k
alpha_g, DESIGN 2.4). Gradient: g_c = w(1 + s_f) sin 2a, g_s = -w(1 + s_f)
cos 2a, g_D = 1, g_c4 = w(1 + s_f) sin 4a, g_s4 = -w(1 + s_f) cos 4a,
g_epsilon = w(1 + s_f) B'(a)(theta - theta_o), g_sf = w B(a), g_e = g_p = 0.

At an updated sample the state's error and the pattern angle's noise are
correlated (both hold the sample's readout noise): cov(x_hat - x, theta_m -
theta) = -k K sigma_r^2 with the gain K, which adds 2 r_theta g . (-k K
sigma_r^2) to the variance; :func:`bias_rate_readout_cross` gives that term
(:mod:`cvgnav.navigation`, docs/navigation.md).
"""

from __future__ import annotations

import math
from collections import namedtuple

import numpy as np
from numba import njit

from cvgnav.ekf_efforts import stationary_row
from cvgnav.ekf_measure import measurement_row, output_row
from cvgnav.ekf_model import KernelConstants, StateIndex
from cvgnav.ekf_temperature import bias_rate_variance_at, effective_state, temperature_jacobian

__all__ = [
    "bias_rate_gradient",
    "bias_rate_row",
    "bias_rate_row_into",
    "bias_rate_moments",
    "bias_rate_moments_at",
    "bias_rate_readout_cross",
    "bias_rates",
    "RunArrays",
    "update_row",
    "error_rows",
    "transition_products",
]


@njit(cache=True, inline="always")  # inlined in the kernel loop (cvgnav.ekf_kernel)
def bias_rate_gradient(
    x: np.ndarray, theta: float, const: KernelConstants, ix: StateIndex, g: np.ndarray
) -> tuple[float, float]:
    """The bias rate r(x, theta), with g = dr/dx (n,) written in place, and dr/dtheta (module notes).

    Parameters
    ----------
    x : ndarray, shape (n,)
        State, SI.
    theta : float
        Measured pattern angle of the sample, rad.
    const : KernelConstants
        :meth:`cvgnav.ekf_model.EkfModel.kernel_constants` (k, theta_origin).
    ix : StateIndex
        :meth:`cvgnav.ekf_model.EkfModel.state_index` (-1: state absent).
    g : ndarray, shape (n,)
        Overwritten with dr/dx (SI: 1/s per unit of each state).

    Returns
    -------
    rate : float
        r, rad/s.
    rate_theta : float
        dr/dtheta, 1/s.
    """
    for j in range(g.shape[0]):
        g[j] = 0.0
    origin = const.theta_origin
    gain = 1.0 + x[ix.bryan_factor_error] if ix.bryan_factor_error >= 0 else 1.0
    a = origin + gain * (theta - origin)
    w0 = -0.5 / const.bryan_factor
    w = w0 * (1.0 + x[ix.scale_factor_error]) if ix.scale_factor_error >= 0 else w0
    c = x[ix.damping_mismatch_cos]
    s = x[ix.damping_mismatch_sin]
    s2 = math.sin(2.0 * a)
    c2 = math.cos(2.0 * a)
    bias = c * s2 - s * c2
    slope = 2.0 * (c * c2 + s * s2)  # dB/da
    g[ix.damping_mismatch_cos] = w * s2
    g[ix.damping_mismatch_sin] = -w * c2
    g[ix.drift] = 1.0
    if ix.harmonic4_cos >= 0:
        c4 = x[ix.harmonic4_cos]
        s4 = x[ix.harmonic4_sin]
        s_4 = math.sin(4.0 * a)
        c_4 = math.cos(4.0 * a)
        bias += c4 * s_4 - s4 * c_4
        slope += 4.0 * (c4 * c_4 + s4 * s_4)
        g[ix.harmonic4_cos] = w * s_4
        g[ix.harmonic4_sin] = -w * c_4
    if ix.bryan_factor_error >= 0:
        g[ix.bryan_factor_error] = w * slope * (theta - origin)
    if ix.scale_factor_error >= 0:
        g[ix.scale_factor_error] = w0 * bias
    return w * bias + x[ix.drift], w * slope * gain


@njit(cache=True)
def bias_rate_row_into(
    x: np.ndarray,
    P: np.ndarray,
    theta: float,
    theta_variance: float,
    const: KernelConstants,
    ix: StateIndex,
    g: np.ndarray,
) -> tuple[float, float]:
    """:func:`bias_rate_row` with a caller's scratch vector ``g`` (n,), which it leaves holding dr/dx.

    Parameters
    ----------
    x, P, theta, theta_variance, const, ix
        As in :func:`bias_rate_row`.
    g : ndarray, shape (n,)
        Overwritten with dr/dx.

    Returns
    -------
    rate, variance : float
        rad/s and (rad/s)^2.
    """
    rate, variance, _ = bias_rate_moments(x, P, theta, theta_variance, const, ix, g)
    return rate, variance


@njit(cache=True, inline="always")
def bias_rate_moments(
    x: np.ndarray,
    P: np.ndarray,
    theta: float,
    theta_variance: float,
    const: KernelConstants,
    ix: StateIndex,
    g: np.ndarray,
) -> tuple[float, float, float]:
    """:func:`bias_rate_row_into` with dr/dtheta too (the kernel's readout cross term needs it), in one evaluation.

    Parameters
    ----------
    x, P, theta, theta_variance, const, ix
        As in :func:`bias_rate_row`.
    g : ndarray, shape (n,)
        Overwritten with dr/dx.

    Returns
    -------
    rate, variance, rate_theta : float
        rad/s, (rad/s)^2 and 1/s.
    """
    rate, rate_theta = bias_rate_gradient(x, theta, const, ix, g)
    return rate, bias_rate_variance_at(P, g, rate_theta, theta_variance), rate_theta


@njit(cache=True)
def bias_rate_moments_at(
    x: np.ndarray,
    P: np.ndarray,
    theta: float,
    theta_variance: float,
    const: KernelConstants,
    ix: StateIndex,
    g: np.ndarray,
    offset: float,
    xe: np.ndarray,
) -> tuple[float, float, float]:
    """:func:`bias_rate_moments` at the row's temperature (the model's temperature coefficients; compiled).

    The rate at the phasor (c + c_T dT, s + s_T dT) and g extended by
    dr/dc_T = dT dr/dc (:mod:`cvgnav.ekf_temperature`).

    Parameters
    ----------
    x, P, theta, theta_variance, const, ix, g
        As in :func:`bias_rate_moments`.
    offset : float
        The row's Delta T, K.
    xe : ndarray, shape (n,)
        Scratch (the effective state).

    Returns
    -------
    rate, variance, rate_theta : float
    """
    effective_state(x, offset, ix, xe, False)
    rate, rate_theta = bias_rate_gradient(xe, theta, const, ix, g)
    temperature_jacobian(g, offset, ix, False)
    return rate, bias_rate_variance_at(P, g, rate_theta, theta_variance), rate_theta


@njit(cache=True)
def bias_rate_row(
    x: np.ndarray, P: np.ndarray, theta: float, theta_variance: float, const: KernelConstants, ix: StateIndex
) -> tuple[float, float]:
    """Estimated rate error of the indicated angle at one sample and its variance (module notes), compiled.

    Parameters
    ----------
    x : ndarray, shape (n,)
        State estimate (the sample's posterior), SI.
    P : ndarray, shape (n, n)
        Its full covariance.
    theta : float
        The sample's measured pattern angle (the filter's input), rad.
    theta_variance : float
        Variance of that pattern angle, rad^2: (k sigma_r)^2, i.e.
        ``const.theta_noise ** 2``.
    const : KernelConstants
        :meth:`cvgnav.ekf_model.EkfModel.kernel_constants`.
    ix : StateIndex
        :meth:`cvgnav.ekf_model.EkfModel.state_index` (-1: state absent).

    Returns
    -------
    rate : float
        r = w (1 + s_f) B(a) + D, rad/s: the indicated angle's rate minus the true rate.
    variance : float
        g P g^T + (dr/dtheta)^2 theta_variance, (rad/s)^2.
    """
    return bias_rate_row_into(x, P, theta, theta_variance, const, ix, np.empty(x.shape[0]))


@njit(cache=True, inline="always")
def bias_rate_readout_cross(g: np.ndarray, rate_theta: float, gain: np.ndarray, const: KernelConstants) -> float:
    """The variance term of an updated sample from the readout noise shared by x_hat and theta (module notes).

    Parameters
    ----------
    g : ndarray, shape (n,)
        dr/dx (:func:`bias_rate_gradient`).
    rate_theta : float
        dr/dtheta, 1/s.
    gain : ndarray, shape (n,)
        The sample's Kalman gain K = P^- H^T / S (rad^-1 times state units); zeros if not updated.
    const : KernelConstants
        k and sigma_r^2.

    Returns
    -------
    float
        2 r_theta g . cov(x_hat - x, theta_m - theta) = -2 k sigma_r^2 r_theta g . K, (rad/s)^2.
    """
    acc = 0.0
    for a in range(g.shape[0]):
        acc += g[a] * gain[a]
    return -2.0 * const.bryan_factor * const.readout_variance * rate_theta * acc


@njit(cache=True)
def bias_rates(
    x: np.ndarray,
    P: np.ndarray,
    theta: np.ndarray,
    theta_variance: float,
    const: KernelConstants,
    ix: StateIndex,
    rate: np.ndarray,
    variance: np.ndarray,
) -> None:
    """:func:`bias_rate_row` over samples, compiled; ``rate`` and ``variance`` (N,) written in place.

    Parameters
    ----------
    x : ndarray, shape (N, n)
        State estimates, SI.
    P : ndarray, shape (N, n, n)
        Their full covariances.
    theta : ndarray, shape (N,)
        Measured pattern angles, rad.
    theta_variance : float
        rad^2, as in :func:`bias_rate_row`.
    const, ix
        As in :func:`bias_rate_row`.
    rate, variance : ndarray, shape (N,)
        Overwritten: rad/s and (rad/s)^2.
    """
    g = np.empty(x.shape[1])
    for i in range(x.shape[0]):
        rate[i], variance[i] = bias_rate_row_into(x[i], P[i], theta[i], theta_variance, const, ix, g)


# --- the error propagation of the filter's run (cvgnav.navigation) ----------------------------------
RunArrays = namedtuple(
    "RunArrays",
    (
        "x",
        "P",
        "x_prior",
        "P_prior",
        "F",
        "gyro",
        "theta",
        "table",
        "table_updated",
        "reference_variance",
        "innovation_variance",
        "effort_updated",
        "stationary_updated",
        "stationary_variance",
        "pickoff_theta",
        "temperature_offset",
    ),
)
RunArrays.__doc__ = """A kept filter run's arrays, as :func:`update_row` reads them (SI; N samples, n states).

x, P, x_prior, P_prior, F: posterior and prior states and covariances, transition
Jacobians (N, n) or (N, n, n); gyro, theta, table (N,): indicated, measured pattern and table
angles (table 0 where absent); table_updated (N,) bool; reference_variance (N,): R of the
row's table measurement; innovation_variance (N,): its S (1 where not updated);
effort_updated (N,) bool: an effort measurement was used on the row; stationary_updated (N,)
bool; stationary_variance (N,): the stationary update's S (1 where not used); pickoff_theta
(N,): the pattern angle of the pickoff term (:mod:`cvgnav.ekf_pickoff_angle`; theta without it);
temperature_offset (N,): the row's Delta T of the temperature coefficients (K; 0 without them).
"""


@njit(cache=True)
def _gain(P, H, S, K):
    n = H.shape[0]
    for a in range(n):
        acc = 0.0
        for b in range(n):
            acc += P[a, b] * H[b]
        K[a] = acc / S


@njit(cache=True)
def update_row(
    m: int, run: RunArrays, const: KernelConstants, ix: StateIndex, U: np.ndarray, cv: np.ndarray, H: np.ndarray
) -> bool:
    """The update of sample m as x_tilde^+ = U x_tilde^- + ..., and cov(x_tilde^+, v_r) of its readout noise.

    A row's updates (the efforts, then the table or a stationary row,
    sequential Joseph updates with the optimal gain) give x - x_hat^+ =
    U (x - x_hat^-) + (noise of this row), U = prod (I - K_s H_s). With only
    the table (or only a stationary row) U = I - K H with the update's own
    gain K = P^- H^T / S (H at the prior); with an effort update too, U =
    P^+ (P^-)^-1 (the product of optimal updates, solved on the correlation
    scale). The readout noise v_r of the row enters through its last update
    (table or stationary, measured z = alpha_g - ...): cov(x_tilde^+, v_r) =
    -K_last sigma_r^2, K_last = P^+ H^T / R (the optimal gain after the
    fact), 0 without such an update.

    Parameters
    ----------
    m : int
        The sample.
    run : RunArrays
        The kept run.
    const, ix
        As in :func:`bias_rate_row`.
    U : ndarray, shape (n, n)
        Overwritten with the update's factor (the identity without an update).
    cv : ndarray, shape (n,)
        Overwritten with cov(x - x_hat^+, v_r), rad^2 times state units.
    H : ndarray, shape (n,)
        Scratch.

    Returns
    -------
    bool
        Whether the row had any update.
    """
    n = H.shape[0]
    readout = const.readout_variance
    K = np.empty(n)
    for a in range(n):
        cv[a] = 0.0
        for b in range(n):
            U[a, b] = 1.0 if a == b else 0.0
    table, still, effort = run.table_updated[m], run.stationary_updated[m], run.effort_updated[m]
    if not (table or still or effort):
        return False
    if effort:
        Pm = run.P_prior[m]
        d = np.empty(n)
        for a in range(n):
            d[a] = math.sqrt(Pm[a, a]) if Pm[a, a] > 0.0 else 1.0
        C = np.empty((n, n))
        B = np.empty((n, n))
        for a in range(n):
            for b in range(n):
                C[a, b] = Pm[a, b] / (d[a] * d[b])
                B[a, b] = run.P[m, a, b] / d[a]
        Y = np.linalg.solve(C, B)  # U^T = (P^-)^-1 P^+ = D^-1 C^-1 D^-1 P^+
        for a in range(n):
            for b in range(n):
                U[b, a] = Y[a, b] / d[a]
        if table or still:
            if table:
                measurement_row(run.x[m], run.pickoff_theta[m], run.table[m], const, ix, H)
                _gain(run.P[m], H, run.reference_variance[m], K)
            else:
                stationary_row(run.x[m], run.pickoff_theta[m], const, ix, H)
                _gain(run.P[m], H, readout, K)
            for a in range(n):
                cv[a] = -K[a] * readout
        return True
    if table:
        measurement_row(run.x_prior[m], run.pickoff_theta[m], run.table[m], const, ix, H)
        _gain(run.P_prior[m], H, run.innovation_variance[m], K)
    else:
        stationary_row(run.x_prior[m], run.pickoff_theta[m], const, ix, H)
        _gain(run.P_prior[m], H, run.stationary_variance[m], K)
    for a in range(n):
        cv[a] = -K[a] * readout
        for b in range(n):
            U[a, b] -= K[a] * H[b]
    return True


@njit(cache=True)
def transition_products(
    run: RunArrays, const: KernelConstants, ix: StateIndex, indices: np.ndarray, Phi: np.ndarray
) -> None:
    """Phi[l] = prod over m in (indices[l], indices[l + 1]] of U_m F_m, later factors left; in place.

    The filter's posterior error obeys x_m - x_hat_m = U_m F_m (x_{m-1} -
    x_hat_{m-1}) + (noise of step and row m, independent of the past), U_m
    the row's update factor (:func:`update_row`, the identity without an
    update), so cov(x_j - x_hat_j, x_i - x_hat_i) = Phi_{j,i} P_i.

    Parameters
    ----------
    run : RunArrays
        The kept run.
    const, ix
        As in :func:`bias_rate_row`.
    indices : ndarray of int, shape (m,)
        Strictly increasing sample indices.
    Phi : ndarray, shape (m - 1, n, n)
        Overwritten.
    """
    n = run.F.shape[1]
    H = np.empty(n)
    cv = np.empty(n)
    U = np.empty((n, n))
    A = np.empty((n, n))
    acc = np.empty((n, n))
    nxt = np.empty((n, n))
    for seg in range(indices.shape[0] - 1):
        for a in range(n):
            for b in range(n):
                acc[a, b] = 1.0 if a == b else 0.0
        for m in range(indices[seg] + 1, indices[seg + 1] + 1):
            if update_row(m, run, const, ix, U, cv, H):
                for a in range(n):
                    for b in range(n):
                        v = 0.0
                        for c in range(n):
                            v += U[a, c] * run.F[m, c, b]
                        A[a, b] = v
            else:
                for a in range(n):
                    for b in range(n):
                        A[a, b] = run.F[m, a, b]
            for a in range(n):
                for b in range(n):
                    v = 0.0
                    for c in range(n):
                        v += A[a, c] * acc[c, b]
                    nxt[a, b] = v
            for a in range(n):
                for b in range(n):
                    acc[a, b] = nxt[a, b]
        for a in range(n):
            for b in range(n):
                Phi[seg, a, b] = acc[a, b]


@njit(cache=True)
def error_rows(
    run: RunArrays,
    const: KernelConstants,
    ix: StateIndex,
    indices: np.ndarray,
    angle: np.ndarray,
    rate: np.ndarray,
    W: np.ndarray,
    beta: np.ndarray,
    M: np.ndarray,
    C: np.ndarray,
) -> None:
    """How the output's and the bias rate's errors load on the state error and the readout noise, per index.

    With x_tilde = x - x_hat and the sample's readout noise v_r, the errors
    of the corrected angle and of the bias rate are w = W x_tilde + beta v_r:
    W = -(a; g), beta = (b; -k r_theta) (theta_m - theta = -k v_r). With c =
    cov(x_tilde, v_r) (:func:`update_row`), M = cov(x_tilde, w) = P W^T + c
    beta^T and C = cov(w) = W M + beta (W c)^T + sigma_r^2 beta beta^T.

    Parameters
    ----------
    run : RunArrays
        The kept run.
    const, ix
        As in :func:`bias_rate_row`.
    indices : ndarray of int, shape (m,)
        Sample indices.
    angle, rate : ndarray, shape (m,)
        Overwritten: the corrected angle (rad) and the bias rate (rad/s).
    W : ndarray, shape (m, 2, n)
        Overwritten.
    beta : ndarray, shape (m, 2)
        Overwritten.
    M : ndarray, shape (m, n, 2)
        Overwritten: cov(x_tilde, w).
    C : ndarray, shape (m, 2, 2)
        Overwritten: cov(w), rad^2, rad^2/s, (rad/s)^2.
    """
    n = run.x.shape[1]
    a_out = np.empty(n)
    xe = np.empty(n)
    g = np.empty(n)
    H = np.empty(n)
    cv = np.empty(n)
    U = np.empty((n, n))
    readout = const.readout_variance
    for l in range(indices.shape[0]):
        i = indices[l]
        angle[l], b = output_row(run.x[i], run.gyro[i], run.pickoff_theta[i], const, ix, a_out)
        if ix.damping_mismatch_temperature_cos >= 0:  # at the row's temperature (cvgnav.ekf_temperature)
            effective_state(run.x[i], run.temperature_offset[i], ix, xe, False)
            rate[l], rate_theta = bias_rate_gradient(xe, run.theta[i], const, ix, g)
            temperature_jacobian(g, run.temperature_offset[i], ix, False)
        else:
            rate[l], rate_theta = bias_rate_gradient(run.x[i], run.theta[i], const, ix, g)
        for a in range(n):
            W[l, 0, a] = -a_out[a]
            W[l, 1, a] = -g[a]
        beta[l, 0] = b
        beta[l, 1] = -const.bryan_factor * rate_theta
        update_row(i, run, const, ix, U, cv, H)
        for a in range(n):
            for p in range(2):
                acc = 0.0
                for c in range(n):
                    acc += run.P[i, a, c] * W[l, p, c]
                M[l, a, p] = acc + cv[a] * beta[l, p]
        for p in range(2):
            wcv = 0.0
            for c in range(n):
                wcv += W[l, p, c] * cv[c]
            for q in range(2):
                acc = 0.0
                for c in range(n):
                    acc += W[l, q, c] * M[l, c, p]
                C[l, q, p] = acc + beta[l, q] * wcv
        for p in range(2):
            for q in range(2):
                C[l, p, q] += readout * beta[l, p] * beta[l, q]
