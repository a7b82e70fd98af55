"""Plotting functions: the thesis's figures 3.2 to 3.7 and the batch experiments' figures.

Every function draws on its own :class:`matplotlib.figure.Figure` (Agg
canvas, no pyplot state), writes PNG through a temporary file renamed into
place, and refuses to replace an existing file unless ``force`` is given.
Angles are plotted in degrees.
"""

from __future__ import annotations

import os
import tempfile
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np
from matplotlib.axes import Axes
from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.figure import Figure

from cvgnav.errors import InputError
from cvgnav.units import DEG

if TYPE_CHECKING:  # pragma: no cover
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


def _new_figure(size=(6.4, 4.8)) -> Figure:
    fig = Figure(figsize=size, dpi=120)
    FigureCanvasAgg(fig)
    return fig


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
    fig = _new_figure()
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
    fig = _new_figure((6.4, 7.0))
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
