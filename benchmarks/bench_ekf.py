"""Throughput of the EKF paths: compiled kernel, pure numpy, filterpy reference, as ratios in one process.

.venv/bin/python benchmarks/bench_ekf.py [--samples 300000] [--reference-samples 20000] [--repeat 3]

Each path filters the same simulated log (a sine rate profile, reference throughout), best of --repeat; the
ratios of samples/s are what to quote (the machine is shared: absolute speeds move, ratios much less).
"""

import argparse
import time

import numpy as np

from cvgnav import ekf
from cvgnav.params import SEED_GYRO
from cvgnav.profiles import SineRate
from cvgnav.simulate import simulate
from cvgnav.units import DEG


def speed(model, inputs, backend, n, repeat):
    """Samples/s of ``backend`` on the first ``n`` samples, best of ``repeat``."""
    sub = {k: v[:n] for k, v in inputs.items()}
    best = np.inf
    for _ in range(repeat):
        t0 = time.perf_counter()
        ekf.run_filter(model, backend=backend, **sub)
        best = min(best, time.perf_counter() - t0)
    return n / best


def main(argv=None):
    parser = argparse.ArgumentParser()
    parser.add_argument("--samples", type=int, default=300_000, help="samples for the compiled kernel")
    parser.add_argument("--reference-samples", type=int, default=20_000, help="samples for numpy and filterpy")
    parser.add_argument("--repeat", type=int, default=3, help="best of N")
    args = parser.parse_args(argv)
    res = simulate(
        SEED_GYRO,
        SineRate(120 * DEG, 90 * DEG, 10.0),
        duration=args.samples / 500.0,
        sample_rate=500.0,
        rng=np.random.default_rng(0),
    )
    model = ekf.EkfModel.from_settings(
        ekf.EkfSettings(), bryan_factor=SEED_GYRO.bryan_factor, readout_noise=SEED_GYRO.readout_noise
    )
    inputs = dict(
        time=res.time, gyro_angle=res.gyro_angle, pattern_angle=res.measured_pattern_angle, table_angle=res.table_angle
    )
    ekf.run_filter(model, **{k: v[:10] for k, v in inputs.items()})  # compile / load the cache
    n_ref = min(args.reference_samples, res.time.size)
    speeds = {
        "compiled": speed(model, inputs, "compiled", res.time.size, args.repeat),
        "numpy": speed(model, inputs, "numpy", n_ref, args.repeat),
        "filterpy": speed(model, inputs, "filterpy", n_ref, args.repeat),
    }
    sizes = {"compiled": res.time.size, "numpy": n_ref, "filterpy": n_ref}
    for backend, rate in speeds.items():
        print(f"{backend:9s} {sizes[backend]:8d} samples  {rate / 1e3:9.1f} k samples/s (best of {args.repeat})")
    print(f"compiled / filterpy = {speeds['compiled'] / speeds['filterpy']:6.1f}x")
    print(f"compiled / numpy    = {speeds['compiled'] / speeds['numpy']:6.1f}x")
    print(f"numpy / filterpy    = {speeds['numpy'] / speeds['filterpy']:6.2f}x")
    t0 = time.perf_counter()
    run = ekf.run_filter(model, keep_full=True, **{k: v[:100_000] for k, v in inputs.items()})
    ekf.rts_smooth(run)
    print(f"filter + RTS smoother, 100000 samples: {time.perf_counter() - t0:.3f} s")


if __name__ == "__main__":
    main()
