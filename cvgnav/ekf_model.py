"""What the filter assumes: its knobs, its one table of states, and the model built from them.

The filter's model of the gyro (not the simulator's truth, :mod:`cvgnav.params`)
is an augmented state of the indicated-angle error and the error parameters,
every one of them described once, in the state table :data:`STATES`
(:mod:`cvgnav.ekf_states`, its rows :class:`StateSpec`; re-exported here). The
model's state names, the compiled kernel's indices (:meth:`EkfModel.state_index`),
the output columns (:meth:`cvgnav.ekf.EkfCorrection.to_frame`), the calibration
files (:mod:`cvgnav.calibration`) and the truth mapping
(:func:`cvgnav.consistency.true_states`) all read that table.

The process and measurement equations are in :mod:`cvgnav.ekf_kernel`; the
driver, the log-level correction and the corrected angle's sigma in
:mod:`cvgnav.ekf`.
"""

from __future__ import annotations

import dataclasses
import math
from collections import namedtuple
from collections.abc import Iterable, Sequence
from dataclasses import asdict, dataclass
from functools import cached_property

import numpy as np

from cvgnav import validate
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
]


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
        from scipy.stats import chi2  # deferred: scipy.stats costs ~0.9 s of start-up

        p = self.gate_probability
        return float(chi2.ppf(p, 1)) if 0 < p < 1 else math.inf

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
            if isinstance(fields[key].default, bool):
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


KernelConstants = namedtuple(
    "KernelConstants",
    (
        "bryan_factor",
        "measurement_variance",
        "readout_variance",
        "theta_noise",
        "theta_origin",
        "lock_in_window",
        "lock_in_margin",
        "gate_threshold",
        "gate_max_consecutive",
        "bridge_gap",
        "bridge_uncertainty",
    ),
)
KernelConstants.__doc__ = """The scalar model constants the compiled kernel reads, by name.

Built by :meth:`EkfModel.kernel_constants`:

bryan_factor k; measurement_variance R (rad^2); readout_variance sigma_r^2 (rad^2);
theta_noise sigma_theta = k sigma_r (rad);
theta_origin (rad); lock_in_window (s); lock_in_margin (1); gate_threshold, the
innovation gate on y^2/S (1; inf: no gate); gate_max_consecutive, the gated run
after which the gate opens (samples); bridge_gap, the step beyond which a dropout is
bridged (s; inf: never); bridge_uncertainty (1).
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

    @classmethod
    def from_settings(
        cls, settings: EkfSettings, *, bryan_factor: float, readout_noise: float, theta_origin: float = 0.0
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

        Returns
        -------
        EkfModel
        """
        k = validate.bryan_factor(bryan_factor, source="filter model")
        if not readout_noise > 0:
            raise InputError(f"readout noise must be positive, got {readout_noise}")
        states = active_states(settings)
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
        )

    @property
    def state_names(self) -> tuple[str, ...]:
        """Names of the states, in order."""
        return tuple(spec.name for spec in self.states)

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
