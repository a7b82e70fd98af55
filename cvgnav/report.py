"""``cvgnav report LOG --out REPORT.html``: one self-contained HTML page about a log.

What the log is (samples, rate, reference coverage, Bryan factor and where it
came from), what each correction method makes of it (the
:mod:`cvgnav.compare` table), and pictures: the run itself, every method's
error, the filter's estimate of the damping mismatch converging, and the
periodic error against the pattern angle. Figures are PNG embedded as
base64, styles inline: the file can be mailed or archived as it is.
"""

from __future__ import annotations

import base64
import html
import io
import math
import tempfile
from dataclasses import dataclass
from datetime import datetime, timezone
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np

from cvgnav import __version__
from cvgnav.units import DEG, DEG_PER_H

if TYPE_CHECKING:  # pragma: no cover
    from cvgnav.logio import TurntableLog

STYLE = """
body { font-family: -apple-system, 'Segoe UI', Helvetica, Arial, sans-serif; margin: 2em auto; max-width: 1100px;
       color: #222; line-height: 1.45; padding: 0 1em; }
h1 { font-size: 1.6em; border-bottom: 2px solid #346; padding-bottom: .2em; }
h2 { font-size: 1.2em; margin-top: 1.8em; color: #346; }
table { border-collapse: collapse; margin: .6em 0; font-size: .9em; }
th, td { padding: .25em .7em; border-bottom: 1px solid #ddd; }
th { background: #eef2f6; text-align: left; }
td.num { text-align: right; font-variant-numeric: tabular-nums; font-family: ui-monospace, Menlo, monospace; }
.warn { background: #fff6e0; border-left: 4px solid #e0a000; padding: .4em .8em; margin: .4em 0; }
img { max-width: 100%; border: 1px solid #eee; margin: .5em 0; }
.small { color: #666; font-size: .85em; }
"""


def _png(fig) -> str:
    import matplotlib.pyplot as plt

    buffer = io.BytesIO()
    fig.savefig(buffer, format="png", dpi=100)
    plt.close(fig)
    return base64.b64encode(buffer.getvalue()).decode("ascii")


def _img(data: str, alt: str) -> str:
    return f'<img alt="{html.escape(alt)}" src="data:image/png;base64,{data}">'


def _fmt(value, digits: int = 4) -> str:
    if value is None or (isinstance(value, float) and not math.isfinite(value)):
        return "&ndash;"
    if isinstance(value, (bool, np.bool_)):
        return "yes" if value else "no"
    if isinstance(value, (int, np.integer)):
        return f"{int(value):,}"
    if isinstance(value, (float, np.floating)):
        return f"{value:.{digits}g}"
    return html.escape(str(value))


def _table(header, rows, numeric_from: int = 1) -> str:
    head = "".join(f"<th>{html.escape(h)}</th>" for h in header)
    body = []
    for row in rows:
        cells = []
        for i, cell in enumerate(row):
            cls = ' class="num"' if i >= numeric_from else ""
            cells.append(f"<td{cls}>{cell}</td>")
        body.append("<tr>" + "".join(cells) + "</tr>")
    return f"<table><tr>{head}</tr>{''.join(body)}</table>"


@dataclass(frozen=True, eq=False)
class Report:
    """A rendered report: ``html`` is the whole page."""

    html: str
    log_name: str

    def save(self, path: str | Path, *, force: bool = False) -> Path:
        """Write the page atomically; never over an existing file without ``force``.

        Parameters
        ----------
        path : str or Path
            The HTML file.
        force : bool
            Replace an existing file.

        Returns
        -------
        Path
            The file written.
        """
        from cvgnav.logio import _atomic_write, check_writable

        path = Path(path)
        check_writable([path], force=force)
        _atomic_write(path, lambda tmp: tmp.write_text(self.html, encoding="utf-8"))
        return path


def _overview_figure(log) -> str:
    import matplotlib.pyplot as plt

    t = log.time
    ref = log.reference_mask
    fig, axes = plt.subplots(2, 1, figsize=(10, 5.5), sharex=True)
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
    from cvgnav.plots import shade_reference

    for ax in axes:
        shade_reference(ax, t, ref)
        ax.grid(alpha=0.3)
    fig.tight_layout()
    return _png(fig)


def _convergence_figure(ekf_frame, truth_params, k: float) -> str:
    import matplotlib.pyplot as plt

    t = ekf_frame["time_s"].to_numpy()
    c = ekf_frame["damping_mismatch_cos_per_s"].to_numpy()
    s = ekf_frame["damping_mismatch_sin_per_s"].to_numpy()
    sc = ekf_frame["damping_mismatch_cos_sigma_per_s"].to_numpy()
    ss = ekf_frame["damping_mismatch_sin_sigma_per_s"].to_numpy()
    amp = np.hypot(c, s)
    sig = np.sqrt(0.5 * (sc**2 + ss**2))
    theta = 0.5 * np.degrees(np.arctan2(s, c))
    with np.errstate(divide="ignore", invalid="ignore"):
        theta_sig = np.degrees(np.where(amp > 0, sig / (2 * amp), np.nan))
    fig, axes = plt.subplots(1, 2, figsize=(10, 3.6))
    axes[0].plot(t, amp, color="C0", label="EKF estimate")
    axes[0].fill_between(t, amp - 3 * sig, amp + 3 * sig, color="C0", alpha=0.2, label="3 sigma")
    axes[1].plot(t, theta, color="C0")
    axes[1].fill_between(t, theta - 3 * theta_sig, theta + 3 * theta_sig, color="C0", alpha=0.2)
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
    fig.tight_layout()
    return _png(fig)


def _pattern_figure(log, k: float, lsq_summary) -> str:
    """Error rate against the pattern angle: the periodic bias is a function of theta, not of time."""
    import matplotlib.pyplot as plt

    ref = log.reference_mask
    t = log.time
    theta = log.pattern_angle(k)
    err = log.gyro_angle - log.table_angle
    width = max(2, int(round(0.2 / max(float(np.median(np.diff(t))), 1e-9))))
    idx = np.flatnonzero(ref)
    fig, ax = plt.subplots(figsize=(7, 3.8))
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
        phase = np.degrees(np.mod(mid, np.pi))
        ax.plot(phase, rate / DEG * 3600, ".", ms=2, alpha=0.5, label="measured (0.2 s blocks)")
        if lsq_summary and lsq_summary.get("damping_mismatch_per_s") is not None:
            amp = lsq_summary["damping_mismatch_per_s"]
            th = math.radians(lsq_summary["theta_tau_deg"])
            drift = (lsq_summary.get("drift_deg_per_h") or 0.0) * DEG_PER_H
            grid = np.linspace(0, np.pi, 361)
            model = -amp / (2 * k) * np.sin(2 * (grid - th)) + drift
            ax.plot(
                np.degrees(grid),
                model / DEG * 3600,
                color="C3",
                lw=1.5,
                label=r"lsq model $-\Delta(1/\tau)/(2k)\,\sin 2(\theta-\theta_\tau) + D$",
            )
        ax.legend(fontsize=8)
    ax.set_xlabel(r"pattern angle $\theta$ mod 180, deg")
    ax.set_ylabel("error rate, deg/h")
    ax.set_title("The bias lives in the pattern angle")
    ax.grid(alpha=0.3)
    fig.tight_layout()
    return _png(fig)


def build_report(log: TurntableLog, *, bryan_factor: float | None = None) -> Report:
    """Run every method on ``log`` and render the report page.

    Parameters
    ----------
    log : TurntableLog
        Needs reference samples (the methods are scored against them).
    bryan_factor : float, optional
        k; default ``log.bryan_factor()`` (DESIGN 5.2).

    Returns
    -------
    Report
    """
    import matplotlib

    matplotlib.use("Agg")
    from cvgnav.compare import compare_log
    from cvgnav.workflow import resolve_bryan_factor

    k, k_source = resolve_bryan_factor(log, bryan_factor)
    comparison = compare_log(log, bryan_factor=bryan_factor)
    frame = comparison.to_frame()
    t = log.time
    dt = np.diff(t)
    ref = log.reference_mask
    parts = [
        f"<h1>cvgnav report: {html.escape(Path(log.name).name)}</h1>",
        f'<p class="small">cvgnav {__version__}, {datetime.now(timezone.utc).isoformat(timespec="seconds")}'
        f", log <code>{html.escape(log.name)}</code></p>",
    ]

    rows = [
        ("samples", _fmt(int(t.size))),
        ("duration", f"{_fmt(float(t[-1] - t[0]))} s"),
        (
            "sample rate (median)",
            f"{_fmt(1.0 / float(np.median(dt)))} Hz" + (" (irregular)" if np.ptp(dt) > 1e-6 * np.median(dt) else ""),
        ),
        ("mean gyro rate", f"{_fmt(float((log.gyro_angle[-1] - log.gyro_angle[0]) / (t[-1] - t[0]) / DEG))} deg/s"),
        ("reference samples", f"{_fmt(int(ref.sum()))} ({100 * ref.mean():.1f} %)"),
        ("Bryan factor k", f"{k:.6g} ({k_source})"),
        (
            "pattern angle",
            "logged (pattern_angle_deg)"
            if log.has_pattern_angle
            else "derived as -k &times; gyro angle (theta_tau relative to the first sample)",
        ),
    ]
    parts.append("<h2>The log</h2>" + _table(["", "value"], rows))
    parts.append(_img(_overview_figure(log), "the run"))

    parts.append("<h2>The corrections</h2>")
    parts.append(
        "<p>RMS of the corrected angle minus the table reference on the reference samples"
        + (", and minus the simulator's true case angle on every sample" if comparison.true_angle is not None else "")
        + ". <em>improvement</em> is the uncorrected gyro's RMS over the method's; "
        "<em>vs thesis</em> the thesis method's over the method's.</p>"
    )
    header = ["method", "RMS vs ref, deg"]
    has_truth = "rms_vs_truth_deg" in frame
    if has_truth:
        header.append("RMS vs truth, deg")
    header += ["improvement", "vs thesis", "Δ(1/τ), 1/s", "θ_τ, deg", "drift, deg/h"]
    rows, notes = [], []

    def pm(row, key, skey, digits):
        v, sv = row.get(key), row.get(skey)
        if v is None or not np.isfinite(v):
            return "&ndash;"
        return f"{_fmt(v, digits)} &plusmn; {_fmt(sv, 2)}"

    for name, row in frame.iterrows():
        row = row.to_dict()
        cells = [html.escape(str(name)), _fmt(row.get("rms_vs_reference_deg"))]
        if has_truth:
            cells.append(_fmt(row.get("rms_vs_truth_deg")))
        cells += [
            _fmt(row.get("improvement"), 3),
            _fmt(row.get("vs_thesis"), 3),
            pm(row, "damping_mismatch_per_s", "damping_mismatch_sigma_per_s", 5),
            pm(row, "theta_tau_deg", "theta_tau_sigma_deg", 4),
            pm(row, "drift_deg_per_h", "drift_sigma_deg_per_h", 3),
        ]
        rows.append(cells)
        if row.get("note"):
            notes.append(f"<b>{html.escape(str(name))}</b>: {html.escape(str(row['note']))}")
    parts.append(_table(header, rows))
    parts += [f'<div class="warn">{n}</div>' for n in notes]
    if log.params is not None:
        p = log.params
        parts.append(
            f'<p class="small">Simulated truth (sidecar): Δ(1/τ) = {p.damping_mismatch:.5g} 1/s, '
            f"θ_τ = {p.theta_tau / DEG:.4g} deg, drift = {p.drift / DEG_PER_H:.3g} deg/h, "
            f"readout noise {p.readout_noise / DEG:.3g} deg.</p>"
        )
    with tempfile.TemporaryDirectory() as tmp:
        png = comparison.plot(Path(tmp) / "compare.png")
        parts.append(_img(base64.b64encode(png.read_bytes()).decode("ascii"), "methods compared"))

    ekf_score = next((s for s in comparison.scores if s.method == "ekf" and s.corrected is not None), None)
    if ekf_score is not None:
        parts.append("<h2>The filter</h2>")
        parts.append(_img(_convergence_figure(ekf_score.result.to_frame(), log.params, k), "EKF convergence"))
    lsq = next((s.summary for s in comparison.scores if s.method == "lsq" and s.corrected is not None), None)
    parts.append("<h2>The periodic bias against the pattern angle</h2>")
    parts.append(_img(_pattern_figure(log, k, lsq), "error rate against pattern angle"))
    body = "\n".join(parts)
    page = (
        f"<!DOCTYPE html><html lang='en'><head><meta charset='utf-8'>"
        f"<title>cvgnav report: {html.escape(Path(log.name).name)}</title><style>{STYLE}</style></head>"
        f"<body>{body}</body></html>\n"
    )
    return Report(html=page, log_name=log.name)
