"""numba's on-disk cache keyed on every source of the package, not only each function's own file.

numba's ``cache=True`` checks the timestamp of the file that defines a function, not of the modules
whose compiled functions it calls and inlines. The filter kernel (:mod:`cvgnav.ekf_kernel`) is built from a
dozen modules: after an edit of, say, :mod:`cvgnav.ekf_efforts` (or an upgrade that changed only that
file), the cached kernel would keep running the old effort update. :func:`configure` therefore points
numba's cache at a directory named after a stamp of all the package's sources (their names, sizes and
modification times): any change of any source starts a fresh cache. It runs when :mod:`cvgnav` is
imported, before numba is, and leaves alone a cache directory the user chose (``NUMBA_CACHE_DIR``).
"""

from __future__ import annotations

import hashlib
import os
import sys
from pathlib import Path

__all__ = ["PACKAGE_DIR", "OWN_CHOICE", "source_stamp", "cache_directory", "configure"]

PACKAGE_DIR = Path(__file__).resolve().parent
"""The package's folder (its ``*.py`` files are stamped)."""
OWN_CHOICE = "CVGNAV_NUMBA_CACHE_DIR"
"""The environment variable that records the directory :func:`configure` chose (not the user's)."""


def source_stamp(folder: Path = PACKAGE_DIR) -> str:
    """A short digest of the names, sizes and modification times of ``folder``'s ``*.py`` files.

    Parameters
    ----------
    folder : Path
        The package's folder.

    Returns
    -------
    str
        12 hexadecimal digits; another whenever a source is added, removed or changed.
    """
    digest = hashlib.sha1()
    for path in sorted(folder.glob("*.py")):
        stat = path.stat()
        digest.update(f"{path.name}:{stat.st_size}:{stat.st_mtime_ns};".encode())
    return digest.hexdigest()[:12]


def cache_directory(folder: Path = PACKAGE_DIR, stamp: str | None = None) -> Path:
    """Where the compiled functions of these sources are cached.

    Parameters
    ----------
    folder : Path
        The package's folder.
    stamp : str, optional
        :func:`source_stamp` of it (computed when not given).

    Returns
    -------
    Path
        ``folder/__pycache__/numba-STAMP`` when the folder is writable (numba's own default place),
        else ``$XDG_CACHE_HOME/cvgnav/numba-STAMP`` (``~/.cache`` without it).
    """
    stamp = stamp or source_stamp(folder)
    if os.access(folder, os.W_OK):
        return folder / "__pycache__" / f"numba-{stamp}"
    base = Path(os.environ.get("XDG_CACHE_HOME") or Path.home() / ".cache")
    return base / "cvgnav" / f"numba-{stamp}"


def configure() -> str | None:
    """Point numba's cache at :func:`cache_directory` unless the user set ``NUMBA_CACHE_DIR``.

    Before numba is imported this sets the environment variable (numba reads it on import); after,
    ``numba.config.CACHE_DIR`` (read when a cached function is decorated, so before cvgnav's compiled
    modules are imported). A process started from here inherits the variable: :data:`OWN_CHOICE` marks
    it as this function's, so the child stamps the sources again (they may have changed since).

    Returns
    -------
    str or None
        The directory set; None when the user's choice was kept.
    """
    chosen = os.environ.get("NUMBA_CACHE_DIR")
    if chosen and chosen != os.environ.get(OWN_CHOICE):
        return None
    directory = str(cache_directory())
    os.environ["NUMBA_CACHE_DIR"] = os.environ[OWN_CHOICE] = directory
    config = getattr(sys.modules.get("numba"), "config", None)
    if config is not None:
        config.CACHE_DIR = directory
    return directory
