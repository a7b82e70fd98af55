r"""The dropout bridge: the filter's prediction across a gap in the samples.

Between samples the filter takes the pattern angle linear in time
(:mod:`cvgnav.ekf_process`), exact at a constant rate and fine for the
milliseconds between samples. Across a dropout of seconds the path is
unknown, and when the rate varies a straight line is far off it: over a
3.5 s dropout of a 120 +- 90 deg/s sine the drift integral along the line
missed by 0.1-1.3 deg while the reported sigma stayed at 0.005 deg. So a step
longer than ``bridge_gap_s`` (0.25 s) and than :data:`GAP_FACTOR` (3) times
the step before it is a dropout (:func:`is_dropout`: a log sampled at 2 Hz has
none, a 500 Hz log that stops for a second has one), and it is bridged:

Path
    The cubic Hermite path through theta_0 and theta_1 with the pattern-angle
    rates at both edges. Each rate is a two-point slope over
    :data:`RATE_BASELINE` (0.2 s) of samples beside the gap: a single step's
    slope would carry sqrt(2) k sigma_r / dt of readout noise, 0.4 rad/s at
    500 Hz, a third of the rate itself. Before the gap the slope runs from a
    carried anchor sample to the last one (:func:`advance_rate_anchors`,
    :func:`rate_before_gap`); after it, from the first sample to the one
    :data:`RATE_BASELINE` later (:func:`rate_after_gap`: the chunk's next
    samples, then the ``lookahead`` samples of the next chunk). A slope is the
    rate at the middle of its baseline, so both are moved to the edges along
    the straight line in time through them. The drift is integrated along
    the path in sub-steps of at most 1/8 rad of theta, each exact for its
    straight line (:func:`cvgnav.ekf_process.transition`). Offline, on the
    noise-free path, this left 0.0005-0.01 A T (below) of the drift integral
    on sines and 0.003 A T at a constant rate (the drift's own wobble of
    theta, which no path through the rates holds), against 0.003-0.13 A T
    for the straight line.
Process noise for what stays unknown
    The drift integral over the gap is at most A T, with A = (1 + s)(|(c, s)|
    + |(c_4, s_4)|)/(2k) the periodic drift's amplitude; the bridge adds to
    P_ee

    .. math::

        \sigma_{gap} = A T \min\left(1, \kappa + \frac{|r_1 - r_0| T}{4\pi}\right)

    kappa = ``bridge_uncertainty`` (0.02) for what a smooth rate leaves
    unknown, and |r_1 - r_0| T / (4 pi) for a rate change at an unknown time
    (a step of the table inside the gap moves the path by about |r_1 - r_0|
    T / 8, a part |r_1 - r_0| T / (4 pi) of a half-period of 2 theta). Without
    the rate after the gap (the online :func:`cvgnav.ekf_run.step` never has
    it) r_1 = 2 (theta_1 - theta_0)/T - r_0, the quadratic through r_0,
    whose rate change the second term then counts; without the rate before
    it the bound A T is used. The walks of the states are integrated over
    the sub-steps as for any step; the pattern-angle input noise is not
    added (the gap's term dominates it), and G is 0.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

from cvgnav.ekf_model import KernelConstants, StateIndex
from cvgnav.ekf_process import sandwich, transition_into

__all__ = [
    "RATE_BASELINE",
    "GAP_FACTOR",
    "is_dropout",
    "bridge_transition",
    "bridge_transition_into",
    "advance_rate_anchors",
    "rate_before_gap",
    "rate_after_gap",
]

RATE_BASELINE = 0.2
"""Baseline of the edge rates' two-point slopes, s (module notes)."""

GAP_FACTOR = 3.0
"""A dropout is also longer than this many times the step before it."""


@njit(cache=True)
def is_dropout(dt: float, last_step: float, gap: float) -> bool:
    """Whether a step is a dropout, to be bridged (module notes).

    Parameters
    ----------
    dt : float
        The step, s.
    last_step : float
        The step before it, s; NaN when none (the first step is not a dropout).
    gap : float
        :attr:`cvgnav.ekf_model.EkfModel.bridge_gap`, s (inf: never).

    Returns
    -------
    bool
        dt > gap and dt > :data:`GAP_FACTOR` * last_step.
    """
    return dt > gap and dt > GAP_FACTOR * last_step


@njit(cache=True)
def _hermite(u, theta0, theta1, slope0, slope1):
    """The cubic Hermite path at u in [0, 1] (slopes in rad per unit u)."""
    u2 = u * u
    u3 = u2 * u
    return (
        (2.0 * u3 - 3.0 * u2 + 1.0) * theta0
        + (u3 - 2.0 * u2 + u) * slope0
        + (-2.0 * u3 + 3.0 * u2) * theta1
        + (u3 - u2) * slope1
    )


@njit(cache=True)
def bridge_transition(
    x: np.ndarray,
    dt: float,
    theta0: float,
    theta1: float,
    rate0: float,
    lag0: float,
    rate1: float,
    lag1: float,
    const: KernelConstants,
    ix: StateIndex,
    psd: np.ndarray,
    F: np.ndarray,
    Q: np.ndarray,
    G: np.ndarray,
) -> np.ndarray:
    """f(x) across a dropout (module notes), with F and Q of the whole step written (compiled).

    Parameters
    ----------
    x : ndarray, shape (n,)
        State before the gap, SI.
    dt : float
        The gap, s.
    theta0, theta1 : float
        Measured pattern angle at its edges, rad.
    rate0, lag0 : float
        Pattern-angle rate before the gap (rad/s) and how long before the gap
        it was measured (s); NaN when not known.
    rate1, lag1 : float
        The same after the gap.
    const : KernelConstants
        :meth:`cvgnav.ekf_model.EkfModel.kernel_constants`.
    ix : StateIndex
        :meth:`cvgnav.ekf_model.EkfModel.state_index`.
    psd : ndarray, shape (n,)
        :meth:`cvgnav.ekf_model.EkfModel.process_psd`.
    F, Q : ndarray, shape (n, n)
        Overwritten with d f / d x and the process noise of the whole step.
    G : ndarray, shape (2,)
        Overwritten with zeros (no input-noise term over a bridge).

    Returns
    -------
    ndarray, shape (n,)
        f(x).
    """
    n = x.shape[0]
    out = np.empty(n)
    bridge_transition_into(
        x, dt, theta0, theta1, rate0, lag0, rate1, lag1, const, ix, psd, F, Q, G, out, np.empty((4, n, n)), np.empty(n)
    )
    return out


@njit(cache=True)
def bridge_transition_into(
    x: np.ndarray,
    dt: float,
    theta0: float,
    theta1: float,
    rate0: float,
    lag0: float,
    rate1: float,
    lag1: float,
    const: KernelConstants,
    ix: StateIndex,
    psd: np.ndarray,
    F: np.ndarray,
    Q: np.ndarray,
    G: np.ndarray,
    out: np.ndarray,
    work: np.ndarray,
    step: np.ndarray,
) -> None:
    """:func:`bridge_transition` into a caller's ``out`` (n,), in its scratch: no allocation (the kernel's loop).

    Parameters
    ----------
    x, dt, theta0, theta1, rate0, lag0, rate1, lag1, const, ix, psd, F, Q, G
        As in :func:`bridge_transition`.
    out : ndarray, shape (n,)
        Overwritten with f(x); may not be ``x``.
    work : ndarray, shape (4, n, n)
        Scratch.
    step : ndarray, shape (n,)
        Scratch.
    """
    n = x.shape[0]
    secant = (theta1 - theta0) / dt
    fraction = const.bridge_uncertainty
    if math.isnan(rate0) and math.isnan(rate1):
        fraction, rate0, rate1 = 1.0, secant, secant
    elif math.isnan(rate0):
        fraction, rate0 = 1.0, 2.0 * secant - rate1
    elif math.isnan(rate1):
        rate1 = 2.0 * secant - rate0
    else:  # the slopes are the rates at their middles: move them to the edges, rate linear in time
        change = (rate1 - rate0) / (lag0 + dt + lag1)
        rate0, rate1 = rate0 + change * lag0, rate1 - change * lag1
    fraction = min(1.0, fraction + abs(rate1 - rate0) * dt / (4.0 * math.pi))
    amplitude = math.hypot(x[ix.damping_mismatch_cos], x[ix.damping_mismatch_sin])
    if ix.harmonic4_cos >= 0:
        amplitude += math.hypot(x[ix.harmonic4_cos], x[ix.harmonic4_sin])
    amplitude /= 2.0 * const.bryan_factor
    if ix.scale_factor_error >= 0:
        amplitude *= abs(1.0 + x[ix.scale_factor_error])
    sweep = abs(theta1 - theta0) + 0.25 * (abs(rate0) + abs(rate1)) * dt
    steps = min(4096, max(4, int(math.ceil(8.0 * sweep))))
    tau = dt / steps
    Fj, walk, tmp, previous = work[0], work[1], work[2], work[3]
    for a in range(n):
        for b in range(n):
            walk[a, b] = 0.0
            F[a, b] = 1.0 if a == b else 0.0
            Q[a, b] = 0.0
        walk[a, a] = psd[a] * tau
        out[a] = x[a]
    start = theta0
    for j in range(steps):
        end = theta1 if j == steps - 1 else _hermite((j + 1.0) / steps, theta0, theta1, rate0 * dt, rate1 * dt)
        transition_into(out, tau, start, end, const, ix, Fj, G, step)
        # over the sub-steps Q = Fj Q Fj^T + walk and F = Fj F
        for a in range(n):
            out[a] = step[a]
            for b in range(n):
                previous[a, b] = Q[a, b]
        sandwich(Fj, previous, walk, tmp, Q)
        for a in range(n):
            for b in range(n):
                previous[a, b] = F[a, b]
        for a in range(n):
            for b in range(n):
                acc = 0.0
                for c in range(n):
                    acc += Fj[a, c] * previous[c, b]
                F[a, b] = acc
        start = end
    sigma = fraction * amplitude * dt
    Q[ix.angle_error, ix.angle_error] += sigma * sigma
    G[0] = 0.0
    G[1] = 0.0


@njit(cache=True)
def advance_rate_anchors(
    time: float, angle: float, anchor_time: float, anchor_angle: float, block_time: float, block_angle: float
) -> tuple[float, float, float, float]:
    """The anchors of the rate before a gap, after a sample (not the first after a gap).

    Parameters
    ----------
    time, angle : float
        The sample's time (s) and measured pattern angle (rad).
    anchor_time, anchor_angle : float
        The older anchor, at least :data:`RATE_BASELINE` before the newer one; NaN when none.
    block_time, block_angle : float
        The newer anchor; NaN when none.

    Returns
    -------
    anchor_time, anchor_angle, block_time, block_angle : float
        Every :data:`RATE_BASELINE` the newer anchor becomes the older and
        the sample the newer, so the older is between one and two baselines back.
    """
    if math.isnan(block_time):
        return anchor_time, anchor_angle, time, angle
    if time - block_time >= RATE_BASELINE:
        return block_time, block_angle, time, angle
    return anchor_time, anchor_angle, block_time, block_angle


@njit(cache=True)
def rate_before_gap(
    time: float, angle: float, anchor_time: float, anchor_angle: float, block_time: float, block_angle: float
) -> tuple[float, float]:
    """The pattern-angle rate before a gap that starts at the sample ``time`` (module notes).

    Parameters
    ----------
    time, angle : float
        The last sample before the gap, s and rad.
    anchor_time, anchor_angle, block_time, block_angle : float
        The anchors (:func:`advance_rate_anchors`).

    Returns
    -------
    rate, lag : float
        The slope from the older anchor (or the newer, when it is a quarter
        baseline back) to the sample, rad/s, and half its baseline, s; NaN without one.
    """
    for t0, a0 in ((anchor_time, anchor_angle), (block_time, block_angle)):
        if not math.isnan(t0) and time - t0 >= 0.25 * RATE_BASELINE:
            return (angle - a0) / (time - t0), 0.5 * (time - t0)
    return math.nan, math.nan


@njit(cache=True)
def rate_after_gap(
    i: int, t: np.ndarray, theta: np.ndarray, gap: float, next_t: np.ndarray, next_theta: np.ndarray
) -> tuple[float, float]:
    """The pattern-angle rate after a gap that ends at sample ``i`` (module notes).

    Parameters
    ----------
    i : int
        The first sample after the gap.
    t, theta : ndarray, shape (N,)
        Sample times (s) and measured pattern angle (rad) of the chunk.
    gap : float
        :attr:`cvgnav.ekf_model.EkfModel.bridge_gap`, s: the baseline stops at a dropout (:func:`is_dropout`).
    next_t, next_theta : ndarray, shape (M,)
        The samples after the chunk (the next chunk's first), possibly none.

    Returns
    -------
    rate, lag : float
        The slope from sample ``i`` to the first sample :data:`RATE_BASELINE`
        later (or the last reached, when a quarter baseline), rad/s, and half
        its baseline, s; NaN without one.
    """
    n, m = t.shape[0], next_t.shape[0]
    t_end, a_end, t_last, step = math.nan, math.nan, t[i], math.inf
    for j in range(i + 1, n + m):
        tj = t[j] if j < n else next_t[j - n]
        if is_dropout(tj - t_last, step, gap):
            break
        t_end, a_end, step, t_last = tj, (theta[j] if j < n else next_theta[j - n]), tj - t_last, tj
        if tj - t[i] >= RATE_BASELINE:
            break
    if math.isnan(t_end) or t_end - t[i] < 0.25 * RATE_BASELINE:
        return math.nan, math.nan
    return (a_end - theta[i]) / (t_end - t[i]), 0.5 * (t_end - t[i])
