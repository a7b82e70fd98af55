"""``cvgnav demo``: the thesis's gyro on a turntable, simulated and corrected three ways.

1. The thesis's experiment: the seed gyro at a constant 180 deg/s for 60 s at
   500 Hz with reference throughout. The thesis's batch method (figures 3.2
   to 3.7 and its figure of merit), the physics least squares and the EKF
   are compared on it.
2. A varying rate (sine, 120 +- 90 deg/s) with reference only in the first
   20 s: the thesis's time-domain sinusoid no longer describes the error;
   the filter, whose model lives in the pattern angle, keeps correcting
   after the reference ends.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from cvgnav.errors import InputError
from cvgnav.logio import read_log, write_log
from cvgnav.params import SEED_GYRO
from cvgnav.profiles import ConstantRate, ReferenceSegments, SineRate
from cvgnav.simulate import simulate
from cvgnav.units import DEG


def fresh_folder(base: Path) -> Path:
    """``base`` if it does not exist yet, else ``base-2``, ``base-3``, ...: never reuse a folder.

    Parameters
    ----------
    base : Path
        The preferred folder name.

    Returns
    -------
    Path
        A path that does not exist yet.
    """
    candidate, n = base, 1
    while candidate.exists():
        n += 1
        candidate = base.with_name(f"{base.name}-{n}")
    return candidate


def _error_figure(result, path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    params = result.params
    rate = float(result.rate[0])
    amp = params.error_amplitude(rate)
    th = result.pattern_angle
    closed = -amp * (np.cos(2 * (th - params.theta_tau)) - np.cos(2 * (th[0] - params.theta_tau)))
    fig, ax = plt.subplots(figsize=(9, 4))
    ax.plot(result.time, result.indicated_error / DEG, lw=0.4, color="0.6", label="indicated - true (with noise)")
    ax.plot(
        result.time,
        closed / DEG,
        lw=1.2,
        color="C3",
        label=r"closed form $-\Delta(1/\tau)/(4k^2\Omega)\,[\cos 2(\theta-\theta_\tau)-\cos 2(\theta_0-\theta_\tau)]$",
    )
    ax.set_xlim(0, 15)
    ax.set_xlabel("time (s)")
    ax.set_ylabel("case-angle error (deg)")
    ax.set_title(
        f"Periodic bias of the seed gyro at {rate / DEG:g} deg/s (amplitude {amp / DEG:.3f} deg at 2k$\\Omega$)"
    )
    ax.legend(loc="upper right", fontsize=8)
    ax.grid(alpha=0.3)
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)


def run_demo(out_dir: Path | None = None, seed: int = 0) -> Path:
    """Run the demo: simulate the thesis's experiment and a varying-rate run, correct both three ways.

    Parameters
    ----------
    out_dir : Path, optional
        An empty or new folder; default a fresh ``cvgnav-demo`` folder.
    seed : int
        Random seed of both runs.

    Returns
    -------
    Path
        The folder written.
    """
    from cvgnav.compare import compare_log, compare_results
    from cvgnav.plots import thesis_figures
    from cvgnav.workflow import run_methods

    if out_dir is None:
        out_dir = fresh_folder(Path("cvgnav-demo"))
    elif out_dir.exists() and not out_dir.is_dir():
        raise InputError(f"{out_dir}: exists and is not a folder; choose another --out-dir")
    elif out_dir.exists() and any(out_dir.iterdir()):
        raise InputError(f"{out_dir}: folder exists and is not empty; choose another --out-dir")
    out_dir.mkdir(parents=True, exist_ok=True)
    params = SEED_GYRO
    print(
        f"seed gyro: f_r = {params.resonant_frequency:g} Hz, Q = {params.quality_factor:g}, "
        f"dQ = {params.quality_factor_mismatch:g}, k = {params.bryan_factor:.4f}, "
        f"Delta(1/tau) = {params.damping_mismatch:.5f} 1/s, lock-in {params.lock_in_rate / DEG:.2f} deg/s, "
        f"readout noise {params.readout_noise / DEG:.3f} deg"
    )

    # 1. the thesis's experiment
    thesis_run = simulate(
        params, ConstantRate(180 * DEG), duration=60.0, sample_rate=500.0, rng=np.random.default_rng(seed), seed=seed
    )
    write_log(thesis_run, out_dir / "thesis_run.csv")
    _error_figure(thesis_run, out_dir / "periodic_error.png")
    log = read_log(out_dir / "thesis_run.csv")
    results = run_methods(log)
    thesis = results["batch"]
    figures = out_dir / "thesis_figures"
    figures.mkdir()
    thesis_figures(thesis, figures)
    comparison = compare_results(log, results)
    print("\n1. The thesis's experiment: constant 180 deg/s, 60 s at 500 Hz, reference throughout")
    print(
        f"   thesis figure of merit std(err)/std(err1) = {thesis.summary()['figure_of_merit']:.3f} "
        "(the thesis reports 3.79)"
    )
    print("   " + comparison.format_table().replace("\n", "\n   "))
    comparison.plot(out_dir / "compare_thesis_run.png")

    # 2. a varying rate, reference only at the start
    varying = simulate(
        params,
        SineRate(120 * DEG, 90 * DEG, 8.0),
        duration=60.0,
        sample_rate=500.0,
        reference=ReferenceSegments(((0.0, 20.0),)),
        rng=np.random.default_rng(seed + 1),
        seed=seed + 1,
    )
    write_log(varying, out_dir / "varying_run.csv")
    comparison = compare_log(read_log(out_dir / "varying_run.csv"))
    print("\n2. A varying rate: sine 120 +- 90 deg/s, reference only for the first 20 s")
    print("   " + comparison.format_table().replace("\n", "\n   "))
    comparison.plot(out_dir / "compare_varying_run.png")

    print(f"\nwrote the logs, the thesis's figures 3.2-3.7 and the comparison plots to {out_dir}/")
    return out_dir
