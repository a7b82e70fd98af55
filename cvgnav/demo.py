"""``cvgnav demo``: the thesis's gyro on a turntable, simulated and corrected.

Simulates the seed gyro at a constant 180 deg/s for 60 s at 500 Hz with
reference throughout (the thesis's experiment), writes the log, and shows
the periodic error against its closed form.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from cvgnav.errors import InputError
from cvgnav.logio import write_log
from cvgnav.params import DEG, SEED_GYRO
from cvgnav.profiles import ConstantRate
from cvgnav.simulate import simulate


def fresh_folder(base: Path) -> Path:
    """``base`` if it does not exist yet, else ``base-2``, ``base-3``, ...: never reuse a folder."""
    candidate, n = base, 1
    while candidate.exists():
        n += 1
        candidate = base.with_name(f"{base.name}-{n}")
    return candidate


def run_demo(out_dir: Path | None = None, seed: int = 0) -> Path:
    """Run the demo; returns the folder it wrote."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    if out_dir is None:
        out_dir = fresh_folder(Path("cvgnav-demo"))
    elif out_dir.exists() and any(out_dir.iterdir()):
        raise InputError(f"{out_dir}: folder exists and is not empty; choose another --out-dir")
    out_dir.mkdir(parents=True, exist_ok=True)
    params = SEED_GYRO
    rate = 180.0 * DEG
    result = simulate(params, ConstantRate(rate), duration=60.0, sample_rate=500.0,
                      rng=np.random.default_rng(seed), seed=seed)
    log_path = out_dir / "thesis_run.csv"
    write_log(result, log_path)
    print(f"simulated the thesis's gyro at 180 deg/s for 60 s at 500 Hz -> {log_path}")

    amp = params.error_amplitude(rate)
    th = result.pattern_angle
    closed = -amp * (np.cos(2 * (th - params.theta_tau)) - np.cos(2 * (th[0] - params.theta_tau)))
    fig, ax = plt.subplots(figsize=(9, 4))
    ax.plot(result.time, result.indicated_error / DEG, lw=0.4, color="0.6", label="indicated - true (with noise)")
    ax.plot(result.time, closed / DEG, lw=1.2, color="C3", label=r"closed form $-\Delta(1/\tau)/(4k^2\Omega)\,[\cos 2(\theta-\theta_\tau)-\cdot]$")
    ax.set_xlim(0, 15)
    ax.set_xlabel("time (s)")
    ax.set_ylabel("case-angle error (deg)")
    ax.set_title(f"Periodic bias of the seed gyro at 180 deg/s (amplitude {amp / DEG:.3f} deg at 2k$\\Omega$)")
    ax.legend(loc="upper right", fontsize=8)
    ax.grid(alpha=0.3)
    fig.tight_layout()
    fig_path = out_dir / "periodic_error.png"
    fig.savefig(fig_path, dpi=120)
    plt.close(fig)
    print(f"periodic error amplitude {amp / DEG:.3f} deg (closed form), readout noise "
          f"{params.readout_noise / DEG:.3f} deg -> {fig_path}")
    return out_dir
