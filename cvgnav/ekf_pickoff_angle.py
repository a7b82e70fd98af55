r"""The pattern angle at which the readout's angle error (the pickoff term) is evaluated.

Why not the sample's own measured pattern angle
    The pickoff term of the measurement, pi(theta) = (p_c sin 2 theta - p_s
    cos 2 theta)/k (:mod:`cvgnav.ekf_measure`), is a function of the true
    pattern angle. The logged theta_m carries the readout noise of the same
    sample as the indicated angle: theta_m = -k alpha_g + const, so theta_m -
    theta = -k n with n the indicated angle's readout noise (exactly so in
    the simulator's logs). Evaluated at theta_m, the term is pi(theta) - k n
    pi'(theta) and the table comparison's innovation holds

    .. math::

        y = n \bigl(1 + 2 (p_c \cos 2\theta + p_s \sin 2\theta)\bigr) + \dots

    a regression on a noisy regressor: a (p_c, p_s) of about -1/2 along
    the mean of (cos 2 theta, sin 2 theta) over the log cancels part of the
    readout noise itself. Where theta sweeps many cycles that mean is ~0 and
    nothing happens; at a low rate (3 deg/s for 120 s: 135 deg of theta) the
    likelihood rose by 100 (pickoff alone) to 7 700 (with the 4 theta
    harmonic, whose drift states absorb the large deterministic part of such
    a pickoff term), the model selection took both, delta came out 0.76-0.9,
    Delta(1/tau) 2.4 times too large, the corrected output 0.86 times the
    readout-noise floor (it subtracted noise) and the filter inconsistent.
    With theta's noise made independent of n (the same log), the selection
    kept the base model, consistent, Delta(1/tau) right.

The pattern angle extrapolated from the two samples before
    So the term is evaluated at

    .. math::

        \tilde\theta_k = \theta_{k-1} + (\theta_{k-1} - \theta_{k-2})
            \frac{t_k - t_{k-1}}{t_{k-1} - t_{k-2}},

    whose noise, (1 + r) v_{k-1} - r v_{k-2} with r the ratio of the steps
    (variance 5 (k sigma_r)^2 at uniform steps), is independent of the row's
    n. It needs no threshold and one more carried value,
    ``pattern_angle_before`` = theta_{k-2} (:class:`cvgnav.ekf_kernel.KernelCarry`,
    :class:`cvgnav.ekf_run.FilterState`); filterpy's ``predict(u)`` has
    theta_{k-1} as u[1] and keeps the u[1] and the step of the call before. So
    the compiled kernel, the python paths, an engineer's own filterpy loop,
    chunks and online steps give the same numbers to the last bit. (A rate
    from the dropout bridge's anchors would not: they switch on absolute-time
    thresholds, which a loop that knows only dt cannot reproduce.)

    Its bias is the curvature's: theta_tilde - theta = -theta'' dt (dt +
    dt_prev)/2 to second order, theta'' = -k dOmega/dt: 1.7e-6 rad of
    theta for a sine 120 +- 90 deg/s of period 10 s at 500 Hz (57 deg/s^2),
    and the pickoff term's error 2|p|/k times that, 5e-8 rad for delta = 1 %.
    theta_{k-1} alone lags by -theta' dt = k Omega dt (0.14 deg at 180 deg/s
    and 500 Hz): at a constant rate that turns the 2 theta sinusoid by 2
    theta' dt, which (p_c, p_s) absorb, so theta_g came out k Omega dt off.
    Measured for delta = 1 % at 20 deg on that sine (60 s at 500 Hz,
    reference 0-20 s, RMS over 20-60 s, seeds 1-8): theta_{k-1} gave theta_g
    +0.13 deg off (1.9 sigma on average) and RMS 1.0078 sigma_r; the
    extrapolation 0.07 sigma and 1.0061 (the sample's own theta: 0.07 sigma,
    1.0061); delta 0.00994-0.01006 with all three.

    The price of the independent noise: the term's own noise, 2|p| sqrt(5)
    sigma_r |cos 2(theta - theta_g)| (2.2 % of sigma_r for delta = 1 %: 2.5e-4
    of the output variance), and correlations of the innovations at lags one
    and two of about 2 delta and delta times cos 2(theta - theta_g) (0.4 % and
    0.2 % for the issue's 0.2 %), which a spurious large p pays for in the
    likelihood instead of cancelling noise.

    The first sample (no earlier one) and the first after a dropout
    (:func:`cvgnav.ekf_bridge.is_dropout`: theta_{k-1} is a gap away) take
    their own theta_k, the second sample theta_{k-1}: one row each. The
    second row after a dropout extrapolates with the gap's mean rate, for one
    step.

The process: the drift at the pickoff-corrected theta
    The drift is a function of the true pattern angle, and the logged one
    carries the pickoff's angle error too: theta_m = theta - (delta/2) sin
    2(theta - theta_g) + v (docs/error_model.md 2), so with the pickoff states
    the process takes theta = theta_m + p_c sin 2 theta_m - p_s cos 2 theta_m
    (:func:`drift_angle`, at the estimate before the step; its Jacobian in p
    is left out of F, second order). At theta_m the drift's error, Delta
    cos 2(theta - theta_tau) (delta/2) sin 2(theta - theta_g), integrates over
    a cycle of 2 theta to about Delta delta / (4 k Omega) of angle against the
    pickoff term's delta / (2k): a part Delta / (2 Omega) of it, 10 % at 4
    deg/s. Measured (sine 4 +- 2.5 deg/s, period 40 s, 120 s at 500 Hz,
    delta = 0.2 % at 20 deg, ``model=base+pickoff_error``, seeds 1-3): delta
    0.00220-0.00229 +- 0.000115 at theta_m (2.1 sigma high on average),
    0.00203-0.00212 with the log's theta replaced by the true one plus its
    noise, 0.00191-0.00225 with :func:`drift_angle`; on a sine 120 +- 90 deg/s
    0.00199-0.00201 +- 0.000013 either way.
    The readout noise of theta enters the drift only through dt (Delta dt n
    / 2, 3e-5 n at 500 Hz), which is in Q.
"""

from __future__ import annotations

import math
from typing import TYPE_CHECKING

import numpy as np
from numba import njit

from cvgnav.ekf_bridge import is_dropout

if TYPE_CHECKING:  # the kernel imports this module
    from cvgnav.ekf_kernel import KernelCarry
    from cvgnav.ekf_model import EkfModel, StateIndex
    from cvgnav.ekf_run import FilterState

__all__ = [
    "extrapolated_angle",
    "pickoff_angles",
    "pickoff_angles_into",
    "pattern_angle_before",
    "run_pickoff_angles",
    "drift_angle",
]


@njit(cache=True, inline="always")  # inlined in the kernel loop (cvgnav.ekf_kernel)
def drift_angle(theta: float, x: np.ndarray, ix: StateIndex) -> float:
    """The pattern angle the process's drift is evaluated at: the measured one with the pickoff's error removed, rad.

    Parameters
    ----------
    theta : float
        Measured pattern angle theta_m, rad.
    x : ndarray, shape (n,)
        The state (its p_c, p_s are read).
    ix : StateIndex
        :meth:`cvgnav.ekf_model.EkfModel.state_index`.

    Returns
    -------
    float
        theta_m + p_c sin 2 theta_m - p_s cos 2 theta_m (module notes); theta_m itself
        without the pickoff states.
    """
    if ix.pickoff_error_cos < 0:
        return theta
    return theta + x[ix.pickoff_error_cos] * math.sin(2.0 * theta) - x[ix.pickoff_error_sin] * math.cos(2.0 * theta)


@njit(cache=True)
def extrapolated_angle(theta1: float, theta0: float, dt: float, last_step: float) -> float:
    """theta_tilde from the two samples before (module notes), rad.

    Parameters
    ----------
    theta1, theta0 : float
        theta_{k-1} and theta_{k-2}, rad.
    dt, last_step : float
        t_k - t_{k-1} and t_{k-1} - t_{k-2}, s.

    Returns
    -------
    float
        theta1 + (theta1 - theta0) dt / last_step.
    """
    return theta1 + (theta1 - theta0) * (dt / last_step)


@njit(cache=True)
def pickoff_angles(t: np.ndarray, theta: np.ndarray, carry: KernelCarry, gap: float) -> np.ndarray:
    """The pattern angle theta_tilde of each row's pickoff term (module notes), compiled.

    Parameters
    ----------
    t, theta : ndarray, shape (N,)
        Sample times (s) and measured pattern angles (rad).
    carry : KernelCarry
        The kernel's carried scalars before the first row
        (:meth:`cvgnav.ekf_run.FilterState.kernel_carry`): ``time``,
        ``pattern_angle``, ``pattern_angle_before`` and ``last_step`` are read.
    gap : float
        :attr:`cvgnav.ekf_model.EkfModel.bridge_gap`, s.

    Returns
    -------
    ndarray, shape (N,)
        theta_tilde, rad; theta_k at the first row and after a dropout, theta_{k-1} at the second.
    """
    out = np.empty(t.shape[0])
    pickoff_angles_into(t, theta, carry, gap, out)
    return out


@njit(cache=True)
def pickoff_angles_into(t: np.ndarray, theta: np.ndarray, carry: KernelCarry, gap: float, out: np.ndarray) -> None:
    """:func:`pickoff_angles` into a caller's ``out`` (N,): no allocation (the online step).

    Parameters
    ----------
    t, theta, carry, gap
        As in :func:`pickoff_angles`.
    out : ndarray, shape (N,)
        Overwritten with theta_tilde, rad.
    """
    t_prev, theta_prev, last_step = carry.time, carry.pattern_angle, carry.last_step
    before = carry.pattern_angle_before
    for i in range(t.shape[0]):
        if math.isnan(t_prev):
            out[i] = theta[i]
        else:
            dt = t[i] - t_prev
            if is_dropout(dt, last_step, gap):
                out[i] = theta[i]
            elif math.isnan(before):
                out[i] = theta_prev
            else:
                out[i] = extrapolated_angle(theta_prev, before, dt, last_step)
            last_step = dt
        before, t_prev, theta_prev = theta_prev, t[i], theta[i]


@njit(cache=True)
def pattern_angle_before(theta: np.ndarray, carry: KernelCarry) -> float:
    """theta_{k-2} after a chunk: the carry's ``pattern_angle_before`` for the next, rad (NaN when none).

    Parameters
    ----------
    theta : ndarray, shape (N,)
        The chunk's measured pattern angles, rad.
    carry : KernelCarry
        The carried scalars before the chunk.

    Returns
    -------
    float
    """
    n = theta.shape[0]
    if n >= 2:
        return theta[n - 2]
    return carry.pattern_angle if n == 1 else carry.pattern_angle_before


def run_pickoff_angles(model: EkfModel, time: np.ndarray, theta: np.ndarray, state: FilterState) -> np.ndarray:
    """The pattern angles a run's measurement and output evaluate the pickoff term at.

    Parameters
    ----------
    model : EkfModel
        The filter's model.
    time, theta : ndarray, shape (N,)
        The run's sample times (s) and measured pattern angles (rad), contiguous float arrays.
    state : FilterState
        Where the run starts.

    Returns
    -------
    ndarray, shape (N,)
        :func:`pickoff_angles`; ``theta`` itself for a model without the pickoff states.
    """
    if model.index("pickoff_error_cos") < 0:
        return theta
    return pickoff_angles(time, theta, state.kernel_carry(), model.bridge_gap)
