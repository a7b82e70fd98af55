"""Per-effect study (issue 11 item 5): what each error of a real gyro costs the EKF, and where it is detected.

    .venv/bin/python experiments/effects_study.py [--out out/effects_study] [--quick] [--effects harmonic4,...]

For each effect the simulator has (:data:`EFFECTS`: the 4-theta damping and
stiffness harmonics, the pickoff gain asymmetry and misalignment, the forcer
gain asymmetry, the electronic scale-factor error, a Bryan factor off the
value given, a temperature drift of Delta(1/tau), theta_tau and 2/tau, the
frequency-split dead zone without quadrature control), its magnitude is swept
over a log-spaced range; each magnitude is simulated on seeded logs of one
field-like scenario (:data:`SCENARIO`: the averaged model, a varying rate,
reference at the start and once more later) and corrected by the EKF three times:

- the **four-state** model (``model=base``: angle error, c, s, drift; the
  temperature coefficients off), what the effect costs a filter that does not know it;
- **default** settings (``model=auto``: the states chosen from the reference
  data by :mod:`cvgnav.model_selection`);
- the **right explicit model** for the effect (:attr:`Effect.right_model`;
  none for the effect no state describes: the dead zone; the temperature's is
  the base model with its temperature coefficients, on by default when logged).

Reported per effect and magnitude (medians over the seeds): the corrected
RMS over the readout-noise floor (the true readout noise sigma) after the
first reference window, for all three; the model auto chose; the fraction of
seeds in which auto chose the right groups; the fraction in which the
consistency test flagged the default run (summary ``consistent`` false).
The detection threshold is the smallest magnitude at which auto chooses the
right groups in at least half the seeds (``select_at``; only for effects
that need a state beyond the four) or the consistency
test fires in at least half the seeds (``flag_at``), whichever is smaller.

Writes under ``--out``: ``cases.csv`` (one row per effect, magnitude and seed), ``effects.csv``/``.md``
(the aggregated table), ``thresholds.csv``/``.md`` (one row per effect) and ``effects.png`` (a panel
per effect). Seeded. ``--quick``: three magnitudes on one seed; the full study, seven on three seeds.
``--sensitivity`` adds the thresholds against the readout noise (x0.5, 1, 2)
and the first reference window (10, 30, 90 s): ``sensitivity.csv``/``.md``/``.png``.
"""

from __future__ import annotations

import argparse
import math
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pandas as pd

from cvgnav import ekf
from cvgnav.averaged import ControlLoops
from cvgnav.logio import TurntableLog
from cvgnav.model_selection import parse_model
from cvgnav.params import SEED_GYRO, GyroParameters
from cvgnav.profiles import Profile, ReferenceSegments, SineRate
from cvgnav.simulate import simulate
from cvgnav.temperature import TemperatureProfile
from cvgnav.units import DEG

PPM = 1e-6  # one part per million


@dataclass(frozen=True)
class Scenario:
    """The simulated run every case uses: a field-like varying rate with partial reference."""

    profile: Profile = SineRate(120.0 * DEG, 90.0 * DEG, 10.0)
    duration: float = 120.0
    sample_rate: float = 200.0
    reference: ReferenceSegments = ReferenceSegments(((0.0, 30.0), (60.0, 70.0)))
    noise_factor: float = 1.0  # the readout noise is the seed gyro's times this

    @property
    def scored_from(self) -> float:
        """Start of the scored part, s: the end of the first reference window."""
        return self.reference.intervals[0][1]


SCENARIO = Scenario()


@dataclass(frozen=True)
class Case:
    """One simulated case of an effect: the gyro, the simulator's options and how the log reaches the filter."""

    params: GyroParameters
    controls: ControlLoops | None = None
    temperature: TemperatureProfile | None = None
    bryan_factor_given: float | None = None  # the k the filter is told (default the log's)
    drop_pattern_angle: bool = False  # the electronics log no pattern angle (theta = -k alpha_g)


@dataclass(frozen=True)
class Effect:
    """One error of a real gyro and the sweep of its magnitude."""

    name: str
    label: str
    unit: str
    magnitudes: tuple[float, ...]  # in ``unit``
    build: Callable[[float], Case]
    right_model: str | None  # the explicit model that describes it, None when no state does
    note: str = ""
    right_knobs: tuple[tuple[str, bool], ...] = ()  # knobs of that model beyond its groups (automatic states)

    def sweep(self, quick: bool) -> tuple[float, ...]:
        """The magnitudes to run (--quick: the 1st, 4th and 7th)."""
        return self.magnitudes[::3] if quick else self.magnitudes


def _loglist(low: float, high: float, n: int = 7) -> tuple[float, ...]:
    return tuple(float(f"{v:.3g}") for v in np.geomspace(low, high, n))


def _temperature_case(fraction: float) -> Case:
    # a 10 degC ramp over the run moves Delta(1/tau) and 1/tau by ``fraction`` and turns theta_tau by 20 deg x fraction
    # (the issue's +-30 % with 6 deg is fraction 0.3)
    g = SEED_GYRO
    ramp = TemperatureProfile("ramp", (20.0, 30.0), source="ramp:20,30")
    return Case(
        g.replace(
            reference_temperature=20.0,
            damping_mismatch_per_c=fraction * g.damping_mismatch / 10.0,
            theta_tau_per_c=fraction * 2.0 * DEG,
            mean_decay_rate_per_c=fraction * g.mean_decay_rate / 10.0,
        ),
        temperature=ramp,
    )


EFFECTS: tuple[Effect, ...] = (
    Effect("harmonic4", "4-theta damping harmonic D4 (theta_tau4 = 10 deg)", "1/s", _loglist(1e-5, 3e-3),
           lambda m: Case(SEED_GYRO.replace(damping_harmonic4=m, theta_tau4=10 * DEG)), "base+harmonic4"),
    Effect("stiffness4", "4-theta stiffness harmonic df4 (ideal quadrature control)", "Hz", _loglist(1e-3, 0.3),
           lambda m: Case(SEED_GYRO.replace(frequency_harmonic4=m, theta_omega4=10 * DEG)), "base",
           "acts through the quadrature only, which the loop holds at zero"),
    Effect("pickoff_gain", "pickoff gain asymmetry delta (theta_g = 20 deg)", "1", _loglist(1e-4, 1e-2),
           lambda m: Case(SEED_GYRO.replace(pickoff_gain_asymmetry=m, theta_pickoff=20 * DEG)), "base+pickoff_error"),
    Effect("pickoff_misalignment", "pickoff misalignment mu", "deg", _loglist(1e-3, 0.3),
           lambda m: Case(SEED_GYRO.replace(pickoff_misalignment=m * DEG)), "base+pickoff_error"),
    Effect("forcer_gain", "forcer gain asymmetry gamma (theta_f = -25 deg, PI amplitude loop)", "1",
           _loglist(1e-4, 3e-2),
           lambda m: Case(SEED_GYRO.replace(forcer_gain_asymmetry=m, theta_forcer=-25 * DEG),
                          controls=ControlLoops(amplitude="loop")), "base",
           "a damping-mismatch shift -(gamma/tau)(cos, sin) 2 theta_f: (c, s) absorb it"),
    Effect("scale_factor", "electronic scale-factor error sigma", "ppm", _loglist(1.0, 3000.0),
           lambda m: Case(SEED_GYRO.replace(scale_factor_error=m * PPM)), "base+scale_factor_error"),
    Effect("bryan_factor", "Bryan factor off the value given, k_given/k - 1 (no pattern angle logged)", "1",
           _loglist(1e-4, 1e-2),
           lambda m: Case(SEED_GYRO, bryan_factor_given=SEED_GYRO.bryan_factor * (1 + m), drop_pattern_angle=True),
           "base+bryan_factor_error"),
    Effect("temperature", "temperature drift: relative change of Delta(1/tau), 1/tau over the run (ramp 20-30 C)",
           "1", _loglist(0.01, 0.6), _temperature_case, "base",
           "temperature_c logged: the coefficients (c_T, s_T) are states (on by default when logged)",
           (("temperature_coefficients", True),)),
    Effect("dead_zone", "frequency split df, quadrature control off (dead zone df pi/k)", "Hz", _loglist(0.003, 0.3),
           lambda m: Case(SEED_GYRO.replace(frequency_mismatch=m), controls=ControlLoops(quadrature="off")), None,
           "no state: the quadrature is not logged"),
)  # fmt: skip
"""The effects of the study, in the order of the table."""


def _groups(model: str | None) -> frozenset[str]:
    return frozenset(parse_model(model)) if model else frozenset()


def run_case(
    effect: Effect, magnitude: float, seed: int, scenario: Scenario = SCENARIO, *, default_only: bool = False
) -> dict:
    """Simulate one seeded log of ``effect`` at ``magnitude``, correct it by default and with the right model.

    Parameters
    ----------
    effect : Effect
        The effect.
    magnitude : float
        Its size, in ``effect.unit``.
    seed : int
        The log's seed.
    scenario : Scenario
        The run.
    default_only : bool
        Only the default correction (the four-state and explicit columns NaN).

    Returns
    -------
    dict
        One row of ``cases.csv``.
    """
    case = effect.build(magnitude)
    params = case.params.replace(readout_noise=case.params.readout_noise * scenario.noise_factor)
    res = simulate(
        params, scenario.profile, duration=scenario.duration, sample_rate=scenario.sample_rate,
        reference=scenario.reference, controls=case.controls, temperature=case.temperature,
        rng=np.random.default_rng(seed),
    )  # fmt: skip
    log = TurntableLog.from_simulation(res)
    if case.drop_pattern_angle:
        log = TurntableLog(frame=log.frame.drop(columns="pattern_angle_deg"), params=log.params, settings=log.settings)
    scored = res.time > scenario.scored_from
    floor = params.readout_noise

    def score(settings: ekf.EkfSettings | None) -> tuple[float, dict]:
        corr = ekf.correct_log(log, bryan_factor=case.bryan_factor_given, settings=settings)
        err = corr.corrected_angle - res.case_angle
        return float(np.sqrt(np.mean(err[scored] ** 2)) / floor), corr.summary()

    # the four-state filter: no optional state, the temperature coefficients off too (automatic when logged)
    four = ekf.EkfSettings(model="base", temperature_coefficients=False)
    base_rms, base_summary = (math.nan, {}) if default_only else score(four)
    rms, summary = score(None)
    chosen = summary["error_model_evidence"]["model"]
    row = {
        "effect": effect.name,
        "magnitude": magnitude,
        "unit": effect.unit,
        "seed": seed,
        "base_rms_over_floor": base_rms,
        "base_flagged": base_summary.get("consistent") is False if base_summary else math.nan,
        "default_rms_over_floor": rms,
        "auto_model": chosen,
        "auto_right": _groups(chosen) == _groups(effect.right_model) if effect.right_model else math.nan,
        "flagged": summary.get("consistent") is False,
        "mean_nis": summary.get("mean_nis", math.nan),
        "explicit_model": effect.right_model or "",
        "explicit_rms_over_floor": math.nan,
        "explicit_flagged": math.nan,
    }
    if effect.right_model is not None and not default_only:
        rms, summary = score(ekf.EkfSettings(model=effect.right_model, **dict(effect.right_knobs)))
        row["explicit_rms_over_floor"] = rms
        row["explicit_flagged"] = summary.get("consistent") is False
    return row


def run_study(
    effects: tuple[Effect, ...] = EFFECTS,
    *,
    quick: bool = False,
    seeds: tuple[int, ...] | None = None,
    scenario: Scenario = SCENARIO,
    default_only: bool = False,
) -> pd.DataFrame:
    """Every case of the study (``cases.csv``), zero magnitude first (the effect-free baseline).

    Parameters
    ----------
    effects : tuple of Effect
        The effects to sweep.
    quick : bool
        Three magnitudes, one seed (unless ``seeds`` says otherwise).
    seeds : tuple of int, optional
        The logs' seeds; default (0,) quick, else (0, 1, 2).
    scenario : Scenario
        The run.
    default_only : bool
        Only the default correction (:func:`run_case`).

    Returns
    -------
    pandas.DataFrame
        One row per effect, magnitude and seed (:func:`run_case`).
    """
    seeds = seeds if seeds is not None else ((0,) if quick else (0, 1, 2))
    rows = []
    for effect in effects:
        for magnitude in (0.0, *effect.sweep(quick)):
            rows += [run_case(effect, magnitude, seed, scenario, default_only=default_only) for seed in seeds]
    return pd.DataFrame(rows)


def aggregate(cases: pd.DataFrame) -> pd.DataFrame:
    """Medians over the seeds, per effect and magnitude (``effects.csv``).

    Parameters
    ----------
    cases : pandas.DataFrame
        What :func:`run_study` returned.

    Returns
    -------
    pandas.DataFrame
        ``effect, magnitude, unit, base_rms_over_floor, default_rms_over_floor, explicit_rms_over_floor,
        auto_model`` (the most frequent choice), ``auto_right_fraction``,
        ``flagged_fraction``, ``explicit_flagged_fraction``, ``seeds``.
    """
    rows = []
    for (name, magnitude), g in cases.groupby(["effect", "magnitude"], sort=False):
        rows.append(
            {
                "effect": name,
                "magnitude": magnitude,
                "unit": g["unit"].iloc[0],
                "base_rms_over_floor": g["base_rms_over_floor"].median(),
                "default_rms_over_floor": g["default_rms_over_floor"].median(),
                "explicit_rms_over_floor": g["explicit_rms_over_floor"].median(),
                "auto_model": g["auto_model"].mode().iloc[0],
                "auto_right_fraction": g["auto_right"].astype(float).mean(),
                "flagged_fraction": g["flagged"].astype(float).mean(),
                "base_flagged_fraction": g["base_flagged"].astype(float).mean(),
                "explicit_flagged_fraction": g["explicit_flagged"].astype(float).mean(),
                "seeds": len(g),
            }
        )
    return pd.DataFrame(rows)


def thresholds(table: pd.DataFrame) -> pd.DataFrame:
    """Per effect: its right model, the detection thresholds, the costs at the largest magnitude (``thresholds.csv``).

    Parameters
    ----------
    table : pandas.DataFrame
        What :func:`aggregate` returned.

    Returns
    -------
    pandas.DataFrame
        ``effect, unit, right_model, select_at`` (smallest nonzero magnitude at
        which auto chose the right groups in at least half the seeds; NaN
        never, or no state beyond the four needed), ``flag_at`` (the same for the consistency
        test firing on the default run), ``detected_at`` (the smaller),
        ``base_flag_at`` (the test firing on the four-state run), ``largest``,
        ``default_worst`` (the default run's largest RMS over the floor at any
        magnitude) and the RMS over the floor at the largest magnitude of the three runs.
    """
    rows = []
    for effect in EFFECTS:
        g = table[(table["effect"] == effect.name) & (table["magnitude"] > 0)]
        if g.empty:
            continue
        needs_state = effect.right_model not in (None, "base")
        select = g.loc[g["auto_right_fraction"] >= 0.5, "magnitude"].min() if needs_state else math.nan
        flag = g.loc[g["flagged_fraction"] >= 0.5, "magnitude"].min()
        base_flag = g.loc[g["base_flagged_fraction"] >= 0.5, "magnitude"].min()
        last = g.iloc[-1]
        rows.append(
            {
                "effect": effect.name,
                "unit": effect.unit,
                "right_model": effect.right_model or "none (no state)",
                "select_at": select,
                "flag_at": flag,
                "detected_at": np.nanmin([select, flag]) if np.isfinite([select, flag]).any() else math.nan,
                "base_flag_at": base_flag,
                "largest": last["magnitude"],
                "default_worst": g["default_rms_over_floor"].max(),
                "base_at_largest": last["base_rms_over_floor"],
                "default_at_largest": last["default_rms_over_floor"],
                "explicit_at_largest": last["explicit_rms_over_floor"],
                "auto_at_largest": last["auto_model"],
            }
        )
    return pd.DataFrame(rows)


NOISE_FACTORS = (0.5, 1.0, 2.0)
"""Readout noise of the sensitivity study, times the seed gyro's (0.087 deg)."""
FIRST_REFERENCES = (10.0, 30.0, 90.0)
"""Lengths of the first reference window of the sensitivity study, s (then 100-110 s again)."""


def sensitivity(
    effects: tuple[Effect, ...] | None = None,
    *,
    seeds: tuple[int, ...] = (0, 1, 2),
    noise_factors: tuple[float, ...] = NOISE_FACTORS,
    first_references: tuple[float, ...] = FIRST_REFERENCES,
) -> pd.DataFrame:
    """The detection thresholds against the readout noise and the length of the first reference.

    Parameters
    ----------
    effects : tuple of Effect, optional
        Default: every effect that has a threshold (a state to choose, or none at all).
    seeds : tuple of int
        The logs' seeds.
    noise_factors : tuple of float
        Readout noise, times the seed gyro's.
    first_references : tuple of float
        First reference window, s; the table angle is logged again 100-110 s.

    Returns
    -------
    pandas.DataFrame
        ``effect, unit, noise_factor, first_reference_s, select_at, flag_at,
        detected_at`` (:func:`thresholds`, from the default runs only).
    """
    effects = effects or tuple(e for e in EFFECTS if e.right_model != "base")
    rows = []
    for factor in noise_factors:
        for first in first_references:
            reference = ReferenceSegments(((0.0, first), (100.0, 110.0)))
            scenario = Scenario(reference=reference, noise_factor=factor)
            limits = thresholds(aggregate(run_study(effects, seeds=seeds, scenario=scenario, default_only=True)))
            limits = limits[["effect", "unit", "select_at", "flag_at", "detected_at"]]
            rows.append(limits.assign(noise_factor=factor, first_reference_s=first))
    out = pd.concat(rows, ignore_index=True)
    return out[["effect", "unit", "noise_factor", "first_reference_s", "select_at", "flag_at", "detected_at"]]


def plot_sensitivity(table: pd.DataFrame, path: Path) -> None:
    """One panel per effect: the detection threshold against the first reference's length, a line per noise.

    Parameters
    ----------
    table : pandas.DataFrame
        What :func:`sensitivity` returned.
    path : Path
        The PNG written.
    """
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from matplotlib.ticker import FormatStrFormatter, NullFormatter

    effects = [e for e in EFFECTS if (table["effect"] == e.name).any()]
    cols = min(4, len(effects))
    nrows = math.ceil(len(effects) / cols)
    fig, axes = plt.subplots(nrows, cols, figsize=(4.0 * cols, 3.2 * nrows), squeeze=False)
    for ax, effect in zip(axes.flat, effects, strict=False):
        g = table[table["effect"] == effect.name]
        top = max(effect.magnitudes)
        for i, (factor, h) in enumerate(g.groupby("noise_factor")):
            y = h["detected_at"].to_numpy(dtype=float)
            x = h["first_reference_s"].to_numpy() * 1.06 ** (i - 1)  # apart, where thresholds coincide
            ax.plot(x, y, "osD"[i % 3] + "-", color=f"C{i}", label=f"noise x{factor:g}")
            never = ~np.isfinite(y)
            ax.plot(x[never], np.full(never.sum(), top), "^", mfc="none", color=f"C{i}", ms=8)
        ax.set_xscale("log")
        ax.set_yscale("log")
        ax.set_ylim(min(effect.magnitudes) / 1.5, top * 1.5)
        ax.set_title(f"{effect.name} (on the sweep's grid; hollow: none up to {top:g})", fontsize=8)
        ax.xaxis.set_major_formatter(FormatStrFormatter("%g"))
        ax.xaxis.set_minor_formatter(NullFormatter())
        ax.set_xlabel("first reference, s", fontsize=8)
        ax.set_ylabel(f"detection threshold ({effect.unit})", fontsize=8)
        ax.grid(alpha=0.3, which="both")
        ax.legend(fontsize=7)
    for ax in list(axes.flat)[len(effects) :]:
        ax.set_visible(False)
    fig.tight_layout()
    fig.savefig(path, dpi=100)
    plt.close(fig)


def format_table(frame: pd.DataFrame, *, markdown: bool = False) -> str:
    """An aligned text (or markdown) table of ``frame``, numbers in 4 significant digits.

    Parameters
    ----------
    frame : pandas.DataFrame
        Any table.
    markdown : bool
        A GitHub markdown table instead of aligned columns.

    Returns
    -------
    str
    """

    def cell(value: object) -> str:
        if isinstance(value, bool | np.bool_):
            return str(bool(value)).lower()
        if isinstance(value, float | np.floating):
            return "-" if math.isnan(value) else f"{value:.4g}"
        return str(value)

    rows = [list(frame.columns)] + [[cell(v) for v in r] for r in frame.itertuples(index=False)]
    widths = [max(len(r[i]) for r in rows) for i in range(len(rows[0]))]
    if markdown:
        lines = ["| " + " | ".join(c.ljust(w) for c, w in zip(r, widths, strict=True)) + " |" for r in rows]
        lines.insert(1, "|" + "|".join("-" * (w + 2) for w in widths) + "|")
        return "\n".join(lines)
    return "\n".join("  ".join(c.rjust(w) for c, w in zip(r, widths, strict=True)).rstrip() for r in rows)


def plot(table: pd.DataFrame, path: Path) -> None:
    """One panel per effect: RMS over the floor against magnitude, default and explicit; detections marked.

    Parameters
    ----------
    table : pandas.DataFrame
        What :func:`aggregate` returned.
    path : Path
        The PNG written.
    """
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from matplotlib.ticker import FormatStrFormatter, NullFormatter

    names = [e for e in EFFECTS if (table["effect"] == e.name).any()]
    cols = min(3, len(names))
    nrows = math.ceil(len(names) / cols)
    fig, axes = plt.subplots(nrows, cols, figsize=(4.6 * cols, 3.4 * nrows), squeeze=False)
    limits = thresholds(table).set_index("effect")
    handles: dict = {}
    for ax, effect in zip(axes.flat, names, strict=False):
        g = table[(table["effect"] == effect.name) & (table["magnitude"] > 0)]
        base = table[(table["effect"] == effect.name) & (table["magnitude"] == 0)]
        m = g["magnitude"].to_numpy()
        ax.plot(m, g["base_rms_over_floor"], "^:", color="0.45", ms=4, label="four-state model (base)")
        ax.plot(m, g["default_rms_over_floor"], "o-", color="C0", label="default (model=auto)")
        right = g["auto_right_fraction"].to_numpy() >= 0.5
        ax.plot(m[right], g["default_rms_over_floor"].to_numpy()[right], "o", ms=9, mfc="none", color="C2",
                label="auto chose the right model")  # fmt: skip
        flagged = g["flagged_fraction"].to_numpy() >= 0.5
        ax.plot(m[flagged], g["default_rms_over_floor"].to_numpy()[flagged], "x", ms=9, color="C3",
                label="consistency test fired")  # fmt: skip
        if effect.right_model is not None:
            ax.plot(m, g["explicit_rms_over_floor"], "s--", color="C1", ms=4, label="the right explicit model")
        if not base.empty:
            ax.axhline(base["default_rms_over_floor"].iloc[0], color="0.5", lw=0.8, ls=":", label="no effect")
        detected = limits.loc[effect.name, "detected_at"] if effect.name in limits.index else math.nan
        if np.isfinite(detected):
            ax.axvline(detected, color="k", lw=0.8, ls="--", label="detection threshold")
        ax.set_xscale("log")
        top = np.nanmax(g[["base_rms_over_floor", "default_rms_over_floor", "explicit_rms_over_floor"]].to_numpy())
        if top > 20:  # a log axis only where the costs span decades
            ax.set_yscale("log")
            ax.yaxis.set_major_formatter(FormatStrFormatter("%g"))
            ax.yaxis.set_minor_formatter(NullFormatter())
        ax.set_ylim(0.97 if top <= 20 else 0.8, max(1.2, 1.1 * top if top <= 20 else 1.5 * top))
        title = effect.label + (
            f"\nright model: {effect.right_model}" if effect.right_model else "\nno state models it"
        )
        ax.set_title(title, fontsize=7.5)
        ax.set_xlabel(f"magnitude ({effect.unit})", fontsize=8)
        ax.set_ylabel("corrected RMS / noise floor", fontsize=8)
        ax.grid(alpha=0.3, which="both")
        for handle, label in zip(*ax.get_legend_handles_labels(), strict=True):
            handles.setdefault(label, handle)
    for ax in list(axes.flat)[len(names) :]:
        ax.set_visible(False)
    fig.legend(handles.values(), handles.keys(), loc="lower center", ncol=4, fontsize=8, frameon=False)
    fig.tight_layout(rect=(0, 0.06 if nrows > 1 else 0.12, 1, 1))
    fig.savefig(path, dpi=100)
    plt.close(fig)


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--out", default="out/effects_study")
    parser.add_argument("--quick", action="store_true", help="three magnitudes, one seed")
    parser.add_argument(
        "--sensitivity", action="store_true", help="also the thresholds against the noise and the first reference"
    )
    parser.add_argument(
        "--effects", help="comma-separated effect names (default all): " + ",".join(e.name for e in EFFECTS)
    )
    args = parser.parse_args(argv)
    effects = EFFECTS
    if args.effects:
        known = {e.name: e for e in EFFECTS}
        unknown = [n for n in args.effects.split(",") if n not in known]
        if unknown:
            parser.error(f"unknown effect {unknown[0]!r}")
        effects = tuple(known[n] for n in args.effects.split(","))
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    cases = run_study(effects, quick=args.quick)
    table = aggregate(cases)
    limits = thresholds(table)
    cases.to_csv(out / "cases.csv", index=False)
    table.to_csv(out / "effects.csv", index=False)
    limits.to_csv(out / "thresholds.csv", index=False)
    sections = [  # one table per effect
        f"## {e.name}: {e.label}\n\nright model: {e.right_model or 'none (no state)'}\n\n"
        + format_table(table[table["effect"] == e.name].drop(columns=["effect"]), markdown=True)
        for e in effects
    ]
    (out / "effects.md").write_text("\n\n".join(sections) + "\n", encoding="utf-8")
    (out / "thresholds.md").write_text(format_table(limits, markdown=True) + "\n", encoding="utf-8")
    plot(table, out / "effects.png")
    s = SCENARIO
    print(
        f"scenario: averaged model, {s.profile.describe()}, {s.duration:g} s at {s.sample_rate:g} Hz, reference "
        f"{s.reference.describe()} s, scored after {s.scored_from:g} s; seeds {sorted(set(cases['seed']))}"
    )
    print(format_table(table))
    print()
    print(format_table(limits))
    print(f"wrote {', '.join(str(out / n) for n in ('cases.csv', 'effects.csv', 'thresholds.csv', 'effects.png'))}")
    if args.sensitivity:
        table = sensitivity(
            tuple(e for e in effects if e.right_model != "base"), seeds=(0,) if args.quick else (0, 1, 2)
        )
        table.to_csv(out / "sensitivity.csv", index=False)
        (out / "sensitivity.md").write_text(format_table(table, markdown=True) + "\n", encoding="utf-8")
        plot_sensitivity(table, out / "sensitivity.png")
        print()
        print(format_table(table))
        print(f"wrote {out / 'sensitivity.csv'}, {out / 'sensitivity.png'}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
