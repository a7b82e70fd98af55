"""Writing cvgnav's outputs (tables, JSON documents, simulated logs).

Outputs are written to a temporary file beside the target and renamed, so
a failure never leaves a half-written file, and an existing file is never
replaced unless ``force`` is given.
"""

from __future__ import annotations

import json
import os
import tempfile
from pathlib import Path

import numpy as np
import pandas as pd

from cvgnav.errors import InputError


def _kind(path: Path) -> str:
    from cvgnav.logio import _kind

    return _kind(path)


def check_writable(paths, *, force: bool = False) -> None:
    """Refuse (one line) if any target exists and ``force`` is not given, or its folder is missing."""
    for path in map(Path, paths):
        if path.exists() and not force:
            raise InputError(f"{path}: already exists; not overwritten (use --force to replace it)")
        if not path.parent.is_dir():
            raise InputError(f"{path}: folder {path.parent} does not exist")


def _ordinary_permissions(path) -> None:
    """Mkstemp makes a file private (0600); give it the permissions a plain open() would."""
    umask = os.umask(0)
    os.umask(umask)
    os.chmod(path, 0o666 & ~umask)


def _atomic_write(path: Path, write) -> None:
    """Write through a temporary file in the target's folder, then rename."""
    fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", suffix=".tmp", dir=path.parent)
    os.close(fd)
    try:
        write(Path(tmp))
        _ordinary_permissions(tmp)
        os.replace(tmp, path)
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise


class TableWriter:
    """Write a table chunk by chunk (CSV or Parquet by suffix), atomically.

    Use as a context manager: the rows go to a temporary file beside the
    target, which is renamed over it only when the ``with`` block ends
    without an error; on an error the temporary file is removed.
    """

    def __init__(self, path: str | Path, *, force: bool = False):
        self.path = Path(path)
        self.kind = _kind(self.path)
        self.force = force
        self._tmp = None
        self._parquet = None
        self._rows = 0

    def __enter__(self) -> "TableWriter":
        check_writable([self.path], force=self.force)
        fd, tmp = tempfile.mkstemp(prefix=f".{self.path.name}.", suffix=".tmp", dir=self.path.parent)
        os.close(fd)
        self._tmp = Path(tmp)
        return self

    def write(self, frame: pd.DataFrame) -> None:
        """Append rows (the first call fixes the columns)."""
        if self.kind == "csv":
            frame.to_csv(self._tmp, mode="w" if self._rows == 0 else "a", header=self._rows == 0, index=False)
        else:
            import pyarrow as pa
            import pyarrow.parquet as pq

            table = pa.Table.from_pandas(frame, preserve_index=False)
            if self._parquet is None:
                self._parquet = pq.ParquetWriter(self._tmp, table.schema)
            self._parquet.write_table(table)
        self._rows += len(frame)

    def __exit__(self, exc_type, exc, tb) -> bool:
        if self._parquet is not None:
            self._parquet.close()
        if exc_type is not None:
            self._tmp.unlink(missing_ok=True)
            return False
        _ordinary_permissions(self._tmp)
        os.replace(self._tmp, self.path)
        return False


WRITE_CHUNK_ROWS = 100_000
_DEFAULT_WRITE_CHUNK_ROWS = WRITE_CHUNK_ROWS


def _write_chunk_rows() -> int:
    """The chunk size in effect: this module's, unless an older caller set it on :mod:`cvgnav.logio`."""
    import sys

    legacy = getattr(sys.modules.get("cvgnav.logio"), "WRITE_CHUNK_ROWS", _DEFAULT_WRITE_CHUNK_ROWS)
    return legacy if legacy != _DEFAULT_WRITE_CHUNK_ROWS else WRITE_CHUNK_ROWS


def write_table(frame: pd.DataFrame, path: str | Path, *, force: bool = False, progress: bool = True) -> Path:
    """Write a table as CSV or Parquet (by suffix), atomically.

    Large tables go out in chunks of :data:`WRITE_CHUNK_ROWS` rows behind a
    progress bar (on a terminal): writing a long CSV takes longer than
    simulating it.
    """
    path = Path(path)
    _kind(path)
    rows = _write_chunk_rows()
    bar = None
    if progress and len(frame) > 5 * rows:
        from tqdm import tqdm

        bar = tqdm(
            total=len(frame), unit="row", unit_scale=True, desc=f"writing {path.name}", leave=False, disable=None
        )
    with TableWriter(path, force=force) as writer:
        for start in range(0, max(len(frame), 1), rows):
            writer.write(frame.iloc[start : start + rows])
            if bar is not None:
                bar.update(min(rows, len(frame) - start))
    if bar is not None:
        bar.close()
    return path


def write_json(data: dict, path: str | Path, *, force: bool = False) -> Path:
    """Write a JSON document atomically (NaN written as null)."""
    path = Path(path)
    check_writable([path], force=force)

    def clean(value):
        if isinstance(value, dict):
            return {k: clean(v) for k, v in value.items()}
        if isinstance(value, (list, tuple)):
            return [clean(v) for v in value]
        if isinstance(value, (np.floating, float)):
            return float(value) if np.isfinite(value) else None
        if isinstance(value, np.integer):
            return int(value)
        if isinstance(value, np.bool_):
            return bool(value)
        return value

    text = json.dumps(clean(data), indent=2, sort_keys=False) + "\n"
    _atomic_write(path, lambda p: p.write_text(text, encoding="utf-8"))
    return path


def write_log(result, path: str | Path, *, force: bool = False) -> list[Path]:
    """Write a simulated run: the log, its ``.sim.json`` and its truth file.

    Parameters
    ----------
    result : SimulationResult
        What :func:`cvgnav.simulate.simulate` returned.
    path : str or Path
        The log file (.csv or .parquet); the sidecars go beside it.
    force : bool
        Replace existing files.

    Returns
    -------
    list of Path
        The three files written.
    """
    path = Path(path)
    _kind(path)
    from cvgnav.logio import SIDECAR_FORMAT, sidecar_paths

    meta_path, truth_path = sidecar_paths(path)
    check_writable([path, meta_path, truth_path], force=force)
    meta = {
        "format": SIDECAR_FORMAT,
        "log": path.name,
        "gyro": result.params.to_dict(),
        "settings": result.settings,
    }
    write_table(result.to_frame(), path, force=force)
    write_table(result.truth_frame(), truth_path, force=force)
    write_json(meta, meta_path, force=force)
    return [path, meta_path, truth_path]
