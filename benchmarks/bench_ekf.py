"""Throughput of the EKF paths: compiled kernel, pure numpy, filterpy reference.

.venv/bin/python benchmarks/bench_ekf.py [--samples 300000]
"""

import argparse
import time

import numpy as np

from cvgnav import ekf
from cvgnav.params import SEED_GYRO
from cvgnav.profiles import SineRate
from cvgnav.simulate import simulate
from cvgnav.units import DEG


def main(argv=None):
    parser = argparse.ArgumentParser()
    parser.add_argument("--samples", type=int, default=300_000)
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
    for backend, n in (("compiled", res.time.size), ("numpy", 20_000), ("filterpy", 20_000)):
        sub = {k: v[:n] for k, v in inputs.items()}
        t0 = time.perf_counter()
        ekf.run_filter(model, backend=backend, **sub)
        dt = time.perf_counter() - t0
        print(f"{backend:9s} {n:8d} samples  {dt:8.3f} s  {n / dt / 1e3:9.1f} k samples/s")
    t0 = time.perf_counter()
    run = ekf.run_filter(model, keep_full=True, **{k: v[:100_000] for k, v in inputs.items()})
    ekf.rts_smooth(run)
    print(f"filter + RTS smoother, 100000 samples: {time.perf_counter() - t0:.3f} s")


if __name__ == "__main__":
    main()
