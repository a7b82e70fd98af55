"""Cost of one online sample: cvgnav.online.OnlineFilter.step against cvgnav.ekf_run.step, in one process.

.venv/bin/python benchmarks/online_step.py [--samples 100000] [--step-samples 5000] [--repeat 5]

Both filter the same simulated log (sine rate, reference for the first half) sample by sample from Python;
the whole-log kernel's cost per sample is printed beside them. CPU time of this process, best of --repeat;
the machine is shared, so quote the ratios (absolute times still move with the load, ratios much less).
"""

import argparse
import time

import numpy as np

from cvgnav.ekf_model import EkfModel, EkfSettings
from cvgnav.ekf_run import initial_state, run_filter, step
from cvgnav.online import OnlineFilter
from cvgnav.params import SEED_GYRO
from cvgnav.profiles import ReferenceSegments, SineRate
from cvgnav.simulate import simulate
from cvgnav.units import DEG


def best(fn, repeat):
    out = np.inf
    for _ in range(repeat):
        t0 = time.process_time()  # CPU time: the machine is shared, wall time counts the others' turns
        fn()
        out = min(out, time.process_time() - t0)
    return out


def main(argv=None):
    parser = argparse.ArgumentParser()
    parser.add_argument("--samples", type=int, default=100_000, help="samples for OnlineFilter and the kernel")
    parser.add_argument("--step-samples", type=int, default=5_000, help="samples for ekf_run.step (slow)")
    parser.add_argument("--repeat", type=int, default=5, help="best of N")
    args = parser.parse_args(argv)
    duration = args.samples / 500.0
    sim = simulate(
        SEED_GYRO,
        SineRate(120 * DEG, 90 * DEG, 10.0),
        duration=duration,
        sample_rate=500.0,
        reference=ReferenceSegments(((0.0, duration / 2),)),
        rng=np.random.default_rng(0),
    )
    t, gyro, theta = sim.time.tolist(), sim.gyro_angle.tolist(), sim.measured_pattern_angle.tolist()
    table = sim.table_angle.tolist()
    model = EkfModel.from_settings(
        EkfSettings(), bryan_factor=SEED_GYRO.bryan_factor, readout_noise=SEED_GYRO.readout_noise
    )
    OnlineFilter(model)  # compile before timing

    def online(n=args.samples):
        kf = OnlineFilter(model)
        s = kf.step
        for i in range(n):
            s(t[i], gyro[i], theta[i], table[i])

    def stepped(n=args.step_samples):
        state = initial_state(model)
        for i in range(n):
            state, _ = step(state, model, time=t[i], gyro_angle=gyro[i], pattern_angle=theta[i], table_angle=table[i])

    arrays = dict(time=sim.time, gyro_angle=sim.gyro_angle, pattern_angle=sim.measured_pattern_angle)

    def whole():
        run_filter(model, table_angle=sim.table_angle, **arrays)

    whole()
    per_online = best(online, args.repeat) / args.samples
    per_step = best(stepped, max(1, args.repeat // 2)) / args.step_samples
    per_whole = best(whole, args.repeat) / sim.time.size
    print(f"OnlineFilter.step : {per_online * 1e6:8.3f} us/sample")
    print(f"ekf_run.step      : {per_step * 1e6:8.3f} us/sample   ({per_step / per_online:.1f}x the online step)")
    print(f"whole-log kernel  : {per_whole * 1e6:8.3f} us/sample   (online step = {per_online / per_whole:.1f}x)")


if __name__ == "__main__":
    main()
