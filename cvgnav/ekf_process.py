r"""The filter's process: the state transition, its Jacobians and noise, and the pure numpy prediction.

Process model
-------------
From the pattern equation (DESIGN 2.4, ideal amplitude and quadrature
control), theta_dot = -k Omega + 1/2 Delta(1/tau) sin 2(theta - theta_tau) - k D,
and alpha_g = -(theta - theta_0)/k, the error of the indicated angle obeys

.. math::

    \dot e = -\frac{1}{2k}\left(c \sin 2\theta - s \cos 2\theta
              + c_4 \sin 4\theta - s_4 \cos 4\theta\right) + D + w_e

with theta the *measured* pattern angle, an input of the filter (the logged
``pattern_angle_deg``, else -k alpha_g). With the scale-factor error s the
angle error is counted in indicated units (:mod:`cvgnav.ekf_measure`), and
the bias term is multiplied by (1 + s). This is exact for the averaged
model: the second-order scale-factor error -1/2 (Delta(1/tau)/(2k Omega))^2
and the non-sinusoidal shape of the error under a varying rate come out of
it without extra terms, because theta(t) is used as it is. Between samples
t_0 and t_1 theta is taken linear in time, so (phi = 2 theta, m = (phi_0 +
phi_1)/2, h = (phi_1 - phi_0)/2)

.. math::

    \int_{t_0}^{t_1} \sin\phi\,dt = \Delta t \sin m \,\mathrm{sinc}\,h,\qquad
    \int_{t_0}^{t_1} \cos\phi\,dt = \Delta t \cos m \,\mathrm{sinc}\,h

(sinc h = sin h / h), which is exact for a constant rate and keeps irregular
sample times and gaps well posed. The parameters are random walks:
c, s, c4, s4, D and epsilon are constant plus optional white-noise rates.

Process noise (per step of length dt)
    Q = diag(walk_psd) dt (:attr:`cvgnav.ekf_model.EkfModel.walk_psd`: the
    angle random walk N^2 on e, the walks of c, s, D, c4, s4, none on
    epsilon) plus the input-noise term sigma_theta^2 (G_0 + G_1)^2 on e, with
    G = d e_1 / d(theta_0, theta_1) and sigma_theta = k * readout noise: each
    pattern-angle sample error enters two consecutive steps, so over many
    steps it accumulates as a random walk of that rate (the one-step MA(1)
    correlation is neglected). This term scales with Delta(1/tau): for
    Delta(1/tau) = 0.3 1/s at 100 Hz it is several times P_00.

Jacobians
    F = d f / d x is the identity plus row e: dt for D, -I_s/(2k) and +I_c/(2k)
    for c and s (and the 4-theta analogues), and the chain rule through m and
    h for epsilon (the only nonlinear state; without it the model is linear
    in the state and the EKF is exact). :func:`process_jacobian` gives them;
    ``tests/test_ekf.py`` checks them against finite differences.

Dropout bridge
    A step longer than ``bridge_gap_s`` is bridged instead
    (:mod:`cvgnav.ekf_bridge`); :func:`linearize` and :func:`predict` take
    its edge rates.

The compiled functions address the state through
:class:`cvgnav.ekf_model.StateIndex` and the model's scalars through
:class:`cvgnav.ekf_model.KernelConstants`, both generated from the state
table; the whole-log kernel (:mod:`cvgnav.ekf_kernel`) calls them.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

from cvgnav.ekf_model import EkfModel, KernelConstants, StateIndex
from cvgnav.ekf_temperature import effective_state, transition_at_temperature

__all__ = [
    "transition",
    "transition_into",
    "transition_noise",
    "transition_rows",
    "MAX_TRANSITION_ROWS",
    "predict_covariance",
    "sandwich",
    "linearize",
    "process",
    "process_jacobian",
    "process_noise",
    "predict",
]


# --- per-step mathematics (compiled; callable from Python too) ---------------
@njit(cache=True, inline="always")
def _sinc_and_rotation(h):
    """Sinc h = sin h / h, its derivative, and sin h, cos h; series below |h| = 1e-4 (their next terms < 1e-17)."""
    if abs(h) < 1e-4:
        h2 = h * h
        return 1.0 - h2 / 6.0, -h / 3.0 + h * h2 / 30.0, h - h * h2 / 6.0, 1.0 - 0.5 * h2
    s = math.sin(h)
    c = math.cos(h)
    return s / h, (h * c - s) / (h * h), s, c


@njit(cache=True, inline="always")
def _bias_integrals_at_end(phi0, phi1, sin1, cos1, dt):
    """:func:`_bias_integrals` given sin and cos of the end phase ``phi1`` (the loop has them for the row's rate).

    sin and cos of the mean phase m = phi1 - h come from the end's by the
    angle-difference identity, with h's (small: the step's phase change):
    one sine and cosine of a large angle a row, not two.
    """
    h = 0.5 * (phi1 - phi0)
    sc, dsc, sh, ch = _sinc_and_rotation(h)
    sm = sin1 * ch - cos1 * sh
    cm = cos1 * ch + sin1 * sh
    return (dt * sm * sc, dt * cm * sc, dt * cm * sc, dt * sm * dsc, -dt * sm * sc, dt * cm * dsc)


@njit(cache=True, inline="always")
def _bias_integrals(phi0, phi1, dt):
    """Integrals of sin and cos of a phase linear in time, and their partials.

    Returns (I_s, I_c, dIs_dm, dIs_dh, dIc_dm, dIc_dh), where m and h are the
    mean and half-difference of the two phases; sin m and cos m from the end
    phase's (:func:`_bias_integrals_at_end`).
    """
    return _bias_integrals_at_end(phi0, phi1, math.sin(phi1), math.cos(phi1), dt)


@njit(cache=True)
def transition(
    x: np.ndarray,
    dt: float,
    theta0: float,
    theta1: float,
    const: KernelConstants,
    ix: StateIndex,
    F: np.ndarray,
    G: np.ndarray,
) -> np.ndarray:
    """State transition x -> f(x), its Jacobian F and the input Jacobian G (compiled).

    Parameters
    ----------
    x, dt, theta0, theta1, const, ix, F, G
        As in :func:`transition_into`.

    Returns
    -------
    ndarray, shape (n,)
        f(x), a new array.
    """
    out = np.empty_like(x)
    transition_into(x, dt, theta0, theta1, const, ix, F, G, out)
    return out


@njit(cache=True, inline="always")  # inlined in the kernel loop: a call would count references to its arrays
def transition_into(
    x: np.ndarray,
    dt: float,
    theta0: float,
    theta1: float,
    const: KernelConstants,
    ix: StateIndex,
    F: np.ndarray,
    G: np.ndarray,
    out: np.ndarray,
) -> None:
    """:func:`transition` into a caller's array ``out`` (n,), which may not be ``x`` (no allocation).

    F differs from the identity only in the rows of :func:`transition_rows`
    (``tests/test_kernel_structure.py`` checks it for every optional state).

    Parameters
    ----------
    x : ndarray, shape (n,)
        State before the step, SI.
    dt : float
        Step, s.
    theta0, theta1 : float
        Measured pattern angle at both ends, rad.
    const : KernelConstants
        :meth:`EkfModel.kernel_constants`.
    ix : StateIndex
        :meth:`EkfModel.state_index`.
    F : ndarray, shape (n, n)
        Overwritten with d f / d x.
    G : ndarray, shape (2,)
        Overwritten with d f_e / d(theta0, theta1).
    out : ndarray, shape (n,)
        Overwritten with f(x).
    """
    n = x.shape[0]
    ia = ix.angle_error
    origin = const.theta_origin
    has_eps = ix.bryan_factor_error >= 0
    eps = x[ix.bryan_factor_error] if has_eps else 0.0
    g = 1.0 + eps
    a0 = origin + g * (theta0 - origin)
    a1 = origin + g * (theta1 - origin)
    dm_deps = theta0 + theta1 - 2.0 * origin  # d(phi mean)/d eps for phi = 2 theta
    dh_deps = theta1 - theta0  # d(phi half-difference)/d eps
    c = x[ix.damping_mismatch_cos]
    s = x[ix.damping_mismatch_sin]
    Is, Ic, dIs_dm, dIs_dh, dIc_dm, dIc_dh = _bias_integrals(2.0 * a0, 2.0 * a1, dt)
    w = -0.5 / const.bryan_factor
    w0 = w
    if ix.scale_factor_error >= 0:
        # the angle error is in indicated units: the scale error multiplies the drift it integrates
        w = w * (1.0 + x[ix.scale_factor_error])
    bias = c * Is - s * Ic
    d_dm = c * dIs_dm - s * dIc_dm
    d_dh = c * dIs_dh - s * dIc_dh
    for i in range(n):
        for j in range(n):
            F[i, j] = 1.0 if i == j else 0.0
    F[ia, ix.damping_mismatch_cos] = w * Is
    F[ia, ix.damping_mismatch_sin] = -w * Ic
    F[ia, ix.drift] = dt
    # chain rule, phase phi = 2 a (harmonic 2) and 4 a (harmonic 4): dm/d theta_j = mult*g/2 ...
    dfd_eps = d_dm * dm_deps + d_dh * dh_deps
    g0 = d_dm * g - d_dh * g  # d/d theta0 of bias: dm/dtheta0 = g, dh/dtheta0 = -g
    g1 = d_dm * g + d_dh * g
    if ix.harmonic4_cos >= 0:
        c4 = x[ix.harmonic4_cos]
        s4 = x[ix.harmonic4_sin]
        Js, Jc, dJs_dm, dJs_dh, dJc_dm, dJc_dh = _bias_integrals(4.0 * a0, 4.0 * a1, dt)
        bias += c4 * Js - s4 * Jc
        e_dm = c4 * dJs_dm - s4 * dJc_dm
        e_dh = c4 * dJs_dh - s4 * dJc_dh
        F[ia, ix.harmonic4_cos] = w * Js
        F[ia, ix.harmonic4_sin] = -w * Jc
        dfd_eps += 2.0 * (e_dm * dm_deps + e_dh * dh_deps)
        g0 += 2.0 * (e_dm * g - e_dh * g)
        g1 += 2.0 * (e_dm * g + e_dh * g)
    if has_eps:
        F[ia, ix.bryan_factor_error] = w * dfd_eps
    if ix.scale_factor_error >= 0:
        F[ia, ix.scale_factor_error] = w0 * bias
    G[0] = w * g0
    G[1] = w * g1
    for i in range(n):
        out[i] = x[i]
    out[ia] = x[ia] + w * bias + x[ix.drift] * dt
    if ix.mean_decay_rate >= 0:  # the mean decay d integrates its rate (cvgnav.ekf_efforts)
        F[ix.mean_decay, ix.mean_decay_rate] = dt
        out[ix.mean_decay] = x[ix.mean_decay] + x[ix.mean_decay_rate] * dt
    if ix.damping_mismatch_rate_cos >= 0:  # (c, s) integrate their rates likewise
        F[ix.damping_mismatch_cos, ix.damping_mismatch_rate_cos] = dt
        F[ix.damping_mismatch_sin, ix.damping_mismatch_rate_sin] = dt
        out[ix.damping_mismatch_cos] = c + x[ix.damping_mismatch_rate_cos] * dt
        out[ix.damping_mismatch_sin] = s + x[ix.damping_mismatch_rate_sin] * dt


@njit(cache=True, inline="always")
def transition_noise(
    dt: float, G: np.ndarray, const: KernelConstants, ix: StateIndex, psd: np.ndarray, Q: np.ndarray
) -> None:
    """Q of one step (module notes), compiled.

    Parameters
    ----------
    dt : float
        Step, s.
    G : ndarray, shape (2,)
        d f_e / d(theta0, theta1) of the step (:func:`transition`).
    const, ix
        As in :func:`transition`.
    psd : ndarray, shape (n,)
        :meth:`EkfModel.process_psd`.
    Q : ndarray, shape (n, n)
        Overwritten with the process noise, SI units squared.
    """
    n = psd.shape[0]
    for i in range(n):
        for j in range(n):
            Q[i, j] = 0.0
        Q[i, i] = psd[i] * dt
    sig_th2 = const.theta_noise * const.theta_noise
    # a pattern-angle sample error enters two consecutive steps (as theta1, then theta0): its
    # accumulated effect on e is (G0 + G1) d theta, the random-walk rate of this input noise
    gs = G[0] + G[1]
    ia = ix.angle_error
    Q[ia, ia] = psd[ia] * dt + sig_th2 * gs * gs


@njit(cache=True)
def sandwich(F: np.ndarray, P: np.ndarray, Q: np.ndarray, tmp: np.ndarray, out: np.ndarray) -> None:
    """Compute out = F P F^T + Q, compiled (``tmp``: (n, n) scratch; ``out`` may not be ``P``).

    Parameters
    ----------
    F, P, Q : ndarray, shape (n, n)
        Transition, covariance and the noise to add.
    tmp, out : ndarray, shape (n, n)
        Scratch and the result, overwritten.
    """
    n = P.shape[0]
    for a in range(n):
        for b in range(n):
            acc = 0.0
            for c in range(n):
                acc += F[a, c] * P[c, b]
            tmp[a, b] = acc
    for a in range(n):
        for b in range(n):
            acc = 0.0
            for c in range(n):
                acc += tmp[a, c] * F[b, c]
            out[a, b] = acc + Q[a, b]


MAX_TRANSITION_ROWS = 5
"""The most rows :func:`transition_rows` can give (the angle error, (c, s), the mean decay, the held angle)."""


@njit(cache=True)
def transition_rows(ix: StateIndex, rows: np.ndarray) -> int:
    """The rows where a step's F can differ from the identity, and Q off its diagonal from zero (compiled).

    The angle error's row (its rate terms), (c, s)'s when their rate states
    are on (F[c, c_dot] = dt), the mean decay's when its rate
    state is on (F[d, d_dot] = dt) and the held angle's (its reset at a
    stationary segment's first row, :func:`cvgnav.ekf_efforts.reset_held_angle`).
    A bridged step's F is a product of such transitions and keeps their rows
    (:func:`cvgnav.ekf_bridge.bridge_transition`); Q is diagonal but in these
    rows and their columns. ``tests/test_kernel_structure.py`` checks both
    for every optional state.

    Parameters
    ----------
    ix : StateIndex
        :meth:`EkfModel.state_index`.
    rows : ndarray of int, shape (:data:`MAX_TRANSITION_ROWS`,) or longer
        Overwritten (its first ``count`` entries, increasing).

    Returns
    -------
    int
        count.
    """
    rows[0] = ix.angle_error
    count = 1
    if ix.damping_mismatch_rate_cos >= 0:
        rows[count] = ix.damping_mismatch_cos
        rows[count + 1] = ix.damping_mismatch_sin
        count += 2
    if ix.mean_decay_rate >= 0:
        rows[count] = ix.mean_decay
        count += 1
    if ix.held_angle >= 0:
        rows[count] = ix.held_angle
        count += 1
    return count


@njit(cache=True, inline="always")
def predict_covariance(
    F: np.ndarray, P: np.ndarray, Q: np.ndarray, rows: np.ndarray, count: int, T: np.ndarray, V: np.ndarray
) -> None:
    """P = F P F^T + Q in place, for F the identity but in ``rows`` and Q diagonal elsewhere (compiled).

    With S the rows of :func:`transition_rows`, (F P F^T)[a, b] is P[a, b] for
    a, b outside S, (F P)[a, b] for a in S, (P F^T)[a, b] for b in S, and
    (F P F^T)[a, b] for both in S: 2 |S| n^2 + |S|^2 n products instead of 2
    n^3. Each sum runs over the same terms in the same order as the dense
    product (:func:`sandwich`), whose other terms are exact zeros, so the
    numbers are the dense product's (to the sign of a zero).

    Parameters
    ----------
    F, Q : ndarray, shape (n, n)
        Transition and process noise of the step (structure above).
    P : ndarray, shape (n, n)
        Covariance before the step; overwritten with the prediction.
    rows : ndarray of int, shape (>= count,)
        S (:func:`transition_rows`).
    count : int
        |S|.
    T, V : ndarray, shape (>= count, n)
        Scratch (rows of F P and of P F^T transposed).
    """
    n = P.shape[0]
    for r in range(count):
        a = rows[r]
        for b in range(n):
            acc = 0.0
            for c in range(n):
                acc += F[a, c] * P[c, b]
            T[r, b] = acc
            acc = 0.0
            for c in range(n):
                acc += P[b, c] * F[a, c]
            V[r, b] = acc
    for b in range(n):  # the rows and columns of S are written over below
        P[b, b] += Q[b, b]
    for r in range(count):
        a = rows[r]
        for b in range(n):
            P[a, b] = T[r, b] + Q[a, b]
            P[b, a] = V[r, b] + Q[b, a]
    for r in range(count):
        a = rows[r]
        for q in range(count):
            b = rows[q]
            acc = 0.0
            for c in range(n):
                acc += T[r, c] * F[b, c]
            P[a, b] = acc + Q[a, b]


@njit(cache=True)
def _linearize(x, dt, theta0, theta1, const, ix, psd, F, G, Q):
    """f(x), with F, G and Q written, in one compiled call (the per-step python paths)."""
    f = transition(x, dt, theta0, theta1, const, ix, F, G)
    transition_noise(dt, G, const, ix, psd, Q)
    return f


def linearize(
    x: np.ndarray,
    *,
    dt: float,
    theta0: float,
    theta1: float,
    model: EkfModel,
    edges: tuple[float, float, float, float] | None = None,
    temperature: float = 0.0,
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Everything a prediction needs of one step, in one evaluation (module notes).

    Parameters
    ----------
    x : ndarray, shape (n,)
        State before the step, SI.
    dt : float
        Step length, s.
    theta0, theta1 : float
        Measured pattern angle at the start and end of the step, rad.
    model : EkfModel
        The filter's model.
    edges : (float, float, float, float), optional
        (rate0, lag0, rate1, lag1): the pattern-angle rates at the edges of a
        dropout and how far from them they were measured (rad/s, s; NaN when
        not known): the step is then bridged
        (:func:`cvgnav.ekf_bridge.bridge_transition`).
    temperature : float
        The step's Delta T, K, with the temperature coefficients: the step is
        evaluated at the phasor of that temperature and F extended by the
        chain rule (:mod:`cvgnav.ekf_temperature`).

    Returns
    -------
    f : ndarray, shape (n,)
        The process function f(x).
    F : ndarray, shape (n, n)
        d f / d x.
    G : ndarray, shape (2,)
        d f_e / d(theta0, theta1), dimensionless.
    Q : ndarray, shape (n, n)
        Process noise, SI units squared (state-dependent through G).
    """
    n = model.dim
    F = np.empty((n, n))
    G = np.empty(2)
    Q = np.empty((n, n))
    const, ix, psd = model.kernel_constants(), model.state_index(), model.process_psd()
    x = np.asarray(x, float)
    xe = x
    if ix.damping_mismatch_temperature_cos >= 0:  # at the step's temperature (cvgnav.ekf_temperature)
        xe = np.empty_like(x)
        effective_state(x, float(temperature), ix, xe, False)
    if edges is None:
        f = _linearize(xe, float(dt), float(theta0), float(theta1), const, ix, psd, F, G, Q)
    else:
        from cvgnav.ekf_bridge import bridge_transition  # the bridge builds on this module

        rate0, lag0, rate1, lag1 = (float(v) for v in edges)
        f = bridge_transition(
            xe, float(dt), float(theta0), float(theta1), rate0, lag0, rate1, lag1, const, ix, psd, F, Q, G
        )
    if xe is not x:
        transition_at_temperature(x, float(temperature), ix, F, f)
    return f, F, G, Q


def process(
    x: np.ndarray,
    *,
    dt: float,
    theta0: float,
    theta1: float,
    model: EkfModel,
    edges: tuple[float, float, float, float] | None = None,
    temperature: float = 0.0,
) -> np.ndarray:
    """The process function f(x) of one step, shape (n,): :func:`linearize`'s ``f``.

    Parameters
    ----------
    x, dt, theta0, theta1, model, edges, temperature
        As in :func:`linearize`.
    """
    return linearize(x, dt=dt, theta0=theta0, theta1=theta1, model=model, edges=edges, temperature=temperature)[0]


def process_jacobian(
    x: np.ndarray, *, dt: float, theta0: float, theta1: float, model: EkfModel
) -> tuple[np.ndarray, np.ndarray]:
    """The Jacobians (F, G) of one step: :func:`linearize`'s ``F`` and ``G``.

    Parameters
    ----------
    x, dt, theta0, theta1, model
        As in :func:`linearize`.
    """
    return linearize(x, dt=dt, theta0=theta0, theta1=theta1, model=model)[1:3]


def process_noise(x: np.ndarray, *, dt: float, theta0: float, theta1: float, model: EkfModel) -> np.ndarray:
    """Q of one step, shape (n, n): :func:`linearize`'s ``Q``.

    Parameters
    ----------
    x, dt, theta0, theta1, model
        As in :func:`linearize`.
    """
    return linearize(x, dt=dt, theta0=theta0, theta1=theta1, model=model)[3]


def predict(
    x: np.ndarray,
    P: np.ndarray,
    *,
    dt: float,
    theta0: float,
    theta1: float,
    model: EkfModel,
    edges: tuple[float, float, float, float] | None = None,
    temperature: float = 0.0,
) -> tuple[np.ndarray, np.ndarray]:
    """One EKF prediction, pure numpy: x = f(x), P = F P F^T + Q.

    Parameters
    ----------
    x, P : ndarray, shapes (n,) and (n, n)
        Posterior state (SI) and covariance at the start of the step.
    dt, theta0, theta1, model, edges, temperature
        As in :func:`linearize`.

    Returns
    -------
    x, P : ndarray, shapes (n,) and (n, n)
        Prior at the end of the step.
    """
    x1, F, _, Q = linearize(x, dt=dt, theta0=theta0, theta1=theta1, model=model, edges=edges, temperature=temperature)
    return x1, F @ P @ F.T + Q
