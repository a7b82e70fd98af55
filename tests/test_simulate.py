import json

import numpy as np
import pandas as pd
import pytest

from cvgnav.averaged import ControlLoops
from cvgnav.errors import InputError
from cvgnav.params import SEED_GYRO
from cvgnav.profiles import ConstantRate, ReferenceSegments, SineRate
from cvgnav.simulate import (
    MAX_SAMPLES,
    SimulationSpec,
    parse_temperature,
    rng_from_seed,
    simulate,
    simulate_blocks,
    simulate_to,
)
from cvgnav.units import DEG, DEG_PER_H, DEG_PER_RT_H


def test_same_seed_same_numbers():
    a = simulate(SEED_GYRO, SineRate(90 * DEG, 60 * DEG, 4.0), duration=5, rng=np.random.default_rng(3))
    b = simulate(SEED_GYRO, SineRate(90 * DEG, 60 * DEG, 4.0), duration=5, rng=np.random.default_rng(3))
    c = simulate(SEED_GYRO, SineRate(90 * DEG, 60 * DEG, 4.0), duration=5, rng=np.random.default_rng(4))
    np.testing.assert_array_equal(a.gyro_angle, b.gyro_angle)
    assert not np.array_equal(a.gyro_angle, c.gyro_angle)


def test_readout_noise_and_quantisation(rng):
    noisy = SEED_GYRO.replace(readout_noise=0.05 * DEG, quality_factor_mismatch=0.0)
    r = simulate(noisy, ConstantRate(100 * DEG), duration=40, rng=rng)
    residual = r.indicated_error
    assert np.std(residual) == pytest.approx(0.05 * DEG, rel=0.02)
    # logged pattern angle and indicated angle agree exactly: theta = theta0 - k alpha_g
    np.testing.assert_allclose(r.measured_pattern_angle, -noisy.bryan_factor * r.gyro_angle, atol=1e-12)
    lsb = 0.01 * DEG
    q = simulate(noisy.replace(readout_noise=0.0, quantization=lsb), ConstantRate(100 * DEG), duration=2, rng=rng)
    steps = q.gyro_angle / lsb
    np.testing.assert_allclose(steps, np.round(steps), atol=1e-6)


def test_angle_random_walk_grows_as_sqrt_time():
    arw = 0.5 * DEG_PER_RT_H
    p = SEED_GYRO.replace(readout_noise=0.0, quality_factor_mismatch=0.0, angle_random_walk=arw)
    finals = []
    for seed in range(200):
        r = simulate(p, ConstantRate(50 * DEG), duration=100, sample_rate=10, rng=np.random.default_rng(seed))
        finals.append(r.indicated_error[-1])
    # var = ARW^2 t; the 200-run sample std is within ~15 % (3 sigma of its spread is 15 %)
    assert np.std(finals) == pytest.approx(arw * np.sqrt(100.0), rel=0.15)


def test_constant_drift_of_the_indicated_angle(rng):
    drift = 36.0 * DEG_PER_H
    p = SEED_GYRO.replace(readout_noise=0.0, quality_factor_mismatch=0.0, drift=drift)
    r = simulate(p, ConstantRate(120 * DEG), duration=100, sample_rate=50, rng=rng)
    assert np.polyfit(r.time, r.indicated_error, 1)[0] == pytest.approx(drift, rel=1e-6)


def test_reference_segments_in_the_log(rng):
    r = simulate(
        SEED_GYRO,
        ConstantRate(10 * DEG),
        duration=10,
        sample_rate=10,
        reference=ReferenceSegments.parse("2-4"),
        rng=rng,
    )
    frame = r.to_frame()
    inside = frame["table_angle_deg"].notna()
    assert frame.loc[inside, "time_s"].min() == pytest.approx(2.0)
    assert frame.loc[inside, "time_s"].max() == pytest.approx(4.0)
    np.testing.assert_allclose(frame.loc[inside, "table_angle_deg"], 10 * frame.loc[inside, "time_s"])


# --- temperature (issue 11), seeds and ranges (issue 10) ---------------------------------------


@pytest.mark.parametrize(
    "spec, times, expected",
    [
        ("constant:25", [0.0, 50.0], [25.0, 25.0]),
        ("ramp:20,40", [0.0, 5.0, 10.0], [20.0, 30.0, 40.0]),  # over the run (10 s here)
        ("ramp:20,40@4", [0.0, 2.0, 9.0], [20.0, 30.0, 40.0]),  # then held
        ("sine:30,5,8", [0.0, 2.0, 6.0], [30.0, 35.0, 25.0]),
    ],
)
def test_temperature_profiles(spec, times, expected):
    profile = parse_temperature(spec).over(10.0)
    np.testing.assert_allclose(profile.temperature(np.array(times)), expected, atol=1e-12)
    assert profile.describe() == spec


def test_temperature_table(tmp_path):
    path = tmp_path / "temp.csv"
    path.write_text("time_s,temperature_c\n0,20\n10,30\n20,25\n")
    profile = parse_temperature(str(path))
    np.testing.assert_allclose(profile.temperature(np.array([-1.0, 5.0, 15.0, 99.0])), [20.0, 25.0, 27.5, 25.0])
    path.write_text("time_s,temperature_c\n0,20\n10,nan\n")
    with pytest.raises(InputError, match="row 2: column 'temperature_c' is not a finite number"):
        parse_temperature(str(path))


@pytest.mark.parametrize(
    "spec, message",
    [
        ("ramp:20", "expected ramp:T_START,T_END"),
        ("constant:hot", "temperature must be a number"),
        ("constant:inf", "temperature must be finite"),
        ("sine:20,1,0", "period must be positive"),
        ("sine:20,1,5@3", "expected sine:MEAN,AMP,PERIOD"),
        ("ramp:20,40@-1", "ramp length must be at least"),
        ("warm", "bad temperature profile 'warm'"),
    ],
)
def test_bad_temperature_profiles_are_one_line(spec, message):
    with pytest.raises(InputError, match=message):
        parse_temperature(spec)


def test_temperature_is_logged_and_drives_the_damping(rng):
    p = SEED_GYRO.replace(readout_noise=0.0, damping_mismatch_per_c=5e-4)
    ramp = parse_temperature("ramp:15,35")
    r = simulate(p, ConstantRate(180 * DEG), duration=20, rng=rng, temperature=ramp)
    frame = r.to_frame()
    assert list(frame.columns) == ["time_s", "gyro_angle_deg", "table_angle_deg", "pattern_angle_deg", "temperature_c"]
    np.testing.assert_allclose(frame["temperature_c"], 15 + r.time)
    assert r.settings["temperature"] == "ramp:15,35"
    # the periodic error grows with Delta(1/tau)(T): the last 5 s against the first 5 s
    e = r.indicated_error - np.polyval(np.polyfit(r.time, r.indicated_error, 1), r.time)
    early, late = np.ptp(e[r.time < 5]), np.ptp(e[r.time > 15])
    d_early, d_late = p.temperature_terms(np.array([17.5, 32.5]))[1]
    assert late / early == pytest.approx(d_late / d_early, rel=0.05)
    # without a profile nothing is logged and nothing changes
    plain = simulate(SEED_GYRO, ConstantRate(180 * DEG), duration=2, rng=np.random.default_rng(1))
    assert "temperature_c" not in plain.to_frame().columns and plain.temperature is None


def test_temperature_coefficients_that_kill_the_damping_are_refused(rng):
    p = SEED_GYRO.replace(mean_decay_rate_per_c=-0.02)
    with pytest.raises(InputError, match="at 50 C the temperature coefficients"):
        simulate(p, duration=1, rng=rng, temperature=parse_temperature("constant:50"))


def test_seed_and_settings_are_checked(rng):
    with pytest.raises(InputError, match="--seed must be a non-negative integer"):
        simulate(SEED_GYRO, duration=1, rng=rng, seed=-1)
    with pytest.raises(InputError, match="--seed must be a non-negative integer"):
        rng_from_seed(-1)
    assert rng_from_seed(3).standard_normal() == np.random.default_rng(3).standard_normal()
    for kwargs, message in [
        (dict(duration=float("inf")), "duration must be finite"),
        (dict(duration=1e300), "duration must be at most"),
        (dict(sample_rate=1e300), "sample rate must be at most"),
        (dict(duration=-1.0), "must be positive"),
        (dict(theta0=1e300), "theta0 must be at most"),
        (dict(quadrature_ratio=2.0), "quadrature ratio must be at most"),
        (dict(model="slow"), "model must be 'averaged' or 'fast'"),
    ]:
        with pytest.raises(InputError, match=message):
            simulate(SEED_GYRO, rng=rng, **{"duration": 1.0, **kwargs})


def test_forcer_asymmetry_needs_the_amplitude_loop(rng):
    p = SEED_GYRO.replace(forcer_gain_asymmetry=0.01)
    with pytest.raises(InputError, match="forcer_gain_asymmetry acts through the amplitude loop"):
        simulate(p, duration=1, rng=rng)
    loops = ControlLoops(amplitude="loop", quadrature="loop")
    assert simulate(p, duration=1, rng=rng, controls=loops).time.size == 501


# --- the streamed simulator (issue 13 item 4) ------------------------------------------------

NOISY = SEED_GYRO.replace(angle_random_walk=0.3 * DEG_PER_RT_H, readout_noise=0.01 * DEG, effort_noise=1e-4)
STREAM_RUN = dict(
    profile=SineRate(60 * DEG, 90 * DEG, 3.0),
    sample_rate=500.0,
    reference=ReferenceSegments.parse("0.2-0.9,1.5-2"),
    table_noise=0.001 * DEG,
    temperature=parse_temperature("ramp:20,30"),
    efforts=True,
    theta0=0.3,
)


def _fields(result):
    names = ["time", "rate", "case_angle", "pattern_angle", "energy", "quadrature", "gyro_angle"]
    names += ["measured_pattern_angle", "table_angle", "temperature", "efforts", "true_efforts", "stationary"]
    return {name: getattr(result, name) for name in names}


@pytest.fixture
def small_blocks(monkeypatch):
    """Internal model blocks of a few hundred samples (averaged) or periods (fast): the state must carry."""
    from functools import partial

    from cvgnav import averaged, fast

    monkeypatch.setattr(averaged, "HALF_GRID_ELEMENTS", 2 * 333)
    monkeypatch.setattr(fast, "FastOptions", partial(fast.FastOptions, block_cycles=777))


@pytest.mark.parametrize("model, duration", [("averaged", 2.0), ("fast", 0.6)])
def test_blocks_give_the_whole_run_numbers(model, duration, small_blocks):
    """simulate_blocks at 7, 1000 and all rows = simulate, noise included, and leaves rng where simulate does."""
    spec = SimulationSpec(NOISY, model=model, duration=duration, seed=5, **STREAM_RUN)
    whole_rng = np.random.default_rng(5)
    whole = _fields(simulate(NOISY, model=model, duration=duration, seed=5, rng=whole_rng, **STREAM_RUN))
    assert np.std(np.diff(whole["gyro_angle"])) > 0.005 * DEG  # the noise is there to be compared
    for rows in (7, 1000, spec.n):
        rng = np.random.default_rng(5)
        blocks = list(simulate_blocks(spec, rng=rng, block_rows=rows))
        assert [len(b.time) for b in blocks[:-1]] == [rows] * (len(blocks) - 1) and len(blocks[-1].time) <= rows
        for name, value in whole.items():
            np.testing.assert_array_equal(np.concatenate([getattr(b, name) for b in blocks]), value, err_msg=name)
        assert rng.bit_generator.state == whole_rng.bit_generator.state
    assert blocks[0].settings == spec.settings and spec.settings["efforts"] is True


def test_each_noise_source_draws_what_one_generator_drew_in_turn():
    """The streams reproduce the one-generator order: averaged random walk (n - 1 draws), readout, table."""
    p = SEED_GYRO.replace(readout_noise=0.02 * DEG)
    kw = dict(duration=1.0, sample_rate=100.0, table_noise=0.003 * DEG)
    noisy = simulate(p, rng=np.random.default_rng(9), **kw)
    clean = simulate(p.replace(readout_noise=0.0), duration=1.0, sample_rate=100.0, rng=np.random.default_rng(0))
    z = np.random.default_rng(9).standard_normal(100 + 101 + 101)
    np.testing.assert_allclose(noisy.gyro_angle - clean.gyro_angle, 0.02 * DEG * z[100:201], rtol=0, atol=1e-15)
    np.testing.assert_allclose(noisy.table_angle - clean.table_angle, 0.003 * DEG * z[201:], rtol=0, atol=1e-15)


@pytest.mark.parametrize("suffix", [".csv", ".parquet"])
def test_simulate_to_writes_what_write_log_writes(tmp_path, suffix):
    from cvgnav.logio import sidecar_paths
    from cvgnav.outputs import write_log

    spec = SimulationSpec(NOISY, duration=3.0, seed=2, **STREAM_RUN)
    streamed, whole = tmp_path / f"s{suffix}", tmp_path / f"w{suffix}"
    paths = simulate_to(streamed, spec, rng=np.random.default_rng(2), block_rows=777)
    assert paths == [streamed, *sidecar_paths(streamed)]
    write_log(simulate(NOISY, duration=3.0, seed=2, rng=np.random.default_rng(2), **STREAM_RUN), whole)
    for a, b in zip([streamed, *sidecar_paths(streamed)], [whole, *sidecar_paths(whole)], strict=True):
        if a.suffix == ".json":
            meta_a, meta_b = json.loads(a.read_text()), json.loads(b.read_text())
            assert meta_a.pop("log") == streamed.name and meta_b.pop("log") == whole.name and meta_a == meta_b
        elif suffix == ".csv":
            assert a.read_bytes() == b.read_bytes()
        else:
            pd.testing.assert_frame_equal(pd.read_parquet(a), pd.read_parquet(b))
    log = pd.read_csv(streamed) if suffix == ".csv" else pd.read_parquet(streamed)
    assert {"amplitude_control_per_s", "quadrature_control_per_s", "stationary", "temperature_c"} <= set(log)


def test_streaming_refusals_are_one_line(tmp_path, rng):
    spec = SimulationSpec(SEED_GYRO, duration=1.0)
    with pytest.raises(InputError, match="block_rows must be a positive integer"):
        next(simulate_blocks(spec, rng=rng, block_rows=0))
    with pytest.raises(InputError, match="efforts must be True or False"):
        SimulationSpec(SEED_GYRO, efforts="yes")
    with pytest.raises(InputError, match="virtual rate must be a rate profile"):
        SimulationSpec(SEED_GYRO, virtual_rate=3.0)
    with pytest.raises(InputError):
        simulate_to(tmp_path / "log.txt", spec, rng=rng)
    assert not list(tmp_path.iterdir())  # nothing written, not even a staging folder
    # simulate holds the run in memory and says so; the stream takes it (a day at 500 Hz is 43.2 M rows)
    assert SimulationSpec(SEED_GYRO, duration=86400.0 * 3).n > MAX_SAMPLES
    with pytest.raises(InputError, match="holds in memory"):
        simulate(SEED_GYRO, duration=86400.0 * 3, rng=rng)
