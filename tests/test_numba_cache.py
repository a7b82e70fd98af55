"""numba's cache keyed on every source of the package (cvgnav.numba_cache)."""

import os
import subprocess
import sys

from cvgnav import numba_cache


def _package(tmp_path):
    folder = tmp_path / "pkg"
    folder.mkdir()
    (folder / "a.py").write_text("x = 1\n")
    (folder / "b.py").write_text("y = 2\n")
    return folder


def test_the_stamp_changes_with_any_source(tmp_path):
    folder = _package(tmp_path)
    first = numba_cache.source_stamp(folder)
    assert numba_cache.source_stamp(folder) == first and len(first) == 12
    stat = (folder / "b.py").stat()
    os.utime(folder / "b.py", ns=(stat.st_atime_ns, stat.st_mtime_ns + 10**9))  # an edit of a callee's module
    second = numba_cache.source_stamp(folder)
    assert second != first
    (folder / "c.py").write_text("")  # a new module
    third = numba_cache.source_stamp(folder)
    assert third not in (first, second)
    (folder / "notes.txt").write_text("not a source")
    assert numba_cache.source_stamp(folder) == third


def test_the_directory_is_in_the_package_or_the_users_cache(tmp_path, monkeypatch):
    folder = _package(tmp_path)
    stamp = numba_cache.source_stamp(folder)
    assert numba_cache.cache_directory(folder) == folder / "__pycache__" / f"numba-{stamp}"
    monkeypatch.setattr(numba_cache.os, "access", lambda path, mode: False)  # an installed, read-only package
    monkeypatch.setenv("XDG_CACHE_HOME", str(tmp_path / "cache"))
    assert numba_cache.cache_directory(folder) == tmp_path / "cache" / "cvgnav" / f"numba-{stamp}"


def _cache_dir_after_import(env):
    code = "import os, cvgnav, numba; print(os.environ['NUMBA_CACHE_DIR']); print(numba.config.CACHE_DIR)"
    out = subprocess.run([sys.executable, "-c", code], env=env, capture_output=True, text=True, check=True)
    return out.stdout.split()


def test_importing_cvgnav_sets_numbas_cache_unless_the_user_did(tmp_path):
    env = {k: v for k, v in os.environ.items() if k not in ("NUMBA_CACHE_DIR", numba_cache.OWN_CHOICE)}
    expected = str(numba_cache.cache_directory())
    assert _cache_dir_after_import(env) == [expected, expected]
    # inherited from a parent cvgnav whose sources were stamped before an edit: stamped again, not kept
    stale = str(tmp_path / "numba-stale")
    inherited = {**env, "NUMBA_CACHE_DIR": stale, numba_cache.OWN_CHOICE: stale}
    assert _cache_dir_after_import(inherited) == [expected, expected]
    mine = str(tmp_path / "mine")
    assert _cache_dir_after_import({**env, "NUMBA_CACHE_DIR": mine}) == [mine, mine]
