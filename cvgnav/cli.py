"""The ``cvgnav`` command line: parses, calls library functions, writes files.

Every user error ends as one line on stderr and exit status 2; nothing is
written unless the whole computation succeeded, and no existing file is
replaced without ``--force``.
"""

from __future__ import annotations

import os

# One BLAS thread unless the user says otherwise, set before numpy loads OpenBLAS: the filter's
# work is sequential and its few small dot products made OpenBLAS's idle threads spin on the
# second core, the one the reader and writer threads of a streamed run need (24 h: 75 -> 39 s
# of CPU, benchmarks/bench_end_to_end.py).
os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")

import argparse
import sys
import warnings
from pathlib import Path

import numpy as np

from cvgnav import __version__, argtypes
from cvgnav.errors import CvgnavError, InputError
from cvgnav.params import SEED_GYRO, GyroParameters
from cvgnav.units import DEG, DEG_PER_H, DEG_PER_RT_H

EPILOG = """\
examples:
  cvgnav demo                                   simulate the thesis's gyro and correct it
  cvgnav params                                 the seed gyro and its derived quantities
  cvgnav simulate --profile constant:180 --duration 60 --out run.csv
  cvgnav simulate --profile steps:60,-120,240@20 --reference 0-20 --out steps.csv
  cvgnav correct run.csv --method batch --out corrected.csv --summary summary.json --plots figs/
  cvgnav correct run.csv --method ekf --out ekf.csv --summary ekf.json
  cvgnav compare run.csv --plot compare.png
  cvgnav report run.csv --out report.html

Angles are in degrees, rates in deg/s, drifts in deg/h; see README.md.
"""


class _Parser(argparse.ArgumentParser):
    """argparse with one error line (and a pointer to --help) instead of the usage block."""

    def error(self, message):
        # every error line starts 'cvgnav: error:' (scripts grep for it); the subcommand comes next
        command = self.prog.partition(" ")[2]
        self.exit(2, f"cvgnav: error: {command + ': ' if command else ''}{message} (see '{self.prog} --help')\n")


_number = argtypes.number
_count = argtypes.count
_seed = _count(0, 2**63 - 1)
_chunk_rows = _count(1, 50_000_000)
_positive_float = _number(lambda v: v > 0, "a positive number")
_nonnegative_float = _number(lambda v: v >= 0, "a number >= 0")
_finite_float = _number(lambda v: True, "finite")


def _add_simulation_options(p: argparse.ArgumentParser) -> None:
    g = p.add_argument_group("run")
    g.add_argument(
        "--model",
        choices=("averaged", "fast"),
        default="averaged",
        help="averaged slow-variable model (default) or the fast 2-D pendulum at f_r",
    )
    g.add_argument(
        "--profile",
        default=None,
        metavar="SPEC",
        help="constant:RATE | steps:R1,R2,...@SECONDS | sine:MEAN,AMPLITUDE,PERIOD (deg/s, s) "
        "| a CSV table with time_s and rate_deg_s or angle_deg (default constant:180)",
    )
    g.add_argument("--duration", type=_positive_float, default=60.0, metavar="S", help="run length, s (default 60)")
    g.add_argument(
        "--sample-rate", type=_positive_float, default=500.0, metavar="HZ", help="log rate, Hz (default 500)"
    )
    g.add_argument(
        "--reference",
        default="all",
        metavar="SEGMENTS",
        help="where the table angle is logged: all | none | START-END[,START-END...] s (default all)",
    )
    g.add_argument("--seed", type=_seed, default=0, help="random seed (default 0)")
    g.add_argument(
        "--stationary",
        action="store_true",
        help="the case does not rotate (profile constant:0; the log marks every row stationary)",
    )
    g.add_argument(
        "--virtual-rate",
        metavar="SPEC",
        help="a commanded electronic precession of the pattern, in the --profile syntax (deg/s of the "
        "pattern); the log then carries virtual_rate_deg_s and pattern_angle_deg",
    )
    g.add_argument(
        "--efforts",
        action="store_true",
        help="log the loops' efforts: amplitude_control_per_s and quadrature_control_per_s (DESIGN 5.1)",
    )
    g.add_argument(
        "--temperature",
        metavar="SPEC",
        help="resonator temperature: constant:T | ramp:T0,T1[@S] | sine:MEAN,AMP,PERIOD (degC, s) | a CSV "
        "with time_s,temperature_c; drives the [temperature] coefficients and logs temperature_c (default none)",
    )
    g.add_argument(
        "--theta0-deg", type=_finite_float, default=0.0, metavar="DEG", help="pattern angle at start, deg (default 0)"
    )
    g.add_argument(
        "--table-noise-deg",
        type=_nonnegative_float,
        default=0.0,
        metavar="DEG",
        help="white noise of the table reference angle, deg (default 0)",
    )
    g = p.add_argument_group("gyro (defaults: the thesis's gyro; see `cvgnav params`)")
    g.add_argument("--params", type=Path, metavar="GYRO.toml", help="gyro parameters from a TOML file")
    g.add_argument("--bryan-factor", type=_positive_float, metavar="K", help="override the Bryan factor k")
    g.add_argument(
        "--noise-deg",
        type=_nonnegative_float,
        metavar="SIGMA",
        help="white readout noise on the indicated angle, deg 1-sigma (default 0.087, thesis-like)",
    )
    g.add_argument(
        "--arw-deg-rt-h", type=_nonnegative_float, metavar="ARW", help="angle random walk, deg/sqrt(h) (default 0)"
    )
    g.add_argument(
        "--quantization-deg",
        type=_nonnegative_float,
        metavar="LSB",
        help="quantisation step of the indicated angle, deg (default 0)",
    )
    g.add_argument("--drift-deg-h", type=_finite_float, metavar="D", help="constant drift, deg/h (default 0)")
    g.add_argument(
        "--amplitude-control",
        choices=("ideal", "loop", "off"),
        default="ideal",
        help="amplitude control: held exactly, PI loop, or free decay (default ideal)",
    )
    g.add_argument(
        "--quadrature-control",
        choices=("ideal", "loop", "off"),
        default="ideal",
        help="quadrature control: held at 0, PI loop, or off (default ideal)",
    )
    g.add_argument(
        "--loop-bandwidth-hz",
        type=_positive_float,
        default=10.0,
        metavar="HZ",
        help="natural frequency of the PI loops, Hz (default 10)",
    )
    g.add_argument(
        "--effort-noise",
        type=_nonnegative_float,
        metavar="PER_S",
        help="white noise of the logged loop efforts, 1/s (and rad/s) per sample (default 0)",
    )
    g.add_argument(
        "--actuator-gain-error",
        type=_finite_float,
        metavar="G",
        help="the actuators give 1/(1+G) of the commanded force (default 0)",
    )
    g.add_argument(
        "--quadrature-ratio",
        type=_nonnegative_float,
        default=0.0,
        metavar="Q_OVER_A",
        help="initial q/a when quadrature control is not ideal (default 0)",
    )


def _gyro_from_args(args) -> GyroParameters:
    params = GyroParameters.from_toml(args.params) if args.params else SEED_GYRO
    changes = {}
    if args.bryan_factor is not None:
        changes["bryan_factor"] = args.bryan_factor
    if args.noise_deg is not None:
        changes["readout_noise"] = args.noise_deg * DEG
    if args.arw_deg_rt_h is not None:
        changes["angle_random_walk"] = args.arw_deg_rt_h * DEG_PER_RT_H
    if args.quantization_deg is not None:
        changes["quantization"] = args.quantization_deg * DEG
    if args.drift_deg_h is not None:
        changes["drift"] = args.drift_deg_h * DEG_PER_H
    if args.effort_noise is not None:
        changes["effort_noise"] = args.effort_noise
    if args.actuator_gain_error is not None:
        changes["actuator_gain_error"] = args.actuator_gain_error
    return params.replace(**changes) if changes else params


def _simulation_spec(args, params: GyroParameters):
    from cvgnav.averaged import ControlLoops
    from cvgnav.profiles import ReferenceSegments, parse_profile
    from cvgnav.simulate import SimulationSpec, parse_temperature

    controls = ControlLoops(
        amplitude=args.amplitude_control,
        quadrature=args.quadrature_control,
        amplitude_bandwidth=args.loop_bandwidth_hz,
        quadrature_bandwidth=args.loop_bandwidth_hz,
    )
    profile = "constant:0" if args.stationary else (args.profile or "constant:180")
    return SimulationSpec(
        params,
        parse_profile(profile),
        duration=args.duration,
        sample_rate=args.sample_rate,
        reference=ReferenceSegments.parse(args.reference),
        controls=controls,
        model=args.model,
        theta0=args.theta0_deg * DEG,
        quadrature_ratio=args.quadrature_ratio,
        table_noise=args.table_noise_deg * DEG,
        seed=args.seed,
        temperature=parse_temperature(args.temperature) if args.temperature else None,
        efforts=args.efforts,
        virtual_rate=parse_profile(args.virtual_rate) if args.virtual_rate else None,
    )


def _cmd_simulate(args) -> int:
    from cvgnav.outputs import OutputSet, log_outputs
    from cvgnav.simulate import simulate_to

    out = Path(args.out)
    tables = (args.profile, args.params, args.temperature, args.virtual_rate)
    inputs = [path for path in tables if path and Path(path).is_file()]
    if args.stationary and args.profile is not None:
        raise InputError("--stationary is the profile constant:0; give it or --profile, not both")
    outputs = OutputSet(log_outputs(out), force=args.force, protect=inputs)
    spec = _simulation_spec(args, _gyro_from_args(args))
    if args.model == "fast":
        from cvgnav.fast import FastOptions

        steps = args.duration * spec.params.resonant_frequency * FastOptions().steps_per_cycle
        if steps > 2e8:
            print(f"fast model: about {steps / 1e6:.0f} M integration steps...", file=sys.stderr, flush=True)
    with outputs:
        written = simulate_to(out, spec, rng=np.random.default_rng(args.seed), into=outputs)
    print(
        f"simulated {spec.settings['profile']} for {args.duration:g} s at {args.sample_rate:g} Hz "
        f"({spec.n} samples, {args.model} model)"
    )
    for path in written:
        print(f"  wrote {path}")
    return 0


def _cmd_params(args) -> int:
    params = GyroParameters.from_toml(args.params) if args.params else SEED_GYRO
    if args.write:
        from cvgnav.outputs import OutputSet

        path = Path(args.write)
        with OutputSet([path], force=args.force, protect=[args.params] if args.params else []) as outputs:
            outputs.path(path).write_text(params.to_toml(), encoding="utf-8")
        print(f"wrote {path}")
        return 0
    rows = params.describe_rows()
    width = max(len(r[0]) for r in rows)
    for name, value, unit in rows:
        text = value if isinstance(value, str) else f"{value:.6g}"
        print(f"{name:<{width}}  {text:>14}  {unit}")
    return 0


def _cmd_demo(args) -> int:
    from cvgnav.demo import run_demo

    run_demo(out_dir=Path(args.out_dir) if args.out_dir else None, seed=args.seed)
    return 0


def _warn(lines) -> None:
    for line in lines:
        print(f"cvgnav: warning: {line}", file=sys.stderr)


def _filter_settings(pairs):
    if not pairs:
        return None
    from cvgnav.ekf import EkfSettings

    return EkfSettings.from_pairs(pairs)


def _column_map(args):
    if not getattr(args, "columns", None):
        return None
    from cvgnav.columns import load_column_map

    return load_column_map(args.columns)


def _cmd_correct(args) -> int:
    from cvgnav import workflow

    calibration = None
    if args.calibration:
        from cvgnav.calibration import Calibration

        calibration = Calibration.load(args.calibration)
    choices = workflow.Choices(
        method=args.method,
        bryan_factor=args.bryan_factor,
        settings=_filter_settings(args.ekf),
        calibration=calibration,
        calibration_source=str(args.calibration) if args.calibration else None,
        calibration_inflation=args.calibration_inflation,
        smooth=args.smooth,
        stream=args.stream,
        chunk_rows=args.chunk_rows,
        save_calibration=bool(args.save_calibration),
        plots=bool(args.plots),
        states=args.states,
    )
    workflow.check_choices(choices)
    names = dict(out=args.out, summary=args.summary, calibration=args.save_calibration, plots=args.plots)
    outputs = workflow.correction_outputs(args.log, calibration_in=args.calibration, force=args.force, **names)
    columns = _column_map(args)
    with outputs:
        out = outputs.path(args.out)
        correction = workflow.correct_path(args.log, choices, out=out, force=True, columns=columns)
        _warn(correction.warnings)
        written = workflow.write_correction(correction, outputs, **names)
    how = f", streamed in chunks of {args.chunk_rows} rows" if workflow.streams(choices) else ""
    print(f"corrected {args.log} with {args.method}{how}: wrote {args.out} and {args.summary}")
    for path in written[2:]:
        saved = args.save_calibration and path == Path(args.save_calibration)
        print(f"saved calibration {path}" if saved else f"  wrote {path}")
    return 0


def _cmd_report(args) -> int:
    from cvgnav.logio import read_log
    from cvgnav.outputs import OutputSet
    from cvgnav.report import build_report

    with OutputSet([args.out], force=args.force, protect=[args.log]) as outputs:
        log = read_log(args.log, columns=_column_map(args))
        build_report(log, bryan_factor=args.bryan_factor).save(outputs.path(args.out), force=True)
    print(f"wrote {args.out}")
    return 0


def _cmd_compare(args) -> int:
    from cvgnav.compare import compare_log
    from cvgnav.logio import read_log
    from cvgnav.outputs import OutputSet

    with OutputSet([args.plot] if args.plot else [], force=args.force, protect=[args.log]) as outputs:
        log = read_log(args.log, columns=_column_map(args))
        comparison = compare_log(log, bryan_factor=args.bryan_factor, ekf_settings=_filter_settings(args.ekf))
        if args.plot:
            comparison.plot(outputs.path(args.plot), force=True)
    print(comparison.format_table())
    if args.plot:
        print(f"wrote {args.plot}")
    return 0


def _cmd_calibration_export(args) -> int:
    from cvgnav.calibration import Calibration
    from cvgnav.firmware import c_header
    from cvgnav.outputs import OutputSet

    text = c_header(Calibration.load(args.calibration), source=str(args.calibration))
    with OutputSet([args.out], force=args.force, protect=[args.calibration]) as outputs:
        outputs.path(args.out).write_text(text, encoding="utf-8")
    print(f"wrote {args.out}")
    return 0


def build_parser() -> argparse.ArgumentParser:
    """The ``cvgnav`` argument parser with every subcommand (DESIGN 5.2).

    Returns
    -------
    argparse.ArgumentParser
    """
    parser = _Parser(
        prog="cvgnav",
        description="Whole-angle vibratory gyroscope: simulate it on a turntable and correct its "
        "periodic bias (thesis batch fit, physics least squares, augmented-state EKF).",
        epilog=EPILOG,
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    parser.add_argument("--version", action="version", version=f"cvgnav {__version__}")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND", parser_class=_Parser)

    p = sub.add_parser(
        "simulate",
        help="simulate a gyro on a turntable and write a log",
        description="Simulate a whole-angle gyro on a turntable; writes LOG and beside it its sidecars: "
        "RUN.sim.json (parameters, settings) and RUN.truth.csv for RUN.csv, RUN.parquet.sim.json and "
        "RUN.parquet.truth.parquet for RUN.parquet.",
    )
    _add_simulation_options(p)
    p.add_argument("--out", required=True, metavar="LOG", help="output log, .csv or .parquet")
    p.add_argument("--force", action="store_true", help="replace existing output files")
    p.set_defaults(func=_cmd_simulate)

    p = sub.add_parser(
        "correct",
        help="correct the periodic bias of a log",
        description="Correct a turntable log's periodic bias: 'batch' is the thesis's "
        "line + sinusoid fit, 'lsq' the physics-model least squares, "
        "'ekf' the augmented-state Kalman filter.",
    )
    p.add_argument("log", metavar="LOG", help="turntable log (.csv or .parquet)")
    p.add_argument("--method", choices=("batch", "lsq", "ekf"), required=True)
    p.add_argument("--out", required=True, metavar="OUT.csv", help="corrected angle (time_s, corrected_angle_deg, ...)")
    p.add_argument("--summary", required=True, metavar="SUMMARY.json", help="fitted parameters with their 1-sigma")
    p.add_argument(
        "--bryan-factor",
        type=_positive_float,
        metavar="K",
        help="Bryan factor (default: from the simulator's sidecar, else the seed gyro's)",
    )
    p.add_argument("--plots", metavar="DIR", help="write the thesis's figures 3.2-3.7 as PNG (batch)")
    p.add_argument("--smooth", action="store_true", help="add a Rauch-Tung-Striebel pass (ekf, offline)")
    p.add_argument(
        "--ekf",
        action="append",
        metavar="KEY=VALUE",
        help="a filter knob in user units, repeatable, e.g. --ekf readout_noise_deg=0.05 "
        "--ekf harmonic4=true (the knobs: cvgnav.ekf.EkfSettings, docs/ekf.md)",
    )
    p.add_argument(
        "--calibration",
        metavar="CAL.json",
        help="a saved calibration: applied to a log without reference, refined (ekf) on one with",
    )
    p.add_argument(
        "--calibration-inflation",
        type=_positive_float,
        default=1.0,
        metavar="F",
        help="scale the calibration's 1-sigma by F (an aged calibration; default 1)",
    )
    p.add_argument(
        "--save-calibration",
        metavar="CAL.json",
        help="save the estimated bias parameters with their covariance (ekf, lsq)",
    )
    p.add_argument(
        "--stream",
        dest="stream",
        action="store_const",
        const=True,
        default=None,
        help="read, correct and write chunk by chunk in bounded memory (ekf, lsq): the default "
        "wherever the method can; kept for scripts",
    )
    p.add_argument(
        "--whole",
        dest="stream",
        action="store_const",
        const=False,
        help="read the whole log into memory instead of streaming it",
    )
    p.add_argument(
        "--chunk-rows",
        type=_chunk_rows,
        default=200_000,
        metavar="N",
        help="rows per chunk when streaming (default 200000)",
    )
    p.add_argument(
        "--states",
        action="store_true",
        help="write every column: the states' sigmas, the innovations, the modelled error "
        "(default: time, angle, sigma, flags, bias rate and the state estimates)",
    )
    p.add_argument("--columns", metavar="MAP.toml", help="the log's column names and units (cvgnav.columns)")
    p.add_argument("--force", action="store_true", help="replace existing output files")
    p.set_defaults(func=_cmd_correct)

    p = sub.add_parser("compare", help="thesis batch, lsq and EKF on the same log: table and plot")
    p.add_argument("log", metavar="LOG")
    p.add_argument("--bryan-factor", type=_positive_float, metavar="K")
    p.add_argument("--ekf", action="append", metavar="KEY=VALUE", help="a filter knob, as for 'correct'")
    p.add_argument("--plot", metavar="PNG", help="overlay plot (default: none)")
    p.add_argument("--columns", metavar="MAP.toml", help="the log's column names and units (cvgnav.columns)")
    p.add_argument("--force", action="store_true", help="replace an existing plot")
    p.set_defaults(func=_cmd_compare)

    p = sub.add_parser("report", help="one self-contained HTML page: the log, every method, figures")
    p.add_argument("log", metavar="LOG")
    p.add_argument("--out", required=True, metavar="REPORT.html")
    p.add_argument("--bryan-factor", type=_positive_float, metavar="K")
    p.add_argument("--columns", metavar="MAP.toml", help="the log's column names and units (cvgnav.columns)")
    p.add_argument("--force", action="store_true", help="replace an existing report")
    p.set_defaults(func=_cmd_report)

    p = sub.add_parser("calibration", help="work with a saved calibration (export it for firmware)")
    actions = p.add_subparsers(dest="action", metavar="ACTION", parser_class=_Parser, required=True)
    p = actions.add_parser("export", help="write a calibration as a C header (constants, covariance, drift model)")
    p.add_argument("calibration", metavar="CAL.json", help="a calibration saved by correct --save-calibration")
    p.add_argument("--out", required=True, metavar="CAL.h", help="the C header to write")
    p.add_argument("--force", action="store_true", help="replace an existing header")
    p.set_defaults(func=_cmd_calibration_export)

    p = sub.add_parser("params", help="show the seed gyro (or a TOML file) and derived quantities")
    p.add_argument("--params", type=Path, metavar="GYRO.toml", help="show this gyro instead of the seed gyro")
    p.add_argument("--write", metavar="GYRO.toml", help="write the parameters as TOML (a template to edit) instead")
    p.add_argument("--force", action="store_true", help="replace an existing TOML file")
    p.set_defaults(func=_cmd_params)

    p = sub.add_parser("demo", help="simulate the thesis's gyro, correct it, show the result")
    p.add_argument("--out-dir", metavar="DIR", help="where to write (default: a new ./cvgnav-demo folder)")
    p.add_argument("--seed", type=_seed, default=0)
    p.set_defaults(func=_cmd_demo)
    from cvgnav import study

    study.add_parser(sub)
    return parser


def main(argv: list[str] | None = None) -> int:
    """Entry point of the ``cvgnav`` console script.

    Every failure the user can cause or meet ends as one line on stderr:
    bad input (exit 2), an interruption (130), a full disk or another
    operating-system error, memory exhaustion and a numerical failure
    (exit 2: an overflow, a singular matrix, or a RuntimeWarning raised in
    cvgnav's own code); never a traceback, never a warning from numpy.

    Parameters
    ----------
    argv : list of str, optional
        The arguments; default ``sys.argv[1:]``.

    Returns
    -------
    int
        The exit status.
    """
    import numpy.linalg

    parser = build_parser()
    args = parser.parse_args(argv)
    if not getattr(args, "func", None):
        parser.print_help()
        return 2
    from cvgnav.staging import Interrupted

    try:
        with warnings.catch_warnings():
            # a numerical warning from cvgnav's own code (overflow, invalid value) marks an answer that cannot
            # be trusted: one line and exit 2, as the test suite treats it (pyproject.toml filterwarnings)
            warnings.filterwarnings("error", category=RuntimeWarning, module=r"cvgnav(\.|$)")
            return int(args.func(args) or 0)
    except Interrupted as exc:
        print(f"cvgnav: {exc}", file=sys.stderr)
        return 128 + exc.signum
    except KeyboardInterrupt:
        print("cvgnav: interrupted", file=sys.stderr)
        return 130
    except CvgnavError as exc:
        print(f"cvgnav: error: {exc}", file=sys.stderr)
        return 2
    except MemoryError:
        print("cvgnav: error: out of memory (try a shorter log, a lower sample rate or --stream)", file=sys.stderr)
        return 2
    except OSError as exc:
        where = f"{exc.filename}: " if getattr(exc, "filename", None) else ""
        print(f"cvgnav: error: {where}{exc.strerror or exc}", file=sys.stderr)
        return 2
    except (ArithmeticError, numpy.linalg.LinAlgError, RuntimeWarning) as exc:  # overflow, 1/0, singular
        print(
            f"cvgnav: error: numerical failure ({type(exc).__name__}: {exc}); check the inputs' ranges", file=sys.stderr
        )
        return 2


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
