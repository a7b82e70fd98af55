"""Staging folders and the checks before writing, for :mod:`cvgnav.outputs`.

- the up-front guards on targets (:func:`check_targets`): files compared,
  not strings;
- the locks: an open output set holds an exclusive ``flock`` on its staging
  folder for as long as it is open, so a staging folder nobody holds was
  left by a killed run and may go (:func:`remove_stale_staging`); moving files
  in, making and sweeping staging folders hold a lock on the target folder,
  so concurrent runs take turns;
- the signals: while a set is open SIGTERM and SIGHUP raise
  :class:`Interrupted` (only where they would have killed the process, and
  only in the main thread), and Ctrl-C, SIGTERM and SIGHUP are held while
  files move in or are cleaned up (:func:`signals_held`).
"""

from __future__ import annotations

import contextlib
import errno
import os
import shutil
import signal
import threading
from collections.abc import Iterable, Iterator
from dataclasses import dataclass
from pathlib import Path

from cvgnav.errors import InputError

try:
    import fcntl
except ImportError:  # pragma: no cover - not POSIX
    fcntl = None

STAGING_PREFIX = ".cvgnav-tmp-"
_CAUGHT = tuple(getattr(signal, name) for name in ("SIGTERM", "SIGHUP") if hasattr(signal, name))
_HELD = (signal.SIGINT, *_CAUGHT)
# errors that can only come from writing, whatever file they name
WRITE_ERRNOS = {errno.ENOSPC, errno.EDQUOT, errno.EFBIG, errno.EROFS}
# link() errors that mean "this filesystem has no hard links", not "you may not"
_NO_HARD_LINKS = {errno.EPERM, errno.EXDEV, errno.EMLINK, errno.ENOSYS, errno.EOPNOTSUPP, errno.ENOTSUP}


class OutputError(InputError):
    """A file of an output set could not be written: one line naming it; nothing of the set is left."""


def write_failure(target: str | Path, exc: BaseException) -> OutputError:
    """The one-line error for a failed write (disk full, no permission, read-only, out of memory).

    Parameters
    ----------
    target : str or Path
        The output (or outputs) that could not be written.
    exc : BaseException
        The OSError or MemoryError.

    Returns
    -------
    OutputError
    """
    if isinstance(exc, MemoryError):
        return OutputError(f"{target}: out of memory while writing it; nothing was written")
    reason = os.strerror(exc.errno) if getattr(exc, "errno", None) else (str(exc) or type(exc).__name__)
    return OutputError(f"{target}: cannot write: {reason}; nothing was written")


class Interrupted(KeyboardInterrupt):
    """SIGTERM or SIGHUP arrived while an output set was open.

    A :class:`KeyboardInterrupt`, like Ctrl-C, so that no ``except
    Exception`` on the way swallows it or turns it into an input error.

    Parameters
    ----------
    signum : int
        The signal received (``signum`` attribute); a command line exits with
        status ``128 + signum``.
    """

    def __init__(self, signum: int):
        self.signum = int(signum)
        super().__init__(f"interrupted by {signal.Signals(self.signum).name}")

    def __reduce__(self):
        return type(self), (self.signum,)


# --- signals -------------------------------------------------------------------

_open_sets = 0
_previous_handlers: dict[int, object] = {}


def _main_thread() -> bool:
    return threading.current_thread() is threading.main_thread()


def _raise_interrupted(signum, frame):
    raise Interrupted(signum)


def install_handlers() -> bool:
    """Make SIGTERM and SIGHUP raise :class:`Interrupted` while an output set is open.

    Only where they would have killed the process (a default handler: nohup's
    SIG_IGN and other handlers are left alone), and only in the main thread.
    Calls nest; each one that returns True is undone by :func:`restore_handlers`.

    Returns
    -------
    bool
        Whether this call counts (False outside the main thread).
    """
    global _open_sets
    if not _main_thread():
        return False
    if _open_sets == 0:
        for signum in _CAUGHT:
            if signal.getsignal(signum) is signal.SIG_DFL:  # leave nohup's SIG_IGN and others' handlers alone
                _previous_handlers[signum] = signal.signal(signum, _raise_interrupted)
    _open_sets += 1
    return True


def restore_handlers() -> None:
    """Undo one :func:`install_handlers`; the last one puts the previous handlers back."""
    global _open_sets
    _open_sets -= 1
    if _open_sets == 0:
        for signum, previous in _previous_handlers.items():
            if signal.getsignal(signum) is _raise_interrupted:
                signal.signal(signum, previous)
        _previous_handlers.clear()


@contextlib.contextmanager
def signals_held() -> Iterator[None]:
    """Hold Ctrl-C, SIGTERM and SIGHUP in the block (files moving in, cleaning up); they arrive after it.

    Yields
    ------
    None
    """
    if not (_main_thread() and hasattr(signal, "pthread_sigmask")):
        yield
        return
    previous = signal.pthread_sigmask(signal.SIG_BLOCK, _HELD)
    try:
        yield
    finally:
        signal.pthread_sigmask(signal.SIG_SETMASK, previous)


# --- locks and stale staging folders ---------------------------------------------


@contextlib.contextmanager
def folder_locks(folders: Iterable[Path]) -> Iterator[None]:
    """Hold exclusive locks on folders in the block (taken in sorted order, so two runs cannot deadlock).

    Parameters
    ----------
    folders : iterable of Path
        Existing folders (resolved).

    Yields
    ------
    None
    """
    fds = []
    try:
        for folder in sorted(set(folders)):
            fd = os.open(folder, os.O_RDONLY)
            fds.append(fd)
            if fcntl is not None:
                with contextlib.suppress(OSError):  # a filesystem without locks: the links still decide
                    fcntl.flock(fd, fcntl.LOCK_EX)
        yield
    finally:
        for fd in fds:
            os.close(fd)


def _held_by_someone(path: str, pid: int) -> bool:
    """Whether a staging folder's owner is alive: it holds the folder's lock (else: its PID runs)."""
    if fcntl is None:  # pragma: no cover - not POSIX
        try:
            os.kill(pid, 0)
        except ProcessLookupError:
            return False
        except OSError:
            return True
        return True
    try:
        fd = os.open(path, os.O_RDONLY)
    except OSError:
        return True
    try:
        fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
    except OSError:
        return True
    finally:
        os.close(fd)
    return False


def lock_staging(folder: Path) -> int:
    """Hold a staging folder's lock for as long as the returned descriptor is open.

    Parameters
    ----------
    folder : Path
        A staging folder just made (under :func:`folder_locks` of its parent).

    Returns
    -------
    int
        The open descriptor; close it after removing the folder.
    """
    fd = os.open(folder, os.O_RDONLY)
    if fcntl is not None:
        with contextlib.suppress(OSError):
            fcntl.flock(fd, fcntl.LOCK_EX)
    return fd


def remove_stale(folder: Path) -> list[Path]:
    """:func:`remove_stale_staging`, for a caller that already holds the folder's lock.

    Parameters
    ----------
    folder : Path
        A folder that outputs are written into.

    Returns
    -------
    list of Path
        The staging folders removed.
    """
    removed = []
    try:
        entries = list(os.scandir(folder))
    except OSError:
        return removed
    for entry in entries:
        if not entry.name.startswith(STAGING_PREFIX) or not entry.is_dir(follow_symlinks=False):
            continue
        pid = entry.name[len(STAGING_PREFIX) :].split("-", 1)[0]
        if _held_by_someone(entry.path, int(pid) if pid.isdigit() else -1):
            continue
        shutil.rmtree(entry.path, ignore_errors=True)
        if not os.path.lexists(entry.path):
            removed.append(Path(entry.path))
    return removed


def remove_stale_staging(folder: str | Path) -> list[Path]:
    """Remove the staging folders left in ``folder`` by runs that were killed (SIGKILL, power loss).

    Every :class:`~cvgnav.outputs.OutputSet` does this for its target folders when it opens.

    Parameters
    ----------
    folder : str or Path
        A folder that outputs are written into.

    Returns
    -------
    list of Path
        The staging folders removed; those of live runs are kept.
    """
    folder = Path(folder)
    with folder_locks([folder]):
        return remove_stale(folder)


# --- moving files in


def ordinary_permissions(path: str | Path) -> None:
    """Give a file the permissions a plain open() would (mkstemp makes it private, 0600).

    Parameters
    ----------
    path : str or Path
        The file.
    """
    umask = os.umask(0)
    os.umask(umask)
    os.chmod(path, 0o666 & ~umask)


def create_exclusive(staged: Path, target: Path) -> None:
    """Create ``target`` with the staged content, never replacing a file.

    A hard link, which fails if ``target`` exists, even as a dangling
    symlink; on a filesystem without hard links, an exclusive create and a
    copy (then a reader may see the file while it is being copied).

    Parameters
    ----------
    staged : Path
        The staged file (left in place).
    target : Path
        Where it goes, in the same folder's filesystem.

    Raises
    ------
    FileExistsError
        ``target`` exists: another run made it meanwhile.
    """
    try:
        os.link(staged, target)
        return
    except FileExistsError:
        raise
    except OSError as exc:
        if exc.errno not in _NO_HARD_LINKS:
            raise
    fd = os.open(target, os.O_WRONLY | os.O_CREAT | os.O_EXCL, 0o666)
    try:
        with os.fdopen(fd, "wb") as out, open(staged, "rb") as source:
            shutil.copyfileobj(source, out, 1 << 20)
    except BaseException:
        os.unlink(target)
        raise


# --- targets and their guards ------------------------------------------------------


@dataclass(frozen=True)
class Target:
    """One output file.

    Attributes
    ----------
    given : Path
        As the caller spelled it (named in messages).
    location : Path
        Resolved folder / name: where the file goes (a symlink there is replaced, not followed).
    real : Path
        Fully resolved, through a symlink at the target.
    """

    given: Path  # as the caller spelled it, for messages
    location: Path  # resolved folder / name: a symlink here is replaced, not followed
    real: Path  # fully resolved, through a symlink at the target

    @classmethod
    def of(cls, path: Path) -> "Target":
        """The target ``path``.

        Parameters
        ----------
        path : Path
            An output file, in any spelling.
        """
        return cls(path, path.parent.resolve() / path.name, path.resolve())

    def same_file(self, other: Path) -> bool:
        """Whether ``other`` names this file: same place, same file through symlinks, or a hard link.

        Parameters
        ----------
        other : Path
            Another file, in any spelling.
        """
        if self.location == other.parent.resolve() / other.name or self.real == other.resolve():
            return True
        try:
            return os.path.samefile(self.given, other)  # hard links, bind mounts
        except OSError:
            return False


def _protected(paths: Iterable[str | Path]) -> list[Path]:
    """The files to protect: those given, and the sidecars of any log among them."""
    from cvgnav.logio import CSV_SUFFIXES, PARQUET_SUFFIXES, sidecar_paths

    out = []
    for path in map(Path, paths):
        out.append(path)
        if path.suffix.lower() in CSV_SUFFIXES + PARQUET_SUFFIXES:
            out.extend(sidecar_paths(path))
    return out


def _missing_folders(path: Path) -> list[Path]:
    """The folders to make for ``path``, outermost first; refuses a file on the way."""
    missing, folder = [], path.parent
    while not folder.is_dir():
        if os.path.lexists(folder):
            raise InputError(f"{path}: {folder} is not a folder")
        missing.append(folder)
        folder = folder.parent
    if not os.access(folder, os.W_OK | os.X_OK):
        raise InputError(f"{path}: folder {folder} is not writable")
    return missing[::-1]


def check_targets(
    paths: Iterable[str | Path], *, force: bool, protect: Iterable[str | Path] = (), create_folders: bool = False
) -> tuple[list[Target], list[Path]]:
    """The up-front refusals, one line each.

    Parameters
    ----------
    paths : iterable of str or Path
        The files a run will write.
    force : bool
        Existing files may be replaced.
    protect : iterable of str or Path
        The run's inputs (a log's sidecars are added), never written over.
    create_folders : bool
        Missing folders are to be made rather than refused.

    Returns
    -------
    targets : list of Target
        In the order given.
    folders : list of Path
        The folders to make, outermost first.

    Raises
    ------
    InputError
        A target exists (without ``force``; a dangling symlink counts), is a
        folder, is an input, is named twice, or its folder is missing (without
        ``create_folders``), not a folder or not writable.
    """
    targets, folders = [], []
    paths, protect = [Path(p) for p in paths], [Path(p) for p in protect]
    # the inputs as given first, their sidecars after: the message names the file the user gave
    protected = protect + [p for p in _protected(protect) if p not in protect]
    for path in paths:
        for source in protect:
            if os.path.lexists(source) and Target.of(path).same_file(source):
                same = "" if str(source) == str(path) else f" ({source})"
                raise InputError(
                    f"{path}: is an input of this run{same}; an input is never overwritten, even with --force"
                )
    for path in paths:
        if os.path.isdir(path):
            raise InputError(f"{path}: is a folder; an output must be a file (not replaced, even with --force)")
        missing = _missing_folders(path)
        if missing and not create_folders:
            raise InputError(f"{path}: folder {path.parent} does not exist")
        folders += [f for f in missing if f not in folders]
        target = Target.of(path)
        for source in protected:
            if target.same_file(source):
                same = "" if str(source) == str(path) else f" ({source})"
                raise InputError(
                    f"{path}: is an input of this run{same}; an input is never overwritten, even with --force"
                )
        for other in targets:
            if target.same_file(other.given):
                raise InputError(f"{other.given} and {path}: one file named twice as an output")
        targets.append(target)
    existing = [t.given for t in targets if os.path.lexists(t.given)]
    if existing and not force:
        also = f", and so do {', '.join(map(str, existing[1:]))}" if len(existing) > 1 else ""
        them = "them" if len(existing) > 1 else "it"
        raise InputError(f"{existing[0]}: already exists{also}; not overwritten (use --force to replace {them})")
    return targets, folders
