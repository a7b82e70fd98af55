"""The compiled RTS smoother against the python loop it replaces, on synthetic and filter runs."""

import numpy as np
import pytest

from cvgnav import ekf
from cvgnav.ekf_inputs import filter_inputs
from cvgnav.ekf_run import corrected_output, initial_state, run_filter
from cvgnav.errors import InputError
from cvgnav.logio import TurntableLog
from cvgnav.params import SEED_GYRO
from cvgnav.profiles import ReferenceSegments, SineRate
from cvgnav.simulate import simulate
from cvgnav.smoother import SmoothedRun, _lu_solve, rts, rts_backward, rts_reference, rts_smooth
from cvgnav.units import DEG


def linear_gaussian_run(rng, N=400, n=4):
    """A Kalman filter's kept run on a random linear model (x, P, x_prior, P_prior, F), well conditioned."""
    F = np.eye(n) + 0.05 * rng.normal(size=(n, n))
    Q = np.diag(rng.uniform(0.01, 0.1, n))
    H = rng.normal(size=(1, n))
    R = 0.5
    x, P = np.zeros(n), np.eye(n)
    out = {k: [] for k in ("x", "P", "xp", "Pp", "F")}
    truth = rng.normal(size=n)
    for k in range(N):
        if k:
            truth = F @ truth + rng.multivariate_normal(np.zeros(n), Q)
            x, P = F @ x, F @ P @ F.T + Q
        out["xp"].append(x.copy())
        out["Pp"].append(P.copy())
        out["F"].append(F.copy())
        z = H @ truth + rng.normal(0, np.sqrt(R))
        S = H @ P @ H.T + R
        K = P @ H.T / S
        x = x + (K @ (z - H @ x)).ravel()
        P = (np.eye(n) - K @ H) @ P @ (np.eye(n) - K @ H).T + R * K @ K.T
        out["x"].append(x.copy())
        out["P"].append(P.copy())
    return [np.array(out[k]) for k in ("x", "P", "xp", "Pp", "F")]


@pytest.fixture(scope="module")
def kept_run():
    sim = simulate(
        SEED_GYRO,
        SineRate(120 * DEG, 80 * DEG, 6.0),
        duration=30,
        sample_rate=200,
        reference=ReferenceSegments(((0.0, 10.0), (20.0, 25.0))),
        rng=np.random.default_rng(4),
    )
    log = TurntableLog.from_simulation(sim)
    # correct(smooth=True) keeps one block in full at a time (cvgnav.smoother_blocks): the run kept
    # in full for the smoother under test is the filter's own, from the model correct chose
    model = ekf.correct_log(log, settings=ekf.EkfSettings(readout_noise_deg=0.087)).model
    inputs = filter_inputs(log, log.bryan_factor())
    return run_filter(model, **inputs, state=initial_state(model), keep_full=True)


def test_the_lu_solve_is_numpy_solve():
    rng = np.random.default_rng(0)
    for n in (1, 3, 4, 7):
        A = rng.normal(size=(n, n)) + n * np.eye(n)
        B = rng.normal(size=(n, n))
        X = np.empty((n, n))
        _lu_solve(A, B, np.empty((n, n)), np.empty(n, np.int64), X)
        np.testing.assert_allclose(X, np.linalg.solve(A, B), rtol=1e-12, atol=1e-13)


def test_compiled_equals_the_python_loop_on_a_linear_gaussian_run():
    arrays = linear_gaussian_run(np.random.default_rng(1))
    a, b = rts(*arrays), rts_reference(*arrays)
    sd = np.sqrt(np.einsum("nii->ni", b.P))
    assert np.max(np.abs(a.x - b.x) / sd) < 1e-12
    scale = np.sqrt(np.einsum("ni,nj->nij", sd**2, sd**2))
    assert np.max(np.abs(a.P - b.P) / scale) < 1e-12
    # the smoother does smooth: every variance at most the filtered one, strictly less before the end
    filtered = np.einsum("nii->ni", arrays[1])
    assert np.all(a.variance <= filtered * (1 + 1e-12)) and np.all(a.variance[:-1] < filtered[:-1])


def test_compiled_equals_the_python_loop_on_the_filter(kept_run):
    run = kept_run
    a, b = rts_smooth(run), rts_reference(run.x, run.P, run.x_prior, run.P_prior, run.F)
    # what is written: the smoothed corrected angle and its sigma, to 1e-12
    angle_a, sigma_a = corrected_output(run, a)
    angle_b, sigma_b = corrected_output(run, b)
    np.testing.assert_allclose(angle_a, angle_b, rtol=0, atol=1e-12)
    np.testing.assert_allclose(sigma_a, sigma_b, rtol=1e-12)
    sd = np.sqrt(np.einsum("nii->ni", b.P))
    assert np.max(np.abs(a.x - b.x) / sd) < 1e-9
    # the smoothed covariances of the states that the first reference samples pin down are a difference
    # of numbers seven orders larger: two numpy formulations (solve, inv) of the same step disagree there
    # by more than the compiled loop and numpy's solve do
    rel = np.max(np.abs(a.variance / b.variance - 1))
    inv = b.P.copy()
    for k in range(run.x.shape[0] - 2, -1, -1):
        C = run.P[k] @ run.F[k + 1].T @ np.linalg.inv(run.P_prior[k + 1])
        Pk = run.P[k] + C @ (inv[k + 1] - run.P_prior[k + 1]) @ C.T
        inv[k] = 0.5 * (Pk + Pk.T)
    assert rel < 1e-6 and rel < np.max(np.abs(np.einsum("nii->ni", inv) / b.variance - 1))


def test_chunks_from_the_end_give_the_whole_pass_exactly(kept_run):
    run = kept_run
    whole = rts_smooth(run)
    N = run.x.shape[0]
    x, P = np.empty_like(run.x), np.empty_like(run.P)
    edges = [0, 1, 777, 778, 3000, N]
    after = None
    for a, b in reversed(list(zip(edges[:-1], edges[1:], strict=True))):
        part = [v[a:b] for v in (run.x, run.P, run.x_prior, run.P_prior, run.F)]
        rts_backward(*part, x[a:b], P[a:b], after)
        after = (x[a], P[a], run.x_prior[a], run.P_prior[a], run.F[a])
    np.testing.assert_array_equal(x, whole.x)
    np.testing.assert_array_equal(P, whole.P)


def test_in_place_gives_the_same_numbers():
    arrays = linear_gaussian_run(np.random.default_rng(2), N=50)
    expected = rts(*arrays)
    xs, Ps = arrays[0].copy(), arrays[1].copy()
    rts_backward(xs, Ps, *arrays[2:], xs, Ps)
    np.testing.assert_array_equal(xs, expected.x)
    np.testing.assert_array_equal(Ps, expected.P)


def test_one_sample_and_bad_shapes():
    arrays = linear_gaussian_run(np.random.default_rng(3), N=1)
    one = rts(*arrays)
    np.testing.assert_array_equal(one.x, arrays[0])
    assert isinstance(one, SmoothedRun)
    with pytest.raises(InputError, match="the smoother needs x"):
        rts(arrays[0], arrays[1][:, :2], *arrays[2:])
