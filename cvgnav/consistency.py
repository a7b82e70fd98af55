"""Filter consistency: NEES, NIS, their chi-square bounds, whiteness, and a Monte Carlo runner.

A filter is consistent when its errors are as large as its covariance says.
Two statistics test it (Bar-Shalom, Li and Kirubarajan 2001, sec. 5.4):

NEES (normalised estimation error squared), needs the truth
    eps_k = (x_k - x_hat_k)^T P_k^{-1} (x_k - x_hat_k) ~ chi2(n). Averaged
    over M independent runs, M * mean(eps_k) ~ chi2(M n), so the two-sided
    95 % bounds of the average are chi2.ppf(0.025, M n)/M and
    chi2.ppf(0.975, M n)/M.
NIS (normalised innovation squared), needs only the data
    nu_k = y_k^2 / S_k ~ chi2(1), independent over k for a consistent filter;
    the time average over N updates has bounds chi2.ppf(., N)/N.

The test that every filter run passes or fails (summary key ``consistent``:
mean and windowed NIS, whiteness) is :mod:`cvgnav.innovations`.

The truth for the NEES is the simulator's, mapped onto the filter's states
by :func:`true_states` (angle error from the true pattern and case angles, c
and s from the true Delta(1/tau) and theta_tau, the true drift), state by
state through the filter's state table (:data:`cvgnav.ekf_model.STATES`).

Monte Carlo runs go over any ``concurrent.futures.Executor`` (a dask
cluster's included). Each run draws all its randomness from its own
``numpy.random.SeedSequence`` child, spawned from one root seed, and the
results are collected in run order, so the numbers do not depend on the
number of workers.
"""

from __future__ import annotations

import math
from concurrent.futures import Executor
from dataclasses import dataclass, field
from typing import TYPE_CHECKING

import numpy as np
import pandas as pd

from cvgnav.distributions import chi2_bounds, window_count  # noqa: F401 (re-exported)
from cvgnav.ekf_model import EkfModel, EkfSettings
from cvgnav.ekf_temperature import temperature_truth
from cvgnav.errors import InputError
from cvgnav.params import SEED_GYRO, GyroParameters
from cvgnav.profiles import ConstantRate, Profile, ReferenceSegments
from cvgnav.units import DEG, DEG_PER_H

if TYPE_CHECKING:  # pragma: no cover
    from cvgnav.simulate import SimulationResult


def nees(error: np.ndarray, covariance: np.ndarray) -> np.ndarray:
    """NEES of each epoch.

    Parameters
    ----------
    error : ndarray, shape (N, n)
        x_true - x_hat.
    covariance : ndarray, shape (N, n, n)
        P of each epoch.

    Returns
    -------
    ndarray, shape (N,)
        e^T P^{-1} e, solved through a Cholesky factor.
    """
    error = np.asarray(error, float)
    L = np.linalg.cholesky(np.asarray(covariance, float))
    w = np.linalg.solve(L, error[..., None])[..., 0]
    return np.sum(w * w, axis=-1)


def nis(innovation: np.ndarray, innovation_variance: np.ndarray) -> np.ndarray:
    """NIS y^2 / S of each updated sample (NaN where not updated).

    Parameters
    ----------
    innovation : ndarray, shape (N,)
        y, rad (NaN where not updated).
    innovation_variance : ndarray, shape (N,)
        S, rad^2.

    Returns
    -------
    ndarray, shape (N,)
    """
    return np.asarray(innovation, float) ** 2 / np.asarray(innovation_variance, float)


@dataclass(frozen=True)
class NisTest:
    """NIS of one run.

    Attributes
    ----------
    mean : float
        Time-average NIS over the N updates.
    bounds : (float, float)
        Its two-sided 95 % bounds chi2.ppf(., N)/N.
    window_fraction_inside : float
        Fraction of consecutive windows of ``window`` updates whose average
        NIS lies inside its own 95 % bounds (about 0.95 when consistent).
    updates, window : int
        N, and updates per window.
    windows_outside, windows_allowed : int
        Windows outside their band, and the most a consistent filter leaves
        there at the false-alarm probability ``level`` (:func:`window_count`).
    level : float
        That probability.
    """

    mean: float
    bounds: tuple
    window_fraction_inside: float
    updates: int
    window: int
    windows_outside: int = 0
    windows_allowed: int = 0
    level: float = 0.05

    @property
    def inside(self) -> bool:
        """Whether the mean NIS lies inside its bounds."""
        return self.bounds[0] <= self.mean <= self.bounds[1]

    @property
    def windows_consistent(self) -> bool:
        """Whether no more windows lie outside their band than a consistent filter leaves there."""
        return self.windows_outside <= self.windows_allowed


def nis_test(
    innovation: np.ndarray, innovation_variance: np.ndarray, *, window: int = 500, level: float = 0.05
) -> NisTest:
    """Test the NIS of one run, overall and over windows of ``window`` updates.

    Parameters
    ----------
    innovation, innovation_variance : ndarray, shape (N,)
        y (rad) and S (rad^2) of one run, as :func:`nis` takes them.
    window : int
        Updates per window; at least that many updates are needed.
    level : float
        False-alarm probability of the windows' count (:func:`window_count`).

    Returns
    -------
    NisTest
    """
    v = nis(innovation, innovation_variance)
    v = v[np.isfinite(v)]
    if v.size < window:
        raise InputError(f"need at least {window} updates, got {v.size}")
    lo, hi = chi2_bounds(1, v.size)
    m = v.size // window
    means = v[: m * window].reshape(m, window).mean(axis=1)
    outside, allowed = window_count(means, window, level=level)
    return NisTest(
        mean=float(v.mean()),
        bounds=(lo, hi),
        window_fraction_inside=1.0 - outside / m,
        updates=int(v.size),
        window=window,
        windows_outside=outside,
        windows_allowed=allowed,
        level=level,
    )


# --- Monte Carlo --------------------------------------------------------------------------
@dataclass(frozen=True)
class MonteCarloSpec:
    """One Monte Carlo experiment: the gyro, the run, the filter, and what is random.

    Parameters
    ----------
    params : GyroParameters
        Base gyro (truth) of every run.
    profile : Profile
        Table rate profile.
    duration, sample_rate : float
        s and Hz.
    reference : ReferenceSegments
        Where the table angle is logged.
    settings : EkfSettings
        The filter's knobs.
    truth_from_prior : bool
        Draw each run's truth (c, s, D and a table offset) from the filter's
        own prior: the Bayesian setting in which the NEES is chi2(n) at every
        epoch, the first included. Otherwise the base gyro's Delta(1/tau) and
        drift are kept and only theta_tau is drawn (uniform), with no offset.
    epoch_stride : int
        Evaluate the NEES every ``epoch_stride`` samples.
    """

    params: GyroParameters = SEED_GYRO
    profile: Profile = ConstantRate(180.0 * DEG)
    duration: float = 20.0
    sample_rate: float = 100.0
    reference: ReferenceSegments = ReferenceSegments(None)
    settings: EkfSettings = field(default_factory=EkfSettings)
    truth_from_prior: bool = True
    epoch_stride: int = 10


@dataclass(frozen=True, eq=False)
class RunStatistics:
    """NEES and NIS of one Monte Carlo run at the spec's epochs.

    Attributes
    ----------
    time : ndarray, shape (E,)
        Epoch times, s.
    nees, nis : ndarray, shape (E,)
        NEES and NIS at the epochs (NIS NaN where not updated).
    damping_mismatch_error, theta_tau_error : float
        Final estimate minus truth over the reported 1 sigma.
    dim : int
        Number of states n of the run's filter (its NEES's degrees of freedom).
    expected_nees : ndarray, shape (E,), optional
        The linear filter's expected NEES at the epochs given the truths that
        were not drawn from its prior (:func:`cvgnav.monte_carlo_truth.expected_nees`):
        n when all were.
    """

    time: np.ndarray
    nees: np.ndarray
    nis: np.ndarray
    damping_mismatch_error: float
    theta_tau_error: float
    dim: int = 0
    expected_nees: np.ndarray | None = None


def quality_factor_mismatch_for(params: GyroParameters, damping_mismatch: float) -> float:
    """The Delta Q that gives a damping mismatch Delta(1/tau) (1/s) at the params' f_r and Q.

    Parameters
    ----------
    params : GyroParameters
        The gyro (its f_r and Q).
    damping_mismatch : float
        Delta(1/tau), 1/s, >= 0.

    Returns
    -------
    float
        Delta Q.

    Notes
    -----
    Delta(1/tau) = pi f_r Delta Q / (Q^2 - Delta Q^2 / 4); the positive root of
    (Delta/4) dQ^2 + pi f_r dQ - Delta Q^2 = 0, in the form without cancellation
    dQ = 2 Delta Q^2 / (pi f_r + sqrt((pi f_r)^2 + Delta^2 Q^2)).
    """
    d = float(damping_mismatch)
    pf = math.pi * params.resonant_frequency
    q = params.quality_factor
    return 2.0 * d * q * q / (pf + math.sqrt(pf * pf + d * d * q * q))


def draw_truth(spec: MonteCarloSpec, rng: np.random.Generator) -> tuple[GyroParameters, float]:
    """One run's gyro and table offset (rad), per ``spec.truth_from_prior``.

    Parameters
    ----------
    spec : MonteCarloSpec
        The experiment.
    rng : numpy.random.Generator
        The run's generator.

    Returns
    -------
    params : GyroParameters
        The run's gyro.
    offset : float
        Offset of the table angle, rad.
    """
    s = spec.settings
    if spec.truth_from_prior:
        c, sn = rng.normal(0.0, s.damping_mismatch_prior_sigma_per_s, 2)
        drift = rng.normal(0.0, s.drift_prior_sigma_deg_per_h) * DEG_PER_H
        offset = rng.normal(0.0, s.angle_prior_sigma_deg) * DEG
        amp = math.hypot(c, sn)
        theta_tau = 0.5 * math.atan2(sn, c)
        params = spec.params.replace(
            quality_factor_mismatch=quality_factor_mismatch_for(spec.params, amp), theta_tau=theta_tau, drift=drift
        )
        return params, offset
    theta_tau = rng.uniform(-0.5 * math.pi, 0.5 * math.pi)
    return spec.params.replace(theta_tau=theta_tau), 0.0


def true_states(
    result: SimulationResult, model: EkfModel, *, pattern_angle_logged: bool = True, table_offset: float = 0.0
) -> np.ndarray:
    """The filter's states as the simulator knows them, for NEES.

    Parameters
    ----------
    result : SimulationResult
        A simulated run (its truth: parameters, pattern and case angles, and
        the temperature and stationary rows when simulated).
    model : EkfModel
        The filter's model: which states, in which order, and the k it assumes.
    pattern_angle_logged : bool
        The filter's theta is the logged (absolute) pattern angle; else it is
        relative to theta_0 and so are theta_tau and theta_omega.
    table_offset : float
        Offset added to the logged table angle, rad (e = ... - offset).

    Returns
    -------
    ndarray, shape (N, n)
        SI, in the order of ``model.states``.

    Notes
    -----
    e = -(theta - theta_0)/k - alpha - offset (readout noise excluded),
    c = Delta(1/tau) cos 2 theta_tau', s = Delta(1/tau) sin 2 theta_tau',
    D = drift, (c4, s4) = D_4 (cos 4 theta_tau4', sin 4 theta_tau4') (the damping
    harmonic; the stiffness harmonic acts only through quadrature), epsilon = k_true/k_model - 1 when theta is derived
    from the gyro angle, else 0. With the loops' efforts (:mod:`cvgnav.ekf_efforts`;
    g the actuator gain error): d = (1 + g) 2/tau, its rate (1 + g) 2 d(1/tau)/dt, (c, s)'s rates
    d(c, s)/dt, (delta_c, delta_s) = g (c, s), (c_w, s_w) = (1 + g) Delta omega (cos 2 theta_omega',
    sin 2 theta_omega'). With a temperature profile 1/tau, Delta(1/tau) and theta_tau follow it
    (:meth:`cvgnav.params.GyroParameters.temperature_terms`). The held
    angle is alpha + offset at the first row of the current stationary segment (the table comparison's
    e against alpha_g = h_s + e), held until the next segment; 0, the filter's prior mean, before the
    first one. With the temperature coefficients (:mod:`cvgnav.ekf_temperature`) (c, s) and d are
    those at the model's T_0, (c_T, s_T) the derivative of the phasor there
    (dDelta/dT (cos, sin) 2 theta_tau + 2 Delta dtheta_tau/dT (-sin, cos) 2 theta_tau),
    d_T = (1 + g) 2 d(1/tau)/dT, and the rates of d and (c, s) 0 (d_T, (c_T, s_T) carry them).
    """
    p = result.params
    theta0 = result.pattern_angle[0]
    e = -(result.pattern_angle - theta0) / p.bryan_factor - result.case_angle - table_offset
    shift = 0.0 if pattern_angle_logged else theta0
    th4 = p.theta_tau4 - shift
    temperature, stationary = getattr(result, "temperature", None), getattr(result, "stationary", None)
    if temperature is not None and p.has_temperature_dependence:
        inverse_tau, mismatch, theta_tau = p.temperature_terms(temperature)
        decay_rate = 2.0 * np.gradient(inverse_tau, result.time) if e.size > 1 else np.zeros_like(e)
    else:
        inverse_tau, mismatch, theta_tau, decay_rate = p.mean_decay_rate, p.damping_mismatch, p.theta_tau, 0.0
    th = theta_tau - shift
    cos, sin = (np.cos, np.sin) if np.ndim(th) else (math.cos, math.sin)
    c, s = mismatch * cos(2 * th), mismatch * sin(2 * th)
    c_rate, s_rate = (np.gradient(c, result.time), np.gradient(s, result.time)) if np.ndim(c) else (0.0, 0.0)
    gain = 1.0 + p.actuator_gain_error
    th_w = p.theta_omega - shift
    truth = {
        "angle_error": e,
        "damping_mismatch_cos": c,
        "damping_mismatch_sin": s,
        "drift": p.drift,
        "harmonic4_cos": p.damping_harmonic4 * math.cos(4 * th4),
        "harmonic4_sin": p.damping_harmonic4 * math.sin(4 * th4),
        "bryan_factor_error": 0.0 if pattern_angle_logged else p.bryan_factor / model.bryan_factor - 1.0,
        "mean_decay": gain * 2.0 * inverse_tau,
        "mean_decay_rate": gain * decay_rate,
        **{"damping_mismatch_rate_" + k: v for k, v in (("cos", c_rate), ("sin", s_rate))},  # (c, s)'s d/dt
        "effort_offset_cos": p.actuator_gain_error * c,
        "effort_offset_sin": p.actuator_gain_error * s,
        "frequency_mismatch_cos": gain * p.frequency_mismatch_rad * math.cos(2 * th_w),
        "frequency_mismatch_sin": gain * p.frequency_mismatch_rad * math.sin(2 * th_w),
    }
    if model.index("damping_mismatch_temperature_cos") >= 0:
        truth.update(temperature_truth(p, model.temperature_reference, shift, p.actuator_gain_error))
    if stationary is not None:
        truth["held_angle"] = held_angle_truth(stationary, result.case_angle + table_offset)
    missing = [spec.name for spec in model.states if spec.name not in truth]
    if missing:
        raise InputError(f"no simulator truth for the filter state {missing[0]!r}")
    return np.column_stack([np.broadcast_to(truth[spec.name], e.shape) for spec in model.states])


def held_angle_truth(stationary: np.ndarray, case_angle: np.ndarray) -> np.ndarray:
    """The held angle the filter carries: the case angle at each stationary segment's first row, held on.

    Parameters
    ----------
    stationary : ndarray, shape (N,)
        1 where the case does not turn.
    case_angle : ndarray, shape (N,)
        The case angle in the filter's frame (the table's, offset included), rad.

    Returns
    -------
    ndarray, shape (N,)
        From the first row of a segment (a stationary row after one that was
        not, or the first row) to the row before the next segment's first, the
        case angle of that first row (constant over the segment); 0 before the
        first segment, the filter's prior mean.
    """
    still = np.asarray(stationary) == 1
    first = still & ~np.concatenate(([False], still[:-1]))
    last_start = np.maximum.accumulate(np.where(first, np.arange(still.size), -1))
    angle = np.asarray(case_angle, float)
    return np.where(last_start >= 0, angle[np.maximum(last_start, 0)], 0.0)


def run_once(spec: MonteCarloSpec, seed: np.random.SeedSequence) -> RunStatistics:
    """Simulate one seeded run, filter it, return its NEES and NIS at the epochs.

    Parameters
    ----------
    spec : MonteCarloSpec
        The experiment.
    seed : numpy.random.SeedSequence
        The run's seed (all its randomness).

    Returns
    -------
    RunStatistics
        :func:`cvgnav.monte_carlo.run_once`'s, the one runner (the averaged
        model for a spec of this module).
    """
    from cvgnav import monte_carlo  # it builds on this module

    return monte_carlo.run_once(spec, seed)


@dataclass(frozen=True, eq=False)
class MonteCarloResult:
    """NEES and NIS over M runs at each epoch.

    Attributes
    ----------
    time : ndarray, shape (E,)
        Epoch times, s.
    nees, nis : ndarray, shape (M, E)
        Per run and epoch (NIS NaN where not updated).
    damping_mismatch_error, theta_tau_error : ndarray, shape (M,)
        Final estimate minus truth over the reported 1 sigma.
    dim : int
        Number of states n.
    seed : int
    expected_nees : ndarray, shape (M, E), optional
        Per run and epoch, the linear filter's expected NEES given the truths
        not drawn from its prior (:class:`RunStatistics`); its average over the
        runs is where the average NEES should sit (n in the Bayesian setting).
    """

    time: np.ndarray
    nees: np.ndarray
    nis: np.ndarray
    damping_mismatch_error: np.ndarray
    theta_tau_error: np.ndarray
    dim: int
    seed: int
    expected_nees: np.ndarray | None = None

    @property
    def runs(self) -> int:
        """Number of runs M."""
        return self.nees.shape[0]

    @property
    def average_nees(self) -> np.ndarray:
        """Average NEES over the runs at each epoch, shape (E,)."""
        return self.nees.mean(axis=0)

    @property
    def average_expected_nees(self) -> np.ndarray:
        """Average over the runs of the expected NEES at each epoch, shape (E,) (n without :attr:`expected_nees`)."""
        if self.expected_nees is None:
            return np.full(self.nees.shape[1], float(self.dim))
        return self.expected_nees.mean(axis=0)

    def nees_bounds(self, probability: float = 0.95) -> tuple[float, float]:
        """Two-sided bounds of the average NEES: chi2.ppf(., M n)/M.

        Parameters
        ----------
        probability : float
            Chance that a consistent filter's average NEES falls between them.

        Returns
        -------
        (low, high) : float
        """
        return chi2_bounds(self.dim, self.runs, probability=probability)

    def nees_fraction_inside(self, probability: float = 0.95) -> float:
        """Fraction of epochs whose average NEES lies inside the bounds (about ``probability`` when consistent).

        Parameters
        ----------
        probability : float
            Of the bounds, :meth:`nees_bounds`.

        Returns
        -------
        float
        """
        lo, hi = self.nees_bounds(probability)
        a = self.average_nees
        return float(np.mean((a >= lo) & (a <= hi)))

    def nis_fraction_inside(self, probability: float = 0.95) -> float:
        """Fraction of updated epochs whose run-average NIS lies inside chi2(M)/M bounds.

        Parameters
        ----------
        probability : float
            Two-sided probability of the chi2(M)/M band.

        Returns
        -------
        float
            In [0, 1].
        """
        lo, hi = chi2_bounds(1, self.runs, probability=probability)
        ok = np.all(np.isfinite(self.nis), axis=0)
        a = self.nis[:, ok].mean(axis=0)
        return float(np.mean((a >= lo) & (a <= hi)))

    def to_frame(self) -> pd.DataFrame:
        """Average NEES with its bounds and average NIS at each epoch.

        Returns
        -------
        pandas.DataFrame
            ``time_s``, ``average_nees``, ``nees_low``, ``nees_high``, ``average_nis``.
        """
        lo, hi = self.nees_bounds()
        counts = np.sum(np.isfinite(self.nis), axis=0)
        sums = np.nansum(self.nis, axis=0)
        average_nis = np.where(counts > 0, sums / np.maximum(counts, 1), np.nan)
        return pd.DataFrame(
            {
                "time_s": self.time,
                "average_nees": self.average_nees,
                "nees_low": lo,
                "nees_high": hi,
                "average_nis": average_nis,
            }
        )


def run_monte_carlo(
    spec: MonteCarloSpec, *, runs: int = 50, seed: int = 0, executor: Executor | None = None, progress: bool = True
) -> MonteCarloResult:
    """Run ``runs`` seeded Monte Carlo runs, serially or over an Executor.

    Parameters
    ----------
    spec : MonteCarloSpec
    runs : int
        M.
    seed : int
        Root of ``numpy.random.SeedSequence(seed).spawn(runs)``; run i always
        gets child i.
    executor : concurrent.futures.Executor, optional
        Where the runs go (``ProcessPoolExecutor``, a dask client's
        executor...); results are taken in run order, so they do not depend
        on the number of workers. None: in this process.
    progress : bool
        Show a progress bar over the runs (on a terminal).

    Returns
    -------
    MonteCarloResult
    """
    from cvgnav import monte_carlo  # the one runner; it builds on this module

    return monte_carlo.run_monte_carlo(spec, runs=runs, seed=seed, executor=executor, progress=progress)
