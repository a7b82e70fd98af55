import numpy as np
import pytest
from scipy.integrate import cumulative_trapezoid

from cvgnav.errors import InputError
from cvgnav.profiles import ConstantRate, RateSteps, ReferenceSegments, SineRate, parse_profile
from cvgnav.units import DEG


@pytest.mark.parametrize(
    "profile",
    [
        ConstantRate(180 * DEG),
        SineRate(90 * DEG, 60 * DEG, 5.0),
    ],
)
def test_angle_is_the_integral_of_the_rate(profile):
    t = np.linspace(0, 30, 300001)
    numeric = cumulative_trapezoid(profile.rate(t), t, initial=0.0)
    assert np.max(np.abs(profile.angle(t) - numeric)) < 1e-3 * DEG


def test_steps_angle_is_exact_at_the_corners():
    steps = RateSteps((60 * DEG, -120 * DEG, 240 * DEG), 7.0)
    t = np.array([0.0, 3.5, 7.0, 14.0, 20.0])
    assert steps.angle(t) / DEG == pytest.approx([0.0, 210.0, 420.0, -420.0, 1020.0])


def test_parse_profiles():
    assert parse_profile("constant:180") == ConstantRate(180 * DEG)
    steps = parse_profile("steps:60,-120@20")
    assert steps.rate(np.array([5.0, 25.0, 100.0])) == pytest.approx(np.array([60, -120, -120]) * DEG)
    sine = parse_profile("sine:100,50,10")
    assert sine.rate(np.array([2.5])) == pytest.approx([150 * DEG])
    for bad in ("constant:fast", "steps:1,2", "sine:1,2", "bogus"):
        with pytest.raises(InputError, match="bad profile"):
            parse_profile(bad)


def test_rate_table_and_angle_table(tmp_path):
    path = tmp_path / "rates.csv"
    path.write_text("time_s,rate_deg_s\n0,0\n10,100\n20,100\n")
    prof = parse_profile(str(path))
    # 0..10 s ramps to 100 deg/s (500 deg), then 100 deg/s for 10 s, then held
    assert prof.angle(np.array([10.0, 20.0, 25.0])) / DEG == pytest.approx([500.0, 1500.0, 2000.0])
    assert prof.rate(np.array([5.0])) / DEG == pytest.approx([50.0])
    path = tmp_path / "angles.csv"
    t = np.linspace(0, 10, 101)
    path.write_text("time_s,angle_deg\n" + "\n".join(f"{a},{30 * a}" for a in t) + "\n")
    prof = parse_profile(str(path))
    assert prof.rate(np.array([3.3])) / DEG == pytest.approx([30.0])
    assert prof.angle(np.array([4.0])) / DEG == pytest.approx([120.0])


def test_bad_tables(tmp_path):
    path = tmp_path / "t.csv"
    path.write_text("time_s,rate_deg_s\n0,1\n0,2\n")
    with pytest.raises(InputError, match="row 2: time_s must be strictly increasing"):
        parse_profile(str(path))
    path.write_text("time_s,speed\n0,1\n1,2\n")
    with pytest.raises(InputError, match="rate_deg_s"):
        parse_profile(str(path))
    path.write_text("time_s,rate_deg_s\n0,1\n1,abc\n")
    with pytest.raises(InputError, match="row 2: column 'rate_deg_s'"):
        parse_profile(str(path))


def test_reference_segments():
    t = np.arange(0, 10.0, 0.5)
    assert ReferenceSegments.parse("all").mask(t).all()
    assert not ReferenceSegments.parse("none").mask(t).any()
    m = ReferenceSegments.parse("1-2,5-6").mask(t)
    assert list(t[m]) == [1.0, 1.5, 2.0, 5.0, 5.5, 6.0]
    for bad in ("3-1", "a-b", "5"):
        with pytest.raises(InputError, match="bad reference segment"):
            ReferenceSegments.parse(bad)


@pytest.mark.parametrize(
    "spec, message",
    [
        ("constant:nan", r"constant profile: the rate \(deg/s\) must be finite, got nan"),
        ("constant:inf", r"constant profile: the rate \(deg/s\) must be finite, got inf"),
        ("constant:1e308", r"must be at most 1e\+06, got 1e\+308"),
        ("constant:-2e6", r"must be at least -1e\+06"),
        ("steps:10,nan@5", r"steps profile: rate 2 \(deg/s\) must be finite"),
        ("steps:10,-1e308@5", r"steps profile: rate 2 \(deg/s\) must be at least"),
        ("steps:10@inf", r"steps profile: the step duration \(s\) must be finite"),
        ("steps:10@1e-300", r"the step duration \(s\) must be at least 1e-06"),
        ("sine:nan,1,1", r"sine profile: the mean rate \(deg/s\) must be finite"),
        ("sine:1,1e308,1", r"sine profile: the amplitude \(deg/s\) must be at most"),
        ("sine:6e5,-6e5,1", r"sine profile: mean \+ amplitude \(deg/s\) must be at most"),
        ("sine:1,1,0", r"sine profile: the period \(s\) must be at least"),
        ("sine:1,1,nan", r"sine profile: the period \(s\) must be finite"),
    ],
)
def test_profile_values_are_range_checked(spec, message):
    with pytest.raises(InputError, match=message) as info:
        parse_profile(spec)
    assert str(info.value).startswith(f"bad profile {spec!r}: ") and "\n" not in str(info.value)


def test_bad_values_are_refused_however_a_profile_is_made():
    for make in (
        lambda: ConstantRate(float("nan")),
        lambda: RateSteps((0.0, float("inf")), 1.0),
        lambda: SineRate(0.0, 1e300, 1.0),
    ):
        with pytest.raises(InputError, match="must be"):
            make()


@pytest.mark.parametrize(
    "text, message",
    [
        ("time_s,rate_deg_s\n0,0\n1,1e308\n", r"the table's rate reaches 1e\+308 deg/s; at most 1e\+06"),
        ("time_s,angle_deg\n0,0\n1,1e9\n2,2e9\n", r"the table's rate reaches 1e\+09 deg/s"),
        ("time_s,rate_deg_s\n0,0\n1e300,1\n", r"row 2: time_s must be finite, within \+-1e\+12 s"),
        ("time_s,angle_deg\n0,0\n1,nan\n", r"row 2: column 'angle_deg' is not a finite number"),
    ],
)
def test_profile_tables_are_range_checked(tmp_path, text, message):
    path = tmp_path / "p.csv"
    path.write_text(text)
    with pytest.raises(InputError, match=message) as info:
        parse_profile(str(path))
    assert str(path) in str(info.value) and "\n" not in str(info.value)


@pytest.mark.parametrize(
    "spec", ["constant:1e6", "steps:-1e6,1e6@1e-6", "sine:5e5,-5e5,1e-6", "sine:0,1e6,1e12", "steps:1@1e12"]
)
def test_profiles_at_the_bounds_keep_angles_finite_for_any_duration(spec):
    profile = parse_profile(spec)
    t = np.array([0.0, 1.0, 86400.0, 1e7, 1e9])
    assert np.all(np.isfinite(profile.angle(t))) and np.all(np.isfinite(profile.rate(t)))
    assert np.max(np.abs(profile.rate(t))) <= 1e6 * DEG * (1 + 1e-12)
