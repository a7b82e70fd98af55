r"""The gyro-error model as a block that you augment into your own filterpy filter's state.

:class:`GyroBlock` is the filter of :mod:`cvgnav.ekf_model` taken apart into
the pieces a navigation engineer assembles a filter from, in filterpy's
vocabulary: the state names, the prior ``x0``/``P0``, the transition ``F``
and process noise ``Q`` over a step (dt, theta0 -> theta1), the measurement
function ``h`` with its Jacobian ``H`` for a reference angle, the noise
``R`` of a reference with its own sigma, and the corrected angle. The maths
are :mod:`cvgnav.ekf_process` and :mod:`cvgnav.ekf_measure`, the functions
the compiled kernel runs, so a filterpy filter built from the block alone
gives :func:`cvgnav.ekf_run.run_filter`'s numbers (``tests/test_nav_block.py``:
to 1e-9).

Placement
    The block sits at ``offset`` in the user's state (``GyroBlock(model,
    offset=2)`` or ``block.at(2)``): every method that takes a state ``x``
    reads the block's part ``x[offset:offset + dim]`` of it, every row it
    returns is as long as the state it was given, and :func:`block_diag` and
    :meth:`GyroBlock.place` assemble the bigger ``F`` and ``Q``. The block's
    process reads only its own part; where the user's measurement involves
    the gyro (the gyro's indicated angle alpha_g of a vehicle whose heading
    psi is a state), the block supplies the gyro's error term:

    .. math::

        \alpha_g = \psi + h_b(x_b; \theta, \psi) + v_r,\qquad
        \frac{\partial \alpha_g}{\partial \psi} = 1 + \frac{\partial h_b}{\partial \alpha_T}

    with :meth:`GyroBlock.h`, :meth:`GyroBlock.H` and
    :meth:`GyroBlock.dh_dreference` (s, the scale-factor error, when the
    model has it; 0 otherwise) and R = sigma_r^2 (:meth:`GyroBlock.R` with
    ``reference_sigma=0``).

Shapes
    filterpy's ``ExtendedKalmanFilter`` starts with a column state (n, 1);
    :meth:`GyroBlock.x0` gives one. Every method accepts a column or a 1-D
    state, and :meth:`GyroBlock.hx` returns (1, 1) for a column and (1,) for
    a 1-D state: filterpy computes ``x + K @ (z - hx(x))``, and a (1,)
    residual against a column ``x`` would broadcast into an (n, n) state.

Linearity
    Without the Bryan-factor and scale-factor errors the process is linear
    in the state (:attr:`GyroBlock.linear`): filterpy's ``predict()``
    (x = F x) is then exact. With either, set ``x`` to :meth:`GyroBlock.fx`
    (override ``predict_x``) as :class:`cvgnav.filterpy_ekf.GyroErrorEkf`
    does. ``Q`` depends on the state (the pattern-angle input noise scales
    with (c, s)): evaluate ``F`` and ``Q`` at the estimate before the step.

What the block leaves to the user
    The states measured by other log columns (the efforts' and the
    stationary rows' :attr:`cvgnav.ekf_states.StateSpec.automatic` states)
    are refused: the block measures the gyro against a reference angle, and a
    vehicle filter knows its stops itself (a zero-rate update of its own
    state, ``experiments/heading_filter.py``). The innovation gate (:func:`cvgnav.ekf_measure.innovation_gate` with
    ``model.gate_threshold``), the lock-in flag and the dropout bridge's
    edge rates (``edges`` of :meth:`GyroBlock.linearize`) are the compiled
    filter's; a filter built from the block does what its author writes.
"""

from __future__ import annotations

import numpy as np

from cvgnav.ekf_measure import measurement, output, output_moments
from cvgnav.ekf_model import EkfModel
from cvgnav.ekf_process import linearize
from cvgnav.errors import InputError

__all__ = ["GyroBlock", "block_diag"]

NONLINEAR_PROCESS_STATES = ("bryan_factor_error", "scale_factor_error")
"""States that make the process nonlinear in the state (filterpy's x = F x is then not exact)."""


def block_diag(*blocks: np.ndarray) -> np.ndarray:
    """Square matrices on the diagonal of one matrix (an ``F`` or ``Q`` of blocks), zeros elsewhere.

    Parameters
    ----------
    *blocks : ndarray, shape (n_i, n_i)
        The diagonal blocks, in state order.

    Returns
    -------
    ndarray, shape (sum n_i, sum n_i)
    """
    mats = [np.atleast_2d(np.asarray(b, float)) for b in blocks]
    if any(m.ndim != 2 or m.shape[0] != m.shape[1] for m in mats):
        raise InputError("block_diag takes square matrices")
    n = sum(m.shape[0] for m in mats)
    out = np.zeros((n, n))
    i = 0
    for m in mats:
        out[i : i + m.shape[0], i : i + m.shape[0]] = m
        i += m.shape[0]
    return out


class GyroBlock:
    """The gyro-error model as a block of a bigger filterpy state (module notes).

    Parameters
    ----------
    model : EkfModel
        The filter's model of the gyro (:meth:`cvgnav.ekf_model.EkfModel.from_settings`).
    offset : int
        Position of the block's first state in the user's state vector.

    Attributes
    ----------
    model : EkfModel
        The model.
    offset : int
        The block's first position.

    Examples
    --------
    A heading psi augmented with the gyro's states; at each sample the
    gyro's indicated angle is a measurement of psi plus the gyro's error:

    >>> import numpy as np
    >>> from cvgnav.ekf_model import EkfModel, EkfSettings
    >>> from cvgnav.nav_block import GyroBlock, block_diag
    >>> model = EkfModel.from_settings(EkfSettings(), bryan_factor=0.38, readout_noise=1e-3)
    >>> gyro = GyroBlock(model, offset=1)
    >>> gyro.names
    ('angle_error', 'damping_mismatch_cos', 'damping_mismatch_sin', 'drift')
    >>> x = np.vstack([[[0.0]], gyro.x0()])  # (5, 1): psi, then the block
    >>> F = block_diag(np.eye(1), gyro.F(0.01, 0.0, 0.02, x))
    >>> H = gyro.H(x, 0.02) + np.eye(1, 5)  # d alpha_g / dx: psi and the block's angle error
    >>> H
    array([[1., 1., 0., 0., 0.]])
    """

    def __init__(self, model: EkfModel, offset: int = 0):
        if not isinstance(model, EkfModel):
            raise InputError(f"GyroBlock needs an EkfModel, got {type(model).__name__}")
        if int(offset) != offset or offset < 0:
            raise InputError(f"the block's offset must be a non-negative integer, got {offset!r}")
        logged = [spec.name for spec in model.states if getattr(spec, "automatic", False)]
        if logged:
            raise InputError(
                f"GyroBlock models the reference comparison only; {', '.join(logged)} are measured by log columns"
                " (efforts, stationary rows) in the compiled filter: build the model with those switched off"
            )
        self.model = model
        self.offset = int(offset)

    # --- layout --------------------------------------------------------------------------------
    @property
    def dim(self) -> int:
        """Number of the block's states n."""
        return self.model.dim

    @property
    def names(self) -> tuple[str, ...]:
        """The block's state names, in order (:data:`cvgnav.ekf_states.STATES`)."""
        return self.model.state_names

    @property
    def slice(self) -> slice:
        """The block's positions in the user's state."""
        return slice(self.offset, self.offset + self.dim)

    @property
    def linear(self) -> bool:
        """Whether the process is linear in the state (filterpy's x = F x exact; module notes)."""
        return not any(self.model.index(name) >= 0 for name in NONLINEAR_PROCESS_STATES)

    def at(self, offset: int) -> GyroBlock:
        """The same block placed at another offset.

        Parameters
        ----------
        offset : int
            Position of the block's first state.

        Returns
        -------
        GyroBlock
        """
        return GyroBlock(self.model, offset)

    def part(self, x: np.ndarray) -> np.ndarray:
        """The block's part of a state, 1-D, shape (n,) (a copy).

        Parameters
        ----------
        x : ndarray, shape (m,) or (m, 1)
            The user's state (m >= offset + n), SI.

        Returns
        -------
        ndarray, shape (n,)
        """
        flat = np.asarray(x, float).reshape(-1)
        if flat.shape[0] < self.offset + self.dim:
            raise InputError(
                f"a state of {flat.shape[0]} values has no gyro block at {self.offset}..{self.offset + self.dim - 1}"
            )
        return flat[self.slice].copy()

    def place(self, big: np.ndarray, block: np.ndarray) -> np.ndarray:
        """Write a block matrix (or row, or vector) into the user's one at the block's positions, in place.

        Parameters
        ----------
        big : ndarray, shape (m, m), (1, m), (m,) or (m, 1)
            The user's matrix, row or vector; overwritten at the block's positions.
        block : ndarray, shape (n, n), (1, n), (n,) or (n, 1)
            The block's matrix, row or vector, shaped as ``big``.

        Returns
        -------
        ndarray
            ``big``.
        """
        s = self.slice
        if big.ndim == 2 and big.shape[0] == big.shape[1] and block.shape == (self.dim, self.dim):
            big[s, s] = block
        elif big.ndim == 2 and big.shape[0] == 1:
            big[0, s] = np.asarray(block).reshape(-1)
        else:
            big[s] = np.asarray(block).reshape(big[s].shape)
        return big

    # --- prior -----------------------------------------------------------------------------------
    def x0(self, x0: np.ndarray | None = None) -> np.ndarray:
        """The block's prior state as filterpy's column, shape (n, 1), SI.

        Parameters
        ----------
        x0 : ndarray, shape (n,), optional
            A prior state (a saved calibration: :func:`cvgnav.calibration.filter_prior`); default zeros.

        Returns
        -------
        ndarray, shape (n, 1)
        """
        return self.model.prior(x0, None)[0][:, None]

    def P0(self, P0: np.ndarray | None = None) -> np.ndarray:
        """The block's prior covariance, shape (n, n), SI.

        Parameters
        ----------
        P0 : ndarray, shape (n, n), optional
            A prior covariance; default the model's (:meth:`EkfModel.initial_covariance`).

        Returns
        -------
        ndarray, shape (n, n)
        """
        return self.model.prior(None, P0)[1]

    # --- process -----------------------------------------------------------------------------------
    def linearize(
        self,
        x: np.ndarray,
        dt: float,
        theta0: float,
        theta1: float,
        edges: tuple[float, float, float, float] | None = None,
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """The block's step in one evaluation: f(x_b), F and Q (:func:`cvgnav.ekf_process.linearize`).

        Parameters
        ----------
        x : ndarray, shape (m,) or (m, 1)
            The user's state before the step (the block's part is read), SI.
        dt : float
            Step, s (> 0).
        theta0, theta1 : float
            The gyro's measured pattern angle at both ends of the step, rad.
        edges : (float, float, float, float), optional
            The dropout bridge's edge rates (:func:`cvgnav.ekf_process.linearize`).

        Returns
        -------
        f : ndarray, shape (n,)
            The block's part after the step.
        F : ndarray, shape (n, n)
            d f / d x_b.
        Q : ndarray, shape (n, n)
            The block's process noise, SI units squared.
        """
        if not dt > 0:
            raise InputError(f"the step must be positive, got dt = {dt}")
        f, F, _, Q = linearize(self.part(x), dt=dt, theta0=theta0, theta1=theta1, model=self.model, edges=edges)
        return f, F, Q

    def fx(self, x: np.ndarray, dt: float, theta0: float, theta1: float) -> np.ndarray:
        """The block's process f(x_b) over a step, shape (n,).

        Parameters
        ----------
        x, dt, theta0, theta1
            As in :meth:`linearize`.

        Returns
        -------
        ndarray, shape (n,)
        """
        return self.linearize(x, dt, theta0, theta1)[0]

    def F(self, dt: float, theta0: float, theta1: float, x: np.ndarray | None = None) -> np.ndarray:
        """The block's transition (Jacobian) over a step, shape (n, n).

        Parameters
        ----------
        dt, theta0, theta1
            As in :meth:`linearize`.
        x : ndarray, shape (m,) or (m, 1), optional
            The estimate before the step; needed only by a nonlinear block
            (:attr:`linear`); default the block's prior mean.

        Returns
        -------
        ndarray, shape (n, n)
        """
        if x is None and not self.linear:
            raise InputError("this block's F depends on the state: give F(dt, theta0, theta1, x)")
        return self.linearize(self._state(x), dt, theta0, theta1)[1]

    def Q(self, dt: float, theta0: float, theta1: float, x: np.ndarray) -> np.ndarray:
        """The block's process noise over a step at the estimate x, shape (n, n), SI units squared.

        Parameters
        ----------
        dt, theta0, theta1
            As in :meth:`linearize`.
        x : ndarray, shape (m,) or (m, 1)
            The estimate before the step (Q grows with (c, s): the
            pattern-angle input noise, :mod:`cvgnav.ekf_process`).

        Returns
        -------
        ndarray, shape (n, n)
        """
        return self.linearize(x, dt, theta0, theta1)[2]

    def _state(self, x):
        if x is None:
            return np.zeros(self.offset + self.dim)
        return x

    # --- measurement -----------------------------------------------------------------------------
    def h(self, x: np.ndarray, pattern_angle: float, reference: float = 0.0) -> float:
        """The gyro's error term h_b: indicated minus reference angle, without readout noise, rad.

        Parameters
        ----------
        x : ndarray, shape (m,) or (m, 1)
            The user's state, SI.
        pattern_angle : float
            The sample's measured pattern angle theta, rad; with the pickoff
            states, the one extrapolated from the samples before, whose noise
            is not this sample's (:mod:`cvgnav.ekf_pickoff_angle`).
        reference : float
            The reference angle alpha_T (table or heading), rad; read only
            with the scale-factor error.

        Returns
        -------
        float
            h_b = e (+ s alpha_T + (1 + s) pi(theta), :mod:`cvgnav.ekf_measure`).
        """
        return float(measurement(self.model, self.part(x), pattern_angle=pattern_angle, table_angle=reference)[0])

    def H(self, x: np.ndarray, pattern_angle: float, reference: float = 0.0) -> np.ndarray:
        """dh_b/dx as a row as long as the user's state, zeros outside the block, shape (1, m).

        Parameters
        ----------
        x, pattern_angle, reference
            As in :meth:`h`.

        Returns
        -------
        ndarray, shape (1, m)
        """
        m = np.asarray(x).reshape(-1).shape[0]
        _, Hb = measurement(self.model, self.part(x), pattern_angle=pattern_angle, table_angle=reference)
        return self.place(np.zeros((1, m)), Hb)

    def dh_dreference(self, x: np.ndarray) -> float:
        """The derivative d h_b / d alpha_T: s with the scale-factor error, else 0 (module notes).

        Parameters
        ----------
        x : ndarray, shape (m,) or (m, 1)
            The user's state, SI.

        Returns
        -------
        float
        """
        i = self.model.index("scale_factor_error")
        return float(self.part(x)[i]) if i >= 0 else 0.0

    def hx(self, x: np.ndarray, pattern_angle: float = 0.0, reference: float = 0.0) -> np.ndarray:
        """The ``Hx`` of filterpy for z = alpha_g - alpha_T: h_b, shaped to ``x`` (module notes).

        Parameters
        ----------
        x, pattern_angle, reference
            As in :meth:`h`.

        Returns
        -------
        ndarray, shape (1, 1) for a column state, (1,) for a 1-D state
        """
        value = self.h(x, pattern_angle, reference)
        return np.full((1, 1), value) if np.ndim(x) == 2 else np.array([value])

    def HJacobian(self, x: np.ndarray, pattern_angle: float = 0.0, reference: float = 0.0) -> np.ndarray:
        """The ``HJacobian`` of filterpy for z = alpha_g - alpha_T: :meth:`H`, shape (1, m).

        Parameters
        ----------
        x, pattern_angle, reference
            As in :meth:`h`.

        Returns
        -------
        ndarray, shape (1, m)
        """
        return self.H(x, pattern_angle, reference)

    def R(self, reference_sigma: float | None = None) -> np.ndarray:
        """Measurement noise of z = alpha_g - alpha_T: [[sigma_r^2 + sigma_ref^2]], rad^2.

        Parameters
        ----------
        reference_sigma : float, optional
            1 sigma of this reference (an external fix's own), rad; 0 for a
            measurement of the indicated angle alone; default the model's
            table noise.

        Returns
        -------
        ndarray, shape (1, 1)
        """
        sigma = self.model.table_noise if reference_sigma is None else float(reference_sigma)
        if not (np.isfinite(sigma) and sigma >= 0):
            raise InputError(f"a reference's sigma must be finite and >= 0, got {reference_sigma}")
        return np.array([[self.model.readout_noise**2 + sigma**2]])

    # --- output ----------------------------------------------------------------------------------
    def corrected_angle(self, x: np.ndarray, gyro_angle: float, pattern_angle: float) -> float:
        """The indicated angle with the block's estimated error removed, rad (alpha_g - e_hat for four states).

        Parameters
        ----------
        x : ndarray, shape (m,) or (m, 1)
            The user's state, SI.
        gyro_angle : float
            The sample's indicated angle alpha_g, rad.
        pattern_angle : float
            Its measured pattern angle, rad (with the pickoff states, as in :meth:`h`).

        Returns
        -------
        float
        """
        return float(output(self.model, self.part(x), gyro_angle=gyro_angle, pattern_angle=pattern_angle)[0])

    def corrected_angle_sigma(
        self,
        x: np.ndarray,
        P: np.ndarray,
        gyro_angle: float,
        pattern_angle: float,
        *,
        updated: bool,
        reference: float = 0.0,
    ) -> float:
        """1 sigma of the corrected minus the true angle, rad, for the block's own filter (z = alpha_g - alpha_T).

        Parameters
        ----------
        x : ndarray, shape (m,) or (m, 1)
            The user's state, SI.
        P : ndarray, shape (m, m)
            Its covariance (the block's part is read).
        gyro_angle, pattern_angle : float
            The sample's indicated and measured pattern angles, rad.
        updated : bool
            Whether this sample's reference was used (the output's error is
            then correlated with the update: :mod:`cvgnav.ekf_measure`).
        reference : float
            The sample's reference angle, rad (read with the scale-factor error).

        Returns
        -------
        float
        """
        s = self.slice
        Pb = np.asarray(P, float)[s, s]
        _, variance = output_moments(
            self.model,
            self.part(x)[None, :],
            Pb[None, :, :],
            gyro_angle=np.array([gyro_angle]),
            pattern_angle=np.array([pattern_angle]),
            table_angle=np.array([reference]),
            updated=np.array([bool(updated)]),
        )
        return float(np.sqrt(variance[0]))
