"""Monte Carlo runs on either simulator: the averaged model or the fast-variable pendulum (issue 13, item 5).

:class:`MonteCarloSpec` extends :class:`cvgnav.consistency.MonteCarloSpec`
(every field kept, DESIGN 5: extend, never rename) with ``model``, the
simulator each run uses: ``"averaged"`` (the slow-variable model, the
default, the numbers of :func:`cvgnav.consistency.run_monte_carlo`
unchanged) or ``"fast"`` (:mod:`cvgnav.fast`: the pendulum at the carrier
frequency with its demodulating readout, ideal loops; the truth drawn from
the prior, its drift included, as for the averaged model: the fast model
carries the drift as the averaged one does, docs/fast_model.md). This module holds the
one Monte Carlo runner: :func:`cvgnav.consistency.run_once` and
:func:`cvgnav.consistency.run_monte_carlo` call :func:`run_once` and
:func:`run_monte_carlo`. With ``efforts`` the runs log the loops' efforts
and stationary rows and the filter uses them (its effort, frequency-mismatch
and held-angle states scored too); a run without any reference takes its
angle relative to the first sample, as :func:`cvgnav.ekf.correct` does. The
truth for the NEES is the simulator's own (the fast model's pattern angle is
demodulated from the displacement itself, :mod:`cvgnav.fast` notes), mapped
onto the filter's states by :func:`cvgnav.consistency.true_states`.

Determinism: run ``i`` draws all its randomness from child ``i`` of
``numpy.random.SeedSequence(seed)`` and the results are collected in run
order (``Executor.map``), so :func:`run_monte_carlo` returns the same
numbers whatever the engine or the number of workers, for either model
(``tests/test_monte_carlo.py``, ``tests/test_study.py``).
"""

from __future__ import annotations

import math
from concurrent.futures import Executor
from dataclasses import dataclass, replace

import numpy as np

from cvgnav import consistency, monte_carlo_truth
from cvgnav.ekf_model import damping_mismatch_estimate
from cvgnav.errors import InputError
from cvgnav.temperature import TemperatureProfile

MODELS = ("averaged", "fast")
"""The simulators a Monte Carlo run can use."""


@dataclass(frozen=True)
class MonteCarloSpec(consistency.MonteCarloSpec):
    """One Monte Carlo experiment, on the simulator ``model``.

    Parameters
    ----------
    params, profile, duration, sample_rate, reference, settings, truth_from_prior, epoch_stride
        As :class:`cvgnav.consistency.MonteCarloSpec` (gyro, table rate,
        s, Hz, where the table angle is logged, the filter's knobs, the
        truth's draw, the NEES epochs).
    model : {"averaged", "fast"}
        The simulator of every run (:func:`cvgnav.simulate.simulate`'s ``model``).
    efforts : bool
        Log the loops' efforts and the stationary rows (``simulate(efforts=True)``,
        their noise ``params.effort_noise``) and filter with them: the
        settings' effort and stationary knobs left at None follow the log
        (:func:`cvgnav.ekf.resolve_measurements`), and the NEES covers their
        states (:func:`cvgnav.consistency.true_states`). With
        ``truth_from_prior`` the rates of (c, s) and d are drawn from their
        prior too (:func:`cvgnav.monte_carlo_truth.draw_rates`).
    temperature : TemperatureProfile, optional
        A resonator temperature, simulated and logged as ``temperature_c``
        (``simulate(temperature=...)``): the filter then carries the
        temperature coefficients (the knob left at None), and with
        ``truth_from_prior`` their truth (c_T, s_T) is drawn from their prior at
        the first logged temperature
        (:func:`cvgnav.monte_carlo_truth.draw_temperature_coefficients`).
        None (default): the gyro's reference temperature, not logged.
    """

    model: str = "averaged"
    efforts: bool = False
    temperature: TemperatureProfile | None = None

    def __post_init__(self) -> None:
        if self.model not in MODELS:
            raise InputError(f"Monte Carlo model must be one of {', '.join(MODELS)}, got {self.model!r}")
        if self.temperature is not None and not isinstance(self.temperature, TemperatureProfile):
            raise InputError(f"the Monte Carlo temperature must be a temperature profile, got {self.temperature!r:.60}")


def draw_run_truth(spec: consistency.MonteCarloSpec, rng: np.random.Generator) -> monte_carlo_truth.RunTruth:
    """One run's truth: the gyro, the table offset, the temperature it is simulated at, the states drawn.

    Parameters
    ----------
    spec : MonteCarloSpec or cvgnav.consistency.MonteCarloSpec
        The experiment.
    rng : numpy.random.Generator
        The run's generator.

    Returns
    -------
    cvgnav.monte_carlo_truth.RunTruth

    Notes
    -----
    First :func:`cvgnav.consistency.draw_truth` (c, s, drift, offset), then,
    with ``truth_from_prior``, the states the filter will carry
    (:func:`cvgnav.monte_carlo_truth.carried_states`) whose prior is not
    diffuse: with a logged temperature the coefficients (c_T, s_T)
    (:func:`cvgnav.monte_carlo_truth.draw_temperature_coefficients`), else,
    with the amplitude effort, the rates of (c, s) and d
    (:func:`cvgnav.monte_carlo_truth.draw_rates`). A spec without these
    states draws nothing more, so its numbers are those it had before.
    """
    params, offset = consistency.draw_truth(spec, rng)
    logged = getattr(spec, "temperature", None)
    if logged is not None:
        logged = logged.over(spec.duration)
    if not spec.truth_from_prior:
        return monte_carlo_truth.RunTruth(params, offset, logged, ())
    drawn = monte_carlo_truth.BASE_DRAWN
    carried = monte_carlo_truth.carried_states(
        spec.settings, efforts=bool(getattr(spec, "efforts", False)), temperature=logged is not None
    )
    if logged is not None:
        if "damping_mismatch_temperature_cos" in carried:
            reference = spec.settings.temperature_reference_c
            if reference is None:
                reference = float(logged.temperature(np.zeros(1))[0])  # T_0: the first logged temperature
            params = monte_carlo_truth.draw_temperature_coefficients(params, spec.settings, rng, reference=reference)
            drawn += monte_carlo_truth.COEFFICIENTS
        return monte_carlo_truth.RunTruth(params, offset, logged, drawn)
    if "damping_mismatch_rate_cos" in carried:
        params, ramp = monte_carlo_truth.draw_rates(params, spec.settings, rng, duration=spec.duration)
        return monte_carlo_truth.RunTruth(params, offset, ramp, drawn + monte_carlo_truth.RATES)
    return monte_carlo_truth.RunTruth(params, offset, None, drawn)


def run_once(spec: consistency.MonteCarloSpec, seed: np.random.SeedSequence) -> consistency.RunStatistics:
    """Simulate one seeded run on the spec's model, filter it, return its NEES and NIS at the epochs.

    Parameters
    ----------
    spec : MonteCarloSpec or cvgnav.consistency.MonteCarloSpec
        The experiment (a spec without ``model`` runs the averaged model).
    seed : numpy.random.SeedSequence
        The run's seed (all its randomness).

    Returns
    -------
    cvgnav.consistency.RunStatistics

    Notes
    -----
    The truth drawn (:func:`cvgnav.consistency.draw_truth`), the run
    simulated (with ``spec.efforts``: the efforts and stationary rows logged,
    the knobs left at None following them), the filter assembled from the log
    alone and run over it (no reference at all: the angle error's prior
    ``cvgnav.ekf.NO_REFERENCE_ANGLE_SIGMA`` and no table offset), then
    NEES_k = (x_k - x_hat_k)^T P_k^-1 (x_k - x_hat_k) and NIS_k = y_k^2 / S_k at
    every ``epoch_stride``-th sample, with the NEES the linear filter expects
    there for the states whose truth was not drawn from its prior
    (:func:`cvgnav.monte_carlo_truth.expected_nees`; n when every state is drawn).
    """
    from cvgnav import ekf  # the filter builds on the consistency module
    from cvgnav.simulate import simulate

    rng = np.random.default_rng(seed)
    drawn = draw_run_truth(spec, rng)
    params, offset, truth_temperature = drawn.params, drawn.offset, drawn.temperature
    efforts, logged = bool(getattr(spec, "efforts", False)), getattr(spec, "temperature", None)
    optional = {"efforts": True} if efforts else {}
    if truth_temperature is not None:
        optional["temperature"] = truth_temperature
    result = simulate(
        params, spec.profile, duration=spec.duration, sample_rate=spec.sample_rate, reference=spec.reference,
        rng=rng, model=getattr(spec, "model", "averaged"), **optional,
    )  # fmt: skip
    settings, extra = spec.settings, {}
    if efforts:
        extra = {
            "amplitude_effort": result.efforts[:, 0],
            "quadrature_effort": result.efforts[:, 1],
            "stationary": result.stationary.astype(float),
        }
    if logged is not None:
        extra["temperature"] = result.temperature  # an unlogged ramp (the drawn rates) stays out of the filter
    if extra:
        settings = ekf.resolve_measurements(settings, extra)
    setup = ekf.assemble_filter(
        bryan_factor=params.bryan_factor,
        theta_origin=float(result.measured_pattern_angle[0]),
        settings=settings,
        gyro_angle=result.gyro_angle,
        time=result.time,
        efforts=(extra["amplitude_effort"], extra["quadrature_effort"]) if efforts else None,
    )
    if not np.any(np.isfinite(result.table_angle)):
        # no reference at all: the angle is relative to the first sample, as cvgnav.ekf.correct takes it
        offset = 0.0
        x0, P0 = setup.model.prior()
        ia = setup.model.index("angle_error")
        P0[ia, ia] = ekf.NO_REFERENCE_ANGLE_SIGMA**2
        setup = replace(setup, state=ekf.initial_state(setup.model, x0, P0))
    run = ekf.run_filter(
        setup.model,
        time=result.time,
        gyro_angle=result.gyro_angle,
        pattern_angle=result.measured_pattern_angle,
        table_angle=result.table_angle + offset,
        state=setup.state,
        keep_full=True,
        **extra,
    )
    truth = consistency.true_states(result, setup.model, table_offset=offset)
    idx = np.arange(0, result.time.size, spec.epoch_stride)
    eps = consistency.nees(truth[idx] - run.x[idx], run.P[idx])
    fixed = np.array([name not in drawn.drawn for name in setup.model.state_names])
    expected = monte_carlo_truth.expected_nees(run.P[idx], setup.state.P, truth[0] - setup.state.x, fixed)
    nu = consistency.nis(run.innovation[idx], run.innovation_variance[idx])
    est = damping_mismatch_estimate(run.final_state.x, run.final_state.P, setup.model.state_names)
    true_mismatch, true_theta = params.damping_mismatch, params.theta_tau
    if params.has_temperature_dependence:  # the phasor moves: the truth of the final (c, s) (at T_0 with its states)
        c, s = (truth[-1, setup.model.index(name)] for name in ("damping_mismatch_cos", "damping_mismatch_sin"))
        true_mismatch, true_theta = math.hypot(c, s), 0.5 * math.atan2(s, c)
    dth = (est["theta_tau"] - true_theta + 0.5 * math.pi) % math.pi - 0.5 * math.pi
    return consistency.RunStatistics(
        time=result.time[idx],
        nees=eps,
        nis=nu,
        damping_mismatch_error=(est["damping_mismatch"] - true_mismatch) / est["damping_mismatch_sigma"],
        theta_tau_error=dth / est["theta_tau_sigma"],
        dim=len(setup.model.states),
        expected_nees=expected,
    )


def _run_star(args: tuple) -> consistency.RunStatistics:
    return run_once(*args)


def run_monte_carlo(
    spec: consistency.MonteCarloSpec,
    *,
    runs: int = 50,
    seed: int = 0,
    executor: Executor | None = None,
    progress: bool = True,
) -> consistency.MonteCarloResult:
    """Run ``runs`` seeded Monte Carlo runs of ``spec`` on its model, serially or over an Executor.

    Parameters
    ----------
    spec : MonteCarloSpec or cvgnav.consistency.MonteCarloSpec
        The experiment (without ``model``: the averaged model).
    runs : int
        M, >= 1.
    seed : int
        Root of ``numpy.random.SeedSequence(seed).spawn(runs)``; run i always gets child i.
    executor : concurrent.futures.Executor, optional
        Where the runs go (a process pool, a dask client's executor); the
        results are taken in run order, so they do not depend on it. None: this process.
    progress : bool
        A progress bar over the runs (on a terminal).

    Returns
    -------
    cvgnav.consistency.MonteCarloResult
        NEES and NIS per run and epoch, the normalised final errors.
    """
    if isinstance(runs, bool) or not isinstance(runs, int | np.integer) or runs < 1:
        raise InputError(f"runs must be an integer >= 1, got {runs!r}")
    children = np.random.SeedSequence(seed).spawn(int(runs))
    jobs = [(spec, child) for child in children]
    results = map(_run_star, jobs) if executor is None else executor.map(_run_star, jobs)
    if progress:
        from tqdm import tqdm

        # executor.map yields in run order, so the bar never reorders the results
        results = tqdm(results, total=runs, unit="run", desc="Monte Carlo", leave=False, disable=None)
    stats = list(results)
    if len({s.dim for s in stats}) > 1:
        raise InputError("the runs' filters carry different states (a still row in some runs only): no common NEES")
    return consistency.MonteCarloResult(
        time=stats[0].time,
        nees=np.vstack([s.nees for s in stats]),
        nis=np.vstack([s.nis for s in stats]),
        damping_mismatch_error=np.array([s.damping_mismatch_error for s in stats]),
        theta_tau_error=np.array([s.theta_tau_error for s in stats]),
        dim=stats[0].dim,
        seed=seed,
        expected_nees=np.vstack([s.expected_nees for s in stats]),
    )
