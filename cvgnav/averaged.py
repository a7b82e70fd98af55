r"""Averaged (slow-variable) dynamics of the whole-angle gyro, compiled.

State: pattern angle theta, energy E = a^2 + q^2, quadrature Q = 2 a q, and
the integrators of the amplitude and quadrature PI loops.

Notes
-----
Free dynamics (Lynch, IEEE Std 1431 Annex B; thesis eq. 3.8), in the sign
conventions of DESIGN 2.4, with R = sqrt(E^2 - Q^2):

.. math::

    \dot E &= -\tfrac{2}{\tau} E - \Delta(1/\tau) \cos 2(\theta-\theta_\tau) R
              - D_4 \cos 4(\theta-\theta_{\tau 4}) R \\
    \dot Q &= -\tfrac{2}{\tau} Q - \Delta\omega \sin 2(\theta-\theta_\omega) R
              - \Delta\omega_4 \sin 4(\theta-\theta_{\omega 4}) R \\
    \dot\theta &= -k\Omega + \tfrac12 \Delta(1/\tau) \sin 2(\theta-\theta_\tau) E/R
                   + \tfrac12 D_4 \sin 4(\theta-\theta_{\tau 4}) E/R \\
               &\quad + \tfrac12 \Delta\omega \cos 2(\theta-\theta_\omega) Q/R
                   + \tfrac12 \Delta\omega_4 \cos 4(\theta-\theta_{\omega 4}) Q/R - k D

(D: constant drift of the indicated case angle; the 4-theta terms follow
from the fast model's anisotropy phasor, docs/error_model.md 1). With a
temperature profile, 1/tau, Delta(1/tau) and theta_tau are linear in the
temperature at each instant (``GyroParameters.temperature_terms``).

Control forces, averaged. Write the orbit as a cos(wt+phi) along the pattern
axis e and q sin(wt+phi) across it, a^2 = (E + R)/2.

* Amplitude loop: a force g (v . e) e along the pattern, in phase with the
  velocity (a negative damping of gain g, 1/s), grows a at g/2 and leaves q
  and theta alone, so it adds g a^2 to dE/dt and g Q / 2 to dQ/dt.
* Quadrature loop: a force u (x . e) n across the pattern, in phase with the
  displacement along it (a stiffness coupling, like the frequency split),
  grows q at u a / (2 w), so it adds u a^2 / w to dQ/dt and u Q / (2 w) to
  dE/dt, and leaves theta alone.
* Through real electronics (docs/error_model.md 2, 3) the loops see the
  pickoff signals M r: they hold the measured E_m = a^2 |M e|^2 + q^2 |M n|^2
  and null Q_m = det(M) Q, and steer the forces along the measured axis
  theta + epsilon, epsilon = arg(M e) - theta, with a force amplitude scaled by
  |M e|. The forcers scale the force's component along theta_f by 1 + gamma.
  The amplitude force then has a part across the pattern in phase with the
  velocity, of gain w_r = g |M e| (epsilon + (gamma/2) sin 2(theta_f - theta)),
  which turns the pattern at w_r / 2 (the rebalance force of rate mode), and
  its along part is scaled by 1 + gamma cos^2(theta - theta_f).

Both are PI loops: g = K_p e_E + I_E with e_E = (E_ref - E_m)/E_ref and
dI_E/dt = K_i e_E; u / w = -(K_p p + I_Q) with p = Q_m/E_m and dI_Q/dt = K_i p.
Linearised, each error obeys s^2 + K_p s + K_i = 0, so K_i = w_n^2 and
K_p = 2 zeta w_n for a loop of natural frequency w_n = 2 pi * bandwidth.
The amplitude integrator starts at its steady state 2/tau. ``ideal`` control
holds E (or Q = 0) exactly and applies no force, so the electronics' errors
do not reach the pattern through it.

A quadrature PI loop leaves a residual quadrature that follows the split's
drive through s / (s^2 + K_p s + K_i); while the pattern turns at -k Omega
the Q term of theta_dot then has the mean k Omega Delta w^2 / (2 K_i): a
scale-factor error -Delta w^2 / (2 K_i) of the indicated angle (-4.5 ppm for
the seed gyro at 10 Hz), which ideal control does not have (docs/fast_model.md).

Virtual precession (issue 12): a commanded electronic precession Omega_v(t)
of the pattern, applied by the force 2 Omega_v (v . e) n across the pattern
(the rebalance force of rate mode), adds Omega_v a^2 / R to dtheta/dt (just
Omega_v on a line orbit, Q = 0), divided by 1 + g for an actuator gain error g
like every control force; docs/error_model.md 8 derives it with the other
control-force terms and the loops' efforts (:func:`loop_efforts`).

Integration (``cvgnav.averaged_kernel``). The k*Omega term and the virtual
angle are integrated exactly: the solver carries psi = theta + k alpha(t) -
beta(t), with alpha(t) the exact table angle of the profile, so rate steps
cost no accuracy; RK4 handles the slow remainder. :func:`run_blocks` yields
the run block by block (the state carried over exactly, so the numbers do
not depend on how the samples are consumed); :func:`run` collects it.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Iterator
from dataclasses import dataclass

import numpy as np

from cvgnav import validate
from cvgnav.averaged_kernel import MODES as _MODES
from cvgnav.averaged_kernel import N_RHS, efforts, integrate, pack_parameters, rhs
from cvgnav.errors import InputError
from cvgnav.params import GyroParameters
from cvgnav.profiles import Profile

MAX_LOOP_BANDWIDTH = 1e4
"""Largest accepted loop bandwidth, Hz (the fast model's digital loops need far less than f_r)."""
MAX_RK4_STEPS = 1e10
"""Largest number of RK4 substeps one averaged run may take (about ten minutes of one core)."""
HALF_GRID_ELEMENTS = 4_000_000
"""Largest half-substep grid held at once (32 MB), whatever the loop bandwidth."""


@dataclass(frozen=True)
class ControlLoops:
    """Amplitude and quadrature control of the averaged (and fast) model.

    Parameters
    ----------
    amplitude, quadrature : {"ideal", "loop", "off"}
        ``ideal`` holds E (or Q = 0) exactly, ``loop`` closes a PI loop of
        the given bandwidth, ``off`` leaves the resonator free.
    amplitude_bandwidth, quadrature_bandwidth : float
        Natural frequency of each PI loop, Hz, in (0, :data:`MAX_LOOP_BANDWIDTH`].
    damping_ratio : float
        Damping ratio zeta of both loops, in (0, 10].
    """

    amplitude: str = "ideal"
    quadrature: str = "ideal"
    amplitude_bandwidth: float = 10.0
    quadrature_bandwidth: float = 10.0
    damping_ratio: float = 0.7

    def __post_init__(self):
        for name in ("amplitude", "quadrature"):
            if getattr(self, name) not in _MODES:
                raise InputError(f"{name} control must be one of {sorted(_MODES)}, got {getattr(self, name)!r}")
        for name, high in (
            ("amplitude_bandwidth", MAX_LOOP_BANDWIDTH),
            ("quadrature_bandwidth", MAX_LOOP_BANDWIDTH),
            ("damping_ratio", 10.0),
        ):
            value = validate.finite(name, getattr(self, name), high=high)
            if not value > 0:
                raise InputError(f"{name} must be positive, got {value:g}")

    def gains(self) -> tuple[float, float, float, float]:
        """(K_p, K_i) of the amplitude loop, then of the quadrature loop.

        Returns
        -------
        (K_pa, K_ia, K_pq, K_iq) : tuple of float
            1/s and 1/s^2.
        """
        wa = 2 * math.pi * self.amplitude_bandwidth
        wq = 2 * math.pi * self.quadrature_bandwidth
        z = self.damping_ratio
        return 2 * z * wa, wa * wa, 2 * z * wq, wq * wq

    def fastest_rate(self) -> float:
        """Largest loop rate, rad/s, that the integration step must resolve.

        Returns
        -------
        float
        """
        rates = [0.0]
        if self.amplitude == "loop":
            rates.append(2 * math.pi * self.amplitude_bandwidth * (1 + 2 * self.damping_ratio))
        if self.quadrature == "loop":
            rates.append(2 * math.pi * self.quadrature_bandwidth * (1 + 2 * self.damping_ratio))
        return max(rates)


def derivatives(
    theta: float,
    energy: float,
    quadrature: float,
    rate: float,
    params: GyroParameters,
    controls: ControlLoops | None = None,
    *,
    temperature_c: float | None = None,
) -> tuple[float, float, float]:
    """Averaged rates (dtheta/dt, dE/dt, dQ/dt) at one state, SI units.

    With ``controls`` None the resonator is free (no control forces); this
    is the form checked against the fast-variable model. With loops, the
    integrators are taken at the energy loop's steady state 2/tau and 0.

    Parameters
    ----------
    theta, energy, quadrature : float
        Pattern angle (rad), E and Q.
    rate : float
        Table rate Omega, rad/s.
    params : GyroParameters
        The gyro.
    controls : ControlLoops, optional
        Loops (default: none, the free resonator).
    temperature_c : float, optional
        Resonator temperature, degC (default the reference temperature).

    Returns
    -------
    (dtheta, dE, dQ) : tuple of float
    """
    controls = controls or ControlLoops(amplitude="off", quadrature="off")
    p = pack_parameters(params, controls, energy, 1.0)
    temp = params.reference_temperature if temperature_c is None else float(temperature_c)
    out = np.empty(N_RHS)
    rhs(theta, energy, quadrature, 2 * params.mean_decay_rate, 0.0, temp, 0.0, p, out)
    return out[0] - params.bryan_factor * rate, out[1], out[2]


def time_grid(duration: float, sample_rate: float, start: float = 0.0) -> np.ndarray:
    """Sample times start + i / f_s, i = 0 ... round(duration f_s), s (:class:`SampleGrid`, all at once).

    Built from the integer index, so no spacing error accumulates over a long
    run (24 h at 500 Hz is 43.2 M samples).

    Parameters
    ----------
    duration : float
        Length of the run, s (> 0).
    sample_rate : float
        f_s, Hz (> 0).
    start : float
        First sample time, s.

    Returns
    -------
    ndarray, shape (round(duration f_s) + 1,)
    """
    grid = SampleGrid(int(round(duration * sample_rate)) + 1, sample_rate, start)
    return grid.times(0, grid.n)


@dataclass(frozen=True)
class SampleGrid:
    """The sample times start + i / f_s, i = 0 ... n - 1, a piece at a time (the values of :func:`time_grid`).

    Parameters
    ----------
    n : int
        Number of samples.
    sample_rate : float
        f_s, Hz.
    start : float
        First sample time, s.
    """

    n: int
    sample_rate: float
    start: float = 0.0

    def times(self, i0: int, i1: int) -> np.ndarray:
        """Times of samples i0 ... i1 - 1, s (exact integers divided by f_s: one array of memory).

        Parameters
        ----------
        i0, i1 : int
            Sample indices, 0 <= i0 <= i1 <= n.

        Returns
        -------
        ndarray, shape (i1 - i0,)
        """
        t = np.arange(i0, i1, dtype=float)
        t /= self.sample_rate
        if self.start:
            t += self.start
        return t

    def index_bound(self, t: float) -> int:
        """An index above every sample at or before time t (at most n).

        Parameters
        ----------
        t : float
            Time, s.

        Returns
        -------
        int
        """
        return int(min(self.n, max(0.0, math.floor((t - self.start) * self.sample_rate) + 2)))


@dataclass(frozen=True, eq=False)
class SampleTimes:
    """Any increasing sample times, with the interface of :class:`SampleGrid`.

    Parameters
    ----------
    array : ndarray, shape (n,)
        Increasing times, s.
    """

    array: np.ndarray

    @property
    def n(self) -> int:
        """Number of samples."""
        return int(self.array.size)

    def times(self, i0: int, i1: int) -> np.ndarray:
        """Times of samples i0 ... i1 - 1, s.

        Parameters
        ----------
        i0, i1 : int
            Sample indices.

        Returns
        -------
        ndarray, shape (i1 - i0,)
        """
        return self.array[i0:i1]

    def index_bound(self, t: float) -> int:
        """The number of samples at or before time t.

        Parameters
        ----------
        t : float
            Time, s.

        Returns
        -------
        int
        """
        return int(np.searchsorted(self.array, t, side="right"))


def uniform_step(t: np.ndarray, *, chunk: int = 1 << 20) -> float:
    """The step of a uniform, increasing time grid, or InputError.

    Parameters
    ----------
    t : ndarray, shape (N,), N >= 2
        Sample times, s.
    chunk : int
        Samples checked at a time (bounds the temporary memory).

    Returns
    -------
    float
        dt = t[1] - t[0], s (within the tolerance of the mean step).

    Notes
    -----
    Every sample must lie within 1e-6 dt + 4 eps max|t| of t_0 + i dt: a
    millionth of a step (what the RK4 grid cares about) plus the rounding of
    the times themselves, which at 86 400 s is 2e-11 s, more than a spacing
    check with rtol 1e-9 of a 2 ms step allows.
    """
    t = np.asarray(t, dtype=float)
    if t.ndim != 1 or t.size < 2:
        raise InputError("need at least two sample times")
    dt = (t[-1] - t[0]) / (t.size - 1)
    if not (np.isfinite(dt) and dt > 0 and np.isfinite(t[0])):
        raise InputError("the averaged simulator needs finite, increasing sample times")
    tol = 1e-6 * dt + 4 * np.finfo(float).eps * max(abs(t[0]), abs(t[-1]))
    for i0 in range(0, t.size, chunk):
        i1 = min(i0 + chunk, t.size)
        deviation = np.abs(t[i0:i1] - (t[0] + np.arange(i0, i1) * dt))
        if not np.all(deviation <= tol):
            row = i0 + int(np.argmax(~(deviation <= tol)))
            raise InputError(
                f"the averaged simulator needs uniformly spaced, increasing sample times "
                f"(sample {row} at {t[row]!r} s is off the grid t0 + i * {dt:g} s)"
            )
    # the first step, as the RK4 grid has always used it (identical numbers on short runs)
    return float(t[1] - t[0])


def run(
    params: GyroParameters,
    alpha_of_t: Callable[[np.ndarray], np.ndarray],
    sample_times: np.ndarray,
    *,
    controls: ControlLoops,
    theta0: float = 0.0,
    energy0: float = 1.0,
    quadrature0: float = 0.0,
    arw_increments: np.ndarray | None = None,
    substeps: int | None = None,
    block_samples: int = 1_000_000,
    progress: bool = True,
    temperature_of_t: Callable[[np.ndarray], np.ndarray] | None = None,
    virtual: Profile | None = None,
) -> np.ndarray:
    """Integrate the averaged model on a uniform sample grid.

    Parameters
    ----------
    params : GyroParameters
        The gyro (truth).
    alpha_of_t : callable
        Exact table angle alpha(t), rad, vectorised (a profile's ``angle``).
    sample_times : ndarray, shape (N,)
        Uniformly spaced sample times, s (checked by :func:`uniform_step`).
    controls : ControlLoops
        Amplitude and quadrature control.
    theta0, energy0, quadrature0 : float
        Initial pattern angle (rad), energy and quadrature (normalised units).
    arw_increments : ndarray, shape (N-1,), optional
        Random-walk increments of the pattern angle, rad.
    substeps : int, optional
        RK4 substeps per sample; by default enough to resolve the loops.
    block_samples : int
        Samples integrated per compiled call at most (bounds the memory of the
        grid, together with :data:`HALF_GRID_ELEMENTS`).
    progress : bool
        Show a progress bar on runs longer than one block (on a terminal).
    temperature_of_t : callable, optional
        Resonator temperature (degC) at times t, vectorised; default the
        reference temperature throughout.
    virtual : Profile, optional
        Commanded virtual precession of the pattern: its ``rate`` (rad/s of
        pattern) and ``angle`` (rad); default none.

    Returns
    -------
    ndarray, shape (N, 5)
        (theta, E, Q, I_E, I_Q) at each sample.
    """
    t = np.asarray(sample_times, dtype=float)
    uniform_step(t)
    arw = None if arw_increments is None else np.asarray(arw_increments, dtype=float)
    out = np.empty((t.size, 5))
    for start, states in run_blocks(
        params,
        alpha_of_t,
        SampleTimes(t),
        controls=controls,
        theta0=theta0,
        energy0=energy0,
        quadrature0=quadrature0,
        arw_increments=None if arw is None else (lambda i0, i1: arw[i0:i1]),
        substeps=substeps,
        block_samples=block_samples,
        progress=progress,
        temperature_of_t=temperature_of_t,
        virtual=virtual,
    ):
        out[start : start + states.shape[0]] = states
    return out


def run_blocks(
    params: GyroParameters,
    alpha_of_t: Callable[[np.ndarray], np.ndarray],
    grid: SampleGrid | SampleTimes,
    *,
    controls: ControlLoops,
    theta0: float = 0.0,
    energy0: float = 1.0,
    quadrature0: float = 0.0,
    arw_increments: Callable[[int, int], np.ndarray] | None = None,
    substeps: int | None = None,
    block_samples: int = 1_000_000,
    progress: bool = True,
    temperature_of_t: Callable[[np.ndarray], np.ndarray] | None = None,
    virtual: Profile | None = None,
) -> Iterator[tuple[int, np.ndarray]]:
    """Integrate the averaged model block by block, in bounded memory.

    Parameters
    ----------
    params, alpha_of_t, controls, theta0, energy0, quadrature0, substeps, block_samples, progress
        As for :func:`run`.
    temperature_of_t, virtual
        As for :func:`run`.
    grid : SampleGrid or SampleTimes
        The N >= 2 uniformly spaced sample times.
    arw_increments : callable, optional
        ``arw_increments(i0, i1)``: the random-walk increments (rad) added at
        the end of sample intervals i0 ... i1 - 1 (interval i ends at sample i + 1).

    Yields
    ------
    start : int
        Index of the first sample of the block.
    states : ndarray, shape (M, 5)
        (theta, E, Q, I_E, I_Q) at samples start ... start + M - 1; the blocks
        cover the grid in order, the first one starting with the initial state.
    """
    times, n_samples = grid.times, grid.n
    if n_samples < 2:
        raise InputError("need at least two sample times")
    t01 = np.asarray(times(0, 2), dtype=float)
    dt = float(t01[1] - t01[0])  # the first step, as the RK4 grid has always used it
    span = float(times(n_samples - 1, n_samples)[0] - t01[0])
    energy0 = validate.finite("initial energy", energy0, low=1e-12, high=1e12)
    if not abs(validate.finite("initial quadrature", quadrature0)) < energy0:
        raise InputError(f"the initial quadrature |Q| must be below the energy E = {energy0:g}, got {quadrature0:g}")
    for name, value in (("substeps", substeps), ("block_samples", block_samples)):
        if value is not None and (isinstance(value, bool) or not isinstance(value, (int, np.integer)) or value < 1):
            raise InputError(f"{name} must be a positive integer, got {value!r}")
    if substeps is None:
        fastest = max(controls.fastest_rate(), abs(params.damping_mismatch), 2 * params.mean_decay_rate)
        substeps = max(1, int(math.ceil(fastest * dt / 0.25)))
    if substeps * (n_samples - 1) > MAX_RK4_STEPS:
        raise InputError(
            f"the averaged model would need {substeps * (n_samples - 1):.3g} RK4 steps (loop rate "
            f"{controls.fastest_rate():.3g} rad/s over {span:g} s); lower the loop bandwidth or shorten the run"
        )
    h = dt / substeps
    p = pack_parameters(params, controls, energy0, h)
    temp0 = params.reference_temperature if temperature_of_t is None else float(temperature_of_t(t01[:1])[0])
    state = np.array(
        [
            theta0,
            energy0,
            quadrature0 if controls.quadrature != "ideal" else 0.0,
            2 * float(params.temperature_terms(temp0)[0]) * (1.0 + params.actuator_gain_error),
            0.0,
        ]
    )
    none = np.empty(0)
    # Blocks bound the memory of the half-step grid and drive the progress bar; the state
    # (theta and the loop integrators) carries over exactly from block to block.
    block = max(1, min(int(block_samples), HALF_GRID_ELEMENTS // (2 * substeps)))
    bar = None
    if progress and n_samples > block:
        from tqdm import tqdm

        bar = tqdm(
            total=n_samples - 1, unit="sample", unit_scale=True, desc="averaged model", leave=False, disable=None
        )
    try:
        for i0 in range(0, n_samples - 1, block):
            i1 = min(i0 + block, n_samples - 1)
            half_grid = float(times(i0, i0 + 1)[0]) + 0.5 * h * np.arange((i1 - i0) * substeps * 2 + 1)
            alpha_half = np.asarray(alpha_of_t(half_grid), dtype=float)
            if temperature_of_t is None:
                temp_half = np.full(half_grid.shape, params.reference_temperature)
            else:
                temp_half = np.asarray(temperature_of_t(half_grid), dtype=float)
            beta_half = vrate_half = none
            if virtual is not None:
                beta_half = p[30] * np.asarray(virtual.angle(half_grid), dtype=float)
                vrate_half = np.asarray(virtual.rate(half_grid), dtype=float)
            arw = np.zeros(i1 - i0) if arw_increments is None else np.asarray(arw_increments(i0, i1), dtype=float)
            chunk = integrate(
                alpha_half, temp_half, beta_half, vrate_half, int(substeps), state, p, params.bryan_factor, arw
            )
            del half_grid, alpha_half, temp_half, beta_half, vrate_half
            yield (0, chunk) if i0 == 0 else (i0 + 1, chunk[1:])
            state = chunk[-1].copy()
            if bar is not None:
                bar.update(i1 - i0)
    finally:
        if bar is not None:
            bar.close()


def loop_efforts(
    params: GyroParameters,
    controls: ControlLoops,
    states: np.ndarray,
    temperature: np.ndarray,
    virtual_rate: np.ndarray | None = None,
    *,
    energy_ref: float = 1.0,
) -> np.ndarray:
    """The amplitude and quadrature loops' efforts at the samples (DESIGN 5.1, docs/error_model.md 8).

    Parameters
    ----------
    params : GyroParameters
        The gyro (truth).
    controls : ControlLoops
        Loop modes and gains.
    states : ndarray, shape (M, 5)
        (theta, E, Q, I_E, I_Q) from :func:`run` or :func:`run_blocks`.
    temperature : ndarray, shape (M,)
        Resonator temperature, degC.
    virtual_rate : ndarray, shape (M,), optional
        Commanded virtual precession rate, rad/s.
    energy_ref : float
        E_ref of the amplitude loop (the run's ``energy0``).

    Returns
    -------
    ndarray, shape (M, 2)
        Amplitude effort (1/s) and quadrature effort (rad/s). An ideal loop
        reports the rate it cancels, -dE/E and -dQ/E of everything else (at
        Q = 0: 2/tau + Delta(1/tau) cos 2(theta - theta_tau) + D_4 cos 4(theta - theta_tau4)
        and Delta w sin 2(theta - theta_w) + Delta w_4 sin 4(theta - theta_w4)); a PI
        loop its output g and u / w; a loop that is off, 0.
    """
    p = pack_parameters(params, controls, energy_ref)
    vr = np.empty(0) if virtual_rate is None else np.ascontiguousarray(virtual_rate, dtype=float)
    temps = np.ascontiguousarray(temperature, dtype=float)
    return efforts(np.ascontiguousarray(states, dtype=float), temps, vr, p)
