"""One online sample's cost: cvgnav.online.OnlineFilter.step against filterpy's and ekf_run.step, in one process.

.venv/bin/python benchmarks/online_step.py [--samples 100000] [--step-samples 5000] [--repeat 5]

All filter the same simulated log (sine rate, reference for the first half) sample by sample from Python:
OnlineFilter.step (numba's public dispatcher), the same compiled step called through its compiled entry
point (numba's internal API, what OnlineFilter used before: the dispatcher's cost per call), the same step
called from a compiled loop (no Python call at all: the step's own cost), filterpy's ExtendedKalmanFilter
(cvgnav.filterpy_ekf.GyroErrorEkf: predict, update, corrected angle) and cvgnav.ekf_run.step; the
whole-log kernel's cost per sample beside them. CPU time of this process, best of --repeat; the machine is
shared, so quote the ratios (absolute times still move with the load, ratios much less).
"""

import argparse
import math
import time

import numpy as np
from numba import njit

from cvgnav.ekf_model import EkfModel, EkfSettings
from cvgnav.ekf_run import initial_state, run_filter, step
from cvgnav.filterpy_ekf import GyroErrorEkf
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
    parser.add_argument("--step-samples", type=int, default=5_000, help="samples for ekf_run.step and filterpy (slow)")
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

    nan = math.nan

    def entry_point(n=args.samples):
        kf = OnlineFilter(model)
        compiled = kf._entry
        e = compiled.overloads[compiled.signatures[0]].entry_point  # numba's internal API, for comparison only
        b = kf._buffers
        for i in range(n):
            e(t[i], theta[i], gyro[i], table[i], nan, nan, nan, nan, nan, *b)

    @njit
    def loop(compiled, t, theta, gyro, table, work, rows, flags):
        for i in range(t.size):
            compiled(t[i], theta[i], gyro[i], table[i], nan, nan, nan, nan, nan, work, rows, flags)

    cols = (sim.time, sim.measured_pattern_angle, sim.gyro_angle, sim.table_angle)
    warm = OnlineFilter(model)
    loop(warm._entry, *(c[:10] for c in cols), *warm._buffers)

    def compiled_loop():
        kf = OnlineFilter(model)
        loop(kf._entry, *(c[: args.samples] for c in cols), *kf._buffers)

    def filterpy(n=args.step_samples):
        kf = GyroErrorEkf(model)
        for i in range(n):
            if i > 0:
                kf.predict(u=(t[i] - t[i - 1], theta[i - 1], theta[i]))
            if table[i] == table[i]:
                kf.update(gyro[i] - table[i])
            kf.corrected_angle(gyro[i])

    def stepped(n=args.step_samples):
        state = initial_state(model)
        for i in range(n):
            state, _ = step(state, model, time=t[i], gyro_angle=gyro[i], pattern_angle=theta[i], table_angle=table[i])

    arrays = dict(time=sim.time, gyro_angle=sim.gyro_angle, pattern_angle=sim.measured_pattern_angle)

    def whole():
        run_filter(model, table_angle=sim.table_angle, **arrays)

    whole()
    per_online = best(online, args.repeat) / args.samples
    per_entry = best(entry_point, args.repeat) / args.samples
    per_loop = best(compiled_loop, args.repeat) / args.samples
    per_filterpy = best(filterpy, max(1, args.repeat // 2)) / args.step_samples
    per_step = best(stepped, max(1, args.repeat // 2)) / args.step_samples
    per_whole = best(whole, args.repeat) / sim.time.size
    print(f"OnlineFilter.step          : {per_online * 1e6:8.3f} us/sample")
    print(f"  its entry point (internal): {per_entry * 1e6:7.3f} us/sample   (dispatcher / entry point = ", end="")
    print(f"{per_online / per_entry:.2f}x)")
    print(f"  from a compiled loop      : {per_loop * 1e6:7.3f} us/sample   (the Python call: ", end="")
    print(f"{(per_online - per_loop) * 1e6:.2f} us)")
    print(
        f"filterpy's EKF             : {per_filterpy * 1e6:8.3f} us/sample   "
        f"({per_filterpy / per_online:.1f}x the online step)"
    )
    print(
        f"ekf_run.step               : {per_step * 1e6:8.3f} us/sample   ({per_step / per_online:.1f}x the online step)"
    )
    print(
        f"whole-log kernel           : {per_whole * 1e6:8.3f} us/sample   (online step = {per_online / per_whole:.1f}x)"
    )


if __name__ == "__main__":
    main()
