"""End to end on 1-hour and 24-hour logs: `cvgnav correct` against the pyarrow floor and filterpy (issue 13).

Every figure is a ratio measured in this run (the machine is shared: absolute times move, ratios less).

.venv/bin/python benchmarks/bench_end_to_end.py [--hours 1,24] [--rate 500] [--workdir DIR] [--repeat 1]
    [--whole-max-hours 2] [--csv] [--skip-smooth] [--skip-lsq] [--chunk-rows 200000] [--thread-cpu]

For each log length (a Parquet log simulated chunk by chunk by `cvgnav simulate` when missing):

- the floor: pyarrow alone reading the three input columns and writing time, corrected angle and sigma,
  batch by batch (``bench_io.FLOOR``), to Parquet (and to CSV with --csv);
- `cvgnav correct --method ekf LOG --out OUT.parquet --summary S.json`, as a user types it (streamed, the
  lean columns), with --csv also to CSV (against the CSV floor), and with `--whole` up to --whole-max-hours;
- the streamed smoother (``cvgnav.smoother_stream.smooth_log``, lean columns) and the streamed lsq
  (``cvgnav.lsq_stream.correct_path``);
- each as a whole process: wall time, CPU time (user + system of all its threads) and peak RSS (``ru_usage``
  of the child, from ``wait4``), and a check that every value written is finite (NaN only where the method
  leaves it: innovations, residuals off reference); with --repeat N the floor and correct are run N times in
  turn and the least wall time of each is kept (the machine is shared: the ratio of the least times is the
  steadiest figure);
- filterpy's EKF in this process on a 20 000-sample slice of the log: samples/s, and correct's ratio to it;
- with --thread-cpu, `correct` once more with each thread's CPU time: the main thread's in the compiled kernel
  and outside it, the reader's and the writer's (``time.thread_time`` around each; the main thread's wall time
  outside the kernel adds to the run's wall time, the other two share the second core).
"""

from __future__ import annotations

import argparse
import sys
import tempfile
import textwrap
import time
from pathlib import Path

import numpy as np
import pyarrow.parquet as pq

sys.path.insert(0, str(Path(__file__).resolve().parent))
from bench_io import FLOOR, log_for, measure, run_measured  # noqa: E402

ABSENT = ("normalized_innovation", "residual_deg")

SMOOTH = """
import sys
from cvgnav import ekf
from cvgnav.logio import peek_log
from cvgnav.smoother_stream import smooth_log
log = peek_log(sys.argv[1], rows=int(sys.argv[3]))
k = log.bryan_factor()
setup = ekf.assemble_filter(bryan_factor=k, theta_origin=float(log.pattern_angle(k)[0]),
                            settings=ekf.EkfSettings(model="base"), gyro_angle=log.gyro_angle, time=log.time)
done = smooth_log(sys.argv[1], sys.argv[2], model=setup.model, state=setup.state, chunk_rows=int(sys.argv[3]),
                  force=True)
print(done.samples)
"""

LSQ = """
import sys
from cvgnav.logio import peek_log
from cvgnav.lsq_stream import correct_path
k = peek_log(sys.argv[1], rows=1).bryan_factor()
result = correct_path(sys.argv[1], sys.argv[2], bryan_factor=k, chunk_rows=int(sys.argv[3]), force=True)
print(result.samples)
"""


THREADS = """
import sys, threading, time
spent = {}
run = threading.Thread.run
def timed(self):
    start = time.thread_time()
    try:
        run(self)
    finally:
        spent[self.name] = time.thread_time() - start
threading.Thread.run = timed
import cvgnav.ekf_run as ekf_run
kernel, compiled = [0.0], ekf_run.run_kernel
def counted(*args):
    start = time.thread_time()
    try:
        return compiled(*args)
    finally:
        kernel[0] += time.thread_time() - start
ekf_run.run_kernel = counted
from cvgnav.cli import main
start = time.thread_time()
main(sys.argv[1:])
main_cpu = time.thread_time() - start
print(kernel[0], main_cpu - kernel[0], spent.get("cvgnav-reader", 0.0), spent.get("cvgnav-writer", 0.0))
"""


def thread_cpu(argv: list[str], folder: Path) -> None:
    """`correct` once more, each thread's CPU time printed (module notes)."""
    out = measure([sys.executable, "-c", textwrap.dedent(THREADS), *argv[3:]], folder)[3]
    kernel, main, reader, writer = (float(v) for v in out.split()[-4:])
    print(f"   thread CPU: main {kernel + main:.1f} s (kernel {kernel:.1f} s, outside it {main:.1f} s),", end="")
    print(f" reader {reader:.1f} s, writer {writer:.1f} s (outside the kernel: {main + reader + writer:.1f} s)")


def finite_check(path: Path) -> str:
    """'all finite' or the first column with a non-finite value (columns that may be NaN by design aside)."""
    if path.suffix == ".csv":
        import pyarrow.csv as pcsv

        table = pcsv.read_csv(path)
        columns = {name: table.column(name) for name in table.column_names}
        for name, column in columns.items():
            values = column.to_numpy()
            if name not in ABSENT and values.dtype.kind == "f" and not np.all(np.isfinite(values)):
                return f"NOT FINITE: {name}"
        return "all finite"
    parquet = pq.ParquetFile(path, pre_buffer=False)
    for name in parquet.schema_arrow.names:
        if name in ABSENT:
            continue
        for batch in parquet.iter_batches(batch_size=1_000_000, columns=[name]):
            values = batch.column(0).to_numpy(zero_copy_only=False)
            if values.dtype.kind == "f" and not np.all(np.isfinite(values)):
                return f"NOT FINITE: {name}"
    return "all finite"


def filterpy_rate(log: Path) -> tuple[float, float]:
    """The EKF of filterpy: samples/s on the log's first 20 000 rows: per second of wall time and of CPU time."""
    from cvgnav import ekf
    from cvgnav.params import SEED_GYRO
    from cvgnav.units import DEG

    frame = next(pq.ParquetFile(log, pre_buffer=False).iter_batches(batch_size=20_000)).to_pandas()
    model = ekf.EkfModel.from_settings(
        ekf.EkfSettings(), bryan_factor=SEED_GYRO.bryan_factor, readout_noise=SEED_GYRO.readout_noise
    )
    inputs = dict(
        time=frame["time_s"].to_numpy(),
        gyro_angle=frame["gyro_angle_deg"].to_numpy() * DEG,
        pattern_angle=frame["pattern_angle_deg"].to_numpy() * DEG,
        table_angle=frame["table_angle_deg"].to_numpy() * DEG,
    )
    ekf.run_filter(model, backend="filterpy", **{key: v[:100] for key, v in inputs.items()})  # imports, untimed
    t0, c0 = time.perf_counter(), time.process_time()
    ekf.run_filter(model, backend="filterpy", **inputs)
    return len(frame) / (time.perf_counter() - t0), len(frame) / (time.process_time() - c0)


def report(label: str, runs: list, samples: int, floor: tuple, filterpy: tuple, out: Path) -> None:
    wall, rss, cpu = min(r[0] for r in runs), max(r[1] for r in runs), min(r[2] for r in runs)
    print(f"   {label:40s} {wall:7.1f} s {cpu:7.1f} s cpu {rss:6.0f} MB  {samples / wall / 1e6:5.2f} M/s", end="")
    print(f"  x{wall / floor[0]:5.2f} floor (cpu x{cpu / floor[2]:5.2f})", end="")
    print(f"  x{samples / wall / filterpy[0]:6.1f} filterpy (cpu x{samples / cpu / filterpy[1]:6.1f})", end="")
    print(f"  {finite_check(out)}")


def bench(folder: Path, hours: float, rate: float, args: argparse.Namespace, filterpy: tuple) -> None:
    log = log_for(folder, hours, rate)
    samples = pq.ParquetFile(log).metadata.num_rows
    rows = str(args.chunk_rows)
    print(f"{log.name}: {samples} samples")
    correct = [sys.executable, "-m", "cvgnav.cli", "correct", "--method", "ekf", "--force", str(log)]
    suffixes = (".parquet", ".csv") if args.csv else (".parquet",)
    for suffix in suffixes:
        floor_runs, ours = [], []
        out = folder / f"ekf_{hours:g}h{suffix}"
        for _ in range(args.repeat):  # in turn: both see the same load
            # the last run's outputs deleted first: freeing a 3.5 GB file took 1.0 s inside the next run's
            # replace (the floor's truncation of its own, a third of it), as no user's first run pays
            (folder / f"floor{suffix}").unlink(missing_ok=True)
            out.unlink(missing_ok=True)
            wall, rss, cpu, inner = measure(
                [sys.executable, "-c", textwrap.dedent(FLOOR), str(log), f"floor{suffix}"], folder
            )
            floor_runs.append((wall, rss, cpu, float(inner)))
            argv = [*correct, "--out", str(out), "--summary", "s.json"]
            argv += ["--chunk-rows", rows] if rows != "200000" else []
            ours.append(measure(argv, folder)[:3])
        floor = tuple(min(r[i] for r in floor_runs) for i in range(4))
        label = f"pyarrow floor (3 columns in, 3 out){suffix}"
        print(f"   {label:40s} {floor[0]:7.1f} s {floor[2]:7.1f} s cpu {floor[1]:6.0f} MB  ({floor[3]:.1f} s inside)")
        report(f"correct --method ekf (out {suffix})", ours, samples, floor, filterpy, out)
        if args.thread_cpu:
            thread_cpu(argv, folder)  # the last run's command line
        (folder / f"floor{suffix}").unlink(missing_ok=True)
        if suffix == ".parquet":
            parquet_floor = floor
        out.unlink()
    floor = parquet_floor
    if hours <= args.whole_max_hours:
        out = folder / f"ekf_whole_{hours:g}h.parquet"
        run = measure([*correct, "--out", str(out), "--summary", "whole.json", "--whole"], folder)[:3]
        report("correct --method ekf --whole", [run], samples, floor, filterpy, out)
        out.unlink()
    if not args.skip_smooth:
        out = folder / f"smooth_{hours:g}h.parquet"
        run = measure([sys.executable, "-c", textwrap.dedent(SMOOTH), str(log), str(out), rows], folder)[:3]
        report("smoother_stream.smooth_log", [run], samples, floor, filterpy, out)
        out.unlink()
    if not args.skip_lsq:
        out = folder / f"lsq_{hours:g}h.parquet"
        run = measure([sys.executable, "-c", textwrap.dedent(LSQ), str(log), str(out), rows], folder)[:3]
        report("lsq_stream.correct_path", [run], samples, floor, filterpy, out)
        out.unlink()


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--hours", default="1,24", help="log lengths, h, comma-separated (default 1,24)")
    parser.add_argument("--rate", type=float, default=500.0, help="sample rate, Hz (default 500)")
    parser.add_argument("--workdir", type=Path, help="where the files go (default: a temporary folder)")
    parser.add_argument("--whole-max-hours", type=float, default=2.0, help="correct --whole up to this length")
    parser.add_argument("--repeat", type=int, default=1, help="floor and correct N times in turn, least times kept")
    parser.add_argument("--csv", action="store_true", help="also correct to CSV, against the CSV floor")
    parser.add_argument("--chunk-rows", type=int, default=200_000, help="rows per chunk of the streamed runs")
    parser.add_argument("--thread-cpu", action="store_true", help="correct once more, each thread's CPU time")
    parser.add_argument("--skip-smooth", action="store_true", help="no streamed smoother")
    parser.add_argument("--skip-lsq", action="store_true", help="no streamed lsq")
    args = parser.parse_args(argv)
    with tempfile.TemporaryDirectory(prefix="bench_end_to_end-") as tmp:
        folder = args.workdir or Path(tmp)
        folder.mkdir(parents=True, exist_ok=True)
        warm = log_for(folder, 10 / 3600, args.rate)
        for argv in (
            [sys.executable, "-m", "cvgnav.cli", "correct", "--method", "ekf", "--force", str(warm)],
            [sys.executable, "-m", "cvgnav.cli", "correct", "--method", "ekf", "--force", str(warm), "--whole"],
        ):  # untimed: fills numba's cache, so the timed runs load it as a user's do
            run_measured([*argv, "--out", "w.parquet", "--summary", "w.json"], folder)
        run_measured([sys.executable, "-c", textwrap.dedent(SMOOTH), str(warm), "ws.parquet", "2000"], folder)
        filterpy = filterpy_rate(warm)
        print(
            f"filterpy EKF in this process: {filterpy[0] / 1e3:.1f} k samples/s ({filterpy[1] / 1e3:.1f} k per CPU s)"
        )
        for hours in (float(h) for h in args.hours.split(",")):
            bench(folder, hours, args.rate, args, filterpy)


if __name__ == "__main__":
    main()
