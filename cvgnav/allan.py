r"""Allan deviation of a gyro's angle record, and the noise terms read off it (IEEE Std 952).

A whole-angle gyro reports an angle, which is the Allan deviation's phase
data: the overlapping Allan deviation of the angle x_n sampled every tau_0
is, at tau = m tau_0 (allantools' ``oadev``, NIST SP 1065 eq. 11),

.. math::

    \sigma^2(\tau) = \frac{1}{2 \tau^2 (N - 2m)} \sum_{n=1}^{N-2m} (x_{n+2m} - 2 x_{n+m} + x_n)^2,

a rate (rad/s here, deg/h in the frames). Feed it the angle *error*
(indicated minus true or reference angle) when the table rate varies; at a
constant rate the rate cancels in the second difference, so the output
itself will do.

IEEE Std 952-1997 Annex C: each noise term of a gyro shows as a line of its
own slope on the log-log plot, and the coefficient is read where the line
crosses a conventional tau.

=================================  ======  ==================================  =========================
term                               slope   Allan variance                      read at
=================================  ======  ==================================  =========================
white angle noise Q (the readout   -1      3 Q^2 / tau^2                       tau = sqrt(3)
noise of a whole-angle gyro, the
quantisation term of IEEE 952)
angle random walk N                -1/2    N^2 / tau                           tau = 1
bias instability B                 0       (2 ln 2 / pi) B^2 = (0.664 B)^2     the flat minimum / 0.664
rate random walk K                 +1/2    K^2 tau / 3                         tau = 3
rate ramp R                        +1      R^2 tau^2 / 2                       tau = sqrt(2)
=================================  ======  ==================================  =========================

:func:`noise_terms` locates the lines by a weighted non-negative least-squares
fit of that sum to the Allan variance (IEEE 952 Annex C's power-law sum), so
that a neighbouring term (the readout noise next to the angle random walk)
does not bias the line read off; a term is reported only where it carries at
least half the fitted variance at some analysed tau (it is *resolved*), and
none is when the sum does not describe the curve (:data:`FIT_LOG_RMS_LIMIT`:
a periodic error is not a power law). The
bias instability is the curve's minimum over the analysed tau divided by
0.664. Every point of the curve lies above the flat floor 0.664 B, so this
is an upper bound always and the value itself when the minimum is a flat
part inside the analysed range; at either end of the range (a curve still
falling at the longest tau, or rising from the shortest), or on a curve the
power-law sum does not describe, it is only the bound
(:attr:`NoiseTerms.bias_instability_bound`).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import pandas as pd

from cvgnav.errors import InputError
from cvgnav.units import DEG, DEG_PER_H, DEG_PER_H_PER_RT_H, DEG_PER_RT_H

BIAS_INSTABILITY_FACTOR = math.sqrt(2.0 * math.log(2.0) / math.pi)
"""sqrt(2 ln 2 / pi) = 0.664: the flat floor of the Allan deviation is 0.664 B (IEEE 952 C.1.3)."""

MIN_EDF = 10.0
"""Fewest equivalent degrees of freedom of a point used in a read-off (about 22 % 1-sigma on sigma)."""

RESOLVED_SHARE = 0.5
"""A term is resolved where it carries at least this share of the fitted Allan variance."""

FIT_LOG_RMS_LIMIT = 0.2
"""Largest RMS of ln(fitted / measured sigma) for which the power-law sum describes the curve.

Seeded sums of the IEEE 952 terms fit to 0.08 or better; a periodic error
(the uncorrected gyro's 2 k Omega term) leaves 1 or more, and no term is then read off.
"""

# exponent of tau in the Allan variance, and sigma^2 = (coefficient factor) * term^2 * tau^p
_POWERS = (-2, -1, 0, 1, 2)
_FACTORS = (3.0, 1.0, BIAS_INSTABILITY_FACTOR**2, 1.0 / 3.0, 0.5)
_TERMS = ("angle_white_noise", "angle_random_walk", "bias_floor", "rate_random_walk", "rate_ramp")


@dataclass(frozen=True, eq=False)
class AllanDeviation:
    """The overlapping Allan deviation of one angle record, SI.

    Attributes
    ----------
    tau : ndarray, shape (M,)
        Averaging times, s.
    deviation : ndarray, shape (M,)
        sigma(tau), rad/s.
    edf : ndarray, shape (M,)
        Equivalent degrees of freedom of each point (white rate noise,
        allantools ``edf_simple``); sigma's relative 1-sigma is about 1/sqrt(2 edf).
    samples : int
        Angle samples N.
    sample_interval : float
        tau_0, s.
    """

    tau: np.ndarray
    deviation: np.ndarray
    edf: np.ndarray
    samples: int
    sample_interval: float

    @property
    def relative_error(self) -> np.ndarray:
        """1/sqrt(2 edf): the relative 1-sigma of each sigma(tau), shape (M,)."""
        return 1.0 / np.sqrt(2.0 * self.edf)

    def slope(self) -> np.ndarray:
        """Local log-log slope d ln sigma / d ln tau, shape (M,) (NaN with fewer than two points).

        Returns
        -------
        ndarray, shape (M,)
        """
        if self.tau.size < 2:
            return np.full(self.tau.shape, np.nan)
        return np.gradient(np.log(self.deviation), np.log(self.tau))

    def to_frame(self) -> pd.DataFrame:
        """The curve in file units.

        Returns
        -------
        pandas.DataFrame
            ``tau_s``, ``allan_deviation_deg_h``, ``relative_error`` and ``edf``.
        """
        return pd.DataFrame(
            {
                "tau_s": self.tau,
                "allan_deviation_deg_h": self.deviation / DEG_PER_H,
                "relative_error": self.relative_error,
                "edf": self.edf,
            }
        )


def allan_deviation(
    time: np.ndarray, angle: np.ndarray, *, taus_per_decade: int = 10, max_fraction: float = 0.25
) -> AllanDeviation:
    """Overlapping Allan deviation of a uniformly sampled angle (allantools ``oadev``, phase data).

    Parameters
    ----------
    time : ndarray, shape (N,)
        Sample times, s, uniformly spaced (to 1e-6 of the interval).
    angle : ndarray, shape (N,)
        The angle, rad, finite: the gyro's indicated angle, or better its
        error against the true or reference angle (module notes).
    taus_per_decade : int
        Density of the logarithmic grid of averaging factors m (duplicates removed).
    max_fraction : float
        Longest tau as a fraction of the record length, in (0, 0.5].

    Returns
    -------
    AllanDeviation

    Raises
    ------
    InputError
        Mismatched, non-finite or non-uniform input, or too short a record.

    Notes
    -----
    sigma^2(m tau_0) = sum (x_{n+2m} - 2 x_{n+m} + x_n)^2 / (2 (m tau_0)^2 (N - 2m)), NIST SP 1065 eq. 11.
    """
    import allantools

    time = np.asarray(time, dtype=float)
    angle = np.asarray(angle, dtype=float)
    if time.shape != angle.shape or time.ndim != 1:
        raise InputError(f"Allan deviation: time and angle must be 1-D of one length, got {time.shape}, {angle.shape}")
    if time.size < 8:
        raise InputError(f"Allan deviation: need at least 8 samples, got {time.size}")
    if not (np.all(np.isfinite(time)) and np.all(np.isfinite(angle))):
        raise InputError("Allan deviation: the record must be finite (pass one contiguous stretch, no NaN)")
    if not 0.0 < max_fraction <= 0.5 or taus_per_decade < 1:
        raise InputError("Allan deviation: max_fraction must lie in (0, 0.5] and taus_per_decade be >= 1")
    steps = np.diff(time)
    tau0 = float(np.median(steps))
    if not tau0 > 0 or np.ptp(steps) > 1e-6 * tau0:
        raise InputError("Allan deviation: the samples must be uniformly spaced in time")
    n = time.size
    m_max = max(1, int(max_fraction * (n - 1)))
    decades = max(math.log10(m_max), 1e-9)
    m = np.unique(np.round(np.logspace(0.0, decades, int(math.ceil(decades * taus_per_decade)) + 1)).astype(int))
    tau, deviation, _, _ = allantools.oadev(angle, rate=1.0 / tau0, data_type="phase", taus=m * tau0)
    m = np.round(np.asarray(tau) / tau0).astype(int)
    edf = np.array([allantools.edf_simple(n, int(mi), 0) for mi in m], dtype=float)
    return AllanDeviation(
        tau=np.asarray(tau, float), deviation=np.asarray(deviation, float), edf=edf, samples=n, sample_interval=tau0
    )


@dataclass(frozen=True)
class NoiseTerms:
    """The IEEE 952 noise terms read off one Allan deviation, SI (None: not resolved).

    Attributes
    ----------
    angle_white_noise : float or None
        Q, rad: the white angle noise (a whole-angle gyro's readout noise, 1 sigma per sample).
    angle_random_walk : float or None
        N, rad/sqrt(s): the slope -1/2 line at tau = 1 s.
    rate_random_walk : float or None
        K, rad/s/sqrt(s): the slope +1/2 line at tau = 3 s.
    bias_instability : float
        B, rad/s: the curve's minimum / 0.664.
    bias_instability_tau : float
        Where that minimum is, s.
    bias_instability_bound : bool
        The minimum is at an end of the analysed range, or the curve is not a
        power-law sum (no flat part seen): B is an upper bound.
    fit_log_rms : float
        RMS of ln(fitted / measured sigma) over the analysed points: the
        power-law sum describes the curve when this is small (a periodic
        error, which is not a power law, makes it large).
    """

    angle_white_noise: float | None
    angle_random_walk: float | None
    rate_random_walk: float | None
    bias_instability: float
    bias_instability_tau: float
    bias_instability_bound: bool
    fit_log_rms: float

    def describe(self) -> str:
        """One line for a legend or a table cell, file units.

        Returns
        -------
        str
            The resolved terms and the bias instability (with a <= when a bound),
            or why nothing was read off.
        """
        values = self.to_dict()
        bias = f"B {'<=' if self.bias_instability_bound else '='} {values['bias_instability_deg_per_h']:.3g} deg/h"
        if not self.fit_log_rms <= FIT_LOG_RMS_LIMIT:
            return f"not a power-law sum (a periodic error?): no term read off; {bias}"
        parts = [
            f"{name} = {values[key]:.3g} {unit}"
            for name, key, unit in (
                ("Q", "angle_white_noise_deg", "deg"),
                ("N", "angle_random_walk_deg_per_rt_h", "deg/rt(h)"),
                ("K", "rate_random_walk_deg_per_h_per_rt_h", "deg/h/rt(h)"),
            )
            if values[key] is not None
        ]
        return ", ".join(parts + [bias])

    def to_dict(self) -> dict:
        """The terms in file units, None where not resolved.

        Returns
        -------
        dict
            ``angle_white_noise_deg``, ``angle_random_walk_deg_per_rt_h``,
            ``rate_random_walk_deg_per_h_per_rt_h``, ``bias_instability_deg_per_h``,
            ``bias_instability_tau_s``, ``bias_instability_bound``, ``fit_log_rms``.
        """

        def scaled(value, unit):
            return None if value is None else value / unit

        return {
            "angle_white_noise_deg": scaled(self.angle_white_noise, DEG),
            "angle_random_walk_deg_per_rt_h": scaled(self.angle_random_walk, DEG_PER_RT_H),
            "rate_random_walk_deg_per_h_per_rt_h": scaled(self.rate_random_walk, DEG_PER_H_PER_RT_H),
            "bias_instability_deg_per_h": self.bias_instability / DEG_PER_H,
            "bias_instability_tau_s": self.bias_instability_tau,
            "bias_instability_bound": self.bias_instability_bound,
            "fit_log_rms": self.fit_log_rms,
        }


def power_law_fit(adev: AllanDeviation) -> tuple[np.ndarray, np.ndarray]:
    """Weighted non-negative least squares of the IEEE 952 power-law sum to the Allan variance.

    Parameters
    ----------
    adev : AllanDeviation
        The curve; points with fewer than :data:`MIN_EDF` degrees of freedom are left out.

    Returns
    -------
    coefficients : ndarray, shape (5,)
        A_p >= 0 of sigma^2 = sum A_p tau^p for p = -2, -1, 0, 1, 2 (SI).
    used : ndarray of bool, shape (M,)
        The points fitted.

    Notes
    -----
    Each point's residual is weighted by the 1-sigma of its Allan variance,
    sigma^2 sqrt(2/edf), taken from the fit itself after a first pass on the
    measured values (the measured values alone would pull the fit low).
    """
    from scipy.optimize import nnls

    used = adev.edf >= MIN_EDF
    if np.count_nonzero(used) < 2:
        used = np.ones(adev.tau.shape, dtype=bool)
    tau, variance = adev.tau[used], adev.deviation[used] ** 2
    basis = np.column_stack([tau**p for p in _POWERS])
    scale = np.sqrt(2.0 / adev.edf[used])
    reference = variance
    coefficients = np.zeros(len(_POWERS))
    for _ in range(3):
        weight = 1.0 / (reference * scale)
        column_norm = np.linalg.norm(basis * weight[:, None], axis=0)
        column_norm[column_norm == 0] = 1.0
        solution, _ = nnls(basis * weight[:, None] / column_norm, variance * weight)
        coefficients = solution / column_norm
        fitted = basis @ coefficients
        reference = np.where(fitted > 0, fitted, variance)
    return coefficients, used


def noise_terms(adev: AllanDeviation) -> NoiseTerms:
    """Read the angle random walk, the bias instability and their neighbours off an Allan deviation.

    Parameters
    ----------
    adev : AllanDeviation
        From :func:`allan_deviation`.

    Returns
    -------
    NoiseTerms

    Notes
    -----
    IEEE Std 952-1997 Annex C (module table): N is the slope -1/2 line at
    tau = 1 s, N = sqrt(A_-1); Q = sqrt(A_-2 / 3); K = sqrt(3 A_1), with the
    A_p of :func:`power_law_fit`; B = min sigma / 0.664 over the points with
    at least :data:`MIN_EDF` degrees of freedom.
    """
    coefficients, used = power_law_fit(adev)
    tau = adev.tau[used]
    parts = np.column_stack([a * tau**p for a, p in zip(coefficients, _POWERS, strict=True)])
    total = parts.sum(axis=1)
    with np.errstate(divide="ignore", invalid="ignore"):
        share = np.where(total[:, None] > 0, parts / total[:, None], 0.0)
        fit_log_rms = float(np.sqrt(np.mean(np.log(np.sqrt(total) / adev.deviation[used]) ** 2)))
    if not math.isfinite(fit_log_rms):
        fit_log_rms = math.inf
    described = fit_log_rms <= FIT_LOG_RMS_LIMIT
    resolved = (share.max(axis=0) >= RESOLVED_SHARE) & described
    term = {
        name: math.sqrt(a / f) if ok and a > 0 else None
        for name, a, f, ok in zip(_TERMS, coefficients, _FACTORS, resolved, strict=True)
    }
    i_min = int(np.argmin(adev.deviation[used]))
    return NoiseTerms(
        angle_white_noise=term["angle_white_noise"],
        angle_random_walk=term["angle_random_walk"],
        rate_random_walk=term["rate_random_walk"],
        bias_instability=float(adev.deviation[used][i_min] / BIAS_INSTABILITY_FACTOR),
        bias_instability_tau=float(tau[i_min]),
        bias_instability_bound=bool(i_min in (0, tau.size - 1) or not described),
        fit_log_rms=fit_log_rms,
    )
