"""Batch (offline) correction of the periodic bias: the thesis's method and a physics least squares.

Two methods, each a pure numerical core on 1-D arrays and a thin wrapper that
takes a :class:`~cvgnav.logio.TurntableLog`:

``batch`` -- the thesis's method (thesis Section 3.2 and its Appendix 2
    Matlab code; DESIGN 3), reproduced step by step: least-squares line
    x_i = a t_i + b through the gyro angle z, err = z - x, least-squares
    sinusoid y = A sin(w t + phi) through err with all three parameters free
    (started from a spectral estimate of err, not from the thesis's
    hard-coded guess), err1 = err - y, figure of merit std(err)/std(err1),
    corrected measurement z - y. :func:`thesis_fit`, :func:`correct_thesis`.

``lsq`` -- a nonlinear least squares of the drift model of DESIGN 2.4 on
    every reference sample at once, for any rate profile.
    :func:`lsq_fit`, :func:`correct_lsq`.

All arrays are SI (s, rad); degrees appear only in ``to_frame`` and
``summary`` (the DESIGN 5.2 boundary).
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass, field

import numpy as np
import pandas as pd
from scipy.optimize import least_squares

from cvgnav.errors import InputError
from cvgnav.params import SEED_GYRO
from cvgnav.units import DEG, DEG_PER_H

#: Relative spread of the windowed table rate above which the thesis method
#: warns that its constant-rate assumption does not hold (table reference).
CONSTANT_RATE_TOLERANCE = 0.01
#: The same from the gyro angle alone, looser: the periodic error itself makes
#: the indicated rate swing by +-Delta(1/tau)/(2k) (the lock-in rate).
CONSTANT_RATE_TOLERANCE_GYRO = 0.10

__all__ = [
    "LineFit",
    "SinusoidFit",
    "ThesisResult",
    "LsqResult",
    "fit_line",
    "sinusoid",
    "spectral_estimate",
    "fit_sinusoid",
    "thesis_fit",
    "thesis_physical_parameters",
    "noise_for_figure_of_merit",
    "rate_variation",
    "correct_thesis",
    "drift_integrals",
    "lsq_fit",
    "correct_lsq",
]


def _wrap_pi(angle: float) -> float:
    """Angle wrapped to [-pi, pi), rad."""
    return (angle + math.pi) % (2.0 * math.pi) - math.pi


def _wrap_half_pi(angle: float) -> float:
    """Angle wrapped to [-pi/2, pi/2), rad (axes are defined modulo pi)."""
    return (angle + 0.5 * math.pi) % math.pi - 0.5 * math.pi


def _as_1d(name: str, values, size: int | None = None) -> np.ndarray:
    array = np.asarray(values, dtype=float)
    if array.ndim != 1:
        raise InputError(f"{name} must be one-dimensional, got shape {array.shape}")
    if size is not None and array.size != size:
        raise InputError(f"{name} has {array.size} samples, expected {size}")
    return array


# --------------------------------------------------------------------------
# Thesis method, step 2: the least-squares line
# --------------------------------------------------------------------------
@dataclass(frozen=True)
class LineFit:
    """Least-squares line x = slope * t + intercept (thesis Appendix 2, step 2).

    Attributes
    ----------
    slope : float
        a, rad/s (the mean indicated rate).
    intercept : float
        b, rad (the line's value at t = 0 of the time axis used).
    slope_sigma, intercept_sigma : float
        1-sigma from the residual variance, rad/s and rad.
    """

    slope: float
    intercept: float
    slope_sigma: float
    intercept_sigma: float

    def __call__(self, time: np.ndarray) -> np.ndarray:
        """The line at ``time`` (s), rad."""
        return self.slope * np.asarray(time, dtype=float) + self.intercept


def fit_line(time: np.ndarray, z: np.ndarray) -> LineFit:
    """Least-squares line through z(t) (thesis Appendix 2, step 2).

    Parameters
    ----------
    time : ndarray, shape (N,)
        Sample times t_i, s. The thesis's Matlab uses t_i = i * dt with
        i = 1..N; any time axis gives the same residual z - x.
    z : ndarray, shape (N,)
        Gyro angle, rad.

    Returns
    -------
    LineFit

    Notes
    -----
    Minimises :math:`\\sum_i (z_i - a t_i - b)^2`. The thesis solves the
    design matrix [t_i, 1] with Matlab's ``lsqr``; here the normal equations
    are solved in centred form, which is the same minimiser computed without
    the cancellation of large t:

    .. math:: a = \\frac{\\sum (t_i - \\bar t)(z_i - \\bar z)}{\\sum (t_i - \\bar t)^2},
              \\qquad b = \\bar z - a \\bar t
    """
    t = _as_1d("time", time)
    z = _as_1d("z", z, t.size)
    n = t.size
    if n < 3:
        raise InputError(f"the least-squares line needs at least 3 samples, got {n}")
    t_mean = t.mean()
    z_mean = z.mean()
    tc = t - t_mean
    sxx = float(np.dot(tc, tc))
    if not sxx > 0:
        raise InputError("the least-squares line needs at least two distinct sample times")
    slope = float(np.dot(tc, z - z_mean)) / sxx
    intercept = float(z_mean - slope * t_mean)
    residual = z - (slope * t + intercept)
    variance = float(np.dot(residual, residual)) / (n - 2)
    slope_sigma = math.sqrt(variance / sxx)
    intercept_sigma = math.sqrt(variance * (1.0 / n + t_mean**2 / sxx))
    return LineFit(slope, intercept, slope_sigma, intercept_sigma)


# --------------------------------------------------------------------------
# Thesis method, step 4: the least-squares sinusoid
# --------------------------------------------------------------------------
def sinusoid(time: np.ndarray, amplitude: float, angular_frequency: float, phase: float) -> np.ndarray:
    """Y = A sin(w t + phi) (thesis Appendix 2, step 4), in the unit of A."""
    return amplitude * np.sin(angular_frequency * np.asarray(time, dtype=float) + phase)


@dataclass(frozen=True)
class SinusoidFit:
    """Least-squares sinusoid y = A sin(w t + phi) (thesis Appendix 2, step 4).

    Attributes
    ----------
    amplitude : float
        A >= 0, in the unit of the fitted data (rad for the gyro angle).
    angular_frequency : float
        w > 0, rad/s.
    phase : float
        phi in [-pi, pi), rad, referred to t = 0 of the time axis used.
    covariance : ndarray, shape (3, 3)
        Covariance of (A, w, phi): residual variance times (J^T J)^-1.
    cost : float
        Half the residual sum of squares, (unit of A)^2.
    start : tuple of float
        The starting guess (A_0, w_0, phi_0) of the iteration.
    converged : bool
        Whether the Levenberg-Marquardt iteration met its tolerances.
    evaluations : int
        Residual evaluations used.
    """

    amplitude: float
    angular_frequency: float
    phase: float
    covariance: np.ndarray
    cost: float
    start: tuple[float, float, float]
    converged: bool
    evaluations: int

    @property
    def sigmas(self) -> tuple[float, float, float]:
        """1-sigma of (A, w, phi)."""
        d = np.sqrt(np.clip(np.diag(self.covariance), 0.0, None))
        return float(d[0]), float(d[1]), float(d[2])

    def __call__(self, time: np.ndarray) -> np.ndarray:
        """The sinusoid at ``time`` (s)."""
        return sinusoid(time, self.amplitude, self.angular_frequency, self.phase)


def _normalise_sinusoid(amplitude: float, angular_frequency: float, phase: float) -> tuple[float, float, float]:
    """The same sinusoid with A >= 0, w >= 0 and phi in [-pi, pi)."""
    if angular_frequency < 0:  # A sin(-w t + phi) = -A sin(w t - phi)
        angular_frequency, phase, amplitude = -angular_frequency, -phase, -amplitude
    if amplitude < 0:
        amplitude, phase = -amplitude, phase + math.pi
    return amplitude, angular_frequency, _wrap_pi(phase)


def _linear_sinusoid(t: np.ndarray, err: np.ndarray, w: float) -> tuple[float, float]:
    """Amplitude and phase of the least-squares sinusoid at a fixed frequency w."""
    basis = np.column_stack([np.sin(w * t), np.cos(w * t)])
    (c_sin, c_cos), *_ = np.linalg.lstsq(basis, err, rcond=None)
    # c_sin sin(wt) + c_cos cos(wt) = A sin(wt + phi)
    return float(math.hypot(c_sin, c_cos)), float(math.atan2(c_cos, c_sin))


def spectral_estimate(time: np.ndarray, error: np.ndarray) -> tuple[float, float, float]:
    """Starting guess (A_0, w_0, phi_0) for the sinusoid fit, from the spectrum of the error.

    Parameters
    ----------
    time : ndarray, shape (N,)
        Sample times, s (uniform spacing assumed for the FFT).
    error : ndarray, shape (N,)
        The periodic error err, any unit.

    Returns
    -------
    tuple of float
        A_0 (unit of ``error``), w_0 (rad/s), phi_0 (rad).

    Notes
    -----
    w_0 is the peak of the Hann-windowed, zero-padded periodogram of err,
    refined by a parabola through the log-magnitudes of the three bins
    around it; frequencies of less than one cycle per record are excluded,
    as the line of step 2 has removed them. A_0 and phi_0 are the linear
    least-squares amplitude and phase at w_0. This replaces the thesis's
    hard-coded ``x0 = [0.2658 2.3763 -0.1484]``.
    """
    t = _as_1d("time", time)
    e = _as_1d("error", error, t.size)
    n = t.size
    if n < 8:
        raise InputError(f"the sinusoid fit needs at least 8 samples, got {n}")
    dt = (t[-1] - t[0]) / (n - 1)
    span = t[-1] - t[0]
    n_fft = 1 << int(math.ceil(math.log2(min(max(16 * n, 4096), 1 << 24))))
    n_fft = max(n_fft, 1 << int(math.ceil(math.log2(n))))
    spectrum = np.abs(np.fft.rfft((e - e.mean()) * np.hanning(n), n=n_fft))
    w_axis = 2.0 * math.pi * np.fft.rfftfreq(n_fft, d=dt)
    allowed = w_axis >= 2.0 * math.pi / span
    allowed[-1] = False
    if not allowed[1:].any():
        raise InputError("record too short for a spectral estimate of the periodic error")
    masked = np.where(allowed, spectrum, -np.inf)
    i = int(np.argmax(masked))
    w0 = float(w_axis[i])
    if 0 < i < spectrum.size - 1 and allowed[i - 1] and allowed[i + 1]:
        ym, y0, yp = np.log(spectrum[i - 1 : i + 2] + 1e-300)
        denom = ym - 2.0 * y0 + yp
        if denom < 0:
            w0 += float(0.5 * (ym - yp) / denom) * (w_axis[1] - w_axis[0])
    a0, phi0 = _linear_sinusoid(t, e, w0)
    return a0, w0, phi0


def fit_sinusoid(time: np.ndarray, error: np.ndarray, start: tuple[float, float, float] | None = None) -> SinusoidFit:
    """Least-squares sinusoid A sin(w t + phi) through err, all three free (thesis step 4).

    Parameters
    ----------
    time : ndarray, shape (N,)
        Sample times, s.
    error : ndarray, shape (N,)
        The periodic error err = z - line.
    start : tuple of float, optional
        (A_0, w_0, phi_0); by default :func:`spectral_estimate`.

    Returns
    -------
    SinusoidFit

    Notes
    -----
    Minimises :math:`\\tfrac12\\sum_i (err_i - A \\sin(w t_i + \\phi))^2` by
    Levenberg-Marquardt with the analytic Jacobian (the thesis uses Matlab's
    ``lsqcurvefit``, a trust-region method on the same objective). The
    iteration runs on the centred time t - t_mid, which decorrelates w and
    phi; phi is then referred back to t = 0. Tolerances are at machine
    precision so that the result is the optimum itself, not a point near it.
    """
    t = _as_1d("time", time)
    e = _as_1d("error", error, t.size)
    if start is None:
        start = spectral_estimate(t, e)
    a0, w0, phi0 = (float(v) for v in start)
    t_mid = 0.5 * (t[0] + t[-1])
    tc = t - t_mid

    def residual(x):
        return x[0] * np.sin(x[1] * tc + x[2]) - e

    def jacobian(x):
        arg = x[1] * tc + x[2]
        s, c = np.sin(arg), np.cos(arg)
        return np.column_stack([s, x[0] * tc * c, x[0] * c])

    x_start = np.array([a0, w0, phi0 + w0 * t_mid])
    sol = least_squares(
        residual, x_start, jac=jacobian, method="lm", xtol=1e-15, ftol=1e-15, gtol=1e-15, max_nfev=2000, x_scale="jac"
    )
    x = _gauss_newton_polish(residual, jacobian, sol.x)
    amp, w, phi_c = (float(v) for v in x)
    # covariance of (A, w, phi_c) from the Jacobian at the optimum and the residual variance
    jac = jacobian(x)
    cost = 0.5 * float(np.sum(residual(x) ** 2))
    dof = max(t.size - 3, 1)
    variance = 2.0 * cost / dof
    cov_c = variance * np.linalg.pinv(jac.T @ jac)
    # phi = phi_c - w t_mid: linear map of the parameters
    m = np.array([[1.0, 0.0, 0.0], [0.0, 1.0, 0.0], [0.0, -t_mid, 1.0]])
    cov = m @ cov_c @ m.T
    sign_a = 1.0 if amp >= 0 else -1.0
    sign_w = 1.0 if w >= 0 else -1.0
    amp_n, w_n, phi_n = _normalise_sinusoid(amp, w, phi_c - w * t_mid)
    # the normalisation flips signs of (A, w, phi) entries; covariance transforms with them
    if sign_w < 0:
        flip = np.diag([-1.0, -1.0, -1.0])
    else:
        flip = np.eye(3)
    if sign_a * sign_w < 0:
        flip = np.diag([-1.0, 1.0, 1.0]) @ flip
    cov = flip @ cov @ flip.T
    return SinusoidFit(
        amplitude=amp_n,
        angular_frequency=w_n,
        phase=phi_n,
        covariance=cov,
        cost=cost,
        start=(a0, w0, phi0),
        converged=bool(sol.status > 0),
        evaluations=int(sol.nfev),
    )


def _gauss_newton_polish(residual, jacobian, x: np.ndarray, steps: int = 4) -> np.ndarray:
    """A few Gauss-Newton steps from a converged point, each kept only if the cost does not rise.

    Levenberg-Marquardt stops on the relative cost change, which near the
    optimum is quadratic in the distance to it; these steps take the
    gradient itself down to rounding, so that the result is the stationary
    point of the least-squares cost and not a point near it.
    """
    x = np.array(x, dtype=float)
    r = residual(x)
    cost = float(r @ r)
    for _ in range(steps):
        j = jacobian(x)
        norms = np.sqrt(np.sum(j**2, axis=0))
        norms[norms == 0] = 1.0
        step, *_ = np.linalg.lstsq(j / norms, -r, rcond=None)
        trial = x + step / norms
        r_trial = residual(trial)
        cost_trial = float(r_trial @ r_trial)
        if not cost_trial <= cost:
            break
        x, r, cost = trial, r_trial, cost_trial
    return x


# --------------------------------------------------------------------------
# The thesis method, whole
# --------------------------------------------------------------------------
@dataclass(frozen=True, eq=False)
class ThesisResult:
    """The thesis's batch correction of one record (thesis Section 3.2, Appendix 2).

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
    line, error, approximation, residual, corrected : ndarray, shape (N,)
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
    warnings : tuple of str
        E.g. that the rate was not constant.
    """

    time: np.ndarray
    gyro_angle: np.ndarray
    line_fit: LineFit
    sinusoid_fit: SinusoidFit
    line: np.ndarray
    error: np.ndarray
    approximation: np.ndarray
    residual: np.ndarray
    corrected: np.ndarray
    figure_of_merit: float
    bryan_factor: float
    damping_mismatch: float
    damping_mismatch_sigma: float
    theta_tau: float
    theta_tau_sigma: float
    warnings: tuple[str, ...] = ()
    method: str = field(default="batch")

    def to_frame(self) -> pd.DataFrame:
        """The corrected log: ``time_s``, ``corrected_angle_deg`` (z - y) and the thesis's intermediate series, deg."""
        return pd.DataFrame(
            {
                "time_s": self.time,
                "corrected_angle_deg": self.corrected / DEG,
                "lsm_line_deg": self.line / DEG,
                "periodic_error_deg": self.error / DEG,
                "approximated_error_deg": self.approximation / DEG,
                "compensated_error_deg": self.residual / DEG,
            }
        )

    def summary(self) -> dict:
        """Flat summary, DESIGN 5.2 keys and every fitted coefficient with its unit.

        The thesis method does not separate a constant drift from the table
        rate (its line holds both), so the drift keys are None.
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
        k.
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
    :math:`w = 2k|a|`. Hence :math:`\Delta(1/\tau) = 2 k w A` and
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
) -> ThesisResult:
    """The thesis's batch method on one record (thesis Section 3.2, Appendix 2; DESIGN 3).

    Parameters
    ----------
    time : ndarray, shape (N,)
        Sample times, s.
    z : ndarray, shape (N,)
        Gyro angle, rad, under a constant table rate.
    bryan_factor : float
        k, only to express the sinusoid as Delta(1/tau) and theta_tau.
    pattern_offset : float
        theta + k z, rad: what ties the pattern angle to z (0 when theta is
        taken as -k z); only for theta_tau.
    start : tuple of float, optional
        Starting guess of the sinusoid; default the spectral estimate.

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
        sin_fit, line_fit, bryan_factor=bryan_factor, pattern_offset=pattern_offset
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
        corrected=z - y,
        figure_of_merit=merit,
        bryan_factor=float(bryan_factor),
        damping_mismatch=dmis,
        damping_mismatch_sigma=dmis_sig,
        theta_tau=theta_tau,
        theta_tau_sigma=theta_tau_sig,
        warnings=warnings,
    )


def noise_for_figure_of_merit(error_std: float, residual_std: float, target: float) -> float:
    """White readout noise that brings the thesis's figure of merit to ``target``.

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
    :math:`R^2 = (s^2 + \\sigma^2)/(r^2 + \\sigma^2)`, so
    :math:`\\sigma^2 = (s^2 - R^2 r^2)/(R^2 - 1)`. With r = 0 and a pure
    sinusoid (s^2 = A^2/2) this is the closed form
    :math:`\\sigma = A/\\sqrt{2(R^2-1)}` behind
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


def correct_thesis(log, *, bryan_factor: float | None = None) -> ThesisResult:
    """The thesis's batch method on a turntable log (the ``batch`` method of ``cvgnav correct``).

    Parameters
    ----------
    log : cvgnav.logio.TurntableLog
        The log; its gyro angle on every sample is z.
    bryan_factor : float, optional
        k, as DESIGN 5.2 resolves it (override, else the simulator's, else
        the seed gyro's); used only for Delta(1/tau) and theta_tau.

    Returns
    -------
    ThesisResult
        With a warning when the table rate is not constant or the sampling
        is not uniform; the fit is computed regardless, as the thesis would.
    """
    k = log.bryan_factor(bryan_factor)
    time = log.time
    gyro = log.gyro_angle
    theta = log.pattern_angle(k)
    # theta_0 of DESIGN 2.4 (exact when the columns agree), averaged modulo pi: a readout may wrap theta
    offset = 0.5 * float(np.angle(np.mean(np.exp(2j * (theta + k * gyro)))))
    result = thesis_fit(time, gyro, bryan_factor=k, pattern_offset=offset)
    warnings = _thesis_warnings(time, gyro, log.table_angle) + list(result.warnings)
    return dataclasses.replace(result, warnings=tuple(warnings))


# --------------------------------------------------------------------------
# Physics-model batch least squares (lsq)
# --------------------------------------------------------------------------
def drift_integrals(time: np.ndarray, pattern_angle: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Running integrals of sin 2 theta and cos 2 theta along the log, from the first sample.

    Parameters
    ----------
    time : ndarray, shape (N,)
        Sample times, s, increasing.
    pattern_angle : ndarray, shape (N,)
        Pattern angle theta, rad (wrapped or not: it is unwrapped modulo pi).

    Returns
    -------
    (I_s, I_c) : tuple of ndarray, shape (N,)
        :math:`\\int_{t_0}^{t_i} \\sin 2\\theta\\,dt` and the cosine one, s.

    Notes
    -----
    Exact for theta linear between samples: over one interval of length h
    with mid angle theta_m and increment delta,
    :math:`\\int \\sin 2\\theta\\,dt = h \\sin(2\\theta_m) \\sin(\\delta)/\\delta`
    (the trapezoid rule would give cos(delta) in place of the sinc).
    """
    t = _as_1d("time", time)
    theta = np.unwrap(2.0 * _as_1d("pattern_angle", pattern_angle, t.size)) / 2.0
    h = np.diff(t)
    mid = 0.5 * (theta[1:] + theta[:-1])
    weight = h * np.sinc(np.diff(theta) / math.pi)
    i_s = np.concatenate([[0.0], np.cumsum(weight * np.sin(2.0 * mid))])
    i_c = np.concatenate([[0.0], np.cumsum(weight * np.cos(2.0 * mid))])
    return i_s, i_c


@dataclass(frozen=True, eq=False)
class LsqResult:
    """The physics-model batch least squares of one log (DESIGN 2.4).

    Attributes
    ----------
    time : ndarray, shape (N,)
        Sample times, s.
    gyro_angle, table_angle : ndarray, shape (N,)
        Indicated and reference case angles, rad (table NaN outside reference).
    modelled_error : ndarray, shape (N,)
        The fitted error model e(t) = alpha_g - alpha on every sample, rad.
    corrected : ndarray, shape (N,)
        The estimated case angle (alpha_g minus every fitted error), rad.
    parameter_names : tuple of str
        Names of the fitted parameters, in the order of ``parameters``.
    parameters : ndarray, shape (P,)
        Estimates, SI: damping_mismatch 1/s, theta_tau rad, drift rad/s,
        offset rad and (when fitted) scale_factor_error (dimensionless).
    covariance : ndarray, shape (P, P)
        Residual variance times (J^T J)^-1 at the optimum.
    residual_std : float
        Standard deviation of the residuals on the reference samples, rad.
    n_reference : int
        Reference samples used.
    bryan_factor : float
        k used.
    theta_tau_origin : str
        ``"logged pattern angle"`` or ``"initial pattern angle"`` (theta_0 = 0).
    converged : bool
        Whether the nonlinear solver met its tolerances.
    warnings : tuple of str
    """

    time: np.ndarray
    gyro_angle: np.ndarray
    table_angle: np.ndarray
    modelled_error: np.ndarray
    corrected: np.ndarray
    parameter_names: tuple[str, ...]
    parameters: np.ndarray
    covariance: np.ndarray
    residual_std: float
    n_reference: int
    bryan_factor: float
    theta_tau_origin: str = "logged pattern angle"
    converged: bool = True
    warnings: tuple[str, ...] = ()
    method: str = field(default="lsq")

    def value(self, name: str) -> float:
        """Estimate of one parameter (SI), NaN if it was not fitted."""
        if name not in self.parameter_names:
            return math.nan
        return float(self.parameters[self.parameter_names.index(name)])

    def sigma(self, name: str) -> float:
        """1-sigma of one parameter (SI), NaN if it was not fitted."""
        if name not in self.parameter_names:
            return math.nan
        i = self.parameter_names.index(name)
        return float(math.sqrt(max(self.covariance[i, i], 0.0)))

    @property
    def damping_mismatch(self) -> float:
        """Delta(1/tau) >= 0, 1/s."""
        return self.value("damping_mismatch")

    @property
    def theta_tau(self) -> float:
        """theta_tau in [-pi/2, pi/2), rad."""
        return self.value("theta_tau")

    @property
    def drift(self) -> float:
        """Constant drift of the indicated case angle, rad/s."""
        return self.value("drift")

    @property
    def residual(self) -> np.ndarray:
        """alpha_g - alpha - e(t) on the reference samples (NaN elsewhere), rad."""
        return self.gyro_angle - self.table_angle - self.modelled_error

    def to_frame(self) -> pd.DataFrame:
        """``time_s``, ``corrected_angle_deg``, the modelled error and the residual, deg."""
        return pd.DataFrame(
            {
                "time_s": self.time,
                "corrected_angle_deg": self.corrected / DEG,
                "modelled_error_deg": self.modelled_error / DEG,
                "residual_deg": self.residual / DEG,
            }
        )

    def summary(self) -> dict:
        """Flat summary, DESIGN 5.2 keys plus the offset and scale with their units."""

        def maybe(x: float):
            return None if not math.isfinite(x) else float(x)

        return {
            "method": self.method,
            "damping_mismatch_per_s": self.damping_mismatch,
            "damping_mismatch_sigma_per_s": self.sigma("damping_mismatch"),
            "theta_tau_deg": self.theta_tau / DEG,
            "theta_tau_sigma_deg": self.sigma("theta_tau") / DEG,
            "drift_deg_per_h": self.drift / DEG_PER_H,
            "drift_sigma_deg_per_h": self.sigma("drift") / DEG_PER_H,
            "offset_deg": self.value("offset") / DEG,
            "offset_sigma_deg": self.sigma("offset") / DEG,
            "scale_factor_error_ppm": maybe(self.value("scale_factor_error") * 1e6),
            "scale_factor_error_sigma_ppm": maybe(self.sigma("scale_factor_error") * 1e6),
            "residual_std_deg": self.residual_std / DEG,
            "n_reference_samples": int(self.n_reference),
            "bryan_factor": float(self.bryan_factor),
            "theta_tau_origin": self.theta_tau_origin,
            "converged": bool(self.converged),
            "n_samples": int(self.time.size),
        }


def _scale_identifiable(t: np.ndarray, alpha: np.ndarray) -> bool:
    """Whether a scale-factor error can be told apart from a drift and an offset on these samples."""
    tc = t - t.mean()
    ac = alpha - alpha.mean()
    beta = np.dot(tc, ac) / np.dot(tc, tc)
    rest = ac - beta * tc
    # the part of the table angle that is not a line, against what 1 ppm of scale would need
    return bool(np.sqrt(np.mean(rest**2)) > 1e-3 * max(np.sqrt(np.mean(ac**2)), 1e-12))


def lsq_fit(
    time: np.ndarray,
    gyro_angle: np.ndarray,
    table_angle: np.ndarray,
    pattern_angle: np.ndarray,
    bryan_factor: float,
    *,
    fit_scale: bool | None = None,
    theta_tau_origin: str = "logged pattern angle",
) -> LsqResult:
    """Fit the DESIGN 2.4 drift model to every reference sample at once.

    Parameters
    ----------
    time : ndarray, shape (N,)
        Sample times, s, increasing.
    gyro_angle : ndarray, shape (N,)
        Indicated case angle alpha_g, rad.
    table_angle : ndarray, shape (N,)
        Reference case angle alpha, rad; NaN outside the reference segments.
    pattern_angle : ndarray, shape (N,)
        Pattern angle theta on every sample, rad.
    bryan_factor : float
        k.
    fit_scale : bool, optional
        Fit a scale-factor error s (alpha_g = (1 + s) alpha + ...). By default
        only when the reference rate varies enough to tell it from a drift
        (under a constant rate s alpha and D t are the same column).
    theta_tau_origin : str
        Recorded in the result: what theta's zero is.

    Returns
    -------
    LsqResult

    Notes
    -----
    With the pattern equation of DESIGN 2.4 the indicated angle obeys
    :math:`\\dot\\alpha_g = \\Omega - \\frac{\\Delta(1/\\tau)}{2k}\\sin 2(\\theta-\\theta_\\tau) + D`,
    so the error on the reference samples is

    .. math:: e(t) = \\alpha_g - \\alpha = c_0 + D (t - t_0) + s\\,\\alpha
              - \\frac{\\Delta(1/\\tau)}{2k} \\int_{t_0}^{t} \\sin 2(\\theta - \\theta_\\tau)\\,dt'

    The integral is taken along the log's own pattern angle
    (:func:`drift_integrals`), which is the state of that equation measured
    with the readout noise (k sigma, a few hundredths of a degree, entering
    only the argument of a sine); so no table rate is needed between
    reference segments and the second-order scale error
    :math:`-\\tfrac12(\\Delta(1/\\tau)/2k\\Omega)^2` is inside the model.
    The residual e - alpha_g + alpha is minimised over (Delta(1/tau),
    theta_tau, D, c_0[, s]) by Levenberg-Marquardt, started at the exact
    solution of the same problem in the linear coordinates
    (Delta cos 2theta_tau, Delta sin 2theta_tau). The covariance is
    the residual variance times (J^T J)^-1; it assumes white residuals
    (readout noise), so an angle random walk makes it optimistic.
    The result is reported with Delta(1/tau) >= 0 and theta_tau in
    [-90, 90) deg (DESIGN 5.2).
    """
    t = _as_1d("time", time)
    n = t.size
    gyro = _as_1d("gyro_angle", gyro_angle, n)
    table = _as_1d("table_angle", table_angle, n)
    theta = _as_1d("pattern_angle", pattern_angle, n)
    k = float(bryan_factor)
    if not 0 < k <= 1:
        raise InputError(f"bryan factor must lie in (0, 1], got {k}")
    if not (np.all(np.isfinite(t)) and np.all(np.isfinite(gyro)) and np.all(np.isfinite(theta))):
        raise InputError("lsq needs finite times, gyro angles and pattern angles on every sample")
    ref = np.isfinite(table)
    warnings: list[str] = []
    if fit_scale is None:
        fit_scale = bool(ref.sum() > 10 and _scale_identifiable(t[ref], table[ref]))
        if not fit_scale:
            warnings.append(
                "scale-factor error not fitted: the reference rate is too nearly constant to tell "
                "it from a drift (the drift holds both)"
            )
    names = ["damping_mismatch", "theta_tau", "drift", "offset"] + (["scale_factor_error"] if fit_scale else [])
    p = len(names)
    if ref.sum() < p + 2:
        raise InputError(f"lsq needs at least {p + 2} reference samples (table_angle_deg), got {int(ref.sum())}")
    i_s, i_c = drift_integrals(t, theta)
    t0 = float(t[0])
    tr = t[ref] - t0
    ar = table[ref]
    er = gyro[ref] - ar
    isr, icr = i_s[ref], i_c[ref]

    # linear coordinates: e = c0 + D t + s alpha - (u I_s - v I_c) / (2k), u = Delta cos 2tt, v = Delta sin 2tt
    cols = [-isr / (2 * k), icr / (2 * k), tr, np.ones_like(tr)] + ([ar] if fit_scale else [])
    design = np.column_stack(cols)
    norms = np.sqrt(np.sum(design**2, axis=0))
    norms[norms == 0] = 1.0
    coef, *_ = np.linalg.lstsq(design / norms, er, rcond=None)
    coef = coef / norms
    u, v = coef[0], coef[1]
    start = np.concatenate([[math.hypot(u, v), 0.5 * math.atan2(v, u)], coef[2:]])

    def model(x, i_sin, i_cos, tt, aa):
        dmis, th = x[0], x[1]
        c2, s2 = math.cos(2 * th), math.sin(2 * th)
        e = x[3] + x[2] * tt - dmis * (c2 * i_sin - s2 * i_cos) / (2 * k)
        if fit_scale:
            e = e + x[4] * aa
        return e

    def residual(x):
        return model(x, isr, icr, tr, ar) - er

    def jacobian(x):
        dmis, th = x[0], x[1]
        c2, s2 = math.cos(2 * th), math.sin(2 * th)
        j = [-(c2 * isr - s2 * icr) / (2 * k), dmis * (s2 * isr + c2 * icr) / k, tr, np.ones_like(tr)]
        if fit_scale:
            j.append(ar)
        return np.column_stack(j)

    sol = least_squares(
        residual, start, jac=jacobian, method="lm", xtol=1e-15, ftol=1e-15, gtol=1e-15, max_nfev=200, x_scale="jac"
    )
    x = sol.x.copy()
    if x[0] < 0:  # (-Delta, theta_tau) is (Delta, theta_tau + 90 deg)
        x[0], x[1] = -x[0], x[1] + 0.5 * math.pi
    x[1] = _wrap_half_pi(x[1])
    jac = jacobian(x)
    dof = max(int(ref.sum()) - p, 1)
    rss = float(np.sum(residual(x) ** 2))
    scale = np.sqrt(np.sum(jac**2, axis=0))
    scale[scale == 0] = 1.0
    js = jac / scale
    cov = (rss / dof) * np.linalg.pinv(js.T @ js) / np.outer(scale, scale)
    e_all = model(x, i_s, i_c, t - t0, np.zeros(n))
    s_fit = x[4] if fit_scale else 0.0
    corrected = (gyro - e_all) / (1.0 + s_fit)
    e_all = gyro - corrected  # includes the scale term everywhere
    if not sol.status > 0:
        warnings.append("the lsq solver did not converge to its tolerances")
    return LsqResult(
        time=t,
        gyro_angle=gyro,
        table_angle=np.where(ref, table, np.nan),
        modelled_error=e_all,
        corrected=corrected,
        parameter_names=tuple(names),
        parameters=x,
        covariance=cov,
        residual_std=float(np.std(residual(x), ddof=p)),
        n_reference=int(ref.sum()),
        bryan_factor=k,
        theta_tau_origin=theta_tau_origin,
        converged=bool(sol.status > 0),
        warnings=tuple(warnings),
    )


def correct_lsq(log, *, bryan_factor: float | None = None, fit_scale: bool | None = None) -> LsqResult:
    """The physics least squares on a turntable log (the ``lsq`` method of ``cvgnav correct``).

    Parameters
    ----------
    log : cvgnav.logio.TurntableLog
        The log; fitted on its reference samples, corrected on all.
    bryan_factor : float, optional
        k, resolved as DESIGN 5.2 says.
    fit_scale : bool, optional
        See :func:`lsq_fit`.

    Returns
    -------
    LsqResult
        theta_tau is from the X electrode when the log has
        ``pattern_angle_deg``, else from the pattern angle at the first sample.
    """
    k = log.bryan_factor(bryan_factor)
    origin = "logged pattern angle" if log.has_pattern_angle else "initial pattern angle"
    return lsq_fit(
        log.time, log.gyro_angle, log.table_angle, log.pattern_angle(k), k, fit_scale=fit_scale, theta_tau_origin=origin
    )
