"""Speed of the averaged simulator: simulated seconds per wall second.

Baseline in the same process: scipy's solve_ivp (RK45) on the same pattern
equation for a short run, so the printed ratio does not depend on how busy
the machine is.

    .venv/bin/python benchmarks/bench_averaged.py
"""

from __future__ import annotations

import time

import numpy as np
from scipy.integrate import solve_ivp

from cvgnav.params import SEED_GYRO
from cvgnav.profiles import SineRate
from cvgnav.simulate import simulate
from cvgnav.units import DEG


def _timed(fn, repeat=3):
    best = np.inf
    for _ in range(repeat):
        t0 = time.perf_counter()
        fn()
        best = min(best, time.perf_counter() - t0)
    return best


def main() -> None:
    p = SEED_GYRO
    profile = SineRate(180 * DEG, 90 * DEG, 10.0)
    simulate(p, profile, duration=1.0, rng=np.random.default_rng(0))  # compile / load cache

    hour = _timed(lambda: simulate(p, profile, duration=3600.0, sample_rate=500.0, rng=np.random.default_rng(0)))

    k, dm, tt = p.bryan_factor, p.damping_mismatch, p.theta_tau

    def rhs(t, y):
        return [-k * profile.rate(t) + 0.5 * dm * np.sin(2 * (y[0] - tt))]

    short = 60.0
    t_eval = np.arange(0, short, 1 / 500.0)
    ref = _timed(lambda: solve_ivp(rhs, (0, short), [0.0], t_eval=t_eval, rtol=1e-9, atol=1e-12), repeat=1)
    ours_short = _timed(lambda: simulate(p, profile, duration=short, sample_rate=500.0, rng=np.random.default_rng(0)))

    print(f"{'run':<44}{'wall s':>10}{'sim s / wall s':>16}")
    print(f"{'cvgnav averaged, 1 h at 500 Hz (1.8 M samples)':<44}{hour:>10.3f}{3600 / hour:>16.0f}")
    print(f"{'cvgnav averaged, 60 s at 500 Hz':<44}{ours_short:>10.4f}{short / ours_short:>16.0f}")
    print(f"{'scipy solve_ivp RK45, 60 s, same equation':<44}{ref:>10.4f}{short / ref:>16.0f}")
    print(f"speed-up over solve_ivp on the same run: {ref / ours_short:.1f}x")


if __name__ == "__main__":
    main()
