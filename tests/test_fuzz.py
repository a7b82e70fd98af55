"""Hypothesis fuzz of the whole pipeline (issue 10, item 6): repair or refuse, never a confident wrong answer.

Every example runs ``cvgnav.cli.main(argv)`` in process on files written into
a fresh folder, and checks the rule of issue 10, item 1:

- a **refusal** is exit status 2 with exactly one ``cvgnav: error:`` line on
  stderr (``cvgnav: warning:`` lines may come before it), no traceback, and
  the folder exactly as it was: no output, no hidden staging folder, every
  input byte for byte unchanged;
- a **success** is exit status 0 whose every new file is finite (CSV,
  Parquet, JSON, TOML, HTML: no NaN or inf; an empty cell or a null only
  where the schema says a value is absent), with no hidden file left; and
  when the corrupted log still holds the truth (wraps, glitches, gaps,
  irregular sampling, timestamps, renamed types, ...) the corrected RMS
  against the simulator's truth is within :data:`ACCURACY` times the clean
  log's with the same method.

Logs are small (up to 1500 rows), cut from a handful of simulated clean logs
kept at module scope. The example budget is the hypothesis profile's
``max_examples`` (conftest.py: ``ci`` 1000, ``long`` 20 000 with
HYPOTHESIS_PROFILE=long), shared out by :data:`SHARES`; the count is printed
at the end of the session.
"""

from __future__ import annotations

import contextlib
import io
import json
import math
import os
import re
import shutil
import subprocess
import sys
import tempfile
import tomllib
import warnings
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import pandas as pd
import pytest
from hypothesis import event, given, settings
from hypothesis import strategies as st

from cvgnav.cli import main
from cvgnav.logio import sidecar_paths
from cvgnav.params import SEED_GYRO
from cvgnav.profiles import ReferenceSegments, parse_profile
from cvgnav.simulate import simulate

ACCURACY = 1.5
"""A repaired log's corrected RMS against truth may be at most this times the clean log's."""
SIGMA_BAND = (0.5, 2.0)
"""RMS of error / reported sigma (1 when honest) accepted on a repaired log (a clean one gives 0.9-1.05)."""
SHARES = {"logs": 0.45, "params": 0.15, "calibrations": 0.2, "commands": 0.19, "expensive": 0.01}
"""Each test's share of the profile's example budget (they sum to 1)."""
TOTAL = settings().max_examples
ANGLES = ("gyro_angle_deg", "table_angle_deg", "pattern_angle_deg")
PERIOD = {"gyro_angle_deg": 360.0, "table_angle_deg": 360.0, "pattern_angle_deg": 180.0}
# absent by the schema: a log's reference outside its segments (DESIGN 5.1); lsq's residual and the
# filter's normalised innovation where there was no reference to compare with
ABSENT_OK = {"table_angle_deg", "residual_deg", "normalized_innovation"}
ERROR = re.compile(r"^cvgnav: error: \S")  # argparse's too: 'cvgnav: error: correct: argument --method: ...'
BASES = {
    # name: (profile, duration s, sample rate Hz, reference)
    "constant": ("constant:180", 2.0, 500.0, "all"),
    "sine": ("sine:120,60,1.5", 2.0, 500.0, "all"),
    "steps": ("steps:90,-200@1", 2.4, 500.0, "0-1.6"),
    "fine": ("constant:150", 1.5, 1000.0, "all"),
    "noref": ("constant:180", 1.0, 500.0, "none"),
}
CONSTANT_BASES = ("constant", "fine")  # where the thesis's method (a constant rate) has a meaningful answer


# Faults the fuzz found whose fix lies in files owned elsewhere. The fuzz steps around each (counted as
# "known bug" in the summary line) and test_known_bugs runs its reproducer as a strict xfail: when the
# fault is fixed the xfail passes, fails the suite, and the entry (and its step-around) must go.
KNOWN_BUGS: dict[str, dict] = {}  # none open: dead-gyro (a constant gyro under a turning table) is refused since
# validate.live_gyro


def _float(text: str) -> float | None:
    try:
        return float(text)
    except ValueError:
        return None


def _examples(name: str) -> int:
    return max(1, round(SHARES[name] * TOTAL))


# --- clean logs and their answers, simulated once ---------------------------------------


@dataclass
class Base:
    frame: pd.DataFrame
    truth: pd.DataFrame
    sidecar: dict


_BASES: dict[str, Base] = {}
_CLEAN: dict[tuple, float] = {}


def base(name: str) -> Base:
    if name not in _BASES:
        profile, duration, rate, reference = BASES[name]
        result = simulate(
            SEED_GYRO,
            parse_profile(profile),
            duration=duration,
            sample_rate=rate,
            reference=ReferenceSegments.parse(reference),
            rng=np.random.default_rng(sorted(BASES).index(name)),
            seed=0,
        )
        sidecar = {"format": "cvgnav-sim/1", "gyro": SEED_GYRO.to_dict(), "settings": dict(result.settings)}
        _BASES[name] = Base(result.to_frame(), result.truth_frame(), sidecar)
    return _BASES[name]


def clean_rms(folder: Path, name: str, method: str, extra: tuple[str, ...], capsys, rows=None) -> float | None:
    """The corrected RMS against truth of the clean log with the same method and options (None: refused).

    ``rows``: the original rows a corrupted log still holds (gaps, subsampling), so that lost information
    is not counted against the repair; the whole clean log (cached) by default.
    """
    b = base(name)
    rows = None if rows is None or len(rows) == len(b.frame) else rows
    key = (name, method, extra)
    if rows is not None or key not in _CLEAN:
        work = Path(tempfile.mkdtemp(prefix="clean-", dir=folder))
        log = work / "run.csv"
        frame = b.frame if rows is None else b.frame.loc[rows]
        frame.to_csv(log, index=False)
        sidecar_paths(log)[0].write_text(json.dumps(b.sidecar))
        outcome = run(["correct", str(log), "--method", method, "--out", str(work / "o.csv"), "--summary",
                       str(work / "s.json"), *extra], capsys)  # fmt: skip
        assert outcome.code in (0, 2), outcome.err
        rms = score(pd.read_csv(work / "o.csv"), b.truth, Case(frame=frame))[0] if not outcome.code else None
        shutil.rmtree(work)
        if rows is not None:
            return rms
        _CLEAN[key] = rms
    return _CLEAN[key]


# --- running and judging --------------------------------------------------------------


@dataclass
class Outcome:
    code: int
    out: str
    err: str


_EXAMPLE: dict = {}  # what the running example was made of, for the CVGNAV_FUZZ_LOG record


def run(argv: list[str], capsys) -> Outcome:
    """``cvgnav.cli.main(argv)`` in process; argparse's SystemExit is an exit status like any other."""
    if capsys is None:  # outside a test's capture
        with contextlib.redirect_stdout(io.StringIO()) as out, contextlib.redirect_stderr(io.StringIO()) as err:
            outcome = run(argv, _Buffers(out, err))
        return outcome
    capsys.readouterr()
    try:
        code = main(argv)
    except SystemExit as exc:
        code = exc.code if isinstance(exc.code, int) else (0 if exc.code is None else 1)
    out, err = capsys.readouterr()
    if os.environ.get("CVGNAV_FUZZ_LOG"):  # a record of every run, to read what was refused and why
        with open(os.environ["CVGNAV_FUZZ_LOG"], "a", encoding="utf-8") as record:
            line = {"argv": argv, "code": code, "err": err.splitlines()[-1:], "example": _EXAMPLE.get("now")}
            record.write(json.dumps(line, default=str) + "\n")
    return Outcome(int(code), out, err)


class _Buffers:
    """capsys's readouterr over two StringIO buffers."""

    def __init__(self, out: io.StringIO, err: io.StringIO):
        self.buffers = (out, err)

    def readouterr(self) -> tuple[str, str]:
        texts = tuple(b.getvalue() for b in self.buffers)
        for b in self.buffers:
            b.seek(0)
            b.truncate()
        return texts


def snapshot(folder: Path) -> dict[str, bytes | None]:
    """Every entry under a folder (hidden ones included), files with their bytes."""
    return {str(p.relative_to(folder)): (p.read_bytes() if p.is_file() else None) for p in sorted(folder.rglob("*"))}


def _finite_json(value, where: str) -> None:
    if isinstance(value, float):
        assert math.isfinite(value), f"{where}: {value}"
    elif isinstance(value, dict):
        for k, v in value.items():
            _finite_json(v, f"{where}.{k}")
    elif isinstance(value, list):
        for i, v in enumerate(value):
            _finite_json(v, f"{where}[{i}]")


def _bad_constant(name: str):
    raise AssertionError(f"non-finite JSON constant {name}")


def _finite_frame(frame: pd.DataFrame, where: str) -> None:
    for column in frame.columns:
        values = frame[column]
        if pd.api.types.is_bool_dtype(values) or pd.api.types.is_datetime64_any_dtype(values):
            continue
        if pd.api.types.is_numeric_dtype(values):
            x = values.to_numpy(dtype=float)
            assert not np.isinf(x).any(), f"{where}: column {column} holds inf"
            if column not in ABSENT_OK:
                assert not np.isnan(x).any(), f"{where}: column {column} holds NaN or an empty cell"
        else:
            text = values.dropna().astype(str).str.strip().str.lower()
            assert not text.isin(["nan", "inf", "-inf", "+inf", "infinity"]).any(), f"{where}: column {column}"


def check_finite_file(path: Path) -> None:
    """No NaN or inf in an output file (absent values only where the schema has them)."""
    head = path.read_bytes()[:8]
    suffix = ".json" if head[:1] == b"{" else ".png" if head == b"\x89PNG\r\n\x1a\n" else path.suffix.lower()
    if suffix == ".csv":
        _finite_frame(pd.read_csv(path), str(path))
    elif suffix in (".parquet", ".pq"):
        _finite_frame(pd.read_parquet(path), str(path))
    elif suffix == ".json":
        _finite_json(json.loads(path.read_text(), parse_constant=_bad_constant), str(path))
    elif suffix == ".toml":
        _finite_json(tomllib.loads(path.read_text()), str(path))
    elif suffix == ".html":
        text = re.sub(r"data:[\w/+.-]+;base64,[A-Za-z0-9+/=]+", "", path.read_text())
        assert not re.search(r"(?<![\w-])(nan|-?inf(inity)?)(?![\w-])", text, re.I), f"{path}: non-finite value"
    else:
        assert suffix in (".png", ".svg"), f"unexpected output {path}"


def check_rule(outcome: Outcome, folder: Path, before: dict, *, expect=(), replaceable=()) -> bool:
    """Issue 10's rule; whether the run succeeded. ``expect``: outputs a success must have written;
    ``replaceable``: existing files a success may replace (--force)."""
    assert "Traceback" not in outcome.err, outcome.err  # (a printed Python warning fails the line checks below)
    lines = outcome.err.splitlines()
    after = snapshot(folder)
    new = sorted(set(after) - set(before))
    changed = sorted(name for name, data in before.items() if after.get(name, b"gone") != data)
    assert not [n for n in new if any(part.startswith(".") for part in Path(n).parts)], f"hidden files: {new}"
    if outcome.code == 2:
        errors = [line for line in lines if ERROR.match(line)]
        assert len(errors) == 1 and lines[-1] == errors[0], outcome.err
        assert all(line.startswith("cvgnav: warning: ") for line in lines[:-1]), outcome.err
        assert not new and not changed, f"a refused run left {new} and changed {changed}"
        return False
    assert outcome.code == 0, f"exit status {outcome.code}: {outcome.err}"
    assert all(line.startswith("cvgnav: warning: ") for line in lines), outcome.err
    replaceable = {
        str(Path(p).relative_to(folder)) for p in replaceable if p is not None and Path(p).is_relative_to(folder)
    }
    assert set(changed) <= replaceable, f"inputs changed or removed: {sorted(set(changed) - replaceable)}"
    for path in expect:
        assert path.exists(), f"{path} missing after exit 0"
    for name in new + changed:
        if (folder / name).is_file():
            check_finite_file(folder / name)
    return True


HEADLINE = {"batch": ("figure_of_merit",), "lsq": ("damping_mismatch_per_s", "damping_mismatch_sigma_per_s"),
            "ekf": ("damping_mismatch_per_s", "damping_mismatch_sigma_per_s")}  # fmt: skip
"""Summary keys each method estimates on every log it accepts (DESIGN 5.2): a null there is a hidden NaN."""


def check_summary(path: Path, method: str) -> None:
    summary = json.loads(path.read_text())
    for key in HEADLINE.get(method, ()):
        assert isinstance(summary.get(key), (int, float)), f"{path}: {key} is {summary.get(key)!r} after exit 0"


def score(out: pd.DataFrame, truth: pd.DataFrame, case: Case) -> tuple[float, float | None]:
    """The corrected angle against the true case angle, rows matched on the original time.

    Returns the RMS error (deg) and the RMS of error / reported sigma after the first fifth (the
    filter's start), which is 1 for an honest sigma; None without a sigma column.
    """
    t = out["time_s"].to_numpy(dtype=float) + case.time_shift
    grid = truth["time_s"].to_numpy()
    i = np.clip(np.searchsorted(grid, t), 1, grid.size - 1)
    i = np.where(np.abs(grid[i - 1] - t) < np.abs(grid[i] - t), i - 1, i)
    assert np.all(np.abs(grid[i] - t) < 1e-5), "output times do not match the log's"
    error = out["corrected_angle_deg"].to_numpy(dtype=float) - truth["true_case_angle_deg"].to_numpy()[i]
    if "corrected_angle_sigma_deg" not in out:
        return float(np.sqrt(np.mean(error**2))), None
    with np.errstate(divide="ignore", invalid="ignore"):  # a zero sigma gives an infinite ratio: off, as it is
        z = (error / out["corrected_angle_sigma_deg"].to_numpy(dtype=float))[error.size // 5 :]
    return float(np.sqrt(np.mean(error**2))), float(np.sqrt(np.mean(z**2)))


def check_accuracy(out: pd.DataFrame, truth: pd.DataFrame, case: Case, clean: float) -> None:
    """A repaired log's answer: RMS within ACCURACY x the clean log's, and a sigma not 2x off."""
    rms, z = score(out, truth, case)
    assert rms <= ACCURACY * clean, f"exit 0 with corrected RMS {rms:.4g} deg, the clean log's {clean:.4g}"
    low, high = SIGMA_BAND
    assert z is None or low <= z <= high, f"the reported sigma is off: RMS of error/sigma {z:.3g} (1 if honest)"


def read_output(path: Path) -> pd.DataFrame:
    return pd.read_csv(path) if path.suffix == ".csv" else pd.read_parquet(path)


def fresh(tmp_path_factory) -> Path:
    return tmp_path_factory.mktemp("ex", numbered=True)


# --- corrupted logs ---------------------------------------------------------------------


@dataclass
class Case:
    """A log being corrupted: the frame to write and what is still known of its truth."""

    frame: pd.DataFrame
    truth_kept: bool = True
    time_shift: float = 0.0  # original time = written (or converted) time + time_shift
    datetime: str | None = None  # write time_s as timestamps: None, "naive" or a zone
    raw: bytes | None = None  # write these bytes instead of the frame
    flips: list = field(default_factory=list)  # (position fraction, bit) of bytes to flip once written
    duplicate: str | None = None  # write this column twice
    units: dict = field(default_factory=dict)  # column key -> unit: written so, with a --columns mapping


GLITCH_VALUES = ("+1000", "-1000", "+180", "1e300", "-1e300", "nan", "inf", "-inf", "-0.0", "1e-300", "1e9")
COLUMN = st.sampled_from(ANGLES)
FRACTION = st.floats(0.0, 1.0)
REPAIRABLE = st.one_of(  # faults a real logger makes, after which the truth is still in the file
    st.tuples(st.just("wrap"), COLUMN, st.sampled_from(["mod", "symmetric", "half"])),
    st.tuples(st.just("glitch"), COLUMN, FRACTION, st.sampled_from(GLITCH_VALUES)),
    st.tuples(st.just("gap"), FRACTION, st.floats(0.0, 0.2)),
    st.tuples(st.just("subsample"), st.floats(0.3, 0.95), st.integers(0, 99)),
    st.tuples(st.just("jitter"), st.sampled_from([1e-9, 1e-6, 1e-4, 2e-3]), st.integers(0, 99)),
    st.tuples(st.just("datetime"), st.sampled_from(["naive", "UTC", "Europe/Berlin"])),
    st.tuples(st.just("time_offset"), st.sampled_from([1e3, 1.7e9, -1e6])),
    st.tuples(st.just("dtype"), st.sampled_from(("time_s", *ANGLES)), st.sampled_from(["str", "f32"])),
    st.tuples(st.just("rename"), st.sampled_from(ANGLES), st.sampled_from(["space", "upper"])),
    st.tuples(st.just("extra"), st.sampled_from(["temperature_c", "note", "table_sigma_deg"]), st.just("text")),
    st.tuples(st.just("drop"), st.sampled_from(["table_angle_deg", "pattern_angle_deg"])),
    st.tuples(st.just("shuffle_columns"), st.integers(0, 99)),
    st.tuples(st.just("duplicate_row"), FRACTION),
    st.tuples(st.just("units"), st.sampled_from(["time", "gyro_angle", "table_angle", "pattern_angle"]), st.just("")),
    st.tuples(st.just("sigma"), st.sampled_from([0.001, 0.01, 0.05])),
)
EXTRA_NAMES = ["time_s.1", "Unnamed: 0", "table_sigma_deg"]  # a pandas-made name, an index column, a contract one
HARSH = st.one_of(  # faults that lose information or break the file
    st.tuples(st.just("glitches"), COLUMN, st.integers(2, 6), st.sampled_from(GLITCH_VALUES), st.integers(0, 99)),
    st.tuples(st.just("swap_times"), FRACTION),
    st.tuples(st.just("time_offset"), st.sampled_from([1e12, 1e13, 1e300])),
    st.tuples(st.just("dtype"), st.sampled_from(("time_s", *ANGLES)), st.sampled_from(["int", "bool"])),
    st.tuples(st.just("bad_cell"), st.sampled_from(("time_s", *ANGLES)), FRACTION, st.sampled_from(["abc", "", " "])),
    st.tuples(st.just("drop"), st.sampled_from(("time_s", "gyro_angle_deg"))),
    st.tuples(st.just("rename"), st.sampled_from(("time_s", *ANGLES)), st.just("short")),
    st.tuples(st.just("extra"), st.sampled_from(EXTRA_NAMES), st.sampled_from(["nan", "huge", "ints", "negative"])),
    st.tuples(st.just("duplicate_column"), st.sampled_from(("time_s", *ANGLES))),
    st.tuples(st.just("truncate"), st.sampled_from([0, 1, 2, 3, 5, 20, 100])),
    st.tuples(st.just("scale"), st.sampled_from(("time_s", *ANGLES)), st.sampled_from([1e300, 1e-300, 1e8, -1.0, 0.0])),
    st.tuples(st.just("nan_time"), FRACTION),
    st.tuples(st.just("file"), st.sampled_from(["empty", "header_only", "binary", "blank_lines"])),
    st.tuples(st.just("flip_byte"), FRACTION, st.integers(0, 7)),
)
OPS = st.integers(0, 2).flatmap(lambda i: HARSH if i == 0 else REPAIRABLE)


def _glitch_value(old: float, kind: str) -> float:
    return old + float(kind) if kind[0] == "+" or kind == "-1000" else float(kind)


def _numeric(frame: pd.DataFrame, column: str) -> bool:
    return column in frame and frame[column].dtype.kind in "fiu"


def apply_op(case: Case, op: tuple) -> None:  # noqa: C901 - one branch per fault, read as a table
    f, kind = case.frame, op[0]
    n = len(f)
    row = min(int(op[1] * n), n - 1) if kind in ("duplicate_row", "swap_times", "nan_time") and n else 0
    if kind == "wrap" and _numeric(f, op[1]):
        p = PERIOD[op[1]] if op[2] != "half" else PERIOD[op[1]] / 2
        x = f[op[1]].astype(float)
        f[op[1]] = np.mod(x + p / 2, p) - p / 2 if op[2] == "symmetric" else np.mod(x, p)
    elif kind in ("glitch", "glitches") and op[1] in f and n and pd.api.types.is_numeric_dtype(f[op[1]]):
        rows = [min(int(op[2] * n), n - 1)] if kind == "glitch" else np.random.default_rng(op[4]).choice(n, op[2])
        column = f[op[1]].astype(float).to_numpy().copy()
        for r in rows:
            column[r] = _glitch_value(column[r], op[3])
        f[op[1]] = column
    elif kind == "gap" and n > 4:
        start = int(op[1] * n)
        case.frame = f.drop(f.index[start : start + int(op[2] * n)])
    elif kind == "subsample" and n > 4:
        keep = np.random.default_rng(op[2]).random(n) < op[1]
        keep[0] = True  # the first sample stays: timestamps count from it
        case.frame = f[keep]
    elif kind == "jitter" and _numeric(f, "time_s"):
        f["time_s"] = f["time_s"] + np.random.default_rng(op[2]).uniform(-op[1], op[1], n)
        case.truth_kept &= op[1] <= 1e-6
    elif kind == "duplicate_row" and n:
        case.frame = pd.concat([f.iloc[: row + 1], f.iloc[row:]])
    elif kind == "swap_times" and "time_s" in f and 0 < row < n:
        t = f["time_s"].to_numpy().copy()
        t[row - 1], t[row] = t[row], t[row - 1]
        f["time_s"] = t
        case.truth_kept = False
    elif kind == "time_offset" and _numeric(f, "time_s"):
        f["time_s"] = f["time_s"].astype(float) + op[1]
        case.time_shift -= op[1]
        case.truth_kept &= abs(op[1]) <= 1e10
    elif kind == "datetime":
        case.datetime = op[1]
    elif kind == "dtype" and (_numeric(f, op[1]) or (op[1] in f and op[2] == "str")):
        x = f[op[1]]
        if op[2] == "str":
            f[op[1]] = x.map(repr).where(x.notna(), None)
        elif op[2] == "int":
            f[op[1]] = x.fillna(0).round().clip(-1e15, 1e15).astype(np.int64)
            case.truth_kept = False
        elif op[2] == "bool":
            f[op[1]] = x.fillna(0).astype(float) > 0
            case.truth_kept = False
        elif pd.api.types.is_numeric_dtype(x):
            with np.errstate(over="ignore"):  # 1e300 becomes inf in float32: the reader's business
                f[op[1]] = x.astype(np.float32)
            case.truth_kept &= op[1] != "time_s"  # float32 time steps of 0.002 s near 2 s: 1e-7 s spacing
    elif kind == "bad_cell" and op[1] in f and n:
        f[op[1]] = f[op[1]].astype(object)
        f.iloc[min(int(op[2] * n), n - 1), f.columns.get_loc(op[1])] = op[3]
    elif kind == "drop" and op[1] in f:
        case.frame = f.drop(columns=op[1])
    elif kind == "rename" and op[1] in f:
        new = {"upper": op[1].upper(), "space": f" {op[1]} ", "short": op[1].removesuffix("_deg").removesuffix("_s")}
        case.frame = f.rename(columns={op[1]: new[op[2]]})
        case.truth_kept &= op[2] == "space" or op[1] == "pattern_angle_deg"
    elif kind == "extra":
        values = {"text": "x", "nan": np.nan, "huge": 1e300, "ints": 7, "negative": -1.0}[op[2]]
        f[op[1]] = values
    elif kind == "duplicate_column":
        case.duplicate = op[1]
    elif kind == "truncate":
        case.frame = f.iloc[: op[1]]
        case.truth_kept = False
    elif kind == "scale" and _numeric(f, op[1]):
        f[op[1]] = f[op[1]].astype(float) * op[2]
        case.truth_kept = False
    elif kind == "nan_time" and _numeric(f, "time_s") and n:
        f["time_s"] = f["time_s"].astype(float)
        f.iloc[row, f.columns.get_loc("time_s")] = np.nan
    elif kind == "shuffle_columns":
        order = np.random.default_rng(op[1]).permutation(len(f.columns))
        case.frame = f.iloc[:, order]
    elif kind == "file":
        header = ",".join(map(str, f.columns)) + "\n"
        blank = header + "\n\n" + "\n".join(",".join(map(str, r)) for r in f.head(50).itertuples(index=False))
        case.raw = {"empty": b"", "header_only": header.encode(), "binary": bytes(range(256)) * 4,
                    "blank_lines": blank.encode()}[op[1]]  # fmt: skip
        case.truth_kept = False
    elif kind == "units":
        case.units[op[1]] = "ms" if op[1] == "time" else "rad"
        if op[1] == "time" and case.datetime:
            case.units[op[1]] = "datetime"
    elif kind == "sigma" and n:
        table = pd.to_numeric(f["table_angle_deg"], errors="coerce") if "table_angle_deg" in f else f.index * np.nan
        f["table_sigma_deg"] = np.where(np.isfinite(table), op[1], np.nan)
    elif kind == "flip_byte":
        case.flips.append(op[1:])
        case.truth_kept = False


def _timestamps(t: pd.Series, zone: str) -> pd.Series:
    stamps = pd.Timestamp("2026-03-29 00:59:59") + pd.to_timedelta(t.astype(float), unit="s")
    return stamps if zone == "naive" else stamps.dt.tz_localize(zone, nonexistent="shift_forward")


def write_case(case: Case, path: Path) -> None:
    if case.raw is not None:
        path.write_bytes(case.raw)
        return
    frame = case.frame.reset_index(drop=True)
    if case.datetime and _numeric(frame, "time_s") and len(frame) and np.nanmax(np.abs(frame["time_s"])) < 1e9:
        case.time_shift += float(frame["time_s"].iloc[0])  # timestamps become seconds from the first
        frame["time_s"] = _timestamps(frame["time_s"], case.datetime)
    mapping = []
    for key, unit in case.units.items():  # other names and units, and the mapping that undoes them
        column = {"time": "time_s"}.get(key, f"{key}_deg")
        if column in frame and (_numeric(frame, column) or unit == "datetime"):
            if unit in ("ms", "rad"):
                frame[column] = frame[column] * (1e3 if unit == "ms" else math.pi / 180)
            frame = frame.rename(columns={column: f"{key} [{unit}]"})
            mapping.append(f'{key} = {{ name = "{key} [{unit}]", unit = "{unit}" }}\n')
    if mapping:
        path.with_name("columns.toml").write_text("[columns]\n" + "".join(mapping))
    if case.duplicate in frame:
        frame = pd.concat([frame, frame[[case.duplicate]]], axis=1)
    if path.suffix == ".csv":
        frame.to_csv(path, index=False)
    else:
        import pyarrow as pa
        import pyarrow.parquet as pq

        columns = []
        for _, values in frame.items():  # by position: a duplicated name stays duplicated
            if values.dtype == object:
                values = values.map(lambda v: None if v is None else str(v))  # arrow needs one type
            columns.append(pa.Array.from_pandas(values))
        pq.write_table(pa.Table.from_arrays(columns, names=[str(c) for c in frame.columns]), path)
    if case.flips:
        data = bytearray(path.read_bytes())
        for where, bit in case.flips:
            data[min(int(where * len(data)), len(data) - 1)] ^= 1 << bit
        path.write_bytes(bytes(data))


SIDECARS = st.sampled_from(["keep", "keep", "keep", "drop", "garbage", "wrong_k", "nan_k", "huge_k", "no_gyro"])


def write_sidecar(b: Base, log: Path, kind: str) -> bool:
    """The simulator's sidecar beside the log, maybe damaged; whether k is still the true one."""
    meta = sidecar_paths(log)[0]
    data = json.loads(json.dumps(b.sidecar))
    k = data["gyro"]["resonator"]
    if kind == "drop":
        return True  # the seed gyro's k, which is the simulated one
    if kind == "garbage":
        meta.write_bytes(b'{"format": "cvgnav-sim/1", "gyro": {[')
        return True
    if kind in ("wrong_k", "nan_k", "huge_k"):
        k["bryan_factor"] = {"wrong_k": 0.5, "nan_k": float("nan"), "huge_k": 1e300}[kind]
    if kind == "no_gyro":
        del data["gyro"]
    meta.write_text(json.dumps(data))
    return kind != "wrong_k"


@settings(max_examples=_examples("logs"))
@given(
    name=st.sampled_from(sorted(BASES)),
    ops=st.lists(OPS, max_size=3),
    method=st.sampled_from(["batch", "lsq", "ekf", "ekf", "ekf-stream", "ekf-smooth"]),
    suffix=st.sampled_from([".csv", ".csv", ".parquet"]),
    out_suffix=st.sampled_from([".csv", ".parquet"]),
    sidecar=SIDECARS,
)
def test_corrupted_logs(tmp_path_factory, capsys, fuzz_examples, name, ops, method, suffix, out_suffix, sidecar):
    fuzz_examples.append("logs")
    _EXAMPLE["now"] = dict(name=name, ops=ops, suffix=suffix, sidecar=sidecar)
    for op in ops:
        event(f"op {op[0]}")
    folder = fresh(tmp_path_factory)
    b = base(name)
    case = Case(frame=b.frame.copy())
    for op in ops:
        apply_op(case, op)
    log = folder / f"run{suffix}"
    write_case(case, log)
    k_true = write_sidecar(b, log, sidecar)
    method, _, option = method.partition("-")
    extra = (f"--{option}",) if option else ()
    out, summary = folder / f"out{out_suffix}", folder / "summary.json"
    before = snapshot(folder)
    argv = ["correct", str(log), "--method", method, "--out", str(out), "--summary", str(summary), *extra]
    argv += ["--columns", str(folder / "columns.toml")] if (folder / "columns.toml").exists() else []
    outcome = run(argv, capsys)
    if not check_rule(outcome, folder, before, expect=(out, summary)):
        fuzz_examples.append("logs:refused")
        return
    fuzz_examples.append("logs:exit 0")
    check_summary(summary, method)
    if case.truth_kept and k_true and (method != "batch" or name in CONSTANT_BASES):
        rows = np.unique(case.frame.index)  # the rows gaps and subsampling left: their information is lost
        clean = clean_rms(tmp_path_factory.getbasetemp(), name, method, extra, capsys, rows)
        assert clean is not None or BASES[name][3] == "none" or len(rows) < len(b.frame), f"clean {name} refused"
        if clean is not None:  # a log without reference that gained some: no clean answer to hold it to
            fuzz_examples.append("logs:scored against truth")
            check_accuracy(read_output(out), b.truth, case, clean)
    shutil.rmtree(folder)


# --- parameter files and simulate command lines ------------------------------------------

WEIRD = ["0", "-1", "1e-300", "1e300", "1e308", "nan", "inf", "-inf", "abc", "", "1e9", "-0.0"]
SENSIBLE = st.one_of(st.floats(1e-6, 10.0).map(repr), st.sampled_from(["0.001", "0.05", "0.2", "1", "5"]))
NUMBER = st.integers(0, 3).flatmap(
    lambda i: st.sampled_from(WEIRD) if i == 0 else st.floats(-1e3, 1e3).map(repr) if i == 1 else SENSIBLE
)
TOML_VALUE = st.one_of(
    st.sampled_from("nan inf -inf 1e308 -1e308 1e-300 -1.0 0.0 1e6 true [1,2] {}".split() + ['"x"', "1" + "0" * 30]),
    st.floats(allow_nan=False, allow_infinity=False).map(repr),
)
SEED_TOML = tomllib.loads(SEED_GYRO.to_toml())
SECTION_KEY = st.sampled_from([(s, k) for s, keys in SEED_TOML.items() for k in keys])
TOML_EDITS = st.lists(
    st.one_of(
        st.tuples(st.just("set"), SECTION_KEY, TOML_VALUE),
        st.tuples(st.just("scale"), SECTION_KEY, st.sampled_from([1e-3, 0.5, 2.0, 1e3, -1.0])),
        st.tuples(st.just("delete"), SECTION_KEY),
        st.tuples(st.just("unknown"), SECTION_KEY),
        st.tuples(st.just("text"), st.sampled_from(["", "[resonator", "garbage = = 1", "\x00\xff"])),
    ),
    max_size=4,
)


def render_toml(edits: list) -> str:
    sections = {s: {k: repr(v) if isinstance(v, float) else json.dumps(v) for k, v in keys.items()}
                for s, keys in SEED_TOML.items()}  # fmt: skip
    tail = ""
    for edit in edits:
        if edit[0] == "text":
            tail += edit[1] + "\n"
            continue
        section, key = edit[1]
        if edit[0] == "set":
            sections[section][key] = edit[2]
        elif edit[0] == "scale" and key in sections[section]:
            sections[section][key] = repr(SEED_TOML[section][key] * edit[2])
        elif edit[0] == "delete":
            sections[section].pop(key, None)
        elif edit[0] == "unknown":
            sections[section][key + "_typo"] = "1.0"
    body = "".join(f"[{s}]\n" + "".join(f"{k} = {v}\n" for k, v in keys.items()) for s, keys in sections.items())
    return body + tail


PROFILES = st.one_of(
    st.sampled_from(
        "constant:180 steps:60,-120@0.2 sine:100,40,0.3 constant:0 steps:1@0 sine:1,2,0 steps:@1 "
        "constant: spiral:3 table".split()
    ),
    st.tuples(st.sampled_from(["constant:{}", "steps:{},{}@0.1", "sine:50,{},{}"]), NUMBER, NUMBER).map(
        lambda t: t[0].format(t[1], t[2])
    ),
)
REFERENCES = st.sampled_from(["all", "none", "0-0.5", "0.1-0.3,0.4-0.6", "0.5-0.2", "a-b", "0-nan", "-1-2", "0-1e300"])
SIM_NUMBERS = (
    "--theta0-deg --table-noise-deg --noise-deg --arw-deg-rt-h --quantization-deg --drift-deg-h "
    "--loop-bandwidth-hz --quadrature-ratio --bryan-factor --effort-noise --actuator-gain-error"
).split()
TEMPERATURES = "constant:30 ramp:20,40@1 sine:25,5,0.5 ramp: constant:nan sine:25,5,0 kelvin:3".split()
SIM_FLAGS = st.lists(
    st.one_of(
        st.tuples(st.sampled_from(SIM_NUMBERS), NUMBER),
        st.tuples(st.sampled_from(["--amplitude-control", "--quadrature-control"]), st.sampled_from(["loop", "off"])),
        st.tuples(st.just("--seed"), st.sampled_from(["0", "7", "-1", str(2**63), "abc", "1e3"])),
        st.tuples(st.just("--reference"), REFERENCES),
        st.tuples(st.sampled_from(["--stationary", "--efforts"])),
        st.tuples(st.just("--virtual-rate"), st.sampled_from(["constant:5", "sine:0,20,0.5", "steps:10,-10@0.2"])),
        st.tuples(st.just("--virtual-rate"), PROFILES.filter(lambda p: p != "table")),
        st.tuples(st.just("--temperature"), st.sampled_from(TEMPERATURES)),
    ),
    max_size=4,
)
RATE_TABLE = st.lists(st.tuples(st.floats(-1, 5).map(repr) | st.sampled_from(WEIRD), NUMBER), max_size=5)


def write_rate_table(path: Path, rows: list, column: str) -> None:
    path.write_text(f"time_s,{column}\n" + "".join(f"{t},{r}\n" for t, r in rows))


@settings(max_examples=_examples("params"))
@given(
    edits=TOML_EDITS,
    use_params=st.booleans(),
    duration=st.sampled_from(["0.05", "0.4", "1"] * 3 + ["0", "-1", "nan", "1e308", "1e-300", "abc"]),
    rate=st.sampled_from(["100", "500", "1000"] * 3 + ["0", "nan", "1e308", "-5"]),
    profile=PROFILES,
    table=RATE_TABLE,
    table_column=st.sampled_from(["rate_deg_s", "angle_deg", "rate"]),
    flags=SIM_FLAGS,
    fast=st.integers(0, 9),
    then=st.sampled_from([None, "lsq", "ekf", "ekf", "batch", "params"]),
    out_name=st.sampled_from(["sim.csv", "sim.csv", "sim.parquet", "sim.txt", "missing/sim.csv", "profile.csv"]),
)
def test_parameter_files_and_simulate(tmp_path_factory, capsys, fuzz_examples, edits, use_params, duration, rate,
                                      profile, table, table_column, flags, fast, then, out_name):  # fmt: skip
    fuzz_examples.append("simulate")
    folder = fresh(tmp_path_factory)
    params = folder / "gyro.toml"
    params.write_text(render_toml(edits), encoding="utf-8", errors="surrogateescape")
    if profile == "table":
        profile = str(folder / "profile.csv")
        write_rate_table(folder / "profile.csv", table, table_column)
    out = folder / out_name
    argv = ["simulate", "--duration", duration, "--sample-rate", rate, "--profile", profile, "--out", str(out)]
    argv += [item for flag in flags for item in flag] + (["--params", str(params)] if use_params else [])
    if fast == 0 and not use_params and duration in ("0.05", "0") and rate in ("100", "500"):
        argv += ["--model", "fast"]  # 0.05 s of the fast model: a million steps at most
    before = snapshot(folder)
    if not check_rule(run(argv, capsys), folder, before, expect=(out,)):
        fuzz_examples.append("simulate:refused")
        return
    fuzz_examples.append("simulate:exit 0")
    if then == "params":
        before = snapshot(folder)
        outcome = run(["params", "--params", str(params), "--write", str(folder / "copy.toml")], capsys)
        check_rule(outcome, folder, before)
        outcome = run(["params", "--params", str(params)], capsys)
        assert outcome.code in (0, 2) and not re.search(r"\b(nan|inf)\b", outcome.out, re.I), outcome
    elif then:
        before = snapshot(folder)
        argv = [
            "correct",
            str(out),
            "--method",
            then,
            "--out",
            str(folder / "c.csv"),
            "--summary",
            str(folder / "c.json"),
        ]
        outcome = run(argv, capsys)
        ok = check_rule(outcome, folder, before)
        fuzz_examples.append("simulate:corrected " + ("exit 0" if ok else "refused"))
        truth = sidecar_paths(out)[1]
        if ok and then == "ekf" and truth.exists() and not re.search("not to be trusted|not reliable", outcome.err):
            # a filter that raises no doubt about itself must report an honest sigma (against the truth)
            fuzz_examples.append("simulate:sigma checked")
            truth = pd.read_csv(truth) if truth.suffix == ".csv" else pd.read_parquet(truth)
            _, z = score(pd.read_csv(folder / "c.csv"), truth, Case(frame=truth))
            assert z is None or SIGMA_BAND[0] <= z <= SIGMA_BAND[1], f"RMS error/sigma {z:.3g} with no warning"
    shutil.rmtree(folder)


# --- calibrations -----------------------------------------------------------------------

_CALIBRATIONS: dict[str, dict] = {}


def calibration(method: str, folder: Path, capsys) -> dict:
    """A valid calibration saved by ``correct --save-calibration`` on the clean varying-rate log (made once)."""
    if method not in _CALIBRATIONS:
        work = Path(tempfile.mkdtemp(prefix="cal-", dir=folder))
        log = work / "run.csv"
        base("sine").frame.to_csv(log, index=False)
        argv = ["correct", str(log), "--method", method, "--out", str(work / "o.csv"), "--summary",
                str(work / "s.json"), "--save-calibration", str(work / "cal.json")]  # fmt: skip
        assert run(argv, capsys).code == 0
        _CALIBRATIONS[method] = json.loads((work / "cal.json").read_text())
        shutil.rmtree(work)
    return json.loads(json.dumps(_CALIBRATIONS[method]))


META_KEYS = ("created_utc", "source_log", "source_log_sha256", "summary")
"""Keys that record where a calibration came from: changing them cannot change an answer."""
CAL_VALUES = st.sampled_from([1e300, -1e300, math.nan, math.inf, "text", None, [], {}, -1.0, 0.0, True, 1e-300, 7])
CAL_KEYS = st.sampled_from(["format", "version", "method", "bryan_factor", "theta_reference", "readout_noise_deg",
                            "states", "units", "estimate", "covariance", "filter_settings", *META_KEYS])  # fmt: skip
EXTREME = st.sampled_from([1e300, -1e300, math.nan, math.inf, 1e-300, 0.0, -1.0, 1e3, 0.5, 1e-2, 1e150])
NUMERIC_EDIT = st.one_of(  # the calibration's numbers: what a bad one most likely gets wrong
    st.tuples(st.just("estimate"), st.integers(0, 3), EXTREME | st.floats(-1.0, 1.0)),
    st.tuples(st.just("covariance"), st.integers(0, 3), st.integers(0, 3), EXTREME | st.floats(-1.0, 1.0)),
    st.tuples(st.just("set"), st.sampled_from(["bryan_factor", "readout_noise_deg"]), EXTREME),
    st.tuples(
        st.just("setting"), st.sampled_from(["readout_noise_deg", "table_noise_deg", "angle_prior_sigma_deg"]), EXTREME
    ),
)
OTHER_EDIT = st.one_of(
    st.tuples(st.just("set"), CAL_KEYS, CAL_VALUES),
    st.tuples(st.just("delete"), CAL_KEYS),
    st.tuples(st.just("setting"), st.sampled_from(["harmonic4", "typo"]), CAL_VALUES),
    st.tuples(st.just("shape"), st.sampled_from(["drop_state", "add_state", "asymmetric", "flat"])),
    st.tuples(st.just("text"), st.sampled_from(["", "{", "[]", "null", "\ufeff{}"])),
)
CAL_EDITS = st.lists(st.integers(0, 2).flatmap(lambda i: OTHER_EDIT if i == 0 else NUMERIC_EDIT), max_size=2)


def edit_calibration(data: dict, edits: list) -> tuple[str, bool]:
    """The calibration file's text after the edits, and whether its numbers are still the true ones."""
    kept = True
    for edit in edits:
        kind = edit[0]
        if kind == "text":
            return edit[1], False
        if kind == "set":
            data[edit[1]] = edit[2]
        elif kind == "delete":
            data.pop(edit[1], None)
        elif kind == "estimate" and isinstance(data.get("estimate"), list) and edit[1] < len(data["estimate"]):
            data["estimate"][edit[1]] = edit[2]
        elif kind == "covariance" and isinstance(data.get("covariance"), list) and edit[1] < len(data["covariance"]):
            row = data["covariance"][edit[1]]
            if isinstance(row, list) and edit[2] < len(row):
                row[edit[2]] = edit[3]
        elif kind == "setting" and isinstance(data.get("filter_settings"), dict):
            data["filter_settings"][edit[1]] = edit[2]
        elif kind == "shape" and all(isinstance(data.get(k), list) for k in ("states", "estimate", "covariance")):
            if edit[1] == "drop_state":
                data["states"], data["estimate"] = data["states"][:-1], data["estimate"][:-1]
                data["covariance"] = [row[:-1] if isinstance(row, list) else row for row in data["covariance"][:-1]]
            elif edit[1] == "add_state":
                data["states"].append("bogus")
                data["estimate"].append(0.0)
            elif edit[1] == "asymmetric" and len(data["covariance"]) > 1 and isinstance(data["covariance"][0], list):
                data["covariance"][0][1] = -1.0
            else:
                data["covariance"] = [0.0] * len(data["estimate"])
        kept &= (kind in ("set", "delete") and edit[1] in META_KEYS) or (kind == "setting" and edit[1] == "typo")
    return json.dumps(data, allow_nan=True), kept


@settings(max_examples=_examples("calibrations"))
@given(
    method=st.sampled_from(["ekf", "lsq"]),
    run_method=st.sampled_from(["ekf", "ekf", "lsq", "batch"]),
    name=st.sampled_from(["noref", "noref", "sine"]),
    edits=CAL_EDITS,
    inflation=st.sampled_from([None, None, "2", "1e-300", "1e200", "nan", "0"]),
    option=st.sampled_from(
        [(), (), ("--stream",), ("--smooth",), ("--save-calibration", "SAME"), ("--save-calibration", "new.json")]
    ),
)
def test_calibration_files(tmp_path_factory, capsys, fuzz_examples, method, run_method, name, edits, inflation, option):
    fuzz_examples.append("calibrations")
    folder = fresh(tmp_path_factory)
    text, kept = edit_calibration(calibration(method, tmp_path_factory.getbasetemp(), capsys), edits)
    cal = folder / "cal.json"
    cal.write_text(text)
    log = folder / "run.csv"
    base(name).frame.to_csv(log, index=False)
    out, summary = folder / "out.csv", folder / "summary.json"
    argv = ["correct", str(log), "--method", run_method, "--out", str(out), "--summary", str(summary), "--calibration",
            str(cal), *(str(cal) if item == "SAME" else str(folder / item) if item.endswith(".json") else item
                        for item in option)]  # fmt: skip
    argv += ["--calibration-inflation", inflation] if inflation else []
    before = snapshot(folder)
    outcome = run(argv, capsys)
    if not check_rule(outcome, folder, before, expect=(out, summary)):
        fuzz_examples.append("calibrations:refused")
        return
    fuzz_examples.append("calibrations:exit 0")
    check_summary(summary, run_method)
    clean = clean_rms(tmp_path_factory.getbasetemp(), "sine", "ekf", (), capsys)
    if (kept and inflation in (None, "2")) or (name == "sine" and run_method == "ekf"):
        # a true calibration, or any the filter refined on reference samples: the answer must hold
        fuzz_examples.append("calibrations:scored against truth")
        check_accuracy(read_output(out), base(name).truth, Case(frame=base(name).frame), clean)
    shutil.rmtree(folder)


# --- correct and compare command lines ---------------------------------------------------

EKF_KEYS = ["readout_noise_deg", "table_noise_deg", "angle_random_walk_deg_per_rt_h",
            "damping_mismatch_walk_per_s_per_rt_h", "drift_walk_deg_per_h_per_rt_h", "angle_prior_sigma_deg",
            "damping_mismatch_prior_sigma_per_s", "drift_prior_sigma_deg_per_h", "harmonic4",
            "estimate_bryan_factor_error", "bryan_factor_error_prior_sigma", "lock_in_window_s", "lock_in_margin",
            "gate_probability", "gate_max_consecutive", "bogus", ""]  # fmt: skip
EKF_PAIRS = st.lists(
    st.tuples(
        st.sampled_from(EKF_KEYS),
        st.integers(0, 4).flatmap(
            lambda i: st.sampled_from(["true", "false", "maybe", "1e300"]) if i == 0 else SENSIBLE if i < 3 else NUMBER
        ),
    ).map("=".join),
    max_size=3,
)
TARGETS = {  # where an output goes: plain names, the inputs (any spelling), and places that cannot hold a file
    "out": ["out.csv", "out.csv", "out.parquet", "LOG", "ALIAS", "LINK", "META", "TRUTH", "missing/out.csv",
            "folder", "out.txt", "existing.csv", "DANGLING", "OTHER"],
    "summary": ["s.json", "s.json", "out.csv", "LOG", "META", "LINK", "missing/s.json", "existing.csv", "DANGLING"],
    "calibration": [None, None, "cal.json", "s.json", "LOG", "ALIAS", "existing.csv", "OTHER"],
}  # fmt: skip
STREAM_OPTIONS = [()] * 6 + [("--stream",)] * 2 + [
    ("--stream", "--chunk-rows", "7"), ("--stream", "--chunk-rows", "0"), ("--chunk-rows", "1e3")]  # fmt: skip
PROTECTED = ("LOG", "ALIAS", "LINK", "META", "TRUTH")  # the input log and its sidecars, by any name


@settings(max_examples=_examples("commands"))
@given(
    command=st.sampled_from(["correct", "correct", "correct", "compare"]),
    name=st.sampled_from(["constant", "steps", "noref"]),
    suffix=st.sampled_from([".csv", ".parquet"]),
    method=st.sampled_from(["batch", "batch", "lsq", "lsq", "lsq", "ekf", "ekf", "ekf", "ekf", "ekf", "kalman"]),
    bryan=st.sampled_from([None] * 8 + ["0.38", "0.5", "1e-300", "1e300", "0", "nan", "x"]),
    ekf=EKF_PAIRS,
    inflation=st.sampled_from([None] * 6 + ["2", "1e200", "0"]),
    stream=st.sampled_from(STREAM_OPTIONS),
    smooth=st.sampled_from([False, False, False, True]),
    targets=st.tuples(*(st.sampled_from(choices) for choices in TARGETS.values())),
    force=st.booleans(),
    plot=st.integers(0, 15),
    tidy=st.booleans(),
)
def test_command_lines(tmp_path_factory, capsys, fuzz_examples, command, name, suffix, method, bryan, ekf, inflation,
                       stream, smooth, targets, force, plot, tidy):  # fmt: skip
    fuzz_examples.append("commands")
    if tidy:  # half the examples: only choices that make sense together, so that the runs get far
        method = method if method != "kalman" else "ekf"
        bryan = bryan if bryan in (None, "0.38", "0.5") else None
        ekf = [p for p in ekf if p.partition("=")[0] in EKF_KEYS[:-2] and 0 < (_float(p.partition("=")[2]) or 0) < 1]
        ekf = ekf if method == "ekf" or command == "compare" else []
        inflation, targets = None, ("out.csv", "s.json", targets[2] if targets[2] in (None, "cal.json") else None)
        stream = stream if method == "ekf" and "0" not in stream and "--stream" in stream else ()
        smooth = smooth and method == "ekf" and not stream
        targets = targets if method != "batch" else targets[:2] + (None,)
    folder = fresh(tmp_path_factory)
    b = base(name)
    log = folder / f"run{suffix}"
    write_case(Case(frame=b.frame.copy()), log)
    write_sidecar(b, log, "keep")
    other = log.with_suffix(".parquet" if suffix == ".csv" else ".csv")  # a log of the same stem, with sidecars
    write_case(Case(frame=b.frame.copy()), other)
    write_sidecar(b, other, "keep")
    (folder / "existing.csv").write_text("time_s\n0\n")
    (folder / "folder").mkdir()
    (folder / "sub").mkdir()
    (folder / "link.csv").symlink_to(log.name)
    (folder / "dangling.csv").symlink_to("nowhere.csv")
    names = {"LOG": log, "ALIAS": folder / "sub" / ".." / log.name, "LINK": folder / "link.csv",
             "META": sidecar_paths(log)[0], "TRUTH": sidecar_paths(log)[1], "DANGLING": folder / "dangling.csv",
             "OTHER": other}  # fmt: skip
    out, summary, cal = (None if t is None else names.get(t, folder / str(t)) for t in targets)
    argv = [command, str(log)] + (["--bryan-factor", bryan] if bryan else [])
    argv += [item for pair in ekf for item in ("--ekf", pair)]
    if command == "correct":
        argv += ["--method", method, "--out", str(out), "--summary", str(summary), *stream]
        argv += (["--smooth"] if smooth else []) + (["--save-calibration", str(cal)] if cal else [])
        argv += ["--calibration-inflation", inflation] if inflation else []
    elif plot == 0:
        argv += ["--plot", str(out)]  # a figure costs half a second: one example in 16
    argv += ["--force"] if force else []
    before = snapshot(folder)
    outcome = run(argv, capsys)
    inputs = [names[key] for key in PROTECTED]
    replaceable = [p for p in (out, summary, cal) if force and p is not None and p not in inputs]
    ok = check_rule(outcome, folder, before, replaceable=replaceable)
    fuzz_examples.append(f"commands:{command} " + ("exit 0" if ok else "refused"))
    if ok and command == "compare":
        assert not re.search(r"(?<![\w-])(nan|-?inf)(?![\w-])", outcome.out, re.I), outcome.out
    shutil.rmtree(folder)


# --- the expensive commands: report, figures ---------------------------------------------


@settings(max_examples=_examples("expensive"))
@given(
    name=st.sampled_from(sorted(BASES)),
    ops=st.lists(REPAIRABLE, max_size=2),
    command=st.sampled_from(["report", "report", "plots", "compare"]),
    bryan=st.sampled_from([None, None, "0.38", "1e-300", "5"]),
)
def test_reports_and_figures(tmp_path_factory, capsys, fuzz_examples, name, ops, command, bryan):
    fuzz_examples.append("expensive")
    folder = fresh(tmp_path_factory)
    b = base(name)
    case = Case(frame=b.frame.copy())
    for op in ops:
        apply_op(case, op)
    log = folder / "run.csv"
    write_case(case, log)
    write_sidecar(b, log, "keep")
    argv = {
        "report": ["report", str(log), "--out", str(folder / "report.html")],
        "plots": ["correct", str(log), "--method", "batch", "--out", str(folder / "o.csv"), "--summary",
                  str(folder / "s.json"), "--plots", str(folder / "figures")],
        "compare": ["compare", str(log), "--plot", str(folder / "compare.png")],
    }[command] + (["--bryan-factor", bryan] if bryan else [])  # fmt: skip
    before = snapshot(folder)
    fuzz_examples.append(
        f"expensive:{command} " + ("exit 0" if check_rule(run(argv, capsys), folder, before) else "refused")
    )
    shutil.rmtree(folder)


# --- the known bugs, reproduced ------------------------------------------------------------


@pytest.mark.parametrize(
    "key",
    [pytest.param(key, marks=pytest.mark.xfail(strict=True, reason=bug["reason"])) for key, bug in KNOWN_BUGS.items()],
)
def test_known_bugs(tmp_path, tmp_path_factory, capsys, key):
    """Each fault the fuzz steps around, reproduced: it breaks the rule (xfail until it is fixed)."""
    bug = KNOWN_BUGS[key]
    b = base(bug.get("base", "sine"))
    case = Case(frame=b.frame.copy())
    for op in bug.get("ops", ()):
        apply_op(case, op)
    log = tmp_path / "run.csv"
    write_case(case, log)
    write_sidecar(b, log, "keep")
    if "calibration" in bug:
        text, _ = edit_calibration(calibration("ekf", tmp_path_factory.getbasetemp(), capsys), bug["calibration"])
        (tmp_path / "cal.json").write_text(text)
    names = {"LOG": str(log), "CAL": str(tmp_path / "cal.json")}
    argv = [names.get(a, str(tmp_path / a) if a.endswith((".csv", ".json")) else a) for a in bug["argv"]]
    before = snapshot(tmp_path)
    with warnings.catch_warnings():  # what a user sees: warnings printed on stderr, not raised
        warnings.simplefilter("always")
        warnings.showwarning = lambda *args, **kwargs: sys.stderr.write(warnings.formatwarning(*args[:4]))
        outcome = run(argv, capsys)
    ok = check_rule(outcome, tmp_path, before)
    assert ok or not bug.get("succeeds"), f"a clean log was refused: {outcome.err}"
    if ok and argv[0] == "correct":
        check_summary(tmp_path / "s.json", argv[argv.index("--method") + 1])
    if ok and argv[0] == "correct" and case.truth_kept:
        clean = clean_rms(tmp_path, bug.get("base", "sine"), argv[argv.index("--method") + 1], (), capsys)
        check_accuracy(read_output(tmp_path / "o.csv"), b.truth, case, clean)


# --- a few as real processes -------------------------------------------------------------

CORRECT = ["correct", "LOG", "--out", "o.csv", "--summary", "s.json", "--method"]


@pytest.mark.parametrize(
    "argv, ops",
    [
        ([*CORRECT, "ekf"], [("wrap", "gyro_angle_deg", "mod"), ("glitch", "table_angle_deg", 0.5, "+1000")]),
        ([*CORRECT, "lsq"], [("glitch", "gyro_angle_deg", 0.3, "1e300")]),
        ([*CORRECT, "ekf", "--stream"], [("datetime", "UTC"), ("wrap", "table_angle_deg", "symmetric")]),
        ([*CORRECT, "ekf", "--ekf", "readout_noise_deg=1e300"], []),
        ([*CORRECT, "batch"], [("file", "binary")]),
        (["simulate", "--profile", "constant:nan", "--duration", "1", "--out", "sim.csv"], []),
    ],
)
def test_as_real_processes(tmp_path, argv, ops):
    b = base("sine")
    case = Case(frame=b.frame.copy())
    for op in ops:
        apply_op(case, op)
    log = tmp_path / "run.csv"
    write_case(case, log)
    argv = [
        str(log) if a == "LOG" else str(tmp_path / a) if a.endswith((".csv", ".json", ".parquet")) else a for a in argv
    ]
    before = snapshot(tmp_path)
    proc = subprocess.run([sys.executable, "-m", "cvgnav.cli", *argv], capture_output=True, text=True, timeout=300)
    ok = check_rule(Outcome(proc.returncode, proc.stdout, proc.stderr), tmp_path, before)
    if ok and case.truth_kept and argv[0] == "correct":
        out = next(p for p in tmp_path.iterdir() if p.name.startswith("o."))
        check_accuracy(
            read_output(out), b.truth, case, clean_rms(tmp_path, "sine", argv[argv.index("--method") + 1], (), None)
        )
