"""Throughput of the EKF paths, as ratios in one process: the kernel against the dense kernel it replaced, filterpy.

.venv/bin/python benchmarks/bench_ekf.py [--samples 300000] [--reference-samples 20000] [--repeat 3]

Kernel: :func:`cvgnav.ekf_kernel.run_kernel` called directly (no output table) against the dense
F P F^T kernel of commit ``DENSE_COMMIT`` (loaded from git into a temporary module), on the four-state
model (sine rate, reference throughout) and on every optional state with efforts, stationary rows and
dropouts. Then :func:`cvgnav.ekf.run_filter`'s backends (compiled, numpy, filterpy) on the same log,
the online step (:class:`cvgnav.online.OnlineFilter`) against :func:`cvgnav.ekf_run.step`, and the
filter plus RTS smoother. CPU time of this process, best of --repeat: the machine is shared, quote the
ratios (absolute speeds move with the load, ratios much less).
"""

import argparse
import importlib.util
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np
import tight_loop  # benchmarks/ (run as a script: its folder is on the path)

from cvgnav import ekf, ekf_kernel
from cvgnav.ekf_run import initial_state, step
from cvgnav.online import OnlineFilter
from cvgnav.params import SEED_GYRO
from cvgnav.profiles import RateSteps, ReferenceSegments, SineRate
from cvgnav.simulate import simulate
from cvgnav.units import DEG

DENSE_COMMIT = "59c42e5"  # the last kernel with the dense F P F^T
ROOT = Path(__file__).resolve().parents[1]
EVERY_STATE = dict(
    harmonic4=True,
    estimate_bryan_factor_error=True,
    bryan_factor_error_prior_sigma=1e-4,
    estimate_scale_factor_error=True,
    amplitude_effort=True,
    estimate_actuator_gain_error=True,
    quadrature_effort=True,
    stationary_updates=True,
)


def best(fn, repeat):
    """Least CPU time of ``repeat`` calls of ``fn``, s."""
    out = np.inf
    for _ in range(repeat):
        t0 = time.process_time()
        fn()
        out = min(out, time.process_time() - t0)
    return out


def dense_kernel():
    """The module ekf_kernel of DENSE_COMMIT (its numba cache in a fixed temporary directory), or None."""
    try:
        source = subprocess.run(
            ["git", "show", f"{DENSE_COMMIT}:cvgnav/ekf_kernel.py"],
            cwd=ROOT,
            capture_output=True,
            text=True,
            check=True,
        ).stdout
    except (OSError, subprocess.CalledProcessError):
        return None
    path = Path(tempfile.gettempdir()) / f"cvgnav_dense_kernel_{DENSE_COMMIT}" / "ekf_kernel_dense.py"
    path.parent.mkdir(exist_ok=True)
    if not path.exists() or path.read_text() != source:
        path.write_text(source)
    spec = importlib.util.spec_from_file_location("ekf_kernel_dense", path)
    module = importlib.util.module_from_spec(spec)
    sys.modules[spec.name] = module  # numba's cache finds a function's module by name
    spec.loader.exec_module(module)
    return module


def kernel_speed(module, model, inputs, repeat):
    """Samples/s of ``module.run_kernel`` on ``inputs`` (fresh state each run), best of ``repeat``."""
    const, ix, psd = model.kernel_constants(), model.state_index(), model.process_psd()
    state = initial_state(model)
    out = module.allocate_outputs(inputs.t.size, model.dim, keep_full=False)
    empty = np.empty(0)

    def run():
        x, P = state.x.copy(), state.P.copy()
        module.run_kernel(inputs, const, ix, psd, x, P, state.kernel_carry(), False, out, empty, empty)

    run()  # compile / load the cache
    return inputs.t.size / best(run, repeat)


def limit_ratio(model, rows, repeat):
    """Print the kernel against the same maths as one tight loop (tight_loop.py), and that their numbers agree."""
    state = initial_state(model)
    limit = tight_loop.run_four_state(model, rows, state)  # compile
    limit_speed = rows.t.size / best(lambda: tight_loop.run_four_state(model, rows, state), repeat)
    speed = kernel_speed(ekf_kernel, model, rows, repeat)
    out = ekf_kernel.allocate_outputs(rows.t.size, model.dim, keep_full=False)
    x, P, empty = state.x.copy(), state.P.copy(), np.empty(0)
    ekf_kernel.run_kernel(rows, model.kernel_constants(), model.state_index(), model.process_psd(), x, P,
                          state.kernel_carry(), False, out, empty, empty)  # fmt: skip
    general = rows.t.size / best(lambda: general_loop(model, rows, state), repeat)
    floats = [k for k in limit if k != "lock_in"]
    worst = max(
        float(np.nanmax(np.abs(getattr(out, k) - limit[k]) / np.maximum(np.abs(limit[k]), 1e-300))) for k in floats
    )
    assert np.array_equal(out.lock_in, limit["lock_in"]), "the lock-in flags differ"
    print(f"  four-state limit (one tight loop, n = 4 compiled in) {limit_speed / 1e6:6.2f} M samples/s   "
          f"kernel / limit = {speed / limit_speed:4.2f}x   outputs agree to {worst:.1e} (relative)")  # fmt: skip
    print(f"  four-state model in the general loop (filter_rows)  {general / 1e6:6.2f} M samples/s   "
          f"kernel (ekf_kernel_four) / general = {speed / general:4.2f}x")  # fmt: skip


def general_loop(model, rows, state):
    """The general loop (``ekf_kernel.filter_rows``) on ``rows``, in run_kernel's scratch: what every model runs."""
    n = model.dim
    out = ekf_kernel.allocate_outputs(rows.t.size, n, keep_full=False)
    mats = np.empty((ekf_kernel.SCRATCH_MATRICES, n, n))
    vecs = np.empty((ekf_kernel.SCRATCH_VECTORS, n))
    ints = np.empty((2, max(n, ekf_kernel.MAX_TRANSITION_ROWS)), np.int64)
    x, P, empty = state.x.copy(), state.P.copy(), np.empty(0)
    ekf_kernel.filter_rows(rows, model.kernel_constants(), model.state_index(), model.process_psd(), x, P,
                           state.kernel_carry(), False, out, empty, empty, rows.theta, mats, vecs,
                           np.empty(ekf_kernel.SCRATCH_SCALARS), ints)  # fmt: skip


def online_cost(model, columns, n, repeat):
    """CPU s per :meth:`OnlineFilter.step` over ``n`` samples of ``columns`` (t, gyro, theta, table lists)."""
    t, gyro, theta, table = columns
    OnlineFilter(model)  # compile before timing

    def run():
        s = OnlineFilter(model).step
        for i in range(n):
            s(t[i], gyro[i], theta[i], table[i])

    return best(run, repeat) / n


def logs(samples):
    """The two benchmark logs as (model, KernelInputs, run_filter keywords)."""
    duration = samples / 500.0
    sine = simulate(
        SEED_GYRO, SineRate(120 * DEG, 90 * DEG, 10.0), duration=duration, sample_rate=500.0,
        rng=np.random.default_rng(0),
    )  # fmt: skip
    plain = dict(
        time=sine.time, gyro_angle=sine.gyro_angle, pattern_angle=sine.measured_pattern_angle,
        table_angle=sine.table_angle,
    )  # fmt: skip
    stops = simulate(
        SEED_GYRO, RateSteps((90.0 * DEG, 0.0, 150.0 * DEG, 0.0, -100.0 * DEG), 4.0), duration=duration,
        sample_rate=500.0, reference=ReferenceSegments(((0.0, 3.0), (9.0, 9.5))), rng=np.random.default_rng(1),
        efforts=True,
    )  # fmt: skip
    keep = (stops.time % 37.0 > 0.4) | (stops.time < 1.0)  # a 0.4 s dropout every 37 s
    full = dict(
        time=stops.time[keep], gyro_angle=stops.gyro_angle[keep], pattern_angle=stops.measured_pattern_angle[keep],
        table_angle=stops.table_angle[keep], amplitude_effort=stops.efforts[keep, 0],
        quadrature_effort=stops.efforts[keep, 1], stationary=stops.stationary[keep].astype(float),
    )  # fmt: skip

    def model(settings):
        return ekf.EkfModel.from_settings(
            ekf.EkfSettings(**settings), bryan_factor=SEED_GYRO.bryan_factor, readout_noise=SEED_GYRO.readout_noise,
            theta_origin=0.3, effort_noise=(1e-4, 1e-4),
        )  # fmt: skip

    def rows(kw):
        return ekf_kernel.kernel_inputs(
            kw["time"], kw["gyro_angle"], kw["pattern_angle"], kw["table_angle"],
            **{k: kw[k] for k in ("amplitude_effort", "quadrature_effort", "stationary") if k in kw},
        )  # fmt: skip

    return {
        "four-state": (model({}), rows(plain), plain),
        "every state": (model(EVERY_STATE), rows(full), full),
    }


def main(argv=None):
    """Print the ratios."""
    parser = argparse.ArgumentParser()
    parser.add_argument("--samples", type=int, default=300_000, help="samples for the compiled kernel")
    parser.add_argument("--reference-samples", type=int, default=20_000, help="samples for numpy and filterpy")
    parser.add_argument("--online-samples", type=int, default=100_000, help="samples for OnlineFilter.step")
    parser.add_argument("--step-samples", type=int, default=3_000, help="samples for ekf_run.step (slow)")
    parser.add_argument("--repeat", type=int, default=3, help="best of N")
    args = parser.parse_args(argv)
    cases = logs(args.samples)
    old = dense_kernel()
    print(f"run_kernel (CPU time, best of {args.repeat}; dense = the kernel of {DENSE_COMMIT}):")
    for name, (model, rows, _) in cases.items():
        new = kernel_speed(ekf_kernel, model, rows, args.repeat)
        line = f"  {name:11s} n={model.dim:2d} {rows.t.size:7d} samples  {new / 1e6:6.2f} M samples/s"
        if old is not None:
            was = kernel_speed(old, model, rows, args.repeat)
            line += f"   dense {was / 1e6:6.2f} M samples/s   new / dense = {new / was:5.2f}x"
        print(line)
    limit_ratio(cases["four-state"][0], cases["four-state"][1], args.repeat)

    model, _, inputs = cases["four-state"]
    n_ref = min(args.reference_samples, inputs["time"].size)
    speeds, sizes = {}, {}
    for backend in ("compiled", "numpy", "filterpy"):
        n = inputs["time"].size if backend == "compiled" else n_ref
        sub = {k: v[:n] for k, v in inputs.items()}
        ekf.run_filter(model, backend=backend, **{k: v[:10] for k, v in sub.items()})  # compile / import
        speeds[backend] = n / best(lambda sub=sub, backend=backend: ekf.run_filter(model, backend=backend, **sub), 3)
        sizes[backend] = n
    print("run_filter, four-state:")
    for backend, rate in speeds.items():
        print(f"  {backend:9s} {sizes[backend]:8d} samples  {rate / 1e3:9.1f} k samples/s")
    print(f"  compiled / filterpy = {speeds['compiled'] / speeds['filterpy']:6.1f}x")
    print(f"  compiled / numpy    = {speeds['compiled'] / speeds['numpy']:6.1f}x")

    t, gyro, theta, table = (inputs[k].tolist() for k in ("time", "gyro_angle", "pattern_angle", "table_angle"))
    n_online = min(args.online_samples, len(t))
    n_step = min(args.step_samples, len(t))

    def stepped():
        state = initial_state(model)
        for i in range(n_step):
            state, _ = step(state, model, time=t[i], gyro_angle=gyro[i], pattern_angle=theta[i], table_angle=table[i])

    per_online = online_cost(model, (t, gyro, theta, table), n_online, args.repeat)
    per_step = best(stepped, 1) / n_step
    print("online, four-state:")
    print(f"  OnlineFilter.step {per_online * 1e6:8.3f} us/sample")
    print(f"  ekf_run.step      {per_step * 1e6:8.3f} us/sample  ({per_step / per_online:.1f}x the online step)")
    t0 = time.process_time()
    run = ekf.run_filter(model, keep_full=True, **{k: v[:100_000] for k, v in inputs.items()})
    ekf.rts_smooth(run)
    print(f"filter + RTS smoother, {run.time.size} samples: {time.process_time() - t0:.3f} s")


if __name__ == "__main__":
    main()
