"""Type stubs of :mod:`mpctune._core`, the compiled Rust core of mpctune (pyo3).

_Array arguments accept any real array-like (converted to float64); shapes, finiteness and
ranges are checked at the boundary: a bad argument raises ``ValueError`` (or ``TypeError`` for
a wrong type), naming the argument. The core's errors are ``ValueError`` subclasses of their
kind: :class:`ShapeError`, :class:`NumericalError`, else :class:`MpctuneError`. Arrays returned
are new float64 NumPy arrays.
"""

import os
from types import MappingProxyType
from typing import Any, ClassVar, Literal, Protocol, TypeAlias, final

import numpy as np
from numpy.typing import ArrayLike, NDArray

__all__ = [
    "BRANCH",
    "DEFAULT_POWER_EXPONENT",
    "DEFAULT_SUBSTEPS",
    "DISPERSION_FLOOR",
    "DISTURBANCE_RANK_TOL",
    "FORMAT_VERSION",
    "MAX_EXPONENT",
    "MAX_LENGTH",
    "MAX_MODEL_DIM",
    "MAX_QP_ITER_PER_VARIABLE",
    "MAX_STAGE_CONDITION",
    "MAX_SUBSTEPS",
    "MAX_THREADS",
    "MAX_WORKSPACE_ELEMENTS",
    "REACH_MARGIN",
    "SOFT_WEIGHT",
    "SYMMETRY_TOL",
    "SYM_TOL",
    "TARGET_RANK_TOL",
    "WORKSPACE",
    "Controller",
    "CovarianceTuning",
    "KalmanFilter",
    "LinearModel",
    "MovingSlide",
    "MpctuneError",
    "NumericalError",
    "ShapeError",
    "__version__",
    "_noop",
    "calibrate_phi",
    "closed_loop",
    "closed_loop_many",
    "measurement_noise",
]

__version__: str
#: Smallest diagonal entry of the filtered covariance ``C̃`` (1e-280): it stays normal.
DISPERSION_FLOOR: float
#: Version of every pickled payload (``__reduce__``) written by this build.
FORMAT_VERSION: int
# The core's constants (each written once, in Rust; the twin ``mpctune.reference`` reads them):
#: Largest exponent ``p`` of the power law (``mpc::tuning``).
MAX_EXPONENT: float
#: Default exponent of the ``"power"`` law (``mpc::tuning``).
DEFAULT_POWER_EXPONENT: float
#: Relative tolerance of the weights' symmetry/PSD checks, times ``max(1, max|Q|)``.
SYM_TOL: float
#: Largest ``(max L_ii / min L_ii)²`` of a Riccati stage ``Qu + BᵀPB`` (``mpc::solve::riccati``).
MAX_STAGE_CONDITION: float
#: The exact QP's iteration cap is ``MAX_QP_ITER_PER_VARIABLE · N · nu + 50``.
MAX_QP_ITER_PER_VARIABLE: int
#: Default weight ``ρ`` of the squared bound violations in the softened QP (§2.12).
SOFT_WEIGHT: float
#: Relative tolerance of the Kalman filter's symmetry/PSD checks of ``q``, ``r``, ``p0``.
SYMMETRY_TOL: float
#: Rank cut of the steady-state targets' pseudo-inverses, times the largest singular value.
TARGET_RANK_TOL: float
#: Rank cut of the Kalman filter's observability check of a disturbance model, times σ_max.
DISTURBANCE_RANK_TOL: float
#: Most ``f64`` workspace elements a controller allocates; a longer horizon is refused.
MAX_WORKSPACE_ELEMENTS: int
#: Largest ``nx`` or ``nu`` of a Python model.
MAX_MODEL_DIM: int
#: Largest ``substeps`` of one RK4 sample (``MovingSlide.simulate_step``, ``closed_loop``).
MAX_SUBSTEPS: int
#: RK4 sub-steps of ``MovingSlide.simulate_step`` (and ``closed_loop``) when ``substeps`` is
#: left out.
DEFAULT_SUBSTEPS: int
#: Largest ``threads`` of ``closed_loop_many``.
MAX_THREADS: int
#: The robot's workspace half-widths ``(x̄ [m], ȳ [m], ψ̄ [rad])`` (``robot::params``, DESIGN §3).
WORKSPACE: tuple[float, float, float]
#: Reach margin μ: ``√(L² − (P_iy − Y_i)²) ≥ μ L`` for every link over the workspace.
REACH_MARGIN: float
#: Largest length [m] accepted for ``rail_y``, ``link_length`` and the joint coordinates.
MAX_LENGTH: float
#: Branch signs ``σ_i`` of sliders 1..4 (1, 3 outboard to the left, 2, 4 to the right).
BRANCH: tuple[float, float, float, float]
_Payload: TypeAlias = dict[str, Any]

class MpctuneError(ValueError):
    """Base class of the errors mpctune raises for a rejected call (a ``ValueError``)."""

class ShapeError(MpctuneError):
    """An array argument has the wrong shape."""

class NumericalError(MpctuneError):
    """A numerical failure: a singular, ill-conditioned or non-finite intermediate result."""

_Array: TypeAlias = NDArray[np.float64]
_Log: TypeAlias = dict[str, _Array]

class _ModelProtocol(Protocol):
    """A model defined in Python: sizes, ``C`` and ``linearize(x, ts) -> (A_k, B_k)``."""

    @property
    def nx(self) -> int: ...
    @property
    def nu(self) -> int: ...
    @property
    def c(self) -> ArrayLike: ...
    def linearize(self, x: _Array, ts: float, /) -> tuple[ArrayLike, ArrayLike]: ...

class _PlantProtocol(Protocol):
    """A plant defined in Python: ``step(x, u, ts) -> x_next`` (or, without ``step``, a
    ``simulate_step(x, u, ts, substeps)``, as the twin robot)."""

    def step(self, x: _Array, u: _Array, ts: float, /) -> ArrayLike: ...

@final
class LinearModel:
    """A fixed discrete model `x_{k+1} = A x_k + B u_k`, `y_k = C x_k`.

    For a continuous model use :meth:`from_continuous` (exact zero-order hold) or, for a
    python-control system, :meth:`from_control`. Any model works in :class:`Controller`; this
    one is linearised for free (`linearize` returns `(A, B)`).

    Parameters
    ----------
    a : array_like, shape (nx, nx)
        `A`.
    b : array_like, shape (nx, nu)
        `B`.
    c : array_like, shape (ny, nx)
        `C` (no feedthrough: `D = 0`).

    Raises
    ------
    ValueError
        Shapes that do not fit together, or non-finite entries (:class:`ShapeError` for a
        shape), naming `a`, `b` or `c`.

    Examples
    --------
    >>> import mpctune as mt
    >>> m = mt.LinearModel([[1, 0.1], [0, 1]], [[0.005], [0.1]], [[1, 0]])
    >>> m, m.nx, m.nu, m.ny
    (LinearModel(nx=2, nu=1, ny=1), 2, 1, 1)
    >>> a, b = m.linearize()
    >>> a.tolist()
    [[1.0, 0.1], [0.0, 1.0]]
    """

    def __new__(cls, a: ArrayLike, b: ArrayLike, c: ArrayLike) -> LinearModel: ...
    @staticmethod
    def from_continuous(a: ArrayLike, b: ArrayLike, c: ArrayLike, ts: float) -> LinearModel:
        """The exact zero-order-hold discretisation at `ts` of `ẋ = A_c x + B_c u`, `y = C x`.

        `[[A, B], [0, I]] = exp([[A_c, B_c], [0, 0]] ts)` by scaling and squaring (the
        robot's Padé `expm`, any size).

        Parameters
        ----------
        a : array_like, shape (nx, nx)
            Continuous state matrix `A_c`.
        b : array_like, shape (nx, nu)
            Continuous input matrix `B_c`.
        c : array_like, shape (ny, nx)
            Output matrix `C`.
        ts : float
            Sample time, positive and finite.

        Returns
        -------
        LinearModel
            The discrete model `(A, B, C)`.

        Raises
        ------
        ValueError
            Naming `a`, `b` or `c` on a wrong shape or non-finite entries; naming `ts` if it
            is not positive and finite or the discrete matrices overflow.
        TypeError
            If `ts` is not a real number.

        Examples
        --------
        A double integrator at `ts = 0.1`:

        >>> import mpctune as mt
        >>> m = mt.LinearModel.from_continuous([[0, 1], [0, 0]], [[0], [1]], [[1, 0]], 0.1)
        >>> m.a.tolist(), m.b.round(6).tolist()
        ([[1.0, 0.1], [0.0, 1.0]], [[0.005], [0.1]])
        """
    @staticmethod
    def from_control(sys: Any, ts: float | None = None) -> LinearModel:
        """The model of a python-control `StateSpace`.

        A continuous system (`sys.dt == 0`) is discretised exactly at `ts` with
        `from_continuous`; a discrete one (`sys.dt > 0`) is taken as it is, and `dt=True`
        (sample time unspecified) needs `ts`. Implemented in `mpctune._control`.

        Parameters
        ----------
        sys : control.StateSpace
            The system; `D` must be zero (the MPC model has no feedthrough: `y = C x`).
        ts : float, optional
            Sample time: required for a continuous system or `dt=True`; for a discrete system
            it must agree with `sys.dt`.

        Returns
        -------
        LinearModel
            The discrete model.

        Raises
        ------
        TypeError
            `sys` is not a `StateSpace` (a `TransferFunction`: convert it with
            `control.ss(...)`), or `ts` is not a real number.
        ValueError
            `D != 0`; `ts` missing, not positive and finite, or disagreeing with `sys.dt`.

        Examples
        --------
        >>> import control
        >>> import mpctune as mt
        >>> sys = control.ss([[0, 1], [0, 0]], [[0], [1]], [[1, 0]], 0)
        >>> mt.LinearModel.from_control(sys, ts=0.1)
        LinearModel(nx=2, nu=1, ny=1)
        """
    @property
    def a(self) -> _Array:
        """`A` (nx × nx)."""
    @property
    def b(self) -> _Array:
        """`B` (nx × nu)."""
    @property
    def c(self) -> _Array:
        """`C` (ny × nx)."""
    @property
    def nx(self) -> int:
        """Number of states."""
    @property
    def nu(self) -> int:
        """Number of inputs."""
    @property
    def ny(self) -> int:
        """Number of outputs."""
    def linearize(
        self, x: ArrayLike | None = None, ts: float | None = None
    ) -> tuple[_Array, _Array]:
        """`(A, B)`; `x` and `ts` are accepted for the model protocol and ignored."""
    def __reduce__(self) -> tuple[Any, tuple[_Payload]]:
        """Pickle support: `(LinearModel._from_state, ({"format", "version", "a", "b", "c"},))`."""
    @classmethod
    def _from_state(cls, state: Any) -> LinearModel:
        """A model from a `__reduce__` payload; a foreign or corrupt one is a `ValueError`."""

@final
class MovingSlide:
    """The Moving-Slide planar parallel robot of DESIGN §3 (4 drives on two rails, 3 DOF).

    State `x = (x, y, ψ, ẋ, ẏ, ψ̇)` of the platform, inputs the four slider forces [N],
    outputs the pose `y = (x, y, ψ)` (`C = [I₃ 0]`). As a model it is re-linearised in Rust
    every step (exact zero-order hold of the state-dependent `(A_c(x), B_c(x))`); as a plant
    :meth:`simulate_step` integrates the nonlinear dynamics (RK4).

    Every parameter left out (or `None`) takes its value from :attr:`MovingSlide.DEFAULTS`, the
    core's `MovingSlideParams::default()` (the robot of DESIGN §3).

    Parameters
    ----------
    rail_y : float, optional
        Rail ordinate `Y` [m] (sliders 1, 2 at `+Y`, 3, 4 at `−Y`), in `(0, MAX_LENGTH]`.
    joints : array_like, shape (4, 2), optional
        Platform joints `r_i` in the platform frame [m], finite, within `±MAX_LENGTH`.
    link_length : float, optional
        Link length `L` [m], in `(0, MAX_LENGTH]`. Every link must reach its rail over the whole
        `WORKSPACE` with the margin `√(L² − (P_iy − Y_i)²) ≥ REACH_MARGIN · L`.
    platform_mass, platform_inertia : float, optional
        [kg], [kg m²]; positive and finite.
    slider_mass, slider_friction : float, optional
        `m_s` [kg] (positive) and viscous friction `b` [N s/m] (`>= 0`) of each slider; finite.
    force_limit : float, optional
        Drive force limit [N], positive (`inf`: none). Used by the scenarios' saturation, not
        by the dynamics.

    Raises
    ------
    ValueError
        A parameter out of range, or links too short to reach the rails (the message gives
        the shortest length that works); the message names the argument.
    TypeError
        A parameter that is not a real number (``bool`` included).

    Examples
    --------
    >>> import numpy as np
    >>> import mpctune as mt
    >>> robot = mt.MovingSlide()
    >>> robot.nx, robot.nu, robot.ny, robot.inverse_kinematics(np.zeros(3)).shape
    (6, 4, 3, (4,))
    >>> a, b = robot.linearize(np.zeros(6), 0.02)
    >>> a.shape, b.shape
    ((6, 6), (6, 4))
    >>> x1 = robot.simulate_step(np.zeros(6), np.zeros(4), 0.02)
    >>> bool(np.allclose(x1, 0))  # at rest without force: stays at rest
    True
    """

    #: The parameters a robot takes when left out: ``MovingSlideParams::default()``, read-only.
    DEFAULTS: ClassVar[MappingProxyType[str, Any]]
    def __new__(
        cls,
        rail_y: float | None = None,
        joints: ArrayLike | None = None,
        link_length: float | None = None,
        platform_mass: float | None = None,
        platform_inertia: float | None = None,
        slider_mass: float | None = None,
        slider_friction: float | None = None,
        force_limit: float | None = None,
    ) -> MovingSlide: ...
    @property
    def rail_y(self) -> float:
        """Rail ordinate `Y` [m] (sliders 1, 2 at +Y, sliders 3, 4 at −Y)."""
    @property
    def joints(self) -> _Array:
        """Platform joints `r_i` in the platform frame (4 × 2) [m]."""
    @property
    def link_length(self) -> float:
        """Link length `L` [m]."""
    @property
    def platform_mass(self) -> float:
        """Platform mass [kg]."""
    @property
    def platform_inertia(self) -> float:
        """Platform inertia about its centre [kg m²]."""
    @property
    def slider_mass(self) -> float:
        """Slider mass `m_s` [kg]."""
    @property
    def slider_friction(self) -> float:
        """Slider viscous friction `b` [N s/m]."""
    @property
    def force_limit(self) -> float:
        """Drive force limit [N] (`inf`: none)."""
    @property
    def nx(self) -> int:
        """Number of states (6)."""
    @property
    def nu(self) -> int:
        """Number of inputs (4)."""
    @property
    def ny(self) -> int:
        """Number of outputs (3)."""
    @property
    def c(self) -> _Array:
        """`C = [I₃ 0]` (3 × 6)."""
    def inverse_kinematics(self, pose: ArrayLike) -> _Array:
        """Slider positions `s` (4,) for a pose `(x, y, ψ)` (3,), or (M, 4) for (M, 3)."""
    def jacobian(self, pose: ArrayLike) -> _Array:
        """Jacobian `J = ∂s/∂y` (4, 3) for a pose (3,), or (M, 4, 3) for (M, 3)."""
    def jacobian_dot(self, pose: ArrayLike, velocity: ArrayLike) -> _Array:
        """Time derivative `J̇` along `velocity` (4, 3), or (M, 4, 3) for (M, 3) inputs."""
    def mass_matrix(self, pose: ArrayLike) -> _Array:
        """Mass matrix `M(y) = M_p + m_s JᵀJ` (3, 3), or (M, 3, 3) for (M, 3) poses."""
    def acceleration(self, x: ArrayLike, u: ArrayLike) -> _Array:
        """`ÿ = f(y, ẏ) + g(y) u` (3,) for x (6,), u (4,); or (M, 3) for (M, 6), (M, 4)."""
    def continuous(self, x: ArrayLike) -> tuple[_Array, _Array]:
        """Continuous state-dependent factorisation `(A_c(x), B_c(x))`, (6, 6) and (6, 4)."""
    def linearize(self, x: ArrayLike, ts: float) -> tuple[_Array, _Array]:
        """Discrete `(A_k, B_k)` by exact zero-order hold of `(A_c(x), B_c(x))` at `ts`."""
    def simulate_step(
        self, x: ArrayLike, u: ArrayLike, ts: float, substeps: int | None = None
    ) -> _Array:
        """The nonlinear plant over one `ts`: RK4 with `substeps` sub-steps (default
        `DEFAULT_SUBSTEPS`), input held (ZOH).
        """
    def _params(self) -> dict[str, Any]:
        """The constructor's keyword arguments that rebuild this robot."""
    def __reduce__(self) -> tuple[Any, tuple[_Payload]]:
        """Pickle support: `(MovingSlide._from_state, ({"format", "version", "params"},))`."""
    @classmethod
    def _from_state(cls, state: Any) -> MovingSlide:
        """A robot from a `__reduce__` payload; a foreign or corrupt one is a `ValueError`."""

@final
class CovarianceTuning:
    """Parameters of the on-line tuning of `Qy` (DESIGN §2.6, §2.8).

    The filter `C̃_k = λ C̃_{k−1} + (1 − λ) φ e_k e_kᵀ` (`λ_a` instead of `λ` when
    `φ‖e_k‖² > tr C̃_{k−1}`), started at `C̃_0 = d₀ I`, and the weight
    `Qy = q₀ V clip(Λ, min_dispersion, max_dispersion)^{−p} Vᵀ` for `C̃ = V Λ Vᵀ`
    (`p = 1, q₀ = 1`: the paper's `Qy = C̃⁻¹`). Immutable; `replace` gives a modified copy.

    Choosing the numbers (tutorial "Choosing λ, φ and the initial dispersion"):

    * `phi`: `ny / mean(eᵀe)` of nominal prediction errors (:func:`calibrate_phi`), so that
      `C̃ ≈ I` in calm operation and `Qy` sits at `q₀`; about `1/σ²` for sensor noise σ.
    * `forgetting` / `half_time`: a sample's weight in `C̃` halves every `ℓ½` steps
      (`λ = 2^{−1/ℓ½}`). Short: `Qy` follows the errors within a few samples; long: smoother,
      later. Paper: `λ = 0.93` (`ℓ½ ≈ 9.55`); recommended: `ℓ½ = 1`.
    * `initial_dispersion` `d₀`: the start `C̃_0 = d₀ I`; `Qy` starts at `q₀ d₀^{−p}`
      and rises, doubling (for `p = 1`) every half-time while the errors are small.
    * `law`, `exponent`, `level`, `min_dispersion`: the recommended set-up
      (:meth:`from_errors`) is `law="power"`, `p = 1/8`, `min_dispersion = 1` (the weight
      only ever falls below `q₀`) and `q₀` at the knee of a fixed-weight front.

    Every value left out (or ``None``) takes its default from ``CovarianceTuning.DEFAULTS``,
    the core's ``CovarianceTuning::default()``.

    Parameters
    ----------
    forgetting : float, optional
        `λ` in (0, 1); default 0.93 unless `half_time` is given.
    half_time : float, optional
        `ℓ½ > 0` [steps], instead of `forgetting` (at most one of the two).
    phi : float
        `φ > 0`, the scale of the raw estimate `φ e eᵀ` (default 1).
    initial_dispersion : float
        `d₀ > 0` (default 100, the paper's).
    law : {"precision", "factor", "power"}
        `p = 1` (`Qy = C̃⁻¹`, eq. 17), `p = 2` (`C̃⁻¹` as the square-root weight) or
        `p = exponent`.
    min_dispersion, max_dispersion : float
        Clamp of the eigenvalues of `C̃` when `Qy` is formed (the filter state is not
        altered); defaults `1e-9` and `inf`.
    exponent : float, optional
        `p > 0` of the `"power"` law (default 0.5); the other laws fix it.
    level : float
        `q₀ > 0`: the tuned `Qy` at `C̃ = I` (default 1).
    attack, attack_half_time : float, optional
        `λ_a` or its half-time, used when a sample exceeds the estimate; default `λ`
        (the paper's symmetric filter).

    Raises
    ------
    ValueError
        A value out of range, both `forgetting` and `half_time` (or both attack forms),
        an unknown `law`, or `exponent` with a law other than `"power"`; the message
        names the argument.
    TypeError
        A non-numeric value.

    Examples
    --------
    >>> import mpctune as mt
    >>> t = mt.CovarianceTuning(half_time=9.55, phi=1e4)
    >>> round(t.forgetting, 4), t.law, t.exponent, t.initial_dispersion
    (0.93, 'precision', 1.0, 100.0)
    >>> t.replace(law="power", exponent=0.25, level=0.02).level
    0.02
    >>> mt.CovarianceTuning(forgetting=0.9, half_time=3)
    Traceback (most recent call last):
    ...
    mpctune.MpctuneError: forgetting: give forgetting or half_time, not both
    """

    __hash__: ClassVar[None]  # type: ignore[assignment]
    DEFAULTS: ClassVar[MappingProxyType[str, Any]]
    def __new__(
        cls,
        forgetting: float | None = None,
        *,
        half_time: float | None = None,
        phi: float | None = None,
        initial_dispersion: float | None = None,
        law: Literal["precision", "factor", "power"] | str | None = None,
        min_dispersion: float | None = None,
        exponent: float | None = None,
        level: float | None = None,
        max_dispersion: float | None = None,
        attack: float | None = None,
        attack_half_time: float | None = None,
    ) -> CovarianceTuning: ...
    def __eq__(self, value: object, /) -> bool: ...
    @property
    def forgetting(self) -> float:
        """Forgetting factor `λ`."""
    @property
    def half_time(self) -> float:
        """Half-time `ℓ½ = −ln 2 / ln λ` [steps]."""
    @property
    def phi(self) -> float:
        """Scale `φ` of the raw estimate."""
    @property
    def initial_dispersion(self) -> float:
        """Initial dispersion `d₀` of `C̃_0 = d₀ I`."""
    @property
    def law(self) -> str:
        """`"precision"`, `"factor"` or `"power"`."""
    @property
    def min_dispersion(self) -> float:
        """Eigenvalue floor of `C̃` when `Qy` is formed."""
    @property
    def exponent(self) -> float:
        """Exponent `p` of `Qy = q₀ C̃^{-p}` (1 precision, 2 factor)."""
    @property
    def level(self) -> float:
        """Level `q₀`: the tuned `Qy` at `C̃ = I`."""
    @property
    def max_dispersion(self) -> float:
        """Eigenvalue ceiling of `C̃` when `Qy` is formed (`inf`: none)."""
    @property
    def attack(self) -> float:
        """Forgetting `λ_a` used when the new sample exceeds the estimate (`φ‖e‖² > tr C̃`);
        `λ` unless one was given.
        """
    @property
    def attack_half_time(self) -> float:
        """Half-time of the attack, `−ln 2 / ln λ_a` [steps]."""
    @staticmethod
    def from_errors(errors: ArrayLike | None, **kwargs: Any) -> CovarianceTuning:
        """The recommended tuning from nominal prediction errors.

        `φ` from the errors, the level `q₀` from an internal fixed-weight sweep of the loop the
        user will run (about 24 weights × 3 seeds of closed loops of the `controller=` prototype,
        or the keyword form's, on its model as the plant, on `reference`, with `noise_std`, and
        through `estimator=` if given), and the power law `p = 1/8` with a one-step half-time
        around it. Give `level=` to skip the sweep. Parameters, returns and errors: see
        :func:`mpctune.autosetup.from_errors`.

        Examples
        --------
        >>> import numpy as np
        >>> import mpctune as mt
        >>> e = np.random.default_rng(0).normal(0, 1e-3, (500, 2))
        >>> t = mt.CovarianceTuning.from_errors(e, level=0.05)
        >>> t.law, t.exponent, t.half_time, t.level
        ('power', 0.125, 1.0, 0.05)
        """
    def replace(
        self,
        *,
        forgetting: float | None = None,
        half_time: float | None = None,
        phi: float | None = None,
        initial_dispersion: float | None = None,
        law: str | None = None,
        min_dispersion: float | None = None,
        exponent: float | None = None,
        level: float | None = None,
        max_dispersion: float | None = None,
        attack: float | None = None,
        attack_half_time: float | None = None,
    ) -> CovarianceTuning:
        """A copy with some fields replaced (same keywords as the constructor)."""
    def _params(self) -> dict[str, Any]:
        """The constructor's keyword arguments that rebuild these parameters: the one list used by
        pickling and `repr` (a new constructor argument is added here only).
        """
    def __reduce__(self) -> tuple[Any, tuple[_Payload]]:
        """Pickle support: `(CovarianceTuning._from_state, ({"format", "version", "params"},))`."""
    @classmethod
    def _from_state(cls, state: Any) -> CovarianceTuning:
        """Parameters from a `__reduce__` payload; a foreign or corrupt one is a `ValueError`."""

@final
class Controller:
    """MPC with on-line tuning of the output penalisation `Qy` (DESIGN §2, §5).

    Every step minimises, over the horizon `N`,

        J = Σ_{i=1..N} (ŷ_{k+i} − w_{k+i})ᵀ Qy (ŷ_{k+i} − w_{k+i})
            + Σ_{i=0..N−1} u_{k+i}ᵀ Qu u_{k+i}
            (+ Σ_{i=0..N−1} Δu_{k+i}ᵀ Qdu Δu_{k+i}) (+ x_{k+N}ᵀ Qf x_{k+N})

    on the model's `A_k, B_k` (re-linearised at the measured state every step), under the
    input limits if any, and applies the first input `u_k`. `qu` weights the input `u`
    itself, not its increment `Δu` (that is `qdu`): a larger `qu` asks for smaller inputs,
    and with a non-zero reference that needs a steady input it leaves an offset (`qu` small
    against `qy`: e.g. `1e-2` for unit outputs and inputs, the robot's `1e-8` for outputs
    in metres and forces in newtons). Both weights are quadratic: the paper's square-root
    factors are their square roots (its `1e-4` is `qu = 1e-8` here).

    With `tuning=` the output weight is not `qy` but tuned on line from the one-step
    prediction errors `e_k = C x_k − C (A_{k−1} x_{k−1} + B_{k−1} u_{k−1})`: the filter
    `C̃_k = λ C̃_{k−1} + (1 − λ) φ e_k e_kᵀ`, started at `C̃_0 = d₀ I`, gives `Qy = C̃⁻¹`
    (precision law) or `q₀ C̃^{−p}` (power law); `qy` is then only the weight reported before
    the first step. How to choose the tuning:

    * `φ` scales the errors so that `C̃ ≈ I` in calm operation: `φ = ny / mean(eᵀe)` of
      errors recorded with a fixed weight and nominal noise (:func:`calibrate_phi`); about
      `1/σ²` when sensor noise of standard deviation σ dominates the errors.
    * λ (or the half-time `ℓ½`, `λ = 2^{−1/ℓ½}`) sets how fast `Qy` follows the errors: a
      short half-time backs off within a few samples of a disturbance and recovers as fast; the
      paper's `λ = 0.93` is `ℓ½ ≈ 9.55` steps, the recommended set-up uses one step.
    * `d₀`, the initial dispersion: `Qy` starts at `1/d₀` (precision law; `q₀ d₀^{−p}`
      for the power law) and rises as the filter forgets the start, by `2^p` (precision law:
      doubling) every half-time while the errors are small. The paper's `d₀ = 100` starts
      cautiously; `d₀ = 1` starts at the nominal weight.
    * Or let :meth:`CovarianceTuning.from_errors` choose all of them (and the level `q₀`).

    Input limits hold on every stage `i = 0..N−1` of the horizon (DESIGN §2.9):
    `u_min <= u_{k+i} <= u_max` and `|u_{k+i} − u_{k+i−1}| <= du_max`, where `u_{k−1}` is
    the input applied at the previous step (`step(u_prev=)`, default `last_input`); `qdu`
    weights the same increments `Δu_{k+i} = u_{k+i} − u_{k+i−1}`. With `limits="exact"` (the
    default) a step minimises `J` under the limits: a dual active-set QP started at the
    unconstrained minimiser, on the solver's own factor, warm-started from the last step's active
    set one stage on (`qp_iterations`, `active_constraints` and `status` report it); when no
    limit is active the input is the unconstrained one. `limits="clip"` solves unconstrained
    and clips the first input into `u_prev ± du_max`, then into `[u_min, u_max]`: cheaper, but
    it plans as if there were no limits. The box always holds: if `u_{k−1}` lies so far beyond it
    that the rate limit cannot bring it back in one step, the first input is the box's end
    nearest `u_{k−1}` (the rate limit gives way; `status == "relaxed"`).

    Bounds and a control horizon (DESIGN §2.12): `y_min`, `y_max` (ny) and `x_min`, `x_max` (nx)
    bound the predicted outputs and states over stages `1..N`; `control_horizon=Nc` holds the
    input after `Nc` moves. Whenever an input sequence meets the bounds the step returns the
    exact optimum; otherwise (`status == "soft"`) the criterion plus `soft_weight · Σ σ_r²`, one
    slack per bound and stage, the input limits still hard (`violation` is the largest).

    Offset-free tracking (DESIGN §2.11): with `disturbance=` the model carries an integrating
    disturbance `d` (`x⁺ = A x + B u + Bd d`, `y = C x + Cd d`, `d⁺ = d`), estimated by a
    :class:`KalmanFilter` with the same `disturbance` and passed as `step(d=kf.d)`. Every step
    then computes steady-state targets `(x_s, u_s)`: the equilibrium whose output meets the
    reference at the horizon's end (least squares when it cannot, least norm when many do), and
    `qu` weighs `u − u_s`, `qf` weighs `x_{k+N} − x_s`. With `qdu` positive definite, `qu` may
    be zero: the Δu-only cost of industrial MPC. MATLAB's default (an integrator on every
    output) is `disturbance="output"` in the filter and the controller.

    Parameters
    ----------
    model : LinearModel, MovingSlide or model object
        The prediction model. Any object with `nx`, `nu`, `c` (ny, nx) and
        `linearize(x, ts) -> (A_k, B_k)` (discrete matrices; continuous `(A_c, B_c)`, discretised by
        zero-order hold, when the object has `continuous = True`) works; `MovingSlide` is re-
        linearised in Rust, a Python model costs one Python call per step.
    horizon : int
        Prediction horizon `N >= 1` [steps].
    ts : float
        Sample time [s], positive and finite (passed to `model.linearize`).
    qy : array_like, shape (ny, ny)
        Quadratic output weight, symmetric positive semi-definite: the weight of an untuned
        controller.
    qu : array_like, shape (nu, nu)
        Quadratic weight of the input `u` (of `u − u_s` with targets; not of `Δu`), symmetric
        positive definite, or semi-definite (zero) with a positive definite `qdu`.
    tuning : CovarianceTuning, optional
        Tunes `Qy` on line (see above); default none (`Qy = qy` throughout).
    solver : {"qr", "riccati"}
        Stacked least squares on square-root weights (robust to `Qy/Qu` ratios far beyond
        1e12) or the backward Riccati recursion (O(N), refuses stages whose `Qu + BᵀPB` is
        too ill-conditioned); both give the same `u_k`.
    qf : array_like, shape (nx, nx), optional
        Quadratic terminal-state weight, symmetric positive semi-definite (default none).
    u_min, u_max : float or array_like (nu,), optional
        Bounds on every input of the horizon (a float: the same for every input; `±inf`:
        none); `u_min <= u_max`.
    du_max : float or array_like (nu,), optional
        Rate limits `|u_{k+i} − u_{k+i−1}| <= du_max` on every stage, `>= 0` (`inf`:
        none), with `u_{k−1}` the input applied at the previous step.
    qdu : array_like, shape (nu, nu), optional
        Quadratic weight of the increment `Δu_{k+i} = u_{k+i} − u_{k+i−1}`, symmetric
        positive semi-definite (default none).
    limits : {"exact", "clip"}
        `"exact"` (default): minimise `J` under the limits over the whole horizon (both
        solvers); `"clip"`: solve unconstrained and clip the first input into the box, then
        into `u_prev ± du_max`.
    on_invalid : {"raise", "hold"}
        What :meth:`step` does with a non-finite `x` or `w` (or a prediction error that
        overflows): raise `ValueError`, or return the last input unchanged with
        `status == "held"`, leaving `C̃` and `Qy` as they were.
    disturbance : {None, "input", "output"} or (bd, cd)
        Integrating disturbance model: `"input"` (`Bd = B_k`, `Cd = 0`, `nd = nu`: a load on the
        inputs), `"output"` (`Bd = 0`, `Cd = I`, `nd = ny`) or constant `bd` (nx, nd) and `cd`
        (ny, nd); default none.
    targets : bool, optional
        Compute steady-state targets `(x_s, u_s)` every step (default: exactly when
        `disturbance` is given; `False` with a disturbance model is a `ValueError`).
    y_min, y_max : float or array_like (ny,), optional
        Bounds on the predicted outputs `ŷ_{k+1..k+N}` (a float: the same for every output;
        `±inf`: none), `y_min <= y_max` (DESIGN §2.12).
    x_min, x_max : float or array_like (nx,), optional
        Bounds on the predicted states `x_{k+1..k+N}`, likewise.
    control_horizon : int, optional
        `Nc` in `1..N`: the inputs are held after `Nc` steps (default `N`).
    soft_weight : float
        `ρ > 0`: the weight of the squared bound violations when no input sequence meets
        the output and state bounds (default `SOFT_WEIGHT`, 1e6).

    Raises
    ------
    ValueError
        A weight of the wrong shape, not symmetric or not (semi-)definite, `horizon < 1`,
        `ts` not positive and finite, an unknown `solver`/`on_invalid`/`limits`,
        `u_min > u_max`, `du_max < 0`, a NaN limit, a NaN, crossed or wrong-side infinite
        output or state bound, `control_horizon` outside `1..N`, `soft_weight <= 0`, or a
        model whose sizes or `c` do not fit (the message names the argument). The
        core's kinds are :class:`ShapeError` and :class:`NumericalError`.
    TypeError
        An argument of the wrong type (e.g. `tuning` that is not a `CovarianceTuning`).

    Attributes
    ----------
    status : {"ok", "held", "max_iter", "relaxed", "soft"}
        Outcome of the last step: solved (`"ok"`), held the previous input on NaN/Inf
        (`"held"`), the constrained solve stopped unconverged (`"max_iter"`: its first input
        clipped into the limits, the box last), solved with the rate limit giving way to the box
        (`"relaxed"`, see above), or with the output and state bounds softened (`"soft"`).
    limits : {"exact", "clip"}
        How `u_min`, `u_max` and `du_max` enter a step.
    qdu, du_max, u_min, u_max : ndarray or None
        The rate weight (nu, nu) and the limits (nu,), `None` where not given.
    qp_iterations : int
        Iterations of the last exactly constrained solve (0 if no limit was active): its cost.
    active_constraints : list of (int, int, str)
        `(stage, input, kind)` of the limits active at the last exactly constrained solve,
        `kind` one of `"upper"`, `"lower"` (the box) or `"rate_up"`, `"rate_down"`.
    x_target, u_target : ndarray
        The steady-state targets of the last step, (nx,) and (nu,).
    y_min, y_max, x_min, x_max : ndarray or None
        The output (ny,) and state (nx,) bounds, `None` where not given.
    control_horizon : int
        `Nc` (`N` when not given).
    violation : float
        The largest violation of an output or state bound by the last step's prediction.

    See Also
    --------
    CovarianceTuning, closed_loop, mpctune.plots.plot_run

    Notes
    -----
    Picklable and copyable (a restored controller continues bit-identically); `save`/`load`
    write and read checkpoints. Not thread-safe: with a native model the GIL serialises calls
    from several threads; while a step runs a Python model's `linearize`, a call from another
    thread raises `RuntimeError`. A rejected call changes nothing.

    Examples
    --------
    A double integrator driven to `y = 1` with sensor noise, the weight tuned on line:

    >>> import numpy as np
    >>> import mpctune as mt
    >>> model = mt.LinearModel.from_continuous([[0, 1], [0, 0]], [[0], [1]], [[1, 0]], 0.1)
    >>> tuning = mt.CovarianceTuning(half_time=5, phi=1e4, initial_dispersion=100)
    >>> ctrl = mt.Controller(model, 20, 0.1, np.eye(1), 1e-2 * np.eye(1), tuning=tuning)
    >>> x, rng = np.zeros(2), np.random.default_rng(0)
    >>> for k in range(100):
    ...     u = ctrl.step(x + rng.normal(0, 0.01, 2), np.ones(1))
    ...     x = model.a @ x + model.b @ u
    >>> round(float(x[0]), 2), ctrl.steps, ctrl.covariance.shape, ctrl.status
    (1.0, 100, (1, 1), 'ok')

    The same plant asked for the step with `|u| <= 0.5`: the limit binds over most of the
    horizon, and the returned input is the bound:

    >>> ctrl = mt.Controller(model, 20, 0.1, np.eye(1), 1e-4 * np.eye(1), u_min=-0.5, u_max=0.5)
    >>> u = ctrl.step(np.zeros(2), np.ones(1))
    >>> float(u[0]), ctrl.status, ctrl.qp_iterations, len(ctrl.active_constraints)
    (0.5, 'ok', 20, 19)
    >>> sorted(ctrl.active_constraints)[:2]
    [(0, 0, 'upper'), (1, 0, 'upper')]

    A constant load of −0.2 on the input, known to the controller: the output still reaches the
    reference, and the input target cancels the load:

    >>> ctrl = mt.Controller(model, 20, 0.1, np.eye(1), 1e-2 * np.eye(1), disturbance="input")
    >>> x, d = np.zeros(2), np.array([-0.2])
    >>> for k in range(300):
    ...     x = model.a @ x + model.b @ (ctrl.step(x, np.ones(1), d=d) + d)
    >>> round(float(x[0]), 9), ctrl.u_target.round(9).tolist()
    (1.0, [0.2])
    """

    def __new__(
        cls,
        model: LinearModel | MovingSlide | _ModelProtocol,
        horizon: int,
        ts: float,
        qy: ArrayLike,
        qu: ArrayLike,
        *,
        tuning: CovarianceTuning | None = None,
        solver: Literal["qr", "riccati"] | str = "qr",
        qf: ArrayLike | None = None,
        u_min: ArrayLike | None = None,
        u_max: ArrayLike | None = None,
        on_invalid: Literal["raise", "hold"] | str = "raise",
        qdu: ArrayLike | None = None,
        du_max: ArrayLike | None = None,
        limits: Literal["exact", "clip"] | str = "exact",
        disturbance: Literal["input", "output"] | str | tuple[ArrayLike, ArrayLike] | None = None,
        targets: bool | None = None,
        y_min: ArrayLike | None = None,
        y_max: ArrayLike | None = None,
        x_min: ArrayLike | None = None,
        x_max: ArrayLike | None = None,
        control_horizon: int | None = None,
        soft_weight: float = 1e6,
    ) -> Controller: ...
    #: The binding's table of the constructor's parameters after ``model``:
    #: ``(name, stub annotation, stub default or None, attribute type or None)``.
    _PARAMS: ClassVar[tuple[tuple[str, str, str | None, str | None], ...]]
    def step(
        self,
        x: ArrayLike,
        w: ArrayLike,
        *,
        a: ArrayLike | None = None,
        b: ArrayLike | None = None,
        u_prev: ArrayLike | None = None,
        prediction_error: ArrayLike | None = None,
        d: ArrayLike | None = None,
    ) -> _Array:
        """One control step: the input `u_k` for the measured state `x` and the reference `w`.

        Parameters
        ----------
        x : array_like, shape (nx,)
            Measured (or estimated) state `x_k`.
        w : array_like, shape (N, ny) or (ny,)
            Output reference `w_{k+1..k+N}` over the horizon, or one row held over it.
        a, b : array_like, optional
            The model of this step, `A_k` (nx, nx) and `B_k` (nx, nu), instead of
            `model.linearize(x, ts)` (a linear time-varying model supplied by the caller); both
            or neither.
        u_prev : array_like, shape (nu,), optional
            The input actually applied at the previous step, if it differs from the one returned
            (saturated, overridden): the prediction error, the rate limit `du_max` and the rate
            weight `qdu` then use it (default `last_input`).
        prediction_error : array_like, shape (ny,), optional
            The prediction error `e_k` to tune with instead of the one formed from `x`, e.g. the
            innovation of a Kalman filter (`kf.innovation`); a given error enters the covariance
            filter at every step, the first included. NaN/Inf counts as an invalid measurement.
        d : array_like, shape (nd,), optional
            The disturbance estimate held over the horizon (a Kalman filter's `kf.d`), for a
            controller with a disturbance model only; default zeros.

        Returns
        -------
        ndarray, shape (nu,)
            `u_k`: with `limits="exact"` the first input of the constrained optimum, with
            `"clip"` the unconstrained one clipped into `[u_min, u_max]`, then into
            `u_prev ± du_max`.

        Raises
        ------
        ValueError
            A wrong shape or non-finite value (with `on_invalid="raise"`), naming the argument;
            :class:`NumericalError` from the solve. The controller is then exactly as before.

        Examples
        --------
        >>> import numpy as np
        >>> import mpctune as mt
        >>> model = mt.LinearModel([[1, 0.1], [0, 1]], [[0.005], [0.1]], [[1, 0]])
        >>> ctrl = mt.Controller(model, 10, 0.1, np.eye(1), 1e-2 * np.eye(1))
        >>> u = ctrl.step(np.zeros(2), np.ones(1))
        >>> u.shape, bool(u[0] > 0), ctrl.prediction.shape
        ((1,), True, (10, 1))
        """
    def reset(self) -> None:
        """Back to the state right after construction."""
    @property
    def qy(self) -> _Array:
        """Quadratic `Qy` used by the last solve (the untuned `qy` before the first step)."""
    @property
    def covariance(self) -> _Array | None:
        """Filtered output covariance `C̃` (ny, ny), or `None` when untuned."""
    @property
    def prediction(self) -> _Array:
        """Last prediction `ŷ_{k+1..k+N}` (N, ny)."""
    @property
    def prediction_error(self) -> _Array:
        """Last prediction error `e_k` (ny,); zeros before the second step."""
    @property
    def last_input(self) -> _Array:
        """The input returned by the last step (nu,); zeros before the first."""
    @property
    def status(self) -> Literal["ok", "held", "max_iter", "relaxed", "soft"]:
        """Outcome of the last step.

        `"ok"` solved (with its limits, exactly); `"held"` met NaN/Inf and held the previous
        input; `"max_iter"` the constrained solve stopped before its optimality conditions held
        (its iteration cap `5·N·nu + 50` per phase) and the first input of its last iterate was
        clipped into the rate interval and then the box; `"relaxed"` the previous input lies
        beyond `[u_min, u_max]` by more than the rate limit recovers in one step, so the first
        input is the box's end nearest it and that problem was solved exactly; `"soft"` no input
        sequence met the output and state bounds, so the solve minimised the criterion plus
        `soft_weight` times the sum of the squared violations, one slack per bound and stage
        (`violation` is the largest), the input limits kept.
        """
    @property
    def limits(self) -> Literal["exact", "clip"]:
        """`"exact"` or `"clip"`: how `u_min`, `u_max` and `du_max` enter a step."""
    @property
    def qdu(self) -> _Array | None:
        """Rate weight `Qdu` (nu, nu), or `None`."""
    @property
    def du_max(self) -> _Array | None:
        """Rate limits `du_max` (nu,), or `None`."""
    @property
    def u_min(self) -> _Array | None:
        """Lower input limits `u_min` (nu,), or `None`."""
    @property
    def u_max(self) -> _Array | None:
        """Upper input limits `u_max` (nu,), or `None`."""
    @property
    def qp_iterations(self) -> int:
        """Iterations of the last exactly constrained solve (0 if no limit was active)."""
    @property
    def active_constraints(self) -> list[tuple[int, int, str]]:
        """Limits active at the last exactly constrained solve: a list of
        `(stage, input, kind)`, kind `"upper"`, `"lower"` (the box; at stage 0 the box met with
        the rate interval `u_prev ± du_max`) or `"rate_up"`, `"rate_down"` (stages >= 1).
        """
    @property
    def model(self) -> Any:
        """The model object."""
    @property
    def tuning(self) -> CovarianceTuning | None:
        """The tuning parameters, or `None`."""
    @property
    def horizon(self) -> int:
        """Horizon `N`."""
    @property
    def ts(self) -> float:
        """Sample time `Ts` [s]."""
    @property
    def nx(self) -> int:
        """Number of states."""
    @property
    def nu(self) -> int:
        """Number of inputs."""
    @property
    def ny(self) -> int:
        """Number of outputs."""
    @property
    def solver(self) -> Literal["qr", "riccati"]:
        """`"qr"` or `"riccati"`."""
    @property
    def disturbance(self) -> str | tuple[_Array, _Array] | None:
        """The disturbance model: `None`, `"input"`, `"output"` or the pair `(bd, cd)`."""
    @property
    def nd(self) -> int:
        """Number of disturbances `nd` (0 without a disturbance model)."""
    @property
    def targets(self) -> bool:
        """Whether each step computes steady-state targets `(x_s, u_s)`."""
    @property
    def x_target(self) -> _Array:
        """The state target `x_s` of the last step (nx,); zeros before the first step and
        without targets.
        """
    @property
    def u_target(self) -> _Array:
        """The input target `u_s` of the last step (nu,); zeros before the first step and
        without targets.
        """
    @property
    def on_invalid(self) -> Literal["raise", "hold"]:
        """`"raise"` or `"hold"`."""
    @property
    def steps(self) -> int:
        """Steps since construction or `reset()`."""
    @property
    def violation(self) -> float:
        """The largest violation of an output or state bound by the last step's prediction
        (0 without bounds; DESIGN §2.12).
        """
    @property
    def y_min(self) -> _Array | None:
        """Lower output bounds `y_min` (ny,) on the prediction, or `None`."""
    @property
    def y_max(self) -> _Array | None:
        """Upper output bounds `y_max` (ny,) on the prediction, or `None`."""
    @property
    def x_min(self) -> _Array | None:
        """Lower state bounds `x_min` (nx,) on the prediction, or `None`."""
    @property
    def x_max(self) -> _Array | None:
        """Upper state bounds `x_max` (nx,) on the prediction, or `None`."""
    @property
    def control_horizon(self) -> int:
        """Control horizon `Nc`: the inputs are held after `Nc` steps (`N` when not given)."""
    @property
    def soft_weight(self) -> float:
        """Weight `ρ` of the squared bound violations (one slack each) in the soft QP."""
    def __reduce__(self) -> tuple[Any, tuple[_Payload]]:
        """Pickle support: `(Controller._from_state, (payload,))`, the payload a versioned dict of
        the constructor arguments (the model object itself included) and the evolving state.
        """
    @classmethod
    def _from_state(cls, state: Any) -> Controller:
        """A controller from a `__reduce__` payload; a foreign or corrupt one is a `ValueError`."""
    def save(self, path: str | os.PathLike[str]) -> None:
        """Write a checkpoint of this controller to `path`, atomically.

        The file is a header line and the pickle of the controller (configuration, model and
        tuning state); it is written to a temporary file in the same directory and renamed over
        `path`, so a crash never leaves a partial checkpoint.

        Parameters
        ----------
        path : str or os.PathLike
        """
    @classmethod
    def load(cls, path: str | os.PathLike[str]) -> Controller:
        """Read a checkpoint written by `save`; the controller continues bit-identically.

        A checkpoint is a pickle: load only files you trust.

        Parameters
        ----------
        path : str or os.PathLike

        Returns
        -------
        Controller

        Raises
        ------
        ValueError
            If the file is not a checkpoint of this class, or is corrupt.
        """

@final
class KalmanFilter:
    """Kalman filter on the controller's model: the estimate `x̂_k` from outputs `y = C x + v`.

    The model is `x_{k+1} = A_k x_k + B_k u_k + w_k`, `y_k = C x_k + v_k` with
    `w ~ N(0, q)`, `v ~ N(0, r)`, `C` the model's output matrix and `(A_k, B_k)` the model's
    discretisation at the previous estimate `x̂_{k−1}` (the same `(A_k, B_k)` a `Controller` on
    this model uses; fixed for a `LinearModel`). Each `update(y, u_prev)` predicts
    `x̂⁻ = A x̂_{k−1} + B u_prev`, `P⁻ = A P Aᵀ + q`, then corrects with the innovation
    `e_k = y − C x̂⁻` (the paper's prediction error `e_k = y_k − f(u_{k−1}, x_{k−1})`):
    `K = P⁻Cᵀ(C P⁻ Cᵀ + r)⁻¹`, `x̂_k = x̂⁻ + K e_k`, and the Joseph form
    `P = (I − K C) P⁻ (I − K C)ᵀ + K r Kᵀ`, so that `P` stays symmetric PSD. The **first**
    update after construction or `reset()` corrects the prior `x0`, `p0` only (no prediction:
    `u_prev` is checked but not used).

    Output feedback: ``x_hat = kf.update(y, u_prev); u = ctrl.step(x_hat, w)``.

    With a disturbance model (`disturbance=`, DESIGN §2.11) the filter runs on `ξ = (x, d)`,
    `d` (nd) integrating (`d⁺ = d`): `A_ξ = [A_k Bd; 0 I]`, `B_ξ = [B_k; 0]`, `C_ξ = [C Cd]`,
    process covariance `diag(q, qd)`, prior `(x0, d0)` and `p0` of size `(nx+nd, nx+nd)`; every
    formula above holds with `ξ` for `x`. `x` stays `x̂`, `d` is `d̂`, `p` and `gain` are the
    augmented ones. Without one, the filter is the plain one, bit for bit.

    Parameters
    ----------
    model : LinearModel, MovingSlide or model protocol object
        As for `Controller`: a Python object with `nx`, `nu`, `c` and `linearize(x, ts)` is
        called at every update (from the second on) with `x̂_{k−1}`.
    ts : float
        Sample time [s], positive and finite.
    q : array_like, shape (nx, nx)
        Process covariance, symmetric positive semi-definite.
    r : array_like, shape (ny, ny)
        Measurement covariance, symmetric positive definite.
    x0 : array_like, shape (nx,), optional
        Prior mean (default zeros).
    p0 : array_like, shape (nx+nd, nx+nd), optional
        Prior covariance of `(x, d)`, symmetric PSD (default the identity); not with
        `steady=True`.
    steady : bool, optional
        Use the fixed gain `K∞ = X Cᵀ(C X Cᵀ + r)⁻¹` of the stabilising DARE solution `X`
        (a-priori covariance; structured doubling to a relative step of 1e-13, residual checked);
        `p` is then the constant a-posteriori covariance. `LinearModel` only (with a
        disturbance model: the DARE of the augmented pair `(A_ξ, C_ξ)`).
    disturbance : None, "input", "output" or tuple (bd, cd), optional
        The disturbance model: `"input"` is `Bd = B_k` (re-read at every update, the same
        `B_k` as the prediction's, or the `b` given to `update`), `Cd = 0`, `nd = nu` (a load
        on the inputs); `"output"` is `Bd = 0`, `Cd = I`, `nd = ny` (a step on the outputs);
        `(bd, cd)` are constant arrays of shapes `(nx, nd)` and `(ny, nd)`, `nd >= 1`. Refused
        unless the outputs see it: `rank [A − I, Bd; C, Cd] = nx + nd` on the model's
        discretisation at `x0` (singular values `<= 1e-10 σ_max` count as zero), so `nd <= ny`.
    qd : array_like, shape (nd, nd), optional
        Process covariance of `d`, symmetric PSD; required with a disturbance model, refused
        without.
    d0 : array_like, shape (nd,), optional
        Prior mean of `d` (default zeros); only with a disturbance model.

    Attributes
    ----------
    x : ndarray, shape (nx,)
        Estimate `x̂_k` (`x0` before the first update).
    d : ndarray, shape (nd,)
        Disturbance estimate `d̂_k` (`d0` before the first update; empty without a
        disturbance model).
    p : ndarray, shape (nx+nd, nx+nd)
        Covariance of `(x̂_k, d̂_k)`.
    innovation : ndarray, shape (ny,)
        `e_k = y_k − C x̂⁻_k − Cd d̂⁻_k` of the last update (zeros before the first).
    gain : ndarray, shape (nx+nd, ny)
        `K_k` of the last update (zeros before the first; `K∞` when steady).
    steps : int
        Updates since construction or `reset()`.

    Raises
    ------
    ValueError
        Naming the argument: a wrong shape (`ShapeError`), NaN/Inf, `q`/`qd`/`p0` not symmetric
        PSD, `r` not symmetric PD, `ts` not positive; `steady=True` with a state-dependent model
        or a DARE without stabilising solution (`(A, C)` not detectable); an unknown
        `disturbance` string, `nd = 0`, `nd > ny` or a disturbance the outputs cannot see
        (naming `disturbance`, or `bd`/`cd` for a pair of arrays of a wrong shape); `qd`
        missing with a disturbance model, `qd` or `d0` given without one.
    TypeError
        A model without the protocol, a non-numeric argument, or a `disturbance` of no kind
        above (as `Controller`'s).

    Notes
    -----
    A rejected call changes nothing. Picklable and copyable (a restored filter continues
    bit-identically). Not thread-safe, like `Controller`.

    Examples
    --------
    A double integrator measured by its position:

    >>> import numpy as np
    >>> import mpctune as mt
    >>> m = mt.LinearModel([[1, 0.1], [0, 1]], [[0.005], [0.1]], [[1, 0]])
    >>> kf = mt.KalmanFilter(m, 0.1, 1e-4 * np.eye(2), [[1e-2]])
    >>> kf.update([0.5], [0.0]).round(4).tolist()  # corrects the prior x0 = 0, p0 = I
    [0.495, 0.0]
    >>> x_hat = kf.update([0.52], [0.0])  # predicts with u_prev, then corrects
    >>> kf.steps, kf.innovation.round(4).tolist()
    (2, [0.025])
    >>> mt.KalmanFilter(m, 0.1, 1e-4 * np.eye(2), [[1e-2]], steady=True).gain.round(4).tolist()
    [[0.159], [0.0917]]

    An input load estimated as the disturbance `d` (a constant force on the double integrator):

    >>> kf = mt.KalmanFilter(m, 0.1, 1e-8 * np.eye(2), [[1e-6]], disturbance="input", qd=[[1e-4]])
    >>> x = np.zeros(2)
    >>> for k in range(300):
    ...     _ = kf.update(x[:1], [0.0])
    ...     x = np.array([[1, 0.1], [0, 1]]) @ x + np.array([0.005, 0.1]) * 0.2  # load 0.2
    >>> kf.nd, kf.d.round(6).tolist(), kf.p.shape
    (1, [0.2], (3, 3))
    """

    def __new__(
        cls,
        model: LinearModel | MovingSlide | _ModelProtocol,
        ts: float,
        q: ArrayLike,
        r: ArrayLike,
        *,
        x0: ArrayLike | None = None,
        p0: ArrayLike | None = None,
        steady: bool = False,
        disturbance: Literal["input", "output"] | tuple[ArrayLike, ArrayLike] | None = None,
        qd: ArrayLike | None = None,
        d0: ArrayLike | None = None,
    ) -> KalmanFilter: ...
    #: The binding's table of the constructor's parameters after ``model``:
    #: ``(name, stub annotation, stub default or None, attribute type or None)``.
    _PARAMS: ClassVar[tuple[tuple[str, str, str | None, str | None], ...]]
    def update(
        self,
        y: ArrayLike,
        u_prev: ArrayLike,
        *,
        a: ArrayLike | None = None,
        b: ArrayLike | None = None,
    ) -> _Array:
        """One update: measurement `y` (ny,) and the input `u_prev` (nu,) applied since the last
        update → the estimate `x̂_k` (nx,) (and `d̂_k` in `self.d` with a disturbance model).

        Parameters
        ----------
        y : array_like, shape (ny,)
            Measured outputs `y_k`.
        u_prev : array_like, shape (nu,)
            The input `u_{k−1}` applied between the previous measurement and this one; checked
            but not used by the first update (which corrects the prior only).
        a : array_like, shape (nx, nx), optional
            `A` for the prediction, instead of the model's discretisation at `x̂_{k−1}`
            (with `b`, or neither; checked, but not used by the first update).
        b : array_like, shape (nx, nu), optional
            `B` for the prediction, with `a` (also `Bd` with `disturbance="input"`).

        Returns
        -------
        ndarray, shape (nx,)
            The estimate `x̂_k` (also `self.x`).

        Raises
        ------
        ValueError
            Naming the argument on a wrong shape or NaN/Inf; a failed model discretisation; a
            numerical failure. The filter is left unchanged.

        Examples
        --------
        >>> import mpctune as mt
        >>> kf = mt.KalmanFilter(mt.LinearModel([[1.0]], [[1.0]], [[1.0]]), 1.0, [[1.0]], [[1.0]])
        >>> kf.update([2.0], [0.0]).round(12).tolist()  # prior N(0, 1), measurement 2 ± 1
        [1.0]
        """
    def reset(self) -> None:
        """Back to the state after construction (`x = x0`, `d = d0`, `p = p0`, `steps = 0`)."""
    @property
    def x(self) -> _Array:
        """Estimate `x̂_k` (nx,); `x0` before the first update."""
    @property
    def d(self) -> _Array:
        """Disturbance estimate `d̂_k` (nd,); `d0` before the first update, empty without a
        disturbance model.
        """
    @property
    def p(self) -> _Array:
        """Covariance `P_k` of `(x̂_k, d̂_k)` (nx+nd, nx+nd)."""
    @property
    def innovation(self) -> _Array:
        """Innovation `e_k = y_k − C x̂⁻_k` (ny,) of the last update; zeros before the first."""
    @property
    def gain(self) -> _Array:
        """Gain `K_k` (nx+nd, ny) of the last update; zeros before the first (`K∞` when steady)."""
    @property
    def steps(self) -> int:
        """Updates since construction or `reset()`."""
    @property
    def model(self) -> Any:
        """The model object."""
    @property
    def ts(self) -> float:
        """Sample time `Ts` [s]."""
    @property
    def q(self) -> _Array:
        """Process covariance `q` (nx, nx)."""
    @property
    def r(self) -> _Array:
        """Measurement covariance `r` (ny, ny)."""
    @property
    def disturbance(self) -> Literal["input", "output"] | tuple[_Array, _Array] | None:
        """The disturbance model as given: `None`, `"input"`, `"output"` or `(bd, cd)` (copies)."""
    @property
    def nd(self) -> int:
        """Number of disturbances `nd` (0 without a disturbance model)."""
    @property
    def steady(self) -> bool:
        """Whether the gain is the fixed DARE gain `K∞`."""
    @property
    def nx(self) -> int:
        """Number of states."""
    @property
    def nu(self) -> int:
        """Number of inputs."""
    @property
    def ny(self) -> int:
        """Number of outputs."""
    def __reduce__(self) -> tuple[Any, tuple[_Payload]]:
        """Pickle support: `(KalmanFilter._from_state, (payload,))`, a versioned dict of the
        constructor arguments (the model object included) and the evolving state.
        """
    @classmethod
    def _from_state(cls, state: Any) -> KalmanFilter:
        """A filter from a `__reduce__` payload; a foreign or corrupt one is a `ValueError`. A
        payload without `"disturbance"`, `"qd"`, `"d0"` (written before disturbance models)
        loads as a filter without one.
        """

def calibrate_phi(errors: ArrayLike) -> float:
    """The scale `φ = ny / mean_k(e_kᵀ e_k)` from nominal prediction errors.

    With this `φ` the filtered covariance `C̃` has mean trace `ny` on errors like these, so
    that the tuned `Qy` sits at its nominal level in calm operation (DESIGN §2.6). Record the
    errors with a fixed weight and nominal noise only (e.g. a log's `"prediction_error"`, the
    start-up dropped).

    Parameters
    ----------
    errors : array_like, shape (M, ny)
        One-step prediction errors `e_k`.

    Returns
    -------
    float

    Raises
    ------
    ValueError
        `errors` empty, not 2-D, non-finite, or all zero, naming `errors`.

    Examples
    --------
    >>> import numpy as np
    >>> import mpctune as mt
    >>> e = np.array([[0.01, 0.0], [0.0, 0.02], [0.01, 0.02]])
    >>> mt.calibrate_phi(e)  # ny / mean(eᵀe) = 2 / mean(1e-4, 4e-4, 5e-4)
    6000.0
    """

def closed_loop(
    plant: MovingSlide | LinearModel | _PlantProtocol,
    controller: Controller,
    reference: ArrayLike,
    noise: ArrayLike | None = None,
    *,
    estimator: KalmanFilter | None = None,
    load: ArrayLike | None = None,
    noise_std: ArrayLike | None = None,
    seed: int | None = None,
    x0: ArrayLike | None = None,
    substeps: int | None = None,
) -> _Log:
    """One closed-loop run of a copy of `controller` on `plant`, with measurement noise.

    The copy is reset first; `controller` itself is left untouched (its `steps`,
    `covariance` and so on are as before the call; a Python model is shared by the copy, not
    copied). For `k = 0..T−1`::

        x_meas[k] = x[k] + noise[k]
        u[k]      = copy.step(x_meas[k], reference[k+1 : k+1+N])
        x[k+1]    = plant step from x[k] under u[k] + load[k] held over ts

    With an `estimator` (output feedback; a reset copy of it is driven, like the
    controller's), the measurement is the outputs, with `C` the controller model's output
    matrix and `u[−1] = 0`::

        y_meas[k] = C x[k] + noise[k]
        x_hat[k]  = kf.update(y_meas[k], u[k−1])
        u[k]      = copy.step(x_hat[k], reference[k+1 : k+1+N],
                              prediction_error=kf.innovation, d=kf.d)

    (the innovation passed to a tuned controller only; `d=` only when the controller has a
    disturbance model, and the filter must then have one of the same `nd`; a filter's `d̂` is
    otherwise not used: the same loop as :func:`mpctune.loop.feedback_loop`).

    with `ts = controller.ts` and `N = controller.horizon`. The plant step is RK4 with
    `substeps` steps for a `MovingSlide`, the exact `A x + B u` for a `LinearModel`, and
    `plant.step(x, u, ts)` for any other object (or, when it has no `step`,
    `plant.simulate_step(x, u, ts, substeps)`, as the twin robot).
    :func:`mpctune.reference.closed_loop` is the same loop in NumPy.

    Parameters
    ----------
    plant : MovingSlide, LinearModel or plant object
        The simulated plant (may differ from the controller's model: model mismatch), with
        the controller's `nx` states and `nu` inputs. A Python plant costs one call per step
        and must return a finite `(nx,)` array.
    controller : Controller
        Copied; the copy is driven.
    reference : array_like, shape (>= T+N, ny)
        `reference[k]` is the output reference at `t_k = k·ts`; rows after `T+N` are not
        read.
    noise : array_like, shape (T, nx) or (T, ny), optional
        The measurement noise, of the state or, with an `estimator`, of the outputs; its rows
        set the number of steps `T`. Or give `noise_std` and `seed`.
    estimator : KalmanFilter, optional
        Output feedback through a copy of this filter (its `nx`, `nu`, `ny` the
        controller's, and its `nd` when the controller has a disturbance model), reset first;
        `estimator` itself is untouched.
    load : array_like, shape (T, nu), optional
        Input disturbance added to `u[k]` at the plant (not seen by the controller or the
        filter).
    noise_std : array_like, shape (T, nx) or (T, ny), optional
        Standard deviation of Gaussian noise drawn with `seed` (ChaCha8; the same draws as
        :func:`measurement_noise`); `(T, ny)` with an `estimator`.
    seed : int, optional
        Seed of the noise drawn from `noise_std`.
    x0 : array_like, shape (nx,), optional
        Initial true state; default `[reference[0], 0, …]` (needs `nx >= ny`).
    substeps : int, optional
        Integrator sub-steps of a continuous-time plant per sample (default 10).

    Returns
    -------
    dict of ndarray
        `"t"` (T,), `"x"` (T+1, nx) true states, `"x_meas"` (T, nx) the state given to the
        controller (with an estimator `x_hat`), `"w"` (T, ny), `"u"` (T, nu) the
        controller's input (without the load), `"qy"` (T, ny, ny) the `Qy` of each step,
        `"covariance"` (T, ny, ny) `C̃` after each step (zeros untuned),
        `"prediction_error"` (T, ny) (with an estimator its innovation), `"y"` (T, ny) the
        true outputs `C x[k]` (no noise), `"x_hat"` (T, nx) the state fed back (the
        estimate, else `x_meas`), `"d_hat"` (T, nd) the disturbance the controller was given
        (`nd` the controller's: 0 without a disturbance model, zeros without an estimator).
        :func:`mpctune.plots.plot_run` draws it.

    Raises
    ------
    ValueError
        Naming the argument: shapes that do not fit the controller (a plant or an estimator
        of other sizes or `nd`, a reference shorter than `T+N` rows, a load not `(T, nu)`), both or
        neither of `noise` and `noise_std`, a missing `seed`; or a run that fails at step
        `k`, of the failure's class (e.g. :class:`NumericalError`), its message prefixed by
        `"controller: step k failed: "`, `"estimator: step k failed: "` or
        `"plant: step k failed: "`. Any other exception of a Python model or plant
        propagates as it is (that context added as a note).
    TypeError
        `plant` of no kind above, `controller` not a `Controller`, `estimator` not a
        `KalmanFilter`.

    Examples
    --------
    >>> import numpy as np
    >>> import mpctune as mt
    >>> robot = mt.MovingSlide()
    >>> ctrl = mt.Controller(robot, 10, 0.02, np.eye(3), 1e-8 * np.eye(4))
    >>> std = np.full((50, 6), 1e-4)
    >>> log = mt.closed_loop(robot, ctrl, np.zeros((60, 3)), noise_std=std, seed=0)  # T + N
    >>> sorted(log)[:5], log["x"].shape, log["u"].shape, log["d_hat"].shape, ctrl.steps
    (['covariance', 'd_hat', 'prediction_error', 'qy', 't'], (51, 6), (50, 4), (50, 0), 0)

    A linear plant, stepped exactly:

    >>> m = mt.LinearModel([[1, 0.1], [0, 1]], [[0.005], [0.1]], [[1, 0]])
    >>> c = mt.Controller(m, 10, 0.1, np.eye(1), 1e-2 * np.eye(1))
    >>> log = mt.closed_loop(m, c, np.ones((60, 1)), np.zeros((50, 2)), x0=np.zeros(2))
    >>> round(float(log["x"][-1, 0]), 3)
    1.0

    Output feedback on the position only, with an input load that the filter estimates and
    the controller's disturbance model removes (offset-free):

    >>> kf = mt.KalmanFilter(m, 0.1, 1e-6 * np.eye(2), [[1e-4]], disturbance="input", qd=[[1e-3]])
    >>> c = mt.Controller(m, 10, 0.1, np.eye(1), 1e-2 * np.eye(1), disturbance="input")
    >>> load = np.full((80, 1), 0.2)
    >>> log = mt.closed_loop(m, c, np.ones((90, 1)), np.zeros((80, 1)), estimator=kf, load=load,
    ...                      x0=np.zeros(2))
    >>> log["x_hat"].shape, round(float(log["d_hat"][-1, 0]), 3), round(float(log["y"][-1, 0]), 3)
    ((80, 2), 0.2, 1.0)
    """

def closed_loop_many(
    plant: MovingSlide | LinearModel | _PlantProtocol,
    controller: Controller,
    reference: ArrayLike,
    noise_std: ArrayLike,
    seeds: list[int],
    *,
    estimator: KalmanFilter | None = None,
    load: ArrayLike | None = None,
    x0: ArrayLike | None = None,
    substeps: int | None = None,
    threads: int | None = None,
) -> list[_Log]:
    """One :func:`closed_loop` per seed, in parallel (rayon threads, GIL released).

    Result `i` equals `closed_loop(plant, controller, reference, noise_std=noise_std,
    seed=seeds[i], ...)` bit for bit, whatever `threads` is. Each run uses its own copy of
    the controller: `controller` is left untouched. A Python model or plant is shared by the
    runs (each call holds the GIL), so only a stateless one keeps the runs independent.

    Parameters
    ----------
    plant, controller, reference, x0, substeps, estimator, load
        As :func:`closed_loop` (each run drives its own copies of `controller` and
        `estimator`; the `load` is the same in every run).
    noise_std : array_like, shape (T, nx) or (T, ny)
        Noise standard deviation per step (of the outputs, `(T, ny)`, with an `estimator`);
        its rows set `T`.
    seeds : list of int
        One run per seed.
    threads : int, optional
        Worker threads (default: rayon's, the CPUs available).

    Returns
    -------
    list of dict
        The logs, in the order of `seeds`.

    Raises
    ------
    ValueError, TypeError
        As :func:`closed_loop`.

    Examples
    --------
    >>> import numpy as np
    >>> import mpctune as mt
    >>> robot = mt.MovingSlide()
    >>> ctrl = mt.Controller(robot, 10, 0.02, np.eye(3), 1e-8 * np.eye(4))
    >>> std, w = np.full((20, 6), 1e-4), np.zeros((30, 3))
    >>> logs = mt.closed_loop_many(robot, ctrl, w, std, [0, 1], threads=2)
    >>> one = mt.closed_loop(robot, ctrl, w, noise_std=std, seed=1)
    >>> len(logs), bool(np.array_equal(logs[1]["u"], one["u"]))
    (2, True)
    """

def measurement_noise(noise_std: ArrayLike, seed: int) -> _Array:
    """The measurement noise that :func:`closed_loop` draws for `noise_std` and `seed`.

    Gaussian, ChaCha8 stream seeded with `seed`: the same samples on every platform, so that
    another simulator (e.g. :func:`mpctune.reference.closed_loop`) can be fed the core's noise.

    Parameters
    ----------
    noise_std : array_like, shape (T, nx)
        Standard deviation per step and state, `>= 0`.
    seed : int

    Returns
    -------
    ndarray, shape (T, nx)

    Raises
    ------
    ValueError
        Negative or non-finite `noise_std`, naming it.

    Examples
    --------
    >>> import numpy as np
    >>> import mpctune as mt
    >>> n = mt.measurement_noise(np.full((1000, 2), 0.01), 7)
    >>> n.shape, bool(np.array_equal(n, mt.measurement_noise(np.full((1000, 2), 0.01), 7)))
    ((1000, 2), True)
    >>> bool(0.009 < n.std() < 0.011)
    True
    """

def _noop(
    x: object,
    w: object,
    *,
    a: object | None = None,
    b: object | None = None,
    u_prev: object | None = None,
    prediction_error: object | None = None,
) -> None:
    """An empty function with `Controller.step`'s signature, so that `benches/compare.py` can
    measure the binding's call overhead against it in the same run (issue 14). Hidden.
    """
