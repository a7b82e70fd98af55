"""The streamed lsq: the whole-log fit and table, chunk by chunk, in two passes."""

from __future__ import annotations

import numpy as np
import pandas as pd
import pytest
from test_thesis import sim_log

from cvgnav import lsq
from cvgnav.errors import InputError
from cvgnav.logio import read_log, write_log
from cvgnav.lsq_stream import DriftIntegrals, LsqAccumulator, correct_chunks, correct_path
from cvgnav.params import SEED_GYRO
from cvgnav.profiles import ReferenceSegments, SineRate
from cvgnav.simulate import simulate
from cvgnav.units import DEG


def inputs_of(log):
    k = log.params.bryan_factor
    return {
        "time": log.time,
        "gyro_angle": log.gyro_angle,
        "table_angle": log.table_angle,
        "pattern_angle": log.pattern_angle(k),
    }


def chunked(inputs, edges):
    def chunks():
        for a, b in zip(edges[:-1], edges[1:], strict=True):
            yield {key: v[a:b] for key, v in inputs.items()}

    return chunks


def edges_for(n, rows):
    return [*range(0, n, rows), n]


@pytest.mark.parametrize("rows", [1, 7, 1000, 10**7])
def test_the_drift_integrals_are_the_whole_log_ones_bit_for_bit(rows):
    rng = np.random.default_rng(3)
    t = np.cumsum(rng.uniform(0.001, 0.003, 5000))
    theta = np.cumsum(rng.normal(0.4, 0.8, 5000))  # steps past pi/2: the unwrapping works
    wrapped = np.angle(np.exp(2j * theta)) / 2
    expected = lsq.drift_integrals(t, wrapped)
    integrals = DriftIntegrals()
    edges = edges_for(5000, rows)
    got = [integrals.add(t[a:b], wrapped[a:b]) for a, b in zip(edges[:-1], edges[1:], strict=True)]
    np.testing.assert_array_equal(np.concatenate([g[0] for g in got]), expected[0])
    np.testing.assert_array_equal(np.concatenate([g[1] for g in got]), expected[1])


def sine_log():
    return sim_log(
        SEED_GYRO,
        SineRate(150 * DEG, 100 * DEG, 5.0),
        seed=2,
        duration=40.0,
        reference=ReferenceSegments(((0.0, 15.0), (25.0, 32.0))),
    )


@pytest.mark.parametrize(
    "case, fit_scale",
    [("constant", None), ("sine", None), ("sine", False), ("constant", True)],  # the last rank-deficient
)
@pytest.mark.parametrize("rows", [333, 4000, 10**7])
def test_streamed_lsq_is_the_whole_log_lsq(case, fit_scale, rows):
    log = sim_log(seed=5) if case == "constant" else sine_log()
    whole = lsq.correct_lsq(log, bryan_factor=log.params.bryan_factor, fit_scale=fit_scale)
    inputs = inputs_of(log)
    frames = []
    streamed = correct_chunks(
        chunked(inputs, edges_for(log.time.size, rows)),
        bryan_factor=log.params.bryan_factor,
        sink=frames.append,
        fit_scale=fit_scale,
    )
    fit = streamed.fit
    assert fit.coefficient_names == whole.coefficient_names and fit.rank == whole.rank
    assert fit.warnings == whole.warnings and fit.n_reference == whole.n_reference
    sd = np.sqrt(np.diag(whole.coefficient_covariance))
    np.testing.assert_allclose(fit.coefficients, whole.coefficients, rtol=1e-9, atol=1e-9 * sd.max())
    np.testing.assert_allclose(fit.coefficient_covariance, whole.coefficient_covariance, rtol=1e-9, atol=0)
    assert fit.residual_std == pytest.approx(whole.residual_std, rel=1e-9)
    table = pd.concat([pd.DataFrame(f) for f in frames], ignore_index=True)
    expected = whole.to_frame()
    assert list(table.columns) == list(expected.columns)
    # the residual is alpha_g - alpha - e: a difference of angles that are known to their rounding only
    rounding = 8 * np.finfo(float).eps * np.max(np.abs(expected["corrected_angle_deg"]))
    for column in expected.columns:
        np.testing.assert_allclose(table[column], expected[column], rtol=1e-9, atol=rounding, err_msg=column)
    s, w = streamed.summary(), whole.summary()
    for key, value in w.items():
        assert s[key] == (pytest.approx(value, rel=1e-9) if isinstance(value, float) else value), key
    assert s["streamed"] is True


def test_the_scale_decision_from_co_moments_is_the_whole_log_one():
    for log in (sim_log(seed=5), sine_log()):
        acc = LsqAccumulator(log.params.bryan_factor)
        for chunk in chunked(inputs_of(log), edges_for(log.time.size, 555))():
            acc.add(chunk)
        ref = log.reference_mask
        assert acc.scale_identifiable() == lsq._scale_identifiable(log.time[ref], log.table_angle[ref])


@pytest.mark.parametrize("suffix", [".csv", ".parquet"])
def test_correct_path_writes_the_whole_log_table(tmp_path, suffix):
    sim = simulate(
        SEED_GYRO,
        SineRate(150 * DEG, 100 * DEG, 5.0),
        duration=30,
        sample_rate=200,
        reference=ReferenceSegments(((0.0, 12.0),)),
        rng=np.random.default_rng(7),
    )
    path, out = tmp_path / f"log{suffix}", tmp_path / f"out{suffix}"
    write_log(sim, path)
    log = read_log(path)
    whole = lsq.correct_lsq(log, bryan_factor=log.bryan_factor())
    result = correct_path(path, out, bryan_factor=log.bryan_factor(), chunk_rows=999, states=True)
    got = pd.read_csv(out) if suffix == ".csv" else pd.read_parquet(out)
    expected = whole.to_frame()
    rounding = 8 * np.finfo(float).eps * np.max(np.abs(expected["corrected_angle_deg"]))
    for column in expected.columns:
        np.testing.assert_allclose(got[column], expected[column], rtol=1e-9, atol=rounding, err_msg=column)
    assert result.summary()["samples"] == len(expected) and result.out == out
    assert result.calibration().to_dict()["estimate"] == pytest.approx(whole.calibration().to_dict()["estimate"])
    with pytest.raises(InputError, match="keeps no samples in memory"):
        result.to_frame()
    lean = tmp_path / f"lean{suffix}"
    correct_path(path, lean, bryan_factor=log.bryan_factor(), chunk_rows=5000)
    got = pd.read_csv(lean) if suffix == ".csv" else pd.read_parquet(lean)
    assert list(got.columns) == ["time_s", "corrected_angle_deg", "corrected_angle_sigma_deg"]


def test_refusals_leave_nothing(tmp_path):
    sim = simulate(
        SEED_GYRO, duration=5, sample_rate=100, reference=ReferenceSegments(()), rng=np.random.default_rng(1)
    )
    path = tmp_path / "log.csv"
    write_log(sim, path)
    before = set(tmp_path.iterdir())
    with pytest.raises(InputError, match="reference"):
        correct_path(path, tmp_path / "out.csv", bryan_factor=SEED_GYRO.bryan_factor)
    assert set(tmp_path.iterdir()) == before
    few = {"time": np.arange(5.0), "gyro_angle": np.zeros(5), "table_angle": np.zeros(5), "pattern_angle": np.zeros(5)}
    with pytest.raises(InputError, match="at least 6 reference samples"):
        correct_chunks(lambda: [few], bryan_factor=SEED_GYRO.bryan_factor)
    bad = dict(few, gyro_angle=np.array([0, 0, np.nan, 0, 0.0]))
    with pytest.raises(InputError, match="finite"):
        correct_chunks(lambda: [bad], bryan_factor=SEED_GYRO.bryan_factor)
