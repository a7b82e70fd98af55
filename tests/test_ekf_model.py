"""The filter's one state table: every layout (model, kernel, outputs, calibrations) is read from it."""

import dataclasses
import math
import re

import numpy as np
import pytest

from cvgnav import ekf_model
from cvgnav.ekf_model import STATES, EkfModel, EkfSettings, active_states, damping_mismatch_estimate
from cvgnav.errors import InputError
from cvgnav.units import DEG, DEG_PER_H

K, SIGMA = 0.38, 0.087 * DEG
OPTIONS = [
    {},
    {"harmonic4": True},
    {"estimate_bryan_factor_error": True},
    {"harmonic4": True, "estimate_bryan_factor_error": True},
    {"estimate_scale_factor_error": True},
    {"estimate_pickoff_error": True, "harmonic4": True},
    {"estimate_scale_factor_error": True, "estimate_pickoff_error": True, "harmonic4": True},
    {"estimate_scale_factor_error": True, "estimate_bryan_factor_error": True},
]


def test_the_table_is_consistent_with_the_settings():
    fields = {f.name: f for f in dataclasses.fields(EkfSettings)}
    names = [spec.name for spec in STATES]
    assert len(set(names)) == len(names)
    columns = [c for spec in STATES for c in (spec.column, spec.sigma_column)]
    assert len(set(columns)) == len(columns)
    for spec in STATES:
        assert spec.prior_setting in fields, spec.name
        assert spec.walk_setting is None or spec.walk_setting in fields, spec.name
        default = fields[spec.option].default if spec.option is not None else False
        assert isinstance(default, bool) or (spec.automatic and default is None), spec.name
    # the always-present states come first, so their index is the same in every layout
    present = [spec.option is None for spec in STATES]
    assert present == sorted(present, reverse=True)
    assert names.index("angle_error") == ekf_model.ANGLE_ERROR_INDEX
    # per-log states: the angle error, and the held angle of a stationary segment (reset at its first row)
    assert [spec.name for spec in STATES if not spec.parameter] == ["angle_error", "held_angle"]


@pytest.mark.parametrize("options", OPTIONS)
def test_the_model_layout_comes_from_the_table(options):
    settings = EkfSettings(**options)
    model = EkfModel.from_settings(settings, bryan_factor=K, readout_noise=SIGMA)
    expected = ["angle_error", "damping_mismatch_cos", "damping_mismatch_sin", "drift"]
    if options.get("harmonic4"):
        expected += ["harmonic4_cos", "harmonic4_sin"]
    if options.get("estimate_bryan_factor_error"):
        expected.append("bryan_factor_error")
    if options.get("estimate_scale_factor_error"):
        expected.append("scale_factor_error")
    if options.get("estimate_pickoff_error"):
        expected += ["pickoff_error_cos", "pickoff_error_sin"]
    assert list(model.state_names) == expected and model.dim == len(expected)
    assert model.states == active_states(settings)
    ix = model.state_index()
    for spec in STATES:
        assert getattr(ix, spec.name) == (expected.index(spec.name) if spec.name in expected else -1)
    assert model.harmonic4 == bool(options.get("harmonic4"))
    assert model.bryan_factor_error == bool(options.get("estimate_bryan_factor_error"))


def test_the_new_states_priors_and_walks():
    settings = EkfSettings(
        estimate_scale_factor_error=True,
        estimate_pickoff_error=True,
        scale_factor_error_walk_per_rt_h=1e-4,
        pickoff_error_prior_sigma=0.002,
    )
    model = EkfModel.from_settings(settings, bryan_factor=K, readout_noise=SIGMA)
    prior = dict(zip(model.state_names, model.prior_sigma, strict=True))
    walk = dict(zip(model.state_names, model.walk_psd, strict=True))
    assert prior["scale_factor_error"] == 0.01 and prior["pickoff_error_cos"] == prior["pickoff_error_sin"] == 0.002
    assert walk["scale_factor_error"] == pytest.approx((1e-4 / 60) ** 2, rel=1e-14)  # 1/sqrt(h) in 1/sqrt(s)
    assert walk["pickoff_error_cos"] == 0.0
    with pytest.raises(InputError, match="cannot be used together"):
        EkfSettings(estimate_pickoff_error=True, estimate_bryan_factor_error=True)


def test_priors_and_walks_in_si_units():
    settings = EkfSettings(harmonic4=True, estimate_bryan_factor_error=True)
    model = EkfModel.from_settings(settings, bryan_factor=K, readout_noise=SIGMA)
    prior = dict(zip(model.state_names, model.prior_sigma, strict=True))
    assert prior["angle_error"] == pytest.approx(2 * math.pi)  # 360 deg
    assert prior["drift"] == pytest.approx(360.0 * DEG_PER_H)
    assert prior["damping_mismatch_cos"] == prior["harmonic4_sin"] == 0.1
    assert prior["bryan_factor_error"] == 0.01
    walk = dict(zip(model.state_names, model.walk_psd, strict=True))
    # 0.01 deg/sqrt(h) = 0.01 deg / 60 sqrt(s); 1e-4 (1/s)/sqrt(h); 0.1 deg/h/sqrt(h)
    assert walk["angle_error"] == pytest.approx((0.01 * math.pi / 180 / 60) ** 2, rel=1e-14)
    assert walk["damping_mismatch_sin"] == pytest.approx((1e-4 / 60) ** 2, rel=1e-14)
    assert walk["drift"] == pytest.approx((0.1 * math.pi / 180 / 3600 / 60) ** 2, rel=1e-14)
    assert walk["bryan_factor_error"] == 0.0
    np.testing.assert_array_equal(np.diag(model.initial_covariance()), np.square(model.prior_sigma))
    # a zero prior on epsilon keeps P positive definite
    zero = EkfModel.from_settings(
        settings.replace(bryan_factor_error_prior_sigma=0.0), bryan_factor=K, readout_noise=SIGMA
    )
    assert zero.prior_sigma[-1] == 1e-12


def test_kernel_constants_by_name():
    model = EkfModel.from_settings(EkfSettings(table_noise_deg=0.01), bryan_factor=K, readout_noise=SIGMA)
    const = model.kernel_constants()
    assert const.bryan_factor == K
    assert const.measurement_variance == SIGMA**2 + (0.01 * DEG) ** 2
    assert const.theta_noise == K * SIGMA
    assert const.lock_in_window == 0.5 and const.lock_in_margin == 1.0


def test_damping_mismatch_estimate_reads_the_names():
    rng = np.random.default_rng(3)
    A = rng.normal(size=(4, 4))
    P = A @ A.T * 1e-6
    x = np.array([0.1, 0.012, -0.007, 1e-6])
    default = damping_mismatch_estimate(x, P)
    order = [3, 2, 0, 1]
    names = [ekf_model.STATES[i].name for i in order]
    shuffled = damping_mismatch_estimate(x[order], P[np.ix_(order, order)], names)
    assert shuffled == default
    assert default["damping_mismatch"] == pytest.approx(math.hypot(0.012, -0.007), rel=1e-15)
    assert default["theta_tau"] == pytest.approx(0.5 * math.atan2(-0.007, 0.012), rel=1e-15)


def test_bad_model_inputs_are_refused():
    with pytest.raises(InputError, match="Bryan factor must lie in"):
        EkfModel.from_settings(EkfSettings(), bryan_factor=1.5, readout_noise=SIGMA)
    with pytest.raises(InputError, match="readout noise must be positive"):
        EkfModel.from_settings(EkfSettings(), bryan_factor=K, readout_noise=0.0)
    with pytest.raises(InputError, match="expected KEY=VALUE"):
        EkfSettings.from_pairs(["nonsense=1"])
    assert EkfSettings.from_pairs(["harmonic4=yes", "drift_prior_sigma_deg_per_h=5"]) == EkfSettings(
        harmonic4=True, drift_prior_sigma_deg_per_h=5.0
    )


@pytest.mark.parametrize("name", sorted(ekf_model.SETTING_RANGES))
def test_every_numeric_knob_is_range_checked_where_it_enters(name):
    low, high, open_low = ekf_model.SETTING_RANGES[name]
    # the bounds themselves are accepted (an open lower bound: just above it)
    inside = low if not open_low else (low + high) * 1e-9
    EkfSettings(**{name: float(math.floor(inside)) if name == "gate_max_consecutive" else inside})
    EkfSettings(**{name: high})
    for value in (1e300, -1e300, math.inf, -math.inf, math.nan, high * 1.5 + 1.0, low - 1.0):
        with pytest.raises(InputError, match=f"EKF setting {name} must .*" + re.escape(f"{low:g}, {high:g}]")):
            EkfSettings(**{name: value})
    if open_low:
        with pytest.raises(InputError, match=f"EKF setting {name} must lie in " + re.escape(f"({low:g}")):
            EkfSettings(**{name: low})
    with pytest.raises(InputError, match=f"EKF setting {name} must be a number"):
        EkfSettings(**{name: True})


def test_huge_settings_from_the_command_line_are_one_line_not_an_overflow():
    for pair in ("readout_noise_deg=1e300", "gate_max_consecutive=1e300", "angle_prior_sigma_deg=1e200"):
        with pytest.raises(InputError, match=pair.partition("=")[0] + " must (lie|be a whole number) in"):
            EkfSettings.from_pairs([pair])
    with pytest.raises(InputError, match="harmonic4 must be true or false"):
        EkfSettings(harmonic4=1.0)
