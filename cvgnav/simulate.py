"""Simulator driver: a gyro on a turntable, to a turntable log and its truth.

:func:`simulate` runs the averaged model (``cvgnav.averaged``) or the
fast-variable model (``model="fast"``, ``cvgnav.fast``), then the readout
chain of :class:`~cvgnav.params.GyroParameters`: the pickoffs' angle error
(measured pattern angle theta_m, ``cvgnav.readout``), the electronic scale
factor, readout noise and quantisation, so that everything downstream runs
on either model. A resonator temperature profile (``cvgnav.temperature``)
drives the gyro's temperature coefficients and is logged as ``temperature_c``
(DESIGN 5.1). On request the log carries the loops' efforts
(``efforts=True``: ``amplitude_control_per_s``, ``quadrature_control_per_s``),
a commanded virtual precession of the pattern (``virtual_rate``:
``virtual_rate_deg_s``, removed from the indicated angle) and ``stationary``
(docs/error_model.md 8).

Streaming. :func:`simulate_blocks` yields the run in frames of a fixed number
of rows and :func:`simulate_to` writes it chunk by chunk (log, truth, then the
``.sim.json``), so any duration runs in bounded memory; :func:`simulate`
collects the same blocks in memory. Every block has the whole run's numbers:
the models carry their state across blocks, and each noise source (random
walk, readout noise, table noise, effort noise) draws from a generator of
its own that starts where the one generator ``rng`` of a whole run had it
(the sources drew in that order), so the block size changes nothing.
"""

from __future__ import annotations

import contextlib
import copy
from collections.abc import Iterable, Iterator
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np
import pandas as pd

from cvgnav import averaged, validate
from cvgnav.averaged import ControlLoops, SampleGrid, time_grid  # noqa: F401  (time_grid re-exported)
from cvgnav.errors import InputError
from cvgnav.params import GyroParameters
from cvgnav.profiles import ConstantRate, Profile, ReferenceSegments
from cvgnav.readout import indicated_angle, measured_pattern_angle
from cvgnav.temperature import MAX_DURATION, TemperatureProfile, parse_temperature  # noqa: F401  (re-exported)
from cvgnav.units import DEG

if TYPE_CHECKING:  # pragma: no cover
    from cvgnav.outputs import OutputSet

readout = indicated_angle  # its name here before it moved to cvgnav.readout
MAX_SAMPLES = 50_000_000
"""Most samples :func:`simulate` holds in memory (the streamed functions take any number)."""
MAX_SAMPLE_RATE = 1e6
"""Highest log rate accepted, Hz."""
BLOCK_ROWS = 100_000
"""Rows per block of :func:`simulate_blocks` and :func:`simulate_to` by default."""
_ARW, _READOUT, _TABLE, _EFFORT = range(4)  # the noise sources, in the order one generator drew them


@dataclass(frozen=True, eq=False)
class SimulationResult:
    """A simulated run, or a block of one: what the gyro logged and the truth behind it (SI).

    Attributes
    ----------
    time : ndarray, shape (N,)
        Sample times, s.
    rate, case_angle : ndarray, shape (N,)
        True table rate (rad/s) and case angle (rad, 0 at t = 0).
    pattern_angle, energy, quadrature : ndarray, shape (N,)
        True pattern angle theta (rad), energy E and quadrature Q.
    gyro_angle : ndarray, shape (N,)
        Indicated case angle with readout errors, rad.
    measured_pattern_angle : ndarray, shape (N,)
        The electronics' pattern angle, theta_m0 - k * gyro_angle / (1 + sigma) (+ beta), rad.
    table_angle : ndarray, shape (N,)
        Table reference angle, rad; NaN outside the reference segments.
    params : GyroParameters
        The gyro that was simulated.
    settings : dict
        Profile, duration, sample rate, controls, seed and model, for the record.
    temperature : ndarray, shape (N,), optional
        Resonator temperature, degC, when a temperature profile was given.
    efforts, true_efforts : ndarray, shape (N, 2), optional
        With ``efforts``: the logged amplitude (1/s) and quadrature (rad/s)
        efforts (times 1 + g, with the loop noise), and the rates the loops
        cancel (without either).
    virtual_rate, virtual_angle : ndarray, shape (N,), optional
        With a virtual precession: its commanded rate (rad/s) and angle beta (rad) of the pattern.
    stationary : ndarray of int8, shape (N,), optional
        With efforts or a virtual precession: 1 where the case does not turn.
    """

    time: np.ndarray
    rate: np.ndarray
    case_angle: np.ndarray
    pattern_angle: np.ndarray
    energy: np.ndarray
    quadrature: np.ndarray
    gyro_angle: np.ndarray
    measured_pattern_angle: np.ndarray
    table_angle: np.ndarray
    params: GyroParameters
    settings: dict = field(default_factory=dict)
    temperature: np.ndarray | None = None
    efforts: np.ndarray | None = None
    true_efforts: np.ndarray | None = None
    virtual_rate: np.ndarray | None = None
    virtual_angle: np.ndarray | None = None
    stationary: np.ndarray | None = None

    @property
    def indicated_error(self) -> np.ndarray:
        """Indicated minus true case angle, rad (readout errors included)."""
        return self.gyro_angle - self.case_angle

    def to_frame(self) -> pd.DataFrame:
        """The turntable log (DESIGN 5.1 columns, degrees; the optional ones when simulated).

        Returns
        -------
        pandas.DataFrame
        """
        columns = {
            "time_s": self.time,
            "gyro_angle_deg": self.gyro_angle / DEG,
            "table_angle_deg": self.table_angle / DEG,
            "pattern_angle_deg": self.measured_pattern_angle / DEG,
        }
        if self.temperature is not None:
            columns["temperature_c"] = self.temperature
        if self.efforts is not None:
            columns["amplitude_control_per_s"] = self.efforts[:, 0]
            columns["quadrature_control_per_s"] = self.efforts[:, 1]
        if self.virtual_rate is not None:
            columns["virtual_rate_deg_s"] = self.virtual_rate / DEG
        if self.stationary is not None:
            columns["stationary"] = self.stationary
        return pd.DataFrame(columns)

    def truth_frame(self) -> pd.DataFrame:
        """The truth kept beside the log (degrees, deg/s; E and Q normalised; efforts as cancelled).

        Returns
        -------
        pandas.DataFrame
        """
        columns = {
            "time_s": self.time,
            "true_rate_deg_s": self.rate / DEG,
            "true_case_angle_deg": self.case_angle / DEG,
            "true_pattern_angle_deg": self.pattern_angle / DEG,
            "energy": self.energy,
            "quadrature": self.quadrature,
        }
        if self.true_efforts is not None:
            columns["true_amplitude_control_per_s"] = self.true_efforts[:, 0]
            columns["true_quadrature_control_per_s"] = self.true_efforts[:, 1]
        if self.virtual_angle is not None:
            columns["virtual_angle_deg"] = self.virtual_angle / DEG
        return pd.DataFrame(columns)


def rng_from_seed(seed: int) -> np.random.Generator:
    """The simulator's generator for a user's seed, or one clear InputError.

    Parameters
    ----------
    seed : int
        A non-negative integer below 2**63.

    Returns
    -------
    numpy.random.Generator
    """
    _check_seed(seed)
    return np.random.default_rng(seed)


def _check_seed(seed) -> None:
    if isinstance(seed, bool) or not isinstance(seed, (int, np.integer)) or not 0 <= seed < 2**63:
        raise InputError(f"--seed must be a non-negative integer below 2**63, got {seed!r}")


@dataclass(frozen=True, eq=False)
class SimulationSpec:
    """One simulated run, checked where it is made: everything :func:`simulate` takes but the generator.

    Parameters
    ----------
    params, profile, duration, sample_rate, reference, controls, model, theta0, quadrature_ratio
        As for :func:`simulate` (``profile``, ``reference`` and ``controls`` get their defaults).
    table_noise, substeps, seed, temperature, efforts, virtual_rate
        As for :func:`simulate`.

    Raises
    ------
    InputError
        One line for the first bad setting, before any work.
    """

    params: GyroParameters
    profile: Profile | None = None
    duration: float = 60.0
    sample_rate: float = 500.0
    reference: ReferenceSegments | None = None
    controls: ControlLoops | None = None
    model: str = "averaged"
    theta0: float = 0.0
    quadrature_ratio: float = 0.0
    table_noise: float = 0.0
    substeps: int | None = None
    seed: int | None = None
    temperature: TemperatureProfile | None = None
    efforts: bool = False
    virtual_rate: Profile | None = None

    def __post_init__(self):
        put = object.__setattr__
        put(self, "profile", self.profile or ConstantRate(180.0 * DEG))
        put(self, "reference", self.reference or ReferenceSegments(None))
        put(self, "controls", self.controls or ControlLoops())
        if self.seed is not None:
            _check_seed(self.seed)
        put(self, "duration", validate.finite("duration", self.duration, high=MAX_DURATION))
        put(self, "sample_rate", validate.finite("sample rate", self.sample_rate, high=MAX_SAMPLE_RATE))
        if not (self.duration > 0 and self.sample_rate > 0):
            raise InputError(
                f"duration and sample rate must be positive, got {self.duration:g} s and {self.sample_rate:g} Hz"
            )
        put(self, "theta0", validate.finite("theta0", self.theta0, low=-4 * np.pi, high=4 * np.pi))
        put(self, "quadrature_ratio", validate.finite("quadrature ratio", self.quadrature_ratio, low=0.0, high=0.999))
        put(self, "table_noise", validate.finite("table noise", self.table_noise, low=0.0, high=np.pi))
        if self.model not in ("averaged", "fast"):
            raise InputError(f"model must be 'averaged' or 'fast', got {self.model!r}")
        if self.params.forcer_gain_asymmetry != 0.0 and self.controls.amplitude != "loop":
            raise InputError(
                "forcer_gain_asymmetry acts through the amplitude loop: simulate it with amplitude control 'loop' "
                "(--amplitude-control loop); ideal control applies no force"
            )
        if not isinstance(self.efforts, (bool, np.bool_)):
            raise InputError(f"efforts must be True or False, got {self.efforts!r}")
        if self.virtual_rate is not None and not isinstance(self.virtual_rate, Profile):
            raise InputError(f"the virtual rate must be a rate profile, got {self.virtual_rate!r:.60}")
        if self.n < 2:
            raise InputError("duration times sample rate gives fewer than two samples")
        if self.temperature is not None:
            put(self, "temperature", self.temperature.over(self.duration))
            for extreme in self.temperature.extremes(self.grid):
                self.params.at_temperature(extreme)  # refuses coefficients that make the damping absurd there

    @property
    def n(self) -> int:
        """Number of samples, round(duration * sample_rate) + 1."""
        return int(round(self.duration * self.sample_rate)) + 1

    @property
    def grid(self) -> SampleGrid:
        """The sample times, i / sample_rate (:func:`cvgnav.averaged.time_grid`'s values)."""
        return SampleGrid(self.n, self.sample_rate)

    @property
    def settings(self) -> dict:
        """The settings record of the ``.sim.json`` (efforts and virtual rate only when asked)."""
        out = {
            "model": self.model,
            "profile": self.profile.describe(),
            "duration_s": float(self.duration),
            "sample_rate_hz": float(self.sample_rate),
            "reference": self.reference.describe(),
            "amplitude_control": self.controls.amplitude,
            "quadrature_control": self.controls.quadrature,
            "theta0_deg": float(self.theta0 / DEG),
            "seed": self.seed,
        }
        optional = (("temperature", self.temperature), ("efforts", self.efforts), ("virtual_rate", self.virtual_rate))
        out.update({key: True if value is True else value.describe() for key, value in optional if value})
        return out


class _NoiseStreams:
    """One generator per noise source (``counts[i]`` normals each), each starting where one drawing them in turn had it.

    :meth:`finish` leaves ``rng`` where a whole run left it (skipping a last source the model does not draw).
    """

    def __init__(self, rng: np.random.Generator, counts: list[int], drawn: list[bool]):
        self.rng, self.counts, self.drawn = rng, counts, drawn
        self.last = max((i for i, c in enumerate(counts) if c), default=-1)
        work = copy.deepcopy(rng)
        self.generators = []
        for i, count in enumerate(counts):
            self.generators.append(copy.deepcopy(work) if count else None)
            if i < self.last:
                _skip_normals(work, count)

    def normals(self, source: int, shape) -> np.ndarray:
        return self.generators[source].standard_normal(shape)

    def finish(self) -> None:
        if self.last >= 0:
            last = self.generators[self.last]
            if not self.drawn[self.last]:
                _skip_normals(last, self.counts[self.last])
            self.rng.bit_generator.state = last.bit_generator.state


def _skip_normals(rng: np.random.Generator, count: int) -> None:
    for i0 in range(0, count, 1 << 20):
        rng.standard_normal(min(1 << 20, count - i0))


def _model_blocks(spec: SimulationSpec, streams: _NoiseStreams) -> Iterator[tuple[int, dict]]:
    """(first sample, true and measured slow states and raw efforts) from the model, block by block."""
    params, grid, virtual = spec.params, spec.grid, spec.virtual_rate
    temperature_of_t = None if spec.temperature is None else spec.temperature.temperature
    if spec.model == "averaged":
        arw = None
        if params.angle_random_walk > 0:
            k = params.bryan_factor

            def arw(i0, i1):
                steps = np.diff(grid.times(i0, i1 + 1))
                return params.angle_random_walk * np.sqrt(steps) * streams.normals(_ARW, i1 - i0) * (-k)

        q0 = 2.0 * spec.quadrature_ratio / (1.0 + spec.quadrature_ratio**2)
        blocks = averaged.run_blocks(
            params, spec.profile.angle, grid, controls=spec.controls, theta0=spec.theta0, energy0=1.0, quadrature0=q0,
            arw_increments=arw, substeps=spec.substeps, temperature_of_t=temperature_of_t, virtual=virtual,
        )  # fmt: skip
        for start, states in blocks:
            theta, energy, quad = states[:, 0], states[:, 1], states[:, 2]
            cols = {"theta": theta, "energy": energy, "quadrature": quad}
            cols["measured"] = measured_pattern_angle(theta, energy, quad, params)
            if spec.efforts:
                t = grid.times(start, start + states.shape[0])
                temp = (
                    np.full(t.shape, params.reference_temperature) if temperature_of_t is None else temperature_of_t(t)
                )
                vrate = None if virtual is None else virtual.rate(t)
                cols["efforts"] = averaged.loop_efforts(params, spec.controls, states, temp, vrate)
            yield start, cols
        return
    from cvgnav import fast  # the fast-variable model (issue 5)

    blocks = fast.run_blocks(
        params, spec.profile, grid, controls=spec.controls, theta0=spec.theta0, quadrature_ratio=spec.quadrature_ratio,
        rng=streams.generators[_ARW], temperature_of_t=temperature_of_t, progress=True, virtual=virtual,
    )  # fmt: skip
    column = fast.OUTPUT_COLUMNS.index
    for start, samples in blocks:
        cols = {"theta": samples[:, column("true_theta")], "energy": samples[:, column("true_energy")]}
        cols["quadrature"] = samples[:, column("true_quadrature")]
        cols["measured"] = samples[:, column("theta")]
        if spec.efforts:
            cols["efforts"] = samples[:, [column("amplitude_gain"), column("quadrature_gain")]]
        yield start, cols


def _fast_cycles(spec: SimulationSpec) -> int:
    from cvgnav import fast

    return fast.cycle_count(spec.params, float(spec.grid.times(spec.n - 1, spec.n)[0]))


def _log_blocks(spec: SimulationSpec, rng: np.random.Generator) -> Iterator[dict]:
    """The run's columns (SimulationResult fields), block by block, with the noise of each source in turn."""
    params, n, profile, virtual = spec.params, spec.n, spec.profile, spec.virtual_rate
    counts = [
        (n - 1) if spec.model == "averaged" else (0 if params.angle_random_walk == 0 else _fast_cycles(spec)),
        n if params.readout_noise > 0 else 0,
        n if spec.table_noise > 0 else 0,
        2 * n if spec.efforts and params.effort_noise > 0 else 0,
    ]
    streams = _NoiseStreams(rng, counts, [params.angle_random_walk > 0, True, True, True])
    gain = 1.0 + params.actuator_gain_error
    ideal = [mode == "ideal" for mode in (spec.controls.amplitude, spec.controls.quadrature)]
    theta_m0 = None
    for start, cols in _model_blocks(spec, streams):
        m = cols["theta"].shape[0]
        t = spec.grid.times(start, start + m)
        if theta_m0 is None:
            theta_m0 = float(cols["measured"][0])
        beta = None if virtual is None else np.asarray(virtual.angle(t), dtype=float)
        gyro, logged = indicated_angle(cols["measured"], theta_m0, params, streams.generators[_READOUT], beta)
        case = np.asarray(profile.angle(t), dtype=float)
        table = case.copy()
        if spec.table_noise > 0:
            table = table + spec.table_noise * streams.normals(_TABLE, m)
        table[~spec.reference.mask(t)] = np.nan
        out = {
            "time": t, "rate": profile.rate(t), "case_angle": case, "pattern_angle": cols["theta"],
            "energy": cols["energy"], "quadrature": cols["quadrature"], "gyro_angle": gyro,
            "measured_pattern_angle": logged, "table_angle": table,
        }  # fmt: skip
        if spec.temperature is not None:
            out["temperature"] = spec.temperature.temperature(t)
        if spec.efforts:
            # an ideal loop commands (1 + g) times the rate it cancels; a PI loop's output already does
            raw = np.array(cols["efforts"], dtype=float)
            logged_efforts = raw.copy()
            for col in (0, 1):
                if ideal[col] and gain != 1.0:
                    logged_efforts[:, col] *= gain
            out["true_efforts"] = logged_efforts / gain if gain != 1.0 else raw
            if params.effort_noise > 0:
                logged_efforts += params.effort_noise * streams.normals(_EFFORT, (m, 2))
            out["efforts"] = logged_efforts
        if virtual is not None:
            out["virtual_rate"], out["virtual_angle"] = np.asarray(virtual.rate(t), dtype=float), beta
        if spec.efforts or virtual is not None:
            half = 0.5 / spec.sample_rate
            still = (profile.angle(t - half) == case) & (profile.angle(t + half) == case)
            out["stationary"] = still.astype(np.int8)
        yield out
    streams.finish()


def simulate_blocks(
    spec: SimulationSpec, *, rng: np.random.Generator, block_rows: int = BLOCK_ROWS
) -> Iterator[SimulationResult]:
    """The run of ``spec`` in frames of ``block_rows`` rows, in bounded memory, any duration.

    Parameters
    ----------
    spec : SimulationSpec
        The run.
    rng : numpy.random.Generator
        The only source of randomness, as for :func:`simulate` (left where a
        whole run leaves it once the last block is out).
    block_rows : int
        Rows per frame (the last one may be shorter).

    Yields
    ------
    SimulationResult
        The rows of one block, numbers identical to :func:`simulate`'s for
        the same generator state, whatever ``block_rows``.
    """
    if isinstance(block_rows, bool) or not isinstance(block_rows, (int, np.integer)) or block_rows < 1:
        raise InputError(f"block_rows must be a positive integer, got {block_rows!r}")
    pending: list[dict] = []
    have = 0
    for cols in _log_blocks(spec, rng):
        m, pos = cols["time"].shape[0], 0
        while pos < m:
            take = min(block_rows - have, m - pos)
            pending.append({key: value[pos : pos + take] for key, value in cols.items()})
            have, pos = have + take, pos + take
            if have == block_rows:
                yield SimulationResult(params=spec.params, settings=spec.settings, **_joined(pending))
                pending, have = [], 0
    if have:
        yield SimulationResult(params=spec.params, settings=spec.settings, **_joined(pending))


def _joined(pieces: list[dict]) -> dict:
    if len(pieces) == 1:
        return pieces[0]
    return {key: np.concatenate([piece[key] for piece in pieces]) for key in pieces[0]}


def simulate_to(
    path: str | Path,
    spec: SimulationSpec,
    *,
    rng: np.random.Generator,
    into: OutputSet | None = None,
    force: bool = False,
    protect: Iterable[str | Path] = (),
    block_rows: int = BLOCK_ROWS,
) -> list[Path]:
    """Simulate and write the log, its truth file (chunk by chunk) and then its ``.sim.json``.

    The streamed counterpart of ``cvgnav.outputs.write_log(simulate(...))``:
    the same files with the same numbers, in memory set by ``block_rows``.

    Parameters
    ----------
    path : str or Path
        The log (.csv or .parquet); the sidecars go beside it (``cvgnav.outputs.log_outputs``).
    spec : SimulationSpec
        The run.
    rng : numpy.random.Generator
        The only source of randomness.
    into : cvgnav.outputs.OutputSet, optional
        A set that declares the three files; else they are a set of their own
        (whole or absent either way).
    force : bool
        Replace existing files (ignored with ``into``).
    protect : iterable of str or Path
        Inputs never to be written over (ignored with ``into``).
    block_rows : int
        Rows simulated and written at a time.

    Returns
    -------
    list of Path
        The log, its ``.sim.json`` and its truth file.
    """
    from cvgnav.logio import SIDECAR_FORMAT, sidecar_paths
    from cvgnav.outputs import OutputSet, TableWriter, log_outputs, write_json

    path = Path(path)
    meta_path, truth_path = sidecar_paths(path)
    meta = {"format": SIDECAR_FORMAT, "log": path.name, "gyro": spec.params.to_dict(), "settings": spec.settings}
    with contextlib.ExitStack() as stack:
        if into is None:
            into = stack.enter_context(OutputSet(log_outputs(path), force=force, protect=protect))
        with TableWriter(path, into=into) as log, TableWriter(truth_path, into=into) as truth:
            for block in simulate_blocks(spec, rng=rng, block_rows=block_rows):
                log.write(block.to_frame())
                truth.write(block.truth_frame())
        write_json(meta, meta_path, into=into)
    return [path, meta_path, truth_path]


def simulate(
    params: GyroParameters,
    profile: Profile | None = None,
    *,
    duration: float = 60.0,
    sample_rate: float = 500.0,
    reference: ReferenceSegments | None = None,
    rng: np.random.Generator,
    controls: ControlLoops | None = None,
    model: str = "averaged",
    theta0: float = 0.0,
    quadrature_ratio: float = 0.0,
    table_noise: float = 0.0,
    substeps: int | None = None,
    seed: int | None = None,
    temperature: TemperatureProfile | None = None,
    efforts: bool = False,
    virtual_rate: Profile | None = None,
) -> SimulationResult:
    """Simulate the gyro on a turntable, in memory (up to :data:`MAX_SAMPLES`; :func:`simulate_to` streams).

    Parameters
    ----------
    params : GyroParameters
        The gyro (truth).
    profile : Profile, optional
        Table rate profile; default a constant 180 deg/s.
    duration : float
        Length of the run, s (up to ``cvgnav.temperature.MAX_DURATION``).
    sample_rate : float
        Log rate, Hz (up to :data:`MAX_SAMPLE_RATE`).
    reference : ReferenceSegments, optional
        Where the table angle is logged; default the whole run.
    rng : numpy.random.Generator
        The only source of randomness (random walk, readout noise, table noise, effort noise).
    controls : ControlLoops, optional
        Amplitude and quadrature control (default both ideal).
    model : {"averaged", "fast"}
        Slow-variable model, or the fast-variable pendulum with its readout.
    theta0 : float
        Pattern angle at t = 0, rad.
    quadrature_ratio : float
        Initial q/a (ignored with ideal quadrature control), in [0, 1).
    table_noise : float
        White noise of the table reference angle, rad.
    substeps : int, optional
        RK4 substeps per sample of the averaged model.
    seed : int, optional
        Recorded in ``settings`` only (checked: a non-negative integer); the
        randomness comes from ``rng``.
    temperature : TemperatureProfile, optional
        Resonator temperature; logged as ``temperature_c``. Default: the
        gyro's reference temperature, not logged.
    efforts : bool
        Log the loops' efforts (``amplitude_control_per_s``,
        ``quadrature_control_per_s``) and ``stationary`` (docs/error_model.md 8).
    virtual_rate : Profile, optional
        A commanded virtual precession of the pattern (rate in rad/s of
        pattern): logged as ``virtual_rate_deg_s`` with ``stationary``, its
        angle removed from the indicated angle.

    Returns
    -------
    SimulationResult
    """
    spec = SimulationSpec(
        params, profile, duration=duration, sample_rate=sample_rate, reference=reference, controls=controls,
        model=model, theta0=theta0, quadrature_ratio=quadrature_ratio, table_noise=table_noise, substeps=substeps,
        seed=seed, temperature=temperature, efforts=efforts, virtual_rate=virtual_rate,
    )  # fmt: skip
    if spec.n > MAX_SAMPLES:
        raise InputError(f"{spec.n} samples is more than this simulator holds in memory ({MAX_SAMPLES})")
    whole: dict[str, np.ndarray] = {}
    start = 0
    for cols in _log_blocks(spec, rng):
        m = cols["time"].shape[0]
        for key, value in cols.items():
            if key not in whole:
                whole[key] = np.empty((spec.n, *value.shape[1:]), dtype=value.dtype)
            whole[key][start : start + m] = value
        start += m
    return SimulationResult(params=spec.params, settings=spec.settings, **whole)
