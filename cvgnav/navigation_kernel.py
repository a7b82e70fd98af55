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

import numpy as np
from numba import njit

from cvgnav.ekf_model import KernelConstants, StateIndex

__all__ = ["bias_rate_gradient", "bias_rate_row", "bias_rate_row_into", "bias_rate_readout_cross", "bias_rates"]


@njit(cache=True)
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
    rate, rate_theta = bias_rate_gradient(x, theta, const, ix, g)
    n = g.shape[0]
    var = 0.0
    for a in range(n):
        if g[a] == 0.0:
            continue
        row = 0.0
        for b in range(n):
            row += P[a, b] * g[b]
        var += g[a] * row
    var += rate_theta * rate_theta * theta_variance
    return rate, max(var, 0.0)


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


@njit(cache=True)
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
