"""The efforts from a diffuse start, and a short reference: the slope's own uncertainty in the effort's R,
the filter's sigma against its errors over seeds, and the warning when the angle's sigma has grown.

The case: the seed gyro (noise-free efforts, the simulator's default), sine 120 +- 90 deg/s of period
10 s, 60 s at 200 Hz, table reference 0-3 s only, efforts logged (``cvgnav simulate --profile
sine:120,90,10 --duration 60 --sample-rate 200 --reference 0-3 --efforts``).
"""

import importlib.util
import math
import sys
from pathlib import Path

import numpy as np
import pytest

from cvgnav import ekf
from cvgnav.distributions import chi2_ppf
from cvgnav.ekf_efforts import amplitude_effort_row, quadrature_effort_row, slope_gradient
from cvgnav.innovations import ljung_box
from cvgnav.logio import TurntableLog
from cvgnav.params import SEED_GYRO
from cvgnav.profiles import ReferenceSegments, SineRate
from cvgnav.simulate import simulate
from cvgnav.units import DEG

SINE = SineRate(120 * DEG, 90 * DEG, 10.0)


def _case(seed, reference=(0.0, 3.0), sample_rate=200.0):
    segments = ReferenceSegments(() if reference is None else (reference,))
    sim = simulate(SEED_GYRO, SINE, duration=60.0, sample_rate=sample_rate, rng=np.random.default_rng(seed),
                   reference=segments, efforts=True, seed=seed)  # fmt: skip
    return sim, ekf.correct_log(TurntableLog(frame=sim.to_frame(), params=sim.params))


def _whiteness(run, column=0):
    """Ljung-Box p of the effort's normalised innovations over the whole run, and their mean square."""
    nu = run.extra_innovation[:, column] / np.sqrt(run.extra_innovation_variance[:, column])
    nu = nu[np.isfinite(nu)]
    c = nu - nu.mean()
    r = np.array([c[:-k] @ c[k:] for k in range(1, 21)]) / (c @ c)
    return ljung_box(r, nu.size)[1], float(np.mean(nu**2))


def _start_z(sim, out, end=3.0):
    """Largest |error| / sigma of c, s and d over t < end (the truth: the simulator's constants)."""
    p, m = sim.params, out.model
    truth = {
        "damping_mismatch_cos": p.damping_mismatch * math.cos(2 * p.theta_tau),
        "damping_mismatch_sin": p.damping_mismatch * math.sin(2 * p.theta_tau),
        "mean_decay": 2 * p.mean_decay_rate,
    }
    early = out.run.time < end
    z = [(out.states[early, m.index(k)] - v) / np.sqrt(out.state_variance[early, m.index(k)]) for k, v in truth.items()]
    return float(np.max(np.abs(z)))


@pytest.mark.parametrize("which", [0, 1], ids=["amplitude", "quadrature"])
def test_the_slope_gradient_is_the_derivative_of_H_in_theta(which):
    """G = dH/dtheta against central differences of the rows' H, and G x = the rows' slope (it is linear)."""
    model = ekf.EkfModel.from_settings(
        ekf.EkfSettings(amplitude_effort=True, quadrature_effort=True, harmonic4=True, effort_noise_per_s=1e-3),
        bryan_factor=SEED_GYRO.bryan_factor,
        readout_noise=SEED_GYRO.readout_noise,
    )
    ix, n = model.state_index(), len(model.state_names)
    x = np.random.default_rng(1).normal(size=n) * 0.01
    row = amplitude_effort_row if which == 0 else quadrature_effort_row
    G, Hp, Hm, H = np.empty(n), np.empty(n), np.empty(n), np.empty(n)
    for theta in (0.3, 1.2, -2.0):
        slope_gradient(which, theta, 0.0, ix, G)
        row(x, theta + 1e-6, ix, Hp)
        row(x, theta - 1e-6, ix, Hm)
        _, slope = row(x, theta, ix, H)
        np.testing.assert_allclose(G, (Hp - Hm) / 2e-6, atol=1e-8)
        assert G @ x == pytest.approx(slope, rel=1e-12)


@pytest.mark.parametrize("seed", [1, 3])
def test_a_diffuse_start_no_longer_fits_the_first_samples_angle_noise(seed):
    """With the slope at the prior's phasor (0) the first rows looked noise-free: c, s, d were 21-29 sigma off
    in the first 3 s and the amplitude effort's innovations not white over the whole run (Ljung-Box p 2e-86 and
    2e-266 on seeds 1 and 3, mean NIS 1.02-1.06). With G P G^T in R: 3.9 and 5.2 sigma, p 0.11 (both)."""
    sim, out = _case(seed)
    assert _start_z(sim, out) < 8.0
    p, mean_nis = _whiteness(out.run)
    assert p > 1e-3 and abs(mean_nis - 1.0) < 0.05


def test_without_reference_the_efforts_pass_their_own_test():
    """The same log with no table at all is tested on its amplitude effort: seed 3 failed (mean NIS 1.057,
    Ljung-Box p 5e-277) only because of the start; it passes now (mean NIS 0.964 against its band 0.962-1.038:
    near the low edge, the default walks of c, s, d are more than this constant resonator needs)."""
    _, out = _case(3, reference=None)
    assert out.summary()["reference_samples"] == 0
    assert out.summary()["consistent"] is True


def test_a_short_reference_leaves_the_drift_known_as_its_sigma_says():
    """The reported case (seed 3: RMS 2.8 sigma_r, 33 % inside 1 sigma, consistent) is a 1.66 sigma drift:
    the efforts do not see D, 3 s of reference give it to +-14.6 deg/h, and over seeds the final angle errors
    and the drift errors are as large as the filter's sigma (mean z^2 inside chi2(12)/12's 99 % band,
    0.26-2.36; measured 0.65 and 0.60 on seeds 1-12, 0.99 and 0.97 for the std of z on seeds 1-40; a sigma
    3 times too small would give ~9)."""
    seeds = range(1, 13)
    end_z2, drift_z2 = [], []
    for seed in seeds:
        sim, out = _case(seed)
        s = out.summary()
        drift_z2.append((s["drift_deg_per_h"] / s["drift_sigma_deg_per_h"]) ** 2)  # the truth is 0
        end_z2.append(((out.corrected_angle[-1] - sim.case_angle[-1]) / out.corrected_angle_sigma[-1]) ** 2)
        assert s["consistent"] is True
    m = len(end_z2)
    low, high = chi2_ppf(0.005, m) / m, chi2_ppf(0.995, m) / m
    assert low < np.mean(end_z2) < high
    assert low < np.mean(drift_z2) < high


def test_the_grown_angle_sigma_is_told():
    """Seed 3's summary says consistent (rightly), and a warning names the angle's sigma and the drift's;
    a 0-30 s reference leaves the angle at the readout floor and no such warning."""
    _, out = _case(3)
    grown = [w for w in out.warnings if w.startswith("the corrected angle's 1 sigma has grown")]
    assert len(grown) == 1 and "drift is known to +-14" in grown[0], out.warnings
    _, out = _case(3, reference=(0.0, 30.0))
    assert not any("has grown" in w for w in out.warnings)


def test_the_quick_study_writes_its_table(tmp_path, capsys):
    """experiments/short_reference.py --quick: two cases, seeds 3-4; a longer reference pins the drift."""
    path = Path(__file__).resolve().parents[1] / "experiments" / "short_reference.py"
    spec = importlib.util.spec_from_file_location("short_reference", path)
    study = importlib.util.module_from_spec(spec)
    sys.modules["short_reference"] = study  # dataclasses look their module up there
    try:
        spec.loader.exec_module(study)
        text = study.main(["--quick", "--out", str(tmp_path / "t.md")])
    finally:
        del sys.modules["short_reference"]
    assert (tmp_path / "t.md").read_text().strip() == text and text in capsys.readouterr().out
    rows = [line.split("|")[1:-1] for line in text.splitlines()[2:]]
    assert len(rows) == 2 and rows[0][0].strip().startswith("reference 0-3 s")
    assert float(rows[1][1]) < float(rows[0][1])  # seed 3: RMS / sigma_r, 0-10 s against 0-3 s
