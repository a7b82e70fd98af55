"""Plotting functions: the thesis's figures 3.2 to 3.7 and the batch experiments' figures.

Every function draws on its own :class:`matplotlib.figure.Figure` (Agg
canvas, no pyplot state), writes PNG through a temporary file renamed into
place, and refuses to replace an existing file unless ``force`` is given.
Angles are plotted in degrees.
"""

from __future__ import annotations

import base64
import io
import os
import tempfile
from collections.abc import Mapping
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np
from matplotlib.axes import Axes
from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.figure import Figure

from cvgnav.errors import InputError
from cvgnav.units import DEG

if TYPE_CHECKING:  # pragma: no cover
    from cvgnav.allan import AllanDeviation, NoiseTerms
    from cvgnav.results import CorrectionResult

#: Matlab's default line colours, which the thesis's figures show.
MATLAB_BLUE = (0.0, 0.447, 0.741)
MATLAB_ORANGE = (0.850, 0.325, 0.098)

#: File names of the thesis's figures, in order (thesis Section 3.2).
THESIS_FIGURE_NAMES = (
    "fig3_2_measurement.png",
    "fig3_3_lsm_line.png",
    "fig3_4_periodic_error.png",
    "fig3_5_approximated_error.png",
    "fig3_6_compensated_error.png",
    "fig3_7_measurement_correction.png",
)


def new_figure(size: tuple[float, float] = (6.4, 4.8), dpi: int = 120) -> Figure:
    """A figure on its own Agg canvas (no pyplot state, nothing to close).

    Parameters
    ----------
    size : (float, float)
        Width and height, inches.
    dpi : int
        Dots per inch when saved.

    Returns
    -------
    matplotlib.figure.Figure
    """
    fig = Figure(figsize=size, dpi=dpi)
    FigureCanvasAgg(fig)
    return fig


def png_base64(fig: Figure) -> str:
    """The figure as a base64 PNG, for a data URI.

    Parameters
    ----------
    fig : matplotlib.figure.Figure
        A figure with a canvas (:func:`new_figure`).

    Returns
    -------
    str
        ASCII base64 of the PNG bytes.
    """
    buffer = io.BytesIO()
    fig.savefig(buffer, format="png")
    return base64.b64encode(buffer.getvalue()).decode("ascii")


def _save(fig: Figure, path: Path, *, force: bool) -> Path:
    """Write ``fig`` to ``path`` as PNG, atomically, never over an existing file unless ``force``."""
    path = Path(path)
    if path.exists() and not force:
        raise InputError(f"{path}: already exists; not overwritten (use --force to replace it)")
    if not path.parent.is_dir():
        raise InputError(f"{path}: folder {path.parent} does not exist")
    fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", suffix=".tmp.png", dir=path.parent)
    os.close(fd)
    try:
        fig.savefig(tmp, format="png")
        os.replace(tmp, path)
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise
    return path


def _panel(title: str, xlabel: str, ylabel: str, series, *, legend=None, legend_loc="upper right") -> Figure:
    """One Matlab-like panel: thick lines, grid, title, optional legend."""
    fig = new_figure()
    ax = fig.add_subplot(1, 1, 1)
    for x, y, color in series:
        ax.plot(x, y, color=color, linewidth=2)
    ax.set_xlabel(xlabel)
    ax.set_ylabel(ylabel)
    ax.set_title(title)
    ax.grid(True)
    if legend:
        ax.legend(legend, loc=legend_loc)
    fig.tight_layout()
    return fig


def thesis_figures(result: CorrectionResult, directory: str | Path, *, force: bool = False) -> list[Path]:
    """Write the equivalents of thesis figures 3.2 to 3.7 as PNG.

    Parameters
    ----------
    result : cvgnav.batch.ThesisResult or cvgnav.batch.LsqResult
        A batch correction. For the thesis method these are the thesis's
        six figures (Appendix 2, ``figure(1)`` to ``figure(6)``): the
        measurement, the measurement with its least-squares line, the
        periodic error err, err with the fitted sinusoid, the compensated
        error err1 and the corrected measurement z - y. For ``lsq`` the same
        story with the physics model in place of line and sinusoid.
    directory : str or Path
        An existing folder.
    force : bool
        Replace existing files of the same names.

    Returns
    -------
    list of Path
        The six files, in figure order.
    """
    directory = Path(directory)
    if not directory.is_dir():
        raise InputError(f"{directory}: not a folder")
    targets = [directory / name for name in THESIS_FIGURE_NAMES]
    for path in targets:
        if path.exists() and not force:
            raise InputError(f"{path}: already exists; not overwritten (use --force to replace it)")
    panels = _PANELS.get(getattr(result, "method", None))
    if panels is None:
        raise InputError(
            f"--plots draws the thesis's figures for the batch and lsq methods, not for {type(result).__name__}"
        )
    figures = panels(result)
    return [_save(fig, path, force=force) for fig, path in zip(figures, targets, strict=True)]


def _thesis_panels(r) -> list[Figure]:
    t = r.time
    z = r.gyro_angle / DEG
    return [
        _panel("Measurement Data", "Time (s)", "Measurement (deg)", [(t, z, MATLAB_BLUE)]),
        _panel(
            "Measurement Data with Least Squares Line",
            "Time (s)",
            "Measurement (deg)",
            [(t, z, MATLAB_BLUE), (t, r.line / DEG, "r")],
            legend=["Measured data", "LSM line"],
            legend_loc="upper left",
        ),
        _panel("Periodic Error", "Time (s)", "Difference (err), deg", [(t, r.error / DEG, MATLAB_BLUE)]),
        _panel(
            "Approximated Periodic Error",
            "Time (s)",
            "Error (deg)",
            [(t, r.error / DEG, MATLAB_BLUE), (t, r.approximation / DEG, MATLAB_ORANGE)],
            legend=["Periodic Error", "Approximated Periodic Error"],
        ),
        _panel(
            f"Subtracted value of the sinusoidal function (ratio {r.figure_of_merit:.4g})",
            "Time (s)",
            "Error (deg)",
            [(t, r.residual / DEG, MATLAB_BLUE)],
        ),
        _panel("Measurement Correction", "Time (s)", "Measurement (deg)", [(t, r.corrected / DEG, MATLAB_BLUE)]),
    ]


def _lsq_panels(r) -> list[Figure]:
    t = r.time
    z = r.gyro_angle / DEG
    ref = np.isfinite(r.table_angle)
    error = np.where(ref, r.gyro_angle - r.table_angle, np.nan) / DEG
    return [
        _panel("Measurement Data", "Time (s)", "Measurement (deg)", [(t, z, MATLAB_BLUE)]),
        _panel(
            "Measurement Data with Table Reference",
            "Time (s)",
            "Measurement (deg)",
            [(t, z, MATLAB_BLUE), (t, r.table_angle / DEG, "r")],
            legend=["Measured data", "Table angle"],
            legend_loc="upper left",
        ),
        _panel("Angle Error on the Reference (gyro - table)", "Time (s)", "Error (deg)", [(t, error, MATLAB_BLUE)]),
        _panel(
            "Angle Error and the Physics Model (lsq)",
            "Time (s)",
            "Error (deg)",
            [(t, error, MATLAB_BLUE), (t, r.modelled_error / DEG, MATLAB_ORANGE)],
            legend=["Angle error", "Model e(t), DESIGN 2.4"],
        ),
        _panel("Residual after the Physics Model", "Time (s)", "Error (deg)", [(t, r.residual / DEG, MATLAB_BLUE)]),
        _panel("Measurement Correction (lsq)", "Time (s)", "Measurement (deg)", [(t, r.corrected / DEG, MATLAB_BLUE)]),
    ]


_PANELS = {"batch": _thesis_panels, "lsq": _lsq_panels}
"""The six thesis figures, drawn per method from the method's own quantities."""


def rate_sweep_figure(
    rates_deg_s: np.ndarray,
    series: dict,
    path: str | Path,
    *,
    sigmas: dict | None = None,
    force: bool = False,
    title: str = "Periodic error amplitude against table rate",
) -> Path:
    """Fitted periodic-error amplitude against table rate, log-log, with the closed form.

    Parameters
    ----------
    rates_deg_s : array_like, shape (M,)
        Table rates, deg/s.
    series : dict of str to array_like, shape (M,)
        Amplitudes in deg, by legend label. The label starting with
        ``"closed form"`` is drawn as a line and is the reference of the
        lower panel (fitted / closed form - 1, in percent); the others are
        markers.
    path : str or Path
        PNG to write.
    sigmas : dict of str to array_like, optional
        1-sigma of some series (deg), drawn as error bars in the lower panel.
    force : bool
        Replace an existing file.
    title : str
        Figure title.

    Returns
    -------
    Path
    """
    from matplotlib.ticker import NullFormatter, ScalarFormatter

    rates = np.asarray(rates_deg_s, dtype=float)
    sigmas = sigmas or {}
    fig = new_figure((6.4, 7.0))
    ax, ax_ratio = fig.subplots(2, 1, sharex=True, gridspec_kw={"height_ratios": [3, 2]})
    closed = next((np.asarray(v, float) for k, v in series.items() if k.startswith("closed form")), None)
    markers = iter("osD^v<>")
    for label, values in series.items():
        values = np.asarray(values, dtype=float)
        if label.startswith("closed form"):
            ax.plot(rates, values, "k-", linewidth=2, label=label)
            continue
        marker = next(markers)
        (line,) = ax.plot(rates, values, marker, markersize=6, fillstyle="none", label=label)
        if closed is not None:
            rel = 100.0 * (values / closed - 1.0)
            err = 100.0 * np.asarray(sigmas[label], float) / closed if label in sigmas else None
            ax_ratio.errorbar(
                rates,
                rel,
                yerr=err,
                fmt=marker + "-",
                color=line.get_color(),
                markersize=6,
                fillstyle="none",
                capsize=3,
                linewidth=1,
            )
    ax.set_xscale("log")
    ax.set_yscale("log")
    ax.set_ylabel("Amplitude (deg)")
    ax.set_title(title)
    ax.grid(True, which="both", alpha=0.5)
    ax.legend(fontsize=8)
    ax_ratio.axhline(0.0, color="k", linewidth=1)
    ax_ratio.set_ylabel("fitted / closed form - 1 (%)")
    ax_ratio.grid(True, which="both", alpha=0.5)
    ax_ratio.set_xlabel("Table rate (deg/s)")
    ax_ratio.set_xticks(rates)
    ax_ratio.xaxis.set_major_formatter(ScalarFormatter())
    ax_ratio.xaxis.set_minor_formatter(NullFormatter())
    fig.tight_layout()
    return _save(fig, Path(path), force=force)


def shade_reference(ax: Axes, time: np.ndarray, mask: np.ndarray) -> None:
    """Shade the reference segments (runs of True in ``mask``) of a time axis.

    Parameters
    ----------
    ax : matplotlib.axes.Axes
        The axes, with time on x.
    time : ndarray, shape (N,)
        Sample times, s.
    mask : ndarray of bool, shape (N,)
        True on reference samples.
    """
    edges = np.flatnonzero(np.diff(np.concatenate([[0], np.asarray(mask).astype(int), [0]])))
    for a, b in zip(edges[::2], edges[1::2], strict=True):
        ax.axvspan(time[a], time[b - 1], color="gold", alpha=0.15, lw=0)


def sigma_bands(
    ax: Axes,
    x: np.ndarray,
    center: np.ndarray | float,
    sigma: np.ndarray,
    *,
    color: str | tuple = "C0",
    levels: tuple[float, ...] = (1.0, 3.0),
    label: str | None = "{n:g} sigma",
) -> None:
    """Shade center +- n sigma for each n of ``levels``, lighter for wider bands.

    Parameters
    ----------
    ax : matplotlib.axes.Axes
        Where to draw.
    x : ndarray, shape (N,)
        Abscissa.
    center : ndarray, shape (N,), or float
        Middle of the bands (0 for an error against its own sigma).
    sigma : ndarray, shape (N,)
        1 sigma, in the units of ``center``.
    color : str or tuple
        Fill colour.
    levels : tuple of float
        The multiples n of sigma, innermost first.
    label : str or None
        Legend label, formatted with ``n``; None for no legend entry.
    """
    center = np.broadcast_to(np.asarray(center, dtype=float), np.shape(x))
    for i, n in enumerate(levels):
        alpha = 0.35 / (i + 1)
        ax.fill_between(
            x,
            center - n * sigma,
            center + n * sigma,
            color=color,
            alpha=alpha,
            lw=0,
            label=None if label is None else label.format(n=n),
        )


def panel_note(ax: Axes, text: str, *, loc: str = "upper left") -> None:
    """Write a boxed note inside the axes (a fact the reader must not miss, such as a curve off scale).

    Parameters
    ----------
    ax : matplotlib.axes.Axes
        The panel.
    text : str
        The note (may span lines).
    loc : {"upper left", "lower left"}
        Corner.
    """
    y, va = (0.97, "top") if loc == "upper left" else (0.03, "bottom")
    ax.text(
        0.01,
        y,
        text,
        transform=ax.transAxes,
        ha="left",
        va=va,
        fontsize=8,
        bbox={"boxstyle": "round", "facecolor": "#fff6e0", "edgecolor": "#e0a000", "alpha": 0.95},
    )


def allan_axes(ax: Axes, curves: Mapping[str, AllanDeviation], terms: Mapping[str, NoiseTerms] | None = None) -> None:
    """Allan deviations on log-log axes (deg/h against tau), with the IEEE 952 read-off marks.

    Parameters
    ----------
    ax : matplotlib.axes.Axes
        Where to draw.
    curves : dict of str to AllanDeviation
        By legend label.
    terms : dict of str to NoiseTerms, optional
        The read-off of some curves (same labels), written into their legend
        entries: the angle random walk's slope -1/2 line N / sqrt(tau)
        dashed, and the bias-instability minimum 0.664 B as a large dot
        (open when it is only a bound).
    """
    from cvgnav.allan import BIAS_INSTABILITY_FACTOR
    from cvgnav.units import DEG_PER_H

    terms = terms or {}
    for i, (label, adev) in enumerate(curves.items()):
        color = f"C{i}"
        sigma = adev.deviation / DEG_PER_H
        read = terms.get(label)
        text = label if read is None else f"{label}: {read.describe()}"
        # a marker of its own, placed apart from the others', so that two equal curves both show
        ax.plot(
            adev.tau,
            sigma,
            "-",
            marker="osD^v"[i % 5],
            markevery=(i % 3, 3),
            ms=4.5,
            fillstyle="none",
            color=color,
            lw=1.4,
            zorder=2 + i,
            label=text,
        )
        spread = adev.relative_error
        ax.fill_between(adev.tau, sigma * (1 - spread), sigma * (1 + spread), color=color, alpha=0.15, lw=0)
        if read is None:
            continue
        if read.angle_random_walk is not None:
            ax.plot(adev.tau, read.angle_random_walk / np.sqrt(adev.tau) / DEG_PER_H, "--", color=color, lw=0.8)
        floor = read.bias_instability * BIAS_INSTABILITY_FACTOR / DEG_PER_H
        ax.plot(
            [read.bias_instability_tau],
            [floor],
            "o",
            color=color,
            ms=7,
            zorder=10,
            fillstyle="none" if read.bias_instability_bound else "full",
        )
    ax.axvline(1.0, color="0.5", lw=0.8, ls=":")
    ax.set_xscale("log")
    ax.set_yscale("log")
    ax.set_xlabel(r"averaging time $\tau$, s")
    ax.set_ylabel(r"Allan deviation $\sigma(\tau)$, deg/h")
    ax.grid(True, which="both", alpha=0.3)
    ax.legend(fontsize=7.5, loc="lower left")
