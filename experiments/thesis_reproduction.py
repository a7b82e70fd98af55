"""Reproduce the thesis's batch correction (Section 3.2) on a simulated thesis-like run, then sweep the rate.

Run from the repository root::

    .venv/bin/python experiments/thesis_reproduction.py [--out out/thesis_reproduction] [--seed 1]

What it does
------------
1. Readout noise. A noise-free run of the seed gyro at 180 deg/s (60 s,
   500 Hz) gives std(err) = s and std(err1) = r of the thesis method with no
   noise at all (r is what a single sinusoid cannot describe). White noise
   sigma adds sigma^2 to both variances, so the figure of merit
   R = sqrt((s^2 + sigma^2) / (r^2 + sigma^2)) reaches the thesis's 3.79 at
   sigma^2 = (s^2 - R^2 r^2) / (R^2 - 1) (``thesis.noise_for_figure_of_merit``).
   This is printed beside the closed form sigma = A / sqrt(2 (R^2 - 1)) of
   ``params.THESIS_LIKE_READOUT_NOISE_DEG`` (pure sinusoid of amplitude A,
   nothing absorbed by the line).
2. Thesis run. The same run with that noise and the given seed: the thesis
   method step by step, its six figures (3.2 to 3.7) and its figure of merit.
3. Rate sweep, 30 to 720 deg/s: the thesis method's fitted amplitude (noisy
   and noise-free runs) and the lsq amplitude Delta(1/tau)/(4 k^2 Omega) from
   the fitted Delta(1/tau), against the closed form; the thesis method's
   bias (its line absorbs part of the sinusoid when the record holds few
   periods) is also predicted by running it on the closed-form error itself.

Outputs (under ``--out``; nothing is overwritten without ``--force``):
``figures/fig3_*.png``, ``amplitude_vs_rate.png``, ``rate_sweep.csv``,
``summary.json``.
"""

from __future__ import annotations

import argparse
import json
import math
import sys
from pathlib import Path

import numpy as np
import pandas as pd

from cvgnav import lsq, thesis
from cvgnav.logio import TurntableLog
from cvgnav.params import SEED_GYRO, THESIS_LIKE_READOUT_NOISE_DEG
from cvgnav.plots import THESIS_FIGURE_NAMES, rate_sweep_figure, thesis_figures
from cvgnav.profiles import ConstantRate
from cvgnav.simulate import simulate
from cvgnav.units import DEG

THESIS_FIGURE_OF_MERIT = 3.7902
THESIS_SINE = (0.2658, 2.3763, -0.1484)  # the thesis's x0 = [A w phi] (Appendix 2)
SWEEP_RATES_DEG_S = (30, 45, 60, 90, 120, 180, 270, 360, 540, 720)


def run_log(params, rate_deg_s: float, *, duration: float, sample_rate: float, seed: int) -> TurntableLog:
    """One constant-rate run of the averaged simulator, as a log."""
    result = simulate(
        params,
        ConstantRate(rate_deg_s * DEG),
        duration=duration,
        sample_rate=sample_rate,
        rng=np.random.default_rng(seed),
        seed=seed,
    )
    return TurntableLog.from_simulation(result)


def closed_form_sequential_amplitude(params, rate: float, time: np.ndarray) -> float:
    """The thesis method's amplitude on the closed-form error itself (no noise, no harmonics), rad.

    e(t) = -A cos 2(theta(t) - theta_tau), theta = theta_0 - k Omega t
    (DESIGN 2.4); the line of step 2 takes its projection on [1, t], the
    sinusoid of step 4 fits what is left.
    """
    k = params.bryan_factor
    amp = params.error_amplitude(rate)
    theta = -k * rate * time
    e = -amp * np.cos(2.0 * (theta - params.theta_tau))
    return thesis.thesis_fit(time, e, bryan_factor=k).sinusoid_fit.amplitude


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--out", default="out/thesis_reproduction", help="output folder (default %(default)s)")
    parser.add_argument("--seed", type=int, default=1, help="seed of the noisy runs (default %(default)s)")
    parser.add_argument("--rate", type=float, default=180.0, help="thesis-like rate, deg/s (default %(default)s)")
    parser.add_argument("--duration", type=float, default=60.0, help="run length, s (default %(default)s)")
    parser.add_argument("--sample-rate", type=float, default=500.0, help="Hz (default %(default)s)")
    parser.add_argument(
        "--target",
        type=float,
        default=THESIS_FIGURE_OF_MERIT,
        help="figure of merit to aim the noise at (default the thesis's %(default)s)",
    )
    parser.add_argument(
        "--short-duration",
        type=float,
        default=20.0,
        help="length of the second, shorter noise-free sweep, s (default %(default)s)",
    )
    parser.add_argument("--force", action="store_true", help="replace existing outputs")
    args = parser.parse_args(argv)

    out = Path(args.out)
    fig_dir = out / "figures"
    targets = [fig_dir / n for n in THESIS_FIGURE_NAMES] + [
        out / "amplitude_vs_rate.png",
        out / "rate_sweep.csv",
        out / "summary.json",
    ]
    existing = [p for p in targets if p.exists()]
    if existing and not args.force:
        print(f"thesis_reproduction: {existing[0]} already exists; not overwritten (use --force)", file=sys.stderr)
        return 2
    fig_dir.mkdir(parents=True, exist_ok=True)

    gyro = SEED_GYRO
    k = gyro.bryan_factor
    rate = args.rate * DEG
    common = dict(duration=args.duration, sample_rate=args.sample_rate)

    # 1. readout noise for the thesis's figure of merit
    clean = thesis.correct_thesis(run_log(gyro.replace(readout_noise=0.0), args.rate, seed=0, **common), bryan_factor=k)
    s = float(np.std(clean.error, ddof=1))
    r = float(np.std(clean.residual, ddof=1))
    sigma = thesis.noise_for_figure_of_merit(s, r, args.target)
    amp = gyro.error_amplitude(rate)
    sigma_closed = amp / math.sqrt(2.0 * (args.target**2 - 1.0))
    print(
        f"seed gyro: Delta(1/tau) = {gyro.damping_mismatch:.6g} 1/s, theta_tau = {gyro.theta_tau / DEG:g} deg, "
        f"k = {k:.6g}"
    )
    print(f"closed form at {args.rate:g} deg/s: amplitude {amp / DEG:.5f} deg, 2k Omega = {2 * k * rate:.5f} rad/s")
    print(
        f"noise-free run: std(err) = {s / DEG:.5f} deg, std(err1) = {r / DEG:.3e} deg "
        f"(figure of merit {s / r:.4g} without noise)"
    )
    print(
        f"readout noise for figure of merit {args.target}: sigma = {sigma / DEG:.5f} deg "
        f"(pure-sinusoid closed form {sigma_closed / DEG:.5f} deg; "
        f"params.THESIS_LIKE_READOUT_NOISE_DEG = {THESIS_LIKE_READOUT_NOISE_DEG})"
    )

    # 2. the thesis run
    log = run_log(gyro.replace(readout_noise=sigma), args.rate, seed=args.seed, **common)
    result = thesis.correct_thesis(log, bryan_factor=k)
    fit = result.sinusoid_fit
    sa, sw, sp = fit.sigmas
    print(
        f"\nthesis method, {args.rate:g} deg/s, {args.duration:g} s at {args.sample_rate:g} Hz, "
        f"noise {sigma / DEG:.4f} deg, seed {args.seed}:"
    )
    print(f"  line: a = {result.line_fit.slope / DEG:.6f} deg/s, b = {result.line_fit.intercept / DEG:.5f} deg")
    print(
        f"  spectral start: A0 = {fit.start[0] / DEG:.4f} deg, w0 = {fit.start[1]:.5f} rad/s, "
        f"phi0 = {fit.start[2]:.4f} rad"
    )
    print(
        f"  sinusoid: A = {fit.amplitude / DEG:.5f} +- {sa / DEG:.5f} deg, w = {fit.angular_frequency:.5f} +- "
        f"{sw:.5f} rad/s, phi = {fit.phase:.4f} +- {sp:.4f} rad, converged {fit.converged} "
        f"({fit.evaluations} evaluations)"
    )
    print(f"  thesis's sinusoid: A = {THESIS_SINE[0]}, w = {THESIS_SINE[1]} rad/s, phi = {THESIS_SINE[2]} rad")
    print(f"  figure of merit std(err)/std(err1) = {result.figure_of_merit:.4f} (thesis {THESIS_FIGURE_OF_MERIT})")
    print(
        f"  implied Delta(1/tau) = {result.damping_mismatch:.6g} +- {result.damping_mismatch_sigma:.2g} 1/s, "
        f"theta_tau = {result.theta_tau / DEG:.3f} +- {result.theta_tau_sigma / DEG:.3f} deg"
    )
    with_default = thesis.correct_thesis(run_log(gyro, args.rate, seed=args.seed, **common), bryan_factor=k)
    print(
        f"  with the default noise {THESIS_LIKE_READOUT_NOISE_DEG} deg: figure of merit "
        f"{with_default.figure_of_merit:.4f}"
    )
    for w in result.warnings:
        print(f"  warning: {w}")
    written = thesis_figures(result, fig_dir, force=args.force)

    # 3. rate sweep
    rows = []
    noisy_gyro = gyro.replace(readout_noise=sigma)
    for i, rate_deg in enumerate(SWEEP_RATES_DEG_S):
        w_rate = rate_deg * DEG
        noisy = run_log(noisy_gyro, rate_deg, seed=args.seed + 1000 + i, **common)
        noiseless = run_log(gyro.replace(readout_noise=0.0), rate_deg, seed=0, **common)
        th = thesis.correct_thesis(noisy, bryan_factor=k)
        th0 = thesis.correct_thesis(noiseless, bryan_factor=k)
        ls = lsq.correct_lsq(noisy, bryan_factor=k)
        short = thesis.correct_thesis(
            run_log(
                gyro.replace(readout_noise=0.0),
                rate_deg,
                seed=0,
                duration=args.short_duration,
                sample_rate=args.sample_rate,
            ),
            bryan_factor=k,
        )
        closed = gyro.error_amplitude(w_rate)
        lsq_amp = ls.damping_mismatch / (4 * k**2 * w_rate)
        rows.append(
            {
                "rate_deg_s": rate_deg,
                "periods_in_record": 2 * k * w_rate * args.duration / (2 * math.pi),
                "closed_form_amplitude_deg": closed / DEG,
                "thesis_amplitude_deg": th.sinusoid_fit.amplitude / DEG,
                "thesis_amplitude_sigma_deg": th.sinusoid_fit.sigmas[0] / DEG,
                "thesis_noise_free_amplitude_deg": th0.sinusoid_fit.amplitude / DEG,
                "sequential_prediction_amplitude_deg": closed_form_sequential_amplitude(gyro, w_rate, noiseless.time)
                / DEG,
                "thesis_noise_free_short_amplitude_deg": short.sinusoid_fit.amplitude / DEG,
                "lsq_amplitude_deg": lsq_amp / DEG,
                "lsq_amplitude_sigma_deg": ls.sigma("damping_mismatch") / (4 * k**2 * w_rate) / DEG,
                "thesis_angular_frequency_rad_s": th.sinusoid_fit.angular_frequency,
                "adler_angular_frequency_rad_s": 2 * abs(gyro.mean_precession_rate(w_rate)),
                "thesis_converged": th.sinusoid_fit.converged and th0.sinusoid_fit.converged,
                "thesis_short_converged": short.sinusoid_fit.converged,
                "thesis_figure_of_merit": th.figure_of_merit,
            }
        )
    sweep = pd.DataFrame(rows)
    print("\nrate sweep (amplitude of the periodic case-angle error; bias = fitted / closed form - 1;")
    print(
        f"  'predicted' = thesis method on the closed-form error; 'short' = noise-free {args.short_duration:g} s run):"
    )
    print(
        f"{'rate':>6} {'periods':>8} {'closed':>9} {'thesis':>9} {'bias':>8} {'+-':>7} {'noise-free':>10} "
        f"{'bias':>8} {'predicted':>9} {'lsq bias':>9} {'+-':>7} {'conv':>5} {'short':>8}"
    )
    for row in rows:
        c = row["closed_form_amplitude_deg"]
        print(
            f"{row['rate_deg_s']:6g} {row['periods_in_record']:8.2f} {c:9.5f} {row['thesis_amplitude_deg']:9.5f} "
            f"{row['thesis_amplitude_deg'] / c - 1:+8.2%} {row['thesis_amplitude_sigma_deg'] / c:7.2%} "
            f"{row['thesis_noise_free_amplitude_deg']:10.5f} {row['thesis_noise_free_amplitude_deg'] / c - 1:+8.2%} "
            f"{row['sequential_prediction_amplitude_deg'] / c - 1:+9.2%} {row['lsq_amplitude_deg'] / c - 1:+9.3%} "
            f"{row['lsq_amplitude_sigma_deg'] / c:7.3%} {str(row['thesis_converged']):>5} "
            f"{row['thesis_noise_free_short_amplitude_deg'] / c - 1:+8.2%}"
        )
    rate_sweep_figure(
        sweep["rate_deg_s"],
        {
            "closed form Δ(1/τ)/(4k²Ω)": sweep["closed_form_amplitude_deg"],
            "thesis method (noisy run)": sweep["thesis_amplitude_deg"],
            f"thesis method (noise-free run, {args.duration:g} s)": sweep["thesis_noise_free_amplitude_deg"],
            f"thesis method (noise-free run, {args.short_duration:g} s)": sweep[
                "thesis_noise_free_short_amplitude_deg"
            ],
            "lsq: fitted Δ(1/τ)/(4k²Ω)": sweep["lsq_amplitude_deg"],
        },
        out / "amplitude_vs_rate.png",
        sigmas={
            "thesis method (noisy run)": sweep["thesis_amplitude_sigma_deg"],
            "lsq: fitted Δ(1/τ)/(4k²Ω)": sweep["lsq_amplitude_sigma_deg"],
        },
        force=args.force,
        title=f"Periodic error amplitude vs rate ({args.duration:g} s runs, seed gyro)",
    )
    tmp = out / ".rate_sweep.csv.tmp"
    sweep.to_csv(tmp, index=False)
    tmp.replace(out / "rate_sweep.csv")
    summary = {
        "rate_deg_s": args.rate,
        "duration_s": args.duration,
        "sample_rate_hz": args.sample_rate,
        "seed": args.seed,
        "target_figure_of_merit": args.target,
        "noise_free_err_std_deg": s / DEG,
        "noise_free_err1_std_deg": r / DEG,
        "readout_noise_deg": sigma / DEG,
        "readout_noise_closed_form_deg": sigma_closed / DEG,
        "thesis": result.summary(),
        "figure_of_merit_with_default_noise": with_default.figure_of_merit,
    }
    tmp = out / ".summary.json.tmp"
    tmp.write_text(json.dumps(summary, indent=2) + "\n", encoding="utf-8")
    tmp.replace(out / "summary.json")
    print(
        f"\nwrote {len(written)} figures to {fig_dir}, {out / 'amplitude_vs_rate.png'}, "
        f"{out / 'rate_sweep.csv'}, {out / 'summary.json'}"
    )
    return 0


if __name__ == "__main__":
    sys.exit(main())
