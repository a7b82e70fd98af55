"""The loops' efforts and stationary rows over samples, numpy: the python reference paths' side.

:func:`effort_measurement` and :func:`stationary_measurement` (h, H, R
vectorised over samples) and :class:`ExtraMeasurements` (gate runs, the held
angle's reset and the updates of one row), with the physics and the notation
of :mod:`cvgnav.ekf_efforts` (which re-exports these names).
"""

from __future__ import annotations

import math
from typing import TYPE_CHECKING

import numpy as np

from cvgnav.ekf_efforts import EXTRA_MEASUREMENTS, THETA_VARIANCE_FLOOR, slope_gradient
from cvgnav.ekf_measure import innovation_gate
from cvgnav.ekf_model import EkfModel
from cvgnav.ekf_temperature import effective_state, temperature_jacobian

if TYPE_CHECKING:  # pragma: no cover
    from cvgnav.ekf_run import FilterState

__all__ = ["effort_measurement", "stationary_measurement", "ExtraMeasurements"]


# --- the same over samples, numpy (the python reference paths) ------------------------------------
def effort_measurement(
    model: EkfModel, x: np.ndarray, pattern_angle: np.ndarray | float, which: str
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """h, H, dh/dtheta and R of an effort, vectorised over samples (module notes).

    Parameters
    ----------
    model : EkfModel
        The filter's model (with the effort's states).
    x : ndarray, shape (n,) or (N, n)
        State(s), SI.
    pattern_angle : float or ndarray, shape (N,)
        Measured pattern angle(s), rad.
    which : {"amplitude_effort", "quadrature_effort"}
        The effort.

    Returns
    -------
    h : ndarray, shape () or (N,)
        1/s or rad/s.
    H : ndarray, shape (n,) or (N, n)
    slope : ndarray, shape () or (N,)
        dh/dtheta.
    R : ndarray, shape () or (N,)
        The measurement variance.
    """
    theta = np.asarray(pattern_angle, float)
    x = np.asarray(x, float)
    if theta.ndim and x.ndim == 1:  # one state at many angles
        x = np.broadcast_to(x, theta.shape + x.shape)
    ix = model.state_index()
    c2, s2 = np.cos(2.0 * theta), np.sin(2.0 * theta)
    H = np.zeros(x.shape)
    if which == "amplitude_effort":
        cc, ss = x[..., ix.damping_mismatch_cos], x[..., ix.damping_mismatch_sin]
        rate = x[..., ix.mean_decay] + cc * c2 + ss * s2
        slope = 2.0 * (ss * c2 - cc * s2)
        H[..., ix.mean_decay] = 1.0
        H[..., ix.damping_mismatch_cos] = c2
        H[..., ix.damping_mismatch_sin] = s2
        if ix.harmonic4_cos >= 0:
            c4, s4 = np.cos(4.0 * theta), np.sin(4.0 * theta)
            a4, b4 = x[..., ix.harmonic4_cos], x[..., ix.harmonic4_sin]
            rate = rate + a4 * c4 + b4 * s4
            slope = slope + 4.0 * (b4 * c4 - a4 * s4)
            H[..., ix.harmonic4_cos] = c4
            H[..., ix.harmonic4_sin] = s4
        if ix.effort_offset_cos >= 0:
            dc, ds = x[..., ix.effort_offset_cos], x[..., ix.effort_offset_sin]
            rate = rate + dc * c2 + ds * s2
            slope = slope + 2.0 * (ds * c2 - dc * s2)
            H[..., ix.effort_offset_cos] = c2
            H[..., ix.effort_offset_sin] = s2
        noise = model.amplitude_effort_noise
    elif which == "quadrature_effort":
        cw, sw = x[..., ix.frequency_mismatch_cos], x[..., ix.frequency_mismatch_sin]
        rate = cw * s2 - sw * c2
        slope = 2.0 * (cw * c2 + sw * s2)
        H[..., ix.frequency_mismatch_cos] = s2
        H[..., ix.frequency_mismatch_sin] = -c2
        noise = model.quadrature_effort_noise
    else:
        raise ValueError(f"unknown effort {which!r}")
    theta_var = (model.bryan_factor * model.readout_noise) ** 2
    return rate, H, slope, noise**2 + slope * slope * theta_var + THETA_VARIANCE_FLOOR


def stationary_measurement(
    model: EkfModel, x: np.ndarray, pattern_angle: np.ndarray | float
) -> tuple[np.ndarray, np.ndarray]:
    """The prediction h and Jacobian H of a stationary row's indicated angle, vectorised (module notes).

    Parameters
    ----------
    model : EkfModel
        The filter's model (with ``held_angle``).
    x : ndarray, shape (n,) or (N, n)
        State(s), SI.
    pattern_angle : float or ndarray, shape (N,)
        Measured pattern angle(s), rad.

    Returns
    -------
    h : ndarray, shape () or (N,)
        rad.
    H : ndarray, shape (n,) or (N, n)
    """
    from cvgnav.ekf_measure import measurement

    h, H = measurement(model, x, pattern_angle=pattern_angle, table_angle=0.0)
    ih = model.index("held_angle")
    H[..., ih] = 1.0
    return h + np.asarray(x, float)[..., ih], H


class ExtraMeasurements:
    """The extra measurements of the python reference paths: gate runs, the held angle's reset, updates.

    Parameters
    ----------
    model : EkfModel
        The filter's model.
    state : FilterState
        Where the run starts (its gated runs and ``stationary_previous``).

    Attributes
    ----------
    runs : list of float
        Gated runs of :data:`EXTRA_MEASUREMENTS`.
    previous : float
        1.0 when the last row was stationary.
    gain : ndarray or None
        The Kalman gain of the last update (n,).
    """

    def __init__(self, model: EkfModel, state: FilterState) -> None:
        self.model = model
        self.runs = [state.amplitude_gate_run, state.quadrature_gate_run, state.stationary_gate_run]
        self.previous = float(state.stationary_previous)
        self.gain = None
        self._held = model.index("held_angle")
        self._present = (model.index("mean_decay") >= 0, model.index("frequency_mismatch_cos") >= 0, self._held >= 0)

    def starts_segment(self, flag: float) -> bool:
        """Whether this row starts a stationary segment the model tracks (and remember the row).

        Parameters
        ----------
        flag : float
            The row's ``stationary`` value (1: stationary).

        Returns
        -------
        bool
        """
        still = flag == 1.0
        reset = still and self._held >= 0 and self.previous != 1.0
        self.previous = 1.0 if still else 0.0
        return bool(reset)

    def forget_held_angle(self, x: np.ndarray, P: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """X and P with the held angle reset to its diffuse prior (fresh arrays).

        Parameters
        ----------
        x : ndarray, shape (n,)
            State.
        P : ndarray, shape (n, n)
            Covariance.

        Returns
        -------
        x, P : ndarray
        """
        x, P, h = x.copy(), P.copy(), self._held
        x[h] = 0.0
        P[h, :] = 0.0
        P[:, h] = 0.0
        P[h, h] = self.model.kernel_constants().held_angle_variance
        return x, P

    def uses(self, which: int, value: float) -> bool:
        """Whether the model takes measurement ``which`` with this row's value.

        Parameters
        ----------
        which : int
            Index in :data:`EXTRA_MEASUREMENTS`.
        value : float
            The row's effort (NaN: not logged) or stationary flag.

        Returns
        -------
        bool
        """
        if not self._present[which]:
            return False
        return bool(value == 1.0) if which == 2 else bool(np.isfinite(value))

    def measure(
        self, which: int, x: np.ndarray, theta: float, temperature: float = 0.0, P: np.ndarray | None = None
    ) -> tuple[float, np.ndarray, float]:
        """h(x), H (n,) and R of measurement ``which`` at state ``x`` (covariance ``P``) and pattern angle ``theta``.

        Parameters
        ----------
        which : int
            Index in :data:`EXTRA_MEASUREMENTS`.
        x : ndarray, shape (n,)
            State.
        theta : float
            Measured pattern angle, rad.
        temperature : float
            The row's Delta T, K (:mod:`cvgnav.ekf_temperature`).
        P : ndarray, shape (n, n), optional
            The state's covariance: an effort's R then holds its slope's
            uncertainty G P G^T sigma_theta^2 (:func:`cvgnav.ekf_efforts.slope_gradient`),
            as the compiled kernel's does; None: without it.

        Returns
        -------
        h : float
        H : ndarray, shape (n,)
        R : float
        """
        if which == 2:
            h, H = stationary_measurement(self.model, x, theta)
            return float(h), H, self.model.readout_noise**2
        ix = self.model.state_index()
        warm = which == 0 and ix.damping_mismatch_temperature_cos >= 0
        xe = np.empty_like(x) if warm else x
        if warm:
            effective_state(x, float(temperature), ix, xe, True)
        h, H, _, R = effort_measurement(self.model, xe, theta, EXTRA_MEASUREMENTS[which])
        if warm:
            temperature_jacobian(H, float(temperature), ix, True)
        if P is not None:  # the slope's own uncertainty (cvgnav.ekf_efforts notes)
            G = np.empty(x.shape[0])
            slope_gradient(which, float(theta), float(temperature), ix, G)
            R = R + float(G @ P @ G) * (self.model.bryan_factor * self.model.readout_noise) ** 2
        return float(h), H, float(R)

    def update(
        self, which: int, x: np.ndarray, P: np.ndarray, z: float, theta: float, temperature: float = 0.0
    ) -> tuple[np.ndarray, np.ndarray, float, float, bool]:
        """The gated Joseph-form update of measurement ``which``, pure numpy.

        Parameters
        ----------
        which : int
            Index in :data:`EXTRA_MEASUREMENTS`.
        x, P : ndarray, shapes (n,) and (n, n)
            Prior.
        z : float
            The effort (1/s, rad/s), or the indicated angle of a stationary row (rad).
        theta : float
            Measured pattern angle, rad.
        temperature : float
            The row's Delta T, K.

        Returns
        -------
        x, P : ndarray
            Posterior (the prior when gated).
        y, S : float
            Innovation and its variance; NaN when gated.
        gated : bool
        """
        h, H, R = self.measure(which, x, theta, temperature, P=P)
        y, S = float(z - h), float(H @ P @ H + R)
        gated, self.runs[which] = innovation_gate(
            y, S, self.model.gate_threshold, self.runs[which], self.model.gate_max_consecutive
        )
        if gated:
            return x, P, math.nan, math.nan, True
        K = P @ H / S
        self.gain = K
        IKH = np.eye(x.shape[0]) - np.outer(K, H)
        return x + K * y, IKH @ P @ IKH.T + R * np.outer(K, K), y, S, False
