"""Compare the correction methods on one log: thesis batch, physics least squares, EKF.

Every method corrects the same log; each is scored by the RMS of its
corrected angle minus the table reference on the reference samples (and,
when the simulator's truth is beside the log, minus the true case angle on
every sample). ``rms_detrended`` forgives each method a line (offset and
rate error) against the reference, to show the periodic part alone. The
improvement ratio is the uncorrected gyro's RMS over the
method's; ``vs_thesis`` is the thesis method's RMS over the method's.

The thesis method uses no reference (DESIGN 3): its line through the gyro
angle keeps the second-order scale-factor error -1/2 (Delta(1/tau)/(2k Omega))^2,
which the reference exposes. That is the method as published, not a straw man.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np
import pandas as pd

from cvgnav.errors import InputError
from cvgnav.units import DEG

if TYPE_CHECKING:  # pragma: no cover
    from matplotlib.figure import Figure

    from cvgnav.ekf import EkfSettings
    from cvgnav.logio import TurntableLog

METHOD_LABELS = {"batch": "thesis batch", "lsq": "least squares", "ekf": "EKF"}
"""How figures name the methods."""
METHOD_COLOURS = {"batch": "tab:orange", "lsq": "tab:green", "ekf": "tab:blue"}
"""One colour per method, in every figure."""


@dataclass(frozen=True, eq=False)
class MethodScore:
    """One method's result on the log (SI inside, degrees in :meth:`Comparison.to_frame`).

    Attributes
    ----------
    method : str
    corrected : ndarray, shape (N,) or None
        Corrected case angle, rad (None when the method failed).
    sigma : ndarray or None
        Its 1 sigma, rad, when the method gives one.
    summary : dict
        The method's flat summary (DESIGN 5.2 keys).
    error : str or None
        Why the method could not run on this log (or its warnings).
    result : CorrectionResult or None
        The method's full result, for figures that need more than the angle.
    """

    method: str
    corrected: np.ndarray | None
    sigma: np.ndarray | None
    summary: dict
    error: str | None = None
    result: object | None = None


def _rms(values: np.ndarray) -> float:
    values = values[np.isfinite(values)]
    return float(np.sqrt(np.mean(values**2))) if values.size else float("nan")


def _rms_detrended(time: np.ndarray, residual: np.ndarray) -> float:
    """RMS after removing the least-squares line through the residual (offset and slope forgiven)."""
    ok = np.isfinite(residual)
    if np.count_nonzero(ok) < 3:
        return float("nan")
    A = np.column_stack([np.ones(np.count_nonzero(ok)), time[ok] - time[ok].mean()])
    coef, *_ = np.linalg.lstsq(A, residual[ok], rcond=None)
    return _rms(residual[ok] - A @ coef)


@dataclass(frozen=True, eq=False)
class Comparison:
    """Scores of every method on one log.

    Attributes
    ----------
    time, gyro_angle, table_angle : ndarray, shape (N,)
        s, rad, rad (NaN outside reference).
    true_angle : ndarray or None
        The simulator's true case angle, rad, when known.
    scores : tuple of MethodScore
    log_name : str
    """

    time: np.ndarray
    gyro_angle: np.ndarray
    table_angle: np.ndarray
    true_angle: np.ndarray | None
    scores: tuple
    log_name: str

    @property
    def scored_against(self) -> str | None:
        """What the improvement, detrended RMS and vs_thesis are measured against.

        Returns
        -------
        str or None
            ``"reference"`` when the log has reference samples, else ``"truth"``
            when the simulator's sidecar truth is beside it, else None (nothing
            to score against: the table then carries the estimates only).
        """
        if np.any(np.isfinite(self.table_angle)):
            return "reference"
        return "truth" if self.true_angle is not None else None

    def _against(self) -> np.ndarray | None:
        return {"reference": self.table_angle, "truth": self.true_angle}.get(self.scored_against)

    def _row(self, name, corrected, summary, error):
        against = self._against()
        row = {"method": name}
        if corrected is None:
            row["note"] = error
            return row
        row["rms_vs_reference_deg"] = _rms(corrected - self.table_angle) / DEG
        if self.true_angle is not None:
            row["rms_vs_truth_deg"] = _rms(corrected - self.true_angle) / DEG
        if against is not None:
            raw, own = _rms(self.gyro_angle - against), _rms(corrected - against)
            row["improvement"] = raw / own if own > 0 else math.inf
            row["rms_detrended_deg"] = _rms_detrended(self.time, corrected - against) / DEG
        else:
            row["improvement"] = row["rms_detrended_deg"] = float("nan")
        for key in (
            "damping_mismatch_per_s",
            "damping_mismatch_sigma_per_s",
            "theta_tau_deg",
            "theta_tau_sigma_deg",
            "drift_deg_per_h",
            "drift_sigma_deg_per_h",
        ):
            value = summary.get(key)
            row[key] = float(value) if value is not None else float("nan")
        row["note"] = error or ""
        return row

    def to_frame(self) -> pd.DataFrame:
        """One row per method (and the uncorrected gyro): RMS in deg, ratios, estimated parameters.

        Returns
        -------
        DataFrame
            Indexed by method. ``rms_vs_reference_deg`` (NaN without reference),
            ``rms_vs_truth_deg`` when the sidecar truth is known; ``improvement``,
            ``vs_thesis`` and ``rms_detrended_deg`` against :attr:`scored_against`
            (NaN when there is nothing to score against); the estimates; ``note``.
        """
        rows = [self._row("gyro (uncorrected)", self.gyro_angle, {}, None)]
        rows += [self._row(s.method, s.corrected, s.summary, s.error) for s in self.scores]
        frame = pd.DataFrame(rows).set_index("method")
        column = "rms_vs_truth_deg" if self.scored_against == "truth" else "rms_vs_reference_deg"
        if column in frame:
            thesis = frame[column].get("batch", float("nan"))
            frame.insert(frame.columns.get_loc("improvement") + 1, "vs_thesis", thesis / frame[column])
        return frame

    def format_table(self) -> str:
        """The table as aligned text for the terminal, notes as footnotes below it.

        Returns
        -------
        str
            The log's name, then one row per method: RMS against the reference
            (and the truth), RMS detrended (a line against the reference
            forgiven), the ratios and the estimated parameters with their 1 sigma.
        """
        frame = self.to_frame()
        has_truth = "rms_vs_truth_deg" in frame
        has_ref = self.scored_against == "reference"
        head = [
            "method",
            "RMS vs ref" if has_ref else None,
            "RMS vs truth" if has_truth else None,
            "RMS detrended",
            "improvement",
            "vs thesis",
            "Delta(1/tau) 1/s",
            "theta_tau deg",
            "drift deg/h",
        ]
        head = [h for h in head if h is not None]
        units = ["", "deg" if has_ref else None, "deg" if has_truth else None, "deg", "x", "x"] + ["+- 1 sigma"] * 3
        units = [u for u in units if u is not None]

        def num(value, fmt):
            return "-" if value is None or not np.isfinite(value) else format(value, fmt)

        def pm(row, key, sigma_key, fmt):
            v, sv = row.get(key), row.get(sigma_key)
            if v is None or not np.isfinite(v):
                return "-"
            return f"{format(v, fmt)} +- {num(sv, '.2g')}"

        rows, notes = [], []
        for name, row in frame.iterrows():
            row = row.to_dict()
            label = name
            if row.get("note"):
                notes.append(row["note"])
                label = f"{name} [{len(notes)}]"
            cells = [label] + ([num(row.get("rms_vs_reference_deg"), ".4f")] if has_ref else [])
            if has_truth:
                cells.append(num(row.get("rms_vs_truth_deg"), ".4f"))
            cells += [
                num(row.get("rms_detrended_deg"), ".4f"),
                num(row.get("improvement"), ".3g"),
                num(row.get("vs_thesis"), ".3g"),
                pm(row, "damping_mismatch_per_s", "damping_mismatch_sigma_per_s", ".5f"),
                pm(row, "theta_tau_deg", "theta_tau_sigma_deg", ".2f"),
                pm(row, "drift_deg_per_h", "drift_sigma_deg_per_h", ".3g"),
            ]
            rows.append(cells)
        widths = [max(len(str(r[i])) for r in [head, units] + rows) for i in range(len(head))]

        def line(cells):
            return "  ".join(
                str(c).ljust(w) if i == 0 else str(c).rjust(w)
                for i, (c, w) in enumerate(zip(cells, widths, strict=True))
            )

        out = [self.log_name]
        if not has_ref:
            out.append(self.scoring_words())
        out += [line(head), line(units), "  ".join("-" * w for w in widths)]
        out += [line(r) for r in rows]
        for i, note in enumerate(notes, start=1):
            out.append(f"[{i}] {note}")
        return "\n".join(out)

    def scoring_words(self) -> str:
        """One line: what the errors, the improvement and the detrended RMS are measured against.

        Returns
        -------
        str
            Plain text, for the terminal table and the report.
        """
        if self.scored_against == "reference":
            words = "scored against the table reference on its samples"
            return words + (" (and the simulator's truth on every sample)" if self.true_angle is not None else "")
        if self.scored_against == "truth":
            return (
                "no table reference in this log: scored against the simulator's true case angle "
                "(the sidecar truth) on every sample"
            )
        return (
            "no table reference and no simulator truth: nothing to score the corrected angle against; "
            "the estimates only"
        )

    def figure(self) -> Figure:
        """Overlay of every method's error, full scale and zoomed (see :meth:`plot`).

        Returns
        -------
        matplotlib.figure.Figure
            Two panels; a method off a panel's scale is named in a note in
            that panel (and, when not drawn at all, in the legend).
        """
        from cvgnav.plots import new_figure, panel_note, shade_reference

        ref = np.isfinite(self.table_angle)
        if self.true_angle is not None:
            against, shown, what = self.true_angle, np.ones_like(ref), "truth"
        else:
            against, shown, what = self.table_angle, ref, "reference"
        fig = new_figure((10, 7), dpi=110)
        axes = fig.subplots(2, 1, sharex=True)
        if not shown.any():
            for ax in axes:
                panel_note(ax, self.scoring_words())
            axes[0].set_title(f"{Path(self.log_name).name}: no error to draw")
            return fig
        raw = (self.gyro_angle - against) / DEG
        axes[0].plot(self.time[shown], raw[shown], color="0.6", lw=0.6, label="gyro (uncorrected)")
        # bottom panel: 0.5 s running means, so that the systematic residual shows under the noise
        dt = float(np.median(np.diff(self.time))) if self.time.size > 1 else 1.0
        width = max(1, int(round(0.5 / dt)))
        kernel = np.ones(width) / width
        counts = np.convolve(shown.astype(float), kernel, mode="same")
        top = 1.5 * max(np.nanmax(np.abs(raw[shown])), 1e-9)
        means, spread, off = {}, [], ([], [])
        for s in self.scores:
            label = METHOD_LABELS.get(s.method, s.method)
            if s.corrected is None:
                off[0].append(f"{label}: did not run")
                continue
            err = (s.corrected - against) / DEG
            if np.nanmax(np.abs(err[shown])) > top:
                # a method far worse than the uncorrected gyro would hide the others: named, not drawn
                rms = _rms(err[shown])
                text = f"{label}: off scale (RMS {rms:.3g} deg), not drawn"
                axes[0].plot([], [], color=METHOD_COLOURS.get(s.method), lw=0.6, label=text)
                off[0].append(text)
                off[1].append(text)
                continue
            axes[0].plot(self.time[shown], err[shown], color=METHOD_COLOURS.get(s.method), lw=0.6, label=label)
            with np.errstate(invalid="ignore", divide="ignore"):
                mean = np.convolve(np.where(shown, err, 0.0), kernel, mode="same") / counts
            mean[counts < 0.999] = np.nan
            means[s.method] = (label, mean)
            axes[1].plot(self.time, mean, color=METHOD_COLOURS.get(s.method), lw=1.0, label=f"{label}, 0.5 s mean")
            if s.method != "batch":
                spread.append(np.nanpercentile(np.abs(mean), 99.5))
        axes[0].set_ylim(-top, top)
        if spread:
            zoom = 3.0 * max(spread)
            axes[1].set_ylim(-zoom, zoom)
            for label, mean in means.values():
                peak = np.nanmax(np.abs(mean))
                if peak > zoom:
                    off[1].append(f"{label}: off scale (0.5 s mean up to {peak:.3g} deg), clipped")
        for ax, notes in zip(axes, off, strict=True):
            shade_reference(ax, self.time, ref)
            ax.grid(alpha=0.3)
            if notes:
                panel_note(ax, "\n".join(notes))
        axes[0].set_ylabel(f"corrected - {what}, deg")
        axes[1].set_ylabel("0.5 s running mean, deg")
        axes[1].set_xlabel("time, s  (shaded: reference segments)")
        title = f"{Path(self.log_name).name}: correction methods against the {what}"
        if not ref.any():
            title += " (the sidecar's; the log has no reference)"
        axes[0].set_title(title)
        axes[0].legend(loc="upper right", fontsize=8)
        axes[1].legend(loc="upper right", fontsize=8)
        fig.tight_layout()
        return fig

    def plot(self, path: str | Path, *, force: bool = False) -> Path:
        """Overlay of every method's error, full scale and zoomed; PNG at ``path``.

        The error is against the simulator's truth over the whole run when
        the log has it (so the correction between reference segments shows),
        else against the table reference on the reference samples. Reference
        segments are shaded. Every method off a panel's scale is named in that
        panel (:meth:`figure`).

        Parameters
        ----------
        path : str or Path
            The PNG to write.
        force : bool
            Replace an existing file.

        Returns
        -------
        Path
            The file written.
        """
        from cvgnav.outputs import _atomic_write, check_writable

        check_writable([path], force=force)
        fig = self.figure()
        _atomic_write(Path(path), lambda tmp: fig.savefig(tmp, format="png"))
        return Path(path)


def compare_results(log: TurntableLog, results: dict) -> Comparison:
    """Score results that the methods already produced on ``log``.

    Parameters
    ----------
    log : TurntableLog
        The log the results correct; its reference (and simulator truth, when
        present) is what they are scored against.
    results : dict
        Method name to a :class:`~cvgnav.results.CorrectionResult`, or to the
        exception that says why the method could not run (from
        :func:`cvgnav.workflow.run_methods`).

    Returns
    -------
    Comparison
    """
    scores = []
    for name, result in results.items():
        if isinstance(result, Exception):
            scores.append(MethodScore(name, None, None, {}, error=str(result)))
            continue
        sigma = result.corrected_angle_sigma
        note = "; ".join(result.warnings) or None
        scores.append(MethodScore(name, result.corrected_angle, sigma, result.summary(), error=note, result=result))
    return Comparison(
        time=log.time,
        gyro_angle=log.gyro_angle,
        table_angle=log.table_angle,
        true_angle=log.true_case_angle(),
        scores=tuple(scores),
        log_name=log.name,
    )


def compare_log(
    log: TurntableLog, *, bryan_factor: float | None = None, ekf_settings: EkfSettings | None = None
) -> Comparison:
    """Run the thesis batch method, the least squares and the EKF on ``log`` and score them.

    Every method runs once, with the same Bryan factor
    (:func:`cvgnav.workflow.run_methods`).

    Parameters
    ----------
    log : TurntableLog
        The log. Without reference samples the methods that need them (lsq)
        are skipped with a one-line note, the filter runs on the loops'
        efforts or stationary rows, and the scores are against the
        simulator's truth when the sidecar has it (:attr:`Comparison.scored_against`).
    bryan_factor : float, optional
        k, default as :func:`cvgnav.workflow.resolve_bryan_factor` gives it.
    ekf_settings : EkfSettings, optional
        Filter knobs.

    Returns
    -------
    Comparison
    """
    from cvgnav.workflow import run_methods

    results = run_methods(log, bryan_factor=bryan_factor, settings=ekf_settings)
    if not np.any(log.reference_mask):
        if isinstance(results.get("ekf"), InputError):
            raise InputError(
                f"{log.name}: no reference samples (table_angle_deg is empty or absent) and no loop efforts "
                "(amplitude_control_per_s, quadrature_control_per_s) or stationary rows: comparing the methods "
                "needs one of them"
            )
        for name in ("lsq",):
            if isinstance(results.get(name), InputError):
                results[name] = InputError(f"skipped: {name} needs reference samples and this log has none")
    return compare_results(log, results)
