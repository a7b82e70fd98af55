"""Allan deviation of the raw, EKF-corrected and thesis-corrected gyro output (issue 14, item 4).

A long constant-rate run of the seed gyro with an angle random walk and a
small readout noise: table reference for the first ``--reference-s``
seconds only, then the gyro runs free. The Allan deviation of each output's
error against the simulator's true case angle, over the free-running part
(where the filter is not tied to a reference), is drawn with its IEEE 952
read-off (cvgnav.allan), beside the closed form of the gyro's own noise
sqrt(3 Q^2 / tau^2 + N^2 / tau): what a perfect correction of the periodic
error would leave.

    .venv/bin/python experiments/allan_deviation.py --out out/allan

writes ``allan_deviation.png`` and ``allan_deviation.csv`` (the read-off
table, also printed).

What it shows (defaults, seed 1): the raw output's Allan deviation is the
periodic error's (a hump near tau = 1 s, then the 1/tau fall of a sinusoid
with its notches): not a power-law sum, so nothing is read off it. Both
corrections bring the curve down onto the gyro's own noise and read
Q = 0.0050 deg and N = 0.196 (EKF) / 0.199 (thesis) deg/sqrt(h) against the
simulated 0.005 and 0.2. The two corrected curves coincide: at a constant
rate the thesis sinusoid is right, and what it leaves (the line's
second-order scale-factor error, 3.2 deg RMS over the run against the EKF's
0.31) is a constant rate error, which the Allan deviation cannot see. The
simulator has no flicker (bias-instability) source, so the curve still falls
at the longest reliable tau and B is an upper bound (about 1.3 deg/h).
"""

from __future__ import annotations

import argparse
import math
from pathlib import Path

import numpy as np
import pandas as pd

from cvgnav.allan import allan_deviation, noise_terms
from cvgnav.ekf_model import EkfSettings
from cvgnav.logio import TurntableLog
from cvgnav.params import SEED_GYRO
from cvgnav.plots import allan_axes, new_figure
from cvgnav.profiles import ConstantRate, ReferenceSegments
from cvgnav.simulate import simulate
from cvgnav.units import DEG, DEG_PER_H, DEG_PER_RT_H
from cvgnav.workflow import run_methods

LABELS = {"raw": "raw gyro", "ekf": "EKF-corrected", "batch": "thesis-corrected"}


def run(args: argparse.Namespace) -> pd.DataFrame:
    gyro = SEED_GYRO.replace(
        angle_random_walk=args.arw_deg_rt_h * DEG_PER_RT_H, readout_noise=args.readout_noise_deg * DEG
    )
    sim = simulate(
        gyro,
        ConstantRate(args.rate_deg_s * DEG),
        duration=args.duration,
        sample_rate=args.sample_rate,
        reference=ReferenceSegments(((0.0, args.reference_s),)),
        rng=np.random.default_rng(args.seed),
    )
    log = TurntableLog.from_simulation(sim)
    settings = EkfSettings(angle_random_walk_deg_per_rt_h=args.arw_deg_rt_h)
    results = run_methods(log, methods=("ekf", "batch"), settings=settings)
    free = sim.time > args.reference_s
    outputs = {"raw": sim.gyro_angle} | {name: r.corrected_angle for name, r in results.items()}
    curves, terms, rows = {}, {}, []
    for name, angle in outputs.items():
        error = (angle - sim.case_angle)[free]
        adev = allan_deviation(sim.time[free], error)
        read = noise_terms(adev)
        label = LABELS[name]
        curves[label], terms[label] = adev, read
        values = read.to_dict()
        rows.append(
            {
                "output": label,
                "rms_error_deg": math.sqrt(np.mean(error**2)) / DEG,
                "angle_white_noise_deg": values["angle_white_noise_deg"],
                "angle_random_walk_deg_per_rt_h": values["angle_random_walk_deg_per_rt_h"],
                "bias_instability_deg_per_h": values["bias_instability_deg_per_h"],
                "bias_instability_is_bound": values["bias_instability_bound"],
                "bias_instability_tau_s": values["bias_instability_tau_s"],
                "fit_log_rms": values["fit_log_rms"],
            }
        )
    table = pd.DataFrame(rows).set_index("output")
    figure(curves, terms, gyro, args).savefig(args.out / "allan_deviation.png")
    table.to_csv(args.out / "allan_deviation.csv")
    return table


def figure(curves, terms, gyro, args):
    fig = new_figure((8.0, 5.6), dpi=110)
    ax = fig.add_subplot(1, 1, 1)
    allan_axes(ax, curves, terms)
    tau = next(iter(curves.values())).tau
    q, n = gyro.readout_noise, gyro.angle_random_walk
    closed = np.sqrt(3 * q**2 / tau**2 + n**2 / tau) / DEG_PER_H
    ax.plot(tau, closed, "k:", lw=1.5, label="the gyro's own noise: $\\sqrt{3Q^2/\\tau^2 + N^2/\\tau}$")
    ax.legend(fontsize=7.5, loc="lower left")
    ax.set_title(
        f"{args.duration:g} s at {args.rate_deg_s:g} deg/s, reference 0-{args.reference_s:g} s, then free; "
        f"simulated N = {args.arw_deg_rt_h:g} deg/$\\sqrt{{h}}$, Q = {args.readout_noise_deg:g} deg\n"
        "error against the true angle after the reference; dashed: the -1/2 line read off; "
        "large dot: 0.664 B (open: a bound)",
        fontsize=8.5,
    )
    fig.tight_layout()
    return fig


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--out", type=Path, default=Path("out/allan"))
    parser.add_argument("--duration", type=float, default=1800.0, help="s")
    parser.add_argument("--sample-rate", type=float, default=100.0, help="Hz")
    parser.add_argument("--rate-deg-s", type=float, default=180.0, help="constant table rate, deg/s")
    parser.add_argument("--reference-s", type=float, default=120.0, help="reference from 0 to this time, s")
    parser.add_argument("--arw-deg-rt-h", type=float, default=0.2, help="simulated angle random walk, deg/sqrt(h)")
    parser.add_argument("--readout-noise-deg", type=float, default=0.005, help="white readout noise, deg")
    parser.add_argument("--seed", type=int, default=1)
    args = parser.parse_args()
    args.out.mkdir(parents=True, exist_ok=True)
    table = run(args)
    with pd.option_context("display.width", 200, "display.max_columns", 20, "display.float_format", "{:.4g}".format):
        print(table)
    print(f"truth: N = {args.arw_deg_rt_h:g} deg/sqrt(h), Q = {args.readout_noise_deg:g} deg; written to {args.out}")


if __name__ == "__main__":
    main()
