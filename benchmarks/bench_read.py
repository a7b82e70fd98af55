"""The read path against its floor: ``LogChunks`` (validation and repairs) vs pyarrow alone (issue 13).

Every figure is measured in this process, best of ``--repeat`` (the machine is shared: absolute times
move, ratios less).

.venv/bin/python benchmarks/bench_read.py [--hours 1] [--rate 500] [--workdir DIR] [--log PATH]
    [--chunk-rows 200000] [--old REV] [--repeat 3] [--no-check]

- the floor: pyarrow reading the log's columns batch by batch (``pre_buffer=False``, page checksums
  verified, as the reader does) and taking each column as a numpy array;
- ``cvgnav.logio.LogChunks`` over the same file: read, validated and repaired, one DataFrame per chunk;
- with ``--old REV`` (default: the commit before the read path moved to numpy columns, ``none`` to skip)
  the reader of that revision (its ``cvgnav/repair.py`` and ``cvgnav/logio.py`` from ``git show``,
  imported from a temporary folder) on the same file, and (unless ``--no-check``: it holds both
  readers' frames) a check that both give the same frames, warnings and counts.

The log (Parquet, simulated by ``cvgnav simulate`` when missing) is ``--log``, else
``WORKDIR/log_<hours>h.parquet`` (the name ``bench_end_to_end.py`` uses).
"""

from __future__ import annotations

import argparse
import importlib
import subprocess
import sys
import tempfile
from pathlib import Path

import pandas as pd
import pyarrow.parquet as pq
from bench_io import best, log_for  # the benchmarks folder is the script's

from cvgnav import logio

ROOT = Path(__file__).resolve().parent.parent
OLD_DEFAULT = "77df6c8~1"


def old_reader(rev: str, folder: Path):
    """The ``cvgnav.logio`` module of revision ``rev`` on top of its own ``cvgnav.repair``."""
    for name in ("repair", "logio"):
        text = subprocess.run(
            ["git", "-C", str(ROOT), "show", f"{rev}:cvgnav/{name}.py"], check=True, capture_output=True, text=True
        ).stdout
        text = text.replace("from cvgnav.repair import", "from old_repair import")
        (folder / f"old_{name}.py").write_text(text, encoding="utf-8")
    sys.path.insert(0, str(folder))
    return importlib.import_module("old_logio")


def floor(path: Path, chunk_rows: int) -> int:
    """The floor: pyarrow alone, every column of the log as numpy, batch by batch."""
    parquet = pq.ParquetFile(path, page_checksum_verification=True, pre_buffer=False)
    rows = 0
    for batch in parquet.iter_batches(batch_size=max(chunk_rows, logio.READ_ROWS)):
        for column in batch.columns:
            column.to_numpy(zero_copy_only=False)
        rows += batch.num_rows
    return rows


def chunks(module, path: Path, chunk_rows: int, keep: bool = False):
    """Every chunk of ``module.LogChunks`` (kept when asked), and the reader once exhausted."""
    reader = module.LogChunks(path, chunk_rows)
    frames = [frame if keep else len(frame) for frame in reader]
    return frames, reader


def same(old, new, path: Path, chunk_rows: int) -> str:
    """Whether the two readers give the same frames, warnings, counts and skipped rows."""
    a, ra = chunks(old, path, chunk_rows, keep=True)
    b, rb = chunks(new, path, chunk_rows, keep=True)
    if len(a) != len(b):
        return f"DIFFERENT: {len(a)} and {len(b)} chunks"
    for x, y in zip(a, b, strict=True):
        pd.testing.assert_frame_equal(x, y, check_exact=True)
    if (ra.repairs, ra.repair_counts, ra.skipped_rows) != (rb.repairs, rb.repair_counts, rb.skipped_rows):
        return "DIFFERENT repairs"
    return f"identical ({len(a)} chunks, {sum(map(len, a))} rows, counts {rb.repair_counts})"


def main(argv: list[str] | None = None) -> None:
    """Print the floor, the reader and (``--old``) the older reader, with their ratios."""
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--hours", type=float, default=1.0)
    parser.add_argument("--rate", type=float, default=500.0)
    parser.add_argument("--workdir", type=Path, default=None)
    parser.add_argument("--log", type=Path, default=None)
    parser.add_argument("--chunk-rows", type=int, default=200_000)
    parser.add_argument("--old", default=OLD_DEFAULT)
    parser.add_argument("--repeat", type=int, default=3)
    parser.add_argument("--no-check", action="store_true")
    args = parser.parse_args(argv)
    with tempfile.TemporaryDirectory() as tmp:
        folder = args.workdir or Path(tmp)
        folder.mkdir(parents=True, exist_ok=True)
        path = args.log or log_for(folder, args.hours, args.rate)
        rows = pq.ParquetFile(path).metadata.num_rows
        print(f"{path}: {rows} rows, chunks of {args.chunk_rows}, best of {args.repeat}")
        t_floor = best(args.repeat, lambda: floor(path, args.chunk_rows))
        t_new = best(args.repeat, lambda: chunks(logio, path, args.chunk_rows))
        print(f"  pyarrow floor       {t_floor:8.3f} s  {rows / t_floor / 1e6:7.1f} M rows/s")
        print(
            f"  LogChunks           {t_new:8.3f} s  {rows / t_new / 1e6:7.1f} M rows/s  {t_new / t_floor:5.2f}x floor"
        )
        if args.old != "none":
            old = old_reader(args.old, Path(tmp))
            t_old = best(args.repeat, lambda: chunks(old, path, args.chunk_rows))
            print(
                f"  LogChunks @{args.old:<8}{t_old:8.3f} s  {rows / t_old / 1e6:7.1f} M rows/s  "
                f"{t_old / t_floor:5.2f}x floor; now {t_old / t_new:.2f}x faster"
            )
            if not args.no_check:
                print(f"  old and new: {same(old, logio, path, args.chunk_rows)}")


if __name__ == "__main__":
    main()
