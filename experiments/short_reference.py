"""Efforts logged, a short turntable reference: the filter's sigma against its errors.

    .venv/bin/python experiments/short_reference.py [--seeds 10] [--quick] [--out out/short_reference.md]

The seed gyro (noise-free efforts, the simulator's default), sine 120 +- 90 deg/s of period 10 s, 60 s,
efforts logged, corrected by the EKF with default settings. One thing varied at a time from the case
``--reference 0-3 --sample-rate 200`` (the reference's length, the log rate, ``model=base``, the adaptive
walks off, the sine's period); for each, seed 3 alone and the ensemble over seeds 1..N: the corrected
angle's RMS over sigma_r, the fraction of samples inside 1 sigma, ``consistent``, the chosen model, the
drift's z (the truth is 0), the largest |error|/sigma of c, s, d in the first 3 s, the amplitude effort's
Ljung-Box p over the run; over the seeds the mean z^2 of the drift and of the final angle error (1 for a
filter whose sigma is right). Seeded; ``--quick``: two cases, two seeds (a few seconds). Findings:
tests/test_effort_start.py and cvgnav/run_warnings.py notes.
"""

from __future__ import annotations

import argparse
import math
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from cvgnav import ekf
from cvgnav.innovations import ljung_box
from cvgnav.logio import TurntableLog
from cvgnav.params import SEED_GYRO
from cvgnav.profiles import ReferenceSegments, SineRate
from cvgnav.simulate import simulate
from cvgnav.units import DEG


@dataclass(frozen=True)
class Case:
    """One variation of the log or of the filter (``reference_s``: the reference's end, s)."""

    name: str
    reference_s: float = 3.0
    sample_rate: float = 200.0
    period_s: float = 10.0
    settings: dict = field(default_factory=dict)


CASES = (
    Case("reference 0-3 s, 200 Hz (the case)"),
    Case("reference 0-10 s", reference_s=10.0),
    Case("reference 0-30 s", reference_s=30.0),
    Case("500 Hz", sample_rate=500.0),
    Case("model=base", settings={"model": "base"}),
    Case("adaptive walks off", settings={"adaptive_walks": False}),
    Case("sine period 7 s", period_s=7.0),
)
COLUMNS = ("rms_floor", "inside", "consistent", "model", "drift_z", "start_z", "effort_p", "end_z")


def score(case: Case, seed: int) -> dict:
    """Simulate and correct one log of ``case`` and score it against the simulator's truth.

    Parameters
    ----------
    case : Case
        The variation.
    seed : int
        Seed of the simulation.

    Returns
    -------
    dict
        :data:`COLUMNS`: RMS/sigma_r, fraction inside 1 sigma, ``consistent``, the chosen model,
        drift z, the largest |z| of c, s, d over t < 3 s, the amplitude effort's Ljung-Box p, the final angle's z.
    """
    profile = SineRate(120 * DEG, 90 * DEG, case.period_s)
    sim = simulate(SEED_GYRO, profile, duration=60.0, sample_rate=case.sample_rate, rng=np.random.default_rng(seed),
                   reference=ReferenceSegments(((0.0, case.reference_s),)), efforts=True, seed=seed)  # fmt: skip
    out = ekf.correct_log(
        TurntableLog(frame=sim.to_frame(), params=sim.params), settings=ekf.EkfSettings(**case.settings)
    )
    s, p, m, run = out.summary(), sim.params, out.model, out.run
    error, sigma = out.corrected_angle - sim.case_angle, out.corrected_angle_sigma
    truth = {
        "damping_mismatch_cos": p.damping_mismatch * math.cos(2 * p.theta_tau),
        "damping_mismatch_sin": p.damping_mismatch * math.sin(2 * p.theta_tau),
        "mean_decay": 2 * p.mean_decay_rate,
    }
    early = run.time < 3.0
    z = [(out.states[early, m.index(k)] - v) / np.sqrt(out.state_variance[early, m.index(k)]) for k, v in truth.items()]
    start = float(np.max(np.abs(z)))
    nu = run.extra_innovation[:, 0] / np.sqrt(run.extra_innovation_variance[:, 0])
    nu = nu[np.isfinite(nu)] - np.nanmean(nu)
    r = np.array([nu[:-k] @ nu[k:] for k in range(1, 21)]) / (nu @ nu)
    return {
        "rms_floor": math.sqrt(np.mean(error**2)) / p.readout_noise,
        "inside": float(np.mean(np.abs(error) < sigma)),
        "consistent": s["consistent"],
        "model": s["error_model_evidence"].get("winner", s["error_model_evidence"]["model"]),
        "drift_z": s["drift_deg_per_h"] / s["drift_sigma_deg_per_h"],
        "start_z": start,
        "effort_p": ljung_box(r, nu.size)[1],
        "end_z": float(error[-1] / sigma[-1]),
    }


def table(cases: tuple[Case, ...], seeds: range) -> str:
    """The Markdown table: seed 3 (when among ``seeds``, else the first) and the ensemble, one row per case.

    Parameters
    ----------
    cases : tuple of Case
        The variations.
    seeds : range
        The seeds.

    Returns
    -------
    str
    """
    head = ("| case | seed RMS/σr | in 1σ | consistent | model | drift z | start z(c,s,d) | effort LB p "
            "| median RMS/σr | mean in 1σ | mean drift z² | mean end z² | consistent |")  # fmt: skip
    lines = [head, "|" + "---|" * (head.count("|") - 1)]
    one = 3 if 3 in seeds else seeds[0]
    for case in cases:
        rows = {seed: score(case, seed) for seed in seeds}
        a = rows[one]
        drift = np.mean([r["drift_z"] ** 2 for r in rows.values()])
        end = np.mean([r["end_z"] ** 2 for r in rows.values()])
        lines.append(
            f"| {case.name} | {a['rms_floor']:.2f} | {100 * a['inside']:.0f} % | {a['consistent']} | {a['model']} "
            f"| {a['drift_z']:+.2f} | {a['start_z']:.1f} | {a['effort_p']:.2g} "
            f"| {np.median([r['rms_floor'] for r in rows.values()]):.2f} "
            f"| {100 * np.mean([r['inside'] for r in rows.values()]):.0f} % | {drift:.2f} | {end:.2f} "
            f"| {sum(bool(r['consistent']) for r in rows.values())}/{len(rows)} |"
        )
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> str:
    """Run the study and print (and with ``--out`` write) its table.

    Parameters
    ----------
    argv : list of str, optional
        Command-line arguments (default ``sys.argv[1:]``).

    Returns
    -------
    str
        The table.
    """
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--seeds", type=int, default=10)
    parser.add_argument("--quick", action="store_true")
    parser.add_argument("--out", type=Path)
    args = parser.parse_args(argv)
    cases, seeds = (CASES[:2], range(3, 5)) if args.quick else (CASES, range(1, args.seeds + 1))
    text = table(cases, seeds)
    print(text)
    if args.out is not None:
        args.out.parent.mkdir(parents=True, exist_ok=True)
        args.out.write_text(text + "\n")
    return text


if __name__ == "__main__":
    main()
