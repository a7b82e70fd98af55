"""Turntable vs turntable-free calibration (issue 12 item 5): the same resonator, with and without a table.

    .venv/bin/python experiments/turntable_free.py [--out out/turntable_free] [--quick] [--parts a,b,c,d]

The seed gyro (averaged model, efforts' noise 1e-3 per sample, 500 Hz, sine
120 +- 90 deg/s, period 7 s), corrected by the EKF with default settings.
(a) the accuracy of Delta(1/tau), theta_tau, 2/tau, Delta f, theta_omega and
of the corrected angle against time, for a turntable reference throughout, a
reference 0-30 s only (no efforts: the classical calibration), no reference
with the efforts logged, a still bench with virtual precession (with and
without the efforts), variants with a 5 deg/h drift, and (full run) one
fast-model log; (b) the no-reference log against the efforts' noise and the
actuator gain error g, and with a reference 0-30 s and g estimated; (c) an
unlogged temperature ramp moving Delta(1/tau), theta_tau and 2/tau, reference
0-30 s, with and without the efforts; (d) the bench's time to Delta(1/tau)
within 1 % and theta_tau within 0.5 deg against the virtual precession rate.
Writes under ``--out`` for each part X: ``X_cases.csv`` (one row per case and
seed), ``X.csv``/``X.md`` (medians over the seeds), ``X.png`` (and the curves'
CSV). Seeded. ``--quick``: one seed, shorter logs, fewer points (about 30 s);
the full study: seeds 1-3. Conclusions: docs/turntable_free.md.
"""

from __future__ import annotations

import argparse
import math
import sys
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pandas as pd

from cvgnav import ekf
from cvgnav.logio import TurntableLog
from cvgnav.params import SEED_GYRO, GyroParameters
from cvgnav.profiles import ConstantRate, ReferenceSegments, SineRate
from cvgnav.simulate import SimulationResult, parse_temperature, simulate
from cvgnav.units import DEG, DEG_PER_H

sys.path.insert(0, str(Path(__file__).resolve().parent))
from effects_study import format_table  # noqa: E402  (the sibling study's aligned tables)

GYRO = SEED_GYRO.replace(effort_noise=1e-3)
PROFILE = SineRate(120.0 * DEG, 90.0 * DEG, 7.0)
SAMPLE_RATE = 500.0
BENCH_RATE_DEG_S = 30.0
TEMPERATURE = "ramp:20,40"
TEMPERATURE_COEFFICIENTS = {"damping_mismatch_per_c": 5e-4, "theta_tau_per_c": 0.5 * DEG, "mean_decay_rate_per_c": 1e-3}
EFFORT_COLUMNS = ("amplitude_control_per_s", "quadrature_control_per_s")
REFERENCES = {"all": None, "30s": ReferenceSegments(((0.0, 30.0),)), "none": ReferenceSegments(())}
DRIFT_DEG_H = 5.0  # (a): the drift of the variants with one (the seed gyro has none)
WINDOW_S = 5.0  # the corrected angle's RMS against time: over the last 5 s
TARGET_DAMPING = 0.01  # (d): Delta(1/tau) to 1 % ...
TARGET_THETA_DEG = 0.5  # ... and theta_tau to 0.5 deg


@dataclass(frozen=True)
class Scheme:
    """A way to calibrate: what the log carries (``reference``: "all", "30s" or "none"; ``bench``: a still case)."""

    name: str
    label: str
    reference: str
    efforts: bool
    bench: bool = False
    model: str = "averaged"


SCHEMES = (
    Scheme("turntable", "turntable reference throughout", "all", False),
    Scheme("reference_30s", "turntable reference 0-30 s only", "30s", False),
    Scheme("efforts", "no reference, efforts logged", "none", True),
    Scheme("bench", "still bench, virtual precession, efforts", "none", True, bench=True),
    Scheme("bench_bare", "still bench, virtual precession, no efforts", "none", False, bench=True),
)
FAST_SCHEME = Scheme("efforts_fast", "no reference, efforts, fast model", "none", True, model="fast")


def run_log(
    scheme: Scheme,
    gyro: GyroParameters,
    *,
    seed: int,
    duration: float,
    virtual_rate_deg_s: float = BENCH_RATE_DEG_S,
    temperature: str | None = None,
    settings: ekf.EkfSettings | None = None,
    sample_rate: float = SAMPLE_RATE,
) -> tuple[SimulationResult, ekf.EkfCorrection]:
    """Simulate one log of ``scheme`` and correct it with the EKF (default settings unless given).

    Parameters
    ----------
    scheme : Scheme
        What the log carries.
    gyro : GyroParameters
        The resonator (truth).
    seed : int
        Seed of the simulation's generator.
    duration : float
        Length of the log, s.
    virtual_rate_deg_s : float
        The bench's virtual precession rate, deg/s (ignored off the bench).
    temperature : str, optional
        A temperature profile (``cvgnav.simulate.parse_temperature``), unlogged in the corrected log.
    settings : cvgnav.ekf.EkfSettings, optional
        The filter's knobs.
    sample_rate : float
        Log rate, Hz.

    Returns
    -------
    sim, out : SimulationResult, cvgnav.ekf.EkfCorrection
    """
    profile = ConstantRate(0.0) if scheme.bench else PROFILE
    sim = simulate(gyro, profile, duration=duration, sample_rate=sample_rate, rng=np.random.default_rng(seed),
                   reference=REFERENCES[scheme.reference], efforts=True, model=scheme.model, seed=seed,
                   virtual_rate=ConstantRate(virtual_rate_deg_s * DEG) if scheme.bench else None,
                   temperature=None if temperature is None else parse_temperature(temperature))  # fmt: skip
    drop = [c for c in EFFORT_COLUMNS + ("temperature_c",) if not scheme.efforts or c == "temperature_c"]
    frame = sim.to_frame().drop(columns=drop, errors="ignore")
    return sim, ekf.correct_log(TurntableLog(frame=frame, params=sim.params), settings=settings)


def _truth_over_time(sim: SimulationResult) -> dict[str, np.ndarray]:
    """The simulated parameters at each sample (dict of (N,) arrays: damping_mismatch, theta_tau, mean_decay, ...)."""
    p = sim.params
    temperature = np.full(sim.time.shape, p.reference_temperature) if sim.temperature is None else sim.temperature
    (decay, damping, theta), ones = p.temperature_terms(temperature), np.ones(sim.time.shape)
    return {"damping_mismatch": damping, "theta_tau": theta, "mean_decay": 2.0 * decay,
            "frequency_mismatch_hz": p.frequency_mismatch * ones, "theta_omega": p.theta_omega * ones}  # fmt: skip


def _phasor(out: ekf.EkfCorrection, cos: str, sin: str) -> tuple[np.ndarray, ...]:
    """|(c, s)|, atan2(s, c) / 2 and their first-order sigma from the diagonal variances (NaN without the states)."""
    i, j = out.model.index(cos), out.model.index(sin)
    if i < 0 or j < 0:
        nan = np.full(out.run.time.shape, np.nan)
        return nan, nan, nan, nan
    c, s = out.states[:, i], out.states[:, j]
    vc, vs = out.state_variance[:, i], out.state_variance[:, j]
    a2 = np.maximum(c * c + s * s, 1e-30)
    sigma_amp, sigma_axis = np.sqrt((c * c * vc + s * s * vs) / a2), 0.5 * np.sqrt(s * s * vc + c * c * vs) / a2
    unresolved = a2 < vc + vs  # the phasor inside its own 1 sigma: the linearised sigma means nothing
    sigma_amp[unresolved], sigma_axis[unresolved] = np.inf, np.inf
    return np.sqrt(a2), 0.5 * np.arctan2(s, c), sigma_amp, sigma_axis


def _axis_error(estimate: np.ndarray, truth: np.ndarray) -> np.ndarray:
    """Axis error wrapped to (-90, 90] deg (an axis is defined modulo 180 deg), deg."""
    return (estimate - truth + math.pi / 2) % math.pi / DEG - 90.0


def errors_over_time(sim: SimulationResult, out: ekf.EkfCorrection) -> pd.DataFrame:
    """The parameters' errors at each sample of the filter pass, with the filter's 1 sigma.

    Parameters
    ----------
    sim : SimulationResult
        The run (its truth).
    out : cvgnav.ekf.EkfCorrection
        Its correction.

    Returns
    -------
    pandas.DataFrame
        ``time_s``; ``damping_rel_error`` and ``damping_rel_sigma`` (of Delta(1/tau), fraction),
        ``theta_tau_error_deg``/``_sigma_deg``, ``frequency_mismatch_error_hz``/``_sigma_hz``,
        ``theta_omega_error_deg``/``_sigma_deg``, ``mean_decay_error_per_s``/``_sigma_per_s``
        (NaN where the filter has no such state), ``angle_error_floor`` (corrected minus true
        angle over sigma_r), ``rms_window_floor`` (its RMS over the last 5 s).
    """
    truth = _truth_over_time(sim)
    amp, axis, s_amp, s_axis = _phasor(out, "damping_mismatch_cos", "damping_mismatch_sin")
    famp, faxis, s_famp, s_faxis = _phasor(out, "frequency_mismatch_cos", "frequency_mismatch_sin")
    i_d, nan = out.model.index("mean_decay"), np.full(sim.time.shape, np.nan)
    decay, s_decay = (out.states[:, i_d], np.sqrt(out.state_variance[:, i_d])) if i_d >= 0 else (nan, nan)
    errors = pd.DataFrame({
        "time_s": sim.time,
        "damping_rel_error": amp / truth["damping_mismatch"] - 1.0,
        "damping_rel_sigma": s_amp / truth["damping_mismatch"],
        "theta_tau_error_deg": _axis_error(axis, truth["theta_tau"]),
        "theta_tau_sigma_deg": s_axis / DEG,
        "frequency_mismatch_error_hz": famp / (2 * math.pi) - truth["frequency_mismatch_hz"],
        "frequency_mismatch_sigma_hz": s_famp / (2 * math.pi),
        "theta_omega_error_deg": _axis_error(faxis, truth["theta_omega"]),
        "theta_omega_sigma_deg": s_faxis / DEG,
        "mean_decay_error_per_s": decay - truth["mean_decay"],
        "mean_decay_sigma_per_s": s_decay,
        "angle_error_floor": (out.corrected_angle - sim.case_angle) / sim.params.readout_noise,
    })  # fmt: skip
    window = max(int(round(WINDOW_S * sim.time.size / sim.time[-1])), 1)
    errors["rms_window_floor"] = np.sqrt((errors["angle_error_floor"] ** 2).rolling(window, min_periods=window).mean())
    return errors


def _rms_floor(errors: pd.DataFrame, start: float = 0.0, end: float = math.inf) -> float:
    """RMS of the corrected angle's error over sigma_r on start <= t < end (s)."""
    t = errors["time_s"].to_numpy()
    e = errors["angle_error_floor"].to_numpy()[(t >= start) & (t < end)]
    return math.sqrt(np.mean(e * e))


def time_to_accuracy(errors: pd.DataFrame) -> tuple[float, float]:
    """When Delta(1/tau) is within 1 % and theta_tau within 0.5 deg: for good (truth), and by the filter's 1 sigma.

    Parameters
    ----------
    errors : pandas.DataFrame
        What :func:`errors_over_time` returned.

    Returns
    -------
    t_true, t_sigma : float
        The first time from which both errors stay inside the targets to the
        end of the log, s (NaN if they never do); the first time both 1 sigma
        are inside them (NaN if never).
    """
    t = errors["time_s"].to_numpy()
    good = (np.abs(errors["damping_rel_error"].to_numpy()) <= TARGET_DAMPING) & (
        np.abs(errors["theta_tau_error_deg"].to_numpy()) <= TARGET_THETA_DEG
    )
    bad = np.flatnonzero(~good)
    t_true = t[0] if bad.size == 0 else (t[bad[-1] + 1] if bad[-1] + 1 < t.size else math.nan)
    sure = (errors["damping_rel_sigma"].to_numpy() <= TARGET_DAMPING) & (
        errors["theta_tau_sigma_deg"].to_numpy() <= TARGET_THETA_DEG
    )
    return float(t_true), float(t[np.argmax(sure)]) if sure.any() else math.nan


def _summary_row(sim: SimulationResult, out: ekf.EkfCorrection, errors: pd.DataFrame, scored_from: float) -> dict:
    """The final estimates' errors in units of their own sigma (full covariance) and the RMS."""
    s, p, truth = out.summary(), sim.params, {k: v[-1] for k, v in _truth_over_time(sim).items()}
    return {
        "rms_over_floor": _rms_floor(errors, scored_from),
        "damping_rel_error": s["damping_mismatch_per_s"] / truth["damping_mismatch"] - 1.0,
        "damping_z": (s["damping_mismatch_per_s"] - truth["damping_mismatch"]) / s["damping_mismatch_sigma_per_s"],
        "theta_tau_error_deg": s["theta_tau_deg"] - truth["theta_tau"] / DEG,
        "theta_tau_z": (s["theta_tau_deg"] - truth["theta_tau"] / DEG) / s["theta_tau_sigma_deg"],
        "frequency_mismatch_error_hz": s.get("frequency_mismatch_hz", math.nan) - p.frequency_mismatch,
        "theta_omega_error_deg": s.get("theta_omega_deg", math.nan) - p.theta_omega / DEG,
        "mean_decay_error_per_s": s.get("mean_decay_per_s", math.nan) - truth["mean_decay"],
        "gain_error_estimate": s.get("actuator_gain_error", math.nan),
        "consistent": s.get("consistent"),
    }


def part_a(seeds: tuple[int, ...], duration: float, fast: bool) -> tuple[pd.DataFrame, pd.DataFrame]:
    """(a) every scheme on the same resonator: final errors, RMS in windows, and the errors against time.

    Parameters
    ----------
    seeds : tuple of int
        Seeds of the logs.
    duration : float
        Length of each log, s.
    fast : bool
        Add the fast-model spot check (30 s, the first seed).

    Returns
    -------
    cases, curves : pandas.DataFrame
        One row per scheme and seed; the errors against time (every 0.5 s) per scheme and seed.
    """
    rows, curves = [], []
    windows = [(0.0, 10.0), (10.0, 30.0), (30.0, 60.0)] + ([(60.0, duration)] if duration > 60.0 else [])
    drifting = GYRO.replace(drift=DRIFT_DEG_H * DEG_PER_H)
    jobs = [(scheme, GYRO, seed, duration) for scheme in SCHEMES for seed in seeds]
    jobs += [(scheme, drifting, seed, duration) for scheme in (SCHEMES[1], SCHEMES[2], SCHEMES[3]) for seed in seeds]
    if fast:
        jobs.append((FAST_SCHEME, GYRO, seeds[0], 30.0))
    for scheme, gyro, seed, length in jobs:
        sim, out = run_log(scheme, gyro, seed=seed, duration=length)
        errors = errors_over_time(sim, out)
        row = {"scheme": scheme.name, "drift_deg_h": gyro.drift / DEG_PER_H, "seed": seed, "duration_s": length}
        row |= _summary_row(sim, out, errors, 0.0) | {
            "drift_error_deg_h": out.summary()["drift_deg_per_h"] - row["drift_deg_h"]
        }
        for a, b in windows:
            if a < length:
                row[f"rms_{a:g}_{b:g}s"] = _rms_floor(errors, a, b)
        rows.append(row)
        step = int(round(0.5 * sim.time.size / sim.time[-1]))
        curves.append(errors.iloc[step::step].assign(scheme=scheme.name, drift_deg_h=row["drift_deg_h"], seed=seed))
    return pd.DataFrame(rows), pd.concat(curves, ignore_index=True)


def part_b(seeds: tuple[int, ...], duration: float, quick: bool) -> pd.DataFrame:
    """(b) the no-reference log against the efforts' noise and the actuator gain error (and reference 0-30 s + g).

    Parameters
    ----------
    seeds : tuple of int
        Seeds of the logs.
    duration : float
        Length of each log, s.
    quick : bool
        Fewer sweep points.

    Returns
    -------
    pandas.DataFrame
    """
    noises = (1e-4, 1e-3, 1e-2) if quick else (1e-4, 3e-4, 1e-3, 3e-3, 1e-2)
    gains = (0.0, 0.05) if quick else (0.0, 0.01, 0.02, 0.05)
    cases = [("noise", n, 0.0) for n in noises] + [("gain", 1e-3, g) for g in gains if g > 0]
    no_ref = Scheme("efforts", "", "none", True)
    with_ref = Scheme("efforts_ref30_g", "", "30s", True)
    gain_on = ekf.EkfSettings(estimate_actuator_gain_error=True)
    rows = []
    for sweep, noise, gain in cases:
        gyro = GYRO.replace(effort_noise=noise, actuator_gain_error=gain)
        for scheme, settings, scored in ((no_ref, None, 0.0), (with_ref, gain_on, 30.0)):
            for seed in seeds:
                sim, out = run_log(scheme, gyro, seed=seed, duration=duration, settings=settings)
                row = _summary_row(sim, out, errors_over_time(sim, out), scored)
                rows.append({"sweep": sweep, "scheme": scheme.name, "effort_noise": noise, "gain_error": gain,
                             "seed": seed, "scored_from_s": scored} | row)  # fmt: skip
    return pd.DataFrame(rows)


def part_c(seeds: tuple[int, ...], duration: float) -> tuple[pd.DataFrame, pd.DataFrame]:
    """(c) a temperature-driven drift of Delta(1/tau), theta_tau and 2/tau, reference 0-30 s, with/without efforts.

    Parameters
    ----------
    seeds : tuple of int
        Seeds of the logs.
    duration : float
        Length of each log, s (the ramp spans it).

    Returns
    -------
    cases, curves : pandas.DataFrame
        One row per case and seed (RMS and the parameters' RMS errors over 30 s on); the errors every 0.5 s.
    """
    gyro = GYRO.replace(**TEMPERATURE_COEFFICIENTS)
    schemes = (Scheme("reference_30s", "", "30s", False), Scheme("reference_30s_efforts", "", "30s", True),
               Scheme("efforts", "", "none", True))  # fmt: skip
    rows, curves = [], []
    jobs = [(scheme, SAMPLE_RATE) for scheme in schemes] + [(schemes[1], 200.0)]
    for scheme, rate in jobs:
        for seed in seeds:
            sim, out = run_log(scheme, gyro, seed=seed, duration=duration, temperature=TEMPERATURE, sample_rate=rate)
            errors = errors_over_time(sim, out)
            late = errors[errors["time_s"] >= 30.0]

            def rms(column, frame=late):
                return math.sqrt(np.mean(frame[column].to_numpy() ** 2))

            truth = _truth_over_time(sim)
            rows.append({
                "scheme": scheme.name, "sample_rate_hz": rate, "seed": seed,
                "rms_over_floor_30s_on": _rms_floor(errors, 30.0),
                "drift_error_deg_h": out.summary()["drift_deg_per_h"] - gyro.drift / DEG_PER_H,
                "damping_rel_rms": rms("damping_rel_error"), "theta_tau_rms_deg": rms("theta_tau_error_deg"),
                "mean_decay_rms_per_s": rms("mean_decay_error_per_s"),
                "damping_change": truth["damping_mismatch"][-1] / truth["damping_mismatch"][0] - 1.0,
                "theta_tau_change_deg": (truth["theta_tau"][-1] - truth["theta_tau"][0]) / DEG,
                "mean_decay_change_per_s": truth["mean_decay"][-1] - truth["mean_decay"][0],
            })  # fmt: skip
            step = int(round(0.5 * sim.time.size / sim.time[-1]))
            curves.append(errors.iloc[step::step].assign(scheme=scheme.name, sample_rate_hz=rate, seed=seed))
    return pd.DataFrame(rows), pd.concat(curves, ignore_index=True)


def part_d(seeds: tuple[int, ...], duration: float, quick: bool) -> pd.DataFrame:
    """(d) the bench procedure's time to Delta(1/tau) 1 % and theta_tau 0.5 deg against the virtual precession rate.

    Parameters
    ----------
    seeds : tuple of int
        Seeds of the logs.
    duration : float
        Length of each bench log, s.
    quick : bool
        Fewer rates.

    Returns
    -------
    pandas.DataFrame
    """
    rates = (2.0, 10.0, 30.0) if quick else (1.0, 2.0, 5.0, 10.0, 30.0, 90.0)
    rows = []  # one per rate, efforts or not, and seed
    for scheme in (SCHEMES[3], SCHEMES[4]):
        for rate in rates:
            for seed in seeds:
                sim, out = run_log(scheme, GYRO, seed=seed, duration=duration, virtual_rate_deg_s=rate)
                errors = errors_over_time(sim, out)
                t_true, t_sigma = time_to_accuracy(errors)
                rows.append({"scheme": scheme.name, "virtual_rate_deg_s": rate, "seed": seed,
                             "time_to_target_s": t_true, "time_sigma_says_s": t_sigma,
                             "rms_over_floor": _rms_floor(errors)} | _summary_row(sim, out, errors, 0.0))  # fmt: skip
    return pd.DataFrame(rows)


def _medians(cases: pd.DataFrame, keys: list[str]) -> pd.DataFrame:
    """Medians over the seeds of the numeric columns by ``keys`` (order kept), the seeds and consistency verdicts."""
    numeric = [c for c in cases.columns if c not in keys + ["seed"] and pd.api.types.is_numeric_dtype(cases[c])]
    numeric = [c for c in numeric if not pd.api.types.is_bool_dtype(cases[c])]
    table = cases.groupby(keys, sort=False)[numeric].median().reset_index()
    table["seeds"] = cases.groupby(keys, sort=False)["seed"].apply(lambda s: ",".join(map(str, s))).to_numpy()
    if "consistent" in cases:

        def verdict(flags: pd.Series) -> str:
            tested = flags.dropna()
            return f"{int(tested.astype(bool).sum())}/{tested.size}" if tested.size else "no test"

        table["consistent"] = cases.groupby(keys, sort=False)["consistent"].apply(verdict).to_numpy()
    return table


def _pyplot():
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def _dress(ax, title: str, xlabel: str, ylabel: str = "", log: str = "") -> None:
    """Title, labels, grid; ``log`` names the axes on a log scale with plain numbers ("x", "y", "xy")."""
    from matplotlib.ticker import FormatStrFormatter, LogLocator, NullFormatter

    ax.set_title(title, fontsize=9)
    ax.set_xlabel(xlabel, fontsize=8)
    ax.set_ylabel(ylabel, fontsize=8)
    for name in log:
        getattr(ax, f"set_{name}scale")("log")
        axis = getattr(ax, f"{name}axis")
        axis.set_major_locator(LogLocator(subs=(1.0, 2.0, 5.0)))
        axis.set_major_formatter(FormatStrFormatter("%g"))
        axis.set_minor_formatter(NullFormatter())
    ax.grid(alpha=0.3, which="both")
    ax.tick_params(labelsize=7)


def _median_curve(curves: pd.DataFrame, column: str, envelope: bool = True) -> tuple[np.ndarray, np.ndarray]:
    """The median over the seeds of ``column`` at each time; with ``envelope`` of its largest |value| over 2 s."""
    values = curves[column]
    if envelope:  # zero crossings of an error are not accuracy: the largest |error| over the last 2 s
        values = values.abs().groupby(curves["seed"]).transform(lambda v: v.rolling(4, min_periods=1).max())
    g = values.groupby(curves["time_s"].round(6)).median()
    return g.index.to_numpy(), g.to_numpy()


def _save(fig, path: Path, legend_axis: object = None, ncol: int = 3, bottom: float = 0.0, title: str = "") -> None:
    """A figure legend below the panels (from ``legend_axis``), a title, and the PNG."""
    if legend_axis is not None:
        fig.legend(*legend_axis.get_legend_handles_labels(), loc="lower center", ncol=ncol, fontsize=8, frameon=False)
    if title:
        fig.suptitle(title, fontsize=10)
    fig.tight_layout(rect=(0, bottom, 1, 0.95 if title else 1))
    fig.savefig(path, dpi=100)
    _pyplot().close(fig)


STYLE = {"turntable": ("C0", "-"), "reference_30s": ("C1", "-"), "efforts": ("C2", "-"), "bench": ("C3", "-"),
         "bench_bare": ("C4", "--"), "efforts_fast": ("C5", ":")}  # fmt: skip


def _plot_a(curves: pd.DataFrame, path: Path) -> None:
    """(a) the parameters' errors and the corrected angle's RMS against time, one line per scheme (median of seeds)."""
    panels = [("damping_rel_error", "|Δ(1/τ) error| / Δ(1/τ)", 100.0, "%"),
              ("theta_tau_error_deg", "|θ_τ error|", 1.0, "deg"), ("mean_decay_error_per_s", "|2/τ error|", 1.0, "1/s"),
              ("frequency_mismatch_error_hz", "|Δf error|", 1.0, "Hz"),
              ("theta_omega_error_deg", "|θ_ω error|", 1.0, "deg"),
              ("rms_window_floor", f"corrected angle: RMS over the last {WINDOW_S:g} s", 1.0, "× floor")]  # fmt: skip
    fig, axes = _pyplot().subplots(2, 3, figsize=(14, 7.6))
    labels = {s.name: s.label for s in SCHEMES + (FAST_SCHEME,)}
    for ax, (column, title, scale, unit) in zip(axes.flat, panels, strict=True):
        rms = column == "rms_window_floor"
        for (name, drift), g in curves.groupby(["scheme", "drift_deg_h"], sort=False):
            t, y = _median_curve(g, column, envelope=not rms)
            if (drift == 0.0 or rms) and np.isfinite(y).any():
                label = labels[name] + (f", drift {drift:g} deg/h" if drift else "")
                ax.plot(t, y * scale, color=STYLE[name][0], ls=":" if drift else STYLE[name][1], lw=1.3, label=label)
        _dress(ax, title, "time (s)", unit, log="" if rms else "y")
        if rms:
            ax.axhline(1.0, color="k", lw=0.7)
            ax.set_ylim(0.8, 2.4)
    _save(fig, path, axes.flat[-1], bottom=0.1,
          title="(a) the same resonator with and without a turntable: errors' envelope (largest |error| over 2 s), "
          "median over seeds; no line: the scheme does not estimate it")  # fmt: skip


def _plot_b(table: pd.DataFrame, path: Path) -> None:
    """(b) RMS and Delta(1/tau) error against the efforts' noise and the actuator gain error."""
    fig, axes = _pyplot().subplots(1, 3, figsize=(14, 4.2))
    names = {
        "efforts": "no reference, efforts (g assumed 0)",
        "efforts_ref30_g": "reference 0-30 s, efforts, g estimated",
    }
    for name, color in (("efforts", "C2"), ("efforts_ref30_g", "C1")):
        mine = table[table["scheme"] == name]
        noise = mine[mine["sweep"] == "noise"]
        gain = mine[(mine["sweep"] == "gain") | (mine["gain_error"] == 0) & (mine["effort_noise"] == 1e-3)]
        gain = gain.sort_values("gain_error")
        axes[0].plot(noise["effort_noise"], noise["rms_over_floor"], "o-", color=color, label=names[name])
        axes[1].plot(100 * gain["gain_error"], gain["rms_over_floor"], "o-", color=color, label=names[name])
        axes[2].plot(100 * gain["gain_error"], 100 * gain["damping_rel_error"], "o-", color=color, label=names[name])
    _dress(axes[0], "against the efforts' noise (g = 0)", "effort noise (1/s and rad/s per sample)",
           "corrected RMS / readout floor", log="x")  # fmt: skip
    _dress(axes[1], "against the actuator gain error (noise 1e-3)", "actuator gain error g (%)",
           "corrected RMS / readout floor")  # fmt: skip
    _dress(axes[2], "Δ(1/τ) from the efforts is (1 + g) Δ(1/τ)", "actuator gain error g (%)", "Δ(1/τ) error (%)")
    for ax in axes[:2]:
        ax.axhline(1.1, color="k", lw=0.7, ls="--")
    axes[2].legend(fontsize=8)
    _save(fig, path)


def _plot_c(curves: pd.DataFrame, path: Path) -> None:
    """(c) tracking a temperature-driven drift: the parameters' errors and the RMS against time."""
    panels = [("damping_rel_error", "Δ(1/τ) error / Δ(1/τ) (%)", 100.0, (-30, 30)),
              ("theta_tau_error_deg", "θ_τ error (deg)", 1.0, (-10, 10)),
              ("mean_decay_error_per_s", "2/τ error (1/s)", 1.0, (-5e-4, 5e-4)),
              ("rms_window_floor", f"corrected RMS over the last {WINDOW_S:g} s / floor", 1.0, None)]  # fmt: skip
    names = {"reference_30s": ("reference 0-30 s, no efforts", "C1"), "efforts": ("no reference, efforts", "C2"),
             "reference_30s_efforts": ("reference 0-30 s, efforts", "C0")}  # fmt: skip
    fig, axes = _pyplot().subplots(1, 4, figsize=(16, 4.4))
    for ax, (column, title, scale, limits) in zip(axes, panels, strict=True):
        for (name, rate), g in curves.groupby(["scheme", "sample_rate_hz"], sort=False):
            t, y = _median_curve(g, column, envelope=False)
            if np.isfinite(y).any():
                ax.plot(t, y * scale, color=names[name][1], ls="-" if rate == SAMPLE_RATE else ":", lw=1.2,
                        label=f"{names[name][0]}, {rate:g} Hz")  # fmt: skip
        ax.axvspan(0, 30, color="0.9", zorder=0)
        _dress(ax, title, "time (s); grey: reference", log="" if limits else "y")
        if limits:
            ax.set_ylim(*limits)
    axes[3].axhline(1.0, color="k", lw=0.7)
    title = "(c) temperature ramp 20→40 °C unlogged: Δ(1/τ) +87 %, θ_τ +10°, 2/τ +0.04 1/s (median over seeds)"
    _save(fig, path, axes[3], ncol=4, bottom=0.08, title=title)


def _plot_d(table: pd.DataFrame, path: Path) -> None:
    """(d) the bench's time to Delta(1/tau) 1 % and theta_tau 0.5 deg against the virtual precession rate."""
    fig, ax = _pyplot().subplots(figsize=(6.5, 4.4))
    rates = np.sort(table["virtual_rate_deg_s"].unique())
    for name, color, label in (("bench", "C3", "efforts logged"), ("bench_bare", "C4", "no efforts")):
        g = table[table["scheme"] == name].sort_values("virtual_rate_deg_s")
        ax.plot(g["virtual_rate_deg_s"], g["time_to_target_s"], "o-", color=color, label=f"{label}: errors inside")
        ax.plot(g["virtual_rate_deg_s"], g["time_sigma_says_s"], "s--", color=color, mfc="none",
                label=f"{label}: 1σ inside")  # fmt: skip
    ax.plot(rates, 90.0 / rates, color="0.5", lw=0.8, ls=":", label="pattern turned 90°")
    title = f"(d) still bench: time to Δ(1/τ) within {100 * TARGET_DAMPING:g} % and θ_τ within {TARGET_THETA_DEG:g}°"
    _dress(ax, title + " (median over seeds)", "virtual precession rate (deg/s)", "time (s)", log="xy")
    ax.legend(fontsize=7)
    _save(fig, path)


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--out", default="out/turntable_free")
    parser.add_argument("--quick", action="store_true", help="one seed, shorter logs, fewer sweep points")
    parser.add_argument("--parts", default="a,b,c,d", help="comma-separated parts: a, b, c, d")
    args = parser.parse_args(argv)
    parts = args.parts.split(",")
    if any(p not in ("a", "b", "c", "d") for p in parts):
        parser.error(f"unknown part in {args.parts!r} (a, b, c, d)")
    quick, seeds, out = args.quick, (1,) if args.quick else (1, 2, 3), Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    common = f"seed gyro, averaged model, {SAMPLE_RATE:g} Hz, effort noise 1e-3; seeds {list(seeds)}"
    long = 60.0 if quick else 120.0
    runs = {  # part: (run, keys of a case, header, plot)
        "a": (lambda: part_a(seeds, long, fast=not quick), ["scheme", "drift_deg_h", "duration_s"], _plot_a,
              f"(a) schemes, {long:g} s, sine 120 ± 90 deg/s (bench: still case, virtual precession "
              f"{BENCH_RATE_DEG_S:g} deg/s)"),
        "b": (lambda: part_b(seeds, 60.0, quick), ["sweep", "scheme", "effort_noise", "gain_error"], _plot_b,
              "(b) effort noise and actuator gain error, 60 s"),
        "c": (lambda: part_c(seeds, 120.0), ["scheme", "sample_rate_hz"], _plot_c,
              f"(c) temperature {TEMPERATURE} over 120 s, reference 0-30 s, scored 30-120 s"),
        "d": (lambda: part_d(seeds, long, quick), ["scheme", "virtual_rate_deg_s"], _plot_d,
              f"(d) still bench, {long:g} s, time to Δ(1/τ) {100 * TARGET_DAMPING:g} % and θ_τ "
              f"{TARGET_THETA_DEG:g} deg (NaN: not within the log)"),
    }  # fmt: skip
    for part in parts:
        run, keys, plot, header = runs[part]
        result = run()
        cases, curves = result if isinstance(result, tuple) else (result, None)
        table = _medians(cases, keys)
        cases.to_csv(out / f"{part}_cases.csv", index=False)
        table.to_csv(out / f"{part}.csv", index=False)
        header = f"{header}; {common}"
        (out / f"{part}.md").write_text(f"{header}\n\n{format_table(table, markdown=True)}\n", encoding="utf-8")
        print(f"\n{header}\n{format_table(table)}")
        if curves is not None:
            curves.to_csv(out / f"{part}_curves.csv", index=False)
        plot(table if curves is None else curves, out / f"{part}.png")
    print(f"\nwrote {out}/")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
