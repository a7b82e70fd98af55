"""Mass-point trajectories of the two-dimensional pendulum: the thesis's Figs. 2.7 to 2.11.

The fast model (``cvgnav.fast``), free resonator (no control forces), on a
turning table, with a visualisation gyro: the carrier is slowed to 20 Hz
(Q = 200, tau = 3.2 s) so that the pattern turns visibly within 40 cycles;
the physics is the seed gyro's equations unchanged. Cases (thesis 2.4):

* 2.7  ideal resonator: q = 0, Delta Q = 0 (a line that turns at -k Omega);
* 2.8  small quadrature: q/a = 0.05 (a thin ellipse);
* 2.9  large damping mismatch: Delta Q = 50 % of Q (the turning line's
  amplitude and turning speed vary with its angle);
* 2.10 large quadrature: q/a = 0.5;
* 2.11 both moderate: q/a = 0.2, Delta Q = 25 % of Q.

Usage::

    .venv/bin/python experiments/trajectories.py [--out out/trajectories]
"""

from __future__ import annotations

import argparse
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt
import numpy as np

from cvgnav import fast
from cvgnav.averaged import ControlLoops
from cvgnav.params import GyroParameters
from cvgnav.profiles import ConstantRate
from cvgnav.units import DEG

F_R, QF, CYCLES, STEPS = 20.0, 200.0, 16, 64
CASES = {
    "fig2_7": ("Fig. 2.7: ideal, q = 0, $\\Delta Q$ = 0", 0.0, 0.0),
    "fig2_8": ("Fig. 2.8: small quadrature, q/a = 0.05", 0.05, 0.0),
    "fig2_9": ("Fig. 2.9: $\\Delta Q$ = 50 % of Q, q = 0", 0.0, 0.5 * QF),
    "fig2_10": ("Fig. 2.10: large quadrature, q/a = 0.5", 0.5, 0.0),
    "fig2_11": ("Fig. 2.11: q/a = 0.2, $\\Delta Q$ = 25 % of Q", 0.2, 0.25 * QF),
}


def trajectory(quadrature_ratio: float, q_mismatch: float, theta0: float = 0.0):
    gyro = GyroParameters(
        resonant_frequency=F_R,
        quality_factor=QF,
        quality_factor_mismatch=q_mismatch,
        frequency_mismatch=0.0,
        theta_tau=30 * DEG,
        readout_noise=0.0,
    )
    duration = CYCLES / F_R
    rate = (60 * DEG / duration) / gyro.bryan_factor  # the pattern turns by about 60 deg
    res = fast.run(
        gyro,
        ConstantRate(rate),
        np.array([0.0, duration]),
        controls=ControlLoops(amplitude="off", quadrature="off"),
        # the PLL only reads out here (no forces); its bandwidth must suit a 20 Hz carrier
        options=fast.FastOptions(steps_per_cycle=STEPS, pll_bandwidth=0.01 * F_R),
        theta0=theta0,
        quadrature_ratio=quadrature_ratio,
        record_steps=CYCLES * STEPS,
    )
    return res.trajectory, rate


def _axis(points: np.ndarray) -> float:
    """Direction of the major axis of one cycle's orbit, deg."""
    w, v = np.linalg.eigh(points.T @ points)
    major = v[:, np.argmax(w)]
    return float(np.degrees(np.arctan2(major[1], major[0])))


def _size(points: np.ndarray) -> float:
    """RMS radius of one cycle's orbit."""
    return float(np.sqrt(np.mean(np.sum(points**2, axis=1))))


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--out", default="out/trajectories", help="output directory")
    args = ap.parse_args()
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    fig_all, axes = plt.subplots(2, 3, figsize=(12, 8))
    ideal, _ = trajectory(0.0, 0.0)
    ideal_last = ideal[(CYCLES - 1) * STEPS : CYCLES * STEPS]
    for ax_all, (name, (title, qr, dq)) in zip(axes.flat, CASES.items(), strict=False):
        traj, rate = trajectory(qr, dq)
        fig, ax = plt.subplots(figsize=(5, 5))
        last = traj[(CYCLES - 1) * STEPS : CYCLES * STEPS]
        lag = (_axis(last[:, 1:3]) - _axis(ideal_last[:, 1:3]) + 90.0) % 180.0 - 90.0
        for a in (ax, ax_all):
            colours = plt.cm.viridis(np.linspace(0, 1, CYCLES))
            for c in range(CYCLES):
                seg = traj[max(c * STEPS - 1, 0) : (c + 1) * STEPS]
                a.plot(seg[:, 1], seg[:, 2], color=colours[c], lw=0.9)
            if dq > 0:
                # the damping mismatch is a small effect at a visible scale: show the ideal
                # resonator's last cycle beside this one, and by how much the pattern differs
                a.plot(ideal_last[:, 1], ideal_last[:, 2], color="k", ls="--", lw=0.9)
                a.text(
                    -1.05,
                    -1.02,
                    f"dashed: ideal resonator, last cycle\npattern {lag:+.1f} deg from it, "
                    f"amplitude x{_size(last[:, 1:3]) / _size(ideal_last[:, 1:3]):.2f}",
                    fontsize=8,
                )
            a.set_aspect("equal")
            a.set_xlim(-1.1, 1.1)
            a.set_ylim(-1.1, 1.1)
            a.set_xlabel("x")
            a.set_ylabel("y")
            a.set_title(title, fontsize=9)
            a.grid(alpha=0.3)
        fig.tight_layout()
        fig.savefig(out / f"{name}.png", dpi=110)
        plt.close(fig)
        print(
            f"{name}: q/a = {qr:g}, Delta Q/Q = {dq / QF:g}, table rate {rate / DEG:.1f} deg/s, "
            f"{CYCLES} cycles at {F_R:g} Hz -> {out / (name + '.png')}"
        )
    axes.flat[-1].axis("off")
    axes.flat[-1].text(
        0.0,
        0.5,
        f"free resonator, f = {F_R:g} Hz, Q = {QF:g},\n"
        f"k = 0.376, table turning so that the\npattern turns by about 60 deg in {CYCLES} cycles;\n"
        "colour: cycle number (dark first)",
        fontsize=10,
    )
    fig_all.tight_layout()
    fig_all.savefig(out / "trajectories.png", dpi=100)
    print(f"wrote {out / 'trajectories.png'}")


if __name__ == "__main__":
    main()
