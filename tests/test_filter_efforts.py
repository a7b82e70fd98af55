"""The loops' efforts as measurements (issue 12 item 3, 4): the model against the simulator, the
implementations against each other, and the corrected angle without a turntable."""

import math

import numpy as np
import pytest

from cvgnav import ekf
from cvgnav.consistency import true_states
from cvgnav.ekf_efforts import amplitude_effort_row, effort_measurement, quadrature_effort_row
from cvgnav.ekf_inputs import walks_from_efforts
from cvgnav.errors import InputError
from cvgnav.logio import TurntableLog
from cvgnav.params import SEED_GYRO
from cvgnav.profiles import RateSteps, ReferenceSegments, SineRate
from cvgnav.simulate import parse_temperature, simulate
from cvgnav.units import DEG

NOISE = 1e-3  # the efforts' white noise, 1/s and rad/s per sample
GYRO = SEED_GYRO.replace(effort_noise=NOISE)
NO_REFERENCE = ReferenceSegments(())
SINE = SineRate(120 * DEG, 90 * DEG, 7.0)
STEPS = RateSteps((60 * DEG, -90 * DEG, 150 * DEG), 20.0)


def _truth(p, names):
    """The filter's states for the simulator's parameters (at the reference temperature; docs/ekf.md)."""
    gain = 1.0 + p.actuator_gain_error
    c, s = p.damping_mismatch * math.cos(2 * p.theta_tau), p.damping_mismatch * math.sin(2 * p.theta_tau)
    values = {
        "damping_mismatch_cos": c,
        "damping_mismatch_sin": s,
        "harmonic4_cos": p.damping_harmonic4 * math.cos(4 * p.theta_tau4),
        "harmonic4_sin": p.damping_harmonic4 * math.sin(4 * p.theta_tau4),
        "mean_decay": gain * 2.0 * p.mean_decay_rate,
        "effort_offset_cos": p.actuator_gain_error * c,
        "effort_offset_sin": p.actuator_gain_error * s,
        "frequency_mismatch_cos": gain * p.frequency_mismatch_rad * math.cos(2 * p.theta_omega),
        "frequency_mismatch_sin": gain * p.frequency_mismatch_rad * math.sin(2 * p.theta_omega),
    }
    return np.array([values.get(name, 0.0) for name in names])


def _effort_model(**settings):
    s = ekf.EkfSettings(amplitude_effort=True, quadrature_effort=True, effort_noise_per_s=NOISE, **settings)
    return ekf.EkfModel.from_settings(s, bryan_factor=GYRO.bryan_factor, readout_noise=GYRO.readout_noise)


def _rms_ratio(corrected, sim, after=0.0):
    keep = sim.time >= after
    return math.sqrt(np.mean((corrected - sim.case_angle)[keep] ** 2)) / sim.params.readout_noise


@pytest.mark.parametrize(
    "changes",
    [{"damping_harmonic4": 0.004, "theta_tau4": 10 * DEG}, {"actuator_gain_error": 0.03}],
    ids=["4theta", "g"],
)
def test_the_effort_measurement_is_the_simulators_effort(changes):
    """h(x_true) at the true pattern angle is the averaged model's logged effort (4-theta term, gain error g)."""
    p = SEED_GYRO.replace(**changes)
    r = simulate(p, SINE, duration=4.0, rng=np.random.default_rng(0), efforts=True)
    model = _effort_model(harmonic4=True, estimate_actuator_gain_error=True)
    x = _truth(p, model.state_names)
    h_a, H_a, slope_a, _ = effort_measurement(model, np.tile(x, (r.time.size, 1)), r.pattern_angle, "amplitude_effort")
    h_q, _, _, _ = effort_measurement(model, x, r.pattern_angle, "quadrature_effort")
    np.testing.assert_allclose(h_a, r.efforts[:, 0], rtol=1e-12, atol=1e-14)
    np.testing.assert_allclose(h_q, r.efforts[:, 1], rtol=1e-12, atol=1e-14)
    assert np.ptp(r.efforts[:, 0]) > 0.02 and np.ptp(r.efforts[:, 1]) > 0.3  # the comparison can fail
    # the compiled rows give the numpy numbers; H and dh/dtheta against finite differences
    ix = model.state_index()
    H = np.empty(model.dim)
    for i in (0, 333, 1500):
        theta = r.pattern_angle[i]
        h, slope = amplitude_effort_row(x, theta, ix, H)
        assert h == pytest.approx(h_a[i], rel=1e-14) and slope == pytest.approx(slope_a[i], rel=1e-12)
        np.testing.assert_allclose(H, H_a[i], rtol=1e-14, atol=1e-16)
        for row in (amplitude_effort_row, quadrature_effort_row):
            h0, slope0 = row(x, theta, ix, H)
            for j in range(model.dim):
                step = 1e-6 * max(abs(x[j]), 1e-3)
                xp, xm = x.copy(), x.copy()
                xp[j] += step
                xm[j] -= step
                numeric = (row(xp, theta, ix, np.empty(model.dim))[0] - row(xm, theta, ix, np.empty(model.dim))[0]) / (
                    2 * step
                )
                assert numeric == pytest.approx(H[j], rel=1e-6, abs=1e-9), (row.__name__, model.state_names[j])
            d = 1e-6
            numeric = (
                row(x, theta + d, ix, np.empty(model.dim))[0] - row(x, theta - d, ix, np.empty(model.dim))[0]
            ) / (2 * d)
            assert numeric == pytest.approx(slope0, rel=1e-6, abs=1e-9)


def _mixed_inputs(n=1500):
    """A log with every optional input: efforts, a stationary stretch, fixes with their own sigma, a dropout."""
    r = simulate(GYRO, SINE, duration=8.0, sample_rate=200.0, rng=np.random.default_rng(4), efforts=True,
                 reference=ReferenceSegments(((0.0, 2.0),)))  # fmt: skip
    keep = np.r_[0:900, 1000 : r.time.size][:n]  # a 0.5 s dropout at 4.5 s
    table = r.table_angle.copy()
    fixes = np.arange(450, table.size, 150)
    table[fixes] = r.case_angle[fixes] + 0.3 * DEG * np.random.default_rng(5).normal(size=fixes.size)
    sigma = np.full(table.size, np.nan)
    sigma[fixes] = 0.3 * DEG
    still = np.zeros(table.size)
    still[1100:1300] = 1.0  # not physical: the implementations must agree on the arithmetic
    amplitude = r.efforts[:, 0].copy()
    amplitude[::7] = np.nan  # rows without an effort
    return dict(
        time=r.time[keep], gyro_angle=r.gyro_angle[keep], pattern_angle=r.measured_pattern_angle[keep],
        table_angle=table[keep], table_sigma=sigma[keep], amplitude_effort=amplitude[keep],
        quadrature_effort=r.efforts[keep, 1], stationary=still[keep],
    )  # fmt: skip


def _max_rel(a, b):
    x = np.max(np.abs(a.x - b.x) / np.maximum(np.abs(b.x), np.sqrt(b.variance)))
    P = np.max(np.abs(a.P - b.P) / np.sqrt(np.einsum("nii,njj->nij", b.P, b.P)))
    return max(x, P)


@pytest.mark.parametrize("options", [{}, {"estimate_actuator_gain_error": True, "estimate_scale_factor_error": True}])
def test_the_python_paths_reproduce_the_kernel_with_every_measurement(options):
    # thousands of effort updates with R ~ 1e-6 (1/s)^2 pin (c, s) to 4e-5 of values of 1e-2: round-off of
    # 1e-12 of the values is 1e-8 of their sigma. The two independent python implementations differ from
    # each other by as much (measured 9.4e-9 and 3.4e-10 for the two option sets), the kernel from either
    # by 0.6-2.6 times that: the kernel must be within 3 times the python paths' own distance of each,
    # and below 1e-7 of every sigma
    model = _effort_model(stationary_updates=True, **options)
    inputs = _mixed_inputs()
    fast = ekf.run_filter(model, keep_full=True, **inputs)
    ref = ekf.run_filter(model, backend="filterpy", **inputs)
    alt = ekf.run_filter(model, backend="numpy", **inputs)
    own = max(_max_rel(alt, ref), 1e-12)
    assert _max_rel(fast, ref) <= 3.0 * own and _max_rel(fast, alt) <= 3.0 * own and _max_rel(fast, ref) < 1e-7
    early = slice(0, 200)  # before the efforts have pinned the parameters: 1e-12 as for the table alone
    for other in (ref, alt):
        x = np.abs(fast.x[early] - other.x[early]) / np.maximum(np.abs(other.x[early]), np.sqrt(other.variance[early]))
        assert x.max() < 1e-9
    for other in (ref, alt):
        assert np.array_equal(fast.updated, other.updated) and np.array_equal(fast.extra_gated, other.extra_gated)
        used = np.isfinite(fast.extra_innovation)
        assert np.array_equal(used, np.isfinite(other.extra_innovation))
        scale = np.sqrt(other.extra_innovation_variance[used])
        assert np.max(np.abs(fast.extra_innovation[used] - other.extra_innovation[used]) / scale) < 1e-7
        np.testing.assert_allclose(fast.corrected_angle_variance, other.corrected_angle_variance, rtol=1e-9)
        assert np.max(np.abs(fast.corrected_angle - other.corrected_angle) / fast.corrected_angle_sigma) < 1e-7
    assert used[:, 0].sum() > 1000 and used[:, 1].sum() > 1200 and used[:, 2].sum() > 150  # every kind occurs
    # the stationary rows' output variance is that of an update holding the readout noise (below sigma_r^2 + P_ee)
    rows = used[:, 2]
    ia = model.index("angle_error")
    assert np.all(fast.corrected_angle_variance[rows] < fast.variance[rows, ia] + model.readout_noise**2)


def test_chunks_and_online_steps_carry_every_measurement():
    model = _effort_model(stationary_updates=True)
    inputs = _mixed_inputs(n=1300)
    whole = ekf.run_filter(model, **inputs)
    cut = 1150  # inside the stationary stretch: the held angle is not reset at the chunk's start
    first = ekf.run_filter(model, **{k: v[:cut] for k, v in inputs.items()})
    second = ekf.run_filter(model, state=first.final_state, **{k: v[cut:] for k, v in inputs.items()})
    assert np.array_equal(np.vstack([first.x, second.x]), whole.x)
    assert np.array_equal(second.corrected_angle_variance, whole.corrected_angle_variance[cut:])
    state = first.final_state
    for i in range(cut, cut + 40):
        state, out = ekf.step(state, model, **{k: float(v[i]) for k, v in inputs.items()})
        assert np.array_equal(out.x, whole.x[i]) and out.corrected_angle_sigma == whole.corrected_angle_sigma[i]


@pytest.mark.parametrize("seed", [1, 2])
@pytest.mark.parametrize("profile", [SINE, STEPS], ids=["sine", "steps"])
def test_the_amplitude_effort_corrects_a_log_without_any_reference(seed, profile):
    """Issue 12: no turntable reference at all, the efforts logged: corrected RMS <= 1.10x the readout floor.

    The angle is relative to the first sample (its offset unobservable without reference: the
    simulated gyro starts at the case angle, as in the calibration tests), the drift D known only
    by its prior (the seed gyro has none). Measured 0.995-1.018 on seeds 1-3, both profiles (effort
    noise 1e-4: 0.994-1.000; 1e-2: 1.027-1.060).
    """
    r = simulate(GYRO, profile, duration=60.0, rng=np.random.default_rng(seed), efforts=True, reference=NO_REFERENCE)
    log = TurntableLog.from_simulation(r)
    out = ekf.correct_log(log)
    assert "mean_decay" in out.model.state_names and out.summary()["reference_samples"] == 0
    assert _rms_ratio(out.corrected_angle, r) <= 1.10
    raw = math.sqrt(np.mean((r.gyro_angle - r.case_angle) ** 2)) / GYRO.readout_noise
    assert raw > 5  # the uncorrected gyro is far off: the test can fail
    # without the efforts such a log is refused
    bare = TurntableLog(
        frame=log.frame.drop(columns=["amplitude_control_per_s", "quadrature_control_per_s", "stationary"])
    )
    with pytest.raises(InputError, match="no reference samples"):
        ekf.correct_log(bare)
    s = out.summary()
    # the damping and frequency mismatch from the efforts alone, within 4 sigma of the truth
    assert abs(s["damping_mismatch_per_s"] - GYRO.damping_mismatch) < 4 * s["damping_mismatch_sigma_per_s"]
    assert abs(s["theta_tau_deg"] - GYRO.theta_tau / DEG) < 4 * s["theta_tau_sigma_deg"]
    assert abs(s["mean_decay_per_s"] - 2 * GYRO.mean_decay_rate) < 4 * s["mean_decay_sigma_per_s"]
    assert abs(s["amplitude_effort_noise_per_s"] / NOISE - 1) < 0.03  # estimated from the column
    # without reference the consistency test runs on the amplitude effort's innovations
    assert s["consistent"] is True and abs(s["mean_nis"] - 1) < 0.03 and s["nis_windows"] >= 50


def test_the_quadrature_effort_gives_the_frequency_mismatch():
    """frequency_mismatch_hz and theta_omega_deg from the quadrature effort, against the simulated truth."""
    p = GYRO.replace(frequency_mismatch=0.05, theta_omega=-25 * DEG)
    r = simulate(p, STEPS, duration=30.0, rng=np.random.default_rng(7), efforts=True)
    s = ekf.correct_log(TurntableLog.from_simulation(r)).summary()
    assert abs(s["frequency_mismatch_hz"] - 0.05) < 4 * s["frequency_mismatch_sigma_hz"]
    assert abs(s["theta_omega_deg"] + 25.0) < 4 * s["theta_omega_sigma_deg"]
    assert s["frequency_mismatch_sigma_hz"] < 1e-4 and s["theta_omega_sigma_deg"] < 0.05
    assert abs(s["quadrature_effort_noise_rad_s"] / NOISE - 1) < 0.03


def test_a_temperature_drift_is_tracked_by_the_efforts():
    """Issue 12: Delta(1/tau), theta_tau and 2/tau drifting with an unlogged temperature, reference only 0-30 s.

    With the efforts <= 1.15x the floor over 30-120 s (measured 1.003; 1.018 before (c, s) had rate states,
    with their walk raised from the efforts' block fits instead; effort noise 1e-4: 1.010, 1e-2: 1.187
    then); without them 4.3x. d and (c, s) follow the ramp through their rate states (d with a walk on
    d alone: 1.052): the rate of (c, s) at the end is the truth's within 3 sigma (measured z 0.22 and
    -0.96, sigma 5e-6 of a 1e-4 1/s^2 rate), and (c, s)'s own walk stays at its default.
    """
    p = GYRO.replace(damping_mismatch_per_c=5e-4, theta_tau_per_c=0.5 * DEG, mean_decay_rate_per_c=1e-3)
    r = simulate(p, SINE, duration=120.0, rng=np.random.default_rng(1), efforts=True,
                 reference=ReferenceSegments(((0.0, 30.0),)), temperature=parse_temperature("ramp:20,40"))  # fmt: skip
    log = TurntableLog.from_simulation(r)
    log = TurntableLog(frame=log.frame.drop(columns="temperature_c"))  # the temperature is not logged
    out = ekf.correct_log(log)
    assert _rms_ratio(out.corrected_angle, r, after=30.0) <= 1.15
    assert out.settings.damping_mismatch_walk_per_s_per_rt_h == ekf.EkfSettings().damping_mismatch_walk_per_s_per_rt_h
    rows = [out.model.index(name) for name in ("damping_mismatch_rate_cos", "damping_mismatch_rate_sin")]
    truth = true_states(r, out.model)[-1, rows]  # d(c, s)/dt of the simulated ramp
    sigma = np.sqrt(out.run.variance[-1, rows])
    assert np.all(np.abs(out.run.x[-1, rows] - truth) < 3 * sigma) and np.all(sigma < 0.1 * np.hypot(*truth))
    bare = TurntableLog(frame=log.frame.drop(columns=["amplitude_control_per_s", "quadrature_control_per_s"]))
    assert _rms_ratio(ekf.correct_log(bare).corrected_angle, r, after=30.0) > 3.0


def test_walks_stay_at_their_knobs_on_a_steady_resonator():
    r = simulate(GYRO, SINE, duration=60.0, rng=np.random.default_rng(3), efforts=True)
    inputs = ekf.filter_inputs(TurntableLog.from_simulation(r), GYRO.bryan_factor)
    settings = ekf.resolve_measurements(ekf.EkfSettings(), inputs)
    assert settings.amplitude_effort and settings.quadrature_effort and not settings.stationary_updates
    out = walks_from_efforts(settings, inputs)
    floors = dict(amplitude_effort_floor_per_s=None, quadrature_effort_floor_rad_s=None, effort_start_s=None)
    assert out.replace(**floors) == settings  # the walks stay
    # the noise floor of these noise-free ideal-loop efforts: their resolution only (2^-24 |z| / sqrt(12)),
    # no model error and no start-up transient found (cvgnav.ekf_effort_floor)
    z = np.abs(inputs["amplitude_effort"][np.isfinite(inputs["amplitude_effort"])])
    assert out.amplitude_effort_floor_per_s == pytest.approx(np.median(z) * 2.0**-24 / np.sqrt(12.0), rel=1e-9)
    assert out.effort_start_s is None
    assert walks_from_efforts(settings.replace(walks_from_efforts=False), inputs).walks_from_efforts is False


def test_the_actuator_gain_error_is_identified_against_a_reference():
    """g scales the efforts, not the drift: with reference throughout, g comes out within 4 sigma."""
    p = GYRO.replace(actuator_gain_error=0.05)
    r = simulate(p, SINE, duration=60.0, rng=np.random.default_rng(2), efforts=True)
    out = ekf.correct_log(TurntableLog.from_simulation(r), settings=ekf.EkfSettings(estimate_actuator_gain_error=True))
    s = out.summary()
    assert (
        abs(s["actuator_gain_error"] - 0.05) < 4 * s["actuator_gain_error_sigma"]
        and s["actuator_gain_error_sigma"] < 0.02
    )
    assert abs(s["damping_mismatch_per_s"] - p.damping_mismatch) < 4 * s["damping_mismatch_sigma_per_s"]
    assert _rms_ratio(out.corrected_angle, r, after=5.0) < 1.05


def test_switches_and_refusals():
    r = simulate(GYRO, SINE, duration=6.0, rng=np.random.default_rng(3), efforts=True)
    log = TurntableLog.from_simulation(r)
    off = ekf.correct_log(log, settings=ekf.EkfSettings(amplitude_effort=False, quadrature_effort=False))
    assert "mean_decay" not in off.model.state_names and "frequency_mismatch_cos" not in off.model.state_names
    assert ekf.EkfSettings.from_pairs(["amplitude_effort=auto"]).amplitude_effort is None
    frame = log.frame.astype({"amplitude_control_per_s": object})
    frame.loc[5, "amplitude_control_per_s"] = "x"
    with pytest.raises(InputError, match="amplitude_control_per_s row 6"):
        ekf.correct_log(TurntableLog(frame=frame))
    frame = log.frame.copy()
    frame.loc[5, "stationary"] = 2.0
    with pytest.raises(InputError, match="stationary out of range at row 6"):
        ekf.correct_log(TurntableLog(frame=frame))
    with pytest.raises(InputError, match="effort's noise is unknown"):
        ekf.EkfModel.from_settings(ekf.EkfSettings(amplitude_effort=True), bryan_factor=0.38, readout_noise=1e-3)


def test_a_streamed_log_with_efforts_and_no_reference(tmp_path):
    import pandas as pd

    from cvgnav.stream import correct_stream

    r = simulate(GYRO, SINE, duration=12.0, rng=np.random.default_rng(6), efforts=True, reference=NO_REFERENCE)
    log = TurntableLog.from_simulation(r)
    path, out = tmp_path / "run.csv", tmp_path / "out.csv"
    log.frame.to_csv(path, index=False)
    # the stream estimates the noises and the walks on its first chunk: give them to compare numbers
    settings = ekf.EkfSettings(readout_noise_deg=GYRO.readout_noise / DEG, effort_noise_per_s=NOISE)
    result = correct_stream(path, out, chunk_rows=2500, progress=False, settings=settings)
    whole = ekf.correct_log(log, settings=settings)
    streamed = pd.read_csv(out)
    np.testing.assert_allclose(streamed["corrected_angle_deg"], whole.corrected_angle / DEG, rtol=0, atol=1e-9)
    assert result.summary()["reference_samples"] == 0 and "mean_decay" in result.model.state_names
    assert result.summary()["consistent"] == whole.summary()["consistent"] is True
    assert _rms_ratio(whole.corrected_angle, r) < 1.1


def test_the_fast_model_without_any_reference():
    """Issue 12 on the independent model: the fast-variable pendulum with its readout, efforts, no reference.

    Measured (30 s, sine, seeds 1, 2): 0.998 and 1.005 sigma_r, consistent (mean NIS 0.987, 1.003). Its
    first effort was 0 (no carrier period had passed yet): without the glitch screen it was taken in
    with the diffuse prior, locked the good samples out for 10 rows and left 57x. The fast model now
    logs the rates its ideal loops cancel at t = 0 (cvgnav.fast._ideal_rates), so nothing is screened out.
    """
    r = simulate(GYRO, SINE, duration=30.0, rng=np.random.default_rng(1), efforts=True, reference=NO_REFERENCE,
                 model="fast")  # fmt: skip
    out = ekf.correct_log(TurntableLog.from_simulation(r))
    assert _rms_ratio(out.corrected_angle, r) <= 1.10
    assert out.summary()["consistent"] is True
    assert not any("_control_per_s: " in w and "sample(s)" in w for w in out.warnings), out.warnings


def test_an_effort_glitch_is_left_out_and_named():
    from cvgnav.ekf_inputs import screen_efforts

    r = simulate(GYRO, SINE, duration=10.0, rng=np.random.default_rng(8), efforts=True, reference=NO_REFERENCE)
    frame = r.to_frame()
    frame.loc[1234, "quadrature_control_per_s"] += 0.5  # 500 sigma
    log = TurntableLog(frame=frame, params=r.params)
    inputs = ekf.filter_inputs(log, GYRO.bryan_factor)
    screened, rows = screen_efforts(inputs)
    assert list(rows) == ["quadrature_effort"] and rows["quadrature_effort"].tolist() == [1234]
    assert np.isnan(screened["quadrature_effort"][1234]) and np.isfinite(inputs["quadrature_effort"][1234])
    # a clean column loses nothing (10 robust sigmas: no false alarm in 5000 samples)
    assert "amplitude_effort" not in rows
    out = ekf.correct_log(log)
    assert any("quadrature_control_per_s: 1 sample(s)" in w and "row 1235" in w for w in out.warnings)
    clean = ekf.correct_log(TurntableLog.from_simulation(r))
    assert abs(_rms_ratio(out.corrected_angle, r) - _rms_ratio(clean.corrected_angle, r)) < 0.01
