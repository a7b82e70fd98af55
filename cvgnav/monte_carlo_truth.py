r"""The Monte Carlo truth of the filter's rate and temperature-coefficient states, drawn from the filter's prior.

Why draw them
    The average NEES of M runs is chi2(M n)/M only in the Bayesian setting
    (Bar-Shalom, Li and Kirubarajan 2001, sec. 5.4): every state's truth
    drawn from the filter's own prior. A state whose truth is held fixed at
    the prior mean m instead adds, for a linear filter, an expected

    .. math::

        1 - [P_0^{-1} P]_{ii} + \ldots \quad\text{in place of}\quad 1,

    the whole NEES of a run being n - tr(P0^-1 P) + (x - m)^T P0^-1 P P0^-1 (x - m).
    That costs nothing for a state whose prior is diffuse and learnt at once
    (d = 2/tau, (c_w, s_w): P/P0 below 1e-5 at every scored epoch), but the rates
    of (c, s) (prior 1e-4 1/s^2) are barely learnt in seconds (P/P0 0.2 to 1
    after 8 s), so with their truth fixed at 0 the NEES sits one to two below
    n, and c, s, the drift and the angle error turn conservative too (the
    filter spreads the rates' prior into them, the truth never moves). The
    test of the filter is then the one a navigation engineer trusts: draw
    those truths from the prior, so that the expectation n holds exactly for
    a linear filter whatever the data make of them, rather than a corrected
    expectation that holds only for a linear filter without process noise
    (the formula above ignores the walks).

The rates, as an unlogged temperature ramp (:func:`draw_rates`)
    The simulator moves the damping only through a temperature
    (:meth:`cvgnav.params.GyroParameters.temperature_terms`), which is what
    the rate states are for: a resonator that warms while nobody logs its
    temperature. The drawn (dc/dt, ds/dt) and d(d)/dt are realised as a ramp
    of 1 K/s from the gyro's reference temperature, simulated but not logged,
    with the coefficients whose derivative at t = 0 is the draw:

    .. math::

        \frac{d\Delta}{dT} + 2i\,\Delta\,\frac{d\theta_\tau}{dT}
        = (\dot c + i\,\dot s)\,e^{-2i\theta_\tau},\qquad
        \frac{d(1/\tau)}{dT} = \frac{\dot d}{2(1 + g)}.

    Delta and theta_tau are linear in T, so the phasor bends: the truth's
    rates (:func:`cvgnav.consistency.true_states`, the derivative of the
    simulated phasor) move by about 2 |rate|^2 t / Delta over the run
    (2e-6 1/s^2 in 8 s for Delta = 0.1 1/s, against the rates' prior 1e-4),
    a second-order term the filter's walk of the rates covers. The truth
    has no walks (the simulator has none for these states): over 8 s the
    walks' defaults would move the rates by 5e-6 1/s^2 and (c, s) by
    5e-6 1/s, which the NEES cannot see.

The temperature coefficients (:func:`draw_temperature_coefficients`)
    With a logged temperature (``MonteCarloSpec.temperature``) the filter
    carries (c_T, s_T), the phasor's derivative in T at T_0 (the first logged
    temperature, :mod:`cvgnav.ekf_temperature`). They are drawn from their
    prior (``temperature_coefficient_prior_sigma_per_s_per_c``) at T_0, with
    the inversion above in T instead of t; the mean decay's coefficient d_T
    keeps the gyro's own value (its prior, 0.1 1/s/K, is diffuse and would
    make the damping negative a few kelvin away). The phasor bends in T as
    it does in t: the filter, linear in Delta T, sees the first neglected
    term 2 Delta b^2 Delta T^2 (b = dtheta_tau/dT), the model error
    :mod:`cvgnav.ekf_temperature` describes. With the logged temperature the
    rates' truth is 0 (every change goes through T): a study with efforts
    and a temperature scores the rates with a fixed truth (the conservative
    case above), and one without efforts has no rate states.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from cvgnav.ekf_model import EkfSettings
from cvgnav.ekf_states import active_states
from cvgnav.params import GyroParameters
from cvgnav.temperature import TemperatureProfile

__all__ = [
    "RAMP_RATE",
    "BASE_DRAWN",
    "RATES",
    "COEFFICIENTS",
    "RunTruth",
    "carried_states",
    "phasor_coefficients",
    "draw_rates",
    "draw_temperature_coefficients",
    "expected_nees",
]

RAMP_RATE = 1.0
"""Slope of the unlogged temperature ramp that carries the drawn rates, K/s (so the coefficients per K are per s)."""


def carried_states(settings: EkfSettings, *, efforts: bool, temperature: bool) -> tuple[str, ...]:
    """The names of the states a Monte Carlo run's filter will carry, before the run is simulated.

    Parameters
    ----------
    settings : EkfSettings
        The spec's knobs; the log-driven ones left at None follow the log.
    efforts : bool
        The runs log the loops' efforts.
    temperature : bool
        The runs log a temperature.

    Returns
    -------
    tuple of str
        The names, in the filter's order (the held angle, which depends on the
        simulated still rows, counted with the efforts).
    """
    knobs = {"amplitude_effort": efforts, "quadrature_effort": efforts, "stationary_updates": efforts}
    knobs["temperature_coefficients"] = temperature
    resolved = settings.replace(**{k: v for k, v in knobs.items() if getattr(settings, k) is None})
    return tuple(spec.name for spec in active_states(resolved))


def phasor_coefficients(params: GyroParameters, rate_cos: float, rate_sin: float) -> tuple[float, float]:
    """dDelta(1/tau)/dx and dtheta_tau/dx that give the phasor (c, s) the derivative (rate_cos, rate_sin) in x.

    Parameters
    ----------
    params : GyroParameters
        The gyro at the point x (its Delta(1/tau) and theta_tau).
    rate_cos, rate_sin : float
        d(c, s)/dx, 1/s per unit of x.

    Returns
    -------
    damping_mismatch_per_x, theta_tau_per_x : float
        1/s and rad per unit of x.

    Notes
    -----
    With c + i s = Delta e^{2 i theta_tau}:
    dDelta/dx + 2 i Delta dtheta_tau/dx = (dc/dx + i ds/dx) e^{-2 i theta_tau} (module notes).
    """
    two = 2.0 * params.theta_tau
    along = rate_cos * math.cos(two) + rate_sin * math.sin(two)
    across = -rate_cos * math.sin(two) + rate_sin * math.cos(two)
    return along, across / (2.0 * params.damping_mismatch)


def draw_rates(
    params: GyroParameters, settings: EkfSettings, rng: np.random.Generator, *, duration: float
) -> tuple[GyroParameters, TemperatureProfile]:
    """Draw the rates of (c, s) and of d from the filter's prior, as an unlogged temperature ramp (module notes).

    Parameters
    ----------
    params : GyroParameters
        The run's gyro (its (c, s) already drawn), without temperature coefficients.
    settings : EkfSettings
        The filter's knobs (the rates' prior 1 sigma).
    rng : numpy.random.Generator
        The run's generator: three normals, (dc/dt, ds/dt) then d(d)/dt.
    duration : float
        Length of the run, s.

    Returns
    -------
    params : GyroParameters
        With the temperature coefficients that give the drawn rates at t = 0.
    ramp : TemperatureProfile
        The ramp, :data:`RAMP_RATE` K/s from ``params.reference_temperature``,
        to simulate and not to log.
    """
    rate_cos, rate_sin = rng.normal(0.0, settings.damping_mismatch_rate_prior_sigma_per_s2, 2)
    decay_rate = rng.normal(0.0, settings.mean_decay_rate_prior_sigma_per_s2)
    slope, turn = phasor_coefficients(params, rate_cos / RAMP_RATE, rate_sin / RAMP_RATE)
    gain = 1.0 + params.actuator_gain_error
    drawn = params.replace(
        damping_mismatch_per_c=slope,
        theta_tau_per_c=turn,
        mean_decay_rate_per_c=decay_rate / (2.0 * gain * RAMP_RATE),
    )
    start = params.reference_temperature
    ramp = TemperatureProfile("ramp", (start, start + RAMP_RATE * duration), float(duration), source="unlogged")
    return drawn, ramp


def draw_temperature_coefficients(
    params: GyroParameters, settings: EkfSettings, rng: np.random.Generator, *, reference: float
) -> GyroParameters:
    """Draw (c_T, s_T) at T_0 from the filter's prior; the gyro moved to T_0, its mean decay's coefficient kept.

    Parameters
    ----------
    params : GyroParameters
        The run's gyro; its Delta(1/tau) and theta_tau (drawn) are taken as those at T_0.
    settings : EkfSettings
        The filter's knobs (``temperature_coefficient_prior_sigma_per_s_per_c``).
    rng : numpy.random.Generator
        The run's generator: two normals.
    reference : float
        T_0, degC: the first logged temperature.

    Returns
    -------
    GyroParameters
        Reference temperature T_0, (c, s) there unchanged, the phasor's
        derivative in T there the draw (:func:`phasor_coefficients`).
    """
    sigma = settings.temperature_coefficient_prior_sigma_per_s_per_c
    coefficient_cos, coefficient_sin = rng.normal(0.0, sigma, 2)
    slope, turn = phasor_coefficients(params, coefficient_cos, coefficient_sin)
    # 1/tau at T_0 from the gyro's own coefficient; Delta(1/tau) and theta_tau at T_0 are the drawn ones
    inverse_tau = float(params.temperature_terms(reference)[0])
    pf = math.pi * params.resonant_frequency
    d = params.damping_mismatch
    q1, q2 = pf / (inverse_tau + 0.5 * d), pf / (inverse_tau - 0.5 * d)
    return params.replace(
        quality_factor=0.5 * (q1 + q2),
        quality_factor_mismatch=q2 - q1,
        reference_temperature=float(reference),
        damping_mismatch_per_c=slope,
        theta_tau_per_c=turn,
    )


BASE_DRAWN = ("angle_error", "damping_mismatch_cos", "damping_mismatch_sin", "drift", "held_angle")
"""The states whose truth :func:`cvgnav.consistency.draw_truth` draws from the prior (the held angle: the offset)."""
RATES = ("damping_mismatch_rate_cos", "damping_mismatch_rate_sin", "mean_decay_rate")
"""The states :func:`draw_rates` draws."""
COEFFICIENTS = ("damping_mismatch_temperature_cos", "damping_mismatch_temperature_sin")
"""The states :func:`draw_temperature_coefficients` draws."""


@dataclass(frozen=True)
class RunTruth:
    """One Monte Carlo run's truth (:func:`cvgnav.monte_carlo.draw_run_truth`).

    Attributes
    ----------
    params : GyroParameters
        The run's gyro.
    offset : float
        Offset of the table angle, rad.
    temperature : TemperatureProfile or None
        What the run is simulated at: the spec's logged profile, the unlogged
        ramp of :func:`draw_rates`, or None.
    drawn : tuple of str
        The states whose truth was drawn from the filter's prior; every other
        state of the filter has a fixed truth (:func:`expected_nees`).
    """

    params: GyroParameters
    offset: float
    temperature: TemperatureProfile | None
    drawn: tuple[str, ...]


def expected_nees(
    covariance: np.ndarray, prior_covariance: np.ndarray, error0: np.ndarray, fixed: np.ndarray
) -> np.ndarray:
    r"""The linear filter's expected NEES at each epoch when the truths of ``fixed`` are not drawn from the prior.

    Parameters
    ----------
    covariance : ndarray, shape (E, n, n)
        P_k of the epochs.
    prior_covariance : ndarray, shape (n, n)
        P0, the filter's prior.
    error0 : ndarray, shape (n,)
        x_0 - m: the truth at the first sample less the prior mean (only its ``fixed`` entries are read).
    fixed : ndarray of bool, shape (n,)
        The states with a fixed truth; the others drawn from the prior, independently of them.

    Returns
    -------
    ndarray, shape (E,)
        n when nothing is fixed.

    Notes
    -----
    For a linear filter without process noise the error is
    e_k = P_k P0^-1 (x_0 - m) - (the data's part), whose covariance over the
    data is P_k - P_k P0^-1 P_k, so that
    E[NEES_k | x_0] = n - tr(P0^-1 P_k) + (x_0 - m)^T P0^-1 P_k P0^-1 (x_0 - m).
    Averaged over the drawn states D (zero mean, covariance P0_DD, a prior
    that does not couple them to the fixed states F) their share of the last
    two terms cancels, leaving

    .. math::

        n - \sum_{i \in F} [P_0^{-1} P_k]_{ii}
          + \delta_F^T [P_0^{-1} P_k P_0^{-1}]_{FF}\, \delta_F .

    The rows of P_k and P0 of a constant state are those of x_0's posterior
    (the states that integrate the rates, (c, s) and d, are drawn or diffuse),
    so the form holds at every epoch; the filter's walks, absent from the
    truth, make the NEES fall below it a little further.
    """
    P = np.asarray(covariance, float)
    inverse = np.linalg.inv(np.asarray(prior_covariance, float))
    F = np.asarray(fixed, bool)
    delta = np.where(F, np.asarray(error0, float), 0.0)
    share = np.einsum("ij,kji->k", inverse[F], P[:, :, F]) if F.any() else np.zeros(P.shape[0])
    w = inverse @ delta
    return P.shape[-1] - share + np.einsum("i,kij,j->k", w, P, w)
