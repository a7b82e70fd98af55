"""The compiled online step: one sample through the whole-log kernel, in a few microseconds.

:class:`OnlineFilter` keeps the filter's state (x, P and the kernel's carried
scalars) and one-row input and output buffers, allocated once, and runs each
sample through :func:`cvgnav.ekf_kernel.run_kernel` on length-1 views of
them: the same compiled code as a whole-log :func:`cvgnav.ekf_run.run_filter`,
so a sample-by-sample run gives the whole log's numbers (``tests/test_online.py``:
to 1e-12; at a dropout, :func:`cvgnav.ekf_run.step`'s, the rate after the gap
being unknown online).

Why it is fast
    :func:`cvgnav.ekf_run.step` builds arrays, a :class:`~cvgnav.ekf_run.FilterRun`
    and a new :class:`~cvgnav.ekf_run.FilterState` per sample (130-220 us of
    CPU on the shared test machine; 3.4-3.9 us here, ``benchmarks/online_step.py``).
    Here one small compiled function (:func:`_online_step`, generated from the
    fields of the kernel's named tuples, so its packing is never written by
    hand) takes the sample's scalars and three preallocated buffers, builds the
    kernel's named tuples from views inside numba, calls the kernel natively
    and writes the carried scalars back. Python calls it through numba's
    public dispatcher, which types every argument at every call (about 0.1 us
    an array, 0.25 us a call over the compiled entry point it used to call
    directly, numba's internal API): hence three buffers, the state index
    compiled in. A sample costs the call, one kernel row and the corrected angle
    (``benchmarks/online_step.py``, one process, the loaded 2-core machine, with
    the temperature inputs: 4.1-4.3 us a sample, 1.11-1.16x the entry point; the
    same step from a compiled loop 3.0-3.1 us, so the Python call is about
    1.1 us; one row of ``run_kernel`` from a compiled loop alone 2.4 us against
    0.47-0.49 us a row for the whole-log kernel). The 2 us goal needs the
    kernel's loop body as a one-row function on a few packed arrays, which
    ``run_kernel`` loops over and this step calls (docs/heading_filter.md).

The first :class:`OnlineFilter` of a process compiles the step (a few
seconds; numba cannot cache generated code); the kernel it calls is cached.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

from cvgnav.ekf_kernel import (
    SCRATCH_MATRICES,
    SCRATCH_SCALARS,
    SCRATCH_VECTORS,
    WITHOUT_REFERENCE_COUNTING,
    KernelCarry,
    KernelInputs,
    KernelOutputs,
    allocate_outputs,
    filter_rows,
)
from cvgnav.ekf_measure import output_row
from cvgnav.ekf_model import EkfModel, KernelConstants, StateIndex
from cvgnav.ekf_pickoff_angle import pickoff_angles_into
from cvgnav.ekf_process import MAX_TRANSITION_ROWS
from cvgnav.ekf_run import FilterState, initial_state
from cvgnav.errors import InputError

__all__ = ["OnlineFilter"]

SAMPLE_FIELDS = (
    "t",
    "theta",
    "gyro",
    "table",
    "table_variance",
    "amplitude_effort",
    "quadrature_effort",
    "stationary",
    "temperature",
)
"""The per-row inputs :meth:`OnlineFilter.step` knows, in the kernel's names (``ekf_kernel.KernelInputs``)."""

_ROW_FIELDS = KernelInputs._fields
if not set(_ROW_FIELDS) <= set(SAMPLE_FIELDS):  # pragma: no cover - a new kernel input: teach step() about it
    raise ImportError(f"cvgnav.online does not know the kernel inputs {set(_ROW_FIELDS) - set(SAMPLE_FIELDS)}")


_TIME = KernelCarry._fields.index("time")


class _Layout:
    """Where everything of one model's online step lives in its buffers (module notes).

    ``work`` (float64, 1-D): the row's inputs, the scalar outputs, the carried
    scalars and the kernel constants; ``rows`` (float64, (m, n)): the (1, n)
    outputs, x, the process PSD and the output Jacobian's scratch, one row
    each, then P (n rows); ``flags`` (bool): the boolean outputs. The state
    index is written into the generated code as constants (it is part of
    :attr:`key`). The kernel's empty full-run fields are zero-length slices
    of ``rows`` (reshaped for the (0, n, n) ones); any other shape is a
    reshaped slice of ``work`` or ``flags``. Generated from the kernel's
    named tuples for a model of dim n: slices are cheap in numba, reshapes
    and arguments are not (each argument costs the dispatcher's typing at
    every call: three arrays, not five).
    """

    def __init__(self, model: EkfModel):
        n = model.dim
        self.dim = n
        self.outputs = {}  # name -> (buffer, position, per-row shape, expression)
        work_at, row_at, flag_at = len(_ROW_FIELDS), 0, 0
        template = allocate_outputs(1, n, keep_full=False)
        for name in KernelOutputs._fields:
            value = getattr(template, name)
            shape, size = value.shape, int(value.size)
            if value.dtype.kind != "b" and shape in ((0, n), (0, n, n)):
                expr = "rows[0:0]" if len(shape) == 2 else f"rows[0:0].reshape((0, {n}, {n}))"
                self.outputs[name] = (None, 0, shape, expr)
            elif value.dtype.kind != "b" and shape == (1, n):
                self.outputs[name] = ("rows", row_at, shape, f"rows[{row_at}:{row_at + 1}]")
                row_at += 1
            else:
                buffer, at = ("flags", flag_at) if value.dtype.kind == "b" else ("work", work_at)
                expr = f"{buffer}[{at}:{at + size}]" + ("" if len(shape) == 1 else f".reshape({shape!r})")
                self.outputs[name] = (buffer, at, shape, expr)
                if buffer == "flags":
                    flag_at += size
                else:
                    work_at += size
        self.template = template
        self.carried = work_at
        self.const = self.carried + len(KernelCarry._fields)
        self.const_kinds = [_kind(v) for v in model.kernel_constants()]
        # the outputs as allocate_outputs gives them, copied over the outputs before every row: the
        # kernel may write a field only where it is used (the extra innovations: NaN elsewhere)
        self.scalar_outputs = (len(_ROW_FIELDS), work_at)
        self.fresh = self.const + len(self.const_kinds)
        self.scalars = self.fresh + work_at - len(_ROW_FIELDS)
        self.ints = self.scalars + SCRATCH_SCALARS
        self.int_width = max(n, MAX_TRANSITION_ROWS)
        self.pickoff_angle = self.ints + 2 * self.int_width  # int64 viewed as float64 slots before it
        self.work_size = self.pickoff_angle + 1
        self.row_outputs = row_at
        self.x, self.psd, self.a = row_at, row_at + 1, row_at + 2
        self.fresh_rows = row_at + 3
        self.P = self.fresh_rows + row_at
        # the kernel loop's scratch (cvgnav.ekf_kernel.filter_rows): vectors and matrices in rows, the rest in work
        self.vectors = self.P + n
        self.matrices = self.vectors + SCRATCH_VECTORS
        self.row_count = self.matrices + SCRATCH_MATRICES * n
        self.flag_outputs = flag_at
        self.flag_size = max(2 * flag_at, 1)
        self.index = tuple(int(v) for v in model.state_index())

    def fill_fresh(self, work: np.ndarray, rows: np.ndarray, flags: np.ndarray) -> None:
        """Write the template outputs into the buffers' fresh copies (and the outputs themselves)."""
        for name, (buffer, at, _shape, _) in self.outputs.items():
            value = getattr(self.template, name)
            if buffer == "rows":
                rows[at] = rows[self.fresh_rows + at] = value[0]
            elif buffer == "work":
                size = value.size
                work[at : at + size] = value.ravel()
                fresh = self.fresh + at - self.scalar_outputs[0]
                work[fresh : fresh + size] = value.ravel()
            elif buffer == "flags":
                size = value.size
                flags[at : at + size] = flags[self.flag_outputs + at : self.flag_outputs + at + size] = value.ravel()

    @property
    def key(self) -> tuple:
        """What the generated code depends on."""
        return (self.dim, tuple(self.const_kinds), self.index)


def _kind(value) -> str:
    return "b" if isinstance(value, bool | np.bool_) else "i" if isinstance(value, int | np.integer) else "f"


def _cast(kind: str, expr: str) -> str:
    return {"b": f"({expr} != 0.0)", "i": f"int({expr})", "f": expr}[kind]


def _generate_step(layout: _Layout):
    """The compiled one-sample step of a layout, generated from the kernel's named tuples (module notes)."""
    L = layout
    time_at = L.carried + _TIME
    lines = [
        "def _online_step(" + ", ".join(SAMPLE_FIELDS) + ", work, rows, flags):",
        "    if not (math.isfinite(t) and math.isfinite(theta) and math.isfinite(gyro)):",
        "        return math.nan",
        f"    if not math.isnan(work[{time_at}]) and not t > work[{time_at}]:",
        "        return math.nan",
    ]
    lines += [f"    work[{k}] = {name}" for k, name in enumerate(_ROW_FIELDS)]
    first, last = L.scalar_outputs
    # the fresh outputs copied element by element: a slice copy may allocate, and the step runs without NRT
    lines += [
        f"    for k in range({last - first}):",
        f"        work[{first} + k] = work[{L.fresh} + k]",
        f"    for k in range({L.flag_outputs}):",
        f"        flags[k] = flags[{L.flag_outputs} + k]",
    ]
    row = ", ".join(f"work[{k}:{k + 1}]" for k in range(len(_ROW_FIELDS)))
    lines.append(f"    row = KernelInputs({row})")
    const = ", ".join(_cast(kind, f"work[{L.const + k}]") for k, kind in enumerate(L.const_kinds))
    index = ", ".join(str(k) for k in L.index)
    outputs = ", ".join(expr for *_, expr in L.outputs.values())
    carry = ", ".join(f"work[{L.carried + k}]" for k in range(len(KernelCarry._fields)))
    lines += [
        f"    const = KernelConstants({const})",
        f"    ix = StateIndex({index})",
        f"    x = rows[{L.x}]",
        f"    for k in range({L.row_outputs}):",
        f"        for j in range({L.dim}):",
        f"            rows[k, j] = rows[{L.fresh_rows} + k, j]",
        f"    out = KernelOutputs({outputs})",
        f"    carry = KernelCarry({carry})",
        "    gap = const.bridge_gap",
        "    th_m = row.theta",
        "    if ix.pickoff_error_cos >= 0:",
        f"        th_m = work[{L.pickoff_angle}:{L.pickoff_angle + 1}]",
        "        pickoff_angles_into(row.t, row.theta, carry, gap, th_m)",
        "    pickoff = th_m[0]",
        f"    P = rows[{L.P}:{L.P + L.dim}]",
        f"    vecs = rows[{L.vectors}:{L.matrices}]",
        f"    mats = rows[{L.matrices}:{L.row_count}].reshape(({SCRATCH_MATRICES}, {L.dim}, {L.dim}))",
        f"    small = work[{L.scalars}:{L.ints}]",
        f"    ints = work[{L.ints}:{L.pickoff_angle}].view(np.int64).reshape((2, {L.int_width}))",
        f"    new = filter_rows(row, const, ix, rows[{L.psd}], x, P, carry, False, out, work[0:0], work[0:0], th_m,",
        "                      mats, vecs, small, ints)",
    ]
    lines += [f"    work[{L.carried + k}] = new.{name}" for k, name in enumerate(KernelCarry._fields)]
    lines += [f"    angle, b = output_row(x, gyro, pickoff, const, ix, rows[{L.a}])", "    return angle"]
    namespace = {
        "math": math,
        "KernelCarry": KernelCarry,
        "KernelOutputs": KernelOutputs,
        "KernelInputs": KernelInputs,
        "KernelConstants": KernelConstants,
        "StateIndex": StateIndex,
        "filter_rows": filter_rows,
        "np": np,
        "output_row": output_row,
        "pickoff_angles_into": pickoff_angles_into,
    }
    exec(compile("\n".join(lines), "<cvgnav.online._online_step>", "exec"), namespace)  # noqa: S102
    return njit(**WITHOUT_REFERENCE_COUNTING)(namespace["_online_step"])  # views only: nothing to count


_COMPILED: dict[tuple, object] = {}  # layout key -> the compiled step


class OnlineFilter:
    """The filter one sample at a time, compiled, with the whole-log kernel's numbers (module notes).

    Parameters
    ----------
    model : EkfModel
        The filter's model (:meth:`cvgnav.ekf_model.EkfModel.from_settings`).
    x0, P0 : ndarray, optional
        Prior state (n,) and covariance (n, n), SI (:meth:`EkfModel.prior`); a
        saved calibration enters here (:func:`cvgnav.calibration.filter_prior`).
    state : FilterState, optional
        Continue from here instead (the end of a :func:`cvgnav.ekf_run.run_filter` pass);
        not with ``x0``/``P0``.

    Attributes
    ----------
    model : EkfModel
        The model.

    Examples
    --------
    >>> import numpy as np
    >>> from cvgnav.ekf_model import EkfModel, EkfSettings
    >>> from cvgnav.online import OnlineFilter
    >>> model = EkfModel.from_settings(EkfSettings(), bryan_factor=0.38, readout_noise=1e-3)
    >>> kf = OnlineFilter(model)
    >>> angle = kf.step(0.0, 0.1, -0.038, table_angle=0.1)
    >>> round(angle, 9), bool(kf.updated)
    (0.1, True)
    """

    def __init__(
        self,
        model: EkfModel,
        x0: np.ndarray | None = None,
        P0: np.ndarray | None = None,
        *,
        state: FilterState | None = None,
    ):
        if not isinstance(model, EkfModel):
            raise InputError(f"OnlineFilter needs an EkfModel, got {type(model).__name__}")
        if state is not None and (x0 is not None or P0 is not None):
            raise InputError("give either a prior (x0, P0) or a state to continue from, not both")
        state = state if state is not None else initial_state(model, x0, P0)
        n = model.dim
        if state.x.shape != (n,) or state.P.shape != (n, n):
            raise InputError(f"the state has shapes {state.x.shape} and {state.P.shape}, the model ({n},)")
        layout = _Layout(model)
        if layout.key not in _COMPILED:
            _COMPILED[layout.key] = _generate_step(layout)
        self.model = model
        self._layout = layout
        work = np.zeros(layout.work_size)
        work[layout.carried : layout.const] = [float(getattr(state, name)) for name in KernelCarry._fields]
        work[layout.const : layout.fresh] = [float(v) for v in model.kernel_constants()]
        rows = np.zeros((layout.row_count, n))
        rows[layout.x] = state.x
        rows[layout.psd] = model.process_psd()
        rows[layout.P : layout.P + n] = state.P
        self._work, self._rows = work, rows
        self._flags = np.zeros(layout.flag_size, np.bool_)
        layout.fill_fresh(work, rows, self._flags)
        self._buffers = (work, rows, self._flags)
        step = _COMPILED[layout.key]
        if not step.signatures:  # compile on copies: the warm-up sample must leave this filter untouched
            step(*(0.0,) * len(SAMPLE_FIELDS), *(np.copy(b) for b in self._buffers))
        self._entry = step  # numba's dispatcher: its one signature, typed at every call (public API)

    # --- the hot path ------------------------------------------------------------------------
    def step(
        self,
        time: float,
        gyro_angle: float,
        pattern_angle: float,
        table_angle: float = math.nan,
        *,
        table_sigma: float = math.nan,
        amplitude_effort: float = math.nan,
        quadrature_effort: float = math.nan,
        stationary: float = math.nan,
        temperature: float = math.nan,
    ) -> float:
        """Filter one sample: predict to ``time``, update where a reference is given; the corrected angle.

        Parameters
        ----------
        time : float
            s, later than the previous sample's.
        gyro_angle, pattern_angle : float
            alpha_g and the measured pattern angle theta, rad, finite.
        table_angle : float
            alpha_T, rad; NaN: no reference.
        table_sigma : float
            This reference's own 1 sigma, rad (an external fix's); NaN: the model's table noise.
        amplitude_effort, quadrature_effort : float
            The loops' logged efforts, 1/s and rad/s; NaN: not logged.
        stationary : float
            1 where the case is known not to turn; NaN or 0: not known.
        temperature : float
            The resonator's temperature, degC; NaN: not logged (the last one holds).

        Returns
        -------
        float
            The corrected angle, rad (:attr:`corrected_angle_sigma` its 1 sigma).
        """
        angle = self._entry(
            time,
            pattern_angle,
            gyro_angle,
            table_angle,
            table_sigma * table_sigma,
            amplitude_effort,
            quadrature_effort,
            stationary,
            temperature,
            *self._buffers,
        )
        if angle != angle:  # NaN: a refused sample (state untouched) or a numerical failure
            self._refuse(time, gyro_angle, pattern_angle)
        return angle

    def _refuse(self, time, gyro_angle, pattern_angle):
        for name, value in (("time", time), ("gyro angle", gyro_angle), ("pattern angle", pattern_angle)):
            if not math.isfinite(value):
                raise InputError(f"{name} must be finite, got {value}")
        last = float(self._work[self._layout.carried + _TIME])
        if math.isnan(last) or time > last:
            raise InputError("the corrected angle is not finite (a numerical failure of the filter)")
        raise InputError(f"time must increase: {time} after {last}")

    # --- what the last sample left ----------------------------------------------------------------
    def _field(self, name: str) -> np.ndarray:
        buffer, at, shape, _ = self._layout.outputs[name]
        if buffer == "rows":
            return self._rows[at]
        array = self._work if buffer == "work" else self._flags
        return array[at : at + int(np.prod(shape))].reshape(shape[1:])

    @property
    def x(self) -> np.ndarray:
        """Posterior state after the last sample, SI, shape (n,) (a copy)."""
        return self._rows[self._layout.x].copy()

    @property
    def P(self) -> np.ndarray:
        """Its covariance, shape (n, n) (a copy)."""
        L = self._layout
        return self._rows[L.P : L.P + L.dim].copy()

    @property
    def corrected_angle_sigma(self) -> float:
        """1 sigma of the last corrected angle, rad."""
        return math.sqrt(float(self._field("corrected_angle_variance")))

    @property
    def bias_rate(self) -> float:
        """The last sample's estimated rate error of the indicated angle, rad/s (DESIGN 5.2)."""
        return float(self._field("bias_rate"))

    @property
    def bias_rate_sigma(self) -> float:
        """Its 1 sigma, rad/s."""
        return math.sqrt(float(self._field("bias_rate_variance")))

    @property
    def innovation(self) -> float:
        """The last sample's table innovation y, rad; NaN where not updated."""
        return float(self._field("innovation"))

    @property
    def innovation_variance(self) -> float:
        """Its variance S, rad^2; NaN where not updated."""
        return float(self._field("innovation_variance"))

    @property
    def updated(self) -> bool:
        """Whether the last sample's reference was used."""
        return bool(self._field("updated"))

    @property
    def gated(self) -> bool:
        """Whether the last sample's reference was rejected by the innovation gate."""
        return bool(self._field("gated"))

    @property
    def lock_in(self) -> bool:
        """The last sample's lock-in flag."""
        return bool(self._field("lock_in"))

    def output(self, name: str) -> np.ndarray:
        """Any of the kernel's outputs of the last sample, by its name (:class:`cvgnav.ekf_kernel.KernelOutputs`).

        Parameters
        ----------
        name : str
            A field of ``KernelOutputs`` filled per row (not the full-run fields).

        Returns
        -------
        ndarray
            Its row (a copy), shape () or the field's per-row shape.
        """
        if name not in self._per_row():
            raise InputError(f"no per-row kernel output {name!r}; there are {', '.join(self._per_row())}")
        return self._field(name).copy()

    def _per_row(self):
        return [name for name, (_, _, shape, _) in self._layout.outputs.items() if shape[0]]

    def state(self) -> FilterState:
        """The filter's state after the last sample (to continue with :func:`cvgnav.ekf_run.run_filter`)."""
        L = self._layout
        carried = self._work[L.carried : L.const]
        return FilterState(
            x=self.x, P=self.P, **{name: float(v) for name, v in zip(KernelCarry._fields, carried, strict=True)}
        )
