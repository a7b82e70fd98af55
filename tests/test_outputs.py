"""Output sets: whole or absent, guards on files not strings, signals, races and full disks (issue 10)."""

import errno
import json
import os
import signal
import subprocess
import sys
import textwrap
import threading
from pathlib import Path

import numpy as np
import pandas as pd
import pytest

import cvgnav.outputs as outputs
from cvgnav.errors import InputError
from cvgnav.logio import read_log, sidecar_paths
from cvgnav.outputs import (
    STAGING_PREFIX,
    Interrupted,
    OutputError,
    OutputSet,
    TableWriter,
    check_writable,
    log_outputs,
    remove_stale_staging,
    write_json,
    write_log,
    write_table,
)
from cvgnav.params import SEED_GYRO
from cvgnav.profiles import RateSteps, ReferenceSegments
from cvgnav.simulate import simulate
from cvgnav.units import DEG

FRAME = pd.DataFrame({"time_s": [0.0, 1.0, 2.0], "gyro_angle_deg": [0.0, 0.5, 1.0]})


@pytest.fixture
def sim(rng):
    return simulate(
        SEED_GYRO,
        RateSteps((60 * DEG, -90 * DEG), 2.0),
        duration=4.0,
        sample_rate=100.0,
        reference=ReferenceSegments.parse("0-1,3-4"),
        rng=rng,
        seed=7,
    )


def names(folder):
    return sorted(p.name for p in Path(folder).iterdir())


def child(code, *args, **kwargs):
    """Start a python child running ``code`` (stdout and stderr piped, text)."""
    return subprocess.Popen(
        [sys.executable, "-c", textwrap.dedent(code), *map(str, args)],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
        **kwargs,
    )


# --- whole or absent ---------------------------------------------------------------


@pytest.mark.parametrize("error", [RuntimeError("boom"), KeyboardInterrupt()])
def test_nothing_is_moved_in_when_the_block_raises(tmp_path, error):
    (tmp_path / "keep.txt").write_text("mine")
    targets = [tmp_path / "out.csv", tmp_path / "summary.json", tmp_path / "fig.png"]
    with pytest.raises(type(error)):
        with OutputSet(targets[:2], figures=targets[2:]) as outs:
            write_table(FRAME, targets[0], into=outs)
            write_json({"a": 1}, targets[1], into=outs)
            assert outs.path(targets[0]).is_file() and outs.path(targets[0]).parent.name.startswith(STAGING_PREFIX)
            raise error
    assert names(tmp_path) == ["keep.txt"]


def test_a_set_moves_in_whole_results_before_figures(tmp_path, monkeypatch):
    order = []
    real = outputs.create_exclusive
    monkeypatch.setattr(outputs, "create_exclusive", lambda s, t: (order.append(t.name), real(s, t)))
    fig, out, summary = tmp_path / "fig.png", tmp_path / "out.csv", tmp_path / "summary.json"
    with OutputSet([out, summary], figures=[fig]) as outs:
        outs.path(fig).write_bytes(b"png")  # figures drawn first ...
        write_json({"x": float("nan")}, summary, into=outs)
        write_table(FRAME, out, into=outs)
        assert not out.exists()  # ... nothing is in place inside the block
    assert order == ["out.csv", "summary.json", "fig.png"]  # ... and they move in last
    assert outs.written == [out, summary, fig]
    assert names(tmp_path) == ["fig.png", "out.csv", "summary.json"]
    pd.testing.assert_frame_equal(pd.read_csv(out), FRAME)
    assert summary.read_text() == '{\n  "x": null\n}\n'
    umask = os.umask(0)
    os.umask(umask)
    assert {p.stat().st_mode & 0o777 for p in (out, summary, fig)} == {0o666 & ~umask}


def test_a_declared_output_never_written_is_a_bug_not_a_partial_set(tmp_path):
    with pytest.raises(RuntimeError, match="declared as an output but never written"):
        with OutputSet([tmp_path / "a.csv", tmp_path / "b.json"]) as outs:
            write_table(FRAME, tmp_path / "a.csv", into=outs)
    assert names(tmp_path) == []


def test_write_log_is_one_set_and_the_log_moves_in_last(tmp_path, sim, monkeypatch):
    path = tmp_path / "run.csv"
    meta, truth = sidecar_paths(path)
    assert log_outputs(path) == [meta, truth, path]
    real = TableWriter.write

    def interrupted_truth(self, rows):
        if self.path.name == truth.name:
            raise KeyboardInterrupt  # Ctrl-C during the truth write
        return real(self, rows)

    monkeypatch.setattr(TableWriter, "write", interrupted_truth)
    with pytest.raises(KeyboardInterrupt):
        write_log(sim, path)
    assert names(tmp_path) == []
    monkeypatch.setattr(TableWriter, "write", real)
    order = []
    link = outputs.create_exclusive
    monkeypatch.setattr(outputs, "create_exclusive", lambda s, t: (order.append(t.name), link(s, t)))
    assert write_log(sim, path) == [path, meta, truth]
    assert order == [meta.name, truth.name, "run.csv"]
    assert read_log(path).params == sim.params


def test_helpers_write_into_a_set_through_its_staging_paths(tmp_path, sim):
    """A writer that only takes a path (write_log's sidecars, a figure folder) works inside a set."""
    log = tmp_path / "run.parquet"
    summary = tmp_path / "summary.json"
    with OutputSet([*log_outputs(log), summary]) as outs:
        write_log(sim, outs.path(log))  # the sidecars land beside the staged log, in the set
        write_json({"k": 0.5}, outs.folder(tmp_path) / "summary.json")
        assert names(tmp_path) == [outs.path(log).parent.name]
    assert names(tmp_path) == sorted(["run.parquet", *(p.name for p in sidecar_paths(log)), "summary.json"])
    pd.testing.assert_frame_equal(read_log(log).truth, sim.truth_frame(), check_exact=True)


def test_the_streaming_writer_works_inside_a_set(tmp_path):
    frame = pd.DataFrame({"time_s": range(1000), "v": [0.25 * i for i in range(1000)]})
    for suffix in (".csv", ".parquet"):
        out, summary = tmp_path / f"stream{suffix}", tmp_path / f"stream{suffix}.json"
        with OutputSet([out, summary]) as outs:
            with TableWriter(out, into=outs) as writer:
                for start in range(0, 1000, 128):
                    writer.write(frame.iloc[start : start + 128])
            assert not out.exists()
            write_json({"rows": 1000}, summary, into=outs)
        back = pd.read_csv(out) if suffix == ".csv" else pd.read_parquet(out)
        pd.testing.assert_frame_equal(back, frame)
    with pytest.raises(OutputError):  # a failure half-way through a stream inside a set: nothing
        with OutputSet([tmp_path / "x.csv"]) as outs, TableWriter(tmp_path / "x.csv", into=outs) as writer:
            writer.write(frame)
            raise OSError(errno.ENOSPC, os.strerror(errno.ENOSPC))
    assert "x.csv" not in names(tmp_path)


# --- signals -----------------------------------------------------------------------

SLOW_WRITER = """
    import sys, time
    import pandas as pd
    from cvgnav.outputs import Interrupted, OutputSet, TableWriter, write_json

    folder = sys.argv[1]
    big, summary = folder + "/big.csv", folder + "/summary.json"
    try:
        with OutputSet([big, summary]) as outs:
            write_json({"done": True}, summary, into=outs)
            chunk = pd.DataFrame({"time_s": range(20000), "gyro_angle_deg": 0.5})
            with TableWriter(big, into=outs) as writer:
                for i in range(100000):
                    writer.write(chunk)
                    if i == 2:
                        print(outs.path(big), flush=True)
                    time.sleep(0.01)
    except Interrupted as exc:
        print(exc, file=sys.stderr)
        sys.exit(128 + exc.signum)
    sys.exit(1)
"""


@pytest.mark.parametrize("signum", [signal.SIGTERM, signal.SIGHUP], ids=["SIGTERM", "SIGHUP"])
def test_a_signal_in_a_long_write_leaves_no_file(tmp_path, signum):
    folder = tmp_path / "out"
    folder.mkdir()
    proc = child(SLOW_WRITER, folder)
    staged = Path(proc.stdout.readline().strip())
    assert staged.is_file() and staged.stat().st_size > 100_000  # a big file, half written
    os.kill(proc.pid, signum)
    _, err = proc.communicate(timeout=60)
    assert proc.returncode == 128 + signum, err
    assert err.strip() == f"interrupted by {signal.Signals(signum).name}"
    assert names(folder) == []  # not the targets, not the staging folder


def test_sigkill_leaves_a_staging_folder_that_the_next_run_removes(tmp_path):
    folder = tmp_path / "out"
    folder.mkdir()
    proc = child(SLOW_WRITER, folder)
    staged = Path(proc.stdout.readline().strip())
    os.kill(proc.pid, signal.SIGKILL)
    proc.communicate(timeout=60)
    leftover = staged.parent
    assert names(folder) == [leftover.name] and leftover.name.startswith(f"{STAGING_PREFIX}{proc.pid}-")
    with OutputSet([folder / "big.csv"]) as outs:  # a live set's staging folder is kept ...
        write_table(FRAME, folder / "big.csv", into=outs)
        assert not leftover.exists()  # ... the dead run's is gone
        assert remove_stale_staging(folder) == []
        assert outs.path(folder / "big.csv").is_file()
    assert names(folder) == ["big.csv"]


def test_a_stale_folder_of_a_live_process_is_kept(tmp_path):
    folder = tmp_path / "out"
    folder.mkdir()
    proc = child(SLOW_WRITER, folder)
    staged = Path(proc.stdout.readline().strip())
    try:
        assert remove_stale_staging(folder) == []
        assert staged.is_file()
    finally:
        os.kill(proc.pid, signal.SIGTERM)
        proc.communicate(timeout=60)
    assert names(folder) == []


def test_handlers_are_installed_only_while_open_and_only_over_defaults(tmp_path):
    assert signal.getsignal(signal.SIGTERM) is signal.SIG_DFL
    previous = signal.signal(signal.SIGHUP, signal.SIG_IGN)  # as under nohup
    try:
        with OutputSet([tmp_path / "a.json"]) as outs:
            with pytest.raises(Interrupted, match="interrupted by SIGTERM"):
                signal.raise_signal(signal.SIGTERM)
            assert signal.getsignal(signal.SIGHUP) is signal.SIG_IGN
            write_json({}, tmp_path / "a.json", into=outs)
        assert signal.getsignal(signal.SIGTERM) is signal.SIG_DFL
    finally:
        signal.signal(signal.SIGHUP, previous)
    assert names(tmp_path) == ["a.json"]


def test_a_set_opened_in_a_thread_works_without_handlers(tmp_path):
    errors = []

    def work():
        try:
            write_table(FRAME, tmp_path / "t.csv")
        except BaseException as exc:  # pragma: no cover - reported below
            errors.append(exc)

    thread = threading.Thread(target=work)
    thread.start()
    thread.join()
    assert errors == [] and names(tmp_path) == ["t.csv"]
    assert signal.getsignal(signal.SIGTERM) is signal.SIG_DFL


# --- races -------------------------------------------------------------------------

RACER = """
    import sys, time
    from pathlib import Path
    import pandas as pd
    from cvgnav.errors import InputError
    import cvgnav.outputs as outputs
    from cvgnav.outputs import OutputSet, write_json, write_table

    move_in = outputs.OutputSet._move_in

    def slow_move_in(self, target, staged):  # so that the two runs' commits overlap
        done = move_in(self, target, staged)
        time.sleep(0.2)
        return done

    outputs.OutputSet._move_in = slow_move_in
    folder, sync, me, force = Path(sys.argv[1]), Path(sys.argv[2]), sys.argv[3], sys.argv[4] == "force"
    while not (sync / "go").exists():
        time.sleep(0.002)
    targets = [folder / "run.sim.json", folder / "run.truth.csv", folder / "run.csv"]
    try:
        with OutputSet(targets, force=force) as outs:
            (sync / f"ready-{me}").touch()  # both runs passed the up-front check
            while len(list(sync.glob("ready-*"))) < 2:
                time.sleep(0.002)
            write_json({"run": me}, targets[0], into=outs)
            for target in targets[1:]:
                write_table(pd.DataFrame({"run": [me] * 50000}), target, into=outs)
    except InputError as exc:
        print(exc, file=sys.stderr)
        sys.exit(2)
"""


@pytest.mark.parametrize("force", [False, True], ids=["create", "force"])
def test_two_concurrent_runs_leave_one_whole_set(tmp_path, force):
    for round_ in range(2):
        folder, sync = tmp_path / f"out{round_}", tmp_path / f"sync{round_}"
        folder.mkdir()
        sync.mkdir()
        procs = [child(RACER, folder, sync, me, "force" if force else "create") for me in ("A", "B")]
        (sync / "go").touch()
        results = [(p.wait(timeout=120), p.stderr.read()) for p in procs]
        codes = sorted(code for code, _ in results)
        assert names(folder) == ["run.csv", "run.sim.json", "run.truth.csv"], results
        runs = {json.loads((folder / "run.sim.json").read_text())["run"]}
        runs |= set(pd.read_csv(folder / "run.csv")["run"]) | set(pd.read_csv(folder / "run.truth.csv")["run"])
        assert len(runs) == 1, results  # never one run's log with the other's sidecar
        if force:
            assert codes == [0, 0], results
        else:
            assert codes == [0, 2], results
            (message,) = [err.strip() for code, err in results if code == 2]
            assert "already exists" in message and "\n" not in message


def test_a_target_that_appears_meanwhile_is_not_replaced(tmp_path):
    a, b = tmp_path / "a.csv", tmp_path / "b.csv"
    with pytest.raises(OutputError, match=r"b\.csv: already exists \(written by another run meanwhile\)"):
        with OutputSet([a, b]) as outs:
            write_table(FRAME, a, into=outs)
            write_table(FRAME, b, into=outs)
            b.write_text("theirs")
    assert names(tmp_path) == ["b.csv"] and b.read_text() == "theirs"  # a.csv, moved in first, taken out again


def test_without_hard_links_create_is_still_exclusive(tmp_path, monkeypatch):
    def no_links(*args, **kwargs):
        raise OSError(errno.EPERM, os.strerror(errno.EPERM))

    monkeypatch.setattr(os, "link", no_links)
    write_table(FRAME, tmp_path / "a.csv")
    pd.testing.assert_frame_equal(pd.read_csv(tmp_path / "a.csv"), FRAME)
    with pytest.raises(OutputError, match="another run"):
        with OutputSet([tmp_path / "b.csv"]) as outs:
            write_table(FRAME, tmp_path / "b.csv", into=outs)
            (tmp_path / "b.csv").write_text("theirs")
    assert (tmp_path / "b.csv").read_text() == "theirs" and names(tmp_path) == ["a.csv", "b.csv"]


def test_a_failure_moving_in_takes_out_what_this_run_moved_in(tmp_path, monkeypatch):
    a, b = tmp_path / "a.csv", tmp_path / "b.json"
    real = outputs.create_exclusive

    def refuse_b(staged, target):
        if target.name == "b.json":
            raise PermissionError(errno.EACCES, os.strerror(errno.EACCES))
        real(staged, target)

    monkeypatch.setattr(outputs, "create_exclusive", refuse_b)
    with pytest.raises(OutputError, match=r"^.*b\.json: cannot write: Permission denied; nothing was written$"):
        with OutputSet([a, b]) as outs:
            write_table(FRAME, a, into=outs)
            write_json({}, b, into=outs)
    assert names(tmp_path) == []
    # with --force the files replaced are put back as they were
    a.write_text("old a")
    b.write_text("old b")
    real_replace = os.replace

    def replace(src, dst, *args, **kwargs):
        if Path(dst).name == "b.json" and STAGING_PREFIX in str(src):
            raise OSError(errno.EROFS, os.strerror(errno.EROFS))
        return real_replace(src, dst, *args, **kwargs)

    monkeypatch.setattr(os, "replace", replace)
    with pytest.raises(OutputError, match="b.json: cannot write: Read-only file system"):
        with OutputSet([a, b], force=True) as outs:
            write_table(FRAME, a, into=outs)
            write_json({}, b, into=outs)
    assert (a.read_text(), b.read_text()) == ("old a", "old b") and names(tmp_path) == ["a.csv", "b.json"]


# --- guards compare files ----------------------------------------------------------


@pytest.mark.parametrize("spelling", ["absolute", "dot", "dotdot", "symlink", "hardlink", "sidecar"])
@pytest.mark.parametrize("force", [False, True])
def test_an_input_is_refused_as_an_output_in_any_spelling(tmp_path, monkeypatch, sim, spelling, force):
    monkeypatch.chdir(tmp_path)
    (tmp_path / "sub").mkdir()
    write_log(sim, "run.csv")
    before = {name: (tmp_path / name).read_bytes() for name in names(tmp_path) if name != "sub"}
    target = {
        "absolute": tmp_path / "run.csv",
        "dot": Path("./run.csv"),
        "dotdot": Path("sub/../run.csv"),
        "symlink": Path("link.csv"),
        "hardlink": Path("hard.csv"),
        "sidecar": Path(".") / sidecar_paths("run.csv")[0],
    }[spelling]
    if spelling == "symlink":
        target.symlink_to(tmp_path / "run.csv")
    if spelling == "hardlink":
        os.link("run.csv", target)
    with pytest.raises(InputError, match="is an input of this run") as caught:
        OutputSet([tmp_path / "fresh.json", target], force=force, protect=["run.csv"])
    assert str(target) in str(caught.value) and "\n" not in str(caught.value)
    with pytest.raises(InputError, match="is an input of this run"):
        check_writable([target], force=force, protect=[tmp_path / "run.csv"])
    assert {name: (tmp_path / name).read_bytes() for name in before} == before
    assert "fresh.json" not in names(tmp_path)


def test_one_file_named_twice_is_refused(tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    Path("link.csv").symlink_to("a.csv")
    for pair in (["a.csv", "./a.csv"], ["a.csv", str(tmp_path / "a.csv")], ["a.csv", "link.csv"]):
        with pytest.raises(InputError, match="one file named twice as an output"):
            OutputSet(pair, force=True)


def test_a_dangling_symlink_counts_as_an_existing_file(tmp_path):
    link = tmp_path / "out.csv"
    link.symlink_to(tmp_path / "nowhere.csv")
    with pytest.raises(InputError, match=r"out\.csv: already exists; not overwritten \(use --force"):
        OutputSet([link])  # refused up front, before any work
    assert link.is_symlink() and not (tmp_path / "nowhere.csv").exists()
    write_table(FRAME, link, force=True)  # with force the link itself is replaced
    assert not link.is_symlink() and not (tmp_path / "nowhere.csv").exists()
    pd.testing.assert_frame_equal(pd.read_csv(link), FRAME)


@pytest.mark.parametrize("force", [False, True])
def test_an_existing_folder_is_refused_as_a_target(tmp_path, force):
    (tmp_path / "out.csv").mkdir()
    with pytest.raises(InputError, match=r"out\.csv: is a folder; an output must be a file") as caught:
        write_table(FRAME, tmp_path / "out.csv", force=force)
    assert "\n" not in str(caught.value)
    assert names(tmp_path) == ["out.csv"] and names(tmp_path / "out.csv") == []


def test_a_missing_folder_is_refused_or_made_on_request(tmp_path):
    target = tmp_path / "new" / "deeper" / "out.csv"
    with pytest.raises(InputError, match="folder .*deeper does not exist"):
        OutputSet([target])
    (tmp_path / "file").write_text("")
    with pytest.raises(InputError, match="file is not a folder"):
        OutputSet([tmp_path / "file" / "out.csv"], create_folders=True)
    with pytest.raises(RuntimeError):
        with OutputSet([target], create_folders=True) as outs:
            write_table(FRAME, target, into=outs)
            assert target.parent.is_dir()
            raise RuntimeError
    assert names(tmp_path) == ["file"]  # the folders made are gone again
    with OutputSet([target], create_folders=True) as outs:
        write_table(FRAME, target, into=outs)
    assert target.is_file()


def test_existing_targets_are_listed_in_one_line(tmp_path):
    for name in ("a.csv", "c.json"):
        (tmp_path / name).write_text("mine")
    targets = [tmp_path / n for n in ("a.csv", "b.csv", "c.json")]
    with pytest.raises(InputError) as caught:
        OutputSet(targets)
    message = str(caught.value)
    assert (
        message
        == f"{targets[0]}: already exists, and so do {targets[2]}; not overwritten (use --force to replace them)"
    )
    assert names(tmp_path) == ["a.csv", "c.json"]


# --- failed writes -----------------------------------------------------------------


@pytest.mark.parametrize(
    ("error", "reason"),
    [
        (OSError(errno.ENOSPC, os.strerror(errno.ENOSPC)), "cannot write: No space left on device"),
        (PermissionError(errno.EACCES, os.strerror(errno.EACCES)), "cannot write: Permission denied"),
        (OSError(errno.EROFS, os.strerror(errno.EROFS)), "cannot write: Read-only file system"),
        (MemoryError(), "out of memory while writing it"),
    ],
    ids=["ENOSPC", "EACCES", "EROFS", "MemoryError"],
)
def test_a_failed_write_is_one_line_naming_the_target_and_leaves_nothing(tmp_path, monkeypatch, sim, error, reason):
    monkeypatch.setattr(outputs, "WRITE_CHUNK_ROWS", 100)
    real = TableWriter.write
    calls = []

    def fails_on_the_second_chunk(self, rows):
        calls.append(1)
        if len(calls) == 2:
            raise error
        return real(self, rows)

    monkeypatch.setattr(TableWriter, "write", fails_on_the_second_chunk)
    with pytest.raises(OutputError) as caught:
        write_table(pd.DataFrame({"a": range(350)}), tmp_path / "out.csv")
    assert str(caught.value) == f"{tmp_path / 'out.csv'}: {reason}; nothing was written"
    assert names(tmp_path) == []
    calls.clear()
    with pytest.raises(OutputError, match=f"run.csv: {reason}"):  # the log's second chunk: no sidecar either
        write_log(sim, tmp_path / "run.csv")
    assert names(tmp_path) == []


def test_a_failed_write_by_a_foreign_writer_names_its_target(tmp_path):
    fig, out = tmp_path / "fig.png", tmp_path / "out.csv"
    with pytest.raises(OutputError, match=r"fig\.png: cannot write: No space left on device"):
        with OutputSet([out], figures=[fig]) as outs:
            write_table(FRAME, out, into=outs)
            raise OSError(errno.ENOSPC, os.strerror(errno.ENOSPC), str(outs.path(fig)))
    with pytest.raises(OutputError, match=r"out\.csv, .*fig\.png: out of memory while writing it"):
        with OutputSet([out], figures=[fig]) as outs:
            write_table(FRAME, out, into=outs)
            raise MemoryError
    with pytest.raises(FileNotFoundError):  # an error that is not about the outputs passes through
        with OutputSet([out]) as outs:
            open(tmp_path / "missing-input.csv")
    assert names(tmp_path) == []


def test_single_file_helpers_keep_their_contract(tmp_path):
    path = write_table(FRAME, tmp_path / "t.parquet")
    pd.testing.assert_frame_equal(pd.read_parquet(path), FRAME)
    with pytest.raises(InputError, match="t.parquet: already exists; not overwritten"):
        write_table(FRAME, path)
    write_table(FRAME.iloc[:1], path, force=True)
    assert len(pd.read_parquet(path)) == 1
    outputs._atomic_write(tmp_path / "page.html", lambda p: p.write_text("<p>"))
    assert (tmp_path / "page.html").read_text() == "<p>"
    with pytest.raises(ValueError, match="not a target of this output set"):
        with OutputSet([tmp_path / "x.json"]) as outs:
            outs.path(tmp_path / "y.json")
    with pytest.raises(RuntimeError, match="inside the with block"):
        OutputSet([tmp_path / "x.json"]).path(tmp_path / "x.json")
    assert names(tmp_path) == ["page.html", "t.parquet"]


# --- the pyarrow writers: exact values, the settings that keep memory flat ----------------


def awkward_floats(rng, n=20_000):
    """Floats of every magnitude (random bit patterns), and the special values."""
    bits = rng.integers(0, 2**63, n, dtype=np.uint64) | (rng.integers(0, 2, n, dtype=np.uint64) << np.uint64(63))
    x = bits.view(np.float64)
    special = [0.0, -0.0, 5e-324, -2.2250738585072014e-308, 1.7976931348623157e308, 0.1, 1.0, -3.0, 1e16, 1e21, 1e-7]
    x = np.concatenate([special, x, [np.nan, np.inf, -np.inf]])
    x[rng.integers(len(special), x.size, 50)] = np.round(x[rng.integers(0, x.size, 50)] % 1e6)  # whole numbers
    return x


def same_bits(a, b):
    a, b = np.asarray(a, np.float64), np.asarray(b, np.float64)
    nan = np.isnan(a)
    return (
        a.shape == b.shape
        and np.array_equal(nan, np.isnan(b))
        and np.array_equal(a[~nan].view(np.uint64), b[~nan].view(np.uint64))
    )


@pytest.mark.parametrize("suffix", [".csv", ".parquet"])
def test_every_float_reads_back_bit_identical(tmp_path, monkeypatch, rng, suffix):
    monkeypatch.setattr(outputs, "WRITE_CHUNK_ROWS", 3000)  # several chunks, several row groups
    x = awkward_floats(rng)
    frame = pd.DataFrame({"x": x, "whole": np.arange(x.size) * 2.0, "flag": np.arange(x.size) % 3 == 0})
    path = write_table(frame, tmp_path / f"t{suffix}")
    back = pd.read_csv(path) if suffix == ".csv" else pd.read_parquet(path)
    assert list(back.columns) == ["x", "whole", "flag"]
    assert same_bits(back["x"], x) and same_bits(back["whole"], frame["whole"])
    assert back["whole"].dtype == np.float64 and back["flag"].dtype == bool  # whole floats stay floats
    np.testing.assert_array_equal(back["flag"], frame["flag"])
    if suffix == ".csv":
        # the writer's text itself round-trips (Python's float() is correctly rounded), whatever the reader
        fields = [line.split(",")[0] for line in path.read_text().splitlines()[1:]]
        parsed = np.array([float(f) if f else np.nan for f in fields])
        assert same_bits(parsed, x)
        assert path.read_text().splitlines()[:3] == ["x,whole,flag", "0.0,0.0,true", "-0.0,2.0,false"]


@pytest.mark.parametrize("suffix", [".csv", ".parquet"])
def test_a_log_reads_back_identically_through_read_log(tmp_path, sim, rng, suffix):
    path = tmp_path / f"run{suffix}"
    frame = sim.to_frame()
    frame["extra_noise"] = awkward_floats(rng, frame.shape[0] - 14)[: len(frame)]  # carried through untouched
    with OutputSet([path]) as outs:
        write_table(frame, path, into=outs)
    log = read_log(path, sidecar=False)
    assert list(log.frame.columns) == list(frame.columns)
    for name in frame.columns:
        assert same_bits(log.frame[name], frame[name]), name
    # the same table as the previous writer's (to_csv, pyarrow's default Parquet writer), read back
    before = tmp_path / f"before{suffix}"
    frame.to_csv(before, index=False) if suffix == ".csv" else frame.to_parquet(before, index=False)
    pd.testing.assert_frame_equal(read_log(before, sidecar=False).frame, log.frame, check_exact=True)


def test_parquet_has_no_float_dictionaries_and_a_row_group_per_chunk(tmp_path, monkeypatch):
    import pyarrow.parquet as pq

    monkeypatch.setattr(outputs, "WRITE_CHUNK_ROWS", 1000)
    frame = pd.DataFrame({"time_s": np.arange(4500) / 500.0, "angle": np.zeros(4500), "n": np.arange(4500) % 7})
    path = write_table(frame, tmp_path / "t.parquet")
    meta = pq.ParquetFile(path, page_checksum_verification=True).metadata
    assert meta.num_row_groups == 5
    for g in range(meta.num_row_groups):
        encodings = {meta.schema.column(c).name: meta.row_group(g).column(c).encodings for c in range(3)}
        assert not any("DICTIONARY" in e for e in encodings["time_s"] + encodings["angle"]), encodings
        assert any("DICTIONARY" in e for e in encodings["n"])  # integers may still use one
    pd.testing.assert_frame_equal(pd.read_parquet(path), frame)


@pytest.mark.parametrize("suffix", [".csv", ".parquet"])
def test_the_writer_takes_frames_arrays_and_arrow_tables_alike(tmp_path, suffix):
    import pyarrow as pa

    t = np.arange(300) / 100.0
    angle = np.where(np.arange(300) % 50 == 0, np.nan, np.sin(t))
    frame = pd.DataFrame({"time_s": t, "angle_deg": angle})
    paths = {kind: tmp_path / f"{kind}{suffix}" for kind in ("frame", "arrays", "arrow")}
    for kind, path in paths.items():
        with TableWriter(path) as writer:
            for start in range(0, 300, 128):
                part = frame.iloc[start : start + 128]
                if kind == "frame":
                    writer.write(part)
                elif kind == "arrays":
                    writer.write({"time_s": part["time_s"].to_numpy(), "angle_deg": part["angle_deg"].to_numpy()})
                else:
                    writer.write(pa.Table.from_pandas(part, preserve_index=False))
    for path in paths.values():
        back = pd.read_csv(path) if suffix == ".csv" else pd.read_parquet(path)
        pd.testing.assert_frame_equal(back, frame, check_exact=True)
    if suffix == ".csv":
        assert len({p.read_bytes() for p in paths.values()}) == 1  # NaN is an empty field from any source
    with pytest.raises(ValueError, match="the chunks of a table share columns"):
        with TableWriter(tmp_path / f"bad{suffix}") as writer:
            writer.write(frame)
            writer.write(frame[["angle_deg", "time_s"]])
    assert not (tmp_path / f"bad{suffix}").exists()


def test_text_columns_are_quoted_only_where_needed(tmp_path):
    frame = pd.DataFrame({"time_s": [0.5, 1.0], "note": ["plain", 'a, "b"'], "count": [1, 2]})
    path = write_table(frame, tmp_path / "t.csv")
    pd.testing.assert_frame_equal(pd.read_csv(path), frame, check_dtype=False)
    assert path.read_text().splitlines()[0] == "time_s,note,count"


@pytest.mark.skipif(not Path("/dev/full").exists(), reason="needs /dev/full (Linux)")
@pytest.mark.parametrize("suffix", [".csv", ".parquet"])
def test_a_full_disk_under_pyarrow_is_one_line_and_leaves_nothing(tmp_path, suffix):
    """A real ENOSPC from pyarrow's writer (the staging file pointed at /dev/full)."""
    target = tmp_path / f"out{suffix}"
    frame = pd.DataFrame({"time_s": np.arange(200_000) / 500.0})
    with pytest.raises(OutputError) as caught:
        with TableWriter(target) as writer:
            writer._tmp.unlink()
            writer._tmp.symlink_to("/dev/full")
            for _ in range(5):
                writer.write(frame)
    assert str(caught.value) == f"{target}: cannot write: No space left on device; nothing was written"
    assert names(tmp_path) == []


# --- the lean default table (issue 13) ---------------------------------------------------------


def test_the_lean_columns_of_each_kind_of_table():
    import pyarrow as pa

    from cvgnav.tables import LEAN_COLUMNS, estimate_columns, lean_columns

    assert "angle_error_deg" in estimate_columns() and "angle_error_sigma_deg" not in estimate_columns()
    n = 4
    full = {
        "time_s": np.arange(n, dtype=float),
        "corrected_angle_deg": np.ones(n),
        "corrected_angle_sigma_deg": np.ones(n),
        "angle_error_deg": np.zeros(n),
        "angle_error_sigma_deg": np.zeros(n),
        "normalized_innovation": np.zeros(n),
        "bias_rate_sigma_deg_s": np.ones(n),
        "gated": np.zeros(n, bool),
        "lock_in": np.zeros(n, bool),
        "bias_rate_deg_s": np.ones(n),
    }
    lean = [c for c in LEAN_COLUMNS if c in full]
    assert lean == list(LEAN_COLUMNS)  # every lean column, in the lean order, not the table's
    lean.append("angle_error_deg")  # then the state estimates (DESIGN 5.2), not their sigmas
    frame, table = pd.DataFrame(full), pa.table(full)
    assert list(lean_columns(frame).columns) == lean
    assert lean_columns(table).column_names == lean
    assert list(lean_columns(full)) == lean
    assert lean_columns(table).column("time_s").chunks[0] is not None
    assert lean_columns(frame, states=True) is frame and lean_columns(table, states=True) is table
    # a method without flags (lsq): what it has
    lsq = {"time_s": full["time_s"], "corrected_angle_deg": full["time_s"], "residual_deg": full["time_s"]}
    assert list(lean_columns(pd.DataFrame(lsq)).columns) == ["time_s", "corrected_angle_deg"]


def test_parquet_logs_are_read_without_pre_buffering(tmp_path, monkeypatch):
    import pyarrow.parquet as pq

    from cvgnav import logio

    sim = simulate(SEED_GYRO, duration=1, sample_rate=100, rng=np.random.default_rng(0))
    path = tmp_path / "log.parquet"
    write_log(sim, path)
    opened = []
    real = pq.ParquetFile

    def spy(*args, **kwargs):
        opened.append(kwargs)
        return real(*args, **kwargs)

    monkeypatch.setattr(pq, "ParquetFile", spy)
    assert len(logio.read_log(path).frame) == 101 and logio.has_reference_samples(path)
    assert len(opened) == 2 and all(k.get("pre_buffer") is False for k in opened)
