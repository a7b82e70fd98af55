"""Least-squares line and sinusoid fits, the numerical steps 2 and 4 of the thesis's method (DESIGN 3).

The thesis fits a line x = a t + b through the gyro angle and then a sinusoid
y = A sin(w t + phi), all three parameters free (its ``lsqcurvefit``), to
the residual. Here both fits are plain functions on 1-D arrays in SI units,
with their covariances; the sinusoid starts from a spectral estimate (a
zero-padded periodogram peak refined by a parabola), not from the thesis's
hard-coded guess, and ends with a few Gauss-Newton steps so that the
optimum does not depend on the optimiser's stopping rule.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from scipy.optimize import least_squares

from cvgnav.errors import InputError
from cvgnav.validate import one_dimensional as _as_1d

__all__ = ["LineFit", "SinusoidFit", "fit_line", "sinusoid", "spectral_estimate", "fit_sinusoid", "wrap_pi"]


def wrap_pi(angle: float) -> float:
    """Angle wrapped to [-pi, pi), rad.

    Parameters
    ----------
    angle : float
        rad.

    Returns
    -------
    float
    """
    return (angle + math.pi) % (2.0 * math.pi) - math.pi


_wrap_pi = wrap_pi


# --- step 2: the least-squares line ------------------------------------------------------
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
    r"""Least-squares line through z(t) (thesis Appendix 2, step 2).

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
    Minimises :math:`\sum_i (z_i - a t_i - b)^2`. The thesis solves the
    design matrix [t_i, 1] with Matlab's ``lsqr``; here the normal equations
    are solved in centred form, which is the same minimiser computed without
    the cancellation of large t:

    .. math:: a = \frac{\sum (t_i - \bar t)(z_i - \bar z)}{\sum (t_i - \bar t)^2},
              \qquad b = \bar z - a \bar t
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


# --- step 4: the least-squares sinusoid ---------------------------------------------------
def sinusoid(time: np.ndarray, amplitude: float, angular_frequency: float, phase: float) -> np.ndarray:
    """Y = A sin(w t + phi) (thesis Appendix 2, step 4).

    Parameters
    ----------
    time : ndarray, shape (N,)
        Times t, s.
    amplitude : float
        A, any unit (the unit of the result).
    angular_frequency : float
        w, rad/s.
    phase : float
        phi, rad, at t = 0.

    Returns
    -------
    ndarray, shape (N,)
        y, in the unit of A.
    """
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
    r"""Least-squares sinusoid A sin(w t + phi) through err, all three free (thesis step 4).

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
    Minimises :math:`\tfrac12\sum_i (err_i - A \sin(w t_i + \phi))^2` by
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
    cov_c = (2.0 * cost / dof) * np.linalg.pinv(jac.T @ jac)
    # phi = phi_c - w t_mid: linear map of the parameters
    m = np.array([[1.0, 0.0, 0.0], [0.0, 1.0, 0.0], [0.0, -t_mid, 1.0]])
    cov = m @ cov_c @ m.T
    # the normalisation flips the signs of A (when A < 0) and of (w, phi) (when w < 0)
    sign_a, sign_w = (1.0 if amp >= 0 else -1.0), (1.0 if w >= 0 else -1.0)
    flip = np.diag([sign_a, sign_w, sign_w])
    return SinusoidFit(
        *_normalise_sinusoid(amp, w, phi_c - w * t_mid),
        covariance=flip @ cov @ flip.T,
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


# --- the method, whole --------------------------------------------------------------------
