"""Whole-angle vs rate (force-rebalance) mode on the same turntable profile (thesis 2.2, 2.3).

Runs the fast model of the seed gyro (no readout noise) on a sine rate
profile in whole-angle mode and in rate mode, and on a rate step in rate
mode closed and open loop; prints the angle errors, the rate-mode bias
against its closed form and the step-response time constants, and plots
them.

Usage::

    .venv/bin/python experiments/rate_mode.py [--out out/rate_mode]
"""

from __future__ import annotations

import argparse
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt
import numpy as np

from cvgnav import fast, ratemode
from cvgnav.params import SEED_GYRO
from cvgnav.profiles import RateSteps, SineRate
from cvgnav.units import DEG


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--out", default="out/rate_mode", help="output directory")
    args = ap.parse_args()
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    p, k = SEED_GYRO, SEED_GYRO.bryan_factor
    prof = SineRate(60 * DEG, 120 * DEG, 10.0)
    t = np.arange(0, 30.0, 1 / 500)
    theta0 = 0.0
    wa = fast.run(p, prof, t, theta0=theta0).column("theta")
    wa_angle = -(wa - theta0) / k
    rm = ratemode.simulate_rate_mode(p, prof, t, reference_angle=0.0)
    truth = prof.angle(t)
    bias = ratemode.rate_bias(p, 0.0)
    print("sine profile 60 +- 120 deg/s, period 10 s, 30 s:")
    print(
        f"  whole-angle: angle error peak-to-peak {np.ptp(wa_angle - truth) / DEG:.3f} deg "
        f"(periodic in theta, grows where the rate is low)"
    )
    print(
        f"  rate mode:   rate error mean {np.mean(rm.measured_rate - rm.rate) / DEG:.4f} deg/s "
        f"(closed form bias {bias / DEG:.4f} deg/s), integrated angle error after 30 s "
        f"{(rm.integrated_angle[-1] - truth[-1]) / DEG:.3f} deg (bias x 30 s = {bias * 30 / DEG:.3f})"
    )

    fig, axes = plt.subplots(3, 1, figsize=(8, 9))
    axes[0].plot(t, prof.rate(t) / DEG, label="table rate")
    axes[0].plot(t, rm.measured_rate / DEG, "--", label="rate-mode reading")
    axes[0].set_ylabel("deg/s")
    axes[0].legend()
    axes[0].set_title("Same profile, two modes (fast model, seed gyro, no readout noise)")
    axes[1].plot(t, (wa_angle - truth) / DEG, label="whole angle: indicated - table")
    axes[1].plot(t, (rm.integrated_angle - truth) / DEG, label="rate mode: integrated reading - table")
    axes[1].set_ylabel("angle error, deg")
    axes[1].legend()

    step = RateSteps((0.0, 10 * DEG), 1.0)
    ts = np.arange(0, 14.0, 1e-3)
    closed = ratemode.simulate_rate_mode(p, step, ts, bandwidth=20.0)
    opened = ratemode.simulate_rate_mode(p, step, ts, open_loop=True)
    for res, name in ((closed, "force rebalance, 20 Hz loop"), (opened, "open loop (node free)")):
        y = res.measured_rate
        before, after = y[(ts > 0.5) & (ts < 1.0)].mean(), y[-500:].mean()
        frac = (y - before) / (after - before)
        t63 = ts[np.argmax((frac > 1 - np.exp(-1)) & (ts > 1.0))] - 1.0
        print(f"  step 0 -> 10 deg/s, {name}: 63 % after {t63 * 1e3:.1f} ms, final reading {after / DEG:.3f} deg/s")
        axes[2].plot(ts, y / DEG, label=f"{name}: 63 % at {t63:.3g} s")
    print(
        f"  (open-loop time constant expected tau = {p.tau:.3f} s, i.e. bandwidth 1/(2 pi tau) = "
        f"{1 / (2 * np.pi * p.tau):.3f} Hz)"
    )
    axes[2].plot(ts, step.rate(ts) / DEG, "k:", label="table rate")
    axes[2].set_xlabel("time, s")
    axes[2].set_ylabel("rate reading, deg/s")
    axes[2].legend(fontsize=8)
    for ax in axes:
        ax.grid(alpha=0.3)
    fig.tight_layout()
    fig.savefig(out / "rate_mode.png", dpi=110)
    print(f"wrote {out / 'rate_mode.png'}")


if __name__ == "__main__":
    main()
