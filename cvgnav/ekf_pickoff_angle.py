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

The previous sample's pattern angle
    So the term is evaluated at theta_tilde_k = theta_{k-1}, the measured
    pattern angle of the sample before: its noise, k sigma_r, is independent
    of the row's n, and it is what every implementation has without a
    threshold or a new carried value (:class:`cvgnav.ekf_kernel.KernelCarry`
    carries it; filterpy's ``predict(u)`` gets it as u[1]), so the compiled
    kernel, the python paths, an engineer's own filterpy loop, chunks and
    online steps give the same numbers to the last bit.

    Its bias is the step's lag, theta_tilde - theta = -theta' dt = k Omega dt
    (0.14 deg at 180 deg/s and 500 Hz). The pickoff term at theta - theta' dt
    is pi(theta) - pi'(theta) theta' dt: at a constant rate that is the same
    2 theta sinusoid turned by 2 theta' dt, which (p_c, p_s) absorb exactly
    (the reported theta_g then sits theta' dt from the true one, 0.14 deg at
    180 deg/s and 500 Hz, against its sigma of 0.36 deg for delta = 0.2 %);
    where the rate varies by Delta Omega about its mean the part not absorbed
    is at most 2|p| Delta Omega dt = delta Delta Omega dt (from pi' = 2(p_c cos
    2 theta + p_s sin 2 theta)/k and theta' = -k Omega): 3e-5 rad for delta = 1 %
    on a sine 120 +- 90 deg/s at 500 Hz, 2 % of the seed gyro's sigma_r (its
    square, 4e-4, is what it adds to the RMS). A rate extrapolation, theta_{k-1}
    + r_hat dt, would remove the lag but needs a rate carried across chunks and
    steps (the dropout bridge's anchors switch on absolute-time thresholds, which
    a loop that knows only dt cannot reproduce to the bit).

    The price of the independent noise: the term's own noise, 2|p| sigma_r
    |cos 2(theta - theta_g)| (delta sigma_r at most, 1 % of sigma_r for delta =
    1 %), and a lag-one correlation of the innovations of about delta cos 2(theta
    - theta_g) (the row's term holds n_{k-1}); a spurious large p pays for both
    in the likelihood instead of cancelling noise.

    The first sample (no earlier one) and the first after a dropout
    (:func:`cvgnav.ekf_bridge.is_dropout`: theta_{k-1} is a gap away) take
    their own theta_k: one row each.

The process keeps the measured theta: the drift, a function of the true theta
integrated between samples, sees theta_k's noise only through dt (Delta dt n / 2,
3e-5 n at 500 Hz), which is in Q.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

from cvgnav.ekf_bridge import is_dropout

__all__ = ["pickoff_angles", "run_pickoff_angles"]


@njit(cache=True)
def pickoff_angles(t: np.ndarray, theta: np.ndarray, carry, gap: float) -> np.ndarray:
    """The pattern angle theta_tilde of each row's pickoff term (module notes), compiled.

    Parameters
    ----------
    t, theta : ndarray, shape (N,)
        Sample times (s) and measured pattern angles (rad).
    carry : KernelCarry
        The kernel's carried scalars before the first row
        (:meth:`cvgnav.ekf_run.FilterState.kernel_carry`): ``time``,
        ``pattern_angle`` and ``last_step`` are read.
    gap : float
        :attr:`cvgnav.ekf_model.EkfModel.bridge_gap`, s.

    Returns
    -------
    ndarray, shape (N,)
        theta_{k-1}, rad; theta_k at the first row and after a dropout.
    """
    out = np.empty(t.shape[0])
    t_prev, theta_prev, last_step = carry.time, carry.pattern_angle, carry.last_step
    for i in range(t.shape[0]):
        if math.isnan(t_prev):
            out[i] = theta[i]
        else:
            dt = t[i] - t_prev
            out[i] = theta[i] if is_dropout(dt, last_step, gap) else theta_prev
            last_step = dt
        t_prev, theta_prev = t[i], theta[i]
    return out


def run_pickoff_angles(model, time: np.ndarray, theta: np.ndarray, state) -> np.ndarray:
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
