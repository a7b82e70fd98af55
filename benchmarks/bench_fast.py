"""Benchmark of the fast-variable model: compiled exact-discretisation loop vs scipy solve_ivp.

Prints integration steps per second of ``cvgnav.fast`` (numba, one core,
readout closed) on a minute of the seed gyro's 4 kHz carrier at 64 steps per
cycle, with ideal control, with the PI loops, and with the pattern- and
temperature-dependent coefficients (4-theta harmonics, a temperature ramp)
that recompute the step map every period, and with a virtual precession
(issue 12); then the same short run (free
resonator, DESIGN 2.2) by ``scipy.integrate.solve_ivp`` (DOP853, rtol 1e-10)
and by ``cvgnav.fast``, with the wall-time ratio and the agreement of the
final state. With ``--residuals`` it also prints the fast model's scale-factor
and bias residuals against the averaged model (docs/fast_model.md).

Usage::

    .venv/bin/python benchmarks/bench_fast.py [--seconds 60] [--short 0.05] [--residuals]
"""

from __future__ import annotations

import argparse
import time

import numpy as np
from scipy.integrate import solve_ivp

from cvgnav import averaged, fast
from cvgnav.averaged import ControlLoops
from cvgnav.params import SEED_GYRO
from cvgnav.profiles import ConstantRate
from cvgnav.simulate import parse_temperature
from cvgnav.units import DEG, DEG_PER_H

LOOPS = ControlLoops(amplitude="loop", quadrature="loop")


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
    ap.add_argument("--residuals", action="store_true", help="also print the scale and bias residuals")
    args = ap.parse_args()
    p, rate = SEED_GYRO, ConstantRate(180 * DEG)

    fast.run(p, rate, np.array([0.0, 0.01]))  # compile (or load the cache)
    t = np.arange(0, args.seconds, 1 / 500)
    varying = p.replace(damping_harmonic4=0.003, damping_mismatch_per_c=1e-4)
    ramp = parse_temperature("ramp:20,40").over(args.seconds)
    for label, gyro, kw in (
        ("ideal control", p, {}),
        ("PI loops", p, {"controls": LOOPS}),
        ("4-theta + temperature ramp", varying, {"temperature_of_t": ramp.temperature}),
        ("virtual precession 30 deg/s", p, {"virtual": ConstantRate(30 * DEG)}),
    ):
        t0 = time.perf_counter()
        res = fast.run(gyro, rate, t, **kw)
        wall = time.perf_counter() - t0
        print(
            f"cvgnav.fast, {label}: {res.steps:,} steps ({args.seconds:g} s of carrier, "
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

    if args.residuals:
        residuals()


def _scale_and_bias(params, controls_fast, controls_avg, duration=16.0, theta0=0.3):
    """Scale factor (1) and bias (rad/s) of the fast model's indicated angle against the averaged model's."""
    t = np.arange(0, duration, 0.002)
    keep = t > 1.0
    rates = np.array([-180.0, 180.0]) * DEG
    errors = []
    for r in rates:
        th = fast.run(params, ConstantRate(r), t, controls=controls_fast, theta0=theta0).column("theta")
        av = averaged.run(params, ConstantRate(r).angle, t, controls=controls_avg, theta0=theta0)[:, 0]
        d, psi = (th - av)[keep], 2 * (th[keep] - params.theta_omega)
        x = np.column_stack([np.ones(d.size), t[keep], np.cos(psi), np.sin(psi)])
        errors.append(-np.linalg.lstsq(x, d, rcond=None)[0][1] / params.bryan_factor)
    return np.polyfit(rates, np.array(errors), 1)


def residuals() -> None:
    """Scale and bias of the fast model against the averaged model, +-180 deg/s, 15 s fits (seed gyro)."""
    ideal = ControlLoops()
    perfect = SEED_GYRO.replace(quality_factor_mismatch=0.0, frequency_mismatch=0.0)
    ki = LOOPS.gains()[3]
    print(f"{'fast model against averaged model':<58}{'scale, ppm':>12}{'bias, deg/h':>13}")
    for label, gyro, cf, ca in (
        ("ideal control vs ideal (seed gyro)", SEED_GYRO, ideal, ideal),
        ("PI loops vs ideal (seed gyro)", SEED_GYRO, LOOPS, ideal),
        ("PI loops vs the averaged PI loops (seed gyro)", SEED_GYRO, LOOPS, LOOPS),
        ("PI loops vs the averaged PI loops (no mismatch)", perfect, LOOPS, LOOPS),
    ):
        scale, bias = _scale_and_bias(gyro, cf, ca)
        print(f"{label:<58}{scale * 1e6:>12.3f}{bias / DEG_PER_H:>13.3f}")
    closed = -(SEED_GYRO.frequency_mismatch_rad**2) / (2 * ki)
    print(f"quadrature PI loop, closed form -dw^2/(2 K_i): {closed * 1e6:.3f} ppm")
    g = 2 * SEED_GYRO.mean_decay_rate
    amp = g * SEED_GYRO.frequency_mismatch_rad / (4 * SEED_GYRO.omega) / SEED_GYRO.bryan_factor
    print(f"loop-mode split drift (g dw / 4 w k) sin 2(theta_0 - theta_w), amplitude {amp / DEG_PER_H:.3f} deg/h")


if __name__ == "__main__":
    main()
