"""The stream's output table made in one compiled pass: the columns of the numpy path, bit for bit (issue 13)."""

from __future__ import annotations

import dataclasses

import numpy as np
import pyarrow as pa
import pytest

from cvgnav import ekf, validate
from cvgnav.errors import InputError
from cvgnav.logio import TurntableLog
from cvgnav.params import SEED_GYRO
from cvgnav.profiles import ConstantRate
from cvgnav.simulate import simulate
from cvgnav.stream_output import _divisors, _lean, _plain, output_columns, output_table
from cvgnav.tables import arrow_table
from cvgnav.units import DEG


def correction_of(model: str = "base") -> ekf.EkfCorrection:
    run = simulate(
        SEED_GYRO, ConstantRate(90 * DEG), duration=4.0, sample_rate=250.0, rng=np.random.default_rng(2), seed=2
    )
    return ekf.correct_log(TurntableLog.from_simulation(run), settings=ekf.EkfSettings(model=model))


def numpy_table(correction) -> pa.Table:
    rows = output_columns(correction)
    validate.finite_columns(rows, "out", absent=validate.ABSENT_COLUMNS)
    return arrow_table(rows)


@pytest.mark.parametrize("model", ["base", "auto"])
def test_the_one_pass_table_is_the_numpy_one(model):
    correction = correction_of(model)
    table = output_table(correction, "out")
    expected = numpy_table(correction)
    if _plain(correction):
        assert isinstance(table, pa.Table)
        assert not any(f.nullable for f in table.schema)  # checked finite: required fields
        expected = expected.cast(pa.schema([f.with_nullable(False) for f in expected.schema]))
    else:
        table = arrow_table(table)
    assert table.schema.equals(expected.schema) and table.equals(expected)  # bit for bit (NaN-free)
    for name in expected.column_names:
        np.testing.assert_array_equal(table[name].to_numpy(), expected[name].to_numpy(), err_msg=name)


def test_a_value_that_is_not_finite_is_named_as_before():
    correction = correction_of("base")
    assert _plain(correction)
    variance = correction.run.bias_rate_variance.copy()
    variance[7] = np.inf  # its sigma too
    broken = dataclasses.replace(correction, run=dataclasses.replace(correction.run, bias_rate_variance=variance))
    with pytest.raises(InputError) as caught:
        output_table(broken, "out.parquet")
    with pytest.raises(InputError) as expected:
        numpy_table_named(broken)
    assert str(caught.value) == str(expected.value)
    assert "bias_rate_sigma_deg_s (row 8" in str(caught.value)


def numpy_table_named(correction):
    rows = output_columns(correction)
    validate.finite_columns(rows, "out.parquet", absent=validate.ABSENT_COLUMNS)


def test_states_and_smoothed_runs_take_the_numpy_path():
    correction = correction_of("base")
    rows = output_table(correction, "out", states=True)
    assert isinstance(rows, dict) and "angle_error_sigma_deg" in rows
    smoothed = dataclasses.replace(correction, smoothed=object())
    assert not _plain(smoothed)


@pytest.mark.parametrize("suffix", [".parquet", ".csv"])
def test_required_fields_read_back_as_the_nullable_table(tmp_path, suffix):
    """The one-pass chunks (required fields) and numpy's (nullable) make files that read back the same."""
    import pandas as pd
    import pyarrow.parquet as pq

    from cvgnav.logio import TableWriter

    correction = correction_of("base")
    assert _plain(correction)
    paths = {kind: tmp_path / f"{kind}{suffix}" for kind in ("required", "nullable", "mixed")}
    for kind, path in paths.items():
        with TableWriter(path) as writer:
            for i in range(3):  # the mixed file: a nullable chunk after a required one
                writer.write(output_table(correction, "out") if kind == "required" or i == 0 and kind == "mixed"
                             else numpy_table(correction))  # fmt: skip
    if suffix == ".csv":
        assert len({p.read_bytes() for p in paths.values()}) == 1
        return
    required = pq.ParquetFile(paths["required"], page_checksum_verification=True)
    assert {required.schema.column(i).max_definition_level for i in range(len(required.schema))} == {0}
    frames = {kind: pd.read_parquet(path) for kind, path in paths.items()}
    for kind, frame in frames.items():
        pd.testing.assert_frame_equal(frame, frames["nullable"], check_exact=True, obj=kind)
        for name in frame.columns:
            a, b = frame[name].to_numpy(), frames["nullable"][name].to_numpy()
            assert a.tobytes() == b.tobytes(), (kind, name)  # bit for bit, -0.0 included
    # and as cvgnav.logio reads a Parquet file: checksums verified, batch by batch
    for kind in ("required", "mixed"):
        parquet = pq.ParquetFile(paths[kind], page_checksum_verification=True, pre_buffer=False)
        back = pd.concat([b.to_pandas(split_blocks=True) for b in parquet.iter_batches(batch_size=500)])
        pd.testing.assert_frame_equal(back.reset_index(drop=True), frames["nullable"], check_exact=True)


def test_the_compiled_columns_are_numpys_for_any_scale_to_the_bit():
    """Blocks of rows, a ragged last one; states of any scale (powers of two taken as products); awkward values."""
    rng = np.random.default_rng(7)
    n = 1000 + 77
    x = rng.standard_normal((n, 6)) * 10.0 ** rng.integers(-300, 300, (n, 6))
    x[::13, 1] = 5e-324 * rng.integers(1, 9, x[::13, 1].size)  # subnormal: / 2^k rounds them
    x[::17, 2] = -0.0
    scales = [DEG, 1.0, 0.5, 2.0**-1070, 3.0, 2.0**1000]
    t, gyro = np.cumsum(rng.uniform(0.1, 1.0, n)), rng.standard_normal(n)
    variance, rate, rate_variance = rng.uniform(0, 1, n), rng.standard_normal(n), rng.uniform(0, 1, n)
    values, exact = _divisors(scales)
    assert exact.tolist() == [False, True, True, False, False, True]  # 2^1070 is no float
    out = np.empty((10, n))
    _lean(t, gyro, x, 0, values, exact, variance, rate, rate_variance, DEG, out)
    with np.errstate(all="ignore"):
        want = [(gyro - x[:, 0]) / DEG, np.sqrt(variance) / DEG, *(x[:, j] / s for j, s in enumerate(scales)),
                rate / DEG, np.sqrt(rate_variance) / DEG]  # fmt: skip
    for k, column in enumerate(want):
        assert out[k].tobytes() == column.tobytes(), k


def test_a_complete_table_holds_the_flags_and_floats_of_arrow_table():
    """Flags of any length (a last byte partly filled) and strided views: arrow's own arrays, fields required."""
    from cvgnav.tables import complete_table

    rng = np.random.default_rng(8)
    for n in (0, 1, 7, 8, 9, 1001):
        flags = rng.random(2 * n) < 0.3
        columns = {"x": rng.standard_normal(n), "every": flags[:n], "strided": flags[::2], "n": np.arange(n)}
        table, expected = complete_table(columns), arrow_table(columns)
        assert [f.nullable for f in table.schema] == [False] * 4
        assert table.cast(expected.schema).equals(expected), n
        table.validate(full=True)
