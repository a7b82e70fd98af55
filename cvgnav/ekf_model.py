"""What the filter assumes: its knobs, its one table of states, and the model built from them.

The filter's model of the gyro (not the simulator's truth, :mod:`cvgnav.params`)
is an augmented state of the indicated-angle error and the periodic-bias
parameters, every one of them described once, in :data:`STATES`. The model's
state names, the compiled kernel's indices (:meth:`EkfModel.state_index`), the
output columns (:meth:`cvgnav.ekf.EkfCorrection.to_frame`), the calibration
files (:mod:`cvgnav.calibration`) and the truth mapping
(:func:`cvgnav.consistency.true_states`) all read that table.

State (1-D array, SI units, in table order; optional rows only when switched on)
--------------------------------------------------------------------------------
=========================  =====  ===========================================
name                       unit   meaning
=========================  =====  ===========================================
``angle_error``            rad    e = alpha_g,clean - alpha: indicated minus
                                  true case angle, readout noise excluded
                                  (includes the table offset)
``damping_mismatch_cos``   1/s    c = Delta(1/tau) cos 2 theta_tau
``damping_mismatch_sin``   1/s    s = Delta(1/tau) sin 2 theta_tau
``drift``                  rad/s  D, constant drift of the indicated angle
``harmonic4_cos/sin``      1/s    c4, s4 of an optional 4-theta term
``bryan_factor_error``     1      optional epsilon: the pattern angle is
                                  theta_0 + (1 + epsilon)(theta_in - theta_0)
=========================  =====  ===========================================

(c, s) are the Cartesian components of the damping-mismatch phasor: unlike an
amplitude and a phase they are linear in the model and well defined at zero
amplitude, so a resonator without mismatch gives no singular Jacobian and no
NaN. Delta(1/tau) = |(c, s)| and theta_tau = atan2(s, c) / 2 are reported
(:func:`damping_mismatch_estimate`).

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
from cvgnav.errors import InputError
from cvgnav.units import DEG, DEG_PER_H, DEG_PER_H_PER_RT_H, DEG_PER_RT_H, PER_S_PER_RT_H

__all__ = [
    "EkfSettings",
    "StateSpec",
    "STATES",
    "ANGLE_ERROR_INDEX",
    "StateIndex",
    "KernelConstants",
    "active_states",
    "EkfModel",
    "wrap_phasor",
    "damping_mismatch_estimate",
]


# --- the knobs -------------------------------------------------------------------------------
@dataclass(frozen=True)
class EkfSettings:
    """Tuning knobs of the filter, in user units (deg, deg/h, 1/s, s).

    Parameters
    ----------
    readout_noise_deg : float or None
        White noise of the indicated angle, deg (1 sigma per sample). None:
        estimated from the log (robust second differences,
        :func:`cvgnav.ekf.estimate_readout_noise`).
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
    lock_in_window_s : float
        Block length of the gyro-rate average of the lock-in flag, s.
    lock_in_margin : float
        A sample is flagged when |block gyro rate| < margin * Delta_hat / (2k).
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
    lock_in_window_s: float = 0.5
    lock_in_margin: float = 1.0

    def __post_init__(self):
        for name, value in asdict(self).items():
            if isinstance(value, bool) or value is None:
                continue
            if not isinstance(value, (int, float)) or not math.isfinite(value) or value < 0:
                raise InputError(f"EKF setting {name} must be a finite number >= 0, got {value!r}")
        if self.readout_noise_deg is not None and not self.readout_noise_deg > 0:
            raise InputError(f"EKF setting readout_noise_deg must be positive, got {self.readout_noise_deg}")
        for name in (
            "angle_prior_sigma_deg",
            "damping_mismatch_prior_sigma_per_s",
            "drift_prior_sigma_deg_per_h",
            "lock_in_window_s",
        ):
            if not getattr(self, name) > 0:
                raise InputError(f"EKF setting {name} must be positive, got {getattr(self, name)}")

    @classmethod
    def from_pairs(cls, pairs: Iterable[str]) -> EkfSettings:
        """Settings from ``KEY=VALUE`` strings (the command line's ``--ekf``), user units.

        Parameters
        ----------
        pairs : iterable of str
            ``"KEY=VALUE"``; booleans take true/false (or 1/0, yes/no), every
            other knob a number.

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


# --- the state table ---------------------------------------------------------------------------
@dataclass(frozen=True)
class StateSpec:
    """One state of the filter: a row of :data:`STATES`.

    Attributes
    ----------
    name : str
        The state's name (``EkfModel.state_names``, calibration files).
    unit : str
        Its SI unit, as written in calibration files.
    suffix : str
        Output-unit suffix of its columns: the estimate is in column
        ``name + suffix``, its 1 sigma in ``name + "_sigma" + suffix``.
    scale : float
        SI value of one output unit (column value = SI value / scale).
    prior_setting : str
        The :class:`EkfSettings` knob that gives its prior 1 sigma.
    prior_scale : float
        SI value of one unit of that knob.
    walk_setting : str or None
        The knob that gives the root PSD of its random walk; None: a constant.
    walk_scale : float
        SI value of one unit of that knob (PSD = (knob * walk_scale)^2).
    option : str or None
        The boolean knob that switches the state on; None: always present.
    parameter : bool
        A gyro parameter (carried by a calibration), unlike the per-log angle error.
    prior_floor : float
        Prior 1 sigma used when the knob is 0, SI (keeps P positive definite).
    """

    name: str
    unit: str
    suffix: str
    scale: float
    prior_setting: str
    prior_scale: float
    walk_setting: str | None
    walk_scale: float
    option: str | None
    parameter: bool
    prior_floor: float = 0.0

    @property
    def column(self) -> str:
        """Output column of the estimate."""
        return self.name + self.suffix

    @property
    def sigma_column(self) -> str:
        """Output column of its 1 sigma."""
        return self.name + "_sigma" + self.suffix

    def enabled(self, settings: EkfSettings) -> bool:
        """Whether this state is in the filter.

        Parameters
        ----------
        settings : EkfSettings
            Read: the state's :attr:`option` knob, if it has one.

        Returns
        -------
        bool
        """
        return self.option is None or bool(getattr(settings, self.option))

    def prior_sigma(self, settings: EkfSettings) -> float:
        """Prior 1 sigma of this state at the first sample, SI (:attr:`prior_floor` for a zero knob).

        Parameters
        ----------
        settings : EkfSettings
            Read: the :attr:`prior_setting` knob, in its user unit.

        Returns
        -------
        float
        """
        sigma = getattr(settings, self.prior_setting) * self.prior_scale
        return float(sigma) if sigma > 0 else self.prior_floor

    def walk_psd(self, settings: EkfSettings) -> float:
        """PSD of the white-noise rate of this state, (SI unit)^2/s; 0 for a constant.

        Parameters
        ----------
        settings : EkfSettings
            Read: the :attr:`walk_setting` knob (a root PSD in user units).

        Returns
        -------
        float
        """
        if self.walk_setting is None:
            return 0.0
        return float((getattr(settings, self.walk_setting) * self.walk_scale) ** 2)


_CS_PRIOR = "damping_mismatch_prior_sigma_per_s"
_CS_WALK = "damping_mismatch_walk_per_s_per_rt_h"

STATES: tuple[StateSpec, ...] = (
    StateSpec("angle_error", "rad", "_deg", DEG, "angle_prior_sigma_deg", DEG,
              "angle_random_walk_deg_per_rt_h", DEG_PER_RT_H, None, False),
    StateSpec("damping_mismatch_cos", "1/s", "_per_s", 1.0, _CS_PRIOR, 1.0, _CS_WALK, PER_S_PER_RT_H, None, True),
    StateSpec("damping_mismatch_sin", "1/s", "_per_s", 1.0, _CS_PRIOR, 1.0, _CS_WALK, PER_S_PER_RT_H, None, True),
    StateSpec("drift", "rad/s", "_deg_per_h", DEG_PER_H, "drift_prior_sigma_deg_per_h", DEG_PER_H,
              "drift_walk_deg_per_h_per_rt_h", DEG_PER_H_PER_RT_H, None, True),
    StateSpec("harmonic4_cos", "1/s", "_per_s", 1.0, _CS_PRIOR, 1.0, _CS_WALK, PER_S_PER_RT_H, "harmonic4", True),
    StateSpec("harmonic4_sin", "1/s", "_per_s", 1.0, _CS_PRIOR, 1.0, _CS_WALK, PER_S_PER_RT_H, "harmonic4", True),
    StateSpec("bryan_factor_error", "1", "", 1.0, "bryan_factor_error_prior_sigma", 1.0,
              None, 1.0, "estimate_bryan_factor_error", True, prior_floor=1e-12),
)  # fmt: skip
"""The filter's states, in order: the one place the layout is written (module table)."""

_NAMES = tuple(spec.name for spec in STATES)
# the always-present states come first, so their positions do not depend on the options
# (tests/test_ekf_model.py checks it)

ANGLE_ERROR_INDEX = _NAMES.index("angle_error")
"""Position of the angle error (the measured state) in every layout."""

StateIndex = namedtuple("StateIndex", _NAMES)
StateIndex.__doc__ = """Position of each state of :data:`STATES` in a model's state vector, -1 when absent.

The compiled kernel addresses the state through these named fields
(``ix.drift``), never through literal positions.
"""

KernelConstants = namedtuple(
    "KernelConstants",
    ("bryan_factor", "measurement_variance", "theta_noise", "theta_origin", "lock_in_window", "lock_in_margin"),
)
KernelConstants.__doc__ = """The scalar model constants the compiled kernel reads, by name.

Built by :meth:`EkfModel.kernel_constants`:

bryan_factor k; measurement_variance R (rad^2); theta_noise sigma_theta = k sigma_r (rad);
theta_origin (rad); lock_in_window (s); lock_in_margin (1).
"""


def active_states(settings: EkfSettings) -> tuple[StateSpec, ...]:
    """The rows of :data:`STATES` that ``settings`` switch on, in order.

    Parameters
    ----------
    settings : EkfSettings
        The knobs.

    Returns
    -------
    tuple of StateSpec
    """
    return tuple(spec for spec in STATES if spec.enabled(settings))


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
            theta_noise=self.bryan_factor * self.readout_noise,
            theta_origin=self.theta_origin,
            lock_in_window=self.lock_in_window,
            lock_in_margin=self.lock_in_margin,
        )
        return StateIndex(**{name: self.index(name) for name in _NAMES}), constants, psd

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
        ``theta_tau_sigma`` (rad) and ``theta_tau_determined`` (amplitude above 2 sigma).

    Notes
    -----
    First-order propagation: J_Delta = (c, s)/Delta, J_theta = (-s, c)/(2 Delta^2).
    Below 2 sigma of amplitude theta_tau is undetermined: its sigma is then
    capped at that of a uniform angle, pi/sqrt(12).
    """
    names = list(_NAMES if names is None else names)
    ic, i_s = names.index("damping_mismatch_cos"), names.index("damping_mismatch_sin")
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
    cap = math.pi / math.sqrt(12.0)
    return {
        "damping_mismatch": amp,
        "damping_mismatch_sigma": sig_amp,
        "theta_tau": th,
        "theta_tau_sigma": min(sig_th, cap),
        "theta_tau_determined": amp > 2 * sig_amp,
    }
