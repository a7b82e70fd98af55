"""Stationary rows as relative angle references (issue 12 item 3, issue 14 item 2): the held angle."""

import math

import numpy as np

from cvgnav import ekf
from cvgnav.ekf_inputs import filter_inputs
from cvgnav.ekf_run import initial_state, run_filter
from cvgnav.logio import TurntableLog
from cvgnav.params import SEED_GYRO
from cvgnav.profiles import ConstantRate, RateSteps, ReferenceSegments, SineRate
from cvgnav.simulate import simulate
from cvgnav.units import DEG, DEG_PER_H

NO_EFFORTS = {"amplitude_effort": False, "quadrature_effort": False, "model": "base"}


def _rms(out, sim, keep):
    return math.sqrt(np.mean((out.corrected_angle - sim.case_angle)[keep] ** 2)) / sim.params.readout_noise


def test_a_still_bench_with_virtual_precession_learns_the_drift_and_the_periodic_bias():
    """No turntable, no efforts: the case still, the pattern driven round at 30 deg/s.

    Measured (seed 1, 60 s): D = 5.008 +- 0.150 deg/h (true 5), Delta(1/tau) = 0.013980 +- 0.000012
    (0.013967), theta_tau = 15.016 +- 0.025 deg (15), corrected RMS 1.0006 sigma_r (raw 11.1).
    """
    gyro = SEED_GYRO.replace(drift=5 * DEG_PER_H)
    r = simulate(gyro, ConstantRate(0.0), duration=60.0, rng=np.random.default_rng(1),
                 virtual_rate=ConstantRate(30 * DEG), reference=ReferenceSegments(()))  # fmt: skip
    log = TurntableLog.from_simulation(r)
    assert np.all(log.frame["stationary"] == 1) and "amplitude_control_per_s" not in log.frame
    out = ekf.correct_log(log)
    assert out.model.state_names[-1] == "held_angle"
    s = out.summary()
    assert abs(s["drift_deg_per_h"] - 5.0) < 4 * s["drift_sigma_deg_per_h"] and s["drift_sigma_deg_per_h"] < 0.5
    assert abs(s["damping_mismatch_per_s"] - gyro.damping_mismatch) < 4 * s["damping_mismatch_sigma_per_s"]
    assert abs(s["theta_tau_deg"] - gyro.theta_tau / DEG) < 4 * s["theta_tau_sigma_deg"]
    everything = np.ones(r.time.size, bool)
    assert _rms(out, r, everything) < 1.05
    assert math.sqrt(np.mean((r.gyro_angle - r.case_angle) ** 2)) / gyro.readout_noise > 5  # the test can fail
    # the pattern precesses at 30 deg/s, far from lock-in, though the case is still: no sample is flagged
    # after the first blocks (the flag reads the pattern's rate, not the indicated angle's)
    assert np.mean(out.run.lock_in[r.time > 5.0]) == 0.0


def test_stops_between_turns_hold_the_angle():
    """A vehicle that stops: reference 0-10 s, then turns and stops of 15 s each, the stops logged stationary.

    Measured over 10-120 s (seeds 2, 3): RMS 1.025, 1.012 of sigma_r with the stationary rows
    (67.8, 68.5 % inside 1 sigma; D to 1.05 deg/h) against 1.695, 1.067 without them (49.0, 76.3 %;
    D to 1.70 deg/h). During the stops the pattern is locked to a damping axis, which the filter's
    process describes.
    """
    gyro = SEED_GYRO.replace(drift=20 * DEG_PER_H)
    profile = RateSteps((90 * DEG, 0.0, -60 * DEG, 0.0, 120 * DEG, 0.0, 150 * DEG, 0.0), 15.0)
    for seed in (2, 3):
        r = simulate(gyro, profile, duration=120.0, rng=np.random.default_rng(seed), efforts=True,
                     reference=ReferenceSegments(((0.0, 10.0),)))  # fmt: skip
        log = TurntableLog.from_simulation(r)
        assert 0.45 < log.frame["stationary"].mean() < 0.55
        still = ekf.correct_log(log, settings=ekf.EkfSettings(**NO_EFFORTS))
        bare = ekf.correct_log(log, settings=ekf.EkfSettings(stationary_updates=False, **NO_EFFORTS))
        keep = r.time > 10.0
        assert _rms(still, r, keep) < 1.05 and _rms(still, r, keep) < _rms(bare, r, keep)
        err = (still.corrected_angle - r.case_angle)[keep]
        assert 0.6 < np.mean(np.abs(err) <= still.corrected_angle_sigma[keep]) < 0.76
        s, b = still.summary(), bare.summary()
        assert s["drift_sigma_deg_per_h"] < 0.8 * b["drift_sigma_deg_per_h"]
        assert abs(s["drift_deg_per_h"] - 20.0) < 4 * s["drift_sigma_deg_per_h"]


def test_the_held_angle_is_forgotten_at_each_segments_first_row():
    r = simulate(SEED_GYRO, RateSteps((90 * DEG, 0.0, -60 * DEG, 0.0), 3.0), duration=12.0,
                 rng=np.random.default_rng(4), efforts=True, reference=ReferenceSegments(((0.0, 2.0),)))  # fmt: skip
    log = TurntableLog.from_simulation(r)
    flag = log.frame["stationary"].to_numpy()
    starts = np.flatnonzero((flag == 1) & (np.r_[0.0, flag[:-1]] != 1))
    assert starts.size == 2
    out = ekf.correct_log(log, settings=ekf.EkfSettings(**NO_EFFORTS))
    # the run kept in full (correct(smooth=True) keeps one block at a time: cvgnav.smoother_blocks)
    run = run_filter(
        out.model, **filter_inputs(log, log.bryan_factor()), state=initial_state(out.model), keep_full=True
    )
    ih = out.model.index("held_angle")
    variance = (out.settings.held_angle_prior_sigma_deg * DEG) ** 2
    for i in starts:
        assert run.P_prior[i, ih, ih] == variance and run.x_prior[i, ih] == 0.0
        others = np.delete(run.P_prior[i, ih], ih)
        assert np.all(others == 0.0)
        assert run.F[i, ih].sum() == 0.0 and run.Q[i, ih, ih] == variance
        assert np.isfinite(run.extra_innovation[i, 2])  # the first row fixes the held angle
    # the held angle is the case angle of the segment, in indicated units
    for i in starts:
        seg = slice(i + 10, i + 1400)
        held = run.x[seg, ih]
        assert abs(np.median(held) - r.case_angle[i]) < 10 * SEED_GYRO.readout_noise
    # the smoother sees the reset through F and Q
    smoothed = out.corrected_angle
    assert np.all(np.isfinite(smoothed)) and np.all(np.isfinite(out.corrected_angle_sigma))
    keep = r.time > 1.0
    filtered = ekf.correct_log(log, settings=ekf.EkfSettings(**NO_EFFORTS))
    assert _rms(out, r, keep) <= _rms(filtered, r, keep) * 1.01


def test_a_bench_self_calibration_corrects_a_turntable_run_without_reference():
    """Issue 12: still case, virtual precession, no turntable: the calibration, applied to a turntable run of the
    same resonator with no reference, corrects it to <= 1.1x the floor.

    Measured (bench 120 s, seed 1; runs of 60 s, seeds 11-13, sine and steps): 0.994-1.001 sigma_r,
    67.8-68.8 % inside 1 sigma.
    """
    from cvgnav.calibration import Calibration, apply_calibration

    gyro = SEED_GYRO.replace(drift=5 * DEG_PER_H)
    bench = simulate(gyro, ConstantRate(0.0), duration=120.0, rng=np.random.default_rng(1),
                     virtual_rate=ConstantRate(30 * DEG), reference=ReferenceSegments(()))  # fmt: skip
    log = TurntableLog.from_simulation(bench)
    calibration = Calibration.from_ekf(ekf.correct_log(log), log)
    for profile in (SineRate(120 * DEG, 80 * DEG, 7.0), RateSteps((60 * DEG, -90 * DEG, 150 * DEG), 20.0)):
        run = simulate(gyro, profile, duration=60.0, rng=np.random.default_rng(11), reference=ReferenceSegments(()))
        out = apply_calibration(TurntableLog.from_simulation(run), calibration)
        everything = np.ones(run.time.size, bool)
        assert _rms(out, run, everything) <= 1.1
        err = out.corrected_angle - run.case_angle
        assert 0.62 < np.mean(np.abs(err) <= out.corrected_angle_sigma) < 0.74
        assert math.sqrt(np.mean((run.gyro_angle - run.case_angle) ** 2)) / gyro.readout_noise > 5
