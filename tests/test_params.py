import math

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
    with pytest.raises(Exception):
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
