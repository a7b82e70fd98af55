"""Tables out and in: cvgnav's writers, and `cvgnav correct` against the pyarrow floor (issue 13).

The writers against to_csv, the previous writer and pyarrow alone; the end-to-end `cvgnav correct --method
ekf` against the pyarrow read-and-write floor and filterpy's EKF.

Every figure is a ratio measured in this run (the machine is shared: absolute times move, ratios less).

.venv/bin/python benchmarks/bench_io.py [--hours 1] [--rate 500] [--repeat 3] [--workdir DIR]
    [--formats parquet,csv] [--skip-writers | --skip-correct] [-- EXTRA CORRECT ARGUMENTS]

1. writers: a log-length output table (time, corrected angle, sigma, flags, and the filter's states) written
   by DataFrame.to_csv, by the previous writer (to_csv chunk by chunk; pyarrow's default ParquetWriter), by
   cvgnav.outputs.write_table, and by pyarrow alone (pyarrow.csv.write_csv, pyarrow.parquet.write_table);
   best of --repeat. Then the peak memory of a process that writes the table chunk by chunk, after the
   first chunk and after the last (flat: set by the chunk, not by the table).
2. end to end: a simulated log of --hours at --rate Hz (Parquet, or CSV with --formats); the floor is
   pyarrow alone reading its three input columns and writing time, corrected angle and sigma, batch by batch;
   then `cvgnav correct --method ekf` on it; both as whole processes (wall time and peak RSS); and
   filterpy's EKF on a slice, in this process.
"""

from __future__ import annotations

import argparse
import os
import subprocess
import sys
import tempfile
import textwrap
import time
from pathlib import Path

import numpy as np
import pandas as pd
import pyarrow as pa
import pyarrow.csv as pcsv
import pyarrow.parquet as pq

from cvgnav.outputs import write_table

PREVIOUS_CHUNK_ROWS = 100_000


def output_table(rows: int, rate: float, rng: np.random.Generator) -> pd.DataFrame:
    """A filter output of ``rows`` samples: the lean columns, then four states with their sigma."""
    t = np.arange(rows) / rate
    angle = 180.0 * t + 0.44 * np.sin(2.39 * t) + rng.normal(0.0, 0.087, rows)
    frame = {
        "time_s": t,
        "corrected_angle_deg": angle,
        "corrected_angle_sigma_deg": 0.01 + 1e-3 * rng.random(rows),
        "lock_in": np.zeros(rows, bool),
        "gated": np.zeros(rows, bool),
    }
    for name in ("angle_error_deg", "damping_mismatch_cos_per_s", "damping_mismatch_sin_per_s", "drift_deg_per_h"):
        frame[name] = rng.normal(0.0, 1.0, rows)
        frame[name.replace("_deg", "_sigma_deg").replace("_per", "_sigma_per", 1)] = rng.random(rows)
    return pd.DataFrame(frame)


def previous_writer(frame: pd.DataFrame, path: Path) -> None:
    """The writer before issue 13: to_csv chunk by chunk (appending), pyarrow's ParquetWriter defaults."""
    if path.suffix == ".csv":
        for start in range(0, len(frame), PREVIOUS_CHUNK_ROWS):
            part = frame.iloc[start : start + PREVIOUS_CHUNK_ROWS]
            part.to_csv(path, mode="w" if start == 0 else "a", header=start == 0, index=False)
        return
    writer = None
    for start in range(0, len(frame), PREVIOUS_CHUNK_ROWS):
        table = pa.Table.from_pandas(frame.iloc[start : start + PREVIOUS_CHUNK_ROWS], preserve_index=False)
        writer = writer or pq.ParquetWriter(path, table.schema)
        writer.write_table(table)
    writer.close()


def pyarrow_alone(frame: pd.DataFrame, path: Path) -> None:
    table = pa.Table.from_pandas(frame, preserve_index=False)
    if path.suffix == ".csv":
        pcsv.write_csv(table, path)
    else:
        pq.write_table(table, path, use_dictionary=False)


def best(repeat: int, job) -> float:
    """The shortest of ``repeat`` wall times of ``job()``, s."""
    times = []
    for _ in range(repeat):
        t0 = time.perf_counter()
        job()
        times.append(time.perf_counter() - t0)
    return min(times)


def log_for(folder: Path, hours: float, rate: float) -> Path:
    """The benchmark log ``log_{hours}h.parquet`` in ``folder``, simulated by ``cvgnav simulate`` when missing."""
    log = folder / f"log_{hours:g}h.parquet"
    if not log.exists():
        t0 = time.perf_counter()
        argv = [sys.executable, "-m", "cvgnav.cli", "simulate", "--duration", f"{hours * 3600:g}"]
        argv += ["--sample-rate", f"{rate:g}", "--seed", "3", "--out", str(log), "--force"]
        subprocess.run(argv, check=True, capture_output=True)
        print(f"   (simulated {log.name} in {time.perf_counter() - t0:.0f} s)")
    return log


def peak_rss_mb() -> float:
    with open("/proc/self/status") as status:
        return next(int(line.split()[1]) for line in status if line.startswith("VmHWM")) / 1024


def bench_writers(folder: Path, rows: int, rate: float, repeat: int) -> None:
    frame = output_table(rows, rate, np.random.default_rng(0))
    print(f"1. writers: {rows} rows x {frame.shape[1]} columns, best of {repeat}")
    to_csv = best(repeat, lambda: frame.to_csv(folder / "to_csv.csv", index=False))
    print(f"   DataFrame.to_csv                 {to_csv:7.2f} s")
    for suffix in (".csv", ".parquet"):
        path = folder / f"w{suffix}"
        old = best(repeat, lambda path=path: previous_writer(frame, path))
        new = best(repeat, lambda path=path: write_table(frame, path, force=True, progress=False))
        floor = best(repeat, lambda path=path: pyarrow_alone(frame, path))
        size = os.path.getsize(path) / 1e6
        print(f"   {suffix[1:]:8s} previous {old:6.2f} s   cvgnav {new:6.2f} s   pyarrow alone {floor:6.2f} s", end="")
        print(f"  ({size:.0f} MB)")
        print(f"            previous / cvgnav = {old / new:5.1f}x   cvgnav / pyarrow alone = {new / floor:4.2f}x")
        if suffix == ".csv":
            print(f"            DataFrame.to_csv / cvgnav = {to_csv / new:5.1f}x")
    for writer in ("cvgnav", "previous"):
        for suffix in (".csv", ".parquet"):
            argv = [sys.executable, "-c", textwrap.dedent(MEMORY), writer, str(folder / f"m{suffix}"), str(rows)]
            first, last = (float(v) for v in run_measured(argv, folder)[2].split())
            print(
                f"   {writer:8s} {suffix[1:]:8s} chunk by chunk: peak RSS {first:5.0f} MB after the first chunk,",
                end="",
            )
            print(f" {last:5.0f} MB after the last ({last - first:+.0f} MB)")


MEMORY = """
import sys
import numpy as np
sys.path.insert(0, %r)
from bench_io import output_table, peak_rss_mb
from cvgnav.outputs import TableWriter
import pyarrow as pa, pyarrow.parquet as pq

writer, path, rows = sys.argv[1], sys.argv[2], int(sys.argv[3])
chunk, rng, peaks = 100_000, np.random.default_rng(0), []
if writer == "cvgnav":
    with TableWriter(path, force=True) as out:
        for start in range(0, rows, chunk):
            out.write(output_table(min(chunk, rows - start), 500.0, rng))
            peaks.append(peak_rss_mb())
else:
    sink = None
    for start in range(0, rows, chunk):
        part = output_table(min(chunk, rows - start), 500.0, rng)
        if path.endswith(".csv"):
            part.to_csv(path, mode="w" if start == 0 else "a", header=start == 0, index=False)
        else:
            table = pa.Table.from_pandas(part, preserve_index=False)
            sink = sink or pq.ParquetWriter(path, table.schema)
            sink.write_table(table)
        peaks.append(peak_rss_mb())
    if sink is not None:
        sink.close()
print(peaks[0], peak_rss_mb())
""" % str(Path(__file__).resolve().parent)


FLOOR = """
import sys, time
import numpy as np, pyarrow as pa, pyarrow.csv as pcsv, pyarrow.parquet as pq
t0 = time.perf_counter()
columns = ["time_s", "gyro_angle_deg", "table_angle_deg"]
if sys.argv[1].endswith(".csv"):
    batches = pcsv.open_csv(sys.argv[1], convert_options=pcsv.ConvertOptions(include_columns=columns))
else:
    batches = pq.ParquetFile(sys.argv[1], pre_buffer=False).iter_batches(batch_size=200_000, columns=columns)
writer = None
for batch in batches:
    gyro = batch.column("gyro_angle_deg").to_numpy(zero_copy_only=False)
    out = pa.table({"time_s": batch.column("time_s"), "corrected_angle_deg": gyro - 0.0,
                    "corrected_angle_sigma_deg": np.full(len(gyro), 0.01)})
    if writer is None and sys.argv[2].endswith(".csv"):
        writer = pcsv.CSVWriter(sys.argv[2], out.schema)
    elif writer is None:
        writer = pq.ParquetWriter(sys.argv[2], out.schema, use_dictionary=False)
    writer.write_table(out)
writer.close()
print(time.perf_counter() - t0)
"""


LAUNCHER = """
import os, sys, time
t0 = time.perf_counter()
pid = os.fork()
if pid == 0:
    os.execv(sys.argv[2], sys.argv[2:])
_, status, usage = os.wait4(pid, 0)
with open(sys.argv[1], "w") as report:
    cpu = usage.ru_utime + usage.ru_stime
    report.write(f"{os.waitstatus_to_exitcode(status)} {usage.ru_maxrss} {time.perf_counter() - t0} {cpu}")
"""


def run_measured(argv: list[str], cwd: Path) -> tuple[float, float, str]:
    """Wall time (s), peak RSS (MB) and stdout of a child process (:func:`measure` without the CPU time)."""
    wall, rss, _, out = measure(argv, cwd)
    return wall, rss, out


def measure(argv: list[str], cwd: Path, env: dict | None = None) -> tuple[float, float, float, str]:
    """Wall time (s), peak RSS (MB), CPU time (user + system, s, all threads) and stdout of a child process.

    The child is started from a small launcher, not from this process: a child's peak RSS counts the
    memory of the process it was forked from, which here holds the benchmark's tables. The page cache
    is flushed first (``os.sync``): a run is not charged for writing back the gigabytes the one before wrote
    (a 24 h output is 3.5 GB; measured runs after an unflushed one took up to 3x as long).
    """
    os.sync()
    with tempfile.NamedTemporaryFile("r", suffix=".txt") as report:
        launcher = [sys.executable, "-c", textwrap.dedent(LAUNCHER), report.name]
        proc = subprocess.run([*launcher, *argv], cwd=cwd, capture_output=True, text=True, env=env)
        code, rss_kb, wall, cpu = report.read().split()
    if int(code):
        raise SystemExit(f"{' '.join(argv[:4])} ... failed ({code}): {proc.stderr.strip()[-500:]}")
    return float(wall), int(rss_kb) / 1024, float(cpu), proc.stdout


def bench_end_to_end(folder: Path, hours: float, rate: float, extra: list[str], suffix: str) -> None:
    from cvgnav import ekf
    from cvgnav.outputs import write_log
    from cvgnav.params import SEED_GYRO
    from cvgnav.profiles import ConstantRate
    from cvgnav.simulate import simulate
    from cvgnav.units import DEG

    log = folder / f"log_{hours:g}h{suffix}"
    if not log.exists():
        t0 = time.perf_counter()
        result = simulate(
            SEED_GYRO, ConstantRate(180 * DEG), duration=hours * 3600, sample_rate=rate, rng=np.random.default_rng(1)
        )
        write_log(result, log)
        print(f"   (simulated {log.name}: {result.time.size} samples in {time.perf_counter() - t0:.1f} s)")
        del result
    warm = folder / f"warm{suffix}"
    if not warm.exists():
        short = simulate(
            SEED_GYRO, ConstantRate(180 * DEG), duration=5.0, sample_rate=rate, rng=np.random.default_rng(2)
        )
        write_log(short, warm)
    correct = [sys.executable, "-m", "cvgnav.cli", "correct", "--method", "ekf", "--force"]
    # untimed: fills numba's cache after any change to the kernels, so the timed run loads it as a user's does
    run_measured([*correct, str(warm), "--out", f"w{suffix}", "--summary", "w.json"], folder)
    frame = pd.read_csv(log) if suffix == ".csv" else pq.read_table(log).to_pandas()
    samples = len(frame)
    print(f"2. end to end on {log.name}: {samples} samples")
    floor, floor_rss, inner = run_measured(
        [sys.executable, "-c", textwrap.dedent(FLOOR), str(log), f"floor{suffix}"], folder
    )
    wall, rss, _ = run_measured([*correct, str(log), "--out", f"ekf{suffix}", "--summary", "ekf.json", *extra], folder)
    start, _, _ = run_measured([sys.executable, "-c", "import cvgnav.cli, cvgnav.workflow, cvgnav.ekf"], folder)
    print(f"   pyarrow floor (read 3 columns, write 3): {floor:6.2f} s whole process", end="")
    print(f" ({float(inner):.2f} s inside), {floor_rss:6.0f} MB peak")
    print(f"   cvgnav correct --method ekf {' '.join(extra)}: {wall:6.2f} s, {rss:6.0f} MB peak", end="")
    print(f"  ({samples / wall / 1e6:.2f} M samples/s)")
    print(f"   correct / floor = {wall / floor:5.1f}x (of it, interpreter + imports: {start:.2f} s)")
    # filterpy's EKF, in this process, on a slice of the same log
    frame = frame.iloc[:20_000]
    model = ekf.EkfModel.from_settings(
        ekf.EkfSettings(), bryan_factor=SEED_GYRO.bryan_factor, readout_noise=SEED_GYRO.readout_noise
    )
    inputs = dict(
        time=frame["time_s"].to_numpy(),
        gyro_angle=frame["gyro_angle_deg"].to_numpy() * DEG,
        pattern_angle=frame["pattern_angle_deg"].to_numpy() * DEG,
        table_angle=frame["table_angle_deg"].to_numpy() * DEG,
    )
    t0 = time.perf_counter()
    ekf.run_filter(model, backend="filterpy", **inputs)
    filterpy = len(frame) / (time.perf_counter() - t0)
    print(f"   filterpy EKF in process: {filterpy / 1e3:.1f} k samples/s;", end="")
    print(f" correct end to end / filterpy = {samples / wall / filterpy:5.1f}x")


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--hours", type=float, default=1.0, help="length of the log, h (default 1)")
    parser.add_argument("--rate", type=float, default=500.0, help="sample rate, Hz (default 500)")
    parser.add_argument("--repeat", type=int, default=3, help="best of N for the writers (default 3)")
    parser.add_argument("--workdir", type=Path, help="where the files go (default: a temporary folder)")
    parser.add_argument("--skip-correct", action="store_true", help="writers only")
    parser.add_argument("--skip-writers", action="store_true", help="end to end only")
    parser.add_argument("--formats", default="parquet", help="log formats end to end: parquet, csv or parquet,csv")
    parser.add_argument("extra", nargs="*", help="extra arguments for `cvgnav correct` (after --)")
    args = parser.parse_args(argv)
    with tempfile.TemporaryDirectory(prefix="bench_io-") as tmp:
        folder = args.workdir or Path(tmp)
        folder.mkdir(parents=True, exist_ok=True)
        rows = int(round(args.hours * 3600 * args.rate))
        if not args.skip_writers:
            bench_writers(folder, rows, args.rate, args.repeat)
        if not args.skip_correct:
            for name in args.formats.split(","):
                bench_end_to_end(folder, args.hours, args.rate, args.extra, f".{name.strip()}")


if __name__ == "__main__":
    main()
