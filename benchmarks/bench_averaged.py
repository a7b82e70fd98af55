"""Speed of the averaged simulator: simulated seconds per wall second.

Baseline in the same process: scipy's solve_ivp (RK45) on the same pattern
equation for a short run, so the printed ratio does not depend on how busy
the machine is.

With ``--stream SECONDS`` it instead writes a log of that length at 500 Hz
to Parquet through the streamed simulator (``cvgnav.simulate.simulate_to``)
in a child process, and prints its wall time, CPU time and peak memory
(``resource.getrusage`` of the child): issue 13 asks for 24 h (86400) in
at most 1 GB.

    .venv/bin/python benchmarks/bench_averaged.py
    .venv/bin/python benchmarks/bench_averaged.py --stream 86400 [--model fast] [--out DIR]
"""

from __future__ import annotations

import argparse
import resource
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np
from scipy.integrate import solve_ivp

from cvgnav.params import SEED_GYRO
from cvgnav.profiles import SineRate
from cvgnav.simulate import simulate
from cvgnav.units import DEG


def _timed(fn, repeat=3):
    best = np.inf
    for _ in range(repeat):
        t0 = time.perf_counter()
        fn()
        best = min(best, time.perf_counter() - t0)
    return best


_CHILD = """
import sys
import numpy as np
from cvgnav.params import SEED_GYRO
from cvgnav.simulate import SimulationSpec, simulate_to
spec = SimulationSpec(SEED_GYRO, duration=float(sys.argv[1]), sample_rate=500.0, model=sys.argv[3], seed=0)
simulate_to(sys.argv[2], spec, rng=np.random.default_rng(0))
"""


def stream(seconds: float, model: str, folder: Path) -> None:
    out = folder / "stream.parquet"
    t0 = time.perf_counter()
    subprocess.run([sys.executable, "-c", _CHILD, str(seconds), str(out), model], check=True)
    wall = time.perf_counter() - t0
    usage = resource.getrusage(resource.RUSAGE_CHILDREN)
    size = sum(f.stat().st_size for f in folder.iterdir()) / 1e6
    rows = int(round(seconds * 500.0)) + 1
    print(f"streamed {model} simulate_to, {seconds:g} s at 500 Hz ({rows / 1e6:.1f} M rows) to Parquet:")
    print(f"  wall {wall:.1f} s, CPU {usage.ru_utime + usage.ru_stime:.1f} s, peak RSS {usage.ru_maxrss / 1024:.0f} MB")
    print(f"  files {size:.0f} MB (log, truth, .sim.json)")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--stream", type=float, metavar="SECONDS", help="time a streamed run of this length instead")
    parser.add_argument("--model", choices=("averaged", "fast"), default="averaged")
    parser.add_argument("--out", type=Path, help="folder for the streamed log (default a temporary one)")
    args = parser.parse_args()
    if args.stream:
        if args.out:
            args.out.mkdir(parents=True, exist_ok=True)
            stream(args.stream, args.model, args.out)
        else:
            with tempfile.TemporaryDirectory() as folder:
                stream(args.stream, args.model, Path(folder))
        return
    p = SEED_GYRO
    profile = SineRate(180 * DEG, 90 * DEG, 10.0)
    simulate(p, profile, duration=1.0, rng=np.random.default_rng(0))  # compile / load cache

    hour = _timed(lambda: simulate(p, profile, duration=3600.0, sample_rate=500.0, rng=np.random.default_rng(0)))

    k, dm, tt = p.bryan_factor, p.damping_mismatch, p.theta_tau

    def rhs(t, y):
        return [-k * profile.rate(t) + 0.5 * dm * np.sin(2 * (y[0] - tt))]

    short = 60.0
    t_eval = np.arange(0, short, 1 / 500.0)
    ref = _timed(lambda: solve_ivp(rhs, (0, short), [0.0], t_eval=t_eval, rtol=1e-9, atol=1e-12), repeat=1)
    ours_short = _timed(lambda: simulate(p, profile, duration=short, sample_rate=500.0, rng=np.random.default_rng(0)))

    print(f"{'run':<44}{'wall s':>10}{'sim s / wall s':>16}")
    print(f"{'cvgnav averaged, 1 h at 500 Hz (1.8 M samples)':<44}{hour:>10.3f}{3600 / hour:>16.0f}")
    print(f"{'cvgnav averaged, 60 s at 500 Hz':<44}{ours_short:>10.4f}{short / ours_short:>16.0f}")
    print(f"{'scipy solve_ivp RK45, 60 s, same equation':<44}{ref:>10.4f}{short / ref:>16.0f}")
    print(f"speed-up over solve_ivp on the same run: {ref / ours_short:.1f}x")


if __name__ == "__main__":
    main()
