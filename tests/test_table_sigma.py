"""Fixes with their own sigma (issue 14 item 2): R_i = sigma_r^2 + sigma_T,i^2, gated, and an honest sigma."""

import math

import numpy as np
import pytest

from cvgnav import ekf
from cvgnav.errors import InputError
from cvgnav.logio import TurntableLog
from cvgnav.params import SEED_GYRO
from cvgnav.profiles import ReferenceSegments, SineRate
from cvgnav.simulate import simulate
from cvgnav.units import DEG

FIX_SIGMA = 0.3  # deg: an external heading fix, much worse than the turntable


def _log_with_fixes(seed, *, gyro=SEED_GYRO, reference=20.0, every=5.0, duration=120.0):
    """Turntable reference over [0, reference), then one fix every ``every`` s with 0.3 deg of noise."""
    r = simulate(gyro, SineRate(120 * DEG, 90 * DEG, 7.0), duration=duration, rng=np.random.default_rng(seed),
                 reference=ReferenceSegments(((0.0, reference),)))  # fmt: skip
    frame = r.to_frame()
    rows = np.flatnonzero((r.time > reference) & np.isclose(np.mod(r.time + 1e-9, every), 0.0, atol=1e-6))
    noise = FIX_SIGMA * np.random.default_rng(seed + 100).normal(size=rows.size)
    frame.loc[rows, "table_angle_deg"] = r.case_angle[rows] / DEG + noise
    frame["table_sigma_deg"] = np.nan
    frame.loc[rows, "table_sigma_deg"] = FIX_SIGMA
    return r, frame, rows


def _score(out, r, after):
    keep = r.time > after
    err = (out.corrected_angle - r.case_angle)[keep]
    inside = np.abs(err) <= out.corrected_angle_sigma[keep]
    return math.sqrt(np.mean(err**2)) / r.params.readout_noise, inside


def test_fixes_with_their_own_sigma_keep_the_readout_floor_and_an_honest_sigma():
    """Reference 0-20 s, then fixes of 0.3 deg every 5 s: RMS at the floor, 68 % inside 1 sigma.

    Measured, seeds 1-4 over 20-120 s: RMS 1.057, 1.012, 1.000, 1.011 of sigma_r (the filter's
    floor on this profile with 20 s of reference: the fixes add little when the angle is known to
    sigma_r/100), 66.5-69.1 % inside 1 sigma, 68.1 % pooled.
    """
    ratios, inside = [], []
    for seed in range(1, 5):
        r, frame, rows = _log_with_fixes(seed)
        out = ekf.correct_log(TurntableLog(frame=frame, params=r.params))
        ratio, within = _score(out, r, 20.0)
        ratios.append(ratio)
        inside.append(within)
        assert out.run.updated[rows].all()  # every fix used, none gated
        R = out.run.reference_variance
        assert np.allclose(R[rows], out.model.readout_noise**2 + (FIX_SIGMA * DEG) ** 2)
        assert np.all(R[~np.isin(np.arange(R.size), rows)] == out.model.measurement_variance)
    assert np.mean(ratios) <= 1.03 and max(ratios) < 1.08
    pooled = np.concatenate(inside)
    assert 0.65 < pooled.mean() < 0.71  # 4 x 50 000 samples, strongly correlated in time


def test_a_fix_taken_as_exact_is_over_confident_where_fixes_matter():
    """With an angle random walk of 3 deg/sqrt(h) and 10 s of reference the fixes carry the angle.

    Honouring their sigma: 55-78 % inside 1 sigma; taken as exact (one table_noise_deg = 0 for
    every reference sample): 36-46 % and a larger RMS (measured 1.9/2.7/1.7 against 3.0/3.2/2.5,
    seeds 1-3), with the walks as given. One table_noise_deg = 0.3 for every reference sample
    happens to do as well here: 10 s of turntable reference weigh little against 55 fixes.
    The effect of the rows' sigma is measured with the walks fixed: the default adaptation
    (:mod:`cvgnav.adaptive`) sees the exact fixes' misfit in the innovations and, having no
    walk of the angle to raise, raises the damping phasor's 2000x on seeds 2 and 3 (inside 1
    sigma 49 and 58 %, but 7.4x and 5.5x the floor against 3.2x and 2.5x).
    """
    gyro = SEED_GYRO.replace(angle_random_walk=3.0 * DEG / 60.0)
    settings = ekf.EkfSettings(angle_random_walk_deg_per_rt_h=3.0, adaptive_walks=False)
    for seed in range(1, 4):
        r, frame, _ = _log_with_fixes(seed, gyro=gyro, reference=10.0, every=2.0)
        own = ekf.correct_log(TurntableLog(frame=frame, params=r.params), settings=settings)
        exact_log = TurntableLog(frame=frame.drop(columns=["table_sigma_deg"]), params=r.params)
        exact = ekf.correct_log(exact_log, settings=settings)
        ratio_own, in_own = _score(own, r, 10.0)
        ratio_exact, in_exact = _score(exact, r, 10.0)
        assert ratio_own < ratio_exact
        assert 0.5 < in_own.mean() < 0.85 and in_exact.mean() < 0.5


@pytest.mark.parametrize("backend", ["filterpy", "numpy"])
def test_the_python_paths_take_the_rows_sigma_too(backend):
    r, frame, rows = _log_with_fixes(3, duration=30.0, every=1.0)
    log = TurntableLog(frame=frame, params=r.params)
    inputs = ekf.filter_inputs(log, r.params.bryan_factor)
    setup = ekf.assemble_filter(bryan_factor=r.params.bryan_factor, theta_origin=0.0, settings=ekf.EkfSettings(),
                                readout_noise=r.params.readout_noise)  # fmt: skip
    fast = ekf.run_filter(setup.model, keep_full=True, **inputs)
    ref = ekf.run_filter(setup.model, backend=backend, **inputs)
    scale = np.maximum(np.abs(ref.x), np.sqrt(ref.variance))
    assert np.max(np.abs(fast.x - ref.x) / scale) < 1e-12
    np.testing.assert_allclose(fast.corrected_angle_variance, ref.corrected_angle_variance, rtol=1e-10)
    np.testing.assert_allclose(fast.innovation_variance[rows], ref.innovation_variance[rows], rtol=1e-12)
    # the smoother's sigma takes the row's R as well
    smooth = ekf.correct_log(log, smooth=True)
    assert np.all(np.isfinite(smooth.corrected_angle_sigma))


def test_a_fix_far_off_its_sigma_is_gated_and_bad_sigmas_are_refused():
    r, frame, rows = _log_with_fixes(2, duration=40.0)
    frame.loc[rows[2], "table_angle_deg"] += 30 * FIX_SIGMA  # 30 sigma off its own sigma
    out = ekf.correct_log(TurntableLog(frame=frame, params=r.params))
    assert out.run.gated[rows[2]] and out.summary()["gated_samples"] == 1
    for bad in (-0.1, 1e300):
        broken = frame.copy()
        broken.loc[rows[0], "table_sigma_deg"] = bad
        with pytest.raises(InputError, match=f"table_sigma_deg out of range at row {rows[0] + 1}"):
            ekf.correct_log(TurntableLog(frame=broken, params=r.params))
