"""The filter's knobs (:class:`EkfSettings`, user units) and the range every numeric one must lie in.

Re-exported by :mod:`cvgnav.ekf_model`, which builds the model from them.
Every knob is checked where it enters (:meth:`EkfSettings.__post_init__`):
finite and within :data:`SETTING_RANGES`, one
:class:`~cvgnav.errors.InputError` line naming the knob and its range.
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Iterable
from dataclasses import asdict, dataclass

from cvgnav.ekf_states import AUTOMATIC_OPTIONS, EXCLUSIVE_OPTIONS
from cvgnav.errors import InputError

__all__ = ["SETTING_RANGES", "EkfSettings"]


# --- the knobs -------------------------------------------------------------------------------
SETTING_RANGES: dict[str, tuple[float, float, bool]] = {
    # knob: (low, high, low excluded). The bounds keep every square, product and quantile the
    # model forms finite and its covariance positive (R = sigma_r^2 + sigma_T^2 must not
    # underflow; a prior sigma^2 over R must stay below ~1e30 for the Joseph form), and hold
    # whatever a real gyro can have with margin (cvgnav.params.FIELDS ranges).
    "readout_noise_deg": (1e-9, 90.0, False),
    "table_noise_deg": (0.0, 90.0, False),
    "angle_random_walk_deg_per_rt_h": (0.0, 1e4, False),
    "damping_mismatch_walk_per_s_per_rt_h": (0.0, 1e2, False),
    "drift_walk_deg_per_h_per_rt_h": (0.0, 1e7, False),
    "angle_prior_sigma_deg": (0.0, 1e6, True),
    "damping_mismatch_prior_sigma_per_s": (0.0, 1e3, True),
    "drift_prior_sigma_deg_per_h": (0.0, 1e9, True),
    "bryan_factor_error_prior_sigma": (0.0, 0.5, False),
    "lock_in_window_s": (0.0, 1e6, True),
    "lock_in_margin": (0.0, 1e3, False),
    "gate_probability": (0.0, 1.0, False),
    "gate_max_consecutive": (1.0, 1e9, False),
    "scale_factor_error_prior_sigma": (0.0, 0.5, False),
    "scale_factor_error_walk_per_rt_h": (0.0, 10.0, False),
    "pickoff_error_prior_sigma": (0.0, 0.5, False),
    "bridge_gap_s": (0.0, 1e6, False),
    "bridge_uncertainty": (0.0, 10.0, False),
    "effort_noise_per_s": (0.0, 1e3, False),
    "mean_decay_prior_sigma_per_s": (0.0, 1e4, True),
    "mean_decay_walk_per_s_per_rt_h": (0.0, 1e2, False),
    "mean_decay_rate_prior_sigma_per_s2": (0.0, 1e2, True),
    "mean_decay_rate_walk_per_s2_per_rt_h": (0.0, 1e2, False),
    "damping_mismatch_rate_prior_sigma_per_s2": (0.0, 1e2, True),
    "damping_mismatch_rate_walk_per_s2_per_rt_h": (0.0, 1e2, False),
    "effort_offset_prior_sigma_per_s": (0.0, 1e3, True),
    "frequency_mismatch_prior_sigma_hz": (0.0, 1e4, True),
    "frequency_mismatch_walk_hz_per_rt_h": (0.0, 1e2, False),
    "held_angle_prior_sigma_deg": (0.0, 1e6, True),
    "temperature_coefficient_prior_sigma_per_s_per_c": (0.0, 1e2, True),
    "mean_decay_temperature_prior_sigma_per_s_per_c": (0.0, 1e2, True),
    "temperature_reference_c": (-273.15, 1000.0, False),
    "amplitude_effort_floor_per_s": (0.0, 1e3, False),
    "quadrature_effort_floor_rad_s": (0.0, 1e3, False),
    "effort_start_s": (-1e12, 1e12, False),
}
"""Accepted range of every numeric knob of :class:`EkfSettings`, user units: (low, high, low excluded)."""


@dataclass(frozen=True)
class EkfSettings:
    """Tuning knobs of the filter, in user units (deg, deg/h, 1/s, s).

    Parameters
    ----------
    readout_noise_deg : float or None
        White noise of the indicated angle, deg (1 sigma per sample). None:
        estimated from the log (robust second differences,
        :func:`cvgnav.noise.estimate_readout_noise`).
    table_noise_deg : float
        White noise of the table reference angle, deg.
    angle_random_walk_deg_per_rt_h : float
        Angle random walk N of the indicated angle, deg/sqrt(h).
    damping_mismatch_walk_per_s_per_rt_h : float
        Random walk of c and s (and c4, s4), (1/s)/sqrt(h): how fast the
        damping mismatch may wander (temperature).
    drift_walk_deg_per_h_per_rt_h : float
        Random walk of the drift D, deg/h/sqrt(h) (bias instability).
    angle_prior_sigma_deg : float
        Prior 1 sigma of the angle error at the first sample, deg (covers an
        arbitrary table offset).
    damping_mismatch_prior_sigma_per_s : float
        Prior 1 sigma of each of c and s (and c4, s4), 1/s.
    drift_prior_sigma_deg_per_h : float
        Prior 1 sigma of D, deg/h.
    harmonic4 : bool
        Add a 4-theta harmonic (c4, s4) to the bias model.
    estimate_bryan_factor_error : bool
        Add epsilon, the relative error of k in the pattern angle (for logs
        without ``pattern_angle_deg`` and an uncertain k). Nonlinear.
    bryan_factor_error_prior_sigma : float
        Prior 1 sigma of epsilon (dimensionless).
    model : str
        The error model: ``"auto"`` (default) chooses the optional states
        from the reference data (:mod:`cvgnav.model_selection`) unless an
        option knob above is switched on, which makes the model explicit;
        or an explicit ``"+"``-separated list of ``"base"`` and optional
        groups, such as ``"base+harmonic4"`` or ``"base+bryan_factor_error"``
        (an option knob's name without ``estimate_``).
    lock_in_window_s : float
        Block length of the gyro-rate average of the lock-in flag, s.
    lock_in_margin : float
        A sample is flagged when |block gyro rate| < margin * Delta_hat / (2k).
    gate_probability : float
        Innovation gate on the reference: a table sample whose normalised
        innovation squared y^2/S exceeds the chi2(1) quantile of this
        probability is not used (prediction only) and is flagged ``gated``.
        The default 1 - 1e-6 gates at y^2/S > 23.93 (4.9 sigma): one false
        alarm in a million consistent samples. 0 or 1: no gate.
    gate_max_consecutive : float
        After this many consecutive gated reference samples (an integer >= 1)
        the state, not the samples, is taken to be off: the gate opens, and
        the measurements are used until one passes it again (a glitch on the
        first reference sample would otherwise lock every later one out).
    estimate_scale_factor_error : bool
        Add s, the relative scale error of the indicated angle
        (alpha_g = (1 + s) alpha + ...), measured against the table angle.
    scale_factor_error_prior_sigma : float
        Prior 1 sigma of s (dimensionless).
    scale_factor_error_walk_per_rt_h : float
        Random walk of s, 1/sqrt(h); 0: a constant.
    estimate_pickoff_error : bool
        Add (p_c, p_s) = (delta/2)(cos 2 theta_g, sin 2 theta_g), the readout's
        angle error of a pickoff gain asymmetry delta along theta_g (not
        integrated: the indicated angle carries (p_c sin 2 theta - p_s cos 2 theta)/k).
    pickoff_error_prior_sigma : float
        Prior 1 sigma of p_c and p_s (dimensionless, delta/2).
    bridge_gap_s : float
        A step longer than this (s) is a dropout: it is bridged along a path
        through the rates at both edges, with process noise for what stays
        unknown (:mod:`cvgnav.ekf_bridge`). 0: never.
    bridge_uncertainty : float
        The part of the periodic drift's amplitude times the gap that a
        bridge leaves unknown, 1 sigma (plus the part of the rate change
        across the gap, module notes); dimensionless.
    amplitude_effort : bool or None
        Use the logged amplitude-loop effort ``amplitude_control_per_s`` as a
        measurement of (c, s) and the mean decay 2/tau (state ``mean_decay``,
        :mod:`cvgnav.ekf_efforts`). None (default): when the log carries it.
    quadrature_effort : bool or None
        Use the logged quadrature-loop effort ``quadrature_control_per_s``
        (states ``frequency_mismatch_cos/sin``). None: when the log carries it.
    stationary_updates : bool or None
        Use the rows marked ``stationary`` as relative angle references (state
        ``held_angle``). None: when the log marks any row stationary.
    estimate_actuator_gain_error : bool
        Let the amplitude effort's phasor differ from the drift's by (delta_c,
        delta_s) = g (c, s) (states ``effort_offset_cos/sin``; g, the actuator
        gain error the efforts are scaled by, is reported): linear, so the
        EKF keeps the scale that only a reference shows unknown without one.
    effort_noise_per_s : float or None
        White noise of each logged effort, 1 sigma per sample (1/s for the
        amplitude effort, rad/s for the quadrature one). None: estimated from
        each effort column (:func:`cvgnav.noise.estimate_readout_noise` on it).
    mean_decay_prior_sigma_per_s : float
        Prior 1 sigma of the mean decay d = 2/tau about 0, 1/s (diffuse).
    mean_decay_walk_per_s_per_rt_h : float
        Random walk of d, (1/s)/sqrt(h), besides its rate.
    mean_decay_rate_prior_sigma_per_s2 : float
        Prior 1 sigma of d's rate of change (state ``mean_decay_rate``), 1/s^2.
    mean_decay_rate_walk_per_s2_per_rt_h : float
        Random walk of that rate, (1/s^2)/sqrt(h) (a temperature that changes its slope).
    damping_mismatch_rate_prior_sigma_per_s2 : float
        Prior 1 sigma of each of (c, s)'s rates of change (states
        ``damping_mismatch_rate_cos/sin``, with the amplitude effort), 1/s^2.
    damping_mismatch_rate_walk_per_s2_per_rt_h : float
        Random walk of those rates, (1/s^2)/sqrt(h): (c, s) integrate them, so
        a temperature ramp is followed by the rates, not by (c, s)'s own walk.
    effort_offset_prior_sigma_per_s : float
        Prior 1 sigma of each of (delta_c, delta_s), 1/s (g times a damping
        mismatch: 0.005 covers g = 0.05 on Delta(1/tau) = 0.1 1/s).
    frequency_mismatch_prior_sigma_hz : float
        Prior 1 sigma of each of (c_w, s_w) / 2 pi, Hz.
    frequency_mismatch_walk_hz_per_rt_h : float
        Random walk of (c_w, s_w) / 2 pi, Hz/sqrt(h).
    held_angle_prior_sigma_deg : float
        The held angle's 1 sigma at the first row of each stationary segment, deg (diffuse).
    walks_from_efforts : bool
        Raise the walks of (c, s), d and (c_w, s_w) to what the logged efforts
        show (:func:`cvgnav.ekf_inputs.walks_from_efforts`: a temperature drift).
    temperature_coefficients : bool or None
        Add the temperature coefficients of the damping-mismatch phasor (c, s)
        and of the mean decay, with the log's ``temperature_c`` as an input.
        None (default): when the log carries ``temperature_c``
        (:mod:`cvgnav.ekf_temperature`: states ``damping_mismatch_temperature_cos/sin``
        and, with the amplitude effort, ``mean_decay_temperature``).
    temperature_coefficient_prior_sigma_per_s_per_c : float
        Prior 1 sigma of each of (c_T, s_T), 1/s per degC (or K): 1e-3 is 7 % of
        the seed gyro's Delta(1/tau) per degree.
    mean_decay_temperature_prior_sigma_per_s_per_c : float
        Prior 1 sigma of d_T, the mean decay's coefficient, 1/s per degC.
    temperature_reference_c : float or None
        T_0, the temperature at which (c, s) and d hold, degC (only differences
        are used). None: the log's first logged temperature
        (:func:`cvgnav.ekf_inputs.resolve_measurements`); a calibration sets its own.
    amplitude_effort_floor_per_s, quadrature_effort_floor_rad_s : float or None
        The efforts' noise floor beyond their white noise, 1 sigma (1/s, rad/s):
        their resolution and the model's error (:mod:`cvgnav.ekf_effort_floor`).
        None: measured from the log (covariance matching of short block fits).
    effort_start_s : float or None
        Log time (s) from which the efforts are used: before it the loops are
        settling. None: from the log (:mod:`cvgnav.ekf_effort_floor`; no
        transient: from the first row).
    adaptive_walks : bool
        Estimate the random-walk intensities from the innovations (maximum
        likelihood), so that the reported sigma stays honest when the
        resonator drifts more than the walks' defaults allow.
    """

    readout_noise_deg: float | None = None
    table_noise_deg: float = 0.0
    angle_random_walk_deg_per_rt_h: float = 0.01
    damping_mismatch_walk_per_s_per_rt_h: float = 1e-4
    drift_walk_deg_per_h_per_rt_h: float = 0.1
    angle_prior_sigma_deg: float = 360.0
    damping_mismatch_prior_sigma_per_s: float = 0.1
    drift_prior_sigma_deg_per_h: float = 360.0
    harmonic4: bool = False
    estimate_bryan_factor_error: bool = False
    bryan_factor_error_prior_sigma: float = 0.01
    model: str = "auto"
    lock_in_window_s: float = 0.5
    lock_in_margin: float = 1.0
    gate_probability: float = 1.0 - 1e-6
    gate_max_consecutive: float = 10.0
    estimate_scale_factor_error: bool = False
    scale_factor_error_prior_sigma: float = 0.01
    scale_factor_error_walk_per_rt_h: float = 0.0
    estimate_pickoff_error: bool = False
    pickoff_error_prior_sigma: float = 0.01
    bridge_gap_s: float = 0.25
    bridge_uncertainty: float = 0.02
    amplitude_effort: bool | None = None
    quadrature_effort: bool | None = None
    stationary_updates: bool | None = None
    estimate_actuator_gain_error: bool = False
    effort_noise_per_s: float | None = None
    mean_decay_prior_sigma_per_s: float = 10.0
    mean_decay_walk_per_s_per_rt_h: float = 1e-4
    mean_decay_rate_prior_sigma_per_s2: float = 1e-3
    mean_decay_rate_walk_per_s2_per_rt_h: float = 1e-4
    damping_mismatch_rate_prior_sigma_per_s2: float = 1e-4
    damping_mismatch_rate_walk_per_s2_per_rt_h: float = 1e-4
    effort_offset_prior_sigma_per_s: float = 0.005
    frequency_mismatch_prior_sigma_hz: float = 1.0
    frequency_mismatch_walk_hz_per_rt_h: float = 1e-4
    held_angle_prior_sigma_deg: float = 360.0
    walks_from_efforts: bool = True
    temperature_coefficients: bool | None = None
    temperature_coefficient_prior_sigma_per_s_per_c: float = 1e-3
    mean_decay_temperature_prior_sigma_per_s_per_c: float = 0.1
    temperature_reference_c: float | None = None
    amplitude_effort_floor_per_s: float | None = None
    quadrature_effort_floor_rad_s: float | None = None
    effort_start_s: float | None = None
    adaptive_walks: bool = True

    def __post_init__(self):
        if not (isinstance(self.model, str) and self.model.strip()):
            raise InputError(f"EKF setting model must be 'auto' or a list such as 'base+harmonic4', got {self.model!r}")
        for name, value in asdict(self).items():
            if value is None or name == "model":
                continue
            if name in SETTING_RANGES and isinstance(value, bool):
                raise InputError(f"EKF setting {name} must be a number, got {value!r}")
            if name not in SETTING_RANGES:
                if not isinstance(value, bool):
                    raise InputError(f"EKF setting {name} must be true or false, got {value!r}")
                continue
            low, high, open_low = SETTING_RANGES[name]
            span = f"{'(' if open_low else '['}{low:g}, {high:g}]"
            if name == "gate_max_consecutive" and not (
                isinstance(value, (int, float)) and low <= value <= high and float(value).is_integer()
            ):
                raise InputError(f"EKF setting {name} must be a whole number in {span}, got {value!r}")
            if not isinstance(value, (int, float)) or not math.isfinite(value):
                raise InputError(f"EKF setting {name} must be a finite number in {span}, got {value!r}")
            if not low <= value <= high or (open_low and value == low):
                raise InputError(f"EKF setting {name} must lie in {span}, got {value!r}")
        for first, second in EXCLUSIVE_OPTIONS:
            if getattr(self, first) and getattr(self, second):
                raise InputError(
                    f"EKF settings {first} and {second} cannot be used together: the damping drift and the "
                    "readout's angle error are told apart only where the rate varies, and epsilon, nonlinear "
                    "in the drift, then diverges (choose one; cvgnav.ekf_model.EXCLUSIVE_OPTIONS)"
                )

    @property
    def gate_threshold(self) -> float:
        """The innovation gate on y^2/S: the chi2(1) quantile of :attr:`gate_probability`; inf when off."""
        from cvgnav.distributions import chi2_ppf

        p = self.gate_probability
        return chi2_ppf(p, 1) if 0 < p < 1 else math.inf

    @classmethod
    def from_pairs(cls, pairs: Iterable[str]) -> EkfSettings:
        """Settings from ``KEY=VALUE`` strings (the command line's ``--ekf``), user units.

        Parameters
        ----------
        pairs : iterable of str
            ``"KEY=VALUE"``; booleans take true/false (or 1/0, yes/no),
            ``model`` takes ``auto`` or a list such as ``base+harmonic4``,
            every other knob a number.

        Returns
        -------
        EkfSettings
            The defaults with those knobs changed.
        """
        fields = {f.name: f for f in dataclasses.fields(cls)}
        changes = {}
        for pair in pairs:
            key, sep, text = str(pair).partition("=")
            key, text = key.strip(), text.strip()
            if not sep or key not in fields:
                raise InputError(f"--ekf {pair!r}: expected KEY=VALUE with KEY one of {', '.join(fields)}")
            if isinstance(fields[key].default, bool) or key in AUTOMATIC_OPTIONS:
                if key in AUTOMATIC_OPTIONS and text.lower() in ("auto", "none"):
                    changes[key] = None
                    continue
                if text.lower() not in ("true", "false", "1", "0", "yes", "no"):
                    raise InputError(f"--ekf {key}: expected true or false, got {text!r}")
                changes[key] = text.lower() in ("true", "1", "yes")
                continue
            if key == "model":
                changes[key] = "+".join(part.strip() for part in text.lower().split("+"))
                continue
            try:
                changes[key] = float(text)
            except ValueError:
                raise InputError(f"--ekf {key}: {text!r} is not a number") from None
        return cls(**changes)

    def replace(self, **changes: float | bool | None) -> EkfSettings:
        """A copy with some knobs changed.

        Parameters
        ----------
        **changes : float, bool or None
            Knob names and their new values (user units).

        Returns
        -------
        EkfSettings
        """
        return dataclasses.replace(self, **changes)
