"""The insensitivity (dead) zones of the whole-angle gyro (DESIGN 2.5), located on the fast model.

For each configuration and start angle the script bisects the table rate
below which the pattern stops precessing (mean rate over a 60 s run below
half of k Omega) and prints it beside its formula:

* quadrature free, energy sustained without damping the quadrature
  (isotropic amplitude force; a free decay behaves the same):
  Delta w |cos 2(theta0 - theta_w)| / (2k): 14.4 deg/s on a stiffness axis;
* quadrature free, amplitude force along the pattern (cvgnav's default loop):
  the loop damps q/a, the zone shrinks to a few deg/s;
* quadrature loop on: only the damping lock-in Delta(1/tau)/(2k) = 1.06 deg/s.

It also plots the mean precession rate against the table rate for the three.

Usage::

    .venv/bin/python experiments/dead_zone.py [--out out/dead_zone]
"""

from __future__ import annotations

import argparse
import math
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt
import numpy as np

from cvgnav import fast
from cvgnav.averaged import ControlLoops
from cvgnav.params import SEED_GYRO
from cvgnav.profiles import ConstantRate
from cvgnav.units import DEG

DURATION = 60.0


def mean_rate_ratio(params, rate, theta0, options, controls):
    t = np.arange(0, DURATION, 0.05)
    theta = fast.run(params, ConstantRate(rate), t, theta0=theta0, controls=controls, options=options).column("theta")
    return abs(theta[-1] - theta[0]) / (params.bryan_factor * abs(rate) * DURATION)


def threshold(params, theta0, options, controls, hi=30 * DEG, n=10):
    lo = 0.0
    for _ in range(n):
        mid = 0.5 * (lo + hi)
        lo, hi = (lo, mid) if mean_rate_ratio(params, mid, theta0, options, controls) > 0.5 else (mid, hi)
    return 0.5 * (lo + hi)


CONFIGS = {
    "quadrature free, isotropic energy loop": (
        fast.FastOptions(amplitude_force="isotropic"),
        ControlLoops("loop", "off"),
    ),
    "quadrature free, pattern-axis energy loop": (fast.FastOptions(), ControlLoops("loop", "off")),
    "quadrature loop on": (fast.FastOptions(), ControlLoops("loop", "loop")),
}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--out", default="out/dead_zone", help="output directory")
    args = ap.parse_args()
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    p = SEED_GYRO
    print(
        f"seed gyro: Delta w/(2k) = {p.dead_zone_rate / DEG:.2f} deg/s, "
        f"Delta w/(2 sqrt2 k) = {p.dead_zone_rate / math.sqrt(2) / DEG:.2f} deg/s, "
        f"lock-in Delta(1/tau)/(2k) = {p.lock_in_rate / DEG:.2f} deg/s"
    )
    for gyro_name, gyro in (("Delta Q = 0", p.replace(quality_factor_mismatch=0.0)), ("seed (Delta Q = 1000)", p)):
        for name, (opts, ctl) in CONFIGS.items():
            for offset in (0.0, 22.5, 45.0, 90.0):
                th0 = gyro.theta_omega + offset * DEG
                thr = threshold(gyro, th0, opts, ctl)
                formula = gyro.dead_zone_rate * abs(math.cos(2 * offset * DEG))
                print(
                    f"{gyro_name:22s} | {name:42s} | theta0 - theta_w = {offset:5.1f} deg | "
                    f"stops below {thr / DEG:6.2f} deg/s | Delta w|cos2(.)|/(2k) = {formula / DEG:6.2f}"
                )
    # curve of mean rate against table rate, start on the stiffness axis
    rates = np.linspace(0.5, 30, 60) * DEG
    fig, ax = plt.subplots(figsize=(7, 4.5))
    for name, (opts, ctl) in CONFIGS.items():
        ratio = [mean_rate_ratio(p, r, p.theta_omega, opts, ctl) for r in rates]
        ax.plot(rates / DEG, ratio, marker=".", label=name)
    ax.axvline(p.dead_zone_rate / DEG, color="k", ls="--", lw=0.8, label=r"$\Delta\omega/(2k)$")
    ax.axvline(p.lock_in_rate / DEG, color="grey", ls=":", lw=0.8, label=r"$\Delta(1/\tau)/(2k)$")
    # below this rate the 60 s window holds less than one period pi/(k Omega) of the sin 2 theta
    # terms, so the windowed mean is phase-dependent, not the mean precession (and a lock-in
    # transient, of time constant ~1/Delta(1/tau) = 70 s, is not over): read the curves there
    # as "does it move", not as a rate
    short = np.pi / (p.bryan_factor * DURATION)
    ax.axvspan(
        0,
        short / DEG,
        color="0.85",
        alpha=0.5,
        lw=0,
        label=f"window < one period of $\\sin 2\\theta$ (< {short / DEG:.0f} deg/s)",
    )
    ax.set_xlabel("table rate, deg/s")
    ax.set_ylabel(r"mean |precession| / $k\Omega$ over 60 s")
    ax.set_title(r"Dead zones, fast model, seed gyro, start on $\theta_\omega$")
    ax.legend(fontsize=8)
    ax.grid(alpha=0.3)
    fig.tight_layout()
    fig.savefig(out / "dead_zone.png", dpi=120)
    print(f"wrote {out / 'dead_zone.png'}")


if __name__ == "__main__":
    main()
