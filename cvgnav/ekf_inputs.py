"""The filter's inputs from a log: the columns it reads, the knobs they switch on, the efforts' noise.

:func:`filter_inputs` reads a :class:`cvgnav.logio.TurntableLog` (or a chunk of
one) into the keyword arguments of :func:`cvgnav.ekf_run.run_filter`, the
optional columns of DESIGN 5.1 included (:data:`cvgnav.ekf_kernel.INPUT_COLUMNS`);
:func:`resolve_measurements` switches on the states of the measurements a log
carries (an effort knob left at None); :func:`effort_noise` estimates a logged
effort's white noise.
"""

from __future__ import annotations

import math
from typing import TYPE_CHECKING

import numpy as np
import pandas as pd

from cvgnav.ekf_kernel import INPUT_COLUMNS
from cvgnav.ekf_settings import EkfSettings
from cvgnav.ekf_states import MEASUREMENT_OPTIONS
from cvgnav.errors import InputError
from cvgnav.noise import estimate_white_noise
from cvgnav.units import DEG

if TYPE_CHECKING:  # pragma: no cover
    from cvgnav.logio import TurntableLog

__all__ = ["filter_inputs", "resolve_measurements", "has_measurements", "effort_noise"]


def effort_noise(effort: np.ndarray | None, time: np.ndarray | None = None) -> float:
    """White noise of a logged effort, 1 sigma per sample, from its rows (NaN: none logged).

    Parameters
    ----------
    effort : ndarray, shape (N,), or None
        The effort (1/s or rad/s), NaN where not logged.
    time : ndarray, shape (N,), optional
        The sample times, s (irregular spacing).

    Returns
    -------
    float
        :func:`cvgnav.noise.estimate_white_noise` on the logged rows: the
        clipped RMS of second differences, zero for a signal linear in time,
        and the efforts vary slowly (at 2 theta_dot) against 500 Hz.
    """
    if effort is None:
        return math.nan
    effort = np.asarray(effort, float)
    logged = np.isfinite(effort)
    if np.count_nonzero(logged) < 3:
        return math.nan
    t = None if time is None else np.asarray(time, float)[logged]
    return estimate_white_noise(effort[logged], t)


def filter_inputs(log: TurntableLog, bryan_factor: float) -> dict[str, np.ndarray]:
    """The filter's inputs from a log (or a chunk of one), SI.

    Parameters
    ----------
    log : TurntableLog
        The log; its columns are converted by :class:`cvgnav.logio.TurntableLog`.
    bryan_factor : float
        k, for the pattern angle of a log without ``pattern_angle_deg`` (-k alpha_g).

    Returns
    -------
    dict
        ``time``, ``gyro_angle``, ``pattern_angle``, ``table_angle``: ndarrays
        of shape (N,), the keyword arguments of :func:`run_filter`; and those
        of the optional columns the log carries (DESIGN 5.1,
        :data:`cvgnav.ekf_kernel.INPUT_COLUMNS`): ``table_sigma`` (rad, from
        ``table_sigma_deg``), ``amplitude_effort`` (1/s), ``quadrature_effort``
        (rad/s), ``stationary`` (1 or 0).
    """
    out = {
        "time": log.time,
        "gyro_angle": log.gyro_angle,
        "pattern_angle": log.pattern_angle(bryan_factor),
        "table_angle": log.table_angle,
    }
    for key, column in INPUT_COLUMNS.items():
        if column in log.frame:
            values = pd.to_numeric(log.frame[column], errors="coerce").to_numpy(dtype=float)
            bad = np.isnan(values) & log.frame[column].notna().to_numpy()
            if np.any(bad):
                row = int(np.argmax(bad)) + 1
                raise InputError(
                    f"{log.name}: column {column} row {row}: {log.frame[column].iloc[row - 1]!r} is not a number"
                )
            out[key] = values * DEG if key == "table_sigma" else values
    return out


def resolve_measurements(settings: EkfSettings, inputs: dict, *, prior_given: bool = False) -> EkfSettings:
    """The settings with the log-driven knobs decided: an effort or stationary knob at None is on when the log has it.

    Parameters
    ----------
    settings : EkfSettings
        The knobs; ``amplitude_effort``, ``quadrature_effort`` and
        ``stationary_updates`` at None follow the inputs
        (:data:`cvgnav.ekf_states.MEASUREMENT_OPTIONS`).
    inputs : dict
        The filter's inputs (:func:`filter_inputs`).
    prior_given : bool
        A prior (a calibration) fixes the layout: knobs left at None are then off.

    Returns
    -------
    EkfSettings
        No knob left at None.
    """
    changes = {}
    for knob, key in MEASUREMENT_OPTIONS.items():
        if getattr(settings, knob) is None:
            values = inputs.get(key)
            present = values is not None and bool(
                np.any(values == 1.0) if key == "stationary" else np.any(np.isfinite(values))
            )
            changes[knob] = present and not prior_given
    return settings.replace(**changes) if changes else settings


def has_measurements(inputs: dict) -> bool:
    """Whether the inputs carry anything besides a table reference that the filter can correct from.

    Parameters
    ----------
    inputs : dict
        The filter's inputs (:func:`filter_inputs`).

    Returns
    -------
    bool
        An amplitude or quadrature effort, or a stationary row.
    """
    for key in ("amplitude_effort", "quadrature_effort"):
        if inputs.get(key) is not None and np.any(np.isfinite(inputs[key])):
            return True
    return inputs.get("stationary") is not None and bool(np.any(inputs["stationary"] == 1.0))
