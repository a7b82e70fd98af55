"""The repairer's fast paths against its full path (issue 13): the same rows, repairs, warnings and refusals.

Two fast paths, each with a switch: the compiled sampling of the block
statistics (:data:`cvgnav.repair_blocks.COMPILED`) and the clean-column test
that skips the glitch and wrap search (:attr:`cvgnav.repair.LogRepairer.clean_path`).
Every generated log is repaired with both switches on and both off, on the
same chunks and blocks; the outputs must be the same to the bit (NaN where
NaN), and so must what was said or refused. The logs: steady or changing
rates, noise or none, wraps, glitches (single, pairs, out of range),
time gaps and jitter, NaN table segments, tiny blocks and chunks.
"""

import numpy as np
import pandas as pd
import pytest
from hypothesis import HealthCheck, event, given, settings
from hypothesis import strategies as st

import cvgnav.repair as repair
import cvgnav.repair_blocks as repair_blocks
from cvgnav.errors import InputError
from cvgnav.logio import LogChunks
from cvgnav.params import SEED_GYRO

PERIOD = {"gyro_angle_deg": 360.0, "table_angle_deg": 360.0, "pattern_angle_deg": 180.0}


def _log(
    seed: int,
    n: int,
    *,
    rate: float,
    noise: float,
    wrap: bool,
    glitches: int,
    pairs: bool,
    gaps: bool,
    nan_table: bool,
    jitter: bool,
    huge: bool,
    pattern: bool,
) -> pd.DataFrame:
    """A turntable log of n rows from a seed and the faults asked for."""
    rng = np.random.default_rng(seed)
    dt = np.full(n, 0.002)
    if jitter:
        dt *= 1 + 0.3 * rng.random(n)
    if gaps and n > 4:
        dt[rng.integers(1, n, size=2)] *= rng.choice([3.0, 60.0, 900.0])
    t = np.cumsum(dt) - dt[0]
    w = np.full(n, rate)
    if n > 10 and rng.random() < 0.5:  # a rate change somewhere
        w[rng.integers(0, n) :] = rate * rng.choice([0.0, -1.0, 1.3, 1.8, 3.0])
    table = np.r_[0.0, np.cumsum(w[1:] * np.diff(t))] if n > 1 else np.zeros(n)
    gyro = table + noise * rng.standard_normal(n)
    columns = {"time_s": t, "gyro_angle_deg": gyro, "table_angle_deg": table.copy()}
    if pattern:
        columns["pattern_angle_deg"] = -0.3 * gyro + noise * rng.standard_normal(n)
    if wrap:
        for c in columns:
            if c != "time_s" and rng.random() < 0.7:
                P = PERIOD[c]
                columns[c] = (columns[c] + P / 2) % P - P / 2
    for _ in range(glitches):
        c = str(rng.choice([c for c in columns if c != "time_s"]))
        i = int(rng.integers(0, n))
        step = abs(rate) * 0.002 + 4 * noise  # about the step bound: spikes just inside and just beyond it
        columns[c][i] += rng.choice([500.0, -500.0, 90.0, 1e6]) if rng.random() < 0.5 else step * rng.uniform(-6, 6)
        if pairs and i + 1 < n:
            columns[c][i + 1] += 500.0
    if huge:
        columns["table_angle_deg"][int(rng.integers(0, n))] = 5e9
    if nan_table and n > 3:
        for _ in range(int(rng.integers(1, 4))):
            a = int(rng.integers(0, n))
            columns["table_angle_deg"][a : a + int(rng.integers(1, max(2, n // 3)))] = np.nan
    return pd.DataFrame(columns)


def _repair(frame: pd.DataFrame, chunk: int, block_rows: int, params, fast: bool, monkeypatch):
    """Repaired frame, repairs, counts, skipped rows, or the refusal; the fast paths on or off."""
    monkeypatch.setattr(repair_blocks, "COMPILED", fast)
    monkeypatch.setattr(repair.LogRepairer, "clean_path", fast)
    repairer = repair.LogRepairer("log", params=params, block_rows=block_rows)
    out = []
    try:
        for start in range(0, len(frame), chunk):
            out += repairer.feed(frame.iloc[start : start + chunk])
        out += repairer.finish()
    except InputError as exc:
        return ("refused", str(exc))
    joined = pd.concat(out) if out else frame.iloc[:0]
    return joined, repairer.repairs, repairer.counts, repairer.skipped_rows


def _same(a, b):
    refused = [isinstance(r[0], str) for r in (a, b)]
    if any(refused):
        assert a == b
        return
    pd.testing.assert_frame_equal(a[0], b[0], check_exact=True)
    for c in a[0].columns:  # to the bit: the sign of a zero too
        assert a[0][c].to_numpy().tobytes() == b[0][c].to_numpy().tobytes(), c
    assert a[1:] == b[1:]


@settings(max_examples=150, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(
    seed=st.integers(0, 2**32 - 1),
    n=st.integers(1, 1400),
    rate=st.sampled_from([0.0, 5.0, 180.0, 400.0, 3000.0]),
    noise=st.sampled_from([0.0, 1e-3, 0.05, 0.5]),
    wrap=st.booleans(),
    glitches=st.integers(0, 3),
    pairs=st.booleans(),
    gaps=st.booleans(),
    nan_table=st.booleans(),
    jitter=st.booleans(),
    huge=st.sampled_from([False] * 5 + [True]),
    pattern=st.booleans(),
    chunk=st.integers(1, 800),
    block_rows=st.sampled_from([52, 53, 80, 200, 511, 100_000]),
    seed_gyro=st.booleans(),
)
def test_the_fast_paths_decide_as_the_full_path(
    monkeypatch,
    seed,
    n,
    rate,
    noise,
    wrap,
    glitches,
    pairs,
    gaps,
    nan_table,
    jitter,
    huge,
    pattern,
    chunk,
    block_rows,
    seed_gyro,
):
    frame = _log(
        seed,
        n,
        rate=rate,
        noise=noise,
        wrap=wrap,
        glitches=glitches,
        pairs=pairs,
        gaps=gaps,
        nan_table=nan_table,
        jitter=jitter,
        huge=huge,
        pattern=pattern,
    )
    params = SEED_GYRO if seed_gyro else None
    full = _repair(frame, chunk, block_rows, params, False, monkeypatch)
    fast = _repair(frame, chunk, block_rows, params, True, monkeypatch)
    _same(full, fast)
    event("refused" if isinstance(fast[0], str) else "repaired" if fast[1] else "nothing to repair")


def test_the_clean_path_is_taken_and_skips_the_search(monkeypatch):
    """On a clean, steadily turning log every block of every column is found clean; one glitch is not."""
    frame = _log(
        7,
        5000,
        rate=180.0,
        noise=0.05,
        wrap=False,
        glitches=0,
        pairs=False,
        gaps=False,
        nan_table=False,
        jitter=False,
        huge=False,
        pattern=True,
    )
    taken = []
    real = repair.LogRepairer._clean
    monkeypatch.setattr(repair.LogRepairer, "_clean", lambda self, *a: taken.append(real(self, *a)) or taken[-1])
    searched = []
    outliers = repair.LogRepairer._outliers
    monkeypatch.setattr(repair.LogRepairer, "_outliers", lambda self, *a: searched.append(1) or outliers(self, *a))
    result = _repair(frame, 1000, 500, None, True, monkeypatch)
    assert len(taken) == 3 * 10 and all(taken) and not searched
    assert result[1] == () and result[3] == ()
    frame.loc[2222, "gyro_angle_deg"] += 500.0  # one glitch: that block of that column is searched
    taken.clear()
    result = _repair(frame, 1000, 500, None, True, monkeypatch)
    assert taken.count(False) == 1 and len(searched) == 1 and result[3] == (2223,)


def test_a_carried_turn_is_kept_by_the_clean_path(monkeypatch):
    """A column that wrapped in an early block keeps its turns in the clean blocks after it, as the full path."""
    n = 3000
    t = np.arange(n) * 0.002
    gyro = np.where(t < 0.5, 179.0 + 10 * t, 184.0 + 0.1 * (t - 0.5))  # crosses +180 once, then creeps
    frame = pd.DataFrame({"time_s": t, "gyro_angle_deg": (gyro + 180.0) % 360.0 - 180.0})
    full = _repair(frame, 700, 300, None, False, monkeypatch)
    fast = _repair(frame, 700, 300, None, True, monkeypatch)
    _same(full, fast)
    assert fast[2]["unwrapped_gyro_angle"] == 1
    np.testing.assert_allclose(fast[0]["gyro_angle_deg"].to_numpy(), gyro - 360.0 * (gyro[0] > 180), atol=1e-9)


@pytest.mark.parametrize("fast", [False, True])
def test_a_parquet_log_reads_the_same_both_ways(tmp_path, monkeypatch, fast):
    """Through the file reader (Parquet, a NaN table segment, a wrap, a glitch) the chunks equal the full path's."""
    frame = _log(
        2,
        4000,
        rate=180.0,
        noise=0.05,
        wrap=True,
        glitches=1,
        pairs=False,
        gaps=True,
        nan_table=True,
        jitter=True,
        huge=False,
        pattern=True,
    )
    path = tmp_path / "log.parquet"
    frame.to_parquet(path, index=False)
    monkeypatch.setattr(repair_blocks, "COMPILED", False)
    monkeypatch.setattr(repair.LogRepairer, "clean_path", False)
    full = LogChunks(path, 999, params=None, block_rows=300)
    want = pd.concat(list(full))
    monkeypatch.setattr(repair_blocks, "COMPILED", fast)
    monkeypatch.setattr(repair.LogRepairer, "clean_path", fast)
    chunks = LogChunks(path, 999, params=None, block_rows=300)
    got = pd.concat(list(chunks))
    pd.testing.assert_frame_equal(got, want, check_exact=True)
    assert chunks.repairs == full.repairs and chunks.repair_counts == full.repair_counts
    assert chunks.repair_counts["skipped_glitches"] == 1 and chunks.repair_counts["unwrapped_gyro_angle"] > 0
