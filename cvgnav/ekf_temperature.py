r"""The temperature coefficients of the damping terms as filter states, with the log's temperature an input.

States (``EkfSettings.temperature_coefficients``; None, the default: on when the
log carries ``temperature_c``)
    (c_T, s_T) = ``damping_mismatch_temperature_cos/sin`` (1/s per K) and, with
    the amplitude effort, d_T = ``mean_decay_temperature`` (1/s per K). At the
    temperature T the drift and the amplitude effort see

    .. math::

        (c, s)(T) = (c + c_T\,\Delta T,\; s + s_T\,\Delta T),\qquad
        d(T) = d + d_T\,\Delta T,\qquad \Delta T = T - T_0

    with T_0 the run's reference temperature (``EkfModel.temperature_reference``,
    the knob ``temperature_reference_c``; by default the log's first logged
    temperature, carried by a calibration so that (c, s) at T_0 travel to
    another log). Only differences of T are used: degC or K alike.

The approximation
    The simulator (docs/error_model.md 5) moves Delta(1/tau), theta_tau and 1/tau
    linearly in T. 2/tau, hence d, is then exactly linear. The phasor
    Delta(1/tau)(T) exp(2i theta_tau(T)) is not: (c_T, s_T) is its derivative at
    T_0,

    .. math::

        c_T + i s_T = \left(\frac{d\Delta}{dT} + 2i\,\Delta\,\frac{d\theta_\tau}{dT}\right) e^{2i\theta_\tau},

    and the first neglected term is Delta((2i a b - 2 b^2) dT^2) for relative
    slopes a = dDelta/dT / Delta and b = dtheta_tau/dT: over a 10 K ramp that
    moves Delta(1/tau) by 30 % and turns theta_tau by 6 deg, 6.6 % of
    Delta(1/tau) at the far end (a line fitted over the ramp leaves about a
    third of it). The walk of (c, s) takes what is left
    (:func:`cvgnav.ekf_inputs.walks_from_efforts` raises it beyond the linear
    temperature model only).

Kernel
    Between samples i-1 and i the step uses Delta T at the mean of the two
    rows' temperatures (the drift integral with T linear in time, to first
    order in the step), the row's measurements (the amplitude effort), its bias
    rate and its lock-in flag the row's own Delta T. A row without a logged
    temperature (NaN) holds the last one (``FilterState.temperature``, carried
    across chunks); before any, Delta T = 0. The process and the effort
    functions are evaluated at the effective state (the phasor, and d for the
    effort, at the row's temperature: :func:`effective_state`) and their
    Jacobians extended by the chain rule, d/d c_T = Delta T d/d c
    (:func:`temperature_jacobian`), so the kernel's structure (the rows of
    F that differ from the identity, the sparse updates) is unchanged and a
    model without these states runs the code it ran before.
"""

from __future__ import annotations

import math
from typing import TYPE_CHECKING

import numpy as np
from numba import njit

from cvgnav.ekf_model import StateIndex

if TYPE_CHECKING:  # pragma: no cover
    from cvgnav.params import GyroParameters

__all__ = [
    "temperature_step",
    "temperature_offsets",
    "effective_state",
    "temperature_jacobian",
    "has_temperature",
    "first_temperature",
    "transition_at_temperature",
    "bias_rate_variance_at",
    "coefficient_summary",
    "temperature_truth",
]


@njit(cache=True)
def has_temperature(ix: StateIndex) -> bool:
    """Whether the model has the temperature coefficients (compiled).

    Parameters
    ----------
    ix : StateIndex
        :meth:`cvgnav.ekf_model.EkfModel.state_index`.

    Returns
    -------
    bool
    """
    return ix.damping_mismatch_temperature_cos >= 0


@njit(cache=True)
def temperature_step(held: float, raw: float, reference: float) -> tuple[float, float, float]:
    """The row's temperature after a NaN is held, and the step's and the row's Delta T (module notes).

    Parameters
    ----------
    held : float
        The temperature held before this row (NaN: none yet), degC.
    raw : float
        The row's logged temperature (NaN: not logged), degC.
    reference : float
        T_0, degC (NaN: none; Delta T is then 0).

    Returns
    -------
    held : float
        The temperature at this row (``raw``, else ``held``).
    step : float
        Delta T of the step into this row: at the mean of the two rows' temperatures.
    row : float
        Delta T of this row.
    """
    now = held if math.isnan(raw) else raw
    if math.isnan(now) or math.isnan(reference):
        return now, 0.0, 0.0
    mean = now if math.isnan(held) else 0.5 * (held + now)
    return now, mean - reference, now - reference


def temperature_offsets(
    temperature: np.ndarray | None, reference: float, held: float = math.nan
) -> tuple[np.ndarray, np.ndarray, float]:
    """:func:`temperature_step` over rows, numpy (the same arithmetic, so the same numbers).

    Parameters
    ----------
    temperature : ndarray, shape (N,), or None
        The rows' logged temperatures, degC (NaN: not logged); None: none.
    reference : float
        T_0, degC (NaN: none).
    held : float
        The temperature held before the first row (a previous chunk's).

    Returns
    -------
    step, row : ndarray, shape (N,)
        Delta T of each step into a row and of each row (0 without a temperature).
    held : float
        The temperature held after the last row.
    """
    if temperature is None:
        return np.zeros(0), np.zeros(0), held
    raw = np.asarray(temperature, float)
    n = raw.size
    seen = np.r_[held, raw]
    idx = np.where(np.isfinite(seen), np.arange(n + 1), 0)
    np.maximum.accumulate(idx, out=idx)
    filled = seen[idx]  # NaN until the first finite value
    before, now = filled[:-1], filled[1:]
    if math.isnan(reference):
        zeros = np.zeros(n)
        return zeros, zeros.copy(), float(filled[-1])
    mean = np.where(np.isnan(before), now, 0.5 * (before + now))
    step = np.where(np.isnan(now), 0.0, mean - reference)
    row = np.where(np.isnan(now), 0.0, now - reference)
    return step, row, float(filled[-1])


@njit(cache=True)
def effective_state(x: np.ndarray, offset: float, ix: StateIndex, out: np.ndarray, mean: bool) -> None:
    """``out`` = x with the phasor (and, with ``mean``, d) at Delta T = ``offset`` (compiled, in place).

    Parameters
    ----------
    x : ndarray, shape (n,)
        State, SI.
    offset : float
        Delta T, K.
    ix : StateIndex
        The indices (with the temperature coefficients).
    out : ndarray, shape (n,)
        Overwritten.
    mean : bool
        Shift the mean decay too (the amplitude effort; not the process, where d
        integrates its own rate).
    """
    for a in range(x.shape[0]):
        out[a] = x[a]
    out[ix.damping_mismatch_cos] += x[ix.damping_mismatch_temperature_cos] * offset
    out[ix.damping_mismatch_sin] += x[ix.damping_mismatch_temperature_sin] * offset
    if mean and ix.mean_decay_temperature >= 0:
        out[ix.mean_decay] += x[ix.mean_decay_temperature] * offset


@njit(cache=True)
def temperature_jacobian(H: np.ndarray, offset: float, ix: StateIndex, mean: bool) -> None:
    """Extend a Jacobian row at the effective state to the coefficients: dh/dc_T = Delta T dh/dc (in place).

    Parameters
    ----------
    H : ndarray, shape (n,)
        dh/dx at :func:`effective_state`; its coefficient entries are written.
    offset : float
        Delta T, K.
    ix : StateIndex
        The indices.
    mean : bool
        The mean decay's coefficient too (:func:`effective_state`).
    """
    H[ix.damping_mismatch_temperature_cos] = H[ix.damping_mismatch_cos] * offset
    H[ix.damping_mismatch_temperature_sin] = H[ix.damping_mismatch_sin] * offset
    if mean and ix.mean_decay_temperature >= 0:
        H[ix.mean_decay_temperature] = H[ix.mean_decay] * offset


@njit(cache=True)
def transition_at_temperature(x: np.ndarray, offset: float, ix: StateIndex, F: np.ndarray, out: np.ndarray) -> None:
    """After a transition evaluated at the effective state: restore (c, s) in ``out``, extend F's row e.

    Parameters
    ----------
    x : ndarray, shape (n,)
        The state before the step (its own (c, s)).
    offset : float
        The step's Delta T, K.
    ix : StateIndex
        The indices.
    F : ndarray, shape (n, n)
        The step's Jacobian; F[e, c_T] = Delta T F[e, c] and likewise s_T.
    out : ndarray, shape (n,)
        f(x); its (c, s) are set back to x's (constants of the step, but for
        what their rate states add: F[c, c_dot] = dt).
    """
    ia = ix.angle_error
    out[ix.damping_mismatch_cos] = x[ix.damping_mismatch_cos]
    out[ix.damping_mismatch_sin] = x[ix.damping_mismatch_sin]
    for i, rate in (
        (ix.damping_mismatch_cos, ix.damping_mismatch_rate_cos),
        (ix.damping_mismatch_sin, ix.damping_mismatch_rate_sin),
    ):
        if rate >= 0:  # what (c, s)'s rate states add over the step (cvgnav.ekf_process)
            out[i] += x[rate] * F[i, rate]
    F[ia, ix.damping_mismatch_temperature_cos] = F[ia, ix.damping_mismatch_cos] * offset
    F[ia, ix.damping_mismatch_temperature_sin] = F[ia, ix.damping_mismatch_sin] * offset


@njit(cache=True, inline="always")  # inlined in the kernel loop (cvgnav.ekf_kernel)
def bias_rate_variance_at(P: np.ndarray, g: np.ndarray, rate_theta: float, theta_variance: float) -> float:
    """The bias rate's variance g P g^T + (dr/dtheta)^2 sigma_theta^2 (in ``navigation_kernel.bias_rate_moments``).

    Parameters
    ----------
    P : ndarray, shape (n, n)
        Covariance.
    g : ndarray, shape (n,)
        dr/dx.
    rate_theta : float
        dr/dtheta.
    theta_variance : float
        rad^2.

    Returns
    -------
    float
    """
    n = g.shape[0]
    var = 0.0
    for a in range(n):
        if g[a] == 0.0:
            continue
        row = 0.0
        for b in range(n):
            row += P[a, b] * g[b]
        var += g[a] * row
    return max(var + rate_theta * rate_theta * theta_variance, 0.0)


def first_temperature(temperature: np.ndarray | None) -> float | None:
    """The first logged (finite) temperature, degC; None when there is none.

    Parameters
    ----------
    temperature : ndarray, shape (N,), or None
        The rows' temperatures (NaN: not logged).

    Returns
    -------
    float or None
    """
    if temperature is None:
        return None
    t = np.asarray(temperature, float)
    finite = np.flatnonzero(np.isfinite(t))
    return float(t[finite[0]]) if finite.size else None


def coefficient_summary(names: tuple[str, ...], x: np.ndarray, P: np.ndarray, gain: float = 0.0) -> dict:
    """dDelta(1/tau)/dT, dtheta_tau/dT (at T_0) and d(2/tau)/dT with their 1 sigma, from the states.

    Parameters
    ----------
    names : tuple of str
        The state names of ``x``.
    x : ndarray, shape (n,)
        State estimate, SI.
    P : ndarray, shape (n, n)
        Its covariance.
    gain : float
        The actuator gain error g (d_T is divided by 1 + g, as d is).

    Returns
    -------
    dict
        ``damping_mismatch_per_s_per_c``, ``theta_tau_deg_per_c``,
        ``mean_decay_per_s_per_c`` (with the amplitude effort) and each ``_sigma``;
        empty without the states. First order: with A = |(c, s)|,
        dA/dT = (c c_T + s s_T)/A, dtheta/dT = (c s_T - s c_T)/(2 A^2).
    """
    names = list(names)
    if "damping_mismatch_temperature_cos" not in names:
        return {}
    idx = [
        names.index(k)
        for k in (
            "damping_mismatch_cos",
            "damping_mismatch_sin",
            "damping_mismatch_temperature_cos",
            "damping_mismatch_temperature_sin",
        )
    ]
    c, s, ct, st = (float(x[i]) for i in idx)
    cov = np.asarray(P)[np.ix_(idx, idx)]
    a2 = c * c + s * s
    out = {}
    if a2 > 0:
        a = math.sqrt(a2)
        da = (c * ct + s * st) / a
        dth = (c * st - s * ct) / (2.0 * a2)
        J_a = np.array([ct / a - c * da / a2, st / a - s * da / a2, c / a, s / a])
        h2 = 2.0 * a2
        J_th = np.array([st / h2 - 2 * c * dth / a2, -ct / h2 - 2 * s * dth / a2, -s / h2, c / h2])
        out["damping_mismatch_per_s_per_c"] = da
        out["damping_mismatch_sigma_per_s_per_c"] = math.sqrt(max(float(J_a @ cov @ J_a), 0.0))
        out["theta_tau_deg_per_c"] = math.degrees(dth)
        out["theta_tau_sigma_deg_per_c"] = math.degrees(math.sqrt(max(float(J_th @ cov @ J_th), 0.0)))
    if "mean_decay_temperature" in names:
        i = names.index("mean_decay_temperature")
        out["mean_decay_per_s_per_c"] = float(x[i]) / (1.0 + gain)
        out["mean_decay_sigma_per_s_per_c"] = math.sqrt(max(float(P[i, i]), 0.0)) / (1.0 + gain)
    return out


def temperature_truth(params: GyroParameters, reference: float, shift: float = 0.0, gain: float = 0.0) -> dict:
    """The simulator's truth of the linear temperature model: (c, s) and d at T_0, their T-derivatives there.

    Parameters
    ----------
    params : GyroParameters
        The simulated gyro (its temperature coefficients, docs/error_model.md 5).
    reference : float
        T_0, degC.
    shift : float
        What theta_tau is measured from, rad (the first pattern angle when it is not logged).
    gain : float
        The actuator gain error g (d = (1 + g) 2/tau).

    Returns
    -------
    dict
        State name -> value (SI): ``damping_mismatch_cos/sin``,
        ``damping_mismatch_temperature_cos/sin`` (the module's derivative),
        ``mean_decay``, ``mean_decay_rate`` and ``damping_mismatch_rate_cos/sin`` (0: d_T,
        (c_T, s_T) carry them) and ``mean_decay_temperature``.
    """
    inverse_tau, mismatch, theta_tau = (float(v) for v in params.temperature_terms(reference))
    two = 2.0 * (theta_tau - shift)
    slope, turn = params.damping_mismatch_per_c, params.theta_tau_per_c  # d Delta / dT, d theta_tau / dT
    scale = 1.0 + gain
    return {
        "damping_mismatch_cos": mismatch * math.cos(two),
        "damping_mismatch_sin": mismatch * math.sin(two),
        "damping_mismatch_temperature_cos": slope * math.cos(two) - 2.0 * mismatch * turn * math.sin(two),
        "damping_mismatch_temperature_sin": slope * math.sin(two) + 2.0 * mismatch * turn * math.cos(two),
        "mean_decay": scale * 2.0 * inverse_tau,
        "mean_decay_rate": 0.0,
        "damping_mismatch_rate_cos": 0.0,
        "damping_mismatch_rate_sin": 0.0,
        "mean_decay_temperature": scale * 2.0 * params.mean_decay_rate_per_c,
    }
