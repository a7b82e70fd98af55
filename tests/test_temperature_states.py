"""The temperature coefficients as filter states (issue 11 item 2; cvgnav.ekf_temperature).

The issue's case (experiments/effects_study.py's temperature row): the seed gyro with Delta(1/tau)
and 1/tau changing by 30 % and theta_tau turning 6 deg over a 20 -> 30 degC ramp, sine rate
120 +- 90 deg/s, 120 s at 200 Hz, reference 0-30 s and 60-70 s; scored after the first reference.
"""

import json
import math

import numpy as np
import pytest
from scipy.stats import chi2

from cvgnav import ekf
from cvgnav.calibration import Calibration, apply_calibration
from cvgnav.cli import main
from cvgnav.consistency import true_states
from cvgnav.ekf_run import run_filter
from cvgnav.ekf_temperature import temperature_offsets, temperature_step, temperature_truth
from cvgnav.logio import TurntableLog
from cvgnav.navigation import bias_rate
from cvgnav.params import SEED_GYRO
from cvgnav.profiles import ReferenceSegments, SineRate
from cvgnav.simulate import simulate
from cvgnav.temperature import TemperatureProfile
from cvgnav.units import DEG

SINE = SineRate(120 * DEG, 90 * DEG, 10.0)
REFERENCE = ReferenceSegments(((0.0, 30.0), (60.0, 70.0)))
RAMP = TemperatureProfile("ramp", (20.0, 30.0), source="ramp:20,30")


def _gyro(fraction=0.3, turn=True):
    g = SEED_GYRO
    return g.replace(
        reference_temperature=20.0,
        damping_mismatch_per_c=fraction * g.damping_mismatch / 10.0,
        theta_tau_per_c=fraction * 2.0 * DEG if turn else 0.0,
        mean_decay_rate_per_c=fraction * g.mean_decay_rate / 10.0,
    )


def _run(seed, *, params=None, efforts=False, duration=120.0, reference=REFERENCE, temperature=RAMP):
    return simulate(
        params or _gyro(), SINE, duration=duration, sample_rate=200.0, reference=reference,
        temperature=temperature, rng=np.random.default_rng(seed), efforts=efforts,
    )  # fmt: skip


def _score(res, corr, after=30.0):
    err = corr.corrected_angle - res.case_angle
    late = res.time > after
    return (
        float(np.sqrt(np.mean(err[late] ** 2)) / res.params.readout_noise),
        float(np.mean(np.abs(err[late]) < corr.corrected_angle_sigma[late])),
    )


@pytest.mark.parametrize("efforts", [False, True])
def test_a_logged_temperature_is_corrected_at_the_floor(efforts):
    """<= 1.25x the readout-noise floor after the first reference, default settings (measured 1.003-1.010;
    the four-state filter 2.0x, with the noise-free efforts 3.4-4.1x), honest sigma, consistent."""
    for seed in (1, 2, 3):
        res = _run(seed, efforts=efforts)
        corr = ekf.correct_log(TurntableLog.from_simulation(res))
        rms, inside = _score(res, corr)
        assert rms <= 1.25, (seed, rms)
        assert 0.60 <= inside <= 0.76, (seed, inside)
        summary = corr.summary()
        assert summary["consistent"] is True
        assert corr.model.temperature_reference == 20.0  # T_0: the first logged temperature
        assert "damping_mismatch_temperature_cos" in corr.model.state_names
        assert ("mean_decay_temperature" in corr.model.state_names) is efforts
    if efforts:  # the efforts alone follow the drift too (walks raised from them): 1.00x without the states
        return
    off = ekf.correct_log(TurntableLog.from_simulation(res), settings=ekf.EkfSettings(temperature_coefficients=False))
    assert _score(res, off)[0] > 1.25  # what the states are for (1.34 with the adaptive walks, 2.03 without)


def test_the_coefficients_are_recovered_within_their_sigma():
    """A phasor linear in T (theta_tau held, Delta(1/tau) and 1/tau +30 %): the truth of the linear model is
    exact; chi-square over 5 seeds of (c_T, s_T), and of d_T with the efforts, within its 99.9 % bound."""
    params = _gyro(turn=False)
    stat, dof, stat_d = 0.0, 0, 0.0
    for seed in range(1, 6):
        res = _run(seed, params=params, efforts=True)
        corr = ekf.correct_log(TurntableLog.from_simulation(res))
        model = corr.model
        truth = temperature_truth(params, model.temperature_reference)
        x, P = corr.run.final_state.x, corr.run.final_state.P
        idx = [model.index(n) for n in ("damping_mismatch_temperature_cos", "damping_mismatch_temperature_sin")]
        err = x[idx] - np.array([truth[model.state_names[i]] for i in idx])
        stat += float(err @ np.linalg.solve(P[np.ix_(idx, idx)], err))
        dof += 2
        i = model.index("mean_decay_temperature")
        stat_d += (x[i] - truth["mean_decay_temperature"]) ** 2 / P[i, i]
    assert stat <= chi2.ppf(0.999, dof), stat
    assert stat_d <= chi2.ppf(0.999, 5), stat_d


def test_the_summary_reports_the_coefficients_in_user_terms():
    """dDelta/dT and dtheta_tau/dT at T_0 from (c, s, c_T, s_T); on the linear phasor within 4 sigma."""
    params = _gyro(turn=False)
    res = _run(4, params=params)
    s = ekf.correct_log(TurntableLog.from_simulation(res)).summary()
    assert s["temperature_reference_c"] == 20.0
    assert (
        abs(s["damping_mismatch_per_s_per_c"] - params.damping_mismatch_per_c)
        < 4 * s["damping_mismatch_sigma_per_s_per_c"]
    )
    assert abs(s["theta_tau_deg_per_c"]) < 4 * s["theta_tau_sigma_deg_per_c"]


def test_without_the_column_nothing_changes():
    """A log without temperature_c, and the knob off on one with it: the same numbers to the bit."""
    res = _run(1, duration=40.0)
    log = TurntableLog.from_simulation(res)
    bare = TurntableLog(frame=log.frame.drop(columns="temperature_c"))
    a = ekf.correct_log(bare)
    b = ekf.correct_log(log, settings=ekf.EkfSettings(temperature_coefficients=False))
    assert a.model.state_names == b.model.state_names
    np.testing.assert_array_equal(a.run.x, b.run.x)
    np.testing.assert_array_equal(a.run.corrected_angle_variance, b.run.corrected_angle_variance)


def _inputs(seed=5, n=600):
    params = _gyro().replace(effort_noise=1e-3)  # noisy efforts: a well-conditioned comparison
    res = _run(seed, params=params, efforts=True, duration=10.0, reference=ReferenceSegments(((0.0, 1.5), (2.5, 3.0))))
    keep = np.ones(res.time.size, bool)
    keep[(res.time > 1.7) & (res.time < 2.2)] = False  # a bridged dropout
    keep[n:] = False
    temperature = res.temperature[keep].copy()
    temperature[:3] = np.nan  # before any temperature: Delta T = 0
    temperature[100:140] = np.nan  # not logged: the last one holds
    temperature += np.where(np.isfinite(temperature), 2.0 * np.sin(np.arange(temperature.size) / 30.0), 0.0)
    return dict(
        time=res.time[keep], gyro_angle=res.gyro_angle[keep], pattern_angle=res.measured_pattern_angle[keep],
        table_angle=res.table_angle[keep], amplitude_effort=res.efforts[keep, 0],
        quadrature_effort=res.efforts[keep, 1], temperature=temperature,
    )  # fmt: skip


def _model(**knobs):
    settings = ekf.EkfSettings(
        amplitude_effort=True, quadrature_effort=True, temperature_coefficients=True, temperature_reference_c=21.0,
        **knobs,
    )  # fmt: skip
    return ekf.EkfModel.from_settings(
        settings, bryan_factor=SEED_GYRO.bryan_factor, readout_noise=SEED_GYRO.readout_noise, effort_noise=(1e-3, 1e-3)
    )


def _close(a, b):
    a, b = np.asarray(a, float), np.asarray(b, float)
    assert np.array_equal(np.isnan(a), np.isnan(b))
    ok = ~np.isnan(a)
    return float(np.max(np.abs(a[ok] - b[ok]) / np.maximum(np.abs(b[ok]), 1e-300), initial=0.0))


def _max_rel(a, b):
    """x and P apart relative to the state's sigma (tests/test_filter_efforts.py's measure)."""
    x = np.max(np.abs(a.x - b.x) / np.maximum(np.abs(b.x), np.sqrt(b.variance)))
    P = np.max(np.abs(a.P - b.P) / np.sqrt(np.einsum("nii,njj->nij", b.P, b.P)))
    return max(x, P)


def test_the_python_paths_give_the_kernels_numbers_with_a_temperature():
    """Compiled, numpy and filterpy agree with NaN temperatures, a dropout and the efforts: as on the
    efforts alone, the efforts pin the parameters so tightly that round-off of 1e-12 of their values is 1e-8 of
    their sigma, so the kernel must lie within 3 times the python paths' own distance of each and below 1e-7 of
    every sigma; the first 100 rows (not yet pinned) within twice the python paths' own distance there (they
    differ by 6e-10 to 8e-10 of a sigma between themselves, as much as filterpy moves when the pattern angles
    move by one ulp) and below 1e-8; the flags, the carried temperature exactly."""
    inputs = _inputs()
    model = _model(harmonic4=True, estimate_actuator_gain_error=True)
    fast = run_filter(model, **inputs, keep_full=True)
    ref = run_filter(model, **inputs, backend="filterpy")
    alt = run_filter(model, **inputs, backend="numpy")
    own = max(_max_rel(alt, ref), 1e-12)
    assert _max_rel(fast, ref) <= 3.0 * own and _max_rel(fast, alt) <= 3.0 * own and _max_rel(fast, ref) < 1e-7
    early = slice(0, 100)

    def early_distance(a, b):
        return float(
            np.max(np.abs(a.x[early] - b.x[early]) / np.maximum(np.abs(b.x[early]), np.sqrt(b.variance[early])))
        )

    own_early = max(early_distance(alt, ref), 1e-12)
    for other in (ref, alt):
        assert early_distance(fast, other) <= 2.0 * own_early and early_distance(fast, other) < 1e-8
        np.testing.assert_array_equal(fast.lock_in, other.lock_in)
        assert np.array_equal(np.isfinite(fast.extra_innovation), np.isfinite(other.extra_innovation))
        np.testing.assert_allclose(fast.corrected_angle_variance, other.corrected_angle_variance, rtol=1e-9)
        np.testing.assert_allclose(fast.bias_rate_variance, other.bias_rate_variance, rtol=1e-6)
        scale = np.sqrt(fast.bias_rate_variance)
        assert np.max(np.abs(fast.bias_rate - other.bias_rate) / scale) < 1e-7
        assert other.final_state.temperature == fast.final_state.temperature == inputs["temperature"][-1]
    ic = model.index("damping_mismatch_temperature_cos")
    assert np.all(fast.variance[-1, ic] < 0.5 * model.prior_sigma[ic] ** 2)  # the coefficients were measured


def test_chunks_and_the_navigation_rate_carry_the_temperature():
    """Chunks give the whole run's numbers (the held temperature is carried); the kept run's bias rate
    (cvgnav.navigation) is the kernel's."""
    inputs = _inputs(n=700)
    model = _model()
    whole = run_filter(model, **inputs, keep_full=True)
    state, xs = None, []
    for part in np.array_split(np.arange(inputs["time"].size), 4):
        run = run_filter(model, **{k: v[part] for k, v in inputs.items()}, state=state)
        state = run.final_state
        xs.append(run.x)
    assert _close(np.concatenate(xs), whole.x) <= 1e-12
    nav = bias_rate(whole)
    assert _close(nav.rate, whole.bias_rate) <= 1e-9
    assert _close(nav.sigma**2, whole.bias_rate_variance) <= 1e-9


def test_the_step_offsets_hold_a_missing_temperature():
    raw = np.array([np.nan, 20.0, np.nan, 22.0, 23.0])
    step, row, held = temperature_offsets(raw, 20.0)
    np.testing.assert_array_equal(row, [0.0, 0.0, 0.0, 2.0, 3.0])
    np.testing.assert_array_equal(step, [0.0, 0.0, 0.0, 1.0, 2.5])
    assert held == 23.0
    h = math.nan
    for i, value in enumerate(raw):
        h, s, r = temperature_step(h, value, 20.0)
        assert (s, r) == (step[i], row[i])
    assert temperature_offsets(raw, math.nan)[1].tolist() == [0.0] * 5


def test_true_states_of_the_coefficients_are_the_derivative_at_the_reference():
    """c_T + i s_T = (dDelta/dT + 2i Delta dtheta/dT) exp(2i theta_tau): a finite difference of the simulator's
    phasor (docs/error_model.md 5) at T_0."""
    params = _gyro()
    res = _run(1, duration=2.0)
    model = _model().__class__.from_settings(
        ekf.EkfSettings(temperature_coefficients=True, temperature_reference_c=23.0),
        bryan_factor=params.bryan_factor, readout_noise=params.readout_noise,
    )  # fmt: skip
    truth = true_states(res, model)
    names = model.state_names

    def phasor(T):
        _, d, th = (float(v) for v in params.temperature_terms(T))
        return d * np.exp(2j * th)

    h = 1e-4
    slope = (phasor(23.0 + h) - phasor(23.0 - h)) / (2 * h)
    assert truth[0, names.index("damping_mismatch_temperature_cos")] == pytest.approx(slope.real, rel=1e-6)
    assert truth[0, names.index("damping_mismatch_temperature_sin")] == pytest.approx(slope.imag, rel=1e-6)
    assert truth[0, names.index("damping_mismatch_cos")] == pytest.approx(phasor(23.0).real, rel=1e-12)


def test_a_calibration_carries_its_reference_temperature(tmp_path):
    """Calibrated on the ramp 20 -> 30 C; applied to another run of the gyro at 25 -> 30 C with reference only in
    its first 10 s: T_0 = 20 C travels, and the log is corrected at the floor."""
    res = _run(1)
    log = TurntableLog.from_simulation(res)
    corr = ekf.correct_log(log)
    path = corr.calibration(log).save(tmp_path / "cal.json")
    assert json.loads(path.read_text())["temperature_reference_c"] == 20.0
    cal = Calibration.load(path)
    assert cal.temperature_reference == 20.0 and "damping_mismatch_temperature_sin" in cal.states
    other = _run(7, reference=ReferenceSegments(((0.0, 10.0),)),
                 temperature=TemperatureProfile("ramp", (25.0, 30.0), source="ramp:25,30"))  # fmt: skip
    out = apply_calibration(TurntableLog.from_simulation(other), cal)
    assert out.model.temperature_reference == 20.0
    assert _score(other, out, after=10.0)[0] <= 1.25


def test_the_cli_corrects_a_logged_temperature(tmp_path, monkeypatch):
    """The must-show: cvgnav simulate ... --temperature ramp:20,30, then cvgnav correct LOG --method ekf (streamed)."""
    monkeypatch.chdir(tmp_path)
    (tmp_path / "gyro.toml").write_text(_gyro().to_toml())
    assert main(["simulate", "--params", "gyro.toml", "--profile", "sine:120,90,10", "--duration", "120",
                 "--sample-rate", "200", "--reference", "0-30,60-70", "--temperature", "ramp:20,30",
                 "--seed", "1", "--out", "t.csv"]) == 0  # fmt: skip
    assert main(["correct", "t.csv", "--method", "ekf", "--out", "c.csv", "--summary", "s.json"]) == 0
    summary = json.loads((tmp_path / "s.json").read_text())
    assert summary["streamed"] is True and summary["temperature_reference_c"] == 20.0
    assert summary["consistent"] is True
    import pandas as pd

    out, truth = pd.read_csv("c.csv"), pd.read_csv("t.truth.csv")
    late = out.time_s > 30.0
    err = (out.corrected_angle_deg - truth.true_case_angle_deg)[late]
    assert float(np.sqrt(np.mean(err**2))) / 0.087 <= 1.25  # the log's readout noise, deg
