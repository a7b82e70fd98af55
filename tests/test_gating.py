"""The innovation gate on the reference: glitches are skipped, flagged and counted, alike in every implementation."""

import numpy as np
import pytest
from scipy.stats import chi2

from cvgnav import ekf
from cvgnav.errors import InputError
from cvgnav.logio import TurntableLog
from cvgnav.noise import estimate_readout_noise
from cvgnav.params import SEED_GYRO
from cvgnav.profiles import ReferenceSegments, SineRate
from cvgnav.simulate import simulate
from cvgnav.units import DEG

SIGMA = SEED_GYRO.readout_noise
K = SEED_GYRO.bryan_factor
SEGMENTS = ReferenceSegments(((0.0, 20.0), (40.0, 50.0)))


def _correct(frame, params, **options):
    """The filter's correction of a log table, without the model selection that ``correct_log`` adds."""
    log = TurntableLog(frame=frame, params=params)
    inputs = ekf.filter_inputs(log, K)
    settings = ekf.EkfSettings(**options)
    sigma = estimate_readout_noise(inputs["gyro_angle"], inputs["time"])
    origin = float(inputs["pattern_angle"][0])
    model = ekf.EkfModel.from_settings(settings, bryan_factor=K, readout_noise=sigma, theta_origin=origin)
    return ekf.EkfCorrection(
        run=ekf.run_filter(model, **inputs),
        smoothed=None,
        settings=settings,
        readout_noise_estimated=True,
        pattern_angle_logged=log.has_pattern_angle,
    )


@pytest.fixture(scope="module")
def clean():
    return simulate(
        SEED_GYRO,
        SineRate(120.0 * DEG, 90.0 * DEG, 10.0),
        duration=60.0,
        sample_rate=500.0,
        reference=SEGMENTS,
        rng=np.random.default_rng(21),
    )


def _rms(corr, res, keep):
    err = corr.corrected_angle - res.case_angle
    return float(np.sqrt(np.mean(err[keep] ** 2)))


@pytest.mark.parametrize("pattern_angle_logged", [True, False])
def test_a_table_glitch_and_a_gyro_spike_are_gated(clean, pattern_angle_logged):
    frame = clean.to_frame()
    if not pattern_angle_logged:  # the spike then also enters the pattern angle -k alpha_g
        frame = frame.drop(columns="pattern_angle_deg")
    table_row, gyro_row = 5000, 22500  # t = 10 s and 45 s, both inside a reference segment
    dirty = frame.copy()
    dirty.loc[table_row, "table_angle_deg"] += 5.0
    dirty.loc[gyro_row, "gyro_angle_deg"] += 1000.0
    base = _correct(frame, clean.params)
    gated = _correct(dirty, clean.params)
    ungated = _correct(dirty, clean.params, gate_probability=0.0)
    assert not base.run.gated.any()
    assert np.flatnonzero(gated.run.gated).tolist() == [table_row, gyro_row]
    assert not gated.run.updated[[table_row, gyro_row]].any()
    s = gated.summary()
    assert s["gated_samples"] == 2 and s["reference_samples"] == base.summary()["reference_samples"] - 2
    assert gated.to_frame()["gated"].to_numpy().tolist() == gated.run.gated.tolist()
    # the output at the spike itself carries the spike (the reader's step bound catches that); elsewhere
    keep = (clean.time > 5.0) & (np.arange(clean.time.size) != gyro_row)
    floor = _rms(base, clean, keep)
    assert floor < 1.1 * SIGMA
    assert _rms(gated, clean, keep) < 1.1 * floor
    assert _rms(ungated, clean, keep) > 1.5 * floor  # the glitches do harm: the comparison can fail


def test_a_glitch_on_the_first_reference_sample_does_not_lock_the_filter_out(clean):
    frame = clean.to_frame()
    frame.loc[0, "table_angle_deg"] += 5.0  # taken in: the prior cannot tell it from a table offset
    corr = _correct(frame, clean.params)
    gated = np.flatnonzero(corr.run.gated)
    # every good sample after it fails the gate, until ten in a row open it
    assert gated[:10].tolist() == list(range(1, 11)) and corr.run.updated[11]
    assert gated.size < 100
    keep = clean.time > 5.0
    assert _rms(corr, clean, keep) < 1.1 * SIGMA
    # without the opening every later reference sample would be gated
    shut = _correct(frame, clean.params, gate_max_consecutive=1e9)
    assert np.count_nonzero(shut.run.gated) > 0.9 * np.count_nonzero(np.isfinite(clean.table_angle))
    assert _rms(shut, clean, keep) > 100 * SIGMA


def _glitched_inputs(seed=4):
    rng = np.random.default_rng(seed)
    res = simulate(
        SEED_GYRO,
        SineRate(100.0 * DEG, 60.0 * DEG, 5.0),
        duration=10.0,
        sample_rate=200.0,
        reference=ReferenceSegments(((0.0, 4.0), (6.0, 8.0))),
        rng=rng,
    )
    keep = np.sort(rng.choice(res.time.size, size=1500, replace=False))  # irregular sampling
    table = res.table_angle[keep].copy()
    gyro = res.gyro_angle[keep].copy()
    table[0] += 3.0 * DEG  # the first reference sample: the gated run that opens the gate
    refs = np.flatnonzero(np.isfinite(table))
    table[refs[[300, 301, 700]]] += np.array([1.0, -2.0, 0.5]) * DEG
    gyro[refs[900]] += 1000.0 * DEG
    return dict(time=res.time[keep], gyro_angle=gyro, pattern_angle=res.measured_pattern_angle[keep], table_angle=table)


@pytest.mark.parametrize("backend", ["filterpy", "numpy"])
def test_every_implementation_gates_the_same_samples(backend):
    model = ekf.EkfModel.from_settings(ekf.EkfSettings(), bryan_factor=K, readout_noise=SIGMA)
    inputs = _glitched_inputs()
    fast = ekf.run_filter(model, keep_full=True, **inputs)
    ref = ekf.run_filter(model, backend=backend, **inputs)
    assert fast.gated.sum() >= 14  # the opening run and the four glitches
    assert np.array_equal(fast.gated, ref.gated) and np.array_equal(fast.updated, ref.updated)
    scale = np.maximum(np.abs(ref.x), np.sqrt(ref.variance))
    assert np.max(np.abs(fast.x - ref.x) / scale) < 1e-12
    assert np.max(np.abs(fast.P - ref.P) / np.sqrt(np.einsum("nii,njj->nij", ref.P, ref.P))) < 1e-12
    assert fast.final_state.gate_run == ref.final_state.gate_run


def test_the_gated_run_is_carried_across_chunks_and_steps():
    model = ekf.EkfModel.from_settings(ekf.EkfSettings(), bryan_factor=K, readout_noise=SIGMA)
    inputs = _glitched_inputs()
    whole = ekf.run_filter(model, **inputs)
    cut = 5  # inside the opening run of gated samples
    assert whole.gated[cut - 1] and whole.gated[cut]
    first = ekf.run_filter(model, **{k: v[:cut] for k, v in inputs.items()})
    assert first.final_state.gate_run == cut - 1
    second = ekf.run_filter(model, state=first.final_state, **{k: v[cut:] for k, v in inputs.items()})
    assert np.array_equal(np.concatenate([first.gated, second.gated]), whole.gated)
    assert np.array_equal(np.vstack([first.x, second.x]), whole.x)
    python = ekf.run_filter(model, backend="numpy", **{k: v[:cut] for k, v in inputs.items()})
    assert python.final_state.gate_run == first.final_state.gate_run
    state = ekf.initial_state(model)
    for i in range(40):
        state, out = ekf.step(state, model, **{k: v[i] for k, v in inputs.items()})
        assert np.array_equal(out.x, whole.x[i])


def test_gate_settings():
    assert ekf.EkfSettings().gate_threshold == pytest.approx(chi2.isf(1e-6, 1), rel=1e-9)
    assert ekf.EkfSettings().gate_threshold == pytest.approx(23.928, abs=1e-3)
    assert ekf.EkfSettings(gate_probability=0.0).gate_threshold == np.inf
    assert ekf.EkfSettings(gate_probability=1.0).gate_threshold == np.inf
    assert ekf.EkfSettings.from_pairs(["gate_probability=0.999"]).gate_threshold == pytest.approx(10.83, abs=0.01)
    model = ekf.EkfModel.from_settings(ekf.EkfSettings(gate_max_consecutive=3), bryan_factor=K, readout_noise=SIGMA)
    assert model.kernel_constants().gate_max_consecutive == 3.0
    assert model.kernel_constants().gate_threshold == model.gate_threshold
    with pytest.raises(InputError, match="gate_probability must lie in"):
        ekf.EkfSettings(gate_probability=1.5)
    with pytest.raises(InputError, match="gate_max_consecutive must be a whole number"):
        ekf.EkfSettings(gate_max_consecutive=2.5)
    with pytest.raises(InputError, match="gate_max_consecutive must be a whole number"):
        ekf.EkfSettings(gate_max_consecutive=0.0)


def test_the_gated_warning_tells_chance_from_a_glitch():
    """A day's clean log gates ~43 samples by chance (43.2 M at 1e-6): said as such; one on a short log is a glitch."""
    from cvgnav import validate

    times, tables = np.array([1.0, 2.0]), np.array([10.0, 20.0])
    day = validate.gated_warning("log", times, tables, 48, expected=43.2, allowed=63)
    assert "false alarms" in day and "glitch" not in day and "up to 63" in day and "and 46 more" in day
    assert "glitch" in validate.gated_warning("log", times, tables, 70, expected=43.2, allowed=63)
    short = validate.gated_warning("log", times[:1], tables[:1], 1, expected=0.03, allowed=1)
    assert "glitch" in short and "false alarms" not in short  # chance alone would rarely give one here
    assert "glitch" in validate.gated_warning("log", times[:1], tables[:1], 1)
    assert validate.gated_warning("log", times[:0], tables[:0], 0, expected=43.2, allowed=63) is None
