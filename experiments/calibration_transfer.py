"""Calibrate on one turntable run, use the calibration on others (issue 6).

1. Transfer: calibrate the seed gyro on a stepped-rate run with reference
   throughout, then correct runs of other profiles with no reference at all;
   print RMS of corrected minus true angle against the readout noise and the
   fraction of samples inside the reported 1 sigma, over seeded repeats.
2. Refinement: start from a deliberately wrong calibration and refine it on a
   reference segment of growing length; plot the estimate and its 3 sigma
   band against the truth.

    .venv/bin/python experiments/calibration_transfer.py --out out/calibration
"""

from __future__ import annotations

import argparse
import math
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt
import numpy as np
from tqdm import tqdm

from cvgnav import ekf
from cvgnav.calibration import Calibration, apply_calibration
from cvgnav.logio import TurntableLog
from cvgnav.params import SEED_GYRO
from cvgnav.profiles import ConstantRate, RateSteps, ReferenceSegments, SineRate
from cvgnav.simulate import simulate
from cvgnav.units import DEG

FIELD_PROFILES = {
    "constant -75 deg/s": ConstantRate(-75 * DEG),
    "sine 120 +- 80 deg/s, 7 s": SineRate(120 * DEG, 80 * DEG, 7.0),
    "steps 40, 200, -300 deg/s": RateSteps((40 * DEG, 200 * DEG, -300 * DEG), 20.0),
}


def transfer(seeds: int, out: Path) -> None:
    gyro = SEED_GYRO
    print(f"{'field profile':<28}{'RMS / sigma_r':>14}{'max':>8}{'within 1 sigma':>16}{'uncorrected / sigma_r':>23}")
    example = None
    for name, profile in FIELD_PROFILES.items():
        ratios, cover, raw = [], [], []
        for seed in tqdm(range(seeds), desc=name, leave=False, disable=None):
            cal_sim = simulate(
                gyro,
                RateSteps((60 * DEG, -90 * DEG, 150 * DEG), 20.0),
                duration=60,
                rng=np.random.default_rng([1, seed]),
            )
            cal_log = TurntableLog.from_simulation(cal_sim)
            cal = ekf.correct_log(cal_log).calibration(cal_log)
            field = simulate(
                gyro, profile, duration=60, reference=ReferenceSegments(()), rng=np.random.default_rng([2, seed])
            )
            res = apply_calibration(TurntableLog.from_simulation(field), cal)
            err = res.corrected_angle - field.case_angle
            ratios.append(math.sqrt(np.mean(err**2)) / gyro.readout_noise)
            cover.append(np.mean(np.abs(err) <= res.corrected_angle_sigma))
            raw.append(math.sqrt(np.mean((field.gyro_angle - field.case_angle) ** 2)) / gyro.readout_noise)
            if example is None and name.startswith("sine"):
                example = (field, res, err)
        print(
            f"{name:<28}{np.mean(ratios):>14.3f}{np.max(ratios):>8.3f}{100 * np.mean(cover):>15.1f}%"
            f"{np.mean(raw):>23.1f}"
        )
    field, res, err = example
    fig, ax = plt.subplots(figsize=(9, 4))
    ax.plot(field.time, (field.gyro_angle - field.case_angle) / DEG, color="0.75", lw=0.5, label="uncorrected")
    ax.plot(field.time, err / DEG, color="C0", lw=0.4, label="corrected with the saved calibration")
    window = 250  # 0.5 s running RMS, to set against the reported sigma
    running = np.sqrt(np.convolve(err**2, np.ones(window) / window, mode="same"))
    ax.plot(field.time, running / DEG, color="C2", lw=1.2, label="running RMS of the corrected error (0.5 s)")
    for sign in (-1, 1):
        ax.plot(
            field.time,
            sign * res.corrected_angle_sigma / DEG,
            color="C1",
            lw=1.5,
            ls="--",
            label="reported 1 sigma" if sign > 0 else None,
        )
    ax.set_ylim(-1.5, 1.5)
    ax.set_xlabel("time (s)")
    ax.set_ylabel("angle error (deg)")
    ax.set_title("Calibration from a stepped run applied to a sine-rate run with no reference")
    ax.legend(loc="upper left", fontsize=8)
    ax.grid(alpha=0.3)
    fig.tight_layout()
    fig.savefig(out / "transfer.png", dpi=120)
    plt.close(fig)
    print(f"wrote {out / 'transfer.png'}")


def refinement(out: Path) -> None:
    gyro = SEED_GYRO
    wrong_amp, wrong_theta = 1.6 * gyro.damping_mismatch, gyro.theta_tau + 25 * DEG
    wrong = Calibration(
        states=("damping_mismatch_cos", "damping_mismatch_sin", "drift"),
        estimate=np.array([wrong_amp * math.cos(2 * wrong_theta), wrong_amp * math.sin(2 * wrong_theta), 0.0]),
        covariance=np.diag([0.01**2, 0.01**2, (5 * DEG / 3600) ** 2]),
        bryan_factor=gyro.bryan_factor,
        theta_reference="pattern_angle_deg",
        readout_noise=gyro.readout_noise,
        method="ekf",
    )
    lengths = [0.5, 1, 2, 4, 8, 15, 30]
    rows = []
    print(f"\n{'reference (s)':>14}{'Delta(1/tau) (1/s)':>22}{'1 sigma':>10}{'theta_tau (deg)':>17}{'1 sigma':>9}")
    for length in lengths:
        field = simulate(
            gyro,
            SineRate(120 * DEG, 80 * DEG, 7.0),
            duration=60,
            reference=ReferenceSegments(((0.0, length),)),
            rng=np.random.default_rng(30),
        )
        log = TurntableLog.from_simulation(field)
        s = apply_calibration(log, wrong).calibration(log).summary()
        rows.append(s)
        print(
            f"{length:>14g}{s['damping_mismatch_per_s']:>22.6f}{s['damping_mismatch_sigma_per_s']:>10.1e}"
            f"{s['theta_tau_deg']:>17.3f}{s['theta_tau_sigma_deg']:>9.3f}"
        )
    fig, axes = plt.subplots(1, 2, figsize=(10, 3.8))
    for ax, key, truth, label in (
        (axes[0], "damping_mismatch", gyro.damping_mismatch, r"$\Delta(1/\tau)$ (1/s)"),
        (axes[1], "theta_tau", gyro.theta_tau / DEG, r"$\theta_\tau$ (deg)"),
    ):
        unit = "_per_s" if key == "damping_mismatch" else "_deg"
        est = np.array([r[key + unit] for r in rows])
        sig = np.array([r[key + "_sigma" + unit] for r in rows])
        ax.errorbar(lengths, est, yerr=3 * sig, fmt="o-", capsize=3, label="refined estimate, 3 sigma")
        ax.axhline(truth, color="k", lw=1, label="truth")
        ax.set_xscale("log")
        ax.set_xlabel("reference segment length (s)")
        ax.set_ylabel(label)
        ax.grid(alpha=0.3)
    axes[0].axhline(wrong_amp, color="C3", ls="--", lw=1, label="wrong prior")
    axes[1].axhline(wrong_theta / DEG, color="C3", ls="--", lw=1, label="wrong prior")
    axes[0].legend(fontsize=8)
    fig.suptitle("Refining a wrong calibration in run")
    fig.tight_layout()
    fig.savefig(out / "refinement.png", dpi=120)
    plt.close(fig)
    print(f"wrote {out / 'refinement.png'}")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--out", type=Path, default=Path("out/calibration"))
    parser.add_argument("--seeds", type=int, default=20)
    args = parser.parse_args()
    args.out.mkdir(parents=True, exist_ok=True)
    transfer(args.seeds, args.out)
    refinement(args.out)


if __name__ == "__main__":
    main()
