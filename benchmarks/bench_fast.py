"""Benchmark of the fast-variable model: compiled exact-discretisation loop vs scipy solve_ivp.

Prints integration steps per second of ``cvgnav.fast`` (numba, one core,
loops and readout closed) on a minute of the seed gyro's 4 kHz carrier at 64
steps per cycle, then the same short run (free resonator, DESIGN 2.2) by
``scipy.integrate.solve_ivp`` (DOP853, rtol 1e-10) and by ``cvgnav.fast``,
with the wall-time ratio and the agreement of the final state.

Usage::

    .venv/bin/python benchmarks/bench_fast.py [--seconds 60] [--short 0.05]
"""

from __future__ import annotations

import argparse
import time

import numpy as np
from scipy.integrate import solve_ivp

from cvgnav import fast
from cvgnav.averaged import ControlLoops
from cvgnav.params import SEED_GYRO
from cvgnav.profiles import ConstantRate
from cvgnav.units import DEG


def _rhs_factory(p, rate):
    k = p.bryan_factor
    dxx, dyy, dxy, kxx, kyy, kxy = p.pendulum_coefficients()

    def rhs(_t, s):
        x, y, vx, vy = s
        return [
            vx,
            vy,
            2 * k * rate * vy - dxx * vx - dxy * vy - kxx * x - kxy * y,
            -2 * k * rate * vx - dxy * vx - dyy * vy - kxy * x - kyy * y,
        ]

    return rhs


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seconds", type=float, default=60.0, help="simulated seconds for the throughput run")
    ap.add_argument("--short", type=float, default=0.05, help="simulated seconds for the solve_ivp comparison")
    args = ap.parse_args()
    p, rate = SEED_GYRO, ConstantRate(180 * DEG)

    fast.run(p, rate, np.array([0.0, 0.01]))  # compile (or load the cache)
    t = np.arange(0, args.seconds, 1 / 500)
    t0 = time.perf_counter()
    res = fast.run(p, rate, t)
    wall = time.perf_counter() - t0
    print(
        f"cvgnav.fast, loops + readout closed: {res.steps:,} steps ({args.seconds:g} s of carrier, "
        f"64 steps/cycle) in {wall:.3f} s = {res.steps / wall / 1e6:.1f} M steps/s"
    )

    # same short run, free resonator, both integrators
    state0, _ = fast.initial_orbit(0.3, 1.0, 0.1, p.omega)
    free = ControlLoops(amplitude="off", quadrature="off")
    n_steps = int(round(args.short * p.resonant_frequency)) * 64
    t_end = n_steps / (64 * p.resonant_frequency)
    t0 = time.perf_counter()
    sol = solve_ivp(_rhs_factory(p, 180 * DEG), (0.0, t_end), state0, method="DOP853", rtol=1e-10, atol=1e-12)
    wall_ivp = time.perf_counter() - t0
    t0 = time.perf_counter()
    r = fast.run(p, rate, np.array([0.0, t_end]), controls=free, theta0=0.3, quadrature_ratio=0.1, record_steps=n_steps)
    wall_fast = time.perf_counter() - t0
    final_fast = r.trajectory[-1, 1:]
    final_ivp = sol.y[:, -1]
    scale = np.array([1, 1, p.omega, p.omega])
    diff = np.abs((final_fast - final_ivp) / scale).max()
    print(
        f"short run {t_end:g} s ({n_steps:,} steps of the 64/cycle grid): solve_ivp DOP853 {wall_ivp:.3f} s "
        f"({sol.nfev:,} evaluations), cvgnav.fast {wall_fast * 1e3:.2f} ms (recording every step); "
        f"ratio {wall_ivp / wall_fast:.0f}x; final state agrees to {diff:.1e} (amplitude 1)"
    )


if __name__ == "__main__":
    main()
