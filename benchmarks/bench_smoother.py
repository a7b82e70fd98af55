"""The RTS smoother: the compiled pass against the former python loop, and `--smooth` whole or streamed (issue 13).

Every figure is a ratio measured in this run (the machine is shared: absolute times move, ratios less).

.venv/bin/python benchmarks/bench_smoother.py [--hours 1] [--rate 500] [--python-rows N] [--workdir DIR]
    [--skip-processes]

1. in this process, on one filter run kept in full (``keep_full=True``) of the simulated log:
   cvgnav.smoother.rts (compiled) against cvgnav.smoother.rts_reference (the python loop it replaced), on the
   first --python-rows samples (default: all), and the compiled pass on every sample; their largest
   difference in the smoothed corrected angle.
   Then the memory of the whole-log smoother (tracemalloc peak, numpy's arrays included): the filter kept in full
   and cvgnav.smoother.rts_smooth against cvgnav.smoother_blocks.smooth_in_blocks (one block kept in full at a
   time), with their time and their largest difference.
2. whole processes (wall time, peak RSS): `cvgnav correct --method ekf --smooth` (the whole-log path: the filter
   kept in full, then the compiled pass) and cvgnav.smoother_stream.smooth_log (the two-pass streamed smoother,
   200 000 rows a chunk) on the same Parquet log.
"""

from __future__ import annotations

import argparse
import sys
import tempfile
import textwrap
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
from bench_io import run_measured  # noqa: E402

STREAMED = """
import sys
from cvgnav import ekf
from cvgnav.logio import peek_log
from cvgnav.smoother_stream import smooth_log
log = peek_log(sys.argv[1], rows=200_000)
k = log.bryan_factor()
setup = ekf.assemble_filter(bryan_factor=k, theta_origin=float(log.pattern_angle(k)[0]),
                            settings=ekf.EkfSettings(model="base"), gyro_angle=log.gyro_angle, time=log.time)
done = smooth_log(sys.argv[1], sys.argv[2], model=setup.model, state=setup.state, force=True)
print(done.samples)
"""


def simulated_log(folder: Path, hours: float, rate: float) -> Path:
    from cvgnav.outputs import write_log
    from cvgnav.params import SEED_GYRO
    from cvgnav.profiles import ConstantRate
    from cvgnav.simulate import simulate
    from cvgnav.units import DEG

    log = folder / f"log_{hours:g}h.parquet"
    if not log.exists():
        t0 = time.perf_counter()
        result = simulate(
            SEED_GYRO, ConstantRate(180 * DEG), duration=hours * 3600, sample_rate=rate, rng=np.random.default_rng(1)
        )
        write_log(result, log)
        print(f"   (simulated {log.name}: {result.time.size} samples in {time.perf_counter() - t0:.1f} s)")
    return log


def bench_in_process(log: Path, python_rows: int | None) -> None:
    from cvgnav import ekf
    from cvgnav.ekf_run import corrected_output
    from cvgnav.logio import read_log
    from cvgnav.smoother import rts, rts_reference

    whole = read_log(log)
    k = whole.bryan_factor()
    inputs = ekf.filter_inputs(whole, k)
    setup = ekf.assemble_filter(
        bryan_factor=k,
        theta_origin=float(inputs["pattern_angle"][0]),
        settings=ekf.EkfSettings(model="base"),
        gyro_angle=inputs["gyro_angle"],
        time=inputs["time"],
    )
    t0 = time.perf_counter()
    run = ekf.run_filter(setup.model, **inputs, state=setup.state, keep_full=True)
    filtered = time.perf_counter() - t0
    kept = (run.x, run.P, run.x_prior, run.P_prior, run.F)
    N = run.x.shape[0]
    rts(*(a[:1000] for a in kept))  # compile (or load numba's cache) outside the timing
    m = N if python_rows is None else min(python_rows, N)
    part = tuple(a[:m] for a in kept)
    fast_times = []
    for _ in range(3):  # best of three: the machine is shared
        t0 = time.perf_counter()
        fast = rts(*part)
        fast_times.append(time.perf_counter() - t0)
    fast_time = min(fast_times)
    t0 = time.perf_counter()
    slow = rts_reference(*part)
    slow_time = time.perf_counter() - t0
    t0 = time.perf_counter()
    compiled = rts(*kept)
    all_rows = time.perf_counter() - t0
    print(f"1. in process, {N} samples (n = {run.x.shape[1]} states); filter kept in full: {filtered:.2f} s")
    print(f"   on {m} samples: python loop {slow_time:7.2f} s   compiled (best of 3) {fast_time:6.3f} s", end="")
    print(f"   python / compiled = {slow_time / fast_time:6.0f}x")
    print(f"   compiled on all {N}: {all_rows:.3f} s ({N / all_rows / 1e6:.1f} M samples/s)")
    sub = ekf.run_filter(setup.model, **{key: v[:m] for key, v in inputs.items()}, state=setup.state)
    a, b = corrected_output(sub, fast), corrected_output(sub, slow)
    print(f"   largest difference: angle {np.max(np.abs(a[0] - b[0])):.1e} rad, sigma", end="")
    print(f" {np.max(np.abs(a[1] / b[1] - 1)):.1e} relative")
    del compiled, run, kept, fast, slow, sub
    bench_memory(setup, inputs)


def _peak(work):
    """(result, seconds, tracemalloc peak in MB) of work()."""
    import gc
    import tracemalloc

    gc.collect()
    tracemalloc.start()
    t0 = time.perf_counter()
    out = work()
    seconds = time.perf_counter() - t0
    peak = tracemalloc.get_traced_memory()[1] / 1e6
    tracemalloc.stop()
    return out, seconds, peak


def bench_memory(setup, inputs) -> None:
    from cvgnav import ekf
    from cvgnav.smoother import rts_smooth
    from cvgnav.smoother_blocks import smooth_in_blocks

    def kept_in_full():
        run = ekf.run_filter(setup.model, **inputs, state=setup.state, keep_full=True)
        smoothed = rts_smooth(run)
        return run.x, smoothed

    def in_blocks():
        run, smoothed = smooth_in_blocks(setup.model, inputs, setup.state)
        return run.x, smoothed

    (xw, whole), tw, mw = _peak(kept_in_full)
    del xw
    (xb, blocks), tb, mb = _peak(in_blocks)
    del xb
    dx = np.max(np.abs(blocks.x - whole.x))
    dp = np.max(np.abs(blocks.P - whole.P) / np.maximum(np.abs(whole.P), 1e-300))
    smoothed_mb = (whole.x.nbytes + whole.P.nbytes) / 1e6
    print(f"   whole-log smoother memory (tracemalloc peak; the smoothed x and P alone are {smoothed_mb:.0f} MB):")
    print(f"     kept in full + rts_smooth: {mw:7.0f} MB  {tw:6.2f} s")
    print(f"     smooth_in_blocks:          {mb:7.0f} MB  {tb:6.2f} s")
    print(f"     blocks / kept in full: memory {mb / mw:4.2f}x, time {tb / tw:4.2f}x", end="")
    print(f"; largest difference x {dx:.1e}, P {dp:.1e} relative")


def bench_processes(folder: Path, log: Path) -> None:
    correct = [sys.executable, "-m", "cvgnav.cli", "correct", "--method", "ekf", "--force", "--ekf", "model=base"]
    warm = folder / "warm.parquet"
    if not warm.exists():
        from cvgnav.outputs import write_log
        from cvgnav.params import SEED_GYRO
        from cvgnav.simulate import simulate

        write_log(simulate(SEED_GYRO, duration=5.0, sample_rate=500, rng=np.random.default_rng(2)), warm)
    run_measured([*correct, str(warm), "--out", "w.parquet", "--summary", "w.json", "--smooth"], folder)
    run_measured([sys.executable, "-c", textwrap.dedent(STREAMED), str(warm), "ws.parquet"], folder)
    print(f"2. whole processes on {log.name}")
    wall, rss, _ = run_measured([*correct, str(log), "--out", "s.parquet", "--summary", "s.json", "--smooth"], folder)
    print(f"   cvgnav correct --smooth (whole log):  {wall:6.1f} s, {rss:6.0f} MB peak")
    swall, srss, _ = run_measured([sys.executable, "-c", textwrap.dedent(STREAMED), str(log), "t.parquet"], folder)
    print(f"   smooth_log (streamed, 200k rows):     {swall:6.1f} s, {srss:6.0f} MB peak")
    print(f"   streamed / whole: time {swall / wall:4.2f}x, memory {srss / rss:4.2f}x")


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--hours", type=float, default=1.0, help="length of the log, h (default 1)")
    parser.add_argument("--rate", type=float, default=500.0, help="sample rate, Hz (default 500)")
    parser.add_argument("--python-rows", type=int, help="samples for the python loop (default: all)")
    parser.add_argument("--workdir", type=Path, help="where the files go (default: a temporary folder)")
    parser.add_argument("--skip-processes", action="store_true", help="the in-process comparison only")
    args = parser.parse_args(argv)
    with tempfile.TemporaryDirectory(prefix="bench_smoother-") as tmp:
        folder = args.workdir or Path(tmp)
        folder.mkdir(parents=True, exist_ok=True)
        log = simulated_log(folder, args.hours, args.rate)
        bench_in_process(log, args.python_rows)
        if not args.skip_processes:
            bench_processes(folder, log)


if __name__ == "__main__":
    main()
