"""The kernel's structured prediction: F's and Q's structure for every optional state, and the dense kernel's numbers.

The compiled kernel predicts P = F P F^T + Q on the rows where F is not the identity
(:func:`cvgnav.ekf_process.predict_covariance`). These tests check that structure on every
transition the kernel makes (a step, a bridged dropout, the held angle's reset) with every
optional state group on, that the structured product is the dense one, and that the whole
kernel gives the numbers of the dense kernel it replaced (commit ``DENSE_COMMIT``, loaded from
git) on logs with every optional state, efforts, stationary rows, fixes with their own sigma and
dropouts.
"""

import importlib.util
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from cvgnav import ekf_kernel
from cvgnav.ekf_bridge import bridge_transition
from cvgnav.ekf_efforts import reset_held_angle
from cvgnav.ekf_model import EkfModel, EkfSettings
from cvgnav.ekf_process import (
    MAX_TRANSITION_ROWS,
    predict_covariance,
    sandwich,
    transition,
    transition_noise,
    transition_rows,
)
from cvgnav.ekf_run import initial_state
from cvgnav.params import SEED_GYRO
from cvgnav.profiles import RateSteps, ReferenceSegments
from cvgnav.simulate import simulate
from cvgnav.units import DEG

DENSE_COMMIT = "59c42e5"  # the last kernel with the dense F P F^T (issue 13 item 2)
ROOT = Path(__file__).resolve().parents[1]

EVERY_GROUP = dict(
    harmonic4=True,
    estimate_scale_factor_error=True,
    amplitude_effort=True,
    estimate_actuator_gain_error=True,
    quadrature_effort=True,
    stationary_updates=True,
)
# pickoff and epsilon cannot be on together (cvgnav.ekf_states.EXCLUSIVE_OPTIONS): one model each
MODELS = {
    "four-state": {},
    "every-state-epsilon": dict(EVERY_GROUP, estimate_bryan_factor_error=True, bryan_factor_error_prior_sigma=1e-4),
    "every-state-pickoff": dict(EVERY_GROUP, estimate_pickoff_error=True),
    "efforts-no-stationary": dict(amplitude_effort=True, quadrature_effort=True),
    "stationary-only": dict(stationary_updates=True),
}


def _model(settings):
    return EkfModel.from_settings(
        EkfSettings(**settings),
        bryan_factor=SEED_GYRO.bryan_factor,
        readout_noise=SEED_GYRO.readout_noise,
        theta_origin=0.3,
        effort_noise=(1e-4, 1e-4),
    )


def _random_state(model, rng):
    # every state nonzero, so no Jacobian entry vanishes by accident
    return rng.normal(size=model.dim) * np.sqrt(np.diag(initial_state(model).P)) + 1e-3


def _outside(rows, n):
    mask = np.ones(n, bool)
    mask[rows] = False
    return mask


def _assert_structure(F, Q, rows):
    out = _outside(rows, F.shape[0])
    # outside the rows F is the identity exactly, Q zero off its diagonal (in the rows' columns too)
    assert np.array_equal(F[out], np.eye(F.shape[0])[out])
    off = ~np.eye(F.shape[0], dtype=bool)
    assert np.all(Q[np.ix_(out, out)][off[np.ix_(out, out)]] == 0.0)


@pytest.mark.parametrize("name", list(MODELS))
def test_every_transition_differs_from_the_identity_only_in_its_rows(name):
    model = _model(MODELS[name])
    const, ix, psd = model.kernel_constants(), model.state_index(), model.process_psd()
    rows = np.empty(MAX_TRANSITION_ROWS, np.int64)
    rows = rows[: transition_rows(ix, rows)]
    n = model.dim
    assert rows[0] == ix.angle_error and np.all(np.diff(rows) > 0)
    rng = np.random.default_rng(3)
    nonidentity = np.zeros(n, bool)
    F, Q, G = np.empty((n, n)), np.empty((n, n)), np.empty(2)
    for trial in range(20):
        x = _random_state(model, rng)
        dt = rng.uniform(1e-3, 0.05)
        theta0 = rng.uniform(-20, 20)
        theta1 = theta0 + rng.uniform(-0.5, 0.5)
        xn = transition(x, dt, theta0, theta1, const, ix, F, G)
        transition_noise(dt, G, const, ix, psd, Q)
        _assert_structure(F, Q, rows)
        nonidentity |= np.any(F != np.eye(n), axis=1)
        if ix.held_angle >= 0:
            reset_held_angle(xn, F, Q, ix, const.held_angle_variance)
            _assert_structure(F, Q, rows)
        gap = rng.uniform(0.3, 2.0)
        rates = (rng.uniform(-3, 3), 0.01, rng.uniform(-3, 3), 0.01) if trial % 2 else (np.nan,) * 4
        bridge_transition(x, gap, theta0, theta0 + rng.uniform(-4, 4), *rates, const, ix, psd, F, Q, G)
        _assert_structure(F, Q, rows)
        nonidentity |= np.any(F != np.eye(n), axis=1)
    # the rows are the ones that move: the angle error always, the mean decay and (c, s) with their rate states
    expected = {ix.angle_error} | ({ix.mean_decay} if ix.mean_decay_rate >= 0 else set())
    expected |= {ix.damping_mismatch_cos, ix.damping_mismatch_sin} if ix.damping_mismatch_rate_cos >= 0 else set()
    assert set(np.flatnonzero(nonidentity)) == expected
    assert set(rows) == expected | ({ix.held_angle} if ix.held_angle >= 0 else set())


@pytest.mark.parametrize("name", list(MODELS))
def test_the_structured_product_is_the_dense_one(name):
    model = _model(MODELS[name])
    ix = model.state_index()
    n = model.dim
    rows = np.empty(MAX_TRANSITION_ROWS, np.int64)
    count = transition_rows(ix, rows)
    rng = np.random.default_rng(4)
    T, V = np.empty((MAX_TRANSITION_ROWS, n)), np.empty((MAX_TRANSITION_ROWS, n))
    for _ in range(50):
        F, Q = np.eye(n), np.diag(rng.uniform(0, 1, n))
        for a in rows[:count]:
            F[a] = rng.normal(size=n) * (rng.uniform(size=n) < 0.7)
            Q[a] = Q[:, a] = rng.normal(size=n)
        P = rng.normal(size=(n, n))  # not symmetric: the kernel's P is symmetric only to round-off
        dense, tmp = np.empty((n, n)), np.empty((n, n))
        sandwich(F, P, Q, tmp, dense)
        predict_covariance(F, P, Q, rows, count, T, V)
        assert np.array_equal(P, dense)


# --- the whole kernel against the dense kernel it replaced ---------------------------------------
def _load_dense_kernel(directory):
    try:
        source = subprocess.run(
            ["git", "show", f"{DENSE_COMMIT}:cvgnav/ekf_kernel.py"],
            cwd=ROOT,
            capture_output=True,
            text=True,
            check=True,
        ).stdout
    except (OSError, subprocess.CalledProcessError):
        pytest.skip(f"the dense kernel's commit {DENSE_COMMIT} is not in this checkout (git history needed)")
    path = Path(directory) / "ekf_kernel_dense.py"
    path.write_text(source)
    spec = importlib.util.spec_from_file_location("ekf_kernel_dense", path)
    module = importlib.util.module_from_spec(spec)
    sys.modules[spec.name] = module  # numba's cache finds a function's module by name
    spec.loader.exec_module(module)
    return module


@pytest.fixture(scope="module")
def dense(tmp_path_factory):
    return _load_dense_kernel(tmp_path_factory.mktemp("dense_kernel"))


def _log(seed):
    # stops (stationary rows), efforts, a reference at the start and fixes with their own sigma, dropouts
    profile = RateSteps((90.0 * DEG, 0.0, 150.0 * DEG, 0.0, -100.0 * DEG), 4.0)
    res = simulate(
        SEED_GYRO,
        profile,
        duration=20.0,
        sample_rate=100.0,
        reference=ReferenceSegments(((0.0, 3.0), (9.0, 9.5), (15.0, 15.2))),
        rng=np.random.default_rng(seed),
        efforts=True,
    )
    rng = np.random.default_rng(seed + 1)
    keep = np.ones(res.time.size, bool)
    keep[(res.time > 6.0) & (res.time < 6.6)] = False  # a dropout at rest
    keep[(res.time > 10.0) & (res.time < 11.3)] = False  # and one turning
    keep &= rng.uniform(size=keep.size) > 0.05  # irregular sampling
    table = res.table_angle[keep]
    sigma = np.where(np.isfinite(table), rng.uniform(0.0, 0.2, table.size) * DEG, np.nan)
    sigma[:150] = np.nan  # the model's table noise there
    return ekf_kernel.kernel_inputs(
        res.time[keep],
        res.gyro_angle[keep],
        res.measured_pattern_angle[keep],
        table,
        table_sigma=sigma,
        amplitude_effort=res.efforts[keep, 0],
        quadrature_effort=res.efforts[keep, 1],
        stationary=res.stationary[keep].astype(float),
    )


def _run(module, model, inputs, chunks):
    state = initial_state(model)
    x, P = state.x.copy(), state.P.copy()
    carry = state.kernel_carry()
    const, ix, psd = model.kernel_constants(), model.state_index(), model.process_psd()
    parts, carries = [], []
    for part in np.array_split(np.arange(inputs.t.size), chunks):
        rows = ekf_kernel.KernelInputs(*(a[part] for a in inputs))
        out = module.allocate_outputs(part.size, model.dim, keep_full=True)
        ahead = inputs.t[part[-1] + 1 :], inputs.theta[part[-1] + 1 :]
        carry = module.run_kernel(rows, const, ix, psd, x, P, carry, True, out, *ahead)
        parts.append(out)
        carries.append(carry)
    fields = {k: np.concatenate([getattr(p, k) for p in parts]) for k in ekf_kernel.KernelOutputs._fields}
    return fields, x, P, carries


def _max_rel(a, b):
    """Largest |a - b| relative to max(|b|, 1e-300), NaN where both are NaN; inf where only one is."""
    a, b = np.asarray(a, float), np.asarray(b, float)
    if not np.array_equal(np.isnan(a), np.isnan(b)):
        return np.inf
    ok = ~np.isnan(b)
    return float(np.max(np.abs(a[ok] - b[ok]) / np.maximum(np.abs(b[ok]), 1e-300), initial=0.0))


@pytest.mark.parametrize("name", list(MODELS))
def test_the_kernel_gives_the_dense_kernels_numbers(dense, name):
    settings = dict(MODELS[name])
    if settings.get("estimate_pickoff_error"):
        # the pickoff term's and the drift's pattern angles changed after DENSE_COMMIT
        # (cvgnav.ekf_pickoff_angle); with p frozen at 0 (a prior sigma whose square underflows) the
        # physics is the dense kernel's and the structure of the full layout is still compared
        settings["pickoff_error_prior_sigma"] = 1e-200
    model = _model(settings)
    inputs = _log(20 + len(name))
    chunks = 3 if "every" in name else 1  # across chunk boundaries too
    new, x_new, P_new, carry_new = _run(ekf_kernel, model, inputs, chunks)
    old, x_old, P_old, carry_old = _run(dense, model, inputs, chunks)
    # the logs exercise what they are meant to: bridges, table updates, stationary and effort updates
    assert np.count_nonzero(np.diff(inputs.t) > model.kernel_constants().bridge_gap) == 2
    assert new["updated"].sum() > 200
    if model.state_index().held_angle >= 0:
        assert np.isfinite(new["extra_innovation"][:, 2]).sum() > 300
    if model.state_index().mean_decay >= 0:
        assert np.isfinite(new["extra_innovation"][:, 0]).sum() > 1000
    worst = {k: _max_rel(new[k], old[k]) for k in ekf_kernel.KernelOutputs._fields}
    assert max(worst.values()) <= 1e-12, worst
    assert _max_rel(x_new, x_old) <= 1e-12 and _max_rel(P_new, P_old) <= 1e-12
    known = carry_old[0]._fields  # the fields the dense kernel carried (pattern_angle_before, temperature came later)
    np.testing.assert_array_equal(  # NaN where both are NaN
        [[getattr(c, f) for f in known] for c in carry_new], [[getattr(c, f) for f in known] for c in carry_old]
    )
    assert np.all(np.isnan(np.array([c.temperature for c in carry_new])))
