"""``cvgnav report LOG --out REPORT.html``: one self-contained HTML page about a log.

What the log is (samples, rate, reference coverage, Bryan factor and where it
came from) and the gyro's parameters; what each correction method makes of it
(the :mod:`cvgnav.compare` table and overlay), each method's corrected error
with the 1 sigma and 3 sigma band it reports; the filter: the error model it
used, its damping-mismatch estimate converging, every state with its 3 sigma
band and the simulator's value, the NIS over time against its chi-square
bounds with the verdict, the whiteness of its innovations; the Allan
deviation of the raw and corrected outputs with the IEEE 952 read-off; the
periodic error against the pattern angle. Every method runs once (one
:func:`cvgnav.compare.compare_log`). Figures (:mod:`cvgnav.report_figures`)
are PNG embedded as base64, styles inline: the file can be mailed or archived
as it is.
"""

from __future__ import annotations

import html
import math
from dataclasses import dataclass
from datetime import datetime, timezone
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np
from scipy import stats

from cvgnav import __version__
from cvgnav import report_figures as figures
from cvgnav.consistency import NisTest, chi2_bounds, nis_test
from cvgnav.errors import InputError
from cvgnav.plots import png_base64
from cvgnav.units import DEG, DEG_PER_H

if TYPE_CHECKING:  # pragma: no cover
    from cvgnav.compare import Comparison
    from cvgnav.ekf import EkfCorrection
    from cvgnav.logio import TurntableLog

STYLE = """
body { font-family: -apple-system, 'Segoe UI', Helvetica, Arial, sans-serif; margin: 2em auto; max-width: 1100px;
       color: #222; line-height: 1.45; padding: 0 1em; }
h1 { font-size: 1.6em; border-bottom: 2px solid #346; padding-bottom: .2em; }
h2 { font-size: 1.2em; margin-top: 1.8em; color: #346; }
table { border-collapse: collapse; margin: .6em 0; font-size: .9em; }
th, td { padding: .25em .7em; border-bottom: 1px solid #ddd; }
th { background: #eef2f6; text-align: left; }
td.num { text-align: right; white-space: nowrap; font-variant-numeric: tabular-nums;
         font-family: ui-monospace, Menlo, monospace; }
.warn { background: #fff6e0; border-left: 4px solid #e0a000; padding: .4em .8em; margin: .4em 0; }
img { max-width: 100%; border: 1px solid #eee; margin: .5em 0; }
.small { color: #666; font-size: .85em; }
.cols { display: flex; flex-wrap: wrap; gap: 0 2.5em; align-items: flex-start; }
"""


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


def _side_by_side(*tables: str) -> str:
    return '<div class="cols">' + "".join(tables) + "</div>"


def _halves(rows: list) -> tuple[list, list]:
    middle = (len(rows) + 1) // 2
    return rows[:middle], rows[middle:]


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
        from cvgnav.outputs import _atomic_write, check_writable

        path = Path(path)
        check_writable([path], force=force)
        _atomic_write(path, lambda tmp: tmp.write_text(self.html, encoding="utf-8"))
        return path


# --- the filter's evidence -----------------------------------------------------------------
MIN_UPDATES = figures.MIN_UPDATES
"""Fewest reference updates the NIS windows and the whiteness are computed from."""


def _updates(result: EkfCorrection, what: str) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Time, innovation y and its variance S of the updated samples, in order; refused when too few."""
    y, S, updated, _ = figures.measured_innovations(result.run)
    count = int(np.count_nonzero(updated))
    if count < MIN_UPDATES:
        raise InputError(f"{what} needs at least {MIN_UPDATES} reference updates, got {count}")
    return np.asarray(result.time)[updated], y[updated], S[updated]


@dataclass(frozen=True, eq=False)
class NisWindows:
    """The NIS y^2/S of the reference updates, averaged over consecutive windows.

    Attributes
    ----------
    time : ndarray, shape (M,)
        Mean sample time of each window, s.
    mean : ndarray, shape (M,)
        Mean NIS of each window.
    bounds : (float, float)
        Two-sided 95 % bounds of a window's mean, chi2.ppf(., W) / W.
    window : int
        Updates per window W.
    test : NisTest
        The whole run's test (:func:`cvgnav.consistency.nis_test`).
    """

    time: np.ndarray
    mean: np.ndarray
    bounds: tuple[float, float]
    window: int
    test: NisTest

    @property
    def fraction_inside(self) -> float:
        """Fraction of windows whose mean lies inside the bounds (about 0.95 when consistent)."""
        return float(np.mean((self.mean >= self.bounds[0]) & (self.mean <= self.bounds[1])))


def nis_windows(result: EkfCorrection, *, window: int | None = None) -> NisWindows:
    """Windowed mean NIS of a filter run on its reference samples.

    Parameters
    ----------
    result : EkfCorrection
        The filter's result (``run.innovation``, ``run.innovation_variance``, ``run.updated``).
    window : int, optional
        Updates per window; default a twentieth of the updates, between 20 and 500.

    Returns
    -------
    NisWindows

    Raises
    ------
    InputError
        Fewer than 20 updates.

    Notes
    -----
    nu_k = y_k^2 / S_k ~ chi2(1) for a consistent filter, so the mean of W of
    them lies in [chi2.ppf(0.025, W), chi2.ppf(0.975, W)] / W with probability 0.95.
    """
    time, y, S = _updates(result, "the NIS over time")
    count = y.size
    window = window or int(min(500, max(20, count // 20)))
    test = nis_test(y, S, window=window)
    nis = (y**2 / S)[: (count // window) * window]
    time = time[: nis.size]
    return NisWindows(
        time=time.reshape(-1, window).mean(axis=1),
        mean=nis.reshape(-1, window).mean(axis=1),
        bounds=chi2_bounds(1, window),
        window=window,
        test=test,
    )


@dataclass(frozen=True, eq=False)
class Whiteness:
    """Normalised autocorrelation of the normalised innovation sequence.

    Attributes
    ----------
    lags : ndarray of int, shape (L,)
        1 .. L, in updates.
    autocorrelation : ndarray, shape (L,)
        r_k = sum nu_i nu_{i+k} / sum nu_i^2 of the mean-removed sequence.
    band : float
        1.96 / sqrt(N): the 95 % band of r_k for a white sequence of N updates.
    samples : int
        N.
    """

    lags: np.ndarray
    autocorrelation: np.ndarray
    band: float
    samples: int

    @property
    def fraction_outside(self) -> float:
        """Fraction of lags with |r_k| beyond the band (about 0.05 for a white sequence)."""
        return float(np.mean(np.abs(self.autocorrelation) > self.band))

    @property
    def allowed_outside(self) -> int:
        """Most lags outside the band that a white sequence gives at 95 % (binomial(L, 0.05))."""
        return int(stats.binom.ppf(0.95, self.lags.size, 0.05))

    @property
    def ljung_box(self) -> tuple[float, float]:
        """The portmanteau statistic Q = N (N + 2) sum r_k^2 / (N - k) and its p-value against chi2(L)."""
        from cvgnav.innovations import ljung_box

        return ljung_box(self.autocorrelation, self.samples)

    @property
    def white(self) -> bool:
        """Whether the Ljung-Box test accepts whiteness at the 5 % level (p >= 0.05)."""
        return self.ljung_box[1] >= 0.05


def innovation_whiteness(result: EkfCorrection, *, max_lag: int | None = None) -> Whiteness:
    """Whiteness of a filter's normalised innovations y / sqrt(S), in update order.

    Parameters
    ----------
    result : EkfCorrection
        The filter's result.
    max_lag : int, optional
        Largest lag L, in updates; default min(50, N // 5).

    Returns
    -------
    Whiteness

    Raises
    ------
    InputError
        Fewer than 20 updates.

    Notes
    -----
    For an optimal filter the innovations are white (Bar-Shalom et al. 2001,
    sec. 5.4): r_k ~ N(0, 1/N), so 95 % of the lags lie within 1.96/sqrt(N),
    and the Ljung-Box statistic Q = N (N + 2) sum_k r_k^2 / (N - k) is
    chi2(L) (Ljung and Box 1978), the verdict of :attr:`Whiteness.white`.
    """
    _, y, S = _updates(result, "the innovation whiteness")
    nu = y / np.sqrt(S)
    nu = nu - nu.mean()
    max_lag = max_lag or int(min(50, nu.size // 5))
    lags = np.arange(1, max_lag + 1)
    power = float(np.dot(nu, nu))
    r = np.array([np.dot(nu[:-k], nu[k:]) / power for k in lags])
    return Whiteness(lags=lags, autocorrelation=r, band=1.96 / math.sqrt(nu.size), samples=int(nu.size))


def _pm(row: dict, key: str, sigma_key: str, digits: int) -> str:
    value, sigma = row.get(key), row.get(sigma_key)
    if value is None or not np.isfinite(value):
        return "&ndash;"
    return f"{_fmt(value, digits)} &plusmn; {_fmt(sigma, 2)}"


def _log_section(log: TurntableLog, k: float, k_source: str) -> list[str]:
    t, ref = log.time, log.reference_mask
    dt = np.diff(t)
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
    return ["<h2>The log</h2>", _table(["", "value"], rows), _img(figures.overview_figure(log), "the run")]


def _parameters_section(log: TurntableLog) -> list[str]:
    from cvgnav.params import SEED_GYRO

    if log.params is not None:
        params, source = log.params, "the simulator's sidecar: the truth this log was simulated with"
    else:
        params, source = SEED_GYRO, "no sidecar beside the log: the seed gyro's values, not this log's truth"
    rows = [(html.escape(label), _fmt(value, 6), html.escape(unit)) for label, value, unit in params.describe_rows()]
    return [
        "<h2>The gyro parameters</h2>",
        f'<p class="small">From {html.escape(source, quote=False)}.</p>',
        _side_by_side(*(_table(["parameter", "value", "unit"], half) for half in _halves(rows))),
    ]


def _corrections_section(log: TurntableLog, comparison: Comparison) -> list[str]:
    frame = comparison.to_frame()
    has_truth = "rms_vs_truth_deg" in frame
    has_ref = comparison.scored_against == "reference"
    against = {"reference": "the reference", "truth": "the sidecar truth"}.get(comparison.scored_against, "nothing")
    parts = [
        "<h2>The corrections</h2>",
        f"<p><b>Measured against:</b> {html.escape(comparison.scoring_words())}. "
        + ("RMS of the corrected angle minus the table reference on the reference samples" if has_ref else "RMS")
        + (("," if has_ref else " of the corrected angle") + " minus the simulator's true case angle on every sample")
        * has_truth
        + f"; <em>detrended</em> forgives each method a line against {against}. "
        "<em>improvement</em> is the uncorrected gyro's RMS over the method's; "
        "<em>vs thesis</em> the thesis method's over the method's.</p>",
    ]
    header = ["method"] + (["RMS vs ref, deg"] if has_ref else []) + (["RMS vs truth, deg"] if has_truth else [])
    header += ["RMS detrended, deg", "improvement", "vs thesis", "Δ(1/τ), 1/s", "θ_τ, deg", "drift, deg/h"]
    rows, notes = [], []
    for name, row in frame.iterrows():
        row = row.to_dict()
        cells = [html.escape(str(name))] + ([_fmt(row.get("rms_vs_reference_deg"))] if has_ref else [])
        if has_truth:
            cells.append(_fmt(row.get("rms_vs_truth_deg")))
        cells += [
            _fmt(row.get("rms_detrended_deg")),
            _fmt(row.get("improvement"), 3),
            _fmt(row.get("vs_thesis"), 3),
            _pm(row, "damping_mismatch_per_s", "damping_mismatch_sigma_per_s", 5),
            _pm(row, "theta_tau_deg", "theta_tau_sigma_deg", 4),
            _pm(row, "drift_deg_per_h", "drift_sigma_deg_per_h", 3),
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
    parts.append(_img(png_base64(comparison.figure()), "methods compared"))
    parts.append(
        "<p>Each method's corrected error with the band of the sigma it reports, against "
        + (
            "the simulator's true case angle (sidecar) on every sample"
            if has_truth
            else ("the reference (its own noise adds to it)" if has_ref else "nothing: no reference, no truth")
        )
        + ".</p>"
    )
    parts.append(_img(figures.method_errors_figure(comparison), "corrected error with its sigma bands"))
    return parts


def _error_model_rows(result: EkfCorrection) -> tuple[list[tuple[str, str]], list[tuple[str, str]]]:
    summary = result.summary()
    model = summary.get("error_model")
    source = "summary key error_model" if model is not None else "the model's state names (no error_model key)"
    model = result.model.state_names if model is None else model
    if isinstance(model, dict):
        rows = [(html.escape(str(key)), _fmt(value)) for key, value in model.items()]
    else:
        rows = [("states", html.escape(", ".join(str(name) for name in model)))]
    rows.insert(0, ("from", html.escape(source)))
    for key in ("consistent", "mean_nis", "readout_noise_deg", "readout_noise_estimated", "smoothed"):
        if key in summary:
            rows.append((key, _fmt(summary[key])))
    knobs = [
        (key.removeprefix("setting_"), _fmt(value)) for key, value in summary.items() if key.startswith("setting_")
    ]
    return rows, knobs


def _nis_verdict(windows: NisWindows, summary: dict, measured: str = "reference") -> str:
    test = windows.test
    low, high = test.bounds
    side = "inside" if test.inside else ("above" if test.mean > high else "below")
    meaning = {
        "inside": "the innovations are as large as the filter says",
        "above": "the innovations are larger than the filter says (over-confident, or a model that misses the data)",
        "below": "the innovations are smaller than the filter says (its noise settings are pessimistic)",
    }[side]
    words = (
        f"Mean NIS {test.mean:.3f} over {test.updates:,} {measured} updates, {side} its two-sided 95 % bounds "
        f"[{low:.3f}, {high:.3f}]: {meaning}. {100 * windows.fraction_inside:.0f} % of the windows of "
        f"{windows.window} updates lie inside their own bounds [{windows.bounds[0]:.3f}, {windows.bounds[1]:.3f}] "
        "(95 % expected)."
    )
    if "consistent" in summary:
        verdict = "consistent" if summary["consistent"] else "NOT consistent"
        return (
            f"<p><b>Verdict: {verdict}</b> (the filter's consistency test: mean NIS, windowed NIS, whiteness and "
            f"gating together; summary key <code>consistent</code>). {words}</p>"
        )
    verdict = "consistent" if test.inside else "NOT consistent"
    return f"<p><b>Verdict: {verdict}</b> (the mean NIS against its bounds). {words}</p>"


def _whiteness_words(whiteness: Whiteness) -> str:
    outside = int(round(whiteness.fraction_outside * whiteness.lags.size))
    q, p_value = whiteness.ljung_box
    verdict = "white" if whiteness.white else "NOT white"
    return (
        f"<p><b>Innovations {verdict}</b> (Ljung-Box Q = {q:.1f} over {whiteness.lags.size} lags, "
        f"p = {p_value:.3g}; white at the 5 % level when p &ge; 0.05): {outside} of {whiteness.lags.size} lags "
        f"({100 * whiteness.fraction_outside:.1f} %) lie outside &plusmn;1.96/&radic;N, where a white sequence "
        f"leaves 5 % (at most {whiteness.allowed_outside} at 95 %). Correlated innovations mean the filter "
        "leaves structure in the data that its model does not describe.</p>"
    )


def _evidence_table(summary: dict) -> str:
    """The model selection's candidates with their criterion (summary key error_model_evidence)."""
    evidence = summary.get("error_model_evidence")
    if not isinstance(evidence, dict) or not isinstance(evidence.get("candidates"), dict):
        return ""
    winner = evidence.get("winner")
    rows = [
        (
            ("<b>" + html.escape(str(name)) + "</b>") if name == winner else html.escape(str(name)),
            _fmt(values.get("states")),
            _fmt(values.get("log_likelihood")),
            _fmt(values.get("bic")),
        )
        for name, values in evidence["candidates"].items()
    ]
    words = html.escape(str(evidence.get("criterion", "")))
    how = html.escape(str(evidence.get("selection", "")))
    return f"<p>Error model chosen from the data ({how}): <b>{html.escape(str(winner))}</b>. {words}.</p>" + _table(
        ["candidate", "states", "log-likelihood", "BIC"], rows
    )


def _filter_section(log: TurntableLog, result: EkfCorrection) -> list[str]:
    parts = ["<h2>The filter</h2>", "<h3>The error model it used</h3>"]
    model, knobs = _error_model_rows(result)
    parts.append(_side_by_side(_table(["", "value"], model), _table(["setting", "value"], knobs)))
    parts.append(_evidence_table(result.summary()))
    parts.append(_img(figures.convergence_figure(result, log.params), "EKF convergence"))
    truth = figures.sidecar_true_states(log, result)
    parts.append(_img(figures.states_figure(result, truth), "filter states with 3 sigma"))
    parts.append("<h3>Consistency: the NIS over time</h3>")
    try:
        windows = nis_windows(result)
        whiteness = innovation_whiteness(result)
    except InputError as exc:
        return parts + [f'<div class="warn">{html.escape(str(exc))}</div>']
    measured = figures.measured_innovations(result.run)[3]
    if measured != "reference":
        parts.append(
            f"<p>The log has no table reference: the NIS and the whiteness below are those of the "
            f"<b>{measured}</b> updates, the filter's measurement in its place.</p>"
        )
    parts.append(_nis_verdict(windows, result.summary(), measured))
    parts.append(_img(figures.nis_figure(windows), "NIS over time against chi-square bounds"))
    parts.append("<h3>Innovation whiteness</h3>")
    parts.append(_whiteness_words(whiteness))
    parts.append(_img(figures.whiteness_figure(whiteness), "innovation whiteness"))
    return parts


def _allan_section(comparison: Comparison) -> list[str]:
    parts = ["<h2>Allan deviation of the raw and corrected outputs</h2>"]
    try:
        curves, terms, what = figures.output_allan_deviations(comparison)
    except InputError as exc:
        return parts + [f'<div class="warn">No Allan deviation: {html.escape(str(exc))}</div>']
    parts.append(
        f"<p>Overlapping Allan deviation (allantools) of each output's error against {html.escape(what)}, "
        "read off by IEEE Std 952: N is the slope -1/2 line at &tau; = 1 s, Q the readout (white angle) noise, "
        "B the curve's minimum / 0.664 (&le;: the curve has no flat part in range, an upper bound). "
        "Inside reference segments the filter is tied to the reference, so there its long-&tau; values "
        "describe the reference more than the gyro.</p>"
    )
    rows = [(html.escape(name), html.escape(read.describe())) for name, read in terms.items()]
    parts.append(_table(["output", "IEEE 952 read-off"], rows, numeric_from=2))
    parts.append(_img(figures.allan_figure(curves, terms, what), "Allan deviation of raw and corrected outputs"))
    return parts


def build_report(log: TurntableLog, *, bryan_factor: float | None = None) -> Report:
    """Run every method on ``log`` and render the report page.

    Parameters
    ----------
    log : TurntableLog
        The log. Without reference samples it needs the loops' efforts or
        stationary rows (the filter runs on them; lsq is skipped with a note),
        and its figures are against the sidecar truth where there is one
        (each section says what it is measured against).
    bryan_factor : float, optional
        k; default ``log.bryan_factor()`` (DESIGN 5.2).

    Returns
    -------
    Report
    """
    from cvgnav.compare import compare_log
    from cvgnav.workflow import resolve_bryan_factor

    k, k_source = resolve_bryan_factor(log, bryan_factor)
    comparison = compare_log(log, bryan_factor=bryan_factor)
    parts = [
        f"<h1>cvgnav report: {html.escape(Path(log.name).name)}</h1>",
        f'<p class="small">cvgnav {__version__}, {datetime.now(timezone.utc).isoformat(timespec="seconds")}'
        f", log <code>{html.escape(log.name)}</code></p>",
    ]
    parts += _log_section(log, k, k_source)
    parts += _parameters_section(log)
    parts += _corrections_section(log, comparison)
    ekf = next((s.result for s in comparison.scores if s.method == "ekf" and s.corrected is not None), None)
    if ekf is not None:
        parts += _filter_section(log, ekf)
    parts += _allan_section(comparison)
    lsq = next((s.summary for s in comparison.scores if s.method == "lsq" and s.corrected is not None), None)
    parts.append("<h2>The periodic bias against the pattern angle</h2>")
    if not np.any(log.reference_mask):
        parts.append(
            "<p>The uncorrected gyro's error rate against the "
            + ("sidecar truth: the log has no reference" if log.truth is not None else "reference: none here")
            + "; no least-squares model (it needs a reference).</p>"
        )
    parts.append(_img(figures.pattern_figure(log, k, lsq), "error rate against pattern angle"))
    body = "\n".join(parts)
    page = (
        f"<!DOCTYPE html><html lang='en'><head><meta charset='utf-8'>"
        f"<title>cvgnav report: {html.escape(Path(log.name).name)}</title><style>{STYLE}</style></head>"
        f"<body>{body}</body></html>\n"
    )
    return Report(html=page, log_name=log.name)
