"""A vehicle heading filter with the gyro's bias states (cvgnav.nav_block), against one fed corrected angles.

The vehicle turns, drives straight and stops; its yaw gyro is the seed
whole-angle CVG (simulated with cvgnav.simulate: the case angle is the
heading change). GNSS heading fixes come every ``--fix-interval`` seconds
with their own sigma, and the vehicle knows when it is stopped (a zero-rate
update: heading constant, value unknown). Two heading filters, both filterpy
and both with the same vehicle model (heading psi and yaw rate omega, white
yaw acceleration of PSD ``--accel-psd``, zero-rate updates while stopped):

(a) ``block``: state [psi, omega] + the gyro block (cvgnav.nav_block.GyroBlock):
    the indicated angle is a measurement of psi + the gyro's error
    (R = sigma_r^2, white); the fixes measure psi;
(b) ``corrected``: cvgnav's own filter corrects the gyro with the fixes as its
    reference (table noise = the fixes' sigma), and the heading filter takes
    the corrected angle as a heading measurement with its marginal sigma,
    sample by sample; the fixes are not fed again (cvgnav has used them).

(c) ``cvgnav alone``, the corrected angle and its sigma taken as the heading,
is shown as the honest per-sample reference.

    .venv/bin/python experiments/heading_filter.py --out out/heading

prints the table (heading RMS error, fraction inside 1 sigma, the average
NEES over seeds and the fraction of epochs inside its two-sided 95 % chi^2
band) and writes ``heading_filter.png`` and ``heading_filter.csv``.
"""

from __future__ import annotations

import argparse
import math
import time as clock
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pandas as pd
from filterpy.kalman import ExtendedKalmanFilter
from scipy import stats

from cvgnav.consistency import true_states
from cvgnav.ekf_model import EkfModel, EkfSettings
from cvgnav.ekf_run import initial_state, run_filter
from cvgnav.nav_block import GyroBlock, block_diag
from cvgnav.params import SEED_GYRO
from cvgnav.profiles import ReferenceSegments, TabulatedProfile
from cvgnav.simulate import simulate
from cvgnav.units import DEG, DEG_PER_H

ZERO_RATE_SIGMA = 1e-5
"""1 sigma of a zero-rate update, rad/s (the vehicle is stopped: omega = 0, exactly in the truth)."""
METHODS = ("block", "corrected", "cvgnav alone")
PARAMETERS = ("damping_mismatch_cos", "damping_mismatch_sin", "drift")
"""The gyro's states a turntable calibration gives before the drive."""


@dataclass(frozen=True)
class Scenario:
    """One simulated drive (SI)."""

    time: np.ndarray
    gyro_angle: np.ndarray
    pattern_angle: np.ndarray
    heading: np.ndarray  # true heading psi
    fix: np.ndarray  # GNSS heading, NaN between fixes
    fix_sigma: float
    stationary: np.ndarray  # bool: stopped (this sample and the step into it)
    parameters: np.ndarray  # the gyro's true (c, s, D), 1/s and rad/s


def drive_profile(rng: np.random.Generator, duration: float) -> tuple[TabulatedProfile, list[tuple[float, float]]]:
    """A yaw-rate table of turns, straights and stops, and the stops' intervals (s)."""
    times, rates, stops = [0.0], [0.0], []
    t = 4.0
    stops.append((0.0, t))  # at rest at the start
    times.append(t), rates.append(0.0)
    while t < duration:
        kind = rng.choice(["turn", "turn", "straight", "stop"])
        if kind == "turn":
            rate = rng.choice([-1, 1]) * rng.uniform(8.0, 40.0) * DEG
            ramp, hold = rng.uniform(1.0, 3.0), rng.uniform(3.0, 15.0)
            times += [t + ramp, t + ramp + hold, t + 2 * ramp + hold]
            rates += [rate, rate, 0.0]
            t += 2 * ramp + hold
        else:
            length = rng.uniform(3.0, 10.0)
            if kind == "stop":
                stops.append((t, t + length))
            t += length
            times.append(t), rates.append(0.0)
    return TabulatedProfile(np.array(times), np.array(rates), "rate", "drive"), stops


def make_scenario(seed: int, *, duration: float, sample_rate: float, fix_interval: float, fix_sigma: float) -> Scenario:
    """Simulate one drive: the gyro, the true heading, the fixes and the stops."""
    rng = np.random.default_rng(seed)
    profile, stops = drive_profile(rng, duration)
    sim = simulate(
        SEED_GYRO,
        profile,
        duration=duration,
        sample_rate=sample_rate,
        reference=ReferenceSegments(()),
        rng=rng,
        theta0=rng.uniform(0.0, math.pi),
    )
    t = sim.time
    heading = rng.uniform(-math.pi, math.pi) + sim.case_angle
    fix = np.full(t.size, np.nan)
    at = np.unique(np.searchsorted(t, np.arange(0.0, t[-1] + 1e-9, fix_interval)))
    fix[at] = heading[at] + rng.normal(0.0, fix_sigma, at.size)
    stationary = np.zeros(t.size, bool)
    for a, b in stops:
        stationary |= (t >= a) & (t <= b)
    model = gyro_model(fix_sigma)
    truth = true_states(sim, model)[0, [model.index(name) for name in PARAMETERS]]
    return Scenario(t, sim.gyro_angle, sim.measured_pattern_angle, heading, fix, fix_sigma, stationary, truth)


def calibration_prior(
    sc: Scenario, model: EkfModel, *, sigma_cs: float, sigma_drift: float, rng: np.random.Generator
) -> tuple[np.ndarray, np.ndarray]:
    """A turntable calibration of (c, s, D) before the drive: truth plus an error drawn from its covariance.

    The angle error keeps the model's diffuse prior (the heading is unknown until the first fix); with
    ``sigma_cs`` = 0 the whole prior is the model's (no calibration).
    """
    x0, P0 = model.prior()
    if sigma_cs > 0:
        at = [model.index(name) for name in PARAMETERS]
        sig = np.array([sigma_cs, sigma_cs, sigma_drift])
        x0[at] = sc.parameters + rng.normal(0.0, sig)
        P0[np.ix_(at, at)] = np.diag(sig**2)
    return x0, P0


def gyro_model(fix_sigma: float, *, stops: bool = False) -> EkfModel:
    """The filter's model of the gyro: the seed gyro's k and readout noise, the fixes' sigma as table noise.

    ``stops``: cvgnav's own stationary updates (state ``held_angle``); the block leaves the stops to the
    heading filter.
    """
    return EkfModel.from_settings(
        EkfSettings(table_noise_deg=fix_sigma / DEG, stationary_updates=stops),
        bryan_factor=SEED_GYRO.bryan_factor,
        readout_noise=SEED_GYRO.readout_noise,
    )


def vehicle_step(dt: float, accel_psd: float, stopped: bool) -> tuple[np.ndarray, np.ndarray]:
    """F and Q of [psi, omega] over dt: white yaw acceleration; none while stopped (psi constant)."""
    F = np.array([[1.0, 0.0 if stopped else dt], [0.0, 1.0]])
    if stopped:
        return F, np.zeros((2, 2))
    return F, accel_psd * np.array([[dt**3 / 3, dt**2 / 2], [dt**2 / 2, dt]])


def _scalar_update(kf: ExtendedKalmanFilter, z: float, H: np.ndarray, R: float, h: float) -> None:
    """The update of filterpy's EKF with a fixed row H and value h(x) (x a column)."""
    kf.update(np.array([z]), lambda x: H, lambda x: np.full((1, 1), h), R=np.array([[R]]))


def block_heading_filter(
    sc: Scenario, model: EkfModel, prior: tuple[np.ndarray, np.ndarray], accel_psd: float
) -> tuple[np.ndarray, np.ndarray]:
    """(a): state [psi, omega] + the gyro block (prior x0, P0); returns psi_hat and its variance per sample."""
    gyro = GyroBlock(model, offset=2)
    n = 2 + gyro.dim
    kf = ExtendedKalmanFilter(dim_x=n, dim_z=1)
    kf.x = np.vstack([np.zeros((2, 1)), gyro.x0(prior[0])])
    kf.P = block_diag(np.diag([math.pi**2, 1.0]), gyro.P0(prior[1]))
    R_gyro = gyro.R(0.0)[0, 0]  # the indicated angle alone: sigma_r^2
    psi_row, omega_row = np.eye(1, n, 0), np.eye(1, n, 1)
    t, theta = sc.time, sc.pattern_angle
    est, var = np.empty(t.size), np.empty(t.size)
    for i in range(t.size):
        if i:
            dt = t[i] - t[i - 1]
            Fv, Qv = vehicle_step(dt, accel_psd, sc.stationary[i] and sc.stationary[i - 1])
            _, Fb, Qb = gyro.linearize(kf.x, dt, theta[i - 1], theta[i])
            kf.F, kf.Q = block_diag(Fv, Fb), block_diag(Qv, Qb)
            kf.predict()  # the default block is linear: x = F x is the process
        psi = float(kf.x[0, 0])
        # alpha_g = psi + h_b(x_b; theta, psi) + v_r
        H = gyro.H(kf.x, theta[i], psi) + (1.0 + gyro.dh_dreference(kf.x)) * psi_row
        _scalar_update(kf, sc.gyro_angle[i], H, R_gyro, psi + gyro.h(kf.x, theta[i], psi))
        if np.isfinite(sc.fix[i]):
            _scalar_update(kf, sc.fix[i], psi_row, sc.fix_sigma**2, float(kf.x[0, 0]))
        if sc.stationary[i]:
            _scalar_update(kf, 0.0, omega_row, ZERO_RATE_SIGMA**2, float(kf.x[1, 0]))
        est[i], var[i] = kf.x[0, 0], kf.P[0, 0]
    return est, var


def cvgnav_corrected(
    sc: Scenario, model: EkfModel, prior: tuple[np.ndarray, np.ndarray]
) -> tuple[np.ndarray, np.ndarray]:
    """The cvgnav filter with the fixes as its table reference: the corrected angle and its variance.

    With a model that has the held angle (:func:`gyro_model` with ``stops``) the stops are its stationary rows.
    """
    stops = sc.stationary.astype(float) if model.index("held_angle") >= 0 else None
    run = run_filter(
        model,
        time=sc.time,
        gyro_angle=sc.gyro_angle,
        pattern_angle=sc.pattern_angle,
        table_angle=sc.fix,
        state=initial_state(model, *prior),
        stationary=stops,
    )
    return run.corrected_angle, run.corrected_angle_variance


def corrected_heading_filter(
    sc: Scenario, corrected: np.ndarray, variance: np.ndarray, accel_psd: float
) -> tuple[np.ndarray, np.ndarray]:
    """(b): state [psi, omega]; the corrected angle measures psi with its marginal variance, every sample."""
    kf = ExtendedKalmanFilter(dim_x=2, dim_z=1)
    kf.x = np.zeros((2, 1))
    kf.P = np.diag([math.pi**2, 1.0])
    psi_row, omega_row = np.eye(1, 2, 0), np.eye(1, 2, 1)
    t = sc.time
    est, var = np.empty(t.size), np.empty(t.size)
    for i in range(t.size):
        if i:
            kf.F, kf.Q = vehicle_step(t[i] - t[i - 1], accel_psd, sc.stationary[i] and sc.stationary[i - 1])
            kf.predict()
        _scalar_update(kf, corrected[i], psi_row, variance[i], float(kf.x[0, 0]))
        if sc.stationary[i]:
            _scalar_update(kf, 0.0, omega_row, ZERO_RATE_SIGMA**2, float(kf.x[1, 0]))
        est[i], var[i] = kf.x[0, 0], kf.P[0, 0]
    return est, var


def run_seed(seed: int, args: argparse.Namespace) -> tuple[Scenario, dict[str, tuple[np.ndarray, np.ndarray]]]:
    """Every method on one seeded drive: {method: (heading error, variance)}."""
    sc = make_scenario(
        seed,
        duration=args.duration,
        sample_rate=args.sample_rate,
        fix_interval=args.fix_interval,
        fix_sigma=args.fix_sigma_deg * DEG,
    )
    model, cvgnav = gyro_model(sc.fix_sigma), gyro_model(sc.fix_sigma, stops=not args.cvgnav_without_stops)
    priors = []
    for m in (model, cvgnav):  # the same calibration for both
        calibration = dict(sigma_cs=args.calibration_sigma_per_s, sigma_drift=args.calibration_drift_sigma_deg_h)
        calibration["sigma_drift"] *= DEG_PER_H
        priors.append(calibration_prior(sc, m, **calibration, rng=np.random.default_rng([seed, 1])))
    corrected, cvar = cvgnav_corrected(sc, cvgnav, priors[1])
    out = {
        "block": block_heading_filter(sc, model, priors[0], args.accel_psd),
        "corrected": corrected_heading_filter(sc, corrected, cvar, args.accel_psd),
        "cvgnav alone": (corrected, cvar),
    }
    return sc, {name: (est - sc.heading, v) for name, (est, v) in out.items()}


def nees_band(runs: int, dof: int = 1, probability: float = 0.95) -> tuple[float, float]:
    """Two-sided band of the average NEES over ``runs`` independent runs (chi^2 of runs * dof, / runs)."""
    lo, hi = stats.chi2.ppf([(1 - probability) / 2, (1 + probability) / 2], runs * dof)
    return lo / runs, hi / runs


def summarize(errors: dict[str, np.ndarray], variances: dict[str, np.ndarray], epochs: np.ndarray) -> pd.DataFrame:
    """Per method: heading RMS (deg), inside 1 sigma, average NEES and the fraction of epochs inside its band.

    ``errors`` and ``variances``: (seeds, samples) per method; ``epochs``: the samples evaluated.
    """
    runs = next(iter(errors.values())).shape[0]
    lo, hi = nees_band(runs)
    rows = []
    for name in errors:
        e, v = errors[name][:, epochs], variances[name][:, epochs]
        nees = np.mean(e**2 / v, axis=0)
        rows.append(
            {
                "method": name,
                "heading_rms_deg": float(np.sqrt(np.mean(e**2)) / DEG),
                "mean_sigma_deg": float(np.sqrt(np.mean(v)) / DEG),
                "inside_1sigma": float(np.mean(np.abs(e) <= np.sqrt(v))),
                "mean_nees": float(np.mean(nees)),
                "epochs_in_band": float(np.mean((nees >= lo) & (nees <= hi))),
            }
        )
    return pd.DataFrame(rows).set_index("method")


def draw(sc: Scenario, one: dict, errors: dict, variances: dict, epochs: np.ndarray):
    """Top: one seed's heading error with its 1 sigma; bottom: the average NEES over the seeds and its band."""
    import matplotlib.pyplot as plt

    runs = next(iter(errors.values())).shape[0]
    lo, hi = nees_band(runs)
    fig, (ax, bx) = plt.subplots(2, 1, figsize=(10, 7.5), sharex=True)
    colors = {"block": "C0", "corrected": "C3", "cvgnav alone": "0.5"}
    for name in reversed(METHODS):  # the block's on top
        e, v = one[name]
        thin = name == "cvgnav alone"  # carries each sample's readout noise: drawn under the others
        ax.plot(
            sc.time,
            e / DEG,
            color=colors[name],
            lw=0.5 if thin else 1.1,
            alpha=0.6 if thin else 1.0,
            label=f"{name}: error",
        )
        ax.fill_between(sc.time, -np.sqrt(v) / DEG, np.sqrt(v) / DEG, color=colors[name], alpha=0.18, lw=0)
    for a, b in _runs(sc.stationary):
        ax.axvspan(sc.time[a], sc.time[b], color="g", alpha=0.08, lw=0)
    fixes = np.isfinite(sc.fix)
    ax.plot(sc.time[fixes], (sc.fix - sc.heading)[fixes] / DEG, "k+", ms=8, label="GNSS fix error")
    ax.set_ylabel("heading error (deg)")
    ax.set_ylim(-1.5, 1.5)
    ax.set_title("one drive: heading error and its 1-sigma band (green: stopped)")
    ax.legend(loc="upper right", fontsize=8, ncol=2)
    ax.grid(alpha=0.3)
    t = sc.time[epochs]
    for name in errors:
        nees = np.mean(errors[name][:, epochs] ** 2 / variances[name][:, epochs], axis=0)
        bx.semilogy(t, nees, color=colors[name], lw=0.9, label=name)
    bx.axhspan(lo, hi, color="k", alpha=0.12, lw=0, label=f"95 % band of {runs} runs")
    bx.axhline(1.0, color="k", lw=0.6)
    bx.set_xlabel("time (s)")
    bx.set_ylabel("average heading NEES")
    bx.set_title(f"NEES of the heading over {runs} seeds")
    bx.legend(loc="upper right", fontsize=8)
    bx.grid(alpha=0.3, which="both")
    fig.tight_layout()
    return fig


def _runs(mask: np.ndarray) -> list[tuple[int, int]]:
    """(first, last) index of each run of True."""
    edges = np.flatnonzero(np.diff(np.concatenate([[0], mask.astype(int), [0]])))
    return [(a, b - 1) for a, b in zip(edges[::2], edges[1::2], strict=True)]


def study(args: argparse.Namespace) -> tuple[pd.DataFrame, Scenario, dict, dict, dict, np.ndarray]:
    """Run every seed; the summary table and what the figure needs."""
    errors = {name: [] for name in METHODS}
    variances = {name: [] for name in METHODS}
    first = None
    for k in range(args.seeds):
        sc, out = run_seed(args.seed + k, args)
        if first is None:
            first = (sc, out)
        for name, (e, v) in out.items():
            errors[name].append(e)
            variances[name].append(v)
    errors = {k: np.array(v) for k, v in errors.items()}
    variances = {k: np.array(v) for k, v in variances.items()}
    sc = first[0]
    step = max(1, int(round(args.sample_rate * args.epoch_spacing)))
    epochs = np.arange(int(round(args.sample_rate)), sc.time.size, step)  # after the first second
    return summarize(errors, variances, epochs), sc, first[1], errors, variances, epochs


def parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--seeds", type=int, default=50, help="drives (seeds), >= 50 for the NEES test")
    p.add_argument("--seed", type=int, default=1, help="first seed")
    p.add_argument("--duration", type=float, default=300.0, help="s")
    p.add_argument("--sample-rate", type=float, default=50.0, help="Hz")
    p.add_argument("--fix-interval", type=float, default=30.0, help="s between GNSS heading fixes")
    p.add_argument("--fix-sigma-deg", type=float, default=0.3, help="1 sigma of a fix, deg")
    p.add_argument("--accel-psd", type=float, default=0.1, help="PSD of the yaw acceleration, rad^2/s^3")
    p.add_argument(
        "--calibration-sigma-per-s",
        type=float,
        default=5e-4,
        help="1 sigma of the turntable calibration of (c, s) before the drive, 1/s; 0: no calibration",
    )
    p.add_argument("--calibration-drift-sigma-deg-h", type=float, default=5.0, help="its drift's 1 sigma, deg/h")
    p.add_argument("--cvgnav-without-stops", action="store_true", help="cvgnav's own filter does not see the stops")
    p.add_argument("--epoch-spacing", type=float, default=0.5, help="s between evaluated epochs")
    p.add_argument("--out", type=Path, default=Path("out/heading"))
    return p


def main(argv: list[str] | None = None) -> int:
    args = parser().parse_args(argv)
    args.out.mkdir(parents=True, exist_ok=True)
    start = clock.perf_counter()
    table, sc, one, errors, variances, epochs = study(args)
    import matplotlib

    matplotlib.use("Agg")
    draw(sc, one, errors, variances, epochs).savefig(args.out / "heading_filter.png", dpi=110)
    table.to_csv(args.out / "heading_filter.csv")
    lo, hi = nees_band(args.seeds)
    print(f"{args.seeds} drives of {args.duration:g} s at {args.sample_rate:g} Hz, fixes every {args.fix_interval:g} s")
    print(f"(sigma {args.fix_sigma_deg:g} deg), NEES band [{lo:.3f}, {hi:.3f}]; {clock.perf_counter() - start:.0f} s")
    with pd.option_context("display.float_format", "{:.4f}".format, "display.width", 160, "display.max_columns", 10):
        print(table)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
