"""In-run calibration planning (issue 14 item 6): how long and how often must a reference be, for a given residual.

    .venv/bin/python experiments/calibration_planning.py [--out out/calibration_planning] [--quick]

A long varying-rate run (:data:`RUN`) is simulated once per seed with the
table angle logged everywhere; each reference plan (:class:`Plan`) then keeps
the table angle only inside its windows and the EKF, default settings
(``model=auto``), corrects the log. Two kinds of plan:

- ``single L``: one reference of L seconds at the start, nothing after;
- ``L every S``: references of L seconds starting every S seconds (t mod S < L);
- ``F + L every S``: a first reference of F seconds, then L seconds every S
  (the start-up calibration with sparse fixes after it).

Scored per plan (pooled or medians over the seeds, :func:`summarise`), the corrected angle minus the true
case angle, over the samples outside the reference:

- ``residual_after``: RMS over the readout-noise floor (the true readout
  noise sigma) after the first window ends;
- ``residual_end``: the same over the last :data:`END_WINDOW_S` seconds of the run;
- ``inside_1sigma``: fraction of those samples within the reported 1 sigma
  (0.68 when the sigma is honest);
- ``convergence_s``: the time at which the filter's Delta(1/tau) sigma first
  falls below :data:`CONVERGED_FRACTION` of its estimate (the sigma bounded by
  sqrt(var c + var s), which is at least the radial one); NaN never.

The recommendation table gives, for each target residual (:data:`TARGETS`) and
each score (after the first window, at the end), the plan of least reference
time (total seconds of table angle) whose median score meets it, single or
periodic: what a test is planned with.

Writes ``plans.csv`` (one row per plan and seed), ``summary.csv`` (medians per
plan), ``recommendation.csv`` / ``.md`` and ``tradeoff.png`` under ``--out``.
Seeded: the same numbers on every run. The notebook
``notebooks/calibration_planning.py`` runs a small grid of it.
"""

from __future__ import annotations

import argparse
import math
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pandas as pd

from cvgnav import ekf
from cvgnav.params import SEED_GYRO, GyroParameters
from cvgnav.profiles import Profile, ReferenceSegments, SineRate
from cvgnav.simulate import SimulationResult, simulate
from cvgnav.units import DEG, DEG_PER_H, DEG_PER_RT_H

TARGETS = (1.05, 1.2)
"""Residuals (RMS over the floor) the recommendation is made for."""
END_WINDOW_S = 60.0
"""The end-of-run score is over this many last seconds."""
CONVERGED_FRACTION = 0.02
"""Delta(1/tau) has converged when its sigma is below this fraction of its estimate."""
RESIDUAL_AXIS_TOP = 2.0
"""The trade-off figure's residual axis ends here (RMS over the floor); larger ones are drawn at the top."""


@dataclass(frozen=True)
class Run:
    """The long run every plan is scored on."""

    params: GyroParameters = SEED_GYRO.replace(drift=2.0 * DEG_PER_H, angle_random_walk=0.01 * DEG_PER_RT_H)
    profile: Profile = SineRate(120.0 * DEG, 90.0 * DEG, 10.0)
    duration: float = 600.0
    sample_rate: float = 100.0

    def simulate(self, seed: int) -> SimulationResult:
        """The run, the table angle logged everywhere (a plan masks it).

        Parameters
        ----------
        seed : int
            Seed of the run.

        Returns
        -------
        SimulationResult
        """
        return simulate(
            self.params, self.profile, duration=self.duration, sample_rate=self.sample_rate,
            reference=ReferenceSegments(None), rng=np.random.default_rng(seed),
        )  # fmt: skip


RUN = Run()
QUICK_RUN = Run(duration=240.0, sample_rate=50.0)


@dataclass(frozen=True)
class Plan:
    """A reference plan: a first window of ``first`` seconds (default ``length``), then ``length`` every ``spacing``.

    ``spacing`` None: the first window only (a single initial reference).
    """

    length: float
    spacing: float | None = None
    first: float | None = None

    @property
    def first_window(self) -> float:
        """Length of the first window, s."""
        return self.length if self.first is None else self.first

    @property
    def name(self) -> str:
        """``single 20 s``, ``5 s every 60 s`` or ``20 s + 2 s every 60 s``."""
        if self.spacing is None:
            return f"single {self.first_window:g} s"
        start = "" if self.first is None else f"{self.first:g} s + "
        return f"{start}{self.length:g} s every {self.spacing:g} s"

    @property
    def kind(self) -> str:
        """``single``, ``periodic`` or ``first+periodic``."""
        if self.spacing is None:
            return "single"
        return "periodic" if self.first is None else "first+periodic"

    def mask(self, time: np.ndarray) -> np.ndarray:
        """Where the table angle is logged.

        Parameters
        ----------
        time : ndarray, shape (N,)
            Sample times, s (from 0).

        Returns
        -------
        ndarray of bool, shape (N,)
        """
        first = time < self.first_window
        if self.spacing is None:
            return first
        return first | (np.mod(time, self.spacing) < self.length)


SINGLE_LENGTHS = (2.0, 5.0, 10.0, 20.0, 40.0, 80.0, 160.0)
PERIODIC = tuple(Plan(length, spacing) for length in (1.0, 2.0, 5.0, 10.0) for spacing in (30.0, 60.0, 120.0, 240.0))
FIRST_PERIODIC = tuple(Plan(length, spacing, first) for first in (10.0, 20.0) for length in (1.0, 2.0)
                       for spacing in (60.0, 120.0))  # fmt: skip
PLANS = tuple(Plan(length) for length in SINGLE_LENGTHS) + PERIODIC + FIRST_PERIODIC
"""The full grid."""
QUICK_PLANS = (Plan(5.0), Plan(20.0), Plan(60.0), Plan(2.0, 60.0), Plan(5.0, 60.0), Plan(2.0, 60.0, 20.0))
"""The notebook's small grid."""


def score_plan(plan: Plan, sim: SimulationResult, seed: int) -> dict:
    """Correct one run under one plan (default EKF settings) and score it (module notes).

    Parameters
    ----------
    plan : Plan
        The reference plan.
    sim : SimulationResult
        The run (:meth:`Run.simulate`).
    seed : int
        Its seed, for the row.

    Returns
    -------
    dict
        One row of ``plans.csv``.
    """
    t = sim.time
    logged = plan.mask(t)
    corr = ekf.correct(
        time=t,
        gyro_angle=sim.gyro_angle,
        pattern_angle=sim.measured_pattern_angle,
        table_angle=np.where(logged, sim.table_angle, np.nan),
        bryan_factor=sim.params.bryan_factor,
    )
    err = corr.corrected_angle - sim.case_angle
    floor = sim.params.readout_noise
    free = ~logged
    after = free & (t >= plan.first_window)
    end = free & (t >= t[-1] - END_WINDOW_S)
    names = corr.model.state_names
    x, var = corr.states, corr.state_variance
    c, s = x[:, names.index("damping_mismatch_cos")], x[:, names.index("damping_mismatch_sin")]
    sigma = np.sqrt(var[:, names.index("damping_mismatch_cos")] + var[:, names.index("damping_mismatch_sin")])
    converged = np.flatnonzero(sigma < CONVERGED_FRACTION * np.hypot(c, s))
    summary = corr.summary()

    def rms(where: np.ndarray) -> float:
        return float(np.sqrt(np.mean(err[where] ** 2)) / floor) if where.any() else math.nan

    return {
        "plan": plan.name,
        "kind": plan.kind,
        "first_s": plan.first_window,
        "length_s": plan.length,
        "spacing_s": plan.spacing if plan.spacing is not None else math.nan,
        "seed": seed,
        "reference_s": round(float(np.count_nonzero(logged) * np.median(np.diff(t))), 6),
        "residual_after": rms(after),
        "residual_end": rms(end),
        "inside_1sigma": float(np.mean(np.abs(err[after]) <= corr.corrected_angle_sigma[after])),
        "convergence_s": float(t[converged[0]]) if converged.size else math.nan,
        "model": summary["error_model_evidence"]["model"],
        "consistent": summary.get("consistent"),
    }


def run_study(plans: tuple[Plan, ...] = PLANS, *, run: Run = RUN, seeds: tuple[int, ...] = (0, 1, 2)) -> pd.DataFrame:
    """Every plan on every seed (``plans.csv``).

    Parameters
    ----------
    plans : tuple of Plan
        The grid.
    run : Run
        The long run.
    seeds : tuple of int
        The runs' seeds (one simulation each, shared by every plan).

    Returns
    -------
    pandas.DataFrame
        One row per plan and seed (:func:`score_plan`).
    """
    rows = []
    for seed in seeds:
        sim = run.simulate(seed)
        rows += [score_plan(plan, sim, seed) for plan in plans]
    return pd.DataFrame(rows)


def summarise(rows: pd.DataFrame) -> pd.DataFrame:
    """Per plan over the seeds, in the grid's order (``summary.csv``).

    Parameters
    ----------
    rows : pandas.DataFrame
        What :func:`run_study` returned.

    Returns
    -------
    pandas.DataFrame
        ``plan, kind, first_s, length_s, spacing_s, reference_s``; ``residual_after``
        and ``residual_end`` pooled over the seeds (the root mean square of
        the seeds' values: one unlucky seed counts); ``inside_1sigma`` and
        ``convergence_s`` (medians; NaN when not reached in half the seeds),
        ``consistent_fraction``, ``seeds``.
    """
    groups = rows.groupby("plan", sort=False)
    out = groups[["kind", "first_s", "length_s", "spacing_s", "reference_s"]].first()
    for score in ("residual_after", "residual_end"):  # pooled: the RMS over every seed's samples
        out[score] = groups[score].apply(lambda r: float(np.sqrt(np.mean(np.square(r)))))
    out[["inside_1sigma", "convergence_s"]] = groups[["inside_1sigma", "convergence_s"]].median()
    out["consistent_fraction"] = groups["consistent"].apply(lambda v: float(np.mean([x is True for x in v])))
    out["seeds"] = groups.size()
    return out.reset_index()


def recommend(summary: pd.DataFrame, targets: tuple[float, ...] = TARGETS) -> pd.DataFrame:
    """The plan of least reference time that meets each target residual, per score and kind of plan.

    Parameters
    ----------
    summary : pandas.DataFrame
        What :func:`summarise` returned.
    targets : tuple of float
        Residuals, RMS over the floor.

    Returns
    -------
    pandas.DataFrame
        ``target, score`` (``residual_after`` or ``residual_end``), ``kind``
        (``single``, ``periodic``, ``first+periodic`` or ``any``), ``plan`` (``-`` when none of the
        grid meets it), ``reference_s``, the plan's score and its ``convergence_s``.
    """
    rows = []
    for target in targets:
        for score in ("residual_after", "residual_end"):
            for kind in ("single", "periodic", "first+periodic", "any"):
                pool = summary if kind == "any" else summary[summary["kind"] == kind]
                ok = pool[pool[score] <= target].sort_values(["reference_s", score], kind="stable")
                best = ok.iloc[0] if len(ok) else None
                rows.append(
                    {
                        "target": target,
                        "score": score,
                        "kind": kind,
                        "plan": best["plan"] if best is not None else "-",
                        "reference_s": best["reference_s"] if best is not None else math.nan,
                        "value": best[score] if best is not None else math.nan,
                        "convergence_s": best["convergence_s"] if best is not None else math.nan,
                    }
                )
    return pd.DataFrame(rows)


def format_table(frame: pd.DataFrame, *, markdown: bool = False) -> str:
    """An aligned text (or markdown) table, numbers in 4 significant digits.

    Parameters
    ----------
    frame : pandas.DataFrame
        Any table.
    markdown : bool
        A GitHub markdown table instead.

    Returns
    -------
    str
    """

    def cell(v: object) -> str:
        if isinstance(v, float | np.floating):
            return "-" if math.isnan(v) else f"{v:.4g}"
        return str(v)

    rows = [list(frame.columns)] + [[cell(v) for v in r] for r in frame.itertuples(index=False)]
    widths = [max(len(r[i]) for r in rows) for i in range(len(rows[0]))]
    if markdown:
        lines = ["| " + " | ".join(c.ljust(w) for c, w in zip(r, widths, strict=True)) + " |" for r in rows]
        lines.insert(1, "|" + "|".join("-" * (w + 2) for w in widths) + "|")
        return "\n".join(lines)
    return "\n".join("  ".join(c.rjust(w) for c, w in zip(r, widths, strict=True)).rstrip() for r in rows)


def plot_tradeoff(summary: pd.DataFrame, path: Path | None = None, targets: tuple[float, ...] = TARGETS):
    """The trade-off: residuals and convergence time against the reference time a plan costs.

    Parameters
    ----------
    summary : pandas.DataFrame
        What :func:`summarise` returned.
    path : Path, optional
        Where to write the PNG; None: only return the figure.
    targets : tuple of float
        Drawn as horizontal lines.

    Returns
    -------
    matplotlib.figure.Figure
    """
    import matplotlib.pyplot as plt
    from matplotlib.ticker import FormatStrFormatter, NullFormatter

    fig, axes = plt.subplots(1, 3, figsize=(15, 4.6))
    styles = {"single": ("o", "C0"), "periodic": ("s", "C1"), "first+periodic": ("D", "C2")}
    recommended = set(recommend(summary, targets)["plan"])

    def label(r: pd.Series) -> str:
        if r["kind"] == "single":
            return f"{r['first_s']:g}"
        text = f"{r['length_s']:g}/{r['spacing_s']:g}"
        return f"{r['first_s']:g}+{text}" if r["kind"] == "first+periodic" else text

    for ax, score, title in (
        (axes[0], "residual_after", "residual after the first reference window"),
        (axes[1], "residual_end", f"residual over the last {END_WINDOW_S:g} s"),
        (axes[2], "convergence_s", f"time until the Delta(1/tau) sigma < {100 * CONVERGED_FRACTION:g} % of it"),
    ):
        residual = score != "convergence_s"
        values = summary[score]
        # residuals: a linear axis up to RESIDUAL_AXIS_TOP (the region a plan is chosen in), the rest drawn
        # hollow at the top with their value; convergence: hollow at the top when never reached
        top = RESIDUAL_AXIS_TOP if residual else (1.1 * np.nanmax(values) if values.notna().any() else 1.0)
        for kind, (marker, color) in styles.items():
            g = summary[summary["kind"] == kind]
            shown = g[values[g.index] <= top] if residual else g[g[score].notna()]
            over = g.drop(shown.index)
            ax.plot(shown["reference_s"], shown[score], marker, color=color, label=kind, ms=6, ls="none")
            ax.plot(over["reference_s"], np.full(len(over), top), marker, mfc="none", color=color, ms=6, ls="none")
            for _, r in shown.iterrows():
                if r["plan"] in recommended or (residual and r[score] > max(targets)):
                    ax.annotate(label(r), (r["reference_s"], r[score]), fontsize=6, xytext=(3, 3),
                                textcoords="offset points")  # fmt: skip
            for _, r in over.iterrows():
                value = f" ({r[score]:.3g}x)" if residual else ""
                ax.annotate(label(r) + value, (r["reference_s"], top), fontsize=6, rotation=90, xytext=(-3, -4),
                            textcoords="offset points", ha="right", va="top")  # fmt: skip
        ax.set_xscale("log")
        ax.xaxis.set_major_formatter(FormatStrFormatter("%g"))
        ax.xaxis.set_minor_formatter(NullFormatter())
        ax.set_xlabel("total reference time in the run, s")
        ax.set_title(title, fontsize=9)
        ax.grid(alpha=0.3, which="both")
        if residual:
            ax.set_ylim(0.95, top * 1.02)
            ax.set_ylabel("corrected RMS / noise floor (hollow: off the axis)")
            for target in targets:
                ax.axhline(target, color="k", lw=0.8, ls="--")
                ax.annotate(f"{target:g}x", (ax.get_xlim()[0], target), fontsize=7, xytext=(2, 2),
                            textcoords="offset points")  # fmt: skip
        else:
            ax.set_ylim(0.0, top * 1.02)
            ax.set_ylabel("convergence time, s (hollow: never)")
    handles, labels = axes[0].get_legend_handles_labels()
    fig.legend(handles, labels, loc="lower center", ncol=3, fontsize=8, frameon=False,
               title="plan: L (single), L/S (L s every S s), F+L/S (F s first); labelled: recommended, or off target",
               title_fontsize=7)  # fmt: skip
    fig.tight_layout(rect=(0, 0.1, 1, 1))
    if path is not None:
        fig.savefig(path, dpi=100)
    return fig


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--out", default="out/calibration_planning")
    parser.add_argument("--quick", action="store_true", help="the notebook's grid: 240 s at 50 Hz, 6 plans, 3 seeds")
    args = parser.parse_args(argv)
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    run = QUICK_RUN if args.quick else RUN
    rows = run_study(QUICK_PLANS if args.quick else PLANS, run=run, seeds=(0, 1, 2) if args.quick else tuple(range(5)))
    summary = summarise(rows)
    table = recommend(summary)
    rows.to_csv(out / "plans.csv", index=False)
    summary.to_csv(out / "summary.csv", index=False)
    table.to_csv(out / "recommendation.csv", index=False)
    (out / "recommendation.md").write_text(format_table(table, markdown=True) + "\n", encoding="utf-8")
    import matplotlib

    matplotlib.use("Agg")
    plot_tradeoff(summary, out / "tradeoff.png")
    print(
        f"run: {run.profile.describe()}, {run.duration:g} s at {run.sample_rate:g} Hz, drift "
        f"{run.params.drift / DEG_PER_H:g} deg/h, ARW {run.params.angle_random_walk / DEG_PER_RT_H:g} deg/rt(h); "
        f"seeds {sorted(set(rows['seed']))}"
    )
    print(format_table(summary))
    print()
    print(format_table(table))
    print(
        f"wrote {', '.join(str(out / n) for n in ('plans.csv', 'summary.csv', 'recommendation.csv', 'tradeoff.png'))}"
    )
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
