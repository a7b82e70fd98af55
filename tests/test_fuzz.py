"""Seeded fuzz of the input paths: every corrupted file is read or refused with InputError."""

import numpy as np
import pytest

from cvgnav.errors import InputError
from cvgnav.logio import read_log
from cvgnav.params import GyroParameters

VALID = "time_s,gyro_angle_deg,table_angle_deg,pattern_angle_deg\n" + "".join(
    f"{0.01 * i:.2f},{1.8 * i:.4f},{'' if i % 3 else f'{1.8 * i:.4f}'},{-0.68 * i:.4f}\n" for i in range(40)
)


def _mutate(text: bytes, rng: np.random.Generator) -> bytes:
    data = bytearray(text)
    for _ in range(int(rng.integers(1, 6))):
        op = int(rng.integers(0, 7))
        pos = int(rng.integers(0, max(len(data), 1)))
        if op == 0 and data:  # delete a run of bytes
            del data[pos : pos + int(rng.integers(1, 20))]
        elif op == 1:  # insert random bytes, non-UTF-8 included
            data[pos:pos] = bytes(rng.integers(0, 256, int(rng.integers(1, 8)), dtype=np.uint8))
        elif op == 2:  # insert a token that parses badly
            token = [b"nan", b"inf", b"-", b",", b"\n", b'"', b"1e999", b"abc", b";", b"\r"][int(rng.integers(0, 10))]
            data[pos:pos] = token
        elif op == 3:  # truncate
            del data[pos:]
        elif op == 4:  # duplicate a line
            lines = bytes(data).split(b"\n")
            i = int(rng.integers(0, len(lines)))
            lines.insert(i, lines[i])
            data = bytearray(b"\n".join(lines))
        elif op == 5:  # swap two lines
            lines = bytes(data).split(b"\n")
            i, j = rng.integers(0, len(lines), 2)
            lines[i], lines[j] = lines[j], lines[i]
            data = bytearray(b"\n".join(lines))
        else:  # flip one byte
            if data:
                data[pos % len(data)] ^= 1 << int(rng.integers(0, 8))
    return bytes(data)


@pytest.mark.parametrize("block", range(4))
def test_fuzzed_csv_is_read_or_refused_cleanly(tmp_path, block):
    rng = np.random.default_rng([2026, block])
    outcomes = {"read": 0, "refused": 0}
    for case in range(100):
        path = tmp_path / f"f{case}.csv"
        path.write_bytes(_mutate(VALID.encode(), rng))
        try:
            log = read_log(path)
        except InputError as exc:
            message = str(exc)
            assert "\n" not in message and str(path) in message
            outcomes["refused"] += 1
            continue
        # what is accepted satisfies the contract
        t = log.time
        assert t.size >= 2 and np.all(np.diff(t) > 0) and np.all(np.isfinite(log.gyro_angle))
        outcomes["read"] += 1
    # the fuzzer exercises both sides
    assert outcomes["read"] > 0 and outcomes["refused"] > 0


def test_fuzzed_toml_is_read_or_refused_cleanly(tmp_path):
    rng = np.random.default_rng(7)
    valid = GyroParameters().to_toml().encode()
    for case in range(200):
        path = tmp_path / f"g{case}.toml"
        path.write_bytes(_mutate(valid, rng))
        try:
            GyroParameters.from_toml(path)
        except InputError as exc:
            assert "\n" not in str(exc)


def test_fuzzed_profile_table_is_read_or_refused_cleanly(tmp_path):
    from cvgnav.profiles import parse_profile

    rng = np.random.default_rng(11)
    valid = ("time_s,rate_deg_s\n" + "".join(f"{i},{10 * i}\n" for i in range(20))).encode()
    for case in range(200):
        path = tmp_path / f"p{case}.csv"
        path.write_bytes(_mutate(valid, rng))
        try:
            prof = parse_profile(str(path))
        except InputError as exc:
            assert "\n" not in str(exc)
            continue
        assert np.all(np.isfinite(prof.angle(np.linspace(0, 30, 7))))


def test_fuzzed_sidecar_is_read_or_refused_cleanly(tmp_path):
    import json

    from cvgnav.logio import sidecar_paths

    rng = np.random.default_rng(5)
    log = tmp_path / "run.csv"
    log.write_text(VALID)
    meta = sidecar_paths(log)[0]
    valid = json.dumps({"format": "cvgnav-sim/1", "gyro": GyroParameters().to_dict(), "settings": {}}).encode()
    for case in range(200):
        meta.write_bytes(_mutate(valid, rng))
        try:
            read_log(log)
        except InputError as exc:
            assert "\n" not in str(exc)
