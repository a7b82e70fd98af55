"""The filter's one table of states: every layout (model, kernel, outputs, calibrations) is read from it.

The filter's model of the gyro (not the simulator's truth, :mod:`cvgnav.params`)
is an augmented state of the indicated-angle error and the error parameters,
every one of them described once, in :data:`STATES`: its name, unit, output
columns, the knobs of :class:`cvgnav.ekf_model.EkfSettings` that give its prior
and random walk, the knob that switches it on. The model's layout
(:meth:`cvgnav.ekf_model.EkfModel.state_names`), the compiled kernel's indices
(:class:`StateIndex`), the output columns, the calibration files and the truth
mapping all read it.

State (1-D array, SI units, in table order; optional rows only when switched on)
--------------------------------------------------------------------------------
=========================  =====  ===========================================
name                       unit   meaning
=========================  =====  ===========================================
``angle_error``            rad    e = alpha_g,clean - alpha: indicated minus
                                  true case angle, readout noise excluded
                                  (includes the table offset); with the
                                  scale or pickoff states, what is left
                                  after s alpha and (1 + s) pi(theta)
                                  (:mod:`cvgnav.ekf_measure`)
``damping_mismatch_cos``   1/s    c = Delta(1/tau) cos 2 theta_tau
``damping_mismatch_sin``   1/s    s = Delta(1/tau) sin 2 theta_tau
``drift``                  rad/s  D, constant drift of the indicated angle
``harmonic4_cos/sin``      1/s    c4, s4 of an optional 4-theta term
``bryan_factor_error``     1      optional epsilon: the pattern angle is
                                  theta_0 + (1 + epsilon)(theta_in - theta_0)
``scale_factor_error``     1      optional s: the indicated angle is
                                  (1 + s) times the case angle, plus errors
``pickoff_error_cos/sin``  1      optional (p_c, p_s) = (delta/2)(cos 2
                                  theta_g, sin 2 theta_g): the readout's angle
                                  error, (p_c sin 2 theta - p_s cos 2 theta)/k
                                  of indicated angle (a pickoff gain
                                  asymmetry delta along theta_g)
``mean_decay``             1/s    d = 2/tau, the mean energy-decay rate the
                                  amplitude loop cancels (with the log's
                                  amplitude effort, :mod:`cvgnav.ekf_efforts`)
``mean_decay_rate``        1/s^2  d's rate of change (d is its integral: a
                                  temperature ramp is followed without lag)
``damping_mismatch_rate_   1/s^2  (c, s)'s rates of change (with the amplitude
cos/sin``                         effort: (c, s) integrate them, so a ramp
                                  is followed by the rates and (c, s)'s own
                                  walk, which D cannot tell apart, stays small)
``effort_offset_cos/sin``  1/s    optional (delta_c, delta_s): the amplitude
                                  effort's phasor less the drift's, g (c, s)
                                  for an actuator gain error g (the efforts
                                  are logged as (1 + g) times what they cancel)
``frequency_mismatch_cos`` rad/s  c_w = Delta omega cos 2 theta_omega (with
``frequency_mismatch_sin`` rad/s  the quadrature effort); s_w likewise
``damping_mismatch_        1/s/K  optional (c_T, s_T): the temperature
temperature_cos/sin``             coefficients of (c, s) (with the log's
                                  ``temperature_c``): the phasor of the
                                  drift and the effort is (c + c_T dT,
                                  s + s_T dT), dT = T - T_0
``mean_decay_temperature`` 1/s/K  optional d_T: d + d_T dT is the mean
                                  decay (with the amplitude effort too)
``held_angle``             rad    the case angle of the current stationary
                                  segment, in indicated units (with the
                                  ``stationary`` column): reset at each
                                  segment's first row
=========================  =====  ===========================================

The rows whose :attr:`StateSpec.automatic` is set are switched on by the
log's columns (their knob None, the default: on when the log carries the
column), not by the model selection (:mod:`cvgnav.model_selection`).

(c, s) are the Cartesian components of the damping-mismatch phasor: unlike an
amplitude and a phase they are linear in the model and well defined at zero
amplitude, so a resonator without mismatch gives no singular Jacobian and no
NaN. Delta(1/tau) = |(c, s)| and theta_tau = atan2(s, c) / 2 are reported
(:func:`cvgnav.ekf_model.damping_mismatch_estimate`).
"""

from __future__ import annotations

import math
from collections import namedtuple
from dataclasses import dataclass
from typing import TYPE_CHECKING

from cvgnav.units import DEG, DEG_PER_H, DEG_PER_H_PER_RT_H, DEG_PER_RT_H, PER_S_PER_RT_H

if TYPE_CHECKING:  # pragma: no cover
    from cvgnav.ekf_model import EkfSettings

__all__ = [
    "StateSpec",
    "STATES",
    "STATE_NAMES",
    "ANGLE_ERROR_INDEX",
    "StateIndex",
    "active_states",
    "AUTOMATIC_OPTIONS",
    "MEASUREMENT_OPTIONS",
    "EXCLUSIVE_OPTIONS",
]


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
    automatic : bool
        Not a candidate of the model selection: its :attr:`option` knob is
        the user's, or (None, its default) follows the log's columns.
    requires : str or None
        A second knob that must be on too (the actuator gain error needs the
        amplitude effort).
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
    automatic: bool = False
    requires: str | None = None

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
        if self.requires is not None and not getattr(settings, self.requires):
            return False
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
_CS_RATE_PRIOR = "damping_mismatch_rate_prior_sigma_per_s2"
_CS_RATE_WALK = "damping_mismatch_rate_walk_per_s2_per_rt_h"
_PICKOFF_PRIOR = "pickoff_error_prior_sigma"
_DW_PRIOR = "frequency_mismatch_prior_sigma_hz"
_DW_WALK = "frequency_mismatch_walk_hz_per_rt_h"
_HZ = 2.0 * math.pi  # rad/s in one Hz
_TC_PRIOR = "temperature_coefficient_prior_sigma_per_s_per_c"
_TC = "temperature_coefficients"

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
    StateSpec("scale_factor_error", "1", "", 1.0, "scale_factor_error_prior_sigma", 1.0,
              "scale_factor_error_walk_per_rt_h", PER_S_PER_RT_H, "estimate_scale_factor_error", True,
              prior_floor=1e-12),
    StateSpec("pickoff_error_cos", "1", "", 1.0, _PICKOFF_PRIOR, 1.0, None, 1.0, "estimate_pickoff_error", True,
              prior_floor=1e-12),
    StateSpec("pickoff_error_sin", "1", "", 1.0, _PICKOFF_PRIOR, 1.0, None, 1.0, "estimate_pickoff_error", True,
              prior_floor=1e-12),
    StateSpec("mean_decay", "1/s", "_per_s", 1.0, "mean_decay_prior_sigma_per_s", 1.0,
              "mean_decay_walk_per_s_per_rt_h", PER_S_PER_RT_H, "amplitude_effort", True, automatic=True),
    StateSpec("mean_decay_rate", "1/s^2", "_per_s2", 1.0, "mean_decay_rate_prior_sigma_per_s2", 1.0,
              "mean_decay_rate_walk_per_s2_per_rt_h", PER_S_PER_RT_H, "amplitude_effort", True, automatic=True),
    StateSpec("damping_mismatch_rate_cos", "1/s^2", "_per_s2", 1.0, _CS_RATE_PRIOR, 1.0, _CS_RATE_WALK,
              PER_S_PER_RT_H, "amplitude_effort", True, automatic=True),
    StateSpec("damping_mismatch_rate_sin", "1/s^2", "_per_s2", 1.0, _CS_RATE_PRIOR, 1.0, _CS_RATE_WALK,
              PER_S_PER_RT_H, "amplitude_effort", True, automatic=True),
    StateSpec("effort_offset_cos", "1/s", "_per_s", 1.0, "effort_offset_prior_sigma_per_s", 1.0, None, 1.0,
              "estimate_actuator_gain_error", True, automatic=True, requires="amplitude_effort"),
    StateSpec("effort_offset_sin", "1/s", "_per_s", 1.0, "effort_offset_prior_sigma_per_s", 1.0, None, 1.0,
              "estimate_actuator_gain_error", True, automatic=True, requires="amplitude_effort"),
    StateSpec("frequency_mismatch_cos", "rad/s", "_hz", _HZ, _DW_PRIOR, _HZ, _DW_WALK, _HZ * PER_S_PER_RT_H,
              "quadrature_effort", True, automatic=True),
    StateSpec("frequency_mismatch_sin", "rad/s", "_hz", _HZ, _DW_PRIOR, _HZ, _DW_WALK, _HZ * PER_S_PER_RT_H,
              "quadrature_effort", True, automatic=True),
    StateSpec("damping_mismatch_temperature_cos", "1/s/K", "_per_s_per_c", 1.0, _TC_PRIOR, 1.0, None, 1.0, _TC, True,
              automatic=True),
    StateSpec("damping_mismatch_temperature_sin", "1/s/K", "_per_s_per_c", 1.0, _TC_PRIOR, 1.0, None, 1.0, _TC, True,
              automatic=True),
    StateSpec("mean_decay_temperature", "1/s/K", "_per_s_per_c", 1.0, "mean_decay_temperature_prior_sigma_per_s_per_c",
              1.0, None, 1.0, _TC, True, automatic=True, requires="amplitude_effort"),
    StateSpec("held_angle", "rad", "_deg", DEG, "held_angle_prior_sigma_deg", DEG, None, 1.0,
              "stationary_updates", False, automatic=True),
)  # fmt: skip
"""The filter's states, in order: the one place the layout is written (module table)."""

STATE_NAMES = tuple(spec.name for spec in STATES)
"""The names of :data:`STATES`, in order."""
# the always-present states come first, so their positions do not depend on the options
# (tests/test_ekf_model.py checks it)

ANGLE_ERROR_INDEX = STATE_NAMES.index("angle_error")
"""Position of the angle error (the measured state) in every layout."""

StateIndex = namedtuple("StateIndex", STATE_NAMES)
StateIndex.__doc__ = """Position of each state of :data:`STATES` in a model's state vector, -1 when absent.

The compiled kernel addresses the state through these named fields
(``ix.drift``), never through literal positions.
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


AUTOMATIC_OPTIONS = tuple(dict.fromkeys(spec.option for spec in STATES if spec.automatic))
"""The option knobs that the model selection leaves alone (the user's, or set by the log's columns)."""

MEASUREMENT_OPTIONS = {
    "amplitude_effort": "amplitude_effort",
    "quadrature_effort": "quadrature_effort",
    "stationary_updates": "stationary",
    "temperature_coefficients": "temperature",
}
"""The knobs that the log's columns switch on when left at None: knob -> filter input (:mod:`cvgnav.ekf_efforts`)."""

EXCLUSIVE_OPTIONS = (("estimate_pickoff_error", "estimate_bryan_factor_error"),)
"""Option knobs that cannot be on together (the filter diverges: docs/ekf.md).

With the pickoff error on, (c, s) and (p_c, p_s) are one 2-theta sinusoid
until the rate varies, so (c, s) wander along that direction; epsilon's
Jacobian is proportional to (c, s) and is then linearised about wrong
values: measured on 60 s logs with reference 0-20 s and 40-50 s, 3.9x the
noise floor and 25 % of samples inside 1 sigma at a constant rate, 1.3x on
a sine, 1.8x on steps (each alone, and with the other optional states: 1.00-1.02x).
"""
