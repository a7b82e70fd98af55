"""The report's figures: one small function each, PNG as base64 for a data URI.

Each draws one picture on its own canvas (:func:`cvgnav.plots.new_figure`)
from public results and returns it encoded. Two helpers prepare what some
figures need: the filter's states as the simulator's sidecar knows them
(:func:`sidecar_true_states`) and the Allan deviation of each output
(:func:`output_allan_deviations`); the NIS windows and the whiteness drawn
by :func:`nis_figure` and :func:`whiteness_figure` are computed in
:mod:`cvgnav.report`.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import TYPE_CHECKING

import numpy as np

from cvgnav.compare import METHOD_COLOURS, METHOD_LABELS
from cvgnav.errors import InputError
from cvgnav.plots import allan_axes, new_figure, panel_note, png_base64, shade_reference, sigma_bands
from cvgnav.units import DEG, DEG_PER_H

if TYPE_CHECKING:  # pragma: no cover
    from cvgnav.allan import AllanDeviation, NoiseTerms
    from cvgnav.compare import Comparison
    from cvgnav.ekf import EkfCorrection
    from cvgnav.ekf_run import FilterRun
    from cvgnav.logio import TurntableLog
    from cvgnav.params import GyroParameters
    from cvgnav.report import NisWindows, Whiteness

DPI = 100
"""Resolution of the report's figures."""


# --- what the figures need ---------------------------------------------------------------
@dataclass(frozen=True)
class _SidecarRun:
    """The truth of a log's sidecar, in the shape :func:`cvgnav.consistency.true_states` reads."""

    params: GyroParameters
    pattern_angle: np.ndarray
    case_angle: np.ndarray
    temperature: np.ndarray | None = None
    stationary: np.ndarray | None = None


def sidecar_true_states(log: TurntableLog, result: EkfCorrection) -> np.ndarray | None:
    """The filter's states as the simulator's sidecar knows them, or None without a full sidecar.

    Parameters
    ----------
    log : TurntableLog
        The log, with its sidecar parameters and truth table when the simulator wrote it.
    result : EkfCorrection
        The filter's result (its model says which states, in which order).

    Returns
    -------
    ndarray, shape (N, n), or None
        SI, in the order of ``result.model.state_names``.
    """
    from cvgnav.consistency import true_states

    truth = log.truth
    if log.params is None or truth is None or "true_pattern_angle_deg" not in truth:
        return None
    run = _SidecarRun(
        params=log.params,
        pattern_angle=truth["true_pattern_angle_deg"].to_numpy(float) * DEG,
        case_angle=truth["true_case_angle_deg"].to_numpy(float) * DEG,
        temperature=log.frame["temperature_c"].to_numpy(float) if "temperature_c" in log.frame else None,
        stationary=log.frame["stationary"].to_numpy(float) if "stationary" in log.frame else None,
    )
    try:
        return true_states(run, result.model, pattern_angle_logged=log.has_pattern_angle)
    except InputError:
        return None


MIN_UPDATES = 20
"""Fewest updates of a measurement that :func:`measured_innovations` takes the evidence from."""
EXTRA_MEASUREMENTS = ((0, "amplitude-effort"), (2, "stationary-row"), (1, "quadrature-effort"))
"""Without reference updates, the measurements whose innovations the evidence shows, in this order."""


def measured_innovations(run: FilterRun) -> tuple[np.ndarray, np.ndarray, np.ndarray, str]:
    """The innovations the filter's evidence is drawn from: the table's, or without them an effort's.

    Parameters
    ----------
    run : FilterRun
        The filter pass (``innovation``, ``innovation_variance``, ``updated`` and,
        when present, ``extra_innovation``, ``extra_innovation_variance``).

    Returns
    -------
    y, S : ndarray, shape (N,)
        Innovation and its variance, NaN where not used.
    used : ndarray of bool, shape (N,)
        The rows whose update was applied.
    what : str
        ``"reference"``, or the measurement used without reference
        (``"amplitude-effort"``, ``"stationary-row"``, ``"quadrature-effort"``)
        when the table gave fewer than :data:`MIN_UPDATES` updates.
    """
    used = np.asarray(run.updated, bool) & np.isfinite(run.innovation)
    extra = getattr(run, "extra_innovation", None)
    if np.count_nonzero(used) >= MIN_UPDATES or extra is None:
        return run.innovation, run.innovation_variance, used, "reference"
    gated = getattr(run, "extra_gated", None)
    for column, what in EXTRA_MEASUREMENTS:
        y, S = extra[:, column], run.extra_innovation_variance[:, column]
        mask = np.isfinite(y) & np.isfinite(S) & (True if gated is None else ~np.asarray(gated[:, column], bool))
        if np.count_nonzero(mask) >= MIN_UPDATES:
            return y, S, mask, what
    return run.innovation, run.innovation_variance, used, "reference"


def output_allan_deviations(
    comparison: Comparison,
) -> tuple[dict[str, AllanDeviation], dict[str, NoiseTerms], str]:
    """Allan deviation of the raw and every corrected output's error, with the IEEE 952 read-off.

    Parameters
    ----------
    comparison : Comparison
        The scored methods on one log.

    Returns
    -------
    curves : dict of str to AllanDeviation
        By output label (``"gyro (uncorrected)"``, then the methods).
    terms : dict of str to NoiseTerms
        Their read-off.
    what : str
        What the error is taken against, in words.

    Raises
    ------
    InputError
        Irregular sampling, or no stretch of reference long enough (100 samples).
    """
    from cvgnav.allan import allan_deviation, noise_terms

    time = comparison.time
    if comparison.true_angle is not None:
        against, part = comparison.true_angle, slice(None)
        what = "the simulator's true case angle, whole log"
    else:
        ref = np.isfinite(comparison.table_angle)
        edges = np.flatnonzero(np.diff(np.concatenate([[0], ref.astype(int), [0]])))
        starts, ends = edges[::2], edges[1::2]
        longest = int(np.argmax(ends - starts)) if starts.size else None
        if longest is None or ends[longest] - starts[longest] < 100:
            raise InputError("no stretch of reference samples long enough (100) for an Allan deviation")
        part = slice(int(starts[longest]), int(ends[longest]))
        against = comparison.table_angle
        what = f"the table reference, its longest segment ({time[part][0]:.4g} to {time[part][-1]:.4g} s)"
    outputs = {"gyro (uncorrected)": comparison.gyro_angle}
    outputs |= {
        METHOD_LABELS.get(s.method, s.method): s.corrected for s in comparison.scores if s.corrected is not None
    }
    curves = {name: allan_deviation(time[part], (angle - against)[part]) for name, angle in outputs.items()}
    return curves, {name: noise_terms(adev) for name, adev in curves.items()}, what


# --- figures -------------------------------------------------------------------------------
def _one_panel(size: tuple[float, float]):
    fig = new_figure(size, dpi=DPI)
    return fig, fig.add_subplot(1, 1, 1)


def _encode(fig) -> str:
    fig.tight_layout()
    return png_base64(fig)


def overview_figure(log: TurntableLog) -> str:
    """The run: gyro and table angle, and the gyro rate over 0.1 s blocks.

    Parameters
    ----------
    log : TurntableLog
        The log.

    Returns
    -------
    str
        Base64 PNG.
    """
    t, ref = log.time, log.reference_mask
    fig = new_figure((10, 5.5), dpi=DPI)
    axes = fig.subplots(2, 1, sharex=True)
    axes[0].plot(t, log.frame["gyro_angle_deg"], lw=0.8, label="gyro angle")
    if ref.any():
        axes[0].plot(t[ref], log.table_angle[ref] / DEG, ".", ms=1, color="C1", label="table angle (reference)")
    axes[0].set_ylabel("angle, deg")
    axes[0].legend(loc="best", fontsize=8)
    # gyro rate over 0.1 s blocks: a picture of the profile without the readout noise
    width = max(1, int(round(0.1 / max(float(np.median(np.diff(t))), 1e-9))))
    n = (t.size - 1) // width
    if n >= 1:
        idx = np.arange(n + 1) * width
        rate = np.diff(log.gyro_angle[idx]) / np.diff(t[idx]) / DEG
        axes[1].step(t[idx[:-1]], rate, where="post", lw=0.8, color="C0")
    axes[1].set_ylabel("gyro rate (0.1 s), deg/s")
    axes[1].set_xlabel("time, s  (shaded: reference segments)")
    for ax in axes:
        shade_reference(ax, t, ref)
        ax.grid(alpha=0.3)
    return _encode(fig)


def _coverage(error: np.ndarray, sigma: np.ndarray, n: float) -> float:
    ok = np.isfinite(error) & np.isfinite(sigma)
    return float(np.mean(np.abs(error[ok]) <= n * sigma[ok])) if ok.any() else float("nan")


def method_errors_figure(comparison: Comparison) -> str:
    """Per method, its corrected error with the 1 sigma and 3 sigma band it reports.

    Parameters
    ----------
    comparison : Comparison
        The scored methods; the error is against the truth where the log has
        it, else against the table reference on the reference samples.

    Returns
    -------
    str
        Base64 PNG, one panel per method that ran.
    """
    ran = [s for s in comparison.scores if s.corrected is not None]
    truth = comparison.true_angle is not None
    against = comparison.true_angle if truth else comparison.table_angle
    what = "truth" if truth else "reference"
    if truth and comparison.scored_against == "truth":
        what = "sidecar truth: the log has no reference"
    t = comparison.time
    if comparison.scored_against is None:
        fig, ax = _one_panel((10, 2.4))
        panel_note(ax, comparison.scoring_words())
        ax.set_axis_off()
        return _encode(fig)
    fig = new_figure((10, 2.4 * max(len(ran), 1) + 0.6), dpi=DPI)
    axes = np.atleast_1d(fig.subplots(max(len(ran), 1), 1, sharex=True))
    for ax, score in zip(axes, ran, strict=False):
        label = METHOD_LABELS.get(score.method, score.method)
        error = (score.corrected - against) / DEG
        ax.plot(t, error, color=METHOD_COLOURS.get(score.method, "C0"), lw=0.5, label=f"{label}: corrected error")
        rms = math.sqrt(np.nanmean(error**2))
        title = f"{label}: RMS {rms:.3g} deg"
        if score.sigma is not None:
            sigma = score.sigma / DEG
            sigma_bands(ax, t, 0.0, sigma, color="0.4", label="{n:g} sigma it reports")
            title += (
                f"; inside 1 sigma {100 * _coverage(error, sigma, 1):.1f} %, "
                f"inside 3 sigma {100 * _coverage(error, sigma, 3):.1f} % (68.3, 99.7 expected)"
            )
        else:
            panel_note(ax, f"{label} gives no sigma")
        ax.set_title(title, fontsize=9)
        ax.set_ylabel("deg")
        ax.legend(loc="upper right", fontsize=7)
        shade_reference(ax, t, np.isfinite(comparison.table_angle))
        ax.grid(alpha=0.3)
    axes[-1].set_xlabel(f"time, s  (error against the {what}; shaded: reference segments)")
    return _encode(fig)


def convergence_figure(result: EkfCorrection, truth_params: GyroParameters | None) -> str:
    """The filter's Delta(1/tau) and theta_tau as the log goes by, with 3 sigma and the truth.

    Parameters
    ----------
    result : EkfCorrection
        The filter's result (its ``to_frame()`` columns of c and s).
    truth_params : GyroParameters or None
        The simulated gyro, when known.

    Returns
    -------
    str
        Base64 PNG.
    """
    frame = result.to_frame()
    t = frame["time_s"].to_numpy()
    c = frame["damping_mismatch_cos_per_s"].to_numpy()
    s = frame["damping_mismatch_sin_per_s"].to_numpy()
    sc = frame["damping_mismatch_cos_sigma_per_s"].to_numpy()
    ss = frame["damping_mismatch_sin_sigma_per_s"].to_numpy()
    amp = np.hypot(c, s)
    sig = np.sqrt(0.5 * (sc**2 + ss**2))
    theta = 0.5 * np.degrees(np.arctan2(s, c))
    with np.errstate(divide="ignore", invalid="ignore"):
        theta_sig = np.degrees(np.where(amp > 0, sig / (2 * amp), np.nan))
    fig = new_figure((10, 3.6), dpi=DPI)
    axes = fig.subplots(1, 2)
    axes[0].plot(t, amp, color="C0", label="EKF estimate")
    sigma_bands(axes[0], t, amp, sig, levels=(3.0,))
    axes[1].plot(t, theta, color="C0")
    sigma_bands(axes[1], t, theta, theta_sig, levels=(3.0,), label=None)
    if truth_params is not None:
        axes[0].axhline(truth_params.damping_mismatch, color="k", lw=1, label="simulated truth")
        axes[1].axhline(truth_params.theta_tau / DEG, color="k", lw=1)
    final = amp[-1]
    axes[0].set_ylim(0.0, max(final + 12 * sig[-1], 2 * final, 1e-6))  # the early, wide estimate runs off the top
    axes[1].set_ylim(theta[-1] - 15, theta[-1] + 15)
    axes[0].set_ylabel(r"$\Delta(1/\tau)$, 1/s")
    axes[1].set_ylabel(r"$\theta_\tau$, deg")
    for ax in axes:
        ax.set_xlabel("time, s")
        ax.grid(alpha=0.3)
    axes[0].legend(fontsize=8)
    fig.suptitle("The filter's damping-mismatch estimate as the log goes by")
    return _encode(fig)


def states_figure(result: EkfCorrection, truth: np.ndarray | None) -> str:
    """Every state of the filter with its 3 sigma band, and the simulator's value where known.

    Parameters
    ----------
    result : EkfCorrection
        The filter's result (``states``, ``state_variance``, ``model.state_names``).
    truth : ndarray, shape (N, n), or None
        The states' true values, SI (:func:`sidecar_true_states`).

    Returns
    -------
    str
        Base64 PNG, one panel per state, in output units.
    """
    from cvgnav.ekf_model import STATES

    specs = {spec.name: spec for spec in STATES}
    names = result.model.state_names
    t = np.asarray(result.time)
    x, sd = result.states, np.sqrt(np.maximum(result.state_variance, 0.0))
    columns = 2
    rows = int(math.ceil(len(names) / columns))
    fig = new_figure((10, 2.6 * rows + 0.4), dpi=DPI)
    axes = np.atleast_1d(fig.subplots(rows, columns, sharex=True)).ravel()
    for j, (ax, name) in enumerate(zip(axes, names, strict=False)):
        spec = specs.get(name)
        scale, label = (spec.scale, spec.column) if spec is not None else (1.0, f"{name} (SI)")
        ax.plot(t, x[:, j] / scale, color="C0", lw=1, label="estimate")
        sigma_bands(ax, t, x[:, j] / scale, sd[:, j] / scale, levels=(3.0,))
        if truth is not None:
            ax.plot(t, truth[:, j] / scale, color="k", lw=1, label="simulated truth")
        # the prior's 3 sigma is wide: scale the panel to the settled half of the run
        half = slice(t.size // 2, None)
        centre = x[half, j] / scale
        span = np.nanmax(np.abs(centre - np.nanmedian(centre)) + 4 * sd[half, j] / scale)
        if truth is not None:
            span = max(span, np.nanmax(np.abs(truth[half, j] / scale - np.nanmedian(centre))) * 1.2)
        if np.isfinite(span) and span > 0:
            ax.set_ylim(np.nanmedian(centre) - span, np.nanmedian(centre) + span)
        ax.set_title(name, fontsize=9)
        ax.set_ylabel(label, fontsize=8)
        ax.grid(alpha=0.3)
        ax.legend(fontsize=7, loc="upper right")
    for ax in axes[len(names) :]:
        ax.set_visible(False)
    for ax in axes[-columns:]:
        ax.set_xlabel("time, s")
    fig.suptitle("The filter's states with 3 sigma (y range set by the second half of the run)", fontsize=10)
    return _encode(fig)


def nis_figure(windows: NisWindows) -> str:
    """The windowed mean NIS against the 95 % bounds of a window's mean.

    Parameters
    ----------
    windows : NisWindows
        From :func:`nis_windows`.

    Returns
    -------
    str
        Base64 PNG.
    """
    fig, ax = _one_panel((10, 3.4))
    low, high = windows.bounds
    inside = (windows.mean >= low) & (windows.mean <= high)
    ax.axhspan(low, high, color="C2", alpha=0.15, lw=0, label=f"95 % bounds of a {windows.window}-update mean")
    ax.axhline(1.0, color="k", lw=0.8)
    ax.plot(windows.time, windows.mean, "-", color="C0", lw=0.8)
    ax.plot(windows.time[inside], windows.mean[inside], "o", color="C0", ms=3, label="window mean NIS, inside")
    ax.plot(windows.time[~inside], windows.mean[~inside], "x", color="C3", ms=5, label="outside")
    ax.set_yscale("log")
    ax.set_xlabel("time, s (mean time of the window's updates)")
    ax.set_ylabel("mean NIS  $y^2/S$")
    ax.set_title(
        f"NIS over time: {100 * windows.fraction_inside:.0f} % of {windows.mean.size} windows inside (95 % expected)",
        fontsize=10,
    )
    ax.grid(alpha=0.3, which="both")
    ax.legend(fontsize=8, loc="upper right")
    return _encode(fig)


def whiteness_figure(whiteness: Whiteness) -> str:
    """Autocorrelation of the normalised innovations with the 95 % band of a white sequence.

    Parameters
    ----------
    whiteness : Whiteness
        From :func:`innovation_whiteness`.

    Returns
    -------
    str
        Base64 PNG.
    """
    fig, ax = _one_panel((10, 3.2))
    r, band = whiteness.autocorrelation, whiteness.band
    outside = np.abs(r) > band
    ax.vlines(whiteness.lags, 0.0, r, colors=np.where(outside, "C3", "C0").tolist(), lw=2)
    ax.axhspan(-band, band, color="C2", alpha=0.15, lw=0, label=r"$\pm 1.96/\sqrt{N}$" + f", N = {whiteness.samples}")
    ax.axhline(0.0, color="k", lw=0.8)
    ax.set_xlabel("lag, updates")
    ax.set_ylabel("autocorrelation")
    ax.set_title(
        f"Innovation whiteness: {100 * whiteness.fraction_outside:.1f} % of {whiteness.lags.size} lags outside "
        f"the band (5 % expected; at most {whiteness.allowed_outside} for a white sequence at 95 %)",
        fontsize=10,
    )
    ax.grid(alpha=0.3)
    ax.legend(fontsize=8, loc="upper right")
    return _encode(fig)


def allan_figure(curves: dict[str, AllanDeviation], terms: dict[str, NoiseTerms], what: str) -> str:
    """The Allan deviation of the raw and corrected outputs' errors, with their read-off.

    Parameters
    ----------
    curves : dict of str to AllanDeviation
        By output label (:func:`output_allan_deviations`).
    terms : dict of str to NoiseTerms
        Their IEEE 952 read-off.
    what : str
        What the error is taken against, for the title.

    Returns
    -------
    str
        Base64 PNG.
    """
    fig, ax = _one_panel((10, 5.2))
    allan_axes(ax, curves, terms)
    ax.set_title(f"Allan deviation of the output error against {what}", fontsize=10)
    return _encode(fig)


def pattern_figure(log: TurntableLog, k: float, lsq_summary: dict | None) -> str:
    """Error rate against the pattern angle: the periodic bias is a function of theta, not of time.

    Parameters
    ----------
    log : TurntableLog
        The log: its error against the reference samples, or without any
        against the sidecar's true case angle (the title says which).
    k : float
        Bryan factor.
    lsq_summary : dict or None
        The least squares' summary, whose model is drawn over the measurement.

    Returns
    -------
    str
        Base64 PNG.
    """
    ref, t = log.reference_mask, log.time
    theta = log.pattern_angle(k)
    err = log.gyro_angle - log.table_angle
    against = "the table reference"
    truth = log.true_case_angle() if not ref.any() else None
    if truth is not None:  # no reference: the sidecar's true case angle in its place
        ref, err, against = np.ones_like(ref), log.gyro_angle - truth, "the sidecar truth (the log has no reference)"
    width = max(2, int(round(0.2 / max(float(np.median(np.diff(t))), 1e-9))))
    idx = np.flatnonzero(ref)
    fig, ax = _one_panel((7, 3.8))
    if idx.size > 2 * width:
        # error rate over short blocks of consecutive reference samples
        starts = idx[:-width:width]
        ends = starts + width
        ok = ends < t.size
        starts, ends = starts[ok], ends[ok]
        ok = ref[ends] & (ends - starts == width)
        starts, ends = starts[ok], ends[ok]
        rate = (err[ends] - err[starts]) / (t[ends] - t[starts])
        mid = 0.5 * (theta[starts] + theta[ends])
        ax.plot(np.degrees(np.mod(mid, np.pi)), rate / DEG_PER_H, ".", ms=2, alpha=0.5, label="measured (0.2 s blocks)")
        if lsq_summary and lsq_summary.get("damping_mismatch_per_s") is not None:
            amp = lsq_summary["damping_mismatch_per_s"]
            th = math.radians(lsq_summary["theta_tau_deg"])
            drift = (lsq_summary.get("drift_deg_per_h") or 0.0) * DEG_PER_H
            grid = np.linspace(0, np.pi, 361)
            model = -amp / (2 * k) * np.sin(2 * (grid - th)) + drift
            ax.plot(
                np.degrees(grid),
                model / DEG_PER_H,
                color="C3",
                lw=1.5,
                label=r"lsq model $-\Delta(1/\tau)/(2k)\,\sin 2(\theta-\theta_\tau) + D$",
            )
        ax.legend(fontsize=8)
    else:
        panel_note(ax, "no reference samples and no simulator truth: no error rate to draw")
    ax.set_xlabel(r"pattern angle $\theta$ mod 180, deg")
    ax.set_ylabel("error rate, deg/h")
    ax.set_title(f"The bias lives in the pattern angle (error against {against})", fontsize=9)
    ax.grid(alpha=0.3)
    return _encode(fig)
