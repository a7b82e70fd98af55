"""The filter's inputs from a log: the columns it reads, the knobs they switch on, the efforts' noise.

:func:`filter_inputs` reads a :class:`cvgnav.logio.TurntableLog` (or a chunk of
one) into the keyword arguments of :func:`cvgnav.ekf_run.run_filter`, the
optional columns of DESIGN 5.1 included (:data:`cvgnav.ekf_kernel.INPUT_COLUMNS`);
:func:`resolve_measurements` switches on the states of the measurements a log
carries (an effort knob left at None); :func:`effort_noise` estimates a logged
effort's white noise.
"""

from __future__ import annotations

import dataclasses
import math
from typing import TYPE_CHECKING

import numpy as np
import pandas as pd

from cvgnav.ekf_effort_floor import effort_floors
from cvgnav.ekf_kernel import INPUT_COLUMNS, KernelInputs
from cvgnav.ekf_settings import EkfSettings
from cvgnav.ekf_states import MEASUREMENT_OPTIONS
from cvgnav.ekf_temperature import first_temperature, temperature_offsets
from cvgnav.errors import InputError
from cvgnav.noise import MAD_TO_SIGMA, estimate_white_noise
from cvgnav.units import DEG

if TYPE_CHECKING:  # pragma: no cover
    from cvgnav.ekf_run import FilterRun
    from cvgnav.logio import TurntableLog

NO_REFERENCE_ANGLE_SIGMA = 1e-9
"""Prior 1 sigma of the angle error of a log without any reference, rad: the angle is relative to the first sample."""

__all__ = [
    "NO_REFERENCE_ANGLE_SIGMA",
    "check_optional_inputs",
    "monitored_run",
    "screen_efforts",
    "glitch_warnings",
    "GLITCH_SIGMAS",
    "filter_inputs",
    "resolve_measurements",
    "has_measurements",
    "effort_noise",
    "walks_from_efforts",
]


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
        (rad/s), ``stationary`` (1 or 0), ``temperature`` (degC, from ``temperature_c``).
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
        No knob left at None; with the temperature coefficients on, T_0
        (``temperature_reference_c``) the inputs' first logged temperature
        unless given (:mod:`cvgnav.ekf_temperature`).
    """
    changes = {}
    for knob, key in MEASUREMENT_OPTIONS.items():
        if getattr(settings, knob) is None:
            values = inputs.get(key)
            present = values is not None and bool(
                np.any(values == 1.0) if key == "stationary" else np.any(np.isfinite(values))
            )
            changes[knob] = present and not prior_given
    settings = settings.replace(**changes) if changes else settings
    if settings.temperature_coefficients and settings.temperature_reference_c is None:
        first = first_temperature(inputs.get("temperature"))
        if first is None:
            raise InputError(
                "EKF setting temperature_coefficients=true needs the log's temperature_c (or temperature_reference_c)"
            )
        settings = settings.replace(temperature_reference_c=first)  # T_0: the first logged temperature
    return settings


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


WALK_BLOCK_S = 10.0
"""Length of the blocks over which :func:`walks_from_efforts` fits the efforts' phasors, s."""


def _block_phasors(t, theta, z, block, sine_first):
    """Least-squares (offset, cos, sin) of z against 2 theta per block, with each block's noise variance.

    Each of the three also gets a line in time within the block (the values are those at its middle):
    a ramp of d or (c, s) inside a block would otherwise leak into the phasor as the pattern turns and
    look like a walk from block to block (measured: the rate walk of (c, s) 20x too high on the unlogged ramp).
    """
    edges = np.arange(t[0], t[-1] + block, block)
    fits = []
    for lo, hi in zip(edges[:-1], edges[1:], strict=True):
        keep = (t >= lo) & (t < hi) & np.isfinite(z)
        if np.count_nonzero(keep) < 20:
            fits.append(None)
            continue
        c2, s2 = np.cos(2.0 * theta[keep]), np.sin(2.0 * theta[keep])
        base = [np.ones(c2.size), s2, -c2] if sine_first else [np.ones(c2.size), c2, s2]
        middle = t[keep] - 0.5 * (lo + hi)
        X = np.column_stack(base + [b * middle for b in base])
        coef, *_ = np.linalg.lstsq(X, z[keep], rcond=None)
        resid = z[keep] - X @ coef
        dof = max(c2.size - X.shape[1], 1)
        cov = np.linalg.pinv(X.T @ X) * float(resid @ resid) / dof
        fits.append((coef[:3], np.diag(cov)[:3]))
    return fits


def _detrended(fits, t, offset, block):
    """The block fits with each coefficient's least-squares line in the block's mean Delta T taken out.

    With the temperature coefficients the phasor's (and d's) change with T is the model's, not a walk's.
    """
    edges = np.arange(t[0], t[-1] + block, block)
    means = [float(np.mean(offset[(t >= lo) & (t < hi)])) if np.any((t >= lo) & (t < hi)) else 0.0 for lo, hi in
             zip(edges[:-1], edges[1:], strict=True)]  # fmt: skip
    used = [k for k, f in enumerate(fits) if f is not None]
    if len(used) < 3:
        return fits
    X = np.column_stack([np.ones(len(used)), [means[k] for k in used]])
    out = list(fits)
    for j in range(len(fits[used[0]][0])):
        y = np.array([fits[k][0][j] for k in used])
        w = 1.0 / np.sqrt(np.maximum([fits[k][1][j] for k in used], 1e-300))
        slope = np.linalg.lstsq(X * w[:, None], y * w, rcond=None)[0][1]
        for k in used:
            coef = out[k][0].copy()
            coef[j] -= slope * means[k]
            out[k] = (coef, out[k][1])
    return out


def _walk_psd(fits, columns, block, order=1):
    """PSD of a walk that explains the block-to-block changes of ``columns`` beyond their noise.

    ``order`` 1: a random walk (first differences, over ``block``); 2: a random walk of the rate
    (second differences, over ``block`` cubed).
    """
    excess = []
    weights = (1.0, -1.0) if order == 1 else (1.0, -2.0, 1.0)
    for k in range(len(fits) - len(weights) + 1):
        group = fits[k : k + len(weights)]
        if any(f is None for f in group):
            continue
        for j in columns:
            change = sum(w * f[0][j] for w, f in zip(weights, group, strict=True))
            noise = sum(w * w * f[1][j] for w, f in zip(weights, group, strict=True))
            excess.append(change * change - noise)
    if len(excess) < 2:
        return 0.0
    mean, sem = float(np.mean(excess)), float(np.std(excess, ddof=1)) / math.sqrt(len(excess))
    return mean / block**order if mean > 3.0 * sem else 0.0  # a change beyond the noise, at 3 standard errors


def walks_from_efforts(settings: EkfSettings, inputs: dict, *, block: float = WALK_BLOCK_S) -> EkfSettings:
    """The settings with the walks of (c, s), d's rate and (c_w, s_w) raised to what the logged efforts show.

    Parameters
    ----------
    settings : EkfSettings
        The knobs, with the log-driven ones decided (:func:`resolve_measurements`).
        Only with ``walks_from_efforts``; a walk is never lowered below its knob.
    inputs : dict
        The filter's inputs (:func:`filter_inputs`).
    block : float
        Block length, s.

    Returns
    -------
    EkfSettings

    Notes
    -----
    In blocks of ``block`` seconds, fit z = m + a cos 2 theta + b sin 2 theta
    (the quadrature effort: a sin 2 theta - b cos 2 theta) by least squares;
    the mean square change of (a, b) from block to block, less the two
    blocks' estimation variances, over ``block`` is the PSD of a random walk
    that moves the phasor as much; for m, the mean decay d, which integrates
    its rate (state ``mean_decay_rate``), the second differences over
    ``block`` cubed give the walk of that rate (a ramp needs none). A walk is
    raised when that mean exceeds 3 of its standard errors (else the knob stays). A
    temperature that changes Delta(1/tau) by 0.01 1/s in 2 minutes needs a
    walk ~100 times the default; a steady resonator keeps the default.
    With the temperature coefficients on, each block coefficient's line in the
    block's mean Delta T is taken out first: what the temperature explains
    is the coefficients', only the rest a walk's.
    """
    settings = effort_floors(settings, inputs)  # the efforts' noise floor (cvgnav.ekf_effort_floor)
    if not settings.walks_from_efforts:
        return settings
    t = np.asarray(inputs["time"], float)
    theta = np.asarray(inputs["pattern_angle"], float)
    if t.size < 2 or t[-1] - t[0] < 2.0 * block:
        return settings
    changes = {}
    plan = (
        (
            "amplitude_effort",
            False,
            {"damping_mismatch_rate_walk_per_s2_per_rt_h": (1, 2), "mean_decay_rate_walk_per_s2_per_rt_h": (0,)},
        ),
        ("quadrature_effort", True, {"frequency_mismatch_walk_hz_per_rt_h": (1, 2)}),
    )
    for key, sine_first, knobs in plan:
        knob_on = settings.amplitude_effort if key == "amplitude_effort" else settings.quadrature_effort
        if not knob_on or inputs.get(key) is None:
            continue
        fits = _block_phasors(t, theta, np.asarray(inputs[key], float), block, sine_first)
        if key == "amplitude_effort" and settings.temperature_coefficients and inputs.get("temperature") is not None:
            offset = temperature_offsets(inputs["temperature"], settings.temperature_reference_c)[1]
            fits = _detrended(fits, t, offset, block)
        for knob, columns in knobs.items():
            unit = 2.0 * math.pi if knob.startswith("frequency") else 1.0  # the knob is in Hz
            order = 2 if "_rate_" in knob else 1  # d and (c, s) are the integrals of their rates
            walk = math.sqrt(_walk_psd(fits, columns, block, order)) * 60.0 / unit  # per sqrt(h)
            if walk > getattr(settings, knob):
                changes[knob] = min(walk, 1e2)
    return settings.replace(**changes) if changes else settings


def check_optional_inputs(inputs: KernelInputs) -> None:
    """Refuse optional filter inputs the model cannot take (one line naming the column and row).

    Parameters
    ----------
    inputs : KernelInputs
        :func:`cvgnav.ekf_kernel.kernel_inputs` (which checks the rows' own
        reference sigma): NaN = absent; the efforts finite and below 1e6, the
        stationary flag 0 or 1.
    """
    checks = (
        ("amplitude_control_per_s", inputs.amplitude_effort, lambda a: np.abs(a) < 1e6),
        ("quadrature_control_per_s", inputs.quadrature_effort, lambda a: np.abs(a) < 1e6),
        ("stationary", inputs.stationary, lambda a: (a == 0) | (a == 1)),
        ("temperature_c", inputs.temperature, lambda a: (a >= -273.15) & (a <= 1000.0)),
    )
    for name, values, ok in checks:
        given = ~np.isnan(values)
        bad = given & ~ok(np.where(given, values, 0.0))
        if np.any(bad):
            row = int(np.argmax(bad))
            raise InputError(f"filter input {name} out of range at row {row + 1}: {values[row]!r}")


def monitored_run(run: FilterRun, *, no_reference: bool) -> FilterRun:
    """The run as the consistency test sees it: the table's innovations, or the amplitude effort's without reference.

    Parameters
    ----------
    run : FilterRun
        A filter pass.
    no_reference : bool
        The log has no table reference at all.

    Returns
    -------
    FilterRun
        ``run`` itself; without reference and with the amplitude effort used, a copy whose
        ``innovation``, ``innovation_variance`` and ``gated`` are the amplitude effort's
        (its noise is estimated from its column by the readout-noise estimator, so the test's
        allowance for an estimated R applies as it does to the readout noise).
    """
    if not no_reference or run.extra_innovation is None or run.model.index("mean_decay") < 0:
        return run
    return dataclasses.replace(
        run,
        innovation=run.extra_innovation[:, 0].copy(),
        innovation_variance=run.extra_innovation_variance[:, 0].copy(),
        gated=run.extra_gated[:, 0].copy(),
    )


GLITCH_SIGMAS = 10.0
"""An effort sample this many robust sigmas off the mean of its neighbours is a glitch (:func:`screen_efforts`)."""


def screen_efforts(inputs: dict) -> tuple[dict, dict[str, np.ndarray]]:
    """The inputs with glitches of the logged efforts left out (NaN), and the rows left out per effort.

    Parameters
    ----------
    inputs : dict
        The filter's inputs (:func:`filter_inputs`).

    Returns
    -------
    inputs : dict
        A copy; an effort sample is NaN where it was a glitch.
    rows : dict of str to ndarray of int
        The rows (0-based) left out of each effort.

    Notes
    -----
    The residual of each logged sample against the mean of its two logged neighbours,
    r_i = z_i - (z_{i-1} + z_{i+1})/2 (one-sided at the ends: z_0 - 2 z_1 + z_2), is
    compared with ``GLITCH_SIGMAS`` times 1.4826 MAD of all r (the efforts vary
    slowly against the sampling, so r is their white noise times sqrt(1.5)). A glitch is
    gated by the filter only once the state knows the effort; on the first samples, with
    the diffuse prior, it would be taken in and then lock the good samples out (the fast
    model's first effort, before a carrier period has passed, is 0). Removing it here
    keeps the start clean; a sample is left out only if it is also the largest residual
    of its three (a glitch's neighbours have half its residual).
    """
    out = dict(inputs)
    dropped: dict[str, np.ndarray] = {}
    for key in ("amplitude_effort", "quadrature_effort"):
        values = inputs.get(key)
        if values is None:
            continue
        z = np.asarray(values, float)
        logged = np.flatnonzero(np.isfinite(z))
        if logged.size < 5:
            continue
        v = z[logged]
        r = np.empty(v.size)
        r[1:-1] = v[1:-1] - 0.5 * (v[:-2] + v[2:])
        r[0] = v[0] - 2.0 * v[1] + v[2]
        r[-1] = v[-1] - 2.0 * v[-2] + v[-3]
        scale = MAD_TO_SIGMA * float(np.median(np.abs(r - np.median(r))))
        big = np.abs(r) > GLITCH_SIGMAS * scale + 1e-12
        peak = np.abs(r) >= np.maximum(np.abs(np.r_[r[1:], 0.0]), np.abs(np.r_[0.0, r[:-1]]))
        rows = logged[big & peak]
        if rows.size:
            cleaned = z.copy()
            cleaned[rows] = np.nan
            out[key] = cleaned
            dropped[key] = rows
    return out, dropped


def glitch_warnings(dropped: dict[str, np.ndarray], inputs: dict, offset: int = 0) -> list[str]:
    """One warning line per effort with glitches left out by :func:`screen_efforts` (row, value).

    Parameters
    ----------
    dropped : dict of str to ndarray of int
        :func:`screen_efforts`'s rows.
    inputs : dict
        The inputs before screening (for the values).
    offset : int
        Rows before these inputs (a stream's earlier chunks).

    Returns
    -------
    list of str
    """
    lines = []
    for key, rows in dropped.items():
        first = int(rows[0])
        value = float(np.asarray(inputs[key], float)[first])
        lines.append(
            f"{INPUT_COLUMNS[key]}: {rows.size} sample(s) more than {GLITCH_SIGMAS:g} sigma off their neighbours "
            f"left out (a glitch), the first at row {offset + first + 1} ({value:.6g})"
        )
    return lines
