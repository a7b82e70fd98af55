"""Writing cvgnav's outputs: output sets that are whole or absent (DESIGN 5, issue 10).

A run declares every file it will write (log, sidecars, table, summary, calibration, figures) up front as
one :class:`OutputSet`. In the ``with`` block each is written into a staging folder
``.cvgnav-tmp-<pid>-XXXXXXXX/`` in the target's own folder (same filesystem). Only when the block ends
without an exception are they moved in: the results in the order declared (table, summary, calibration; a
log after its sidecars, so that it never exists without them), then the figures. On any exception, Ctrl-C,
SIGTERM or SIGHUP the staging folder is removed and nothing is written.

- **Without force** a target is created, never replaced. It is checked up
  front (one line naming every existing target, before any work) and again
  when it is moved in, by a hard link that fails if the file appeared in the
  meantime; so of two concurrent runs with the same targets one writes its
  whole set and the other is refused. If a later file of the set fails to
  move in, those this run already moved in are taken out again.
- **With force** files are replaced (``os.replace``); if a later file fails,
  the earlier ones are put back as they were.
- **Guards compare files, not strings**: a target that is an input of the
  run (``protect``: the log, whose sidecars are added, profile tables,
  calibrations read) is refused even with force, through any spelling,
  symlink or hard link; so are two targets naming one file and a target that
  is a folder. A dangling symlink counts as an existing file. A missing
  target folder is refused unless ``create_folders`` (then the folders made
  are removed again if the set is not written).
- **A failed write** (disk full, no permission, read-only filesystem, out of
  memory) is one :class:`OutputError` line naming the target.

SIGKILL (``kill -9``, the out-of-memory killer) and power loss cannot be caught: they leave a hidden
``.cvgnav-tmp-<pid>-*`` folder, which the next set writing into that folder removes (:mod:`cvgnav.staging`).
Staged files are not synced to disk before they move in.
"""

from __future__ import annotations

import contextlib
import json
import os
import shutil
import sys
import tempfile
from collections.abc import Callable, Iterable, Iterator, Mapping
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np

from cvgnav.errors import CvgnavError
from cvgnav.staging import (
    STAGING_PREFIX,
    WRITE_ERRNOS,
    Target,
    check_targets,
    create_exclusive,
    folder_locks,
    install_handlers,
    lock_staging,
    ordinary_permissions,
    remove_stale,
    restore_handlers,
    signals_held,
    write_failure,
)
from cvgnav.staging import Interrupted as Interrupted
from cvgnav.staging import OutputError as OutputError
from cvgnav.staging import ordinary_permissions as _ordinary_permissions  # noqa: F401 (logio re-exports it)
from cvgnav.staging import remove_stale_staging as remove_stale_staging
from cvgnav.tables import TableSink, arrow_table

if TYPE_CHECKING:  # pragma: no cover
    import pandas as pd
    import pyarrow as pa

    from cvgnav.simulate import SimulationResult

_PREVIOUS_PREFIX = ".cvgnav-previous-"
WRITE_CHUNK_ROWS = 100_000
_DEFAULT_WRITE_CHUNK_ROWS = WRITE_CHUNK_ROWS


def check_writable(paths: Iterable[str | Path], *, force: bool = False, protect: Iterable[str | Path] = ()) -> None:
    """Refuse, in one line, targets that cannot be written (the up-front checks of :class:`OutputSet`).

    Parameters
    ----------
    paths : iterable of str or Path
        The files a run will write.
    force : bool
        Existing files may be replaced.
    protect : iterable of str or Path
        The run's inputs (a log's sidecars are added), never to be written over.

    Raises
    ------
    InputError
        A target exists (without ``force``; a dangling symlink counts), is a
        folder, is an input, is named twice, or its folder is missing or
        not writable.
    """
    check_targets(paths, force=force, protect=protect)


# --- the output set ------------------------------------------------------------------

_STAGED: dict[str, tuple["OutputSet", Target]] = {}


class OutputSet:
    """The files of one run, written whole or not at all (see the module notes).

    Parameters
    ----------
    results : iterable of str or Path
        The result files, moved in in this order (data table, summary,
        calibration; for a log: :func:`log_outputs`).
    figures : iterable of str or Path
        Figures, moved in after every result.
    force : bool
        Replace existing files (never inputs, never folders).
    protect : iterable of str or Path
        The run's inputs: the log (its sidecars are added), profile tables,
        calibrations read.
    create_folders : bool
        Make missing target folders (removed again if the set is not written)
        instead of refusing.

    Raises
    ------
    InputError
        At construction, before any work: the refusals of :func:`check_writable`.

    Examples
    --------
    >>> with OutputSet([out, summary], figures=pngs, protect=[log]) as outputs:  # doctest: +SKIP
    ...     write_table(frame, out, into=outputs)
    ...     write_json(doc, summary, into=outputs)
    ...     fig.savefig(outputs.path(pngs[0]))
    """

    def __init__(
        self,
        results: Iterable[str | Path],
        *,
        figures: Iterable[str | Path] = (),
        force: bool = False,
        protect: Iterable[str | Path] = (),
        create_folders: bool = False,
    ):
        self.force = bool(force)
        declared = [*map(Path, results), *map(Path, figures)]
        self._targets, self._folders = check_targets(
            declared, force=self.force, protect=protect, create_folders=create_folders
        )
        self._staging: dict[Path, Path] = {}
        self._locks: list[int] = []
        self._made: list[Path] = []
        self._handlers = False
        self._state = "new"
        self.written: list[Path] = []

    @property
    def targets(self) -> tuple[Path, ...]:
        """The declared files as given, in the order they move in."""
        return tuple(t.given for t in self._targets)

    def _target(self, path: str | Path) -> Target:
        path = Path(path)
        location = path.parent.resolve() / path.name
        for target in self._targets:
            if target.location == location:
                return target
        raise ValueError(f"{path}: not a target of this output set ({', '.join(map(str, self.targets))})")

    def path(self, target: str | Path) -> Path:
        """Where to write ``target`` inside the ``with`` block (its staging file).

        Parameters
        ----------
        target : str or Path
            One of the declared files, in any spelling.

        Returns
        -------
        Path
            A file in the staging folder, with the target's name.
        """
        found = self._target(target)
        if self._state != "open":
            raise RuntimeError("OutputSet.path is for use inside the with block")
        return self._staged_path(found)

    def _staged_path(self, target: Target) -> Path:
        return self._staging[target.location.parent] / target.location.name

    def folder(self, folder: str | Path) -> Path:
        """The staging folder for the targets in ``folder`` (for writers that take a folder).

        Parameters
        ----------
        folder : str or Path
            The folder of some declared targets.

        Returns
        -------
        Path
            The staging folder; a file ``name`` written there becomes ``folder / name``.
        """
        if self._state != "open":
            raise RuntimeError("OutputSet.folder is for use inside the with block")
        try:
            return self._staging[Path(folder).resolve()]
        except KeyError:
            raise ValueError(f"{folder}: no target of this output set is in it") from None

    def __enter__(self) -> "OutputSet":
        if self._state != "new":
            raise RuntimeError("an OutputSet is entered once")
        self._state = "open"
        try:
            with signals_held():
                self._open()
        except BaseException as exc:
            with signals_held():
                self._close()
            if isinstance(exc, (OSError, MemoryError)) and not isinstance(exc, CvgnavError):
                raise write_failure(self._targets[0].given, exc) from None
            raise
        return self

    def _open(self) -> None:
        for folder in self._folders:
            os.mkdir(folder)
            self._made.append(folder)
        folders = list(dict.fromkeys(t.location.parent for t in self._targets))
        with folder_locks(folders):  # no stale-folder sweep between a mkdtemp and its lock
            for folder in folders:
                remove_stale(folder)
                staging = Path(tempfile.mkdtemp(prefix=f"{STAGING_PREFIX}{os.getpid()}-", dir=folder))
                self._staging[folder] = staging
                self._locks.append(lock_staging(staging))
        for target in self._targets:
            _STAGED[str(self._staged_path(target))] = (self, target)
        self._handlers = install_handlers()

    def __exit__(self, exc_type, exc, tb) -> bool:
        with signals_held():
            try:
                if exc_type is None:
                    self._commit()
            finally:
                self._close()
        everything = ", ".join(map(str, self.targets))
        if isinstance(exc, MemoryError):
            raise write_failure(everything, exc) from None
        if isinstance(exc, OSError) and not isinstance(exc, CvgnavError):
            target = self._staged_target(exc.filename) or self._staged_target(exc.filename2)
            if target is not None or exc.errno in WRITE_ERRNOS:
                raise write_failure(target or everything, exc) from None
        return False

    def _staged_target(self, filename) -> Path | None:
        """The target whose staging file ``filename`` is (or is inside), if any."""
        if not filename or not isinstance(filename, (str, os.PathLike)):
            return None
        path = Path(os.path.abspath(filename))
        for staging in self._staging.values():
            if staging in path.parents:
                hit = _STAGED.get(str(staging / path.relative_to(staging).parts[0]))
                return hit[1].given if hit is not None else None
        return None

    def _commit(self) -> None:
        staged = [(target, self._staged_path(target)) for target in self._targets]
        for target, path in staged:
            if not path.is_file():
                raise RuntimeError(f"{target.given}: declared as an output but never written")
            ordinary_permissions(path)
        done = []
        with folder_locks(self._staging):
            try:
                for target, path in staged:
                    done.append(self._move_in(target, path))
            except BaseException as exc:
                self._roll_back(done)
                failed = staged[len(done)][0].given
                if isinstance(exc, FileExistsError):
                    raise OutputError(
                        f"{failed}: already exists (written by another run meanwhile); nothing of this run was written"
                    ) from None
                if isinstance(exc, (OSError, MemoryError)):
                    raise write_failure(failed, exc) from None
                raise
        self.written = [target.given for target in self._targets]

    def _move_in(self, target: Target, staged: Path) -> tuple[Target, tuple[int, int], Path | None]:
        """Move one file in; returns what undoing it needs (its identity, the file it replaced)."""
        previous = None
        if self.force:
            if os.path.lexists(target.location):
                previous = staged.with_name(_PREVIOUS_PREFIX + staged.name)
                try:
                    os.link(target.location, previous, follow_symlinks=False)
                except OSError:
                    previous = None  # no hard links here: an undo removes the new file only
            os.replace(staged, target.location)
        else:
            create_exclusive(staged, target.location)
        info = os.lstat(target.location)
        return target, (info.st_dev, info.st_ino), previous

    @staticmethod
    def _roll_back(done) -> None:
        """Take out what this set moved in (only files still ours), putting back the ones it replaced."""
        for target, identity, previous in reversed(done):
            with contextlib.suppress(OSError):
                info = os.lstat(target.location)
                if (info.st_dev, info.st_ino) != identity:
                    continue  # not ours any more
                if previous is not None:
                    os.replace(previous, target.location)
                else:
                    os.unlink(target.location)

    def _close(self) -> None:
        for key in [key for key, (owner, _target) in _STAGED.items() if owner is self]:
            del _STAGED[key]
        for staging in self._staging.values():
            shutil.rmtree(staging, ignore_errors=True)
        for fd in self._locks:
            os.close(fd)
        self._locks.clear()
        if not self.written:
            for folder in reversed(self._made):
                with contextlib.suppress(OSError):
                    os.rmdir(folder)
        if self._handlers:
            self._handlers = False
            restore_handlers()
        self._state = "closed"


# --- the single-file helpers ------------------------------------------------------------


def _kind(path: Path) -> str:
    from cvgnav.logio import _kind

    return _kind(path)


def _into(path: Path, into: OutputSet | None) -> tuple[Path, OutputSet | None]:
    """The target and its set: ``into``'s, or the open set ``path`` is a staging file of."""
    hit = _STAGED.get(os.path.abspath(path)) if into is None else None
    if hit is not None:
        return hit[1].given, hit[0]
    return path, into


@contextlib.contextmanager
def _destination(path: str | Path, *, force: bool, into: OutputSet | None) -> Iterator[Path]:
    """Where to write ``path``: its staging file in an open set, else in a set of its own."""
    target, into = _into(Path(path), into)
    if into is None:
        with OutputSet([target], force=force) as outputs, _destination(target, force=force, into=outputs) as staged:
            yield staged
        return
    staged = into.path(target)
    try:
        yield staged
    except BaseException as exc:
        staged.unlink(missing_ok=True)  # never a partial file moved in later
        if isinstance(exc, (OSError, MemoryError)) and not isinstance(exc, CvgnavError):
            raise write_failure(target, exc) from None
        raise


def _atomic_write(path: str | Path, write: Callable[[Path], object], *, force: bool = True, into=None) -> None:
    """Write ``path`` through ``write(staging_path)``, whole or not at all (replaces, as before, by default)."""
    with _destination(path, force=force, into=into) as staged:
        write(staged)


class TableWriter:
    """Write a table chunk by chunk with pyarrow (CSV or Parquet by suffix), whole or not at all.

    Use as a context manager: the rows go to a staging file that becomes the
    target only when the ``with`` block ends without an error (or, with
    ``into``, when that set is written). Each chunk is encoded and written
    before the next (:mod:`cvgnav.tables`: the formats, floats exact).

    Parameters
    ----------
    path : str or Path
        The target (.csv, .parquet or .pq).
    force : bool
        Replace an existing file (ignored with ``into``: the set decides).
    into : OutputSet, optional
        The output set ``path`` belongs to.
    """

    def __init__(self, path: str | Path, *, force: bool = False, into: OutputSet | None = None):
        self.path = Path(path)
        self.kind = _kind(self.path)
        self.force = force
        self.into = into
        self._sink = None
        self._rows = 0

    def __enter__(self) -> "TableWriter":
        stack = contextlib.ExitStack()
        self._tmp = stack.enter_context(_destination(self.path, force=self.force, into=self.into))
        stack.callback(self._close)
        self._stack = stack  # closes the writer, then moves the file in (or removes it)
        try:
            open(self._tmp, "wb").close()
        except BaseException:
            if not stack.__exit__(*sys.exc_info()):
                raise
        return self

    @property
    def staging_folder(self) -> Path:
        """The staging file's folder (in the ``with`` block): for temporary files, removed with it."""
        return self._tmp.parent

    def _close(self) -> None:
        sink, self._sink = self._sink, None
        if sink is not None:
            sink.close()

    def write(self, rows: pd.DataFrame | pa.Table | Mapping[str, np.ndarray]) -> None:
        """Append rows (the first call fixes the columns and their types).

        Parameters
        ----------
        rows : pandas.DataFrame, pyarrow.Table or mapping of str to ndarray
            The next rows; a mapping gives the columns in order, each of
            shape (N,) (NaN is written as a missing value, as from a frame).
        """
        table = arrow_table(rows, None if self._sink is None else self._sink.schema)
        if self._sink is None:
            if self._tmp.is_file() and not self._tmp.stat().st_size:  # our placeholder: truncated, ext4 would
                self._tmp.unlink()  # write the whole file out at close (auto_da_alloc: 1.2 s on 24 h)
            self._sink = TableSink(self._tmp, self.kind, table.schema)
        self._sink.write(table)
        self._rows += table.num_rows

    def __exit__(self, exc_type, exc, tb) -> bool:
        return bool(self._stack.__exit__(exc_type, exc, tb))


def _write_chunk_rows() -> int:
    """The chunk size in effect: this module's, unless an older caller set it on :mod:`cvgnav.logio`."""
    legacy = getattr(sys.modules.get("cvgnav.logio"), "WRITE_CHUNK_ROWS", _DEFAULT_WRITE_CHUNK_ROWS)
    return legacy if legacy != _DEFAULT_WRITE_CHUNK_ROWS else WRITE_CHUNK_ROWS


def write_table(
    frame: pd.DataFrame, path: str | Path, *, force: bool = False, progress: bool = True, into: OutputSet | None = None
) -> Path:
    """Write a table as CSV or Parquet (by suffix) through :class:`TableWriter`, whole or not at all.

    Large tables go out in chunks of :data:`WRITE_CHUNK_ROWS` rows behind a
    progress bar (on a terminal).

    Parameters
    ----------
    frame : pandas.DataFrame
        The table.
    path : str or Path
        The target (.csv, .parquet or .pq), or a staging path from :meth:`OutputSet.path`.
    force : bool
        Replace an existing file (ignored with ``into``).
    progress : bool
        Show a progress bar for large tables.
    into : OutputSet, optional
        The output set ``path`` belongs to.

    Returns
    -------
    Path
        ``path``.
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
    table = arrow_table(frame)  # one conversion (float columns are not copied), then zero-copy slices
    try:
        with TableWriter(path, force=force, into=into) as writer:
            for start in range(0, max(len(frame), 1), rows):
                writer.write(table.slice(start, rows))
                if bar is not None:
                    bar.update(min(rows, len(frame) - start))
    finally:
        if bar is not None:
            bar.close()
    return path


def _json_clean(value):
    if isinstance(value, dict):
        return {k: _json_clean(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [_json_clean(v) for v in value]
    if isinstance(value, (np.floating, float)):
        return float(value) if np.isfinite(value) else None
    return value.item() if isinstance(value, (np.integer, np.bool_)) else value


def write_json(data: dict, path: str | Path, *, force: bool = False, into: OutputSet | None = None) -> Path:
    """Write a JSON document (NaN written as null), whole or not at all.

    Parameters
    ----------
    data : dict
        The document (numpy scalars allowed).
    path : str or Path
        The target, or a staging path from :meth:`OutputSet.path`.
    force : bool
        Replace an existing file (ignored with ``into``).
    into : OutputSet, optional
        The output set ``path`` belongs to.

    Returns
    -------
    Path
        ``path``.
    """
    path = Path(path)
    text = json.dumps(_json_clean(data), indent=2, sort_keys=False) + "\n"
    _atomic_write(path, lambda p: p.write_text(text, encoding="utf-8"), force=force, into=into)
    return path


def log_outputs(path: str | Path) -> list[Path]:
    """The files of a simulated log, in the order to declare them: sidecars first, the log last.

    Parameters
    ----------
    path : str or Path
        The log (.csv or .parquet).

    Returns
    -------
    list of Path
        ``[LOG.sim.json, LOG.truth.<suffix>, LOG]``: so a log never exists without its sidecars.
    """
    from cvgnav.logio import sidecar_paths

    path = Path(path)
    return [*sidecar_paths(path), path]


def write_log(
    result: SimulationResult,
    path: str | Path,
    *,
    force: bool = False,
    into: OutputSet | None = None,
    protect: Iterable[str | Path] = (),
) -> list[Path]:
    """Write a simulated run as one output set: the log, its ``.sim.json`` and its truth file.

    Parameters
    ----------
    result : SimulationResult
        What :func:`cvgnav.simulate.simulate` returned.
    path : str or Path
        The log file (.csv or .parquet); the sidecars go beside it.
    force : bool
        Replace existing files (ignored with ``into``).
    into : OutputSet, optional
        A set that declares the three files (:func:`log_outputs`); else the
        three are a set of their own.
    protect : iterable of str or Path
        Inputs never to be written over (a profile table read).

    Returns
    -------
    list of Path
        The log, its ``.sim.json`` and its truth file.
    """
    from cvgnav.logio import SIDECAR_FORMAT, sidecar_paths

    path, into = _into(Path(path), into)
    _kind(path)
    meta_path, truth_path = sidecar_paths(path)
    meta = {"format": SIDECAR_FORMAT, "log": path.name, "gyro": result.params.to_dict(), "settings": result.settings}
    with contextlib.ExitStack() as stack:
        if into is None:
            into = stack.enter_context(OutputSet(log_outputs(path), force=force, protect=protect))
        write_table(result.to_frame(), path, into=into)
        write_table(result.truth_frame(), truth_path, into=into)
        write_json(meta, meta_path, into=into)
    return [path, meta_path, truth_path]
