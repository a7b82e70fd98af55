"""What the filter assumes: its knobs, its one table of states, and the model built from them.

The filter's model of the gyro (not the simulator's truth, :mod:`cvgnav.params`):
an augmented state of the indicated-angle error and the error parameters, each
described once in the state table :data:`STATES` (:mod:`cvgnav.ekf_states`,
re-exported here), which the model, the kernel's indices, the output columns,
the calibration files and the truth mapping all read. The process and
measurement equations are in :mod:`cvgnav.ekf_kernel`; the driver in :mod:`cvgnav.ekf`.
"""

from __future__ import annotations

import math
from collections import namedtuple
from collections.abc import Sequence
from dataclasses import dataclass
from functools import cached_property

import numpy as np

from cvgnav import validate
from cvgnav.ekf_settings import SETTING_RANGES, EkfSettings
from cvgnav.ekf_states import (
    ANGLE_ERROR_INDEX,
    EXCLUSIVE_OPTIONS,
    STATE_NAMES,
    STATES,
    StateIndex,
    StateSpec,
    active_states,
)
from cvgnav.errors import InputError
from cvgnav.units import DEG

__all__ = [
    "EkfSettings",
    "SETTING_RANGES",
    "EXCLUSIVE_OPTIONS",
    "StateSpec",
    "STATES",
    "STATE_NAMES",
    "ANGLE_ERROR_INDEX",
    "StateIndex",
    "KernelConstants",
    "active_states",
    "EkfModel",
    "wrap_phasor",
    "phasor_estimate",
    "damping_mismatch_estimate",
    "pickoff_error_estimate",
    "measurement_side_summary",
    "optional_state_summary",
    "actuator_gain_estimate",
]


KernelConstants = namedtuple(
    "KernelConstants",
    "bryan_factor measurement_variance readout_variance theta_noise theta_origin lock_in_window lock_in_margin "
    "gate_threshold gate_max_consecutive bridge_gap bridge_uncertainty table_variance amplitude_effort_variance "
    "quadrature_effort_variance held_angle_variance temperature_reference effort_start",
)
KernelConstants.__doc__ = """The scalar model constants the compiled kernel reads, by name.

Built by :meth:`EkfModel.kernel_constants`: bryan_factor k; measurement_variance R (rad^2);
readout_variance sigma_r^2 (rad^2); theta_noise sigma_theta = k sigma_r (rad);
theta_origin (rad); lock_in_window (s); lock_in_margin (1); gate_threshold, the
innovation gate on y^2/S (1; inf: no gate); gate_max_consecutive, the gated run
after which the gate opens (samples); bridge_gap, the step beyond which a dropout is
bridged (s; inf: never); bridge_uncertainty (1); table_variance sigma_T^2, the reference's
variance where a row gives none of its own (rad^2); amplitude_effort_variance and
quadrature_effort_variance, the logged efforts' white-noise variances ((1/s)^2, (rad/s)^2;
NaN without the measurement); held_angle_variance, the held angle's variance at the first
row of a stationary segment (rad^2); temperature_reference T_0 (degC; NaN: none,
:mod:`cvgnav.ekf_temperature`); effort_start, the log time from which the efforts are used (s).
"""


# --- the model ---------------------------------------------------------------------------------
@dataclass(frozen=True)
class EkfModel:
    """What the filter assumes about the gyro (not the simulator's truth), SI.

    Build it with :meth:`from_settings`.

    Attributes
    ----------
    bryan_factor : float
        k assumed by the filter.
    readout_noise : float
        sigma_r, rad.
    table_noise : float
        sigma_T, rad.
    states : tuple of StateSpec
        The rows of :data:`STATES` in use, in order.
    prior_sigma : tuple of float, length n
        Prior 1 sigma of each state, SI.
    walk_psd : tuple of float, length n
        PSD of the white-noise rate of each state: rad^2/s for e, 1/s^2/s
        for c, s, c4, s4, rad^2/s^3 for D, 0 for epsilon.
    lock_in_window, lock_in_margin : float
        Lock-in flag (s; dimensionless).
    theta_origin : float
        Pattern angle about which epsilon scales, rad (the first sample's).
    gate_threshold : float
        A reference sample with y^2/S above it is gated (not used); inf: no gate.
    gate_max_consecutive : float
        The gate opens after this many consecutive gated reference samples.
    bridge_gap : float
        Steps longer than this are bridged dropouts, s (inf: never).
    bridge_uncertainty : float
        The bridge's unknown part (:class:`EkfSettings`).
    amplitude_effort_noise, quadrature_effort_noise : float
        1 sigma of the logged efforts' white noise (1/s, rad/s); NaN when not measured.
    temperature_reference : float
        T_0 of the temperature coefficients, degC (NaN without them; :mod:`cvgnav.ekf_temperature`).
    amplitude_effort_floor, quadrature_effort_floor : float
        The floors held in the efforts' noise above (:mod:`cvgnav.ekf_effort_floor`), 1/s and rad/s.
    effort_start : float
        Log time from which the efforts are used, s (-inf: all).
    """

    bryan_factor: float
    readout_noise: float
    table_noise: float
    states: tuple[StateSpec, ...]
    prior_sigma: tuple[float, ...]
    walk_psd: tuple[float, ...]
    lock_in_window: float = 0.5
    lock_in_margin: float = 1.0
    theta_origin: float = 0.0
    gate_threshold: float = math.inf
    gate_max_consecutive: float = 10.0
    bridge_gap: float = 0.25
    bridge_uncertainty: float = 0.02
    amplitude_effort_noise: float = math.nan
    quadrature_effort_noise: float = math.nan
    temperature_reference: float = math.nan
    amplitude_effort_floor: float = 0.0
    quadrature_effort_floor: float = 0.0
    effort_start: float = -math.inf

    @classmethod
    def from_settings(
        cls,
        settings: EkfSettings,
        *,
        bryan_factor: float,
        readout_noise: float,
        theta_origin: float = 0.0,
        effort_noise: tuple[float, float] | None = None,
    ) -> EkfModel:
        """The model for ``settings``, a Bryan factor and a readout noise.

        Parameters
        ----------
        settings : EkfSettings
            The knobs (its ``readout_noise_deg`` is not read: ``readout_noise`` is).
        bryan_factor : float
            k, dimensionless.
        readout_noise : float
            sigma_r, rad, > 0.
        theta_origin : float
            Pattern angle of the first sample, rad (the origin of epsilon).
        effort_noise : (float, float), optional
            1 sigma of the amplitude effort's (1/s) and the quadrature effort's
            (rad/s) white noise, as estimated from the log; default
            ``settings.effort_noise_per_s`` for both. Needed for a measured effort.

        Returns
        -------
        EkfModel
        """
        k = validate.bryan_factor(bryan_factor, source="filter model")
        if not readout_noise > 0:
            raise InputError(f"readout noise must be positive, got {readout_noise}")
        states = active_states(settings)
        names = [spec.name for spec in states]
        given = settings.effort_noise_per_s
        noise = list(effort_noise) if effort_noise is not None else [math.nan, math.nan]
        for j, (name, state) in enumerate((("amplitude", "mean_decay"), ("quadrature", "frequency_mismatch_cos"))):
            if given is not None:
                noise[j] = float(given)
            if state not in names:
                noise[j] = math.nan
            elif not (math.isfinite(noise[j]) and noise[j] >= 0):
                raise InputError(
                    f"the {name} effort's noise is unknown: give EkfSettings.effort_noise_per_s or the effort column"
                )
        floors = (settings.amplitude_effort_floor_per_s or 0.0, settings.quadrature_effort_floor_rad_s or 0.0)
        noise = [math.hypot(v, f) if f > 0 else v for v, f in zip(noise, floors, strict=True)]  # ekf_effort_floor
        reference = math.nan
        if "damping_mismatch_temperature_cos" in names:
            if settings.temperature_reference_c is None:
                raise InputError(
                    "the temperature coefficients need a reference temperature: give "
                    "EkfSettings.temperature_reference_c or the log's temperature_c"
                )
            reference = float(settings.temperature_reference_c)
        return cls(
            bryan_factor=k,
            readout_noise=float(readout_noise),
            table_noise=settings.table_noise_deg * DEG,
            states=states,
            prior_sigma=tuple(spec.prior_sigma(settings) for spec in states),
            walk_psd=tuple(spec.walk_psd(settings) for spec in states),
            lock_in_window=settings.lock_in_window_s,
            lock_in_margin=settings.lock_in_margin,
            theta_origin=float(theta_origin),
            gate_threshold=settings.gate_threshold,
            gate_max_consecutive=float(settings.gate_max_consecutive),
            bridge_gap=settings.bridge_gap_s if settings.bridge_gap_s > 0 else math.inf,
            bridge_uncertainty=settings.bridge_uncertainty,
            amplitude_effort_noise=noise[0],
            quadrature_effort_noise=noise[1],
            temperature_reference=reference,
            amplitude_effort_floor=floors[0] if math.isfinite(noise[0]) else 0.0,
            quadrature_effort_floor=floors[1] if math.isfinite(noise[1]) else 0.0,
            effort_start=-math.inf if settings.effort_start_s is None else float(settings.effort_start_s),
        )

    @property
    def state_names(self) -> tuple[str, ...]:
        """Names of the states, in order."""
        return tuple(spec.name for spec in self.states)

    @property
    def white_effort_noise(self) -> tuple[float, float]:
        """The efforts' white noise without the floors (:mod:`cvgnav.ekf_effort_floor`), 1/s and rad/s."""
        floors = (self.amplitude_effort_floor, self.quadrature_effort_floor)
        pairs = zip((self.amplitude_effort_noise, self.quadrature_effort_noise), floors, strict=True)
        return tuple(math.sqrt(max(v * v - f * f, 0.0)) if f > 0 else v for v, f in pairs)

    @property
    def dim(self) -> int:
        """Number of states n."""
        return len(self.states)

    @property
    def harmonic4(self) -> bool:
        """Whether the 4-theta harmonic is modelled."""
        return "harmonic4_cos" in self.state_names

    @property
    def bryan_factor_error(self) -> bool:
        """Whether the Bryan-factor error epsilon is estimated."""
        return "bryan_factor_error" in self.state_names

    @property
    def measurement_variance(self) -> float:
        """R = sigma_r^2 + sigma_T^2, rad^2."""
        return self.readout_noise**2 + self.table_noise**2

    def index(self, name: str) -> int:
        """Position of a state in the state vector.

        Parameters
        ----------
        name : str
            A name of :data:`STATES`.

        Returns
        -------
        int
            Its index; -1 when this model does not have it.
        """
        names = self.state_names
        return names.index(name) if name in names else -1

    @cached_property
    def _kernel_arguments(self) -> tuple[StateIndex, KernelConstants, np.ndarray]:
        # built once per model: the per-step python paths call the compiled step functions with them
        psd = np.array(self.walk_psd, dtype=float)
        psd.flags.writeable = False
        constants = KernelConstants(
            bryan_factor=self.bryan_factor,
            measurement_variance=self.measurement_variance,
            readout_variance=self.readout_noise**2,
            theta_noise=self.bryan_factor * self.readout_noise,
            theta_origin=self.theta_origin,
            lock_in_window=self.lock_in_window,
            lock_in_margin=self.lock_in_margin,
            gate_threshold=self.gate_threshold,
            gate_max_consecutive=self.gate_max_consecutive,
            bridge_gap=self.bridge_gap,
            bridge_uncertainty=self.bridge_uncertainty,
            table_variance=self.table_noise**2,
            amplitude_effort_variance=self.amplitude_effort_noise**2,
            quadrature_effort_variance=self.quadrature_effort_noise**2,
            held_angle_variance=self.prior_sigma[self.index("held_angle")] ** 2
            if self.index("held_angle") >= 0
            else 0.0,
            temperature_reference=self.temperature_reference,
            effort_start=self.effort_start,
        )
        return StateIndex(**{name: self.index(name) for name in STATE_NAMES}), constants, psd

    def state_index(self) -> StateIndex:
        """The kernel's named indices of every state (-1 for an absent one)."""
        return self._kernel_arguments[0]

    def kernel_constants(self) -> KernelConstants:
        """The scalar constants of the compiled kernel, by name."""
        return self._kernel_arguments[1]

    def process_psd(self) -> np.ndarray:
        """:attr:`walk_psd` as the kernel's (read-only) array, shape (n,)."""
        return self._kernel_arguments[2]

    def initial_covariance(self) -> np.ndarray:
        """P_0 = diag(prior_sigma^2), shape (n, n)."""
        return np.diag(np.asarray(self.prior_sigma) ** 2)

    def prior(self, x0: np.ndarray | None = None, P0: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray]:
        """A prior for this model, checked (fresh arrays).

        Parameters
        ----------
        x0 : ndarray, shape (n,), optional
            Prior state, SI; default zeros.
        P0 : ndarray, shape (n, n), optional
            Prior covariance; default :meth:`initial_covariance`.

        Returns
        -------
        x0 : ndarray, shape (n,)
        P0 : ndarray, shape (n, n)
        """
        n = self.dim
        x = np.zeros(n) if x0 is None else np.array(x0, dtype=float)
        P = self.initial_covariance() if P0 is None else np.array(P0, dtype=float)
        if x.shape != (n,) or P.shape != (n, n):
            raise InputError(f"prior must have shapes ({n},) and ({n}, {n}), got {x.shape} and {P.shape}")
        if not (np.all(np.isfinite(x)) and np.all(np.isfinite(P))):
            raise InputError("prior must be finite")
        return x, P


# --- the parameters in user terms ----------------------------------------------------------------
def wrap_phasor(c: float, s: float) -> tuple[float, float]:
    """Amplitude and axis of a 2-theta phasor (c, s) = A (cos 2 phi, sin 2 phi).

    Parameters
    ----------
    c, s : float
        Cartesian components (1/s for the damping mismatch).

    Returns
    -------
    amplitude : float
        A = |(c, s)| >= 0.
    axis : float
        phi = atan2(s, c) / 2 in [-pi/2, pi/2), rad.
    """
    amp = math.hypot(c, s)
    axis = 0.5 * math.atan2(s, c)
    if axis >= 0.5 * math.pi:
        axis -= math.pi
    return amp, axis


def phasor_estimate(
    x: np.ndarray, P: np.ndarray, names: Sequence[str] | None, cos_name: str, sin_name: str
) -> tuple[float, float, float, float]:
    """Amplitude and axis of a 2-theta phasor state pair, with their 1 sigma.

    Parameters
    ----------
    x : ndarray, shape (m,)
        A state or parameter vector holding the pair (SI).
    P : ndarray, shape (m, m)
        Its covariance.
    names : sequence of str or None
        The names of the entries of ``x``; None: the filter's layout (:data:`STATES` order).
    cos_name, sin_name : str
        The names of the pair (A cos 2 phi, A sin 2 phi).

    Returns
    -------
    amplitude, amplitude_sigma, axis, axis_sigma : float
        A >= 0 and phi in [-pi/2, pi/2) (rad).

    Notes
    -----
    First-order propagation: J_A = (c, s)/A, J_phi = (-s, c)/(2 A^2). Below 2
    sigma of amplitude the axis is undetermined: its sigma is then capped at
    that of a uniform angle, pi/sqrt(12).
    """
    names = list(STATE_NAMES if names is None else names)
    ic, i_s = names.index(cos_name), names.index(sin_name)
    c, s = float(x[ic]), float(x[i_s])
    Pcs = np.asarray(P)[np.ix_([ic, i_s], [ic, i_s])]
    amp, th = wrap_phasor(c, s)
    if amp > 0:
        j_amp = np.array([c, s]) / amp
        j_th = np.array([-s, c]) / (2 * amp * amp)
        sig_amp = math.sqrt(max(float(j_amp @ Pcs @ j_amp), 0.0))
        sig_th = math.sqrt(max(float(j_th @ Pcs @ j_th), 0.0))
    else:
        sig_amp = math.sqrt(max(float(np.max(np.linalg.eigvalsh(Pcs))), 0.0))
        sig_th = math.inf
    return amp, sig_amp, th, min(sig_th, math.pi / math.sqrt(12.0))


def damping_mismatch_estimate(x: np.ndarray, P: np.ndarray, names: Sequence[str] | None = None) -> dict:
    """Delta(1/tau) >= 0 (1/s) and theta_tau in [-pi/2, pi/2) (rad) with 1 sigma, from (c, s).

    Parameters
    ----------
    x : ndarray, shape (m,)
        A state or parameter vector holding c and s (SI).
    P : ndarray, shape (m, m)
        Its covariance.
    names : sequence of str, optional
        The names of the entries of ``x``; default the filter's layout (:data:`STATES` order).

    Returns
    -------
    dict
        ``damping_mismatch``, ``damping_mismatch_sigma`` (1/s), ``theta_tau``,
        ``theta_tau_sigma`` (rad) and ``theta_tau_determined`` (amplitude
        above 2 sigma; :func:`phasor_estimate`).
    """
    amp, sig_amp, th, sig_th = phasor_estimate(x, P, names, "damping_mismatch_cos", "damping_mismatch_sin")
    return {
        "damping_mismatch": amp,
        "damping_mismatch_sigma": sig_amp,
        "theta_tau": th,
        "theta_tau_sigma": sig_th,
        "theta_tau_determined": amp > 2 * sig_amp,
    }


def pickoff_error_estimate(x: np.ndarray, P: np.ndarray, names: Sequence[str] | None = None) -> dict:
    """The pickoff gain asymmetry delta = 2 |(p_c, p_s)| and its axis theta_g (rad), with 1 sigma.

    Parameters
    ----------
    x : ndarray, shape (m,)
        A state vector holding ``pickoff_error_cos`` and ``pickoff_error_sin``.
    P : ndarray, shape (m, m)
        Its covariance.
    names : sequence of str, optional
        The names of the entries of ``x``; default the filter's layout.

    Returns
    -------
    dict
        ``pickoff_gain_asymmetry``, ``pickoff_gain_asymmetry_sigma``
        (dimensionless), ``theta_pickoff``, ``theta_pickoff_sigma`` (rad, in
        [-pi/2, pi/2)), as :attr:`cvgnav.params.GyroParameters.pickoff_gain_asymmetry`
        and ``theta_pickoff`` describe the simulator's.
    """
    amp, sig_amp, th, sig_th = phasor_estimate(x, P, names, "pickoff_error_cos", "pickoff_error_sin")
    return {
        "pickoff_gain_asymmetry": 2.0 * amp,
        "pickoff_gain_asymmetry_sigma": 2.0 * sig_amp,
        "theta_pickoff": th,
        "theta_pickoff_sigma": sig_th,
    }


def measurement_side_summary(model: EkfModel, x: np.ndarray, P: np.ndarray) -> dict:
    """Summary keys of the scale-factor and pickoff errors, for the models that estimate them.

    Parameters
    ----------
    model : EkfModel
        The filter's model.
    x : ndarray, shape (n,)
        State estimate (the last posterior), SI.
    P : ndarray, shape (n, n)
        Its covariance.

    Returns
    -------
    dict
        ``scale_factor_error`` and ``scale_factor_error_sigma`` (dimensionless);
        ``pickoff_gain_asymmetry`` and its sigma (dimensionless),
        ``theta_pickoff_deg`` and ``theta_pickoff_sigma_deg``; only the keys of
        the states the model has.
    """
    out = {}
    i = model.index("scale_factor_error")
    if i >= 0:
        out["scale_factor_error"] = float(x[i])
        out["scale_factor_error_sigma"] = math.sqrt(max(float(P[i, i]), 0.0))
    if model.index("pickoff_error_cos") >= 0:
        pick = pickoff_error_estimate(x, P, model.state_names)
        out["pickoff_gain_asymmetry"] = pick["pickoff_gain_asymmetry"]
        out["pickoff_gain_asymmetry_sigma"] = pick["pickoff_gain_asymmetry_sigma"]
        out["theta_pickoff_deg"] = pick["theta_pickoff"] / DEG
        out["theta_pickoff_sigma_deg"] = pick["theta_pickoff_sigma"] / DEG
    return out


def optional_state_summary(model: EkfModel, x: np.ndarray, P: np.ndarray) -> dict:
    """Summary keys of the optional states a model has (DESIGN 5.2 units).

    Parameters
    ----------
    model : EkfModel
        The filter's model.
    x : ndarray, shape (n,)
        State estimate (the last posterior), SI.
    P : ndarray, shape (n, n)
        Its covariance.

    Returns
    -------
    dict
        ``harmonic4_per_s``; ``bryan_factor_error`` and its sigma;
        :func:`measurement_side_summary`'s keys; with the quadrature effort
        ``frequency_mismatch_hz`` (Delta f = |(c_w, s_w)| / 2 pi) and
        ``theta_omega_deg`` with their sigma (:func:`phasor_estimate`); with the
        amplitude effort ``mean_decay_per_s`` (2/tau) and its sigma and the
        efforts' noise (``amplitude_effort_noise_per_s``,
        ``quadrature_effort_noise_rad_s``); ``actuator_gain_error`` and its sigma
        (:func:`actuator_gain_estimate`; d and Delta f are then divided by 1 + g); with
        the temperature coefficients ``temperature_reference_c`` (T_0, at which the
        damping keys hold) and :func:`cvgnav.ekf_temperature.coefficient_summary`'s keys.
    """
    out = {}

    def scalar(name, key):
        i = model.index(name)
        if i >= 0:
            out[key] = float(x[i])
            out[key + "_sigma"] = math.sqrt(max(float(P[i, i]), 0.0))

    if model.harmonic4:
        out["harmonic4_per_s"] = wrap_phasor(
            float(x[model.index("harmonic4_cos")]), float(x[model.index("harmonic4_sin")])
        )[0]
    scalar("bryan_factor_error", "bryan_factor_error")
    out.update(measurement_side_summary(model, x, P))
    gain, gain_sigma = actuator_gain_estimate(model, x, P)
    if model.index("effort_offset_cos") >= 0:
        out["actuator_gain_error"], out["actuator_gain_error_sigma"] = gain, gain_sigma
    if model.index("frequency_mismatch_cos") >= 0:
        amp, sig_amp, axis, sig_axis = phasor_estimate(
            x, P, model.state_names, "frequency_mismatch_cos", "frequency_mismatch_sin"
        )
        out["frequency_mismatch_hz"] = amp / (2.0 * math.pi) / (1.0 + gain)
        out["frequency_mismatch_sigma_hz"] = sig_amp / (2.0 * math.pi) / (1.0 + gain)
        out["theta_omega_deg"] = axis / DEG
        out["theta_omega_sigma_deg"] = sig_axis / DEG
        out["quadrature_effort_noise_rad_s"] = model.quadrature_effort_noise
    if model.index("damping_mismatch_temperature_cos") >= 0:
        from cvgnav.ekf_temperature import coefficient_summary  # it builds on this module

        out["temperature_reference_c"] = model.temperature_reference
        out.update(coefficient_summary(model.state_names, x, P, gain))
    if model.index("mean_decay") >= 0:
        i = model.index("mean_decay")
        out["mean_decay_per_s"] = float(x[i]) / (1.0 + gain)
        out["mean_decay_sigma_per_s"] = math.sqrt(max(float(P[i, i]), 0.0)) / (1.0 + gain)
        out["amplitude_effort_noise_per_s"] = model.amplitude_effort_noise
    return out


def actuator_gain_estimate(model: EkfModel, x: np.ndarray, P: np.ndarray) -> tuple[float, float]:
    """The actuator gain error g = (delta . (c, s)) / |(c, s)|^2 and its 1 sigma; (0, 0) without the offset states.

    Parameters
    ----------
    model : EkfModel
        The filter's model.
    x : ndarray, shape (n,)
        State estimate, SI.
    P : ndarray, shape (n, n)
        Its covariance.

    Returns
    -------
    g, sigma : float
        First-order propagation through J = [(delta - 2 g (c, s)) / A^2, (c, s) / A^2]
        over (c, s, delta_c, delta_s), A = |(c, s)| (:mod:`cvgnav.ekf_efforts`).
    """
    if model.index("effort_offset_cos") < 0:
        return 0.0, 0.0
    idx = [
        model.index(n)
        for n in ("damping_mismatch_cos", "damping_mismatch_sin", "effort_offset_cos", "effort_offset_sin")
    ]
    c, s, dc, ds = (float(x[i]) for i in idx)
    a2 = c * c + s * s
    if not a2 > 0:
        return 0.0, math.inf
    g = (dc * c + ds * s) / a2
    J = np.array([dc - 2.0 * g * c, ds - 2.0 * g * s, c, s]) / a2
    return g, math.sqrt(max(float(J @ np.asarray(P)[np.ix_(idx, idx)] @ J), 0.0))
