"""Turntable log format (DESIGN 5.1): round trips and one clear error per kind of bad file."""

import numpy as np
import pandas as pd
import pytest

from cvgnav.errors import InputError
from cvgnav.logio import TurntableLog, iter_log_chunks, read_log, sidecar_paths, write_log, write_table
from cvgnav.profiles import RateSteps, ReferenceSegments
from cvgnav.simulate import simulate
from cvgnav.units import DEG


@pytest.fixture
def sim(rng):
    return simulate(
        __import__("cvgnav.params", fromlist=["SEED_GYRO"]).SEED_GYRO,
        RateSteps((60 * DEG, -90 * DEG), 2.0),
        duration=4.0,
        sample_rate=100.0,
        reference=ReferenceSegments.parse("0-1,3-4"),
        rng=rng,
        seed=7,
    )


@pytest.mark.parametrize("suffix", [".csv", ".parquet"])
def test_round_trip(tmp_path, sim, suffix):
    path = tmp_path / f"run{suffix}"
    written = write_log(sim, path)
    sidecars = (
        ["run.sim.json", "run.truth.csv"] if suffix == ".csv" else ["run.parquet.sim.json", "run.parquet.truth.parquet"]
    )
    assert [p.name for p in written] == [f"run{suffix}", *sidecars]
    log = read_log(path)
    pd.testing.assert_frame_equal(log.frame, sim.to_frame(), check_exact=True)
    pd.testing.assert_frame_equal(log.truth, sim.truth_frame(), check_exact=True)
    assert log.params == sim.params
    assert log.settings["seed"] == 7
    np.testing.assert_array_equal(log.reference_mask, np.isfinite(sim.table_angle))
    np.testing.assert_allclose(log.gyro_angle, sim.gyro_angle, rtol=1e-15)
    assert log.bryan_factor() == sim.params.bryan_factor
    assert log.bryan_factor(0.3) == 0.3


def test_other_columns_are_carried_and_pattern_angle_defaults(tmp_path):
    path = tmp_path / "user.csv"
    path.write_text("time_s,gyro_angle_deg,table_angle_deg,temperature_c\n0,0,0,20\n0.1,1.0,,20.5\n0.2,2.0,2.1,21\n")
    log = read_log(path)
    assert list(log.frame["temperature_c"]) == [20, 20.5, 21]
    assert list(log.reference_mask) == [True, False, True]
    assert log.params is None and log.truth is None
    np.testing.assert_allclose(log.pattern_angle(), -log.bryan_factor() * log.gyro_angle)


def test_chunked_reading_validates_across_chunks(tmp_path):
    path = tmp_path / "big.csv"
    t = np.arange(25) * 0.01
    t[17] = t[16]
    pd.DataFrame({"time_s": t, "gyro_angle_deg": t}).to_csv(path, index=False)
    with pytest.raises(InputError, match="row 18, column 'time_s': time is not strictly increasing"):
        for _ in iter_log_chunks(path, chunk_rows=5):
            pass
    t[17] = 0.175
    pd.DataFrame({"time_s": t, "gyro_angle_deg": t}).to_csv(path, index=False)
    chunks = list(iter_log_chunks(path, chunk_rows=5))
    assert [len(c) for c in chunks] == [5, 5, 5, 5, 5]


BAD_CSV = [
    ("", "the file is empty"),
    ("time_s,gyro_angle_deg\n", "header but no rows"),
    ("time_s,gyro_angle_deg\n0,1\n", "at least two rows"),
    ("time_s,angle\n0,1\n1,2\n", "missing required column 'gyro_angle_deg'"),
    ("time_s,gyro_angle_deg\n0,1\n1,abc\n", r"row 2, column 'gyro_angle_deg': 'abc' is not a number"),
    ("time_s,gyro_angle_deg\n0,1\n1,\n", "row 2, column 'gyro_angle_deg': empty value"),
    ("time_s,gyro_angle_deg\n0,1\n0,2\n", "row 2, column 'time_s': time is not strictly increasing"),
    ("time_s,gyro_angle_deg\n0,1\n1,inf\n", "row 2, column 'gyro_angle_deg': infinite value"),
    ("time_s,gyro_angle_deg,table_angle_deg\n0,1,x\n1,2,\n", "row 1, column 'table_angle_deg'"),
    ("time_s,gyro_angle_deg,gyro_angle_deg\n0,1,1\n1,2,2\n", "appears twice"),
    ("time_s,gyro_angle_deg\n0,1\n1,2,3,4\n", "cannot read CSV log"),
]


@pytest.mark.parametrize("text, message", BAD_CSV)
def test_bad_csv_gets_one_clear_error(tmp_path, text, message):
    path = tmp_path / "bad.csv"
    path.write_text(text)
    with pytest.raises(InputError, match=message) as info:
        read_log(path)
    assert "\n" not in str(info.value) and str(path) in str(info.value)


def test_bad_paths_and_parquet(tmp_path):
    with pytest.raises(InputError, match="log file not found"):
        read_log(tmp_path / "missing.csv")
    with pytest.raises(InputError, match="unknown log format '.txt'"):
        read_log(tmp_path / "run.txt")
    junk = tmp_path / "junk.parquet"
    junk.write_bytes(b"this is not parquet")
    with pytest.raises(InputError, match="cannot read Parquet log"):
        read_log(junk)
    pq = tmp_path / "cols.parquet"
    pd.DataFrame({"time_s": [0.0, 1.0], "angle": [0.0, 1.0]}).to_parquet(pq)
    with pytest.raises(InputError, match="missing required column 'gyro_angle_deg'"):
        read_log(pq)


def test_bad_sidecar_is_refused(tmp_path, sim):
    path = tmp_path / "run.csv"
    write_log(sim, path)
    meta, _ = sidecar_paths(path)
    meta.write_text('{"format": "something-else"}')
    with pytest.raises(InputError, match="not a cvgnav simulator sidecar"):
        read_log(path)
    meta.write_text('{"format": "cvgnav-sim/1", "gyro": []}')
    with pytest.raises(InputError, match="must be JSON objects"):
        read_log(path)
    meta.write_text('{"format": "cvgnav-sim/1", "gyro": {"resonator": {"quality_factor": "x"}}}')
    with pytest.raises(InputError, match="quality_factor must be a number"):
        read_log(path)


def test_nothing_is_overwritten(tmp_path, sim):
    path = tmp_path / "run.csv"
    write_log(sim, path)
    before = path.read_bytes()
    with pytest.raises(InputError, match="already exists"):
        write_log(sim, path)
    assert path.read_bytes() == before
    write_log(sim, path, force=True)
    # a refused write leaves no temporary files behind
    assert sorted(p.name for p in tmp_path.iterdir()) == ["run.csv", "run.sim.json", "run.truth.csv"]


def test_chunked_write_is_the_plain_write(tmp_path, monkeypatch, sim):
    # a failed write leaving nothing is tests/test_outputs.py's (the writer lives in cvgnav.outputs)
    import cvgnav.outputs as outputs

    monkeypatch.setattr(outputs, "WRITE_CHUNK_ROWS", 37)
    frame = sim.to_frame()
    for suffix in (".csv", ".parquet"):
        path = write_table(frame, tmp_path / f"chunked{suffix}")
        back = pd.read_csv(path) if suffix == ".csv" else pd.read_parquet(path)
        pd.testing.assert_frame_equal(back, frame, check_exact=True)


def test_from_simulation_matches_disk(tmp_path, sim):
    path = tmp_path / "run.parquet"
    write_log(sim, path)
    a, b = TurntableLog.from_simulation(sim), read_log(path)
    np.testing.assert_array_equal(a.table_angle, b.table_angle)
    np.testing.assert_array_equal(a.pattern_angle(), b.pattern_angle())


def test_the_committed_sample_is_what_its_command_makes(tmp_path):
    """data/README.md says how data/sample_steps.csv was made; check it still is."""
    from pathlib import Path

    from cvgnav.cli import main

    sample = Path(__file__).resolve().parents[1] / "data" / "sample_steps.csv"
    out = tmp_path / "again.csv"
    assert (
        main(
            [
                "simulate",
                "--profile",
                "steps:90,-180,270@10",
                "--duration",
                "30",
                "--sample-rate",
                "50",
                "--reference",
                "0-12",
                "--seed",
                "7",
                "--out",
                str(out),
            ]
        )
        == 0
    )
    pd.testing.assert_frame_equal(read_log(out).frame, read_log(sample).frame, check_exact=False, rtol=1e-12)


def test_outputs_get_ordinary_permissions(tmp_path, sim):
    import os

    path = tmp_path / "run.csv"
    write_log(sim, path)
    umask = os.umask(0)
    os.umask(umask)
    assert (path.stat().st_mode & 0o777) == (0o666 & ~umask)


def test_a_log_pickles_and_copies_with_its_lazy_truth(tmp_path, sim):
    import copy
    import pickle

    path = tmp_path / "run.csv"
    write_log(sim, path)
    log = read_log(path)
    for clone in (pickle.loads(pickle.dumps(log)), copy.copy(log), copy.deepcopy(log)):
        pd.testing.assert_frame_equal(clone.frame, log.frame, check_exact=True)
        assert clone.params == log.params and clone.repair_counts == log.repair_counts
        np.testing.assert_array_equal(clone.true_case_angle(), log.true_case_angle())
    with pytest.raises(AttributeError, match="read-only"):
        log.frame = None
