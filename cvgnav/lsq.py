r"""The physics least squares of the periodic bias (DESIGN 2.4): one linear solve on every reference sample.

With the pattern equation of DESIGN 2.4 the indicated angle obeys
:math:`\dot\alpha_g = \Omega - \frac{\Delta(1/\tau)}{2k}\sin 2(\theta-\theta_\tau) + D`,
so on the reference samples its error against the table is

.. math:: e(t) = \alpha_g - \alpha = c_0 + D (t - t_0) + s\,\alpha
          - \frac{1}{2k}\left(c\, I_s(t) - s_\tau I_c(t)\right),
          \qquad (c, s_\tau) = \Delta(1/\tau)\,(\cos 2\theta_\tau, \sin 2\theta_\tau)

with :math:`I_s, I_c = \int_{t_0}^{t} (\sin 2\theta, \cos 2\theta)\,dt'`
taken along the log's own pattern angle (:func:`drift_integrals`). Given
theta, e is linear in its coefficients (c, s_tau, D, c_0[, s]); those are
the native parameters, solved for directly (:func:`lsq_fit`), and
(Delta(1/tau), theta_tau) are derived from (c, s_tau) with their sigma by
first-order propagation. No coefficient of this model is nonlinear, so there
is no iteration. :func:`correct_lsq` is the wrapper that takes a
:class:`~cvgnav.logio.TurntableLog`; both return an :class:`LsqResult`,
which implements :class:`cvgnav.results.CorrectionResult` (method ``"lsq"``).

All arrays are SI (s, rad); degrees appear only in ``to_frame`` and
``summary`` (the DESIGN 5.2 boundary).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from functools import cached_property
from typing import TYPE_CHECKING

import numpy as np
import pandas as pd

from cvgnav import results, validate
from cvgnav.errors import InputError
from cvgnav.units import DEG, DEG_PER_H
from cvgnav.validate import one_dimensional as _as_1d

if TYPE_CHECKING:  # pragma: no cover
    from cvgnav.calibration import Calibration
    from cvgnav.logio import TurntableLog

COEFFICIENT_NAMES = ("damping_mismatch_cos", "damping_mismatch_sin", "drift", "offset", "scale_factor_error")
"""The native coefficients, in solve order: c = Delta(1/tau) cos 2 theta_tau (1/s), s_tau = Delta(1/tau)
sin 2 theta_tau (1/s), D (rad/s), c_0 (rad) and, when fitted, the scale-factor error s (dimensionless)."""
PARAMETER_NAMES = ("damping_mismatch", "theta_tau", "drift", "offset", "scale_factor_error")
"""The same in physical terms: (c, s_tau) become Delta(1/tau) >= 0 (1/s) and theta_tau in [-pi/2, pi/2) (rad)."""


def drift_integrals(time: np.ndarray, pattern_angle: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    r"""Running integrals of sin 2 theta and cos 2 theta along the log, from the first sample.

    Parameters
    ----------
    time : ndarray, shape (N,)
        Sample times, s, increasing.
    pattern_angle : ndarray, shape (N,)
        Pattern angle theta, rad (wrapped or not: it is unwrapped modulo pi).

    Returns
    -------
    (I_s, I_c) : tuple of ndarray, shape (N,)
        :math:`\int_{t_0}^{t_i} \sin 2\theta\,dt` and the cosine one, s.

    Notes
    -----
    Exact for theta linear between samples: over one interval of length h
    with mid angle theta_m and increment delta,
    :math:`\int \sin 2\theta\,dt = h \sin(2\theta_m) \sin(\delta)/\delta`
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
    r"""The physics least squares of one log (DESIGN 2.4); implements :class:`cvgnav.results.CorrectionResult`.

    Attributes
    ----------
    time : ndarray, shape (N,)
        Sample times, s.
    gyro_angle, table_angle : ndarray, shape (N,)
        Indicated and reference case angles, rad (table NaN outside reference).
    modelled_error : ndarray, shape (N,)
        The fitted error model e(t) = alpha_g - alpha on every sample, rad.
    corrected_angle : ndarray, shape (N,)
        The estimated case angle (alpha_g minus every fitted error), rad.
    coefficient_names : tuple of str
        The fitted coefficients, a prefix of :data:`COEFFICIENT_NAMES`
        (``scale_factor_error`` only when fitted).
    coefficients : ndarray, shape (P,)
        Their estimates, SI (see :data:`COEFFICIENT_NAMES`).
    coefficient_covariance : ndarray, shape (P, P)
        Residual variance times (A^T A)^-1 of the design matrix A.
    residual_std : float
        Standard deviation of the residuals on the reference samples, rad.
    n_reference : int
        Reference samples used.
    bryan_factor : float
        k used.
    rank : int
        Numerical rank of the design matrix (P when every coefficient is determined).
    corrected_angle_sigma : ndarray, shape (N,)
        1-sigma of the corrected angle at each sample, rad (class notes).
    theta_tau_reference : str
        theta_tau's origin, :data:`cvgnav.results.PATTERN_ANGLE_LOGGED` or
        :data:`cvgnav.results.FIRST_SAMPLE`.
    warnings : tuple of str
        Conditions the user should know about.
    method : str
        ``"lsq"``.

    Notes
    -----
    ``corrected_angle_sigma`` is :math:`\sqrt{J_i P J_i^T + \sigma_r^2/(1+s)^2}`,
    with J_i the gradient of the corrected angle at sample i in the
    coefficients, P their covariance and sigma_r the residual standard
    deviation (the readout noise that stays on every sample); like P it
    assumes white residuals.
    """

    time: np.ndarray
    gyro_angle: np.ndarray
    table_angle: np.ndarray
    modelled_error: np.ndarray
    corrected_angle: np.ndarray
    coefficient_names: tuple[str, ...]
    coefficients: np.ndarray
    coefficient_covariance: np.ndarray
    residual_std: float
    n_reference: int
    bryan_factor: float
    rank: int
    corrected_angle_sigma: np.ndarray
    theta_tau_reference: str = results.PATTERN_ANGLE_LOGGED
    warnings: tuple[str, ...] = ()
    method: str = field(default="lsq")

    # --- the physical parameters, derived from (c, s_tau) ------------------------------------
    @cached_property
    def _physical(self) -> tuple[np.ndarray, np.ndarray]:
        r"""(Delta, theta_tau, D, c_0[, s]) and their covariance M P M^T.

        :math:`\Delta = \sqrt{c^2 + s_\tau^2}`, :math:`\theta_\tau = \tfrac12 \operatorname{atan2}(s_\tau, c)`,
        with M the identity but for the block :math:`(c, s_\tau)/\Delta` and
        :math:`(-s_\tau, c)/(2\Delta^2)`.
        """
        x = np.array(self.coefficients, dtype=float)
        c, s = x[0], x[1]
        amp = math.hypot(c, s)
        theta_tau = 0.5 * math.atan2(s, c)
        x[0], x[1] = amp, theta_tau - math.pi if theta_tau >= 0.5 * math.pi else theta_tau
        m = np.eye(x.size)
        m[:2, :2] = [[c / amp, s / amp], [-s / (2 * amp**2), c / (2 * amp**2)]] if amp > 0 else math.nan
        return x, m @ self.coefficient_covariance @ m.T

    @property
    def parameter_names(self) -> tuple[str, ...]:
        """Names of :attr:`parameters`, a prefix of :data:`PARAMETER_NAMES`."""
        return PARAMETER_NAMES[: len(self.coefficient_names)]

    @property
    def parameters(self) -> np.ndarray:
        """Delta(1/tau) 1/s, theta_tau rad, drift rad/s, offset rad[, scale-factor error], shape (P,)."""
        return self._physical[0]

    @property
    def covariance(self) -> np.ndarray:
        """Covariance of :attr:`parameters` (first-order propagation from (c, s_tau)), shape (P, P)."""
        return self._physical[1]

    def _estimate(self, name: str) -> tuple[float, float]:
        for names, x, cov in (
            (self.parameter_names, self.parameters, self.covariance),
            (self.coefficient_names, self.coefficients, self.coefficient_covariance),
        ):
            if name in names:
                i = names.index(name)
                return float(x[i]), float(math.sqrt(max(cov[i, i], 0.0)))
        return math.nan, math.nan

    def value(self, name: str) -> float:
        """Estimate of one parameter or coefficient, SI; NaN if it was not fitted.

        Parameters
        ----------
        name : str
            One of :data:`PARAMETER_NAMES` or :data:`COEFFICIENT_NAMES`.

        Returns
        -------
        float
        """
        return self._estimate(name)[0]

    def sigma(self, name: str) -> float:
        """1-sigma of :meth:`value` ``(name)``, same unit, from :attr:`covariance` or :attr:`coefficient_covariance`.

        Parameters
        ----------
        name : str
            As for :meth:`value`.
        """
        return self._estimate(name)[1]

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

    # --- compatibility with the former field names ---------------------------------------------
    @property
    def corrected(self) -> np.ndarray:
        """Alias of ``corrected_angle`` (the field's former name), rad."""
        return self.corrected_angle

    @property
    def converged(self) -> bool:
        """Whether the reference samples determine every coefficient (full rank; the solve is direct)."""
        return self.rank == len(self.coefficient_names)

    @property
    def theta_tau_origin(self) -> str:
        """:attr:`theta_tau_reference` in former words: ``"logged pattern angle"`` or ``"initial pattern angle"``."""
        logged = self.theta_tau_reference == results.PATTERN_ANGLE_LOGGED
        return "logged pattern angle" if logged else "initial pattern angle"

    # --- the interface -------------------------------------------------------------------------
    @property
    def residual(self) -> np.ndarray:
        """alpha_g - alpha - e(t) on the reference samples (NaN elsewhere), rad."""
        return self.gyro_angle - self.table_angle - self.modelled_error

    def calibration(self, log: TurntableLog | None = None) -> Calibration:
        """The calibration this fit supports: :meth:`cvgnav.calibration.Calibration.from_lsq`.

        Parameters
        ----------
        log : cvgnav.logio.TurntableLog, optional
            The fitted log, for the calibration's provenance.

        Returns
        -------
        cvgnav.calibration.Calibration
        """
        from cvgnav.calibration import Calibration  # calibration builds on the methods, not they on it

        return Calibration.from_lsq(self, log)

    def to_frame(self) -> pd.DataFrame:
        """``time_s``, ``corrected_angle_deg``, the modelled error, the residual and the angle's 1-sigma, deg."""
        return pd.DataFrame(
            {
                "time_s": self.time,
                "corrected_angle_deg": self.corrected_angle / DEG,
                "modelled_error_deg": self.modelled_error / DEG,
                "residual_deg": self.residual / DEG,
                "corrected_angle_sigma_deg": self.corrected_angle_sigma / DEG,
            }
        )

    def summary(self) -> dict:
        """Flat summary: every key of :data:`cvgnav.results.COMMON_SUMMARY_KEYS`, the offset and scale.

        ``n_samples``, ``n_reference_samples`` and ``theta_tau_origin`` are
        kept beside ``samples``, ``reference_samples`` and
        ``theta_tau_reference`` for scripts that read them.
        """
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
            "scale_factor_error_ppm": results.finite_or_none(self.value("scale_factor_error") * 1e6),
            "scale_factor_error_sigma_ppm": results.finite_or_none(self.sigma("scale_factor_error") * 1e6),
            "residual_std_deg": self.residual_std / DEG,
            "n_reference_samples": int(self.n_reference),
            "bryan_factor": float(self.bryan_factor),
            "theta_tau_origin": self.theta_tau_origin,
            "converged": self.converged,
            "n_samples": int(self.time.size),
            "samples": int(self.time.size),
            "reference_samples": int(self.n_reference),
            "theta_tau_reference": self.theta_tau_reference,
        }


def _scale_identifiable(t: np.ndarray, alpha: np.ndarray) -> bool:
    """Whether a scale-factor error can be told apart from a drift and an offset on these samples."""
    tc = t - t.mean()
    ac = alpha - alpha.mean()
    beta = np.dot(tc, ac) / np.dot(tc, tc)
    rest = ac - beta * tc
    # the part of the table angle that is not a line, against what 1 ppm of scale would need
    return bool(np.sqrt(np.mean(rest**2)) > 1e-3 * max(np.sqrt(np.mean(ac**2)), 1e-12))


def _solve(design: np.ndarray, observed: np.ndarray) -> tuple[np.ndarray, np.ndarray, int]:
    """Least-squares coefficients, their unscaled (A^T A)^-1 and the rank, by the SVD of the column-scaled A.

    Scaling each column to unit norm first makes the singular values speak of
    the problem, not of the units (1/s against rad against dimensionless); the
    cutoff is numpy's ``lstsq`` default, eps * max(M, P).
    """
    norms = np.sqrt(np.sum(design**2, axis=0))
    norms[norms == 0] = 1.0
    u, sv, vt = np.linalg.svd(design / norms, full_matrices=False)
    rank = int(np.count_nonzero(sv > np.finfo(float).eps * max(design.shape) * sv[0]))
    u, sv, vt = u[:, :rank], sv[:rank], vt[:rank]
    coef = vt.T @ ((u.T @ observed) / sv) / norms
    inverse = (vt.T / sv**2) @ vt / np.outer(norms, norms)
    return coef, inverse, rank


SCALE_WARNING = (
    "scale-factor error not fitted: the reference rate is too nearly constant to tell "
    "it from a drift (the drift holds both)"
)
"""The warning of a fit that leaves the scale-factor error out (:func:`lsq_fit`, ``fit_scale=None``)."""


def too_few_reference(n_ref: int, p: int) -> str:
    """The refusal of a log with fewer than p + 2 reference samples.

    Parameters
    ----------
    n_ref : int
        Reference samples.
    p : int
        Coefficients.

    Returns
    -------
    str
    """
    return f"lsq needs at least {p + 2} reference samples (table_angle_deg), got {n_ref}"


def rank_warning(rank: int, names: tuple[str, ...]) -> str:
    """The warning of a design the reference samples determine only in part.

    Parameters
    ----------
    rank : int
        Numerical rank of the design.
    names : tuple of str
        The coefficients.

    Returns
    -------
    str
    """
    return (
        f"the reference samples determine only {rank} of the {len(names)} lsq coefficients ({', '.join(names)}); "
        "the undetermined combinations are set to zero and the sigmas hold only the determined ones"
    )


def error_columns(elapsed: np.ndarray, i_s: np.ndarray, i_c: np.ndarray, bryan_factor: float) -> np.ndarray:
    """The error model's columns on every sample: -I_s/2k, I_c/2k, t - t_0, 1 (module notes).

    Parameters
    ----------
    elapsed : ndarray, shape (N,)
        t - t_0, s.
    i_s, i_c : ndarray, shape (N,)
        The drift integrals (:func:`drift_integrals`), s.
    bryan_factor : float
        k.

    Returns
    -------
    ndarray, shape (N, 4)
    """
    return np.column_stack([-i_s / (2 * bryan_factor), i_c / (2 * bryan_factor), elapsed, np.ones(elapsed.size)])


def corrected_moments(
    error_basis: np.ndarray, gyro_angle: np.ndarray, coef: np.ndarray, cov: np.ndarray, residual_std: float
) -> tuple[np.ndarray, np.ndarray]:
    r"""The corrected angle and its variance on samples (:class:`LsqResult` notes).

    Parameters
    ----------
    error_basis : ndarray, shape (N, 4)
        :func:`error_columns` of the samples.
    gyro_angle : ndarray, shape (N,)
        alpha_g, rad.
    coef : ndarray, shape (P,)
        The coefficients (P = 5 with the scale-factor error).
    cov : ndarray, shape (P, P)
        Their covariance.
    residual_std : float
        sigma_r, rad.

    Returns
    -------
    corrected : ndarray, shape (N,)
        :math:`(\alpha_g - e)/(1 + s)`, rad.
    variance : ndarray, shape (N,)
        :math:`J_i P J_i^T + \sigma_r^2/(1+s)^2`, rad^2.
    """
    fit_scale = coef.size == 5
    # corrected = (alpha_g - e)/(1 + s); its gradient in the coefficients is -[basis, corrected]/(1 + s)
    gain = 1.0 + (coef[4] if fit_scale else 0.0)
    corrected = (gyro_angle - error_basis @ coef[:4]) / gain
    gradient = np.column_stack([error_basis] + ([corrected] if fit_scale else [])) / gain
    variance = np.einsum("ij,jk,ik->i", gradient, cov, gradient) + (residual_std / gain) ** 2
    return corrected, variance


def lsq_fit(
    time: np.ndarray,
    gyro_angle: np.ndarray,
    table_angle: np.ndarray,
    pattern_angle: np.ndarray,
    bryan_factor: float,
    *,
    fit_scale: bool | None = None,
    has_pattern_angle: bool = True,
) -> LsqResult:
    r"""Fit the DESIGN 2.4 drift model to every reference sample at once (module notes).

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
        k, dimensionless; checked by :func:`cvgnav.validate.bryan_factor`.
    fit_scale : bool, optional
        Fit a scale-factor error s (alpha_g = (1 + s) alpha + ...). By default
        only when the reference rate varies enough to tell it from a drift
        (under a constant rate s alpha and D t are the same column).
    has_pattern_angle : bool
        Whether ``pattern_angle`` is the logged one (theta_tau from the X
        electrode) or -k alpha_g (theta_tau relative to the first sample's
        pattern angle); recorded as the result's ``theta_tau_reference``.

    Returns
    -------
    LsqResult

    Notes
    -----
    The design matrix has the columns
    :math:`[-I_s/2k,\ I_c/2k,\ t - t_0,\ 1\ (,\ \alpha)]` on the reference
    samples, the observation is :math:`\alpha_g - \alpha`; each column is
    scaled to unit norm and the problem solved through its SVD. The
    covariance is the residual variance (N_ref - P degrees of freedom) times
    :math:`(A^T A)^{-1}`; it assumes white residuals (readout noise), so an
    angle random walk makes it optimistic. The integral is taken along the
    log's own pattern angle, which is the state of the drift equation
    measured with the readout noise (k sigma, a few hundredths of a degree,
    entering only the argument of a sine); so no table rate is needed between
    reference segments and the second-order scale error
    :math:`-\tfrac12(\Delta(1/\tau)/2k\Omega)^2` is inside the model.
    """
    k = validate.bryan_factor(bryan_factor, source="bryan_factor")
    t = _as_1d("time", time)
    n = t.size
    gyro = _as_1d("gyro_angle", gyro_angle, n)
    table = _as_1d("table_angle", table_angle, n)
    theta = _as_1d("pattern_angle", pattern_angle, n)
    if not (np.all(np.isfinite(t)) and np.all(np.isfinite(gyro)) and np.all(np.isfinite(theta))):
        raise InputError("lsq needs finite times, gyro angles and pattern angles on every sample")
    ref = np.isfinite(table)
    n_ref = int(ref.sum())
    warnings: list[str] = []
    if fit_scale is None:
        fit_scale = bool(n_ref > 10 and _scale_identifiable(t[ref], table[ref]))
        if not fit_scale:
            warnings.append(SCALE_WARNING)
    names = COEFFICIENT_NAMES[: 5 if fit_scale else 4]
    p = len(names)
    if n_ref < p + 2:
        raise InputError(too_few_reference(n_ref, p))
    i_s, i_c = drift_integrals(t, theta)
    error_basis = error_columns(t - t[0], i_s, i_c, k)
    design = np.column_stack([error_basis[ref]] + ([table[ref]] if fit_scale else []))
    observed = gyro[ref] - table[ref]
    coef, inverse, rank = _solve(design, observed)
    residual = design @ coef - observed
    cov = float(residual @ residual) / max(n_ref - p, 1) * inverse
    if rank < p:
        warnings.append(rank_warning(rank, names))
    residual_std = float(np.std(residual, ddof=p))
    corrected, variance = corrected_moments(error_basis, gyro, coef, cov, residual_std)
    return LsqResult(
        time=t,
        gyro_angle=gyro,
        table_angle=np.where(ref, table, np.nan),
        modelled_error=gyro - corrected,
        corrected_angle=corrected,
        coefficient_names=names,
        coefficients=coef,
        coefficient_covariance=cov,
        residual_std=residual_std,
        n_reference=n_ref,
        bryan_factor=k,
        rank=rank,
        corrected_angle_sigma=np.sqrt(variance),
        theta_tau_reference=results.theta_tau_reference(has_pattern_angle),
        warnings=tuple(warnings),
    )


def correct_lsq(log: TurntableLog, *, bryan_factor: float, fit_scale: bool | None = None) -> LsqResult:
    """The physics least squares on a turntable log (the ``lsq`` method of ``cvgnav correct``).

    Parameters
    ----------
    log : cvgnav.logio.TurntableLog
        The log; fitted on its reference samples, corrected on all.
    bryan_factor : float
        k, dimensionless, already resolved by the caller (DESIGN 5.2) and
        checked here by :func:`cvgnav.validate.bryan_factor`.
    fit_scale : bool, optional
        See :func:`lsq_fit`.

    Returns
    -------
    LsqResult
        theta_tau is from the X electrode when the log has
        ``pattern_angle_deg``, else from the pattern angle at the first sample.
    """
    k = validate.bryan_factor(bryan_factor, source="bryan_factor")
    return lsq_fit(
        log.time,
        log.gyro_angle,
        log.table_angle,
        log.pattern_angle(k),
        k,
        fit_scale=fit_scale,
        has_pattern_angle=log.has_pattern_angle,
    )
