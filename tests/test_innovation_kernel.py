"""The consistency test's compiled per-chunk pass against numpy's, bit for bit (issue 13)."""

from __future__ import annotations

import numpy as np
import pytest

from cvgnav.innovation_kernel import square_sum, updates
from cvgnav.innovations import InnovationMonitor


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
