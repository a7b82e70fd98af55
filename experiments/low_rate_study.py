"""Low rates near lock-in, jittered and gappy sampling: what ``model=auto`` chooses and what the EKF reaches.

    .venv/bin/python experiments/low_rate_study.py [--cases low,pickoff,jitter,gaps] [--seeds 1,2,3] [--quick]

Cases (seed gyro, averaged model, 500 Hz, readout noise 0.087 deg, reference throughout):

- ``low``: ideal resonator at constant 2.5, 3 and 4 deg/s for 120 s (the lock-in rate is
  Delta(1/tau)/(2k) = 1.06 deg/s): auto must keep the base model, consistent, at the floor;
- ``pickoff``: a pickoff gain asymmetry of 0.2 % at 20 deg on a varying low rate
  (sine 4 +- 2.5 deg/s, period 40 s, 120 s): auto must find the pickoff error;
- ``jitter``: ideal, sample times jittered by +-20 % of the step (uniform), constant 30 and
  180 deg/s and a sine 120 +- 60 deg/s, 60 s;
- ``gaps``: ideal, dropouts of 0.1-3 s every 3-10 s at the same rates, 60 s;
- ``jitter20``, ``gaps20``: the same with reference over 0-20 s only (the RMS over 5-60 s).

Printed per case: the model auto chose, ``consistent``, mean NIS, RMS(corrected - true)
after 5 s over the true readout noise, the fraction inside 1 sigma, Delta(1/tau) (true 0.01397 1/s)
and the pickoff asymmetry when estimated. Seeded: the same numbers on every run.
"""

from __future__ import annotations

import argparse

import numpy as np

from cvgnav import ekf
from cvgnav.logio import TurntableLog
from cvgnav.params import SEED_GYRO
from cvgnav.profiles import ConstantRate, ReferenceSegments, SineRate
from cvgnav.simulate import simulate
from cvgnav.units import DEG

OVERSAMPLE = 20
"""Jittered logs are simulated this many times faster, then thinned (a jitter step of 1/OVERSAMPLE of a step)."""


def _thin(frame, keep):
    return frame[keep].reset_index(drop=True)


def run_case(params, profile, *, duration, seed, sample_rate=500.0, jitter=0.0, gaps=False, reference=None):
    """Simulate one log (jittered or with dropouts when asked), correct it with the defaults and score it.

    Parameters
    ----------
    params : GyroParameters
        The simulated gyro.
    profile : Profile
        The table's rate profile.
    duration : float
        s.
    seed : int
        Seed of the simulation, the jitter and the dropouts.
    sample_rate : float
        Hz (before jitter or dropouts).
    jitter : float
        Uniform jitter of each sample time, as a fraction of the step (0.2: +-20 %).
    gaps : bool
        Drop 0.1-3 s of samples every 3-10 s.
    reference : ReferenceSegments, optional
        Where the table angle is logged (default throughout).

    Returns
    -------
    dict
        model, consistent, mean_nis, rms_over_floor, inside_1sigma, damping_mismatch_per_s, pickoff.
    """
    rng = np.random.default_rng(seed)
    # jitter: simulated OVERSAMPLE times faster, one sample kept near each jittered time (readout noise is white)
    over = OVERSAMPLE if jitter else 1
    res = simulate(params, profile, duration=duration, sample_rate=sample_rate * over, reference=reference, rng=rng)
    keep = np.zeros(res.time.size, bool)
    picks = np.arange(0, res.time.size, over)
    if jitter:
        picks[1:-1] += np.rint(jitter * over * rng.uniform(-1.0, 1.0, picks.size - 2)).astype(int)
    keep[picks[picks < res.time.size]] = True
    frame = res.to_frame()
    if gaps:
        t = 5.0 + rng.uniform(0.0, 5.0)
        while t < duration - 5.0:
            keep &= ~((res.time >= t) & (res.time < t + rng.uniform(0.1, 3.0)))
            t += rng.uniform(3.0, 10.0)
    corr = ekf.correct_log(TurntableLog(frame=_thin(frame, keep), params=res.params))
    s = corr.summary()
    late = res.time[keep] > 5.0
    err = (corr.corrected_angle - res.case_angle[keep])[late]
    sigma = corr.corrected_angle_sigma[late]
    return {
        "model": s["error_model_evidence"]["model"],
        "consistent": s["consistent"],
        "mean_nis": s["mean_nis"],
        "rms_over_floor": float(np.sqrt(np.mean(err**2)) / params.readout_noise),
        "inside_1sigma": float(np.mean(np.abs(err) < sigma)),
        "damping_mismatch_per_s": s.get("damping_mismatch_per_s"),
        "pickoff": s.get("pickoff_gain_asymmetry"),
    }


def cases(names, quick):
    """The (label, params, profile, keywords) of the cases asked for (module notes)."""
    out = []
    if "low" in names:
        for rate in (2.5, 3.0, 4.0):
            out.append((f"ideal constant {rate} deg/s", SEED_GYRO, ConstantRate(rate * DEG), {"duration": 120.0}))
    if "pickoff" in names:
        params = SEED_GYRO.replace(pickoff_gain_asymmetry=0.002, theta_pickoff=20 * DEG)
        out.append(("pickoff 0.2 % sine 4+-2.5 deg/s", params, SineRate(4 * DEG, 2.5 * DEG, 40.0), {"duration": 120.0}))
    first = {"reference": ReferenceSegments(((0.0, 20.0),))}
    kinds = (("jitter", {"jitter": 0.2}), ("gaps", {"gaps": True}), ("jitter20", {"jitter": 0.2, **first}))
    for kind, extra in (*kinds, ("gaps20", {"gaps": True, **first})):
        if kind in names:
            for label, profile in (
                ("constant 30", ConstantRate(30 * DEG)),
                ("constant 180", ConstantRate(180 * DEG)),
                ("sine 120+-60", SineRate(120 * DEG, 60 * DEG, 10.0)),
            ):
                out.append((f"{kind} {label} deg/s", SEED_GYRO, profile, {"duration": 60.0, **extra}))
    return out[:2] if quick else out


def main(argv=None):
    """Run the cases and print one line each."""
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--cases", default="low,pickoff,jitter,gaps,jitter20,gaps20")
    p.add_argument("--seeds", default="1,2,3")
    p.add_argument("--quick", action="store_true", help="the first two cases, one seed")
    a = p.parse_args(argv)
    seeds = [int(s) for s in a.seeds.split(",")][: 1 if a.quick else None]
    for label, params, profile, kw in cases(a.cases.split(","), a.quick):
        for seed in seeds:
            r = run_case(params, profile, seed=seed, **kw)
            pick = "" if r["pickoff"] is None else f" delta={r['pickoff']:.5f}"
            print(
                f"{label:34s} seed {seed}: {r['model']:28s} consistent={r['consistent']!s:5s} "
                f"NIS={r['mean_nis']:.4f} RMS/floor={r['rms_over_floor']:.4f} in1sigma={r['inside_1sigma']:.3f} "
                f"dtau={r['damping_mismatch_per_s']:.5f}{pick}",
                flush=True,
            )


if __name__ == "__main__":
    main()
