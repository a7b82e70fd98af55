"""Random-walk intensities from the innovations (cvgnav.adaptive): the search, the test, what it does to the filter."""

import math

import numpy as np
import pandas as pd
import pytest
from scipy import stats

from cvgnav import adaptive, ekf
from cvgnav.logio import TurntableLog, read_log, write_log
from cvgnav.model_selection import innovation_log_likelihood
from cvgnav.params import SEED_GYRO
from cvgnav.profiles import ConstantRate, RateSteps, ReferenceSegments, SineRate
from cvgnav.simulate import simulate
from cvgnav.stream import correct_stream
from cvgnav.temperature import TemperatureProfile
from cvgnav.units import DEG

SINE = SineRate(120 * DEG, 90 * DEG, 10.0)
PROFILES = (ConstantRate(180 * DEG), RateSteps((90 * DEG, -180 * DEG, 270 * DEG), 10.0), SINE)
# issue 11's field run (experiments/effects_study.py): 120 s at 200 Hz, reference 0-30 s and 60-70 s
FIELD = dict(duration=120.0, sample_rate=200.0, reference=ReferenceSegments(((0.0, 30.0), (60.0, 70.0))))


def _temperature_log(seed: int, fraction: float = 0.3) -> tuple:
    """The effects study's temperature case: a 20 -> 30 C ramp moves Delta(1/tau), 1/tau by ``fraction`` and turns
    theta_tau by 20 deg x fraction; temperature_c is not given to the filter."""
    g = SEED_GYRO
    gyro = g.replace(
        reference_temperature=20.0,
        damping_mismatch_per_c=fraction * g.damping_mismatch / 10.0,
        theta_tau_per_c=fraction * 2.0 * DEG,
        mean_decay_rate_per_c=fraction * g.mean_decay_rate / 10.0,
    )
    ramp = TemperatureProfile("ramp", (20.0, 30.0), source="ramp:20,30")
    res = simulate(gyro, SINE, temperature=ramp, rng=np.random.default_rng(seed), **FIELD)
    log = TurntableLog.from_simulation(res)
    frame = log.frame.drop(columns=["temperature_c"], errors="ignore")
    return res, TurntableLog(frame=frame, params=log.params, settings=log.settings)


def _after_first_reference(res, out) -> tuple[float, float]:
    """RMS of corrected minus true angle over the readout-noise floor after 30 s, and the fraction inside 1 sigma."""
    late = res.time > 30.0
    err = (out.corrected_angle - res.case_angle)[late]
    return math.sqrt(np.mean(err**2)) / res.params.readout_noise, float(
        np.mean(np.abs(err) < out.corrected_angle_sigma[late])
    )


def test_the_threshold_is_the_stated_chi2_quantile():
    assert adaptive.THRESHOLD == pytest.approx(stats.chi2.ppf(1 - 1e-3, 1), abs=1e-3)


@pytest.mark.parametrize(
    "peak, low, expected", [(1.37, 0.0, 1.37), (-0.31, -1.0, -0.31), (-0.2, 0.0, 0.0), (9.0, 0.0, 6.0)]
)
def test_the_search_finds_the_maximum_of_a_concave_likelihood(peak, low, expected):
    """f(u) = -100 (u - peak)^2 on [low, 6]: the bracket and the golden section find the peak (or the bound)."""
    calls = []

    def f(u):
        calls.append(u)
        return -100.0 * (u - peak) ** 2

    u, fu = adaptive._search(f, f(0.0), low, 6.0)
    assert abs(u - expected) < adaptive.TOLERANCE_DECADES
    assert fu == pytest.approx(f(u))
    assert len(calls) < 30


def test_the_likelihood_of_every_update_is_the_table_likelihood_plus_the_efforts():
    """A second implementation: without efforts run_log_likelihood is model_selection's; with them, the sum over the
    three measurement columns of the same formula."""
    res = simulate(SEED_GYRO.replace(effort_noise=1e-3), SINE, duration=20, sample_rate=200, efforts=True,
                   reference=ReferenceSegments(((0.0, 10.0),)), rng=np.random.default_rng(3), seed=3)  # fmt: skip
    log = TurntableLog.from_simulation(res)
    run = ekf.correct_log(log, settings=ekf.EkfSettings(model="base", gate_probability=1.0)).run
    table, n_table = innovation_log_likelihood(run.innovation, run.innovation_variance)
    parts = [
        innovation_log_likelihood(run.extra_innovation[:, j], run.extra_innovation_variance[:, j]) for j in range(3)
    ]
    total, n = adaptive.run_log_likelihood(run)
    assert n == n_table + sum(p[1] for p in parts) and parts[0][1] > 0 and parts[1][1] > 0
    assert total == pytest.approx(table + sum(p[0] for p in parts), rel=1e-12)
    bare = TurntableLog(frame=log.frame.drop(columns=["amplitude_control_per_s", "quadrature_control_per_s"]),
                        params=log.params)  # fmt: skip
    run = ekf.correct_log(bare, settings=ekf.EkfSettings(model="base")).run
    assert adaptive.run_log_likelihood(run) == innovation_log_likelihood(run.innovation, run.innovation_variance)


def _false_raises(seeds: range, **log) -> tuple[int, float]:
    raised, largest = 0, -math.inf
    for i in seeds:
        res = simulate(SEED_GYRO, PROFILES[i % 3], rng=np.random.default_rng(5000 + i), **log)
        evidence = ekf.correct_log(TurntableLog.from_simulation(res)).summary()["error_model_evidence"]
        # (the selection, not the walks: 2 of the 51 constant-rate 500 Hz logs add pickoff_error, dBIC 6.6-7.0,
        # with fixed walks alike)
        raised += any(scale != 1.0 for scale in evidence["walk_scales"].values())
        largest = max(largest, *(v for v in evidence["walk_adaptation"]["likelihood_ratios"].values() if v is not None))
    return raised, largest


def test_ideal_resonator_logs_keep_the_default_walks():
    """Six ideal logs of the field run (constant, steps, sine): no walk raised (the 51-seed version is slow)."""
    raised, largest = _false_raises(range(6), **FIELD)
    assert raised == 0 and largest < adaptive.THRESHOLD


@pytest.mark.slow
def test_the_false_raise_rate_on_ideal_resonator_logs():
    """51 seeds each of the field run and of 60 s at 500 Hz with reference 0-20 s: no walk raised (measured 0 and 0
    of 51; the largest 2 Delta ln L 4.9 and 6.8 against the threshold 10.83)."""
    for log in (FIELD, dict(duration=60.0, sample_rate=500.0, reference=ReferenceSegments(((0.0, 20.0),)))):
        raised, largest = _false_raises(range(51), **log)
        assert raised == 0 and largest < adaptive.THRESHOLD


def test_ideal_logs_give_the_numbers_of_the_fixed_walks_to_the_bit():
    res = simulate(SEED_GYRO, SINE, rng=np.random.default_rng(11), **FIELD)
    log = TurntableLog.from_simulation(res)
    adapted = ekf.correct_log(log)
    fixed = ekf.correct_log(log, settings=ekf.EkfSettings(adaptive_walks=False))
    np.testing.assert_array_equal(adapted.corrected_angle, fixed.corrected_angle)
    np.testing.assert_array_equal(adapted.corrected_angle_sigma, fixed.corrected_angle_sigma)
    assert "walk_adaptation" not in fixed.summary()["error_model_evidence"]


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_an_unlogged_temperature_drift_raises_the_damping_walk_and_the_sigma_is_honest(seed):
    """Issue 11: f = 0.3 (Delta(1/tau), 1/tau +30 %, theta_tau +6 deg over 120 s), temperature unlogged.

    With fixed walks RMS 2.0-2.05x the floor with 41-42 % inside 1 sigma, auto adds harmonic4 and
    bryan_factor_error and the run is flagged; adapted (the damping walk raised ~60x, 2 Delta ln L ~3400,
    the added groups then dropped by the backward check): RMS 1.26-1.37x, 63-65 % inside 1 sigma, the base
    model, consistent (measured, seeds 0-2)."""
    res, log = _temperature_log(seed)
    out = ekf.correct_log(log)
    s = out.summary()
    rms, inside = _after_first_reference(res, out)
    assert rms <= 3.5 and 0.55 <= inside <= 0.85
    evidence = s["error_model_evidence"]
    assert evidence["winner"] == "base" and s["consistent"] is True
    assert evidence["walk_scales"]["damping_mismatch"] > 10 and evidence["walk_scales"]["drift"] == 1.0
    fixed = ekf.correct_log(log, settings=ekf.EkfSettings(adaptive_walks=False))
    rms_fixed, inside_fixed = _after_first_reference(res, fixed)
    assert inside_fixed < 0.5 and rms < rms_fixed  # what the adaptation changed: can fail


def test_the_stream_adapts_the_walks_as_the_whole_log(tmp_path):
    res, log = _temperature_log(4)
    path = tmp_path / "t.csv"
    write_log(res, path)
    frame = read_log(path).frame.drop(columns=["temperature_c"], errors="ignore")
    frame.to_csv(path, index=False)
    whole = ekf.correct_log(read_log(path))
    streamed = correct_stream(path, tmp_path / "o.csv", chunk_rows=5000, progress=False)
    a, b = whole.summary()["error_model_evidence"], streamed.summary()["error_model_evidence"]
    assert a["walk_scales"] == b["walk_scales"] and a["winner"] == b["winner"]
    assert a["walk_scales"]["damping_mismatch"] > 10
    assert streamed.summary()["setting_damping_mismatch_walk_per_s_per_rt_h"] == pytest.approx(
        whole.settings.damping_mismatch_walk_per_s_per_rt_h, rel=1e-12
    )


def _efforts_only(seed: int, temperature: bool) -> tuple:
    """No table reference, both efforts (noise 1e-3), 120 s at 200 Hz; the turntable-free study's unlogged ramp."""
    from cvgnav.simulate import parse_temperature

    gyro = SEED_GYRO.replace(effort_noise=1e-3)
    if temperature:
        gyro = gyro.replace(damping_mismatch_per_c=5e-4, theta_tau_per_c=0.5 * DEG, mean_decay_rate_per_c=1e-3)
    res = simulate(gyro, SineRate(120 * DEG, 90 * DEG, 7.0), duration=120.0, sample_rate=200.0, efforts=True,
                   reference=ReferenceSegments(()), rng=np.random.default_rng(seed), seed=seed,
                   temperature=parse_temperature("ramp:20,40") if temperature else None)  # fmt: skip
    frame = res.to_frame().drop(columns=["temperature_c"], errors="ignore")
    return res, TurntableLog(frame=frame, params=res.params)


def test_without_reference_the_efforts_adapt_their_walks_and_not_the_drift():
    """Efforts only, the unlogged ramp: the efforts' own walk estimates are what the likelihood wants (every scale
    1.0, (c, s)'s rates carry the ramp: RMS 30-120 s 1.004 and 0.994 on seeds 1, 2); a (c, s) walk 100x its
    default (as the efforts' first differences gave before the rate states) is lowered back to it from the
    efforts' innovations (2 dlnL 155, 145; RMS 1.026 -> 1.004 and 1.086 -> 0.994, seed 1 turns consistent);
    D's walk is not tried (nothing sees D); a steady resonator keeps every walk."""
    res, log = _efforts_only(1, True)
    evidence = ekf.correct_log(log).summary()["error_model_evidence"]
    assert set(evidence["walk_scales"]) == {
        "damping_mismatch",
        "damping_mismatch_rate",
        "mean_decay",
        "frequency_mismatch",
    }
    assert all(v == 1.0 for v in evidence["walk_scales"].values())
    wrong = dict(walks_from_efforts=False, damping_mismatch_walk_per_s_per_rt_h=1e-2)
    out = ekf.correct_log(log, settings=ekf.EkfSettings(**wrong))
    assert out.summary()["error_model_evidence"]["walk_scales"]["damping_mismatch"] < 0.1
    fixed = ekf.correct_log(log, settings=ekf.EkfSettings(adaptive_walks=False, **wrong))
    late = res.time >= 30.0

    def rms(o):
        return math.sqrt(np.mean((o.corrected_angle - res.case_angle)[late] ** 2)) / res.params.readout_noise

    assert rms(out) < rms(fixed) and out.summary()["consistent"] is True
    _, steady = _efforts_only(2, False)
    assert all(v == 1.0 for v in ekf.correct_log(steady).summary()["error_model_evidence"]["walk_scales"].values())


def test_the_stream_adapts_a_log_without_reference_as_the_whole_log(tmp_path):
    """Efforts only, streamed: the walks adapted on the buffered prefix, as the whole log adapts them.

    From a (c, s) walk 100x its default (the case the adaptation must repair, above), in one chunk the
    stream is the whole log to the bit; in chunks of 5000 rows it lands on the same walk to the search's
    0.05 decade and the same corrected angle to 0.01 of the readout noise.
    """
    res, log = _efforts_only(1, True)
    path = tmp_path / "e.csv"
    log.frame.to_csv(path, index=False)
    settings = ekf.EkfSettings(walks_from_efforts=False, damping_mismatch_walk_per_s_per_rt_h=1e-2)
    whole = ekf.correct_log(read_log(path), settings=settings)
    knob = "setting_damping_mismatch_walk_per_s_per_rt_h"
    one = correct_stream(path, tmp_path / "one.csv", chunk_rows=100_000, settings=settings, progress=False)
    a, b = whole.summary(), one.summary()
    assert a["error_model_evidence"]["walk_scales"] == b["error_model_evidence"]["walk_scales"]
    assert a["error_model_evidence"]["walk_scales"]["damping_mismatch"] < 0.1 and a[knob] == b[knob]
    angle = pd.read_csv(tmp_path / "one.csv")["corrected_angle_deg"].to_numpy()
    np.testing.assert_allclose(angle, whole.corrected_angle / DEG, rtol=0, atol=1e-9)
    chunked = correct_stream(path, tmp_path / "chunked.csv", chunk_rows=5000, settings=settings, progress=False)
    assert abs(math.log10(chunked.summary()[knob] / a[knob])) < 0.05
    angle = pd.read_csv(tmp_path / "chunked.csv")["corrected_angle_deg"].to_numpy()
    np.testing.assert_allclose(angle, whole.corrected_angle / DEG, rtol=0, atol=0.01 * 0.087)
