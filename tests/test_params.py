import dataclasses
import math

import numpy as np
import pytest

from cvgnav.errors import InputError
from cvgnav.params import SEED_GYRO, GyroParameters, bryan_factor_cylinder
from cvgnav.units import DEG


def test_bryan_factor_of_the_thesis_cylinder():
    # k = n / (n^2 + 1 + 3/n^2 (r/h)^2), n = 2, r = 13 mm, h = 20 mm
    expected = 2.0 / (5.0 + 0.75 * (13 / 20) ** 2)
    assert bryan_factor_cylinder(2, 0.013, 0.020) == pytest.approx(expected, rel=1e-15)
    assert round(bryan_factor_cylinder(), 2) == 0.38


def test_derived_quantities_of_the_seed_gyro():
    p = SEED_GYRO
    assert p.tau_1 == pytest.approx(29500 / (math.pi * 4000))
    assert p.tau_2 == pytest.approx(30500 / (math.pi * 4000))
    assert p.tau == pytest.approx(2.387, abs=1e-3)
    # Delta(1/tau) ~ pi f_r dQ / Q^2 = 0.01397 1/s (DESIGN 2.1)
    assert p.damping_mismatch == pytest.approx(math.pi * 4000 * 1000 / 3e4**2, rel=1e-3)
    assert p.damping_mismatch == pytest.approx(1 / p.tau_1 - 1 / p.tau_2, rel=1e-14)
    assert p.frequency_mismatch_rad == pytest.approx(2 * math.pi * 0.03)
    assert p.lock_in_rate / DEG == pytest.approx(1.06, abs=0.01)
    assert p.dead_zone_rate / DEG == pytest.approx(14.4, abs=0.1)
    assert p.error_amplitude(180 * DEG) / DEG == pytest.approx(0.45, abs=0.005)


def test_mean_precession_rate_is_adler():
    p = SEED_GYRO
    omega = 3 * p.lock_in_rate
    kw, half = p.bryan_factor * omega, p.damping_mismatch / 2
    assert p.mean_precession_rate(omega) == pytest.approx(-math.sqrt(kw**2 - half**2))
    assert p.mean_precession_rate(-omega) == pytest.approx(math.sqrt(kw**2 - half**2))
    assert p.mean_precession_rate(0.5 * p.lock_in_rate) == 0.0


def test_toml_round_trip(tmp_path):
    p = SEED_GYRO.replace(theta_tau=-33 * DEG, drift=0.01 * DEG, quality_factor_mismatch=250.0)
    path = tmp_path / "gyro.toml"
    path.write_text(p.to_toml())
    q = GyroParameters.from_toml(path)
    for name in (
        "resonant_frequency",
        "quality_factor",
        "quality_factor_mismatch",
        "frequency_mismatch",
        "bryan_factor",
        "theta_tau",
        "theta_omega",
        "drift",
        "readout_noise",
    ):
        assert getattr(q, name) == pytest.approx(getattr(p, name), rel=1e-14, abs=1e-18)


def test_toml_geometry_gives_the_bryan_factor(tmp_path):
    path = tmp_path / "gyro.toml"
    path.write_text("[geometry]\nmode = 2\nradius_mm = 10.0\nheight_mm = 40.0\n")
    assert GyroParameters.from_toml(path).bryan_factor == pytest.approx(bryan_factor_cylinder(2, 0.010, 0.040))


@pytest.mark.parametrize(
    "text, message",
    [
        ("[resonator]\nquality_factr = 3\n", "unknown key 'quality_factr'"),
        ("[resonator]\nquality_factor = 'high'\n", "quality_factor must be a number"),
        ("[resonator]\nquality_factor = -3.0\n", r"quality_factor must lie in \[10, "),
        ("[nonsense]\nx = 1\n", r"unknown table \[nonsense\]"),
        ("not = [valid\n", "not valid TOML"),
    ],
)
def test_bad_toml_is_one_clear_error(tmp_path, text, message):
    path = tmp_path / "bad.toml"
    path.write_text(text)
    with pytest.raises(InputError, match=message):
        GyroParameters.from_toml(path)


def test_parameters_are_frozen_and_validated():
    with pytest.raises(dataclasses.FrozenInstanceError):
        SEED_GYRO.quality_factor = 1.0  # type: ignore[misc]
    with pytest.raises(InputError, match="bryan_factor"):
        GyroParameters(bryan_factor=1.5)
    with pytest.raises(InputError, match="finite"):
        GyroParameters(quality_factor=float("nan"))


def test_pendulum_coefficients_follow_design_2_2():
    p = SEED_GYRO.replace(theta_tau=0.3, theta_omega=-0.7)
    dxx, dyy, dxy, kxx, kyy, kxy = p.pendulum_coefficients()
    # the damping tensor has eigenvalues 2/tau1, 2/tau2 with the tau1 axis at theta_tau
    D = [[dxx, dxy], [dxy, dyy]]
    axis = [math.cos(p.theta_tau), math.sin(p.theta_tau)]
    Dv = [D[0][0] * axis[0] + D[0][1] * axis[1], D[1][0] * axis[0] + D[1][1] * axis[1]]
    assert Dv[0] == pytest.approx(2 / p.tau_1 * axis[0]) and Dv[1] == pytest.approx(2 / p.tau_1 * axis[1])
    # the stiffness tensor's lower eigenvalue w^2 - w dw lies along theta_omega
    K = [[kxx, kxy], [kxy, kyy]]
    axis = [math.cos(p.theta_omega), math.sin(p.theta_omega)]
    Kv = [K[0][0] * axis[0] + K[0][1] * axis[1], K[1][0] * axis[0] + K[1][1] * axis[1]]
    low = p.omega**2 - p.omega * p.frequency_mismatch_rad
    assert Kv[0] == pytest.approx(low * axis[0], rel=1e-12) and Kv[1] == pytest.approx(low * axis[1], rel=1e-12)


def test_every_field_round_trips_through_toml(tmp_path):
    from cvgnav.params import FIELDS

    changes = {
        "damping_harmonic4": 0.004,
        "theta_tau4": 12 * DEG,
        "frequency_harmonic4": 0.01,
        "theta_omega4": -7 * DEG,
        "pickoff_gain_asymmetry": 0.002,
        "theta_pickoff": 33 * DEG,
        "pickoff_misalignment": 0.1 * DEG,
        "forcer_gain_asymmetry": -0.01,
        "theta_forcer": 5 * DEG,
        "scale_factor_error": 250e-6,
        "reference_temperature": 30.0,
        "damping_mismatch_per_c": 1e-4,
        "theta_tau_per_c": 0.2 * DEG,
        "mean_decay_rate_per_c": -3e-4,
    }
    p = SEED_GYRO.replace(**changes)
    path = tmp_path / "gyro.toml"
    path.write_text(p.to_toml())
    q = GyroParameters.from_toml(path)
    for field in FIELDS:
        assert getattr(q, field.name) == pytest.approx(getattr(p, field.name), rel=1e-14, abs=1e-18), field.name
    # the file speaks ppm and degC for the new terms
    assert GyroParameters.to_dict(p)["electronics"]["scale_factor_error_ppm"] == pytest.approx(250.0)
    assert GyroParameters.to_dict(p)["temperature"]["reference_c"] == 30.0
    # and every field has a row in `cvgnav params`
    labels = [row[0] for row in p.describe_rows()]
    assert all(f.label in labels for f in FIELDS)


def test_new_fields_default_to_the_seed_gyros_zero():
    for name in (
        "damping_harmonic4",
        "frequency_harmonic4",
        "pickoff_gain_asymmetry",
        "pickoff_misalignment",
        "forcer_gain_asymmetry",
        "scale_factor_error",
        "damping_mismatch_per_c",
        "theta_tau_per_c",
        "mean_decay_rate_per_c",
    ):
        assert getattr(SEED_GYRO, name) == 0.0
    assert not SEED_GYRO.has_temperature_dependence


@pytest.mark.parametrize(
    "changes, message",
    [
        (dict(quality_factor=1e-300), r"quality_factor must lie in \[10, 1e\+10\]"),
        (dict(quality_factor=5.0), "quality_factor must lie in"),
        (dict(resonant_frequency=0.0), "resonant_frequency must lie in"),
        (dict(resonant_frequency=float("inf")), "resonant_frequency must be a finite number"),
        (dict(quality_factor_mismatch=3.1e4), "quality_factor_mismatch must be smaller than quality_factor"),
        (dict(frequency_mismatch=4000.0), "frequency_mismatch and frequency_harmonic4"),
        (dict(damping_harmonic4=0.9), "damping_harmonic4 too large"),
        (dict(bryan_factor=1e-300), "bryan_factor must lie in"),
        (dict(readout_noise=1e300), "readout_noise must lie in"),
        (dict(drift=-1e300), "drift must lie in"),
        (dict(theta_tau=1e300), "theta_tau must lie in"),
        (dict(pickoff_gain_asymmetry=1.0), "pickoff_gain_asymmetry must lie in"),
        (dict(scale_factor_error=0.5), r"scale_factor_error must lie in \[-100000, 100000\] ppm"),
        (dict(reference_temperature=-300.0), "reference_temperature must lie in"),
        (dict(quality_factor=True), "quality_factor must be a finite number"),
    ],
)
def test_every_field_is_range_checked_in_one_line(changes, message):
    with pytest.raises(InputError, match=message) as info:
        SEED_GYRO.replace(**changes)
    assert "\n" not in str(info.value)


@pytest.mark.parametrize(
    "text, message",
    [
        ("[geometry]\nmode = inf\n", "mode number must be an integer from 1 to 20"),
        ("[geometry]\nmode = 2.5\n", "mode number must be an integer"),
        ("[geometry]\nmode = 0\n", "mode number must be an integer"),
        ("[geometry]\nradius_mm = nan\n", "radius_mm must be finite"),
        ("[geometry]\nheight_mm = 'x'\n", "height_mm must be a number"),
        ("[resonator]\nquality_factor = 1e-300\n", "quality_factor must lie in"),
        ("[temperature]\nreference_c = 1e999\n", "reference_temperature must be a finite number"),
        ("[electronics]\npickoff_gain = 0.1\n", r"unknown key 'pickoff_gain' in \[electronics\]"),
        ("[resonator]\nquality_factor = 1" + "0" * 400 + "\n", "quality_factor is far out of range"),
        ("[geometry]\nradius_mm = 1" + "0" * 400 + "\n", "radius_mm is far out of range"),
    ],
)
def test_bad_files_name_the_field(tmp_path, text, message):
    path = tmp_path / "bad.toml"
    path.write_text(text)
    with pytest.raises(InputError, match=message):
        GyroParameters.from_toml(path)


def test_temperature_terms_and_the_gyro_at_a_temperature():
    p = SEED_GYRO.replace(damping_mismatch_per_c=2e-4, theta_tau_per_c=0.5 * DEG, mean_decay_rate_per_c=1e-3)
    inv_tau, dmis, theta_tau = p.temperature_terms(np.array([25.0, 35.0]))
    np.testing.assert_allclose(inv_tau, [p.mean_decay_rate, p.mean_decay_rate + 0.01])
    np.testing.assert_allclose(dmis, [p.damping_mismatch, p.damping_mismatch + 2e-3])
    np.testing.assert_allclose(theta_tau, [p.theta_tau, p.theta_tau + 5 * DEG])
    hot = p.at_temperature(35.0)
    # the copy's Q and Delta Q give those damping terms exactly (to round-off)
    assert hot.mean_decay_rate == pytest.approx(inv_tau[1], rel=1e-12)
    assert hot.damping_mismatch == pytest.approx(dmis[1], rel=1e-12)
    assert hot.theta_tau == pytest.approx(theta_tau[1], rel=1e-12)
    with pytest.raises(InputError, match="at -400 C|temperature must be at least"):
        p.at_temperature(-400.0)
    with pytest.raises(InputError, match="damping must stay positive"):
        p.replace(mean_decay_rate_per_c=-0.05).at_temperature(35.0)


def test_4theta_harmonics_enter_the_pendulum_coefficients_as_anisotropy_phasors():
    p = SEED_GYRO.replace(quality_factor_mismatch=0.0, frequency_mismatch=0.0, damping_harmonic4=0.01,
                          theta_tau4=10 * DEG, frequency_harmonic4=0.02, theta_omega4=-20 * DEG)  # fmt: skip
    for theta in (0.0, 0.4, -1.1):
        dxx, dyy, dxy, kxx, kyy, kxy = p.pendulum_coefficients(theta)
        e = np.array([math.cos(theta), math.sin(theta)])
        damping_along = e @ np.array([[dxx, dxy], [dxy, dyy]]) @ e
        # the pattern along theta sees an extra damping D_4 cos 4(theta - theta_tau4) ...
        assert damping_along == pytest.approx(2 * p.mean_decay_rate + 0.01 * math.cos(4 * (theta - p.theta_tau4)))
        # ... and a frequency lower by Delta w_4 / 2 cos 4(theta - theta_w4): e K e = w^2 - w Delta w_4 cos 4(...)
        stiffness_along = e @ np.array([[kxx, kxy], [kxy, kyy]]) @ e
        expected = p.omega**2 - p.omega * p.frequency_harmonic4_rad * math.cos(4 * (theta - p.theta_omega4))
        assert stiffness_along == pytest.approx(expected, rel=1e-15)
