r"""Rate (force-rebalance) mode of the same resonator (thesis 2.2), for comparison with whole angle.

In rate mode the electronics do not let the pattern turn: a loop applies a
force across the pattern, in phase with the velocity along it, that cancels
the Coriolis force and holds the pattern at theta_ref (``cvgnav.fast``,
``mode="rate"``). The force gain w_r the loop needs is the rate reading.

Notes
-----
Averaged, the rebalance force w_r (v . e) n turns the pattern at w_r / 2 and
the Coriolis force is the same force with w_r = -2 k Omega (DESIGN 2.2), so
with the drift of DESIGN 2.4 the loop settles where

.. math::

    0 = -k\Omega + \tfrac12 \Delta(1/\tau) \sin 2(\theta_{ref} - \theta_\tau) + w_r / 2,
    \qquad \hat\Omega = \frac{w_r}{2k}
        = \Omega - \frac{\Delta(1/\tau)}{2k} \sin 2(\theta_{ref} - \theta_\tau)

a unit scale factor (through k, which the rate reading divides by) and a
constant bias instead of the whole-angle mode's angle-periodic error. Its
bandwidth is the loop's. The open-loop rate mode (drive along the fixed axis
theta_ref, node left free) reads the Coriolis-excited node: the drive axis
is undamped and the node is damped at 2/tau, a damping mismatch of -1/tau,
so the pattern settles at sin 2(theta - theta_ref) = -2 k Omega tau with
time constant tau: the bandwidth of 1/(2 pi tau) (0.067 Hz for the seed
gyro) that the thesis says nulling the node vibration is there to increase.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import pandas as pd
from scipy.integrate import cumulative_trapezoid

from cvgnav import fast
from cvgnav.averaged import ControlLoops
from cvgnav.params import GyroParameters
from cvgnav.profiles import Profile
from cvgnav.units import DEG


@dataclass(frozen=True, eq=False)
class RateModeResult:
    """A rate-mode run (SI units).

    Attributes
    ----------
    time : ndarray, shape (N,)
        Sample times, s.
    rate : ndarray, shape (N,)
        True table rate, rad/s.
    measured_rate : ndarray, shape (N,)
        Rate reading, rad/s.
    integrated_angle : ndarray, shape (N,)
        Trapezoidal integral of the rate reading from t = 0, rad.
    case_angle : ndarray, shape (N,)
        True table angle, rad.
    pattern_angle : ndarray, shape (N,)
        Measured pattern angle, rad.
    open_loop : bool
        Open-loop rate mode (node free) rather than force rebalance.
    """

    time: np.ndarray
    rate: np.ndarray
    measured_rate: np.ndarray
    integrated_angle: np.ndarray
    case_angle: np.ndarray
    pattern_angle: np.ndarray
    open_loop: bool

    def to_frame(self) -> pd.DataFrame:
        """Rate-mode log: time, rate reading and integrated angle in deg/s and deg, with the truth."""
        return pd.DataFrame(
            {
                "time_s": self.time,
                "gyro_rate_deg_s": self.measured_rate / DEG,
                "gyro_angle_deg": self.integrated_angle / DEG,
                "true_rate_deg_s": self.rate / DEG,
                "table_angle_deg": self.case_angle / DEG,
            }
        )


def rate_bias(params: GyroParameters, reference_angle: float) -> float:
    """Bias of the force-rebalance reading, rad/s: -Delta(1/tau) sin 2(theta_ref - theta_tau) / (2k).

    Parameters
    ----------
    params : GyroParameters
        The gyro.
    reference_angle : float
        theta_ref, the pattern angle the loop holds, rad.

    Returns
    -------
    float
        rad/s.
    """
    return -params.damping_mismatch * np.sin(2 * (reference_angle - params.theta_tau)) / (2 * params.bryan_factor)


def simulate_rate_mode(
    params: GyroParameters,
    profile: Profile,
    time: np.ndarray,
    *,
    controls: ControlLoops | None = None,
    bandwidth: float = 20.0,
    reference_angle: float = 0.0,
    open_loop: bool = False,
    steps_per_cycle: int = 64,
) -> RateModeResult:
    """Run the fast model in rate mode and read the rate.

    Parameters
    ----------
    params : GyroParameters
        The gyro (truth).
    profile : Profile
        Table rate profile.
    time : ndarray, shape (N,)
        Increasing sample times >= 0, s.
    controls : ControlLoops, optional
        Amplitude and quadrature loops (default both closed).
    bandwidth : float
        Natural frequency of the rebalance loop, Hz.
    reference_angle : float
        theta_ref, rad: the pattern angle held (the drive axis).
    open_loop : bool
        Leave the node free and read the rate from the pattern deflection,
        -sin 2(theta - theta_ref) / (2 k tau) (module notes).
    steps_per_cycle : int
        Integration steps per carrier period.

    Returns
    -------
    RateModeResult
    """
    options = fast.FastOptions(
        mode="rate_open_loop" if open_loop else "rate",
        rate_bandwidth=bandwidth,
        reference_angle=reference_angle,
        steps_per_cycle=steps_per_cycle,
    )
    t = np.asarray(time, dtype=float)
    result = fast.run(params, profile, t, controls=controls, options=options, theta0=reference_angle)
    theta = result.column("theta")
    k = params.bryan_factor
    if open_loop:
        measured = -np.sin(2 * (theta - reference_angle)) / (2 * k * params.tau)
    else:
        measured = result.column("rebalance_gain") / (2 * k)
    return RateModeResult(
        time=t,
        rate=np.asarray(profile.rate(t), dtype=float),
        measured_rate=measured,
        integrated_angle=cumulative_trapezoid(measured, t, initial=0.0),
        case_angle=np.asarray(profile.angle(t), dtype=float),
        pattern_angle=theta,
        open_loop=open_loop,
    )
