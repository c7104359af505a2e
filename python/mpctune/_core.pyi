"""Type stubs of :mod:`mpctune._core`, the compiled Rust core of mpctune (pyo3).

_Array arguments accept any real array-like (converted to float64); shapes, finiteness and
ranges are checked at the boundary: a bad argument raises ``ValueError`` (or ``TypeError`` for
a wrong type), naming the argument. The core's errors are ``ValueError`` subclasses of their
kind: :class:`ShapeError`, :class:`NumericalError`, else :class:`MpctuneError`. Arrays returned
are new float64 NumPy arrays.
"""

import os
from typing import Any, ClassVar, Literal, Protocol, TypeAlias, final

import numpy as np
from numpy.typing import ArrayLike, NDArray

__all__ = [
    "DISPERSION_FLOOR",
    "FORMAT_VERSION",
    "Controller",
    "CovarianceTuning",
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

@final
class LinearModel:
    """A fixed discrete model ``x_{k+1} = A x_k + B u_k``, ``y_k = C x_k``."""

    def __new__(cls, a: ArrayLike, b: ArrayLike, c: ArrayLike) -> LinearModel: ...
    @staticmethod
    def from_continuous(a: ArrayLike, b: ArrayLike, c: ArrayLike, ts: float) -> LinearModel:
        """The exact zero-order-hold discretisation at ``ts`` of ``ẋ = A_c x + B_c u``,
        ``y = C x``: ``[[A, B], [0, I]] = exp([[A_c, B_c], [0, 0]] ts)``; ``ValueError`` naming
        ``a``, ``b``, ``c`` or ``ts``."""
    @staticmethod
    def from_control(sys: Any, ts: float | None = None) -> LinearModel:
        """The model of a python-control ``StateSpace`` with ``D = 0``: discrete (its ``dt``)
        or continuous (discretised at ``ts=``, required); ``TypeError`` for anything else (a
        ``TransferFunction``: convert with ``control.ss(...)``)."""
    @property
    def a(self) -> _Array:
        """``A`` (nx × nx)."""
    @property
    def b(self) -> _Array:
        """``B`` (nx × nu)."""
    @property
    def c(self) -> _Array:
        """``C`` (ny × nx)."""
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
        """``(A, B)``; ``x`` and ``ts`` are accepted for the model protocol and ignored."""
    def __reduce__(self) -> tuple[Any, tuple[_Payload]]:
        """Pickle support: ``(cls._from_state, (payload,))``, a versioned dict."""
    @classmethod
    def _from_state(cls, state: Any) -> LinearModel:
        """Rebuild from a ``__reduce__`` payload; ``ValueError`` if foreign or corrupt."""

@final
class MovingSlide:
    """The Moving-Slide planar parallel robot of DESIGN §3 (4 drives, 3 DOF)."""

    def __new__(
        cls,
        rail_y: float = 0.45,
        joints: ArrayLike | None = None,
        link_length: float = 0.6,
        platform_mass: float = 6.0,
        platform_inertia: float = 0.06,
        slider_mass: float = 2.0,
        slider_friction: float = 20.0,
        force_limit: float = 300.0,
    ) -> MovingSlide: ...
    @property
    def rail_y(self) -> float:
        """Rail ordinate ``Y`` [m] (sliders 1, 2 at +Y, sliders 3, 4 at −Y)."""
    @property
    def joints(self) -> _Array:
        """Platform joints ``r_i`` in the platform frame (4 × 2) [m]."""
    @property
    def link_length(self) -> float:
        """Link length ``L`` [m]."""
    @property
    def platform_mass(self) -> float:
        """Platform mass [kg]."""
    @property
    def platform_inertia(self) -> float:
        """Platform inertia about its centre [kg m²]."""
    @property
    def slider_mass(self) -> float:
        """Slider mass ``m_s`` [kg]."""
    @property
    def slider_friction(self) -> float:
        """Slider viscous friction ``b`` [N s/m]."""
    @property
    def force_limit(self) -> float:
        """Drive force limit [N] (``inf``: none)."""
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
        """``C = [I₃ 0]`` (3 × 6)."""
    def inverse_kinematics(self, pose: ArrayLike) -> _Array:
        """Slider positions ``s`` (4,) for a pose ``(x, y, ψ)`` (3,), or (M, 4) for (M, 3)."""
    def jacobian(self, pose: ArrayLike) -> _Array:
        """Jacobian ``J = ∂s/∂y`` (4, 3) for a pose (3,), or (M, 4, 3) for (M, 3)."""
    def jacobian_dot(self, pose: ArrayLike, velocity: ArrayLike) -> _Array:
        """Time derivative ``J̇`` along ``velocity`` (4, 3), or (M, 4, 3) for (M, 3) inputs."""
    def mass_matrix(self, pose: ArrayLike) -> _Array:
        """Mass matrix ``M(y) = M_p + m_s JᵀJ`` (3, 3), or (M, 3, 3) for (M, 3) poses."""
    def acceleration(self, x: ArrayLike, u: ArrayLike) -> _Array:
        """``ÿ = f(y, ẏ) + g(y) u`` (3,) for x (6,), u (4,); or (M, 3) for (M, 6), (M, 4)."""
    def continuous(self, x: ArrayLike) -> tuple[_Array, _Array]:
        """State-dependent factorisation ``(A_c(x), B_c(x))``, (6, 6) and (6, 4)."""
    def linearize(self, x: ArrayLike, ts: float) -> tuple[_Array, _Array]:
        """Discrete ``(A_k, B_k)``: exact zero-order hold of ``(A_c(x), B_c(x))`` at ``ts``."""
    def simulate_step(
        self, x: ArrayLike, u: ArrayLike, ts: float, substeps: int | None = None
    ) -> _Array:
        """The nonlinear plant over one ``ts``: RK4 with ``substeps`` (default 10) steps, ZOH."""
    def _params(self) -> dict[str, Any]:
        """The constructor's keyword arguments that rebuild this robot."""
    def __reduce__(self) -> tuple[Any, tuple[_Payload]]:
        """Pickle support: ``(cls._from_state, (payload,))``, a versioned dict."""
    @classmethod
    def _from_state(cls, state: Any) -> MovingSlide:
        """Rebuild from a ``__reduce__`` payload; ``ValueError`` if foreign or corrupt."""

@final
class CovarianceTuning:
    """Parameters of the on-line tuning of ``Qy`` (DESIGN §2.6, §2.8).

    The filter ``C̃_k = λ C̃_{k-1} + (1 − λ) φ e_k e_kᵀ`` (``λ_a`` instead of ``λ`` when
    ``φ‖e_k‖² > tr C̃_{k-1}``), started at ``C̃_0 = d₀ I``; the weight
    ``Qy = q₀ V clip(Λ, min_dispersion, max_dispersion)^{-p} Vᵀ`` for ``C̃ = V Λ Vᵀ``.

    Parameters
    ----------
    forgetting, half_time : float, optional
        ``λ`` or its half-time ``ℓ½`` in steps (``λ = 2^{-1/ℓ½}``); at most one; default
        ``λ = 0.93``.
    phi : float
        ``φ > 0``; ``calibrate_phi`` makes the nominal ``C̃ ≈ I``.
    initial_dispersion : float
        ``d₀ > 0`` (paper: 100).
    law : {"precision", "factor", "power"}
        ``p = 1`` (eq. 17), ``p = 2`` (``C̃⁻¹`` as the square-root weight) or ``exponent``.
    min_dispersion, max_dispersion : float
        Clamp of the eigenvalues of ``C̃`` when ``Qy`` is formed (the filter state is not
        altered); defaults ``1e-9`` and ``inf``.
    exponent : float, optional
        ``p > 0`` of the ``"power"`` law (default 0.5); the other laws fix it.
    level : float
        ``q₀ > 0``: the tuned ``Qy`` at ``C̃ = I`` (default 1).
    attack, attack_half_time : float, optional
        ``λ_a`` or its half-time; default ``λ`` (the paper's symmetric filter).
    """

    __hash__: ClassVar[None]  # type: ignore[assignment]
    def __new__(
        cls,
        forgetting: float | None = None,
        *,
        half_time: float | None = None,
        phi: float = 1.0,
        initial_dispersion: float = 100.0,
        law: Literal["precision", "factor", "power"] | str = "precision",
        min_dispersion: float = 1e-9,
        exponent: float | None = None,
        level: float = 1.0,
        max_dispersion: float = ...,
        attack: float | None = None,
        attack_half_time: float | None = None,
    ) -> CovarianceTuning: ...
    def __eq__(self, value: object, /) -> bool: ...
    @property
    def forgetting(self) -> float:
        """Forgetting factor ``λ``."""
    @property
    def half_time(self) -> float:
        """Half-time ``ℓ½ = −ln 2 / ln λ`` [steps]."""
    @property
    def phi(self) -> float:
        """Scale ``φ`` of the raw estimate."""
    @property
    def initial_dispersion(self) -> float:
        """Initial dispersion ``d₀`` of ``C̃_0 = d₀ I``."""
    @property
    def law(self) -> str:
        """``"precision"``, ``"factor"`` or ``"power"``."""
    @property
    def min_dispersion(self) -> float:
        """Eigenvalue floor of ``C̃`` when ``Qy`` is formed."""
    @property
    def exponent(self) -> float:
        """Exponent ``p`` of ``Qy = q₀ C̃^{-p}`` (1 precision, 2 factor)."""
    @property
    def level(self) -> float:
        """Level ``q₀``: the tuned ``Qy`` at ``C̃ = I``."""
    @property
    def max_dispersion(self) -> float:
        """Eigenvalue ceiling of ``C̃`` when ``Qy`` is formed (``inf``: none)."""
    @property
    def attack(self) -> float:
        """Forgetting ``λ_a`` used when the new sample exceeds the estimate."""
    @property
    def attack_half_time(self) -> float:
        """Half-time of the attack, ``−ln 2 / ln λ_a`` [steps]."""
    @staticmethod
    def from_errors(errors: ArrayLike, **kwargs: Any) -> CovarianceTuning:
        """The recommended tuning from nominal prediction errors; see
        :func:`mpctune.autosetup.from_errors` (φ from the errors, level ``q₀`` from an
        internal fixed-weight sweep on the model, power law ``p = 1/4``)."""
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
        """The constructor's keyword arguments that rebuild these parameters."""
    def __reduce__(self) -> tuple[Any, tuple[_Payload]]:
        """Pickle support: ``(cls._from_state, (payload,))``, a versioned dict."""
    @classmethod
    def _from_state(cls, state: Any) -> CovarianceTuning:
        """Rebuild from a ``__reduce__`` payload; ``ValueError`` if foreign or corrupt."""

@final
class Controller:
    """MPC with on-line tuning of the output penalisation ``Qy`` (DESIGN §2, §5).

    Picklable and copyable (a restored controller continues bit-identically); ``save``/``load``
    write and read checkpoints. Not thread-safe: with a native model the GIL serialises calls
    from several threads; while a step runs a Python model's ``linearize``, a call from another
    thread raises ``RuntimeError``.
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
    ) -> Controller: ...
    def step(
        self,
        x: ArrayLike,
        w: ArrayLike,
        *,
        a: ArrayLike | None = None,
        b: ArrayLike | None = None,
        u_prev: ArrayLike | None = None,
    ) -> _Array:
        """One control step: state ``x`` (nx,), reference ``w`` (N, ny) or (ny,) → ``u_k`` (nu,).

        ``a=``, ``b=`` give the model for this step; ``u_prev`` is the input actually applied
        at the previous step. A rejected call changes nothing.
        """
    def reset(self) -> None:
        """Back to the state right after construction."""
    @property
    def qy(self) -> _Array:
        """Quadratic ``Qy`` used by the last solve (the untuned ``qy`` before the first step)."""
    @property
    def covariance(self) -> _Array | None:
        """Filtered output covariance ``C̃`` (ny, ny), or ``None`` when untuned."""
    @property
    def prediction(self) -> _Array:
        """Last prediction ``ŷ_{k+1..k+N}`` (N, ny)."""
    @property
    def prediction_error(self) -> _Array:
        """Last prediction error ``e_k`` (ny,); zeros before the second step."""
    @property
    def last_input(self) -> _Array:
        """The input returned by the last step (nu,); zeros before the first."""
    @property
    def status(self) -> Literal["ok", "held"]:
        """``"held"`` if the last step met NaN/Inf and held the previous input, else ``"ok"``."""
    @property
    def model(self) -> Any:
        """The model object."""
    @property
    def tuning(self) -> CovarianceTuning | None:
        """The tuning parameters, or ``None``."""
    @property
    def horizon(self) -> int:
        """Horizon ``N``."""
    @property
    def ts(self) -> float:
        """Sample time ``Ts`` [s]."""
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
        """``"qr"`` or ``"riccati"``."""
    @property
    def on_invalid(self) -> Literal["raise", "hold"]:
        """``"raise"`` or ``"hold"``."""
    @property
    def steps(self) -> int:
        """Steps since construction or ``reset()``."""
    def __reduce__(self) -> tuple[Any, tuple[_Payload]]:
        """Pickle support: ``(cls._from_state, (payload,))``, a versioned dict."""
    @classmethod
    def _from_state(cls, state: Any) -> Controller:
        """Rebuild from a ``__reduce__`` payload; ``ValueError`` if foreign or corrupt."""
    def save(self, path: str | os.PathLike[str]) -> None:
        """Write a checkpoint to ``path`` atomically (temporary file + ``os.replace``)."""
    @classmethod
    def load(cls, path: str | os.PathLike[str]) -> Controller:
        """Read a checkpoint written by ``save``; ``ValueError`` if foreign or corrupt."""

def calibrate_phi(errors: ArrayLike) -> float:
    """``φ = ny / mean_k(e_kᵀ e_k)`` from nominal prediction errors ``errors`` (M, ny)."""

def closed_loop(
    plant: MovingSlide,
    controller: Controller,
    reference: ArrayLike,
    noise: ArrayLike | None = None,
    *,
    noise_std: ArrayLike | None = None,
    seed: int | None = None,
    x0: ArrayLike | None = None,
    substeps: int | None = None,
) -> _Log:
    """One closed-loop run on ``plant``; noise given (T, nx) or drawn from ``noise_std`` and
    ``seed``. The log holds ``t, x, x_meas, w, u, qy, covariance, prediction_error``."""

def closed_loop_many(
    plant: MovingSlide,
    controller: Controller,
    reference: ArrayLike,
    noise_std: ArrayLike,
    seeds: list[int],
    *,
    x0: ArrayLike | None = None,
    substeps: int | None = None,
    threads: int | None = None,
) -> list[_Log]:
    """One closed-loop run per seed, in parallel; result ``i`` equals ``closed_loop(...,
    noise_std=noise_std, seed=seeds[i])`` bit for bit, whatever ``threads`` is."""

def measurement_noise(noise_std: ArrayLike, seed: int) -> _Array:
    """The measurement noise (T, nx) that ``closed_loop`` draws for ``noise_std`` and ``seed``."""

def _noop(
    x: object,
    w: object,
    *,
    a: object | None = None,
    b: object | None = None,
    u_prev: object | None = None,
) -> None:
    """Empty function with ``Controller.step``'s signature (call-overhead benchmark only)."""
