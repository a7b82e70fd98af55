r"""The efforts' noise floor: what a noise-free logged effort still leaves unexplained (issue 12).

The amplitude effort's measurement variance (:mod:`cvgnav.ekf_efforts`) is
R = sigma_n^2 + (dh/dtheta)^2 sigma_theta^2 + sigma_f^2: the logged effort's
white noise sigma_n (estimated from the column's second differences,
:func:`cvgnav.ekf_inputs.effort_noise`), the measured pattern angle's noise
through the slope of h, and the floor sigma_f of this module. With ideal
loops and no effort noise (the simulator's default) sigma_n is only the
effort's curvature between samples (~7e-8 1/s at 500 Hz), and two things
are left out that are not white noise of the column:

Resolution
    A logged effort is a number of finite precision: a single-precision
    value (or a converter of 24 bits) resolves |z| 2^-24, a uniform error of
    variance (|z| 2^-24)^2 / 12. On the seed gyro (2/tau = 0.84 1/s) that is
    1.4e-8 1/s: it keeps R > 0, not more.
Model error
    h is the averaged model's effort, first order in the damping and
    frequency terms (docs/error_model.md 8). The fast model's effort is a
    carrier-period average and differs from it by ~4e-5 1/s (0.3 % of
    Delta(1/tau) on the seed gyro); a temperature drift moves the phasor
    between the walk's steps; a term no state has (4 theta, forcer) stays in
    the residual. These are slow, not white, and the second differences do
    not see them, but the filter's innovations do (mean NIS 22-25 on
    noise-free fast-model efforts without reference, 1.03-1.09 on the
    averaged model). They are measured from the log by covariance matching:
    in blocks of :data:`FLOOR_BLOCK_S` the effort is fitted by least squares
    on the model's own regressors (1, cos 2 theta, sin 2 theta; the
    quadrature effort sin 2 theta, -cos 2 theta) at the measured theta; the
    residual's variance, less what the model already holds (sigma_n^2 and
    the slope term at each block's fitted phasor), is the floor's square
    where its mean over the blocks exceeds 3 of its standard errors (else 0:
    a log the model describes keeps R).

Start-up transient
    Before the loops have settled their effort also cancels the amplitude's
    and the quadrature's own transients (the fast model: 1e-3 1/s off in the
    first second, innovations of 30 sigma there, which the diffuse prior takes
    in and the gate cannot refuse). The leading blocks whose excess is beyond
    :data:`SETTLE_SIGMAS` of its own standard error are that transient: the
    efforts are used from the end of the last of them (``effort_start_s``, log
    time), and the floor is measured on the blocks after it.

The floor is estimated once per log (the streamed path: on its first chunk)
by :func:`effort_floors`, called from :func:`cvgnav.ekf_inputs.walks_from_efforts`,
and enters as the knobs ``amplitude_effort_floor_per_s`` and
``quadrature_effort_floor_rad_s`` (None: from the log; give a number to fix it).
"""

from __future__ import annotations

import math

import numpy as np

from cvgnav.ekf_settings import EkfSettings
from cvgnav.noise import estimate_white_noise

__all__ = ["FLOOR_BLOCK_S", "RESOLUTION", "SETTLE_SIGMAS", "effort_floors", "block_excess", "settle_and_floor"]

FLOOR_BLOCK_S = 1.0
"""Block length of the covariance matching, s: short against the walk, long against the sampling."""

RESOLUTION = 2.0**-24
"""Relative resolution of a logged effort (single precision, a 24-bit converter)."""

SETTLE_SIGMAS = 5.0
"""A leading block whose excess exceeds this many of its standard errors is part of the start-up transient."""


def block_excess(
    t: np.ndarray, theta: np.ndarray, z: np.ndarray, white: float, theta_sigma: float, quadrature: bool, block: float
) -> list[tuple[float, float, float]]:
    """Each block's residual variance beyond white noise and the slope term, with its standard error (module notes).

    Parameters
    ----------
    t, theta, z : ndarray, shape (N,)
        Times (s), measured pattern angles (rad) and the logged effort (NaN: not logged).
    white : float
        sigma_n, the effort's white noise (1/s or rad/s).
    theta_sigma : float
        sigma_theta = k sigma_r, rad.
    quadrature : bool
        The quadrature effort's regressors (sin 2 theta, -cos 2 theta), else the amplitude effort's.
    block : float
        Block length, s.

    Returns
    -------
    list of (float, float, float)
        (end time of the block, s; excess variance; its standard error, that of a
        chi-square variance of the model's own variance), for the blocks with 20 samples or more.
    """
    edges = np.arange(t[0], t[-1] + block, block)
    out = []
    for lo, hi in zip(edges[:-1], edges[1:], strict=True):
        keep = (t >= lo) & (t < hi) & np.isfinite(z)
        m = int(np.count_nonzero(keep))
        if m < 20:
            continue
        c2, s2 = np.cos(2.0 * theta[keep]), np.sin(2.0 * theta[keep])
        X = np.column_stack([s2, -c2] if quadrature else [np.ones(m), c2, s2])
        coef, *_ = np.linalg.lstsq(X, z[keep], rcond=None)
        resid = z[keep] - X @ coef
        a, b = coef[-2], coef[-1]
        slope = 2.0 * (a * c2 + b * s2) if quadrature else 2.0 * (b * c2 - a * s2)
        held = white * white + float(np.mean(slope * slope)) * theta_sigma * theta_sigma
        dof = m - X.shape[1]
        out.append((float(hi), float(resid @ resid) / dof - held, held * math.sqrt(2.0 / dof)))
    return out


def settle_and_floor(blocks: list[tuple[float, float, float]]) -> tuple[float, float]:
    """The end of the loops' start-up transient and the floor's variance after it, from :func:`block_excess`.

    Parameters
    ----------
    blocks : list of (float, float, float)
        :func:`block_excess`'s blocks.

    Returns
    -------
    settle : float
        End of the leading blocks whose excess exceeds :data:`SETTLE_SIGMAS` of
        its standard error (the loops had not settled: their effort then also
        cancels the amplitude's and the quadrature's own transients), s; -inf: none.
    floor : float
        The mean excess of the later blocks where it exceeds 3 of its standard
        errors over those blocks, else 0.
    """
    settle, first = -math.inf, 0
    while first < len(blocks) and blocks[first][1] > SETTLE_SIGMAS * blocks[first][2]:
        settle, first = blocks[first][0], first + 1
    rest = [b[1] for b in blocks[first:]]
    if len(rest) < 3:
        return settle, 0.0
    mean, sem = float(np.mean(rest)), float(np.std(rest, ddof=1)) / math.sqrt(len(rest))
    return settle, (mean if mean > 3.0 * sem else 0.0)


def effort_floors(settings: EkfSettings, inputs: dict, *, block: float = FLOOR_BLOCK_S) -> EkfSettings:
    """The settings with each used effort's floor decided (a knob left at None), module notes.

    Parameters
    ----------
    settings : EkfSettings
        The knobs, the log-driven ones decided (:func:`cvgnav.ekf_inputs.resolve_measurements`).
    inputs : dict
        The filter's inputs (:func:`cvgnav.ekf_inputs.filter_inputs`): ``time``,
        ``pattern_angle`` (its white noise is sigma_theta) and the efforts.
    block : float
        Block length, s.

    Returns
    -------
    EkfSettings
        ``amplitude_effort_floor_per_s`` and ``quadrature_effort_floor_rad_s`` set
        (sqrt of the resolution's and the model error's variances) for the efforts
        in use; ``effort_start_s`` (left at None) the end of the loops' start-up
        transient when there is one (:func:`settle_and_floor`).
    """
    plan = (
        ("amplitude_effort", settings.amplitude_effort, "amplitude_effort_floor_per_s", False),
        ("quadrature_effort", settings.quadrature_effort, "quadrature_effort_floor_rad_s", True),
    )
    wanted = [p for p in plan if p[1] and getattr(settings, p[2]) is None and inputs.get(p[0]) is not None]
    if not wanted:
        return settings
    t = np.asarray(inputs["time"], float)
    theta = np.asarray(inputs["pattern_angle"], float)
    theta_sigma = estimate_white_noise(theta, t)  # the measured pattern angle's own white noise, k sigma_r
    changes, starts = {}, []
    for key, _, knob, quadrature in wanted:
        z = np.asarray(inputs[key], float)
        logged = np.isfinite(z)
        if np.count_nonzero(logged) < 60:
            changes[knob] = 0.0
            continue
        if settings.effort_noise_per_s is not None:
            white = settings.effort_noise_per_s
        else:
            white = estimate_white_noise(z[logged], t[logged])
        resolution = float(np.median(np.abs(z[logged]))) * RESOLUTION
        settle, model = settle_and_floor(block_excess(t, theta, z, white, theta_sigma, quadrature, block))
        changes[knob] = math.sqrt(resolution * resolution / 12.0 + model)
        starts.append(settle)
    if settings.effort_start_s is None:
        changes["effort_start_s"] = max(starts) if starts and max(starts) > -math.inf else None
    return settings.replace(**changes)
