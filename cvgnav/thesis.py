"""The thesis's batch correction of the periodic bias (thesis Section 3.2, Appendix 2; DESIGN 3).

Reproduced step by step, as the baseline the filter must beat: least-squares
line x_i = a t_i + b through the gyro angle z, err = z - x, least-squares
sinusoid y = A sin(w t + phi) through err with all three parameters free
(started from a spectral estimate of err, not from the thesis's hard-coded
guess), err1 = err - y, figure of merit std(err)/std(err1), corrected
measurement z - y. :func:`thesis_fit` is the core on 1-D arrays,
:func:`correct_thesis` the wrapper that takes a
:class:`~cvgnav.logio.TurntableLog`; both return a :class:`ThesisResult`,
which implements :class:`cvgnav.results.CorrectionResult` (method
``"batch"``).

All arrays are SI (s, rad); degrees appear only in ``to_frame`` and
``summary`` (the DESIGN 5.2 boundary).
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass, field
from typing import TYPE_CHECKING

import numpy as np
import pandas as pd

from cvgnav import results, validate
from cvgnav.errors import InputError
from cvgnav.fitting import LineFit, SinusoidFit, fit_line, fit_sinusoid, sinusoid, spectral_estimate
from cvgnav.params import SEED_GYRO
from cvgnav.units import DEG
from cvgnav.validate import one_dimensional as _as_1d

if TYPE_CHECKING:  # pragma: no cover
    from cvgnav.logio import TurntableLog

#: Relative spread of the windowed table rate above which the thesis method
#: warns that its constant-rate assumption does not hold (table reference).
CONSTANT_RATE_TOLERANCE = 0.01
#: The same from the gyro angle alone, looser: the periodic error itself makes
#: the indicated rate swing by +-Delta(1/tau)/(2k) (the lock-in rate).
CONSTANT_RATE_TOLERANCE_GYRO = 0.10

__all__ = [
    "CONSTANT_RATE_TOLERANCE",
    "CONSTANT_RATE_TOLERANCE_GYRO",
    "LineFit",
    "SinusoidFit",
    "ThesisResult",
    "fit_line",
    "sinusoid",
    "spectral_estimate",
    "fit_sinusoid",
    "thesis_fit",
    "thesis_physical_parameters",
    "noise_for_figure_of_merit",
    "rate_variation",
    "correct_thesis",
]


def _wrap_half_pi(angle: float) -> float:
    """Angle wrapped to [-pi/2, pi/2), rad (axes are defined modulo pi)."""
    return (angle + 0.5 * math.pi) % math.pi - 0.5 * math.pi


@dataclass(frozen=True, eq=False)
class ThesisResult:
    """The thesis's batch correction of one record (thesis Section 3.2, Appendix 2).

    Implements :class:`cvgnav.results.CorrectionResult`.

    Attributes
    ----------
    time : ndarray, shape (N,)
        Sample times, s.
    gyro_angle : ndarray, shape (N,)
        z, the gyro angle, rad.
    line_fit : LineFit
        Step 2.
    sinusoid_fit : SinusoidFit
        Step 4.
    line, error, approximation, residual, corrected_angle : ndarray, shape (N,)
        x (step 2), err = z - x (step 3), y (step 4), err1 = err - y
        (step 5) and the corrected measurement z - y (step 6), rad.
    figure_of_merit : float
        std(err) / std(err1) (step 5; the thesis reports 3.7902).
    bryan_factor : float
        k used to interpret the sinusoid physically.
    damping_mismatch, damping_mismatch_sigma : float
        Delta(1/tau) = 2 k w A and its 1-sigma, 1/s (closed form, DESIGN 2.4).
    theta_tau, theta_tau_sigma : float
        theta_tau from the phase, in [-pi/2, pi/2), and its 1-sigma, rad.
    theta_tau_reference : str
        theta_tau's origin, :data:`cvgnav.results.PATTERN_ANGLE_LOGGED` or
        :data:`cvgnav.results.FIRST_SAMPLE`.
    warnings : tuple of str
        E.g. that the rate was not constant.
    method : str
        ``"batch"``.
    """

    time: np.ndarray
    gyro_angle: np.ndarray
    line_fit: LineFit
    sinusoid_fit: SinusoidFit
    line: np.ndarray
    error: np.ndarray
    approximation: np.ndarray
    residual: np.ndarray
    corrected_angle: np.ndarray
    figure_of_merit: float
    bryan_factor: float
    damping_mismatch: float
    damping_mismatch_sigma: float
    theta_tau: float
    theta_tau_sigma: float
    theta_tau_reference: str = results.FIRST_SAMPLE
    warnings: tuple[str, ...] = ()
    method: str = field(default="batch")

    @property
    def corrected(self) -> np.ndarray:
        """Alias of ``corrected_angle`` (the field's former name), rad."""
        return self.corrected_angle

    @property
    def corrected_angle_sigma(self) -> None:
        """None: the thesis method gives no sigma of the corrected angle."""
        return None

    def calibration(self, log: TurntableLog | None = None) -> None:
        """None: the thesis's sinusoid is tied to one record's rate and phase, not a calibration.

        Parameters
        ----------
        log : cvgnav.logio.TurntableLog, optional
            Unused (the interface's argument).
        """
        return None

    def to_frame(self) -> pd.DataFrame:
        """The corrected log: ``time_s``, ``corrected_angle_deg`` (z - y) and the thesis's intermediate series, deg."""
        return pd.DataFrame(
            {
                "time_s": self.time,
                "corrected_angle_deg": self.corrected_angle / DEG,
                "lsm_line_deg": self.line / DEG,
                "periodic_error_deg": self.error / DEG,
                "approximated_error_deg": self.approximation / DEG,
                "compensated_error_deg": self.residual / DEG,
            }
        )

    def summary(self) -> dict:
        """Flat summary: every key of :data:`cvgnav.results.COMMON_SUMMARY_KEYS` and each fitted coefficient.

        The thesis method does not separate a constant drift from the table
        rate (its line holds both), so the drift keys are None. ``n_samples``
        is kept beside ``samples`` for scripts that read it.
        """
        s = self.sinusoid_fit
        a_sig, w_sig, phi_sig = s.sigmas
        return {
            "method": self.method,
            "figure_of_merit": float(self.figure_of_merit),
            "damping_mismatch_per_s": float(self.damping_mismatch),
            "damping_mismatch_sigma_per_s": float(self.damping_mismatch_sigma),
            "theta_tau_deg": float(self.theta_tau / DEG),
            "theta_tau_sigma_deg": float(self.theta_tau_sigma / DEG),
            "drift_deg_per_h": None,
            "drift_sigma_deg_per_h": None,
            "line_slope_deg_per_s": self.line_fit.slope / DEG,
            "line_slope_sigma_deg_per_s": self.line_fit.slope_sigma / DEG,
            "line_intercept_deg": self.line_fit.intercept / DEG,
            "line_intercept_sigma_deg": self.line_fit.intercept_sigma / DEG,
            "sine_amplitude_deg": s.amplitude / DEG,
            "sine_amplitude_sigma_deg": a_sig / DEG,
            "sine_angular_frequency_rad_per_s": s.angular_frequency,
            "sine_angular_frequency_sigma_rad_per_s": w_sig,
            "sine_phase_rad": s.phase,
            "sine_phase_sigma_rad": phi_sig,
            "sine_start_amplitude_deg": s.start[0] / DEG,
            "sine_start_angular_frequency_rad_per_s": s.start[1],
            "sine_start_phase_rad": s.start[2],
            "sine_converged": bool(s.converged),
            "periodic_error_std_deg": float(np.std(self.error, ddof=1) / DEG),
            "compensated_error_std_deg": float(np.std(self.residual, ddof=1) / DEG),
            "bryan_factor": float(self.bryan_factor),
            "n_samples": int(self.time.size),
            "samples": int(self.time.size),
            "theta_tau_reference": self.theta_tau_reference,
        }


def thesis_physical_parameters(
    sinusoid_fit: SinusoidFit, line_fit: LineFit, *, bryan_factor: float, pattern_offset: float = 0.0
) -> tuple[float, float, float, float]:
    r"""Delta(1/tau) and theta_tau implied by the thesis's line and sinusoid (closed form of DESIGN 2.4).

    Parameters
    ----------
    sinusoid_fit : SinusoidFit
        The sinusoid A sin(w t + phi) of the indicated-angle error, rad.
    line_fit : LineFit
        The line a t + b through the gyro angle (its sign gives the rate's).
    bryan_factor : float
        k, dimensionless: the factor that turned the pattern angle into the
        indicated case angle alpha_g = -(theta - theta_0)/k.
    pattern_offset : float
        theta_ref = theta + k alpha_g, the constant that ties the logged
        pattern angle to the gyro angle (theta_0 of DESIGN 2.4), rad.

    Returns
    -------
    tuple of float
        (Delta(1/tau) 1/s, its sigma, theta_tau rad in [-pi/2, pi/2), its sigma).

    Notes
    -----
    Under a constant rate Omega the error is, to first order in
    epsilon = Delta(1/tau)/(2 k Omega),
    :math:`-\frac{\Delta(1/\tau)}{4k^2\Omega}\cos 2(\bar\theta(t)-\theta_\tau)`
    about the mean ramp of the pattern angle, which the line gives:
    :math:`\bar\theta(t) = \theta_{ref} - k (a t + b)`, with
    :math:`w = 2k|a|`. Hence :math:`\Delta(1/\tau) = 2 k w A` (the
    pattern-angle amplitude k A times twice the pattern's frequency w, so
    proportional to k for a given record) and
    :math:`\theta_\tau = \theta_{ref} - k b + (\phi + \pi/2)/2` for
    Omega > 0, :math:`\theta_{ref} - k b - (\phi - \pi/2)/2` for Omega < 0.
    The ramp matters: the pattern's mean ramp starts
    :math:`(\epsilon/2)\cos 2(\theta_0-\theta_\tau)` away from
    theta_0 (the constant of the first-order solution, which the line's b
    holds), and referring the phase to theta_0 instead would bias theta_tau
    by that much (0.15 deg at 180 deg/s for the seed gyro). Sigmas by
    first-order propagation, the line and sinusoid taken as independent.
    """
    k = float(bryan_factor)
    amp, w, phi = sinusoid_fit.amplitude, sinusoid_fit.angular_frequency, sinusoid_fit.phase
    cov = sinusoid_fit.covariance
    dmis = 2.0 * k * w * amp
    g_d = np.array([2.0 * k * w, 2.0 * k * amp, 0.0])
    ramp0 = pattern_offset - k * line_fit.intercept
    if line_fit.slope >= 0:
        theta_tau = ramp0 + 0.5 * (phi + 0.5 * math.pi)
        g_t = np.array([0.0, 0.0, 0.5])
    else:
        theta_tau = ramp0 - 0.5 * (phi - 0.5 * math.pi)
        g_t = np.array([0.0, 0.0, -0.5])
    sig_d = math.sqrt(max(float(g_d @ cov @ g_d), 0.0))
    sig_t = math.sqrt(max(float(g_t @ cov @ g_t), 0.0) + (k * line_fit.intercept_sigma) ** 2)
    return dmis, sig_d, _wrap_half_pi(theta_tau), sig_t


def thesis_fit(
    time: np.ndarray,
    z: np.ndarray,
    *,
    bryan_factor: float = SEED_GYRO.bryan_factor,
    pattern_offset: float = 0.0,
    start: tuple[float, float, float] | None = None,
    has_pattern_angle: bool = False,
) -> ThesisResult:
    """The thesis's batch method on one record (thesis Section 3.2, Appendix 2; DESIGN 3).

    Parameters
    ----------
    time : ndarray, shape (N,)
        Sample times, s.
    z : ndarray, shape (N,)
        Gyro angle, rad, under a constant table rate.
    bryan_factor : float
        k, dimensionless, only to express the sinusoid as Delta(1/tau) and
        theta_tau; checked by :func:`cvgnav.validate.bryan_factor`.
    pattern_offset : float
        theta + k z, rad: what ties the pattern angle to z (0 when theta is
        taken as -k z); only for theta_tau.
    start : tuple of float, optional
        Starting guess of the sinusoid; default the spectral estimate.
    has_pattern_angle : bool
        Whether ``pattern_offset`` came from a logged pattern angle (theta_tau
        then from the X electrode) or theta was taken as -k z (theta_tau
        relative to the first sample's pattern angle).

    Returns
    -------
    ThesisResult

    Notes
    -----
    Steps 2 to 6 of Appendix 2: line x_i = a t_i + b by least squares;
    err = z - x; y = A sin(w t + phi) by least squares on err with A, w, phi
    free; err1 = err - y; figure of merit std(err)/std(err1) (Matlab's
    ``std``, N - 1 normalisation); correction z - y. Being sequential, the
    method is biased: the line of step 2 absorbs the part of the sinusoid
    that projects on [1, t], so A is low when the record holds few periods.
    """
    k = validate.bryan_factor(bryan_factor, source="bryan_factor")
    t = _as_1d("time", time)
    z = _as_1d("z", z, t.size)
    if not np.all(np.isfinite(t)) or not np.all(np.isfinite(z)):
        raise InputError("the thesis method needs finite times and gyro angles on every sample")
    line_fit = fit_line(t, z)
    line = line_fit(t)
    err = z - line
    sin_fit = fit_sinusoid(t, err, start)
    y = sin_fit(t)
    err1 = err - y
    err1_std = float(np.std(err1, ddof=1))
    merit = float(np.std(err, ddof=1)) / err1_std if err1_std > 0 else math.inf
    dmis, dmis_sig, theta_tau, theta_tau_sig = thesis_physical_parameters(
        sin_fit, line_fit, bryan_factor=k, pattern_offset=pattern_offset
    )
    warnings = ()
    if not sin_fit.converged:
        warnings = ("the least-squares sinusoid did not converge to its tolerances",)
    return ThesisResult(
        time=t,
        gyro_angle=z,
        line_fit=line_fit,
        sinusoid_fit=sin_fit,
        line=line,
        error=err,
        approximation=y,
        residual=err1,
        corrected_angle=z - y,
        figure_of_merit=merit,
        bryan_factor=k,
        damping_mismatch=dmis,
        damping_mismatch_sigma=dmis_sig,
        theta_tau=theta_tau,
        theta_tau_sigma=theta_tau_sig,
        theta_tau_reference=results.theta_tau_reference(has_pattern_angle),
        warnings=warnings,
    )


def noise_for_figure_of_merit(error_std: float, residual_std: float, target: float) -> float:
    r"""White readout noise that brings the thesis's figure of merit to ``target``.

    Parameters
    ----------
    error_std : float
        std(err) of a noise-free run (any angle unit).
    residual_std : float
        std(err1) of the same noise-free run (what the sinusoid leaves).
    target : float
        Wanted std(err)/std(err1), > 1 (the thesis's 3.79).

    Returns
    -------
    float
        sigma, same unit as the inputs.

    Notes
    -----
    White noise of variance sigma^2 adds to both variances:
    :math:`R^2 = (s^2 + \sigma^2)/(r^2 + \sigma^2)`, so
    :math:`\sigma^2 = (s^2 - R^2 r^2)/(R^2 - 1)`. With r = 0 and a pure
    sinusoid (s^2 = A^2/2) this is the closed form
    :math:`\sigma = A/\sqrt{2(R^2-1)}` behind
    ``params.THESIS_LIKE_READOUT_NOISE_DEG``.
    """
    if not target > 1:
        raise InputError(f"the figure of merit must exceed 1, got {target}")
    value = (error_std**2 - target**2 * residual_std**2) / (target**2 - 1.0)
    if value <= 0:
        raise InputError(
            f"a noise-free run already has a figure of merit {error_std / residual_std:.3g} below {target}"
        )
    return math.sqrt(value)


def rate_variation(time: np.ndarray, angle: np.ndarray, *, windows: int = 20) -> tuple[float, float]:
    """Mean rate and relative spread of the windowed rate of an angle record.

    Parameters
    ----------
    time : ndarray, shape (N,)
        Times, s (samples with NaN angle are ignored).
    angle : ndarray, shape (N,)
        An angle, rad (table or gyro).
    windows : int
        Number of equal-length windows; each gets a least-squares slope.

    Returns
    -------
    tuple of float
        (mean rate rad/s, (max - min) of the window rates / |mean rate|);
        the spread is inf when the mean rate is zero and NaN when fewer than
        two windows hold enough samples.
    """
    t = _as_1d("time", time)
    a = _as_1d("angle", angle, t.size)
    ok = np.isfinite(a)
    t, a = t[ok], a[ok]
    if t.size < 6:
        return math.nan, math.nan
    edges = np.linspace(t[0], t[-1], windows + 1)
    index = np.clip(np.searchsorted(edges, t, side="right") - 1, 0, windows - 1)
    rates = []
    for j in range(windows):
        sel = index == j
        if np.count_nonzero(sel) >= 3 and np.ptp(t[sel]) > 0:
            tc = t[sel] - t[sel].mean()
            rates.append(float(np.dot(tc, a[sel] - a[sel].mean()) / np.dot(tc, tc)))
    if len(rates) < 2:
        return math.nan, math.nan
    mean = fit_line(t, a).slope
    if mean == 0:
        return 0.0, math.inf
    return float(mean), float((max(rates) - min(rates)) / abs(mean))


def _thesis_warnings(time: np.ndarray, gyro: np.ndarray, table: np.ndarray) -> list[str]:
    """Where the log breaks the method's assumptions: uniform sampling and a constant rate."""
    warnings = []
    steps = np.diff(time)
    if steps.size and np.ptp(steps) > 1e-6 * np.median(steps):
        warnings.append(
            "the thesis method assumes uniform sampling (t_i = i dt); this log's sample times are not uniform"
        )
    if np.count_nonzero(np.isfinite(table)) >= 0.5 * table.size:
        rate, spread = rate_variation(time, table)
        source, tol = "table", CONSTANT_RATE_TOLERANCE
    else:
        rate, spread = rate_variation(time, gyro)
        source, tol = "gyro", CONSTANT_RATE_TOLERANCE_GYRO
    if math.isfinite(rate) and not spread <= tol:
        warnings.append(
            f"the thesis method assumes a constant table rate; the {source} rate of this log varies by "
            f"{100 * spread:.3g} % of its mean {rate / DEG:.4g} deg/s (use --method lsq or ekf)"
        )
    return warnings


def correct_thesis(log: TurntableLog, *, bryan_factor: float) -> ThesisResult:
    """The thesis's batch method on a turntable log (the ``batch`` method of ``cvgnav correct``).

    Parameters
    ----------
    log : cvgnav.logio.TurntableLog
        The log; its gyro angle on every sample is z.
    bryan_factor : float
        k, dimensionless, already resolved by the caller (DESIGN 5.2:
        override, else the simulator's, else the seed gyro's) and checked
        here by :func:`cvgnav.validate.bryan_factor`; it gives Delta(1/tau)
        and theta_tau (and the pattern angle when the log has none).

    Returns
    -------
    ThesisResult
        With a warning when the table rate is not constant or the sampling
        is not uniform; the fit is computed regardless, as the thesis would.
    """
    k = validate.bryan_factor(bryan_factor, source="bryan_factor")
    time = log.time
    gyro = log.gyro_angle
    theta = log.pattern_angle(k)
    # theta_0 of DESIGN 2.4 (exact when the columns agree), averaged modulo pi: a readout may wrap theta
    offset = 0.5 * float(np.angle(np.mean(np.exp(2j * (theta + k * gyro)))))
    result = thesis_fit(time, gyro, bryan_factor=k, pattern_offset=offset, has_pattern_angle=log.has_pattern_angle)
    warnings = _thesis_warnings(time, gyro, log.table_angle) + list(result.warnings)
    return dataclasses.replace(result, warnings=tuple(warnings))
