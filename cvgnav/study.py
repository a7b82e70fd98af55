"""``cvgnav montecarlo``: a filter-consistency study from a TOML spec, on one core, a pool or a dask cluster.

The study itself is :func:`cvgnav.monte_carlo.run_monte_carlo` (each run
simulated on the averaged or the fast model, filtered and scored against the
simulator's truth); this module
reads its spec, picks the engine, and writes one row per run. Run ``i``
draws all its randomness from child ``i`` of
``numpy.random.SeedSequence(seed)`` and the results are taken in run order,
so the table is byte-identical whatever the engine or the number of
workers (``tests/test_study.py`` checks serial, 1 and 2 processes and
a two-worker ``dask.distributed.LocalCluster``).

The spec (every key optional; the defaults are
:class:`~cvgnav.monte_carlo.MonteCarloSpec`'s; an unknown key is refused)::

    gyro = "gyro.toml"        # the truth's base gyro: a file as `cvgnav params --write` makes
                              # (relative to the spec), or the same tables inline ([gyro.resonator] ...)
    profile = "constant:180"  # table rate: constant:RATE | steps:R1,R2,...@S | sine:MEAN,AMP,PERIOD
                              # (deg/s, s) | a CSV table (relative to the spec)
    duration = 60.0           # s, each run
    sample_rate = 500.0       # Hz, the log's rate
    reference = "all"         # all | none | START-END[,START-END...] (s): where the table angle is logged
    truth_from_prior = true   # draw each run's c, s, drift and table offset from the filter's prior, and
                              # the rates of (c, s) and d (efforts) or (c_T, s_T) (temperature) that it
                              # carries (cvgnav.monte_carlo_truth); false: the gyro's own, theta_tau uniform
    epoch_stride = 10         # score the NEES and NIS every N samples
    model = "averaged"        # the simulator: averaged | fast (the pendulum at the carrier, cvgnav.fast)
    efforts = false           # log the loops' efforts and still rows, and filter with them
    temperature = "ramp:25,26"  # a logged resonator temperature (degC), as `cvgnav simulate --temperature`:
                                # constant:T | ramp:T0,T1[@S] | sine:MEAN,AMP,PERIOD | a CSV table (relative to
                                # the spec); the filter then estimates the temperature coefficients, their truth
                                # drawn from its prior with truth_from_prior (absent: no temperature logged)
    [ekf]                     # the filter's knobs (cvgnav.ekf.EkfSettings), user units
    readout_noise_deg = 0.087

Engines: none (this process), ``--workers N`` (a
:class:`~concurrent.futures.ProcessPoolExecutor`), ``--scheduler ADDRESS``
(a running ``dask.distributed`` scheduler, whose workers have cvgnav
installed; ``pip install -e '.[dask]'``; dask is imported only then).
"""

from __future__ import annotations

import argparse
import contextlib
import dataclasses
import math
import tomllib
from collections.abc import Iterator
from concurrent.futures import Executor
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np

from cvgnav import argtypes
from cvgnav.errors import InputError

if TYPE_CHECKING:  # pragma: no cover
    import pandas as pd

    from cvgnav.consistency import MonteCarloResult
    from cvgnav.monte_carlo import MonteCarloSpec

SPEC_KEYS = (
    "gyro",
    "profile",
    "duration",
    "sample_rate",
    "reference",
    "truth_from_prior",
    "epoch_stride",
    "model",
    "ekf",
    "efforts",
    "temperature",
)
"""The keys a spec may hold (module notes)."""
MODELS = ("averaged", "fast")
"""The simulators a spec's ``model`` may name (:data:`cvgnav.monte_carlo.MODELS`)."""
CONNECT_TIMEOUT_S = 10
"""How long ``--scheduler`` waits for the dask scheduler, s."""
PROBABILITY = 0.95
"""Two-sided probability of every chi-square band of the table and the summary."""


# --- the spec ------------------------------------------------------------------------------


def read_spec(path: str | Path) -> MonteCarloSpec:
    """Read a TOML study spec (module notes) into a :class:`~cvgnav.monte_carlo.MonteCarloSpec`.

    Parameters
    ----------
    path : str or Path
        The spec file; the files it names are relative to its folder.

    Returns
    -------
    MonteCarloSpec

    Raises
    ------
    InputError
        One line naming the file and the key: unreadable, not TOML, an
        unknown key, a value of the wrong type or range.
    """
    path = Path(path)
    try:
        data = tomllib.loads(path.read_text(encoding="utf-8"))
    except OSError as exc:
        raise InputError(f"{path}: cannot read the Monte Carlo spec: {exc.strerror}") from None
    except UnicodeDecodeError:
        raise InputError(f"{path}: the Monte Carlo spec is not UTF-8 text") from None
    except tomllib.TOMLDecodeError as exc:
        raise InputError(f"{path}: not valid TOML: {exc}") from None
    return spec_from_dict(data, source=str(path), folder=path.parent)


def spec_inputs(path: str | Path) -> list[Path]:
    """The files a spec reads (itself, its gyro file, its profile and temperature tables): inputs, never outputs.

    Parameters
    ----------
    path : str or Path
        The spec file (read again; call after :func:`read_spec` accepted it).

    Returns
    -------
    list of Path
    """
    path = Path(path)
    data = tomllib.loads(path.read_text(encoding="utf-8"))
    named = [data.get("gyro"), data.get("profile"), data.get("temperature")]
    return [path, *(path.parent / n for n in named if isinstance(n, str) and (path.parent / n).is_file())]


def _typed(source: str, key: str, value: object, kind: type | tuple[type, ...], requirement: str) -> object:
    if isinstance(value, bool) and bool not in (kind if isinstance(kind, tuple) else (kind,)):
        raise InputError(f"{source}: {key} must be {requirement}, got {value!r}")
    if not isinstance(value, kind):
        raise InputError(f"{source}: {key} must be {requirement}, got {value!r}")
    return value


def _positive(source: str, key: str, value: object) -> float:
    value = float(_typed(source, key, value, (int, float), "a positive number"))
    if not (math.isfinite(value) and value > 0):
        raise InputError(f"{source}: {key} must be a positive number, got {value!r}")
    return value


def spec_from_dict(data: dict, *, source: str = "spec", folder: str | Path = ".") -> MonteCarloSpec:
    """Build a :class:`~cvgnav.monte_carlo.MonteCarloSpec` from a parsed spec (module notes for the keys).

    Parameters
    ----------
    data : dict
        The spec's keys and values, as ``tomllib`` gives them.
    source : str
        Where it came from, for the messages.
    folder : str or Path
        The folder that relative file names (gyro, profile table) are in.

    Returns
    -------
    MonteCarloSpec

    Raises
    ------
    InputError
        One line: an unknown key, a value of the wrong type or range.
    """
    from cvgnav.ekf_model import EkfSettings
    from cvgnav.monte_carlo import MonteCarloSpec
    from cvgnav.params import GyroParameters
    from cvgnav.profiles import ReferenceSegments, parse_profile
    from cvgnav.simulate import MAX_SAMPLES
    from cvgnav.temperature import parse_temperature

    folder = Path(folder)
    unknown = [key for key in data if key not in SPEC_KEYS]
    if unknown:
        raise InputError(f"{source}: unknown key {unknown[0]!r} (the keys: {', '.join(SPEC_KEYS)})")
    changes: dict[str, object] = {}
    if "gyro" in data:
        gyro = _typed(source, "gyro", data["gyro"], (str, dict), "a file name or a table")
        if isinstance(gyro, str):
            changes["params"] = GyroParameters.from_toml(folder / gyro)
        else:
            changes["params"] = GyroParameters.from_dict(gyro, source=f"{source} [gyro]")
    if "profile" in data:
        text = _typed(source, "profile", data["profile"], str, "a profile (constant:RATE, ...) or a CSV file")
        kind = text.partition(":")[0]
        changes["profile"] = parse_profile(text if kind in ("constant", "steps", "sine") else str(folder / text))
    for key in ("duration", "sample_rate"):
        if key in data:
            changes[key] = _positive(source, key, data[key])
    if "reference" in data:
        changes["reference"] = ReferenceSegments.parse(
            _typed(source, "reference", data["reference"], str, "all, none or START-END[,START-END...]")
        )
    if "truth_from_prior" in data:
        changes["truth_from_prior"] = _typed(
            source, "truth_from_prior", data["truth_from_prior"], bool, "true or false"
        )
    if "epoch_stride" in data:
        stride = _typed(source, "epoch_stride", data["epoch_stride"], int, "an integer >= 1")
        if stride < 1:
            raise InputError(f"{source}: epoch_stride must be an integer >= 1, got {stride}")
        changes["epoch_stride"] = stride
    model = _typed(source, "model", data.get("model", "averaged"), str, f"one of {', '.join(MODELS)}")
    if model not in MODELS:
        raise InputError(f"{source}: model must be one of {', '.join(MODELS)}, got {model!r}")
    changes["model"] = model
    if "efforts" in data:
        changes["efforts"] = _typed(source, "efforts", data["efforts"], bool, "true or false")
    if "temperature" in data:
        text = _typed(
            source, "temperature", data["temperature"], str, "a temperature profile (constant:T, ...) or a CSV file"
        )
        kind = text.partition(":")[0]
        try:
            changes["temperature"] = parse_temperature(
                text if kind in ("constant", "ramp", "sine") else str(folder / text)
            )
        except InputError as exc:
            raise InputError(f"{source}: temperature: {exc}") from None
    if "ekf" in data:
        changes["settings"] = _ekf_settings(source, _typed(source, "ekf", data["ekf"], dict, "a table"), EkfSettings)
    try:
        spec = MonteCarloSpec(**changes)
    except InputError as exc:
        raise InputError(f"{source}: {exc}") from None
    samples = spec.duration * spec.sample_rate
    if samples < 2 * spec.epoch_stride or samples > MAX_SAMPLES:
        raise InputError(
            f"{source}: duration x sample_rate = {samples:g} samples per run; "
            f"need at least 2 x epoch_stride ({2 * spec.epoch_stride}) and at most {MAX_SAMPLES}"
        )
    return spec


def _ekf_settings(source: str, table: dict, settings_class: type) -> object:
    defaults = {f.name: f.default for f in dataclasses.fields(settings_class)}
    for key, value in table.items():
        if key not in defaults:
            raise InputError(f"{source}: unknown key {key!r} in [ekf] (the knobs: {', '.join(defaults)})")
        if isinstance(defaults[key], bool):
            _typed(source, f"ekf.{key}", value, bool, "true or false")
        else:
            _typed(source, f"ekf.{key}", value, (int, float), "a number")
    return settings_class(**{k: (v if isinstance(v, bool) else float(v)) for k, v in table.items()})


# --- the engines ------------------------------------------------------------------------------


@contextlib.contextmanager
def engine(*, workers: int | None = None, scheduler: str | None = None) -> Iterator[Executor | None]:
    """The executor the runs go to, open for the ``with`` block.

    Parameters
    ----------
    workers : int, optional
        A process pool of this many workers (spawned, so nothing of this
        process's state leaks into them).
    scheduler : str, optional
        The address of a running ``dask.distributed`` scheduler
        (``tcp://host:8786``); its workers must have cvgnav installed.

    Yields
    ------
    concurrent.futures.Executor or None
        None (neither given): the runs go in this process. If the block
        raises (Ctrl-C, a failed run), the runs not started are cancelled.

    Raises
    ------
    InputError
        Both given; dask not installed; the scheduler cannot be reached.
    """
    if workers is not None and scheduler is not None:
        raise InputError("give --workers or --scheduler, not both")
    if scheduler is not None:
        try:
            from dask.distributed import Client
        except ImportError:
            raise InputError("--scheduler needs dask.distributed: pip install -e '.[dask]'") from None
        try:
            client = Client(scheduler, timeout=CONNECT_TIMEOUT_S, set_as_default=False)
        except (OSError, TimeoutError, ValueError) as exc:
            reason = str(exc).strip().splitlines()[0] if str(exc).strip() else type(exc).__name__
            raise InputError(f"--scheduler {scheduler}: cannot connect to a dask scheduler: {reason}") from None
        with client:
            yield client.get_executor(pure=False)
        return
    if workers is None:
        yield None
        return
    import multiprocessing
    from concurrent.futures import ProcessPoolExecutor

    pool = ProcessPoolExecutor(max_workers=workers, mp_context=multiprocessing.get_context("spawn"))
    try:
        yield pool
    except BaseException:
        pool.shutdown(wait=False, cancel_futures=True)  # Ctrl-C or a failed run: not after every queued run
        raise
    pool.shutdown(wait=True)


def run_study(
    spec: MonteCarloSpec,
    *,
    runs: int,
    seed: int = 0,
    workers: int | None = None,
    scheduler: str | None = None,
    progress: bool = True,
) -> MonteCarloResult:
    """Run the study on the engine chosen (:func:`engine`); the numbers do not depend on it.

    Parameters
    ----------
    spec : MonteCarloSpec
        The experiment (:func:`read_spec`).
    runs : int
        M, >= 1.
    seed : int
        Root seed; run i gets child i of ``numpy.random.SeedSequence(seed)``.
    workers : int, optional
        Process-pool size.
    scheduler : str, optional
        A dask scheduler's address.
    progress : bool
        A progress bar over the runs (on a terminal).

    Returns
    -------
    MonteCarloResult
    """
    from cvgnav.monte_carlo import run_monte_carlo

    with engine(workers=workers, scheduler=scheduler) as executor:
        return run_monte_carlo(spec, runs=runs, seed=seed, executor=executor, progress=progress)


# --- the results -------------------------------------------------------------------------------


def results_frame(result: MonteCarloResult) -> pd.DataFrame:
    """One row per run: its seed, its NEES and NIS statistics, its normalised parameter errors.

    Parameters
    ----------
    result : MonteCarloResult
        What :func:`run_study` returned.

    Returns
    -------
    pandas.DataFrame
        ``run`` (the child index i of the root seed), ``seed`` (the root),
        ``mean_nees`` (the run's NEES averaged over its epochs; chi2(n) has
        mean n), ``final_nees``, ``nees_fraction_inside`` (of its epochs
        inside the 95 % chi2(n) band), ``mean_nis`` (over its updated
        epochs; mean 1), ``nis_updates``, ``nis_fraction_inside`` (of them
        inside the chi2(1) band), ``damping_mismatch_error_sigma`` and
        ``theta_tau_error_sigma`` (final estimate minus truth over the
        reported 1 sigma: mean 0, spread 1 for a consistent filter), and
        ``mean_expected_nees`` (the NEES the linear filter expects over the
        run's epochs given its truths that were not drawn from the prior,
        :func:`cvgnav.monte_carlo_truth.expected_nees`: n when all were).
    """
    import pandas as pd
    from scipy import stats

    tail = 0.5 * (1.0 - PROBABILITY)
    lo, hi = stats.chi2.ppf([tail, 1.0 - tail], result.dim)
    lo1, hi1 = stats.chi2.ppf([tail, 1.0 - tail], 1)
    nis = result.nis
    updated = np.isfinite(nis)
    counts = updated.sum(axis=1)
    with np.errstate(invalid="ignore"):
        nis_inside = np.where(updated, (nis >= lo1) & (nis <= hi1), False).sum(axis=1) / np.maximum(counts, 1)
        mean_nis = np.where(counts > 0, np.where(updated, nis, 0.0).sum(axis=1) / np.maximum(counts, 1), np.nan)
    return pd.DataFrame(
        {
            "run": np.arange(result.runs, dtype=np.int64),
            "seed": np.full(result.runs, result.seed, dtype=np.int64),
            "mean_nees": result.nees.mean(axis=1),
            "final_nees": result.nees[:, -1],
            "nees_fraction_inside": ((result.nees >= lo) & (result.nees <= hi)).mean(axis=1),
            "mean_nis": mean_nis,
            "nis_updates": counts.astype(np.int64),
            "nis_fraction_inside": np.where(counts > 0, nis_inside, np.nan),
            "damping_mismatch_error_sigma": np.asarray(result.damping_mismatch_error, float),
            "theta_tau_error_sigma": np.asarray(result.theta_tau_error, float),
            "mean_expected_nees": (
                np.full(result.runs, float(result.dim))
                if result.expected_nees is None
                else result.expected_nees.mean(axis=1)
            ),
        }
    )


def summary_table(result: MonteCarloResult, spec: MonteCarloSpec | None = None) -> str:
    """The study in a few lines: average NEES and NIS against their chi-square bounds.

    Parameters
    ----------
    result : MonteCarloResult
        What :func:`run_study` returned.
    spec : MonteCarloSpec, optional
        The experiment, named in the first line.

    Returns
    -------
    str
        Lines without a final newline. The NEES and NIS rows give the mean over
        the epochs of the M-run average, the 95 % band of that average at one
        epoch (chi2(M n)/M and chi2(M)/M) and the fraction of epochs inside it
        (about 0.95 for a consistent filter); the pooled NIS row the mean of
        every update with the band chi2(K)/K of K independent updates; the
        parameter rows the mean of the runs' normalised final errors, with the
        band of the mean of M standard normals, and their spread. When some
        truths are not drawn from the filter's prior and the NEES the linear
        filter then expects departs from n by more than 1 % at an epoch (a
        state whose fixed truth the data do not wash out), an ``expected NEES``
        row gives that expectation, mean and range over the epochs.
    """
    from cvgnav.consistency import chi2_bounds

    m = result.runs
    lines = []
    if spec is not None:
        temperature = getattr(spec, "temperature", None)
        logged = (", efforts" if getattr(spec, "efforts", False) else "") + (
            f", temperature {temperature.describe()}" if temperature is not None else ""
        )
        lines.append(
            f"Monte Carlo: {m} runs of {spec.duration:g} s at {spec.sample_rate:g} Hz "
            f"({getattr(spec, 'model', 'averaged')} model), profile "
            f"{spec.profile.describe()}, reference {spec.reference.describe()}{logged}, seed {result.seed}, "
            f"{result.dim} states"
        )
    rows = [("statistic", "value", "95 % band", "inside the band / spread")]
    lo, hi = result.nees_bounds(PROBABILITY)
    epochs = result.nees.shape[1]
    frac = result.nees_fraction_inside(PROBABILITY)
    rows.append(
        (
            f"average NEES (n = {result.dim})",
            f"{result.average_nees.mean():.4f}",
            f"[{lo:.4f}, {hi:.4f}]",
            f"{100 * frac:.1f} % of {epochs} epochs",
        )
    )
    expected = result.average_expected_nees
    if np.any(np.abs(expected - result.dim) > 0.01 * result.dim):
        rows.append(
            (
                "expected NEES (fixed truths)",
                f"{expected.mean():.4f}",
                f"{expected.min():.4f} to {expected.max():.4f}",
                "where the average NEES should sit",
            )
        )
    updated = np.all(np.isfinite(result.nis), axis=0)
    if updated.any():
        lo, hi = chi2_bounds(1, m, probability=PROBABILITY)
        frac = result.nis_fraction_inside(PROBABILITY)
        average = result.nis[:, updated].mean(axis=0).mean()
        rows.append(
            (
                "average NIS",
                f"{average:.4f}",
                f"[{lo:.4f}, {hi:.4f}]",
                f"{100 * frac:.1f} % of {int(updated.sum())} epochs",
            )
        )
        pooled = result.nis[np.isfinite(result.nis)]
        lo, hi = chi2_bounds(1, pooled.size, probability=PROBABILITY)
        rows.append(("pooled NIS", f"{pooled.mean():.4f}", f"[{lo:.4f}, {hi:.4f}]", f"{pooled.size} updates"))
    else:
        rows.append(("average NIS", "-", "-", "no updates (no reference)"))
    half = 1.959963984540054 / math.sqrt(m)  # 95 % of the mean of m standard normals
    for name, errors in (("damping mismatch", result.damping_mismatch_error), ("theta_tau", result.theta_tau_error)):
        e = np.asarray(errors, float)
        spread = f"std {e.std(ddof=1):.3f} (expect 1)" if e.size > 1 else ""
        rows.append((f"{name} error / sigma", f"{e.mean():+.4f}", f"[{-half:.4f}, {half:.4f}]", spread))
    widths = [max(len(r[i]) for r in rows) for i in range(4)]
    lines += ["  ".join(cell.ljust(w) for cell, w in zip(row, widths, strict=True)).rstrip() for row in rows]
    return "\n".join(lines)


# --- the command ------------------------------------------------------------------------------


_bounded_int = argtypes.count


def add_parser(sub: argparse._SubParsersAction) -> argparse.ArgumentParser:
    """Add the ``montecarlo`` command to the command line's subparsers.

    Parameters
    ----------
    sub : argparse._SubParsersAction
        What ``ArgumentParser.add_subparsers`` returned.

    Returns
    -------
    argparse.ArgumentParser
        The command's parser.
    """
    p = sub.add_parser(
        "montecarlo",
        help="filter consistency over many seeded simulated runs (NEES, NIS), on a pool or a dask cluster",
        description="Simulate, filter and score RUNS seeded runs of SPEC.toml (keys: cvgnav.study); "
        "write one row per run to RESULTS and print the NEES and NIS against their chi-square bounds. "
        "The table is the same whatever the engine or the number of workers.",
    )
    p.add_argument("spec", metavar="SPEC.toml", type=Path, help="the study: gyro, profile, duration, rate, filter")
    p.add_argument("--runs", type=_bounded_int(1, 10_000_000), default=100, metavar="N", help="runs (default 100)")
    p.add_argument("--out", required=True, type=Path, metavar="RESULTS.parquet", help="per-run table, .parquet or .csv")
    engines = p.add_mutually_exclusive_group()
    engines.add_argument("--workers", type=_bounded_int(1, 4096), metavar="N", help="a pool of N processes")
    engines.add_argument(
        "--scheduler", metavar="ADDRESS", help="a dask.distributed scheduler, e.g. tcp://127.0.0.1:8786 (needs .[dask])"
    )
    p.add_argument("--seed", type=_bounded_int(0, 2**63 - 1), default=0, help="root seed (default 0)")
    p.add_argument("--force", action="store_true", help="replace an existing RESULTS file")
    p.set_defaults(func=_cmd_montecarlo)
    return p


def _cmd_montecarlo(args: argparse.Namespace) -> int:
    from cvgnav.logio import CSV_SUFFIXES, PARQUET_SUFFIXES
    from cvgnav.outputs import OutputSet, write_table

    if args.out.suffix.lower() not in (*PARQUET_SUFFIXES, *CSV_SUFFIXES):
        raise InputError(f"{args.out}: unknown table format {args.out.suffix or '(no suffix)'!r}; use .parquet or .csv")
    spec = read_spec(args.spec)
    outputs = OutputSet([args.out], force=args.force, protect=spec_inputs(args.spec))
    with outputs:
        result = run_study(spec, runs=args.runs, seed=args.seed, workers=args.workers, scheduler=args.scheduler)
        write_table(results_frame(result), args.out, into=outputs, progress=False)
    print(summary_table(result, spec))
    print(f"wrote {args.out}")
    return 0
