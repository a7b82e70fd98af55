"""EKF study: accuracy on every profile, consistency over a long Monte Carlo, EKF against the thesis method.

    .venv/bin/python experiments/ekf_study.py [--out out/ekf_study] [--runs 200] [--workers 2]

Prints every figure of docs/ekf.md and writes ``scenarios.csv``,
``nees.csv`` and ``nees.png`` under ``--out``. Seeded: the numbers do not
depend on ``--workers``.
"""

from __future__ import annotations

import argparse
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path

import numpy as np
import pandas as pd

from cvgnav import consistency as cs
from cvgnav import ekf
from cvgnav.compare import compare_log
from cvgnav.logio import TurntableLog
from cvgnav.params import SEED_GYRO
from cvgnav.profiles import ConstantRate, RateSteps, ReferenceSegments, SineRate
from cvgnav.simulate import simulate
from cvgnav.units import DEG

PROFILES = {
    "constant 180": ConstantRate(180.0 * DEG),
    "steps 180,60,-120,30": RateSteps((180.0 * DEG, 60.0 * DEG, -120.0 * DEG, 30.0 * DEG), 15.0),
    "sine 120+-90/10s": SineRate(120.0 * DEG, 90.0 * DEG, 10.0),
}


def scenarios(seeds=range(5)) -> pd.DataFrame:
    sigma = SEED_GYRO.readout_noise
    rows = []
    for name, profile in PROFILES.items():
        for ref_name, ref in (("all", ReferenceSegments(None)), ("first third", ReferenceSegments(((0.0, 20.0),)))):
            for seed in seeds:
                res = simulate(
                    SEED_GYRO, profile, duration=60.0, sample_rate=500.0, reference=ref, rng=np.random.default_rng(seed)
                )
                log = TurntableLog.from_simulation(res)
                table = compare_log(log).to_frame()
                corr = ekf.correct_log(log)
                err = corr.corrected_angle - res.case_angle
                window = res.time > (5.0 if ref.intervals is None else 20.0)
                s = corr.summary()
                rows.append(
                    {
                        "profile": name,
                        "reference": ref_name,
                        "seed": seed,
                        "ekf_rms_over_sigma": np.sqrt(np.mean(err[window] ** 2)) / sigma,
                        "ekf_within_1sigma": np.mean(np.abs(err[window]) < corr.corrected_angle_sigma[window]),
                        "z_damping_mismatch": (s["damping_mismatch_per_s"] - SEED_GYRO.damping_mismatch)
                        / s["damping_mismatch_sigma_per_s"],
                        "z_theta_tau": (s["theta_tau_deg"] - SEED_GYRO.theta_tau / DEG) / s["theta_tau_sigma_deg"],
                        "thesis_rms_vs_ref_deg": table.loc["batch", "rms_vs_reference_deg"],
                        "ekf_rms_vs_ref_deg": table.loc["ekf", "rms_vs_reference_deg"],
                        "ekf_vs_thesis": table.loc["ekf", "vs_thesis"],
                        "thesis_detrended_deg": table.loc["batch", "rms_detrended_deg"],
                        "ekf_detrended_deg": table.loc["ekf", "rms_detrended_deg"],
                    }
                )
    return pd.DataFrame(rows)


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--out", default="out/ekf_study")
    parser.add_argument("--runs", type=int, default=200)
    parser.add_argument("--workers", type=int, default=2)
    parser.add_argument("--seed", type=int, default=2024)
    args = parser.parse_args(argv)
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)

    frame = scenarios()
    frame.to_csv(out / "scenarios.csv", index=False)
    with pd.option_context("display.width", 200, "display.max_columns", 20, "display.float_format", "{:.4g}".format):
        print(frame.groupby(["profile", "reference"]).agg(["mean", "max"]).drop(columns="seed").T.to_string())

    specs = {
        "truth from prior, constant 180, 60 s @ 100 Hz": cs.MonteCarloSpec(duration=60.0, sample_rate=100.0),
        "seed gyro, sine, 60 s @ 100 Hz": cs.MonteCarloSpec(
            duration=60.0, sample_rate=100.0, truth_from_prior=False, profile=SineRate(120 * DEG, 90 * DEG, 10.0)
        ),
        "truth from prior, steps, reference 0-20 s": cs.MonteCarloSpec(
            duration=60.0,
            sample_rate=100.0,
            profile=PROFILES["steps 180,60,-120,30"],
            reference=ReferenceSegments(((0.0, 20.0),)),
        ),
    }
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(len(specs), 1, figsize=(9, 3 * len(specs)), sharex=True)
    nees_frames = []
    with ProcessPoolExecutor(max_workers=args.workers) as pool:
        for ax, (name, spec) in zip(axes, specs.items(), strict=True):
            result = cs.run_monte_carlo(spec, runs=args.runs, seed=args.seed, executor=pool)
            lo, hi = result.nees_bounds()
            z_delta, z_theta = result.damping_mismatch_error, result.theta_tau_error
            print(
                f"{name}: {result.runs} runs, average NEES inside [{lo:.3f}, {hi:.3f}] at "
                f"{100 * result.nees_fraction_inside():.1f} % of epochs; "
                f"NIS {100 * result.nis_fraction_inside():.1f} %; "
                f"mean NEES {result.average_nees.mean():.3f} (n = {result.dim}); "
                f"z(Delta) mean {z_delta.mean():+.3f} std {z_delta.std():.3f}; "
                f"z(theta_tau) mean {z_theta.mean():+.3f} std {z_theta.std():.3f}"
            )
            f = result.to_frame()
            f["experiment"] = name
            nees_frames.append(f)
            ax.plot(result.time, result.average_nees, lw=0.8, label="average NEES")
            ax.axhline(lo, color="k", ls="--", lw=0.8, label="95 % bounds")
            ax.axhline(hi, color="k", ls="--", lw=0.8)
            ax.set_title(name, fontsize=9)
            ax.set_ylabel("NEES")
            ax.legend(fontsize=8, loc="upper right")
    axes[-1].set_xlabel("time, s")
    fig.tight_layout()
    fig.savefig(out / "nees.png", dpi=110)
    pd.concat(nees_frames).to_csv(out / "nees.csv", index=False)

    res = simulate(
        SEED_GYRO,
        SineRate(120 * DEG, 90 * DEG, 10.0),
        duration=600.0,
        sample_rate=200.0,
        rng=np.random.default_rng(args.seed),
    )
    known = ekf.EkfSettings(readout_noise_deg=SEED_GYRO.readout_noise / DEG)
    for label, settings in (("known readout noise", known), ("estimated readout noise", None)):
        corr = ekf.correct_log(TurntableLog.from_simulation(res), settings=settings)
        t = cs.nis_test(corr.run.innovation, corr.run.innovation_variance, window=1000)
        print(
            f"NIS, one 600 s run ({label}): mean {t.mean:.4f} in [{t.bounds[0]:.4f}, {t.bounds[1]:.4f}]: "
            f"{t.inside}; windows of 1000 inside: {100 * t.window_fraction_inside:.1f} %"
        )
    print(f"wrote {out / 'scenarios.csv'}, {out / 'nees.csv'}, {out / 'nees.png'}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
