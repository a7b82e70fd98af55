"""The streamed two-pass smoother: the whole-log smoother's numbers, chunk by chunk, nothing left behind."""

import numpy as np
import pandas as pd
import pyarrow as pa
import pytest

from cvgnav import ekf
from cvgnav.ekf_run import initial_state, run_filter
from cvgnav.errors import InputError
from cvgnav.logio import TurntableLog, write_log
from cvgnav.params import SEED_GYRO
from cvgnav.profiles import ReferenceSegments, SineRate
from cvgnav.simulate import simulate
from cvgnav.smoother import rts_smooth
from cvgnav.smoother_stream import StreamedSmoother, smooth_chunks, smooth_log
from cvgnav.tables import LEAN_COLUMNS, estimate_columns
from cvgnav.units import DEG

SETTINGS = ekf.EkfSettings(readout_noise_deg=0.087)


@pytest.fixture(scope="module")
def sim():
    return simulate(
        SEED_GYRO,
        SineRate(120 * DEG, 80 * DEG, 6.0),
        duration=30,
        sample_rate=200,
        reference=ReferenceSegments(((0.0, 10.0), (18.0, 22.0))),
        rng=np.random.default_rng(4),
    )


@pytest.fixture(scope="module")
def whole(sim):
    return ekf.correct_log(TurntableLog.from_simulation(sim), settings=SETTINGS, smooth=True)


def chunked(inputs, rows):
    n = inputs["time"].size
    for a in range(0, n, rows):
        yield {k: v[a : a + rows] for k, v in inputs.items()}


def joined(tables):
    return pa.concat_tables(tables).to_pandas()


@pytest.mark.parametrize("rows, block_rows", [(777, 1), (777, 2000), (2000, 10**6), (10**6, 1), (1, 1500)])
def test_streamed_equals_the_whole_log_smoother(sim, whole, rows, block_rows):
    inputs = ekf.filter_inputs(TurntableLog.from_simulation(sim), whole.model.bryan_factor)
    tables, forward = [], []
    done = smooth_chunks(
        chunked(inputs, rows), whole.model, tables.append, on_forward=forward.append, block_rows=block_rows
    )
    n, per_block = len(inputs["time"]), -(-block_rows // rows) * rows  # blocks of whole chunks, >= block_rows
    assert len(tables) == -(-n // per_block)
    assert done.chunks == len(forward) == -(-len(inputs["time"]) // rows)
    got, expected = joined(tables), whole.to_frame()
    assert done.samples == len(expected) and list(got.columns) == list(expected.columns)
    for column in expected.columns:
        a, b = got[column].to_numpy(), expected[column].to_numpy()
        if a.dtype == bool:
            np.testing.assert_array_equal(a, b, err_msg=column)
        else:
            np.testing.assert_allclose(a, b, rtol=1e-10, atol=1e-13, err_msg=column, equal_nan=True)
    # the forward passes are the filter's, and the last one ends where the whole log's does
    np.testing.assert_allclose(np.concatenate([r.x for r in forward]), whole.run.x, rtol=0, atol=1e-15)
    np.testing.assert_allclose(done.final_state.P, whole.run.final_state.P, rtol=1e-12)
    # smoothing helps: the smoothed angle's error, averaged over 1 s blocks (the readout noise that stays
    # on every sample averaged out), is smaller than the filter's
    true = sim.truth_frame()["true_case_angle_deg"].to_numpy()
    filtered = whole.run.corrected_angle / DEG

    def block_rms(angle):
        error = (angle - true)[:6000].reshape(30, 200).mean(axis=1)
        return np.sqrt(np.mean(error**2))

    assert block_rms(got["corrected_angle_deg"].to_numpy()) < 0.9 * block_rms(filtered)  # 0.79 on this seed


def test_a_dropout_at_a_chunk_end_is_bridged_as_in_the_whole_log(sim):
    frame = sim.to_frame()
    t = frame["time_s"].to_numpy()
    frame = frame[(t < 14.0) | (t > 14.6)].reset_index(drop=True)  # a 0.6 s dropout
    log = TurntableLog(frame=frame)
    model = ekf.correct_log(log, settings=SETTINGS).model
    inputs = ekf.filter_inputs(log, model.bryan_factor)
    after_gap = int(np.searchsorted(inputs["time"], 14.6))
    run = run_filter(model, **inputs, keep_full=True)
    smoothed = rts_smooth(run)
    for rows in (after_gap + 3, after_gap + 1, 500):  # the gap's far side in the last rows of a chunk
        tables = []
        smooth_chunks(chunked(inputs, rows), model, tables.append, block_rows=1)
        np.testing.assert_allclose(
            joined(tables)["angle_error_deg"], smoothed.x[:, 0] / DEG, rtol=1e-10, atol=1e-13, err_msg=str(rows)
        )


@pytest.mark.parametrize("suffix", [".csv", ".parquet"])
def test_smooth_log_writes_the_table_and_leaves_no_temporary_files(tmp_path, sim, whole, suffix):
    path = tmp_path / f"log{suffix}"
    write_log(sim, path)
    out = tmp_path / f"smoothed{suffix}"
    before = set(tmp_path.iterdir())
    smooth_log(path, out, model=whole.model, chunk_rows=1500, state=initial_state(whole.model))
    assert set(tmp_path.iterdir()) - before == {out}
    got = pd.read_csv(out) if suffix == ".csv" else pd.read_parquet(out)
    expected = whole.to_frame()
    assert list(got.columns) == [c for c in LEAN_COLUMNS + estimate_columns() if c in expected.columns]
    assert {"angle_error_sigma_deg", "normalized_innovation"} <= set(expected.columns) - set(got.columns)
    np.testing.assert_allclose(got["corrected_angle_deg"], expected["corrected_angle_deg"], rtol=1e-10)
    np.testing.assert_allclose(got["corrected_angle_sigma_deg"], expected["corrected_angle_sigma_deg"], rtol=1e-10)


def test_a_failure_leaves_nothing(tmp_path, sim, whole):
    path = tmp_path / "log.parquet"
    write_log(sim, path)
    before = set(tmp_path.iterdir())

    def frame(chunk):
        if chunk.start == 0:
            raise InputError("refused on the way back")
        return {"time_s": chunk.run.time}

    with pytest.raises(InputError, match="refused on the way back"):
        smooth_log(path, tmp_path / "out.parquet", model=whole.model, chunk_rows=1000, frame=frame)
    assert set(tmp_path.iterdir()) == before
    # a smoother closed early removes its folder too
    with StreamedSmoother(whole.model, folder=tmp_path) as smoother:
        smoother.feed(next(chunked(ekf.filter_inputs(TurntableLog.from_simulation(sim), 1.0), 100)))
        assert smoother.folder.is_dir()
    assert not smoother.folder.exists()


def test_an_empty_stream_is_refused(whole):
    with pytest.raises(InputError, match="no samples"):
        smooth_chunks(iter(()), whole.model, print)
