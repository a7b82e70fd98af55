"""Column and unit mapping (cvgnav.columns): a log in other names and units reads as the canonical one."""

import json

import numpy as np
import pandas as pd
import pytest

from cvgnav.cli import main
from cvgnav.columns import ColumnMap, load_column_map
from cvgnav.errors import InputError
from cvgnav.logio import has_reference_samples, iter_log_chunks, peek_log, read_log
from cvgnav.params import SEED_GYRO
from cvgnav.profiles import RateSteps, ReferenceSegments
from cvgnav.simulate import simulate
from cvgnav.units import DEG

MAP = """[columns]
time = { name = "t", unit = "ms" }
gyro_angle = { name = "angle_rad", unit = "rad" }
table_angle = { name = "encoder", unit = "deg" }
pattern_angle = { name = "theta", unit = "rad" }
"""


@pytest.fixture(scope="module")
def logs(tmp_path_factory):
    """The same simulated log twice, without sidecars: canonical, and renamed in rad and ms (+ an extra column)."""
    folder = tmp_path_factory.mktemp("columns")
    sim = simulate(
        SEED_GYRO,
        RateSteps((60 * DEG, -90 * DEG, 150 * DEG), 3.0),
        duration=9.0,
        sample_rate=200.0,
        reference=ReferenceSegments.parse("0-4,7-8"),
        rng=np.random.default_rng(3),
    )
    frame = sim.to_frame()
    original = folder / "original.csv"
    frame.to_csv(original, index=False)
    other = pd.DataFrame(
        {
            "t": frame["time_s"] * 1000.0,
            "note": "x",
            "angle_rad": frame["gyro_angle_deg"] * DEG,
            "encoder": frame["table_angle_deg"],
            "theta": frame["pattern_angle_deg"] * DEG,
        }
    )
    mapped = folder / "mapped.csv"
    other.to_csv(mapped, index=False)
    (folder / "map.toml").write_text(MAP)
    return folder, original, mapped, load_column_map(folder / "map.toml")


def test_mapped_log_reads_as_the_original(logs):
    _, original, mapped, columns = logs
    a, b = read_log(original), read_log(mapped, columns=columns)
    for name in ("time_s", "gyro_angle_deg", "table_angle_deg", "pattern_angle_deg"):
        np.testing.assert_allclose(b.frame[name], a.frame[name], rtol=1e-14, atol=1e-12, err_msg=name)
    assert np.array_equal(a.reference_mask, b.reference_mask)
    assert list(b.frame["note"].unique()) == ["x"]  # carried through
    assert b.repairs == a.repairs
    chunks = iter_log_chunks(mapped, 333, columns=columns)
    streamed = pd.concat(list(chunks), ignore_index=True)
    pd.testing.assert_frame_equal(streamed, b.frame)
    assert has_reference_samples(mapped, columns=columns) and not has_reference_samples(mapped)
    assert peek_log(mapped, rows=5, columns=columns).frame["time_s"].iloc[1] == pytest.approx(0.005, rel=1e-12)


def test_units_and_plain_names(tmp_path):
    path = tmp_path / "log.csv"
    path.write_text("stamp,g,sigma,temp\n2024-01-01T00:00:00Z,1.0,0.01,300\n2024-01-01T00:00:01Z,2.0,0.02,301\n")
    columns = ColumnMap.from_dict(
        {
            "columns": {
                "time": {"name": "stamp", "unit": "datetime"},
                "gyro_angle": "g",
                "table_sigma": {"name": "sigma", "unit": "rad"},
                "temperature": {"name": "temp", "unit": "K"},
            }
        }
    )
    frame = read_log(path, columns=columns).frame
    assert list(frame["time_s"]) == [0.0, 1.0]
    assert list(frame["gyro_angle_deg"]) == [1.0, 2.0]
    np.testing.assert_allclose(frame["table_sigma_deg"], np.array([0.01, 0.02]) / DEG, rtol=1e-15)
    np.testing.assert_allclose(frame["temperature_c"], [26.85, 27.85], rtol=1e-12)


@pytest.mark.parametrize(
    "document, message",
    [
        ({"columns": {"heading": "h"}}, "unknown column key 'heading'"),
        ({"columns": {"gyro_angle": {"name": "g", "unit": "grad"}}}, "unit 'grad' is not one of deg, rad"),
        ({"columns": {"time": {"name": "t", "unit": "rad"}}}, "unit 'rad' is not one of s, ms, datetime"),
        ({"columns": {"time": {"name": "t", "units": "s"}}}, "unknown field 'units'"),
        ({"columns": {"time": "t", "gyro_angle": "t"}}, "gyro_angle and time both name column 't'"),
        ({"columns": {"time": 3}}, "time must be a column name"),
        ({"mapping": {}}, "unknown table or key 'mapping'"),
        ({}, r"no \[columns\] table"),
    ],
)
def test_bad_mapping_is_one_line(document, message):
    with pytest.raises(InputError, match=message):
        ColumnMap.from_dict(document, source="map.toml")


def test_bad_file_against_mapping(tmp_path, logs):
    _, original, mapped, columns = logs
    with pytest.raises(InputError, match=r"column 't' \(time in .*map.toml\) is not in the log"):
        read_log(original, columns=columns)
    both = tmp_path / "both.csv"
    pd.read_csv(mapped).assign(time_s=1.0).to_csv(both, index=False)
    with pytest.raises(InputError, match="has both 'time_s' and 't'"):
        read_log(both, columns=columns)
    text = tmp_path / "text.csv"
    text.write_text("t,angle_rad,encoder,theta\n0,0,0,0\n1,zero,0,0\n")
    with pytest.raises(InputError, match=r"row 2, column 'angle_rad' \(gyro_angle, rad\): 'zero' is not a number"):
        read_log(text, columns=columns)
    with pytest.raises(InputError, match="column map not found"):
        load_column_map(tmp_path / "absent.toml")
    (tmp_path / "bad.toml").write_text("[columns\n")
    with pytest.raises(InputError, match="not valid TOML"):
        load_column_map(tmp_path / "bad.toml")
    assert main(["correct", str(mapped), "--method", "lsq", "--out", str(tmp_path / "o.csv"),
                 "--summary", str(tmp_path / "o.json"), "--columns", str(tmp_path / "bad.toml")]) == 2  # fmt: skip
    assert not (tmp_path / "o.csv").exists() and not (tmp_path / "o.json").exists()


def _summary(folder, log, name, *extra):
    out, summary = folder / f"{name}.csv", folder / f"{name}.json"
    argv = ["correct", str(log), "--method", "ekf", "--out", str(out), "--summary", str(summary), *extra]
    assert main(argv) == 0
    return json.loads(summary.read_text()), pd.read_csv(out)


def _assert_same(a, b, where="summary"):
    """Every number of two summaries equal to 1e-9 relative, every other value equal (nested)."""
    if isinstance(a, dict):
        assert isinstance(b, dict) and a.keys() == b.keys(), where
        for key in a:
            _assert_same(a[key], b[key], f"{where}.{key}")
    elif isinstance(a, list):
        assert isinstance(b, list) and len(a) == len(b), where
        for i, (x, y) in enumerate(zip(a, b, strict=True)):
            _assert_same(x, y, f"{where}[{i}]")
    elif isinstance(a, float):
        assert b == pytest.approx(a, rel=1e-9, abs=0.0), where
    else:
        assert b == a, where


def test_correct_with_columns_matches_original(logs):
    folder, original, mapped, _ = logs
    a, table_a = _summary(folder, original, "a")
    b, table_b = _summary(folder, mapped, "b", "--columns", str(folder / "map.toml"))
    _assert_same(a, b)
    np.testing.assert_allclose(table_b["corrected_angle_deg"], table_a["corrected_angle_deg"], rtol=1e-9, atol=1e-12)


def test_correct_stream_with_columns_matches_original(logs):
    folder, original, mapped, _ = logs
    a, _ = _summary(folder, original, "sa", "--stream", "--chunk-rows", "500")
    b, _ = _summary(folder, mapped, "sb", "--stream", "--chunk-rows", "500", "--columns", str(folder / "map.toml"))
    _assert_same(a, b)
