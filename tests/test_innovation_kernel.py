"""The consistency test's compiled per-chunk pass against numpy's, bit for bit (issue 13)."""

from __future__ import annotations

import numpy as np
import pytest

from cvgnav.innovation_kernel import lag_sums, square_sum, updates
from cvgnav.innovations import MAX_LAG, WINDOW_MAX, InnovationMonitor, _windows_of


def chunk(rng: np.random.Generator, n: int = 3000) -> dict[str, np.ndarray]:
    y = np.where(rng.random(n) < 0.3, np.nan, rng.normal(0.0, 1e-4, n))
    s = rng.uniform(0.5e-8, 2e-8, n)
    y[5], s[5] = 1e-4, 0.0  # nu = inf: not an update
    y[6], s[6] = 0.0, 0.0  # nu = NaN
    y[7], s[7] = 1e-4, -1e-8  # sqrt of a negative: NaN
    y[8], s[8] = 1e-4, np.inf  # nu = 0: an update
    y[9] = np.inf
    return {
        "innovation": y,
        "innovation_variance": s,
        "time": np.cumsum(rng.uniform(1e-3, 2e-3, n)),
        "table_angle": rng.normal(0.0, 1.0, n),
        "gyro_angle": rng.normal(0.0, 1.0, n),
        "lock_in": rng.random(n) < 0.1,
    }


def test_updates_are_numpys_masks_and_gathers():
    c = chunk(np.random.default_rng(1))
    with np.errstate(all="ignore"):
        nu = c["innovation"] / np.sqrt(c["innovation_variance"])
    keep = np.isfinite(nu)
    rows, early = updates(**c, head=1000)
    expected = [nu[keep], nu[keep] * nu[keep], c["time"][keep], c["table_angle"][keep], c["gyro_angle"][keep],
                np.asarray(c["lock_in"][keep], float)]  # fmt: skip
    assert rows.shape == (6, np.count_nonzero(keep)) and early == np.count_nonzero(keep[:1000])
    for got, want in zip(rows, expected, strict=True):
        np.testing.assert_array_equal(got, want)
    assert float(np.sum(rows[0])) == float(np.sum(nu[keep]))  # the same sums


def test_square_sum_is_nansum():
    c = chunk(np.random.default_rng(2))
    with np.errstate(all="ignore"):
        nu = c["innovation"] / np.sqrt(c["innovation_variance"])
        expected = float(np.nansum(nu * nu))
    c["innovation"][9] = 0.5  # no inf: a finite sum to compare
    with np.errstate(all="ignore"):
        nu = c["innovation"] / np.sqrt(c["innovation_variance"])
    assert square_sum(c["innovation"], c["innovation_variance"]) == float(np.nansum(nu * nu))
    assert np.isinf(expected)


@pytest.mark.parametrize("noise_samples", [None, 4500])
def test_the_monitor_over_chunks_gives_the_whole_verdict(noise_samples):
    """Chunks of any length give the summary of one add (the sums carried, as the stream needs)."""
    rng = np.random.default_rng(3)
    parts = [chunk(rng, n) for n in (3000, 7000, 12000)]
    for p in parts:
        p["innovation"][5:10] = np.nan  # no infinities: a finite test
    whole = {k: np.concatenate([p[k] for p in parts]) for k in parts[0]}
    whole["time"] = np.cumsum(rng.uniform(1e-3, 2e-3, whole["time"].size))
    one, many = InnovationMonitor(noise_samples=noise_samples), InnovationMonitor(noise_samples=noise_samples)
    one.add(**whole)
    start = 0
    for p in parts:
        n = p["time"].size
        many.add(**{k: v[start : start + n] for k, v in whole.items()})
        start += n
    a, b = one.result().summary(), many.result().summary()
    assert a["nis_windows"] > 0 and a["whiteness_lags"] == 20
    assert a.keys() == b.keys()
    for key in a:
        assert a[key] == pytest.approx(b[key], rel=1e-12, abs=0.0) if isinstance(a[key], float) else a[key] == b[key]


def test_lag_sums_are_einsums_to_the_bit():
    """Every lag's sum in einsum's order: lengths around its blocks and groups, offsets, zeros, scales."""
    rng = np.random.default_rng(4)
    sizes = [0, 1, 7, 8, 9, 15, 16, 17, 8191, 8192, 8193, 8199, 16384 + 13, 40000]
    for trial, n in enumerate(sizes + [int(m) for m in rng.integers(0, 30000, 12)]):
        offset = trial % 3  # views that start anywhere
        buffer = rng.standard_normal(MAX_LAG + n + offset) * 10.0 ** rng.integers(-6, 6)
        buffer[rng.random(buffer.size) < 0.05] = -0.0
        joined = buffer[offset:]
        got, want = rng.standard_normal(MAX_LAG), None
        want = got.copy()
        lag_sums(joined, MAX_LAG, MAX_LAG, got)
        for k in range(1, MAX_LAG + 1):
            if MAX_LAG < joined.size:
                want[k - 1] += float(np.einsum("i,i->", joined[MAX_LAG - k : joined.size - k], joined[MAX_LAG:]))
        assert got.tobytes() == want.tobytes(), n
    with pytest.raises(ValueError, match="lags"):
        lag_sums(np.zeros(30), 3, 5, np.zeros(5))


def numpy_monitor(chunks: list[dict]) -> dict:
    """The monitor's running sums as numpy made them before its buffers: a concatenation and an einsum a lag."""
    tail, lagged, pending, windows = np.empty(0), np.zeros(MAX_LAG), np.empty((5, 0)), []
    count, total, squares = 0, 0.0, 0.0
    for c in chunks:
        rows, _ = updates(**c)
        nu = rows[0]
        count, total, squares = count + nu.size, total + float(np.sum(nu)), squares + float(np.sum(rows[1]))
        joined, start = np.concatenate([tail, nu]), tail.size
        for k in range(1, MAX_LAG + 1):
            first = max(start, k)
            if first < joined.size:
                lagged[k - 1] += float(np.einsum("i,i->", joined[first - k : joined.size - k], joined[first:]))
        tail, pending = joined[-MAX_LAG:], np.concatenate([pending, rows[1:]], axis=1)
        if count >= 25 * WINDOW_MAX:
            names = ("nis", "time", "table", "gyro", "lock")
            done, rest = _windows_of(dict(zip(names, pending, strict=True)), WINDOW_MAX)
            windows.append(done)
            pending = np.vstack(list(rest.values()))
    return {"lagged": lagged, "sum": total, "squares": squares, "tail": tail, "pending": pending,
            "windows": np.vstack(windows) if windows else np.empty((0, 5))}  # fmt: skip


def test_the_monitors_buffers_keep_numpys_sums_to_the_bit():
    """Chunks short and long (partial tails, the buffers grown, windows cut): the same sums, rows and verdict."""
    rng = np.random.default_rng(5)
    chunks = [chunk(rng, n) for n in (13, 12, 40, 9000, 11, 10, 30000, 700, 20000)]
    time0 = 0.0
    for c in chunks:
        c["innovation"][5:10] = np.nan
        c["time"] = time0 + np.cumsum(rng.uniform(1e-3, 2e-3, c["time"].size))
        time0 = c["time"][-1]
    monitor = InnovationMonitor(noise_samples=4500)
    for c in chunks:
        monitor.add(**c)
    want = numpy_monitor(chunks)
    assert want["windows"].shape[0] > 10 and want["pending"].shape[1] > 0
    got = {"lagged": monitor._lagged, "sum": monitor._sum, "squares": monitor._sum_squares,
           "tail": monitor._rows.tail, "windows": np.vstack(monitor._windows)}  # fmt: skip
    # once windows are fixed the rows pending keep time, table and gyro where a window begins (and ends)
    kept, rest = monitor._rows.pending(), want["pending"]
    assert kept["nis"].size == rest.shape[1] > 0
    got["pending"] = np.concatenate([kept["nis"], kept["lock"], [kept[k][0] for k in ("time", "table", "gyro")]])
    want["pending"] = np.concatenate([rest[0], rest[4], rest[1:4, 0]])
    for key, value in want.items():
        assert np.asarray(got[key]).tobytes() == np.asarray(value).tobytes(), key
    assert monitor.result().summary()["whiteness_lags"] == MAX_LAG
