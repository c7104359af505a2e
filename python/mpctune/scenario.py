"""The paper's experiment (DESIGN §4) as a dataclass of plain parameters.

:class:`PaperScenario` holds every number of the experiment; every field can be
overridden (``PaperScenario(duration=2.0)`` or ``dataclasses.replace(s, law="factor")``).
The functions below turn it into arrays and controllers:

* :func:`reference_path` — the closed, C²-smooth S-shaped (figure-eight) path, driven
  ``cycles`` times, previewed by the horizon;
* :func:`noise_std` / :func:`burst_mask` — nominal measurement noise with the
  ×``burst_gain`` windows;
* :func:`make_robot`, :func:`make_plant`, :func:`make_controller` — robot model, "real"
  plant and the untuned / tuned controllers;
* :func:`calibrate_phi` — the paper's "automatic set-up" of the scale ``φ``;
* :func:`simulate` — closed loop for several seeds on the chosen backend.

Backends: functions take ``backend`` — the compiled ``mpctune`` package (default, also
``"rust"``), or the NumPy twin ``mpctune.reference`` (``"reference"``), or any module
with the same names. See :func:`resolve_backend`.
"""

from __future__ import annotations

import dataclasses
import importlib
import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from types import ModuleType
from typing import Any

import numpy as np

__all__ = [
    "PaperScenario",
    "burst_mask",
    "calibrate_phi",
    "input_limits",
    "make_controller",
    "make_plant",
    "make_robot",
    "noise_std",
    "path_amplitude",
    "reference_path",
    "reference_velocity",
    "resolve_backend",
    "simulate",
    "steps",
    "time_law",
]


@dataclass(frozen=True)
class PaperScenario:
    """Parameters of the paper's experiment (DESIGN §4); every field can be overridden.

    Parameters
    ----------
    duration : float
        Simulated time [s] (default 20); ``T = round(duration / ts)`` steps.
    ts : float
        Sampling period [s] (default 0.02).
    horizon : int
        Prediction horizon ``N`` (default 10).
    cycle : float
        Duration [s] of one pass around the closed path (default 10).
    cycles : int
        Number of passes (default 2). After ``cycles * cycle`` the reference holds at
        the centre (also for the horizon preview beyond the end).
    peak_speed : float
        Peak tangential speed [m/s] of the reference (default 0.06); the path amplitude
        is scaled numerically to reach it exactly.
    path_aspect : float
        Ratio of the half-height to the half-width of the figure-eight (default 0.5).
    path_centre : tuple of float
        Centre of the path (x, y) [m], default the workspace centre (0, 0).
    noise_sigma : tuple of 6 float
        Nominal measurement-noise standard deviations of ``[x, y, ψ, ẋ, ẏ, ψ̇]``.
    burst_gain : float
        Amplitude factor inside the burst windows (default 10).
    burst_starts : tuple of float
        Start times [s] of the bursts (default 4, 6, 14, 16).
    burst_length : float
        Length [s] of each burst (default 0.4); window ``[t0, t0 + burst_length)``.
    qy : float
        Untuned quadratic output weight, ``Qy = qy I₃`` (default 1).
    qu : float
        Quadratic input weight, ``Qu = qu I₄`` (default 1e-8, the paper's
        square-root ``1e-4``).
    forgetting : float
        Forgetting factor λ of the covariance filter (default 0.93).
    initial_dispersion : float
        ``d₀``, ``C̃₀ = d₀ I`` (default 100).
    min_dispersion : float
        Eigenvalue floor used to form ``Qy`` (default 1e-9).
    law : {"precision", "factor"}
        Tuning law, ``Qy = C̃⁻¹`` or ``C̃⁻²`` (default "precision").
    phi : float or None
        Fixed ``φ``; ``None`` (default) calibrates it with :func:`calibrate_phi`.
    solver : {"qr", "riccati"}
        Controller solver (default "qr").
    substeps : int
        RK4 sub-steps of the plant per ``ts`` (default 10).
    saturate : bool
        Limit the forces to ``±force_limit`` (default False: the experiment
        measures the forces the controller asks for).
    limits : {"clip", "exact"}
        With ``saturate``: clip the first input of the unconstrained solve (default,
        the behaviour the experiment was first run with), or minimise the criterion
        under the limits over the whole horizon (``Controller(limits="exact")``).
    calibration_steps : int or None
        Length of the nominal calibration run; ``None`` = ``T`` (the scenario duration).
    calibration_seed : int
        Seed of the calibration run's noise (default 12345, distinct from the
        experiment's seeds 0, 1, ...).
    calibration_skip : int
        Start-up steps dropped from the calibration record (default 25 = 0.5 s).
    robot : mapping
        Keyword overrides of :class:`mpctune.MovingSlide` for the controller's model.
    plant : mapping
        Further overrides for the simulated plant only (model mismatch); default none.

    Raises
    ------
    ValueError
        A field out of range, naming it (e.g. ``ts``, ``law``, ``noise_sigma``).

    Examples
    --------
    >>> from mpctune.scenario import PaperScenario, steps
    >>> s = PaperScenario(duration=2.0)
    >>> steps(s), s.law, s.burst_starts
    (100, 'precision', (4.0, 6.0, 14.0, 16.0))
    >>> PaperScenario(ts=0)
    Traceback (most recent call last):
    ...
    ValueError: ts: must be > 0 but found 0
    """

    duration: float = 20.0
    ts: float = 0.02
    horizon: int = 10
    cycle: float = 10.0
    cycles: int = 2
    peak_speed: float = 0.06
    path_aspect: float = 0.5
    path_centre: tuple[float, float] = (0.0, 0.0)
    noise_sigma: tuple[float, ...] = (2e-4, 2e-4, 2e-4, 1e-3, 1e-3, 1e-3)
    burst_gain: float = 10.0
    burst_starts: tuple[float, ...] = (4.0, 6.0, 14.0, 16.0)
    burst_length: float = 0.4
    qy: float = 1.0
    qu: float = 1e-8
    forgetting: float = 0.93
    initial_dispersion: float = 100.0
    min_dispersion: float = 1e-9
    law: str = "precision"
    phi: float | None = None
    solver: str = "qr"
    substeps: int = 10
    saturate: bool = False
    limits: str = "clip"
    calibration_steps: int | None = None
    calibration_seed: int = 12345
    calibration_skip: int = 25
    robot: Mapping[str, Any] = field(default_factory=dict)
    plant: Mapping[str, Any] = field(default_factory=dict)

    def __post_init__(self) -> None:
        if not (self.ts > 0 and math.isfinite(self.ts)):
            raise ValueError(f"ts: must be > 0 but found {self.ts}")
        if not (self.duration > 0 and math.isfinite(self.duration)):
            raise ValueError(f"duration: must be > 0 but found {self.duration}")
        if int(self.horizon) != self.horizon or self.horizon < 1:
            raise ValueError(f"horizon: must be an integer >= 1 but found {self.horizon}")
        if not self.cycle > 0:
            raise ValueError(f"cycle: must be > 0 but found {self.cycle}")
        if int(self.cycles) != self.cycles or self.cycles < 1:
            raise ValueError(f"cycles: must be an integer >= 1 but found {self.cycles}")
        if not self.peak_speed > 0:
            raise ValueError(f"peak_speed: must be > 0 but found {self.peak_speed}")
        if not self.path_aspect > 0:
            raise ValueError(f"path_aspect: must be > 0 but found {self.path_aspect}")
        if len(self.noise_sigma) != 6 or any(not s >= 0 for s in self.noise_sigma):
            raise ValueError(f"noise_sigma: expected 6 values >= 0 but found {self.noise_sigma}")
        if not self.burst_gain >= 0:
            raise ValueError(f"burst_gain: must be >= 0 but found {self.burst_gain}")
        if not self.burst_length >= 0:
            raise ValueError(f"burst_length: must be >= 0 but found {self.burst_length}")
        if self.law not in ("precision", "factor"):
            raise ValueError(f"law: must be 'precision' or 'factor' but found {self.law!r}")
        if self.limits not in ("clip", "exact"):
            raise ValueError(f"limits: must be 'clip' or 'exact' but found {self.limits!r}")
        if self.solver not in ("qr", "riccati"):
            raise ValueError(f"solver: must be 'qr' or 'riccati' but found {self.solver!r}")
        if self.phi is not None and not self.phi > 0:
            raise ValueError(f"phi: must be > 0 but found {self.phi}")
        if self.calibration_steps is not None and self.calibration_steps <= self.calibration_skip:
            raise ValueError(
                f"calibration_steps: must exceed calibration_skip = {self.calibration_skip}"
            )

    def replace(self, **changes: Any) -> PaperScenario:
        """A copy with ``changes`` applied (``dataclasses.replace``), checked again.

        Parameters
        ----------
        **changes
            Fields and their new values.

        Returns
        -------
        PaperScenario

        Examples
        --------
        >>> from mpctune.scenario import PaperScenario
        >>> PaperScenario().replace(law="factor").law
        'factor'
        """
        return dataclasses.replace(self, **changes)

    def to_dict(self) -> dict[str, Any]:
        """Plain JSON-friendly dict of every field.

        Returns
        -------
        dict

        Examples
        --------
        >>> from mpctune.scenario import PaperScenario
        >>> d = PaperScenario().to_dict()
        >>> d["ts"], d["horizon"], d["robot"]
        (0.02, 10, {})
        """
        d = dataclasses.asdict(self)
        d["robot"] = dict(self.robot)
        d["plant"] = dict(self.plant)
        return d


# --------------------------------------------------------------------------- backend
def resolve_backend(backend: ModuleType | str | None = None) -> ModuleType:
    """Return the module providing ``Controller``, ``MovingSlide``, ... .

    Parameters
    ----------
    backend : module, {"rust", "mpctune", "reference"} or None
        ``None``/``"rust"``/``"mpctune"``: the compiled core (the ``mpctune`` package if
        it exports ``closed_loop_many``, else ``mpctune._core``); ``"reference"``: the
        NumPy twin ``mpctune.reference``; a module is returned unchanged.

    Returns
    -------
    module

    Raises
    ------
    ValueError
        ``backend`` is none of these.

    Examples
    --------
    >>> from mpctune.scenario import resolve_backend
    >>> resolve_backend().__name__, resolve_backend("reference").__name__
    ('mpctune', 'mpctune.reference')
    """
    if isinstance(backend, ModuleType):
        return backend
    if backend in (None, "rust", "mpctune"):
        pkg = importlib.import_module("mpctune")
        if hasattr(pkg, "closed_loop_many") and hasattr(pkg, "Controller"):
            return pkg
        return importlib.import_module("mpctune._core")
    if backend == "reference":
        return importlib.import_module("mpctune.reference")
    raise ValueError(f"backend: must be a module, 'rust' or 'reference' but found {backend!r}")


# --------------------------------------------------------------------------- reference
def steps(s: PaperScenario) -> int:
    """Number of closed-loop steps ``T = round(duration / ts)``.

    Parameters
    ----------
    s : PaperScenario

    Returns
    -------
    int

    Examples
    --------
    >>> from mpctune.scenario import PaperScenario, steps
    >>> steps(PaperScenario())
    1000
    """
    return round(s.duration / s.ts)


def time_law(tau: np.ndarray | float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Septic smoothstep ``σ(τ) = 35τ⁴ − 84τ⁵ + 70τ⁶ − 20τ⁷`` on ``τ ∈ [0, 1]``.

    Zero velocity, acceleration and jerk at both ends, so the driven path is C³ in time
    across cycle boundaries.

    Parameters
    ----------
    tau : float or ndarray
        ``τ``, clipped to ``[0, 1]``.

    Returns
    -------
    tuple of ndarray
        ``(σ, σ', σ'')``, the derivatives with respect to ``τ``.

    Examples
    --------
    >>> from mpctune.scenario import time_law
    >>> s, d1, d2 = time_law([0.0, 0.5, 1.0])
    >>> s.tolist(), d1.tolist(), abs(d2).tolist()
    ([0.0, 0.5, 1.0], [0.0, 2.1875, 0.0], [0.0, 0.0, 0.0])
    """
    t = np.clip(np.asarray(tau, dtype=float), 0.0, 1.0)
    s = t**4 * (35.0 + t * (-84.0 + t * (70.0 - 20.0 * t)))
    d1 = 140.0 * t**3 * (1.0 - t) ** 3
    d2 = 420.0 * t**2 * (1.0 - t) ** 2 * (1.0 - 2.0 * t)
    return s, d1, d2


def _shape(theta: np.ndarray, aspect: float):
    """Unit figure-eight ``(sin 2πθ, a sin 4πθ)`` and its θ-derivatives."""
    w1, w2 = 2.0 * np.pi, 4.0 * np.pi
    p = np.stack([np.sin(w1 * theta), aspect * np.sin(w2 * theta)], axis=-1)
    dp = np.stack([w1 * np.cos(w1 * theta), aspect * w2 * np.cos(w2 * theta)], axis=-1)
    ddp = np.stack([-(w1**2) * np.sin(w1 * theta), -aspect * w2**2 * np.sin(w2 * theta)], -1)
    return p, dp, ddp


def path_amplitude(s: PaperScenario) -> float:
    """Half-width [m] of the figure-eight giving peak tangential speed ``s.peak_speed``.

    The speed is linear in the amplitude, so the unit path's peak speed is found on a
    fine grid (which contains the analytic maximum at mid-cycle) and scaled.

    Parameters
    ----------
    s : PaperScenario

    Returns
    -------
    float

    Examples
    --------
    >>> from mpctune.scenario import PaperScenario, path_amplitude
    >>> a = path_amplitude(PaperScenario())
    >>> round(a / path_amplitude(PaperScenario(peak_speed=0.12)), 12)  # linear in the speed
    0.5
    """
    tau = np.linspace(0.0, 1.0, 200_001)
    sig, dsig, _ = time_law(tau)
    _, dp, _ = _shape(sig, s.path_aspect)
    speed = np.linalg.norm(dp, axis=1) * dsig / s.cycle
    return float(s.peak_speed / speed.max())


def _kinematics(s: PaperScenario, t: np.ndarray):
    t = np.asarray(t, dtype=float)
    amp = path_amplitude(s)
    end = s.cycles * s.cycle
    tc = np.clip(t, 0.0, end)
    n_cyc = np.minimum(np.floor(tc / s.cycle), s.cycles - 1)
    tau = tc / s.cycle - n_cyc
    sig, dsig, ddsig = time_law(tau)
    theta = n_cyc + sig
    p, dp, ddp = _shape(theta, s.path_aspect)
    thd = (dsig / s.cycle)[:, None]
    thdd = (ddsig / s.cycle**2)[:, None]
    pos = amp * p + np.asarray(s.path_centre, dtype=float)
    vel = amp * dp * thd
    acc = amp * (ddp * thd**2 + dp * thdd)
    outside = (t < 0.0) | (t > end)
    vel[outside] = 0.0
    acc[outside] = 0.0
    return pos, vel, acc


def reference_path(s: PaperScenario) -> np.ndarray:
    """Pose reference ``(T + N + 1, 3)``: row ``k`` is ``[x, y, ψ]`` at ``t_k = k·ts``.

    A figure-eight ``x = A sin 2πθ``, ``y = aA sin 4πθ`` through the workspace centre
    (an S-shaped crossing at the centre), driven ``cycles`` times; within each cycle
    ``θ`` follows the septic smoothstep :func:`time_law`, so the motion starts and ends
    at rest at the centre and is C² (even C³) in time. ``A`` is scaled so the peak
    tangential speed is exactly ``peak_speed``; ``ψ_ref = 0``. After the last cycle the
    reference holds at the centre.

    Parameters
    ----------
    s : PaperScenario

    Returns
    -------
    ndarray, shape (T + N + 1, 3)

    Examples
    --------
    >>> from mpctune.scenario import PaperScenario, reference_path
    >>> w = reference_path(PaperScenario(duration=1.0))
    >>> w.shape, w[0].tolist()
    ((61, 3), [0.0, 0.0, 0.0])
    """
    t = s.ts * np.arange(steps(s) + s.horizon + 1)
    pos, _, _ = _kinematics(s, t)
    return np.column_stack([pos, np.zeros(len(t))])


def reference_velocity(s: PaperScenario) -> tuple[np.ndarray, np.ndarray]:
    """Analytic xy velocity and acceleration of :func:`reference_path`.

    Parameters
    ----------
    s : PaperScenario

    Returns
    -------
    velocity, acceleration : ndarray, shape (T + N + 1, 2)

    Examples
    --------
    >>> import numpy as np
    >>> from mpctune.scenario import PaperScenario, reference_velocity
    >>> s = PaperScenario()
    >>> v, a = reference_velocity(s)
    >>> round(float(np.linalg.norm(v, axis=1).max()), 6) == s.peak_speed
    True
    """
    t = s.ts * np.arange(steps(s) + s.horizon + 1)
    _, vel, acc = _kinematics(s, t)
    return vel, acc


# --------------------------------------------------------------------------- noise
def burst_mask(s: PaperScenario) -> np.ndarray:
    """Boolean ``(T,)``: step ``k`` lies in a burst window ``[t0, t0 + burst_length)``.

    Windows are mapped to whole steps, ``k ∈ [round(t0/ts), round(t0/ts) +
    round(burst_length/ts))``, so that ``t_k = k·ts`` rounding never shifts an edge.

    Parameters
    ----------
    s : PaperScenario

    Returns
    -------
    ndarray of bool, shape (T,)

    Examples
    --------
    >>> import numpy as np
    >>> from mpctune.scenario import PaperScenario, burst_mask
    >>> m = burst_mask(PaperScenario(duration=5.0))
    >>> np.flatnonzero(m)[[0, -1]].tolist(), int(m.sum())  # [4, 4.4) s
    ([200, 219], 20)
    """
    t_len = steps(s)
    mask = np.zeros(t_len, dtype=bool)
    n_len = round(s.burst_length / s.ts)
    for t0 in s.burst_starts:
        k0 = round(t0 / s.ts)
        mask[max(k0, 0) : max(min(k0 + n_len, t_len), 0)] = True
    return mask


def noise_std(s: PaperScenario, *, bursts: bool = True) -> np.ndarray:
    """Measurement-noise standard deviation per step, ``(T, 6)``.

    ``noise_sigma`` everywhere, times ``burst_gain`` inside :func:`burst_mask` (unless
    ``bursts=False``: the nominal noise used by :func:`calibrate_phi`).

    Parameters
    ----------
    s : PaperScenario
    bursts : bool
        Apply the burst gain (default True).

    Returns
    -------
    ndarray, shape (T, 6)

    Examples
    --------
    >>> from mpctune.scenario import PaperScenario, noise_std
    >>> std = noise_std(PaperScenario(duration=5.0))
    >>> calm = noise_std(PaperScenario(duration=5.0), bursts=False)
    >>> float(std[0, 0]), float(std[200, 0]), float(calm[200, 0])  # step 200: t = 4 s, a burst
    (0.0002, 0.002, 0.0002)
    """
    std = np.tile(np.asarray(s.noise_sigma, dtype=float), (steps(s), 1))
    if bursts:
        std[burst_mask(s)] *= s.burst_gain
    return std


# --------------------------------------------------------------------------- controllers
def make_robot(s: PaperScenario, backend: ModuleType | str | None = None):
    """The controller's robot model, ``MovingSlide(**s.robot)``.

    Parameters
    ----------
    s : PaperScenario
    backend : module or str, optional
        See :func:`resolve_backend`.

    Returns
    -------
    MovingSlide

    Examples
    --------
    >>> from mpctune.scenario import PaperScenario, make_robot
    >>> make_robot(PaperScenario(robot={"slider_mass": 3.0})).slider_mass
    3.0
    """
    be = resolve_backend(backend)
    return be.MovingSlide(**dict(s.robot))


def make_plant(s: PaperScenario, backend: ModuleType | str | None = None):
    """The simulated "real" robot, ``MovingSlide(**{**s.robot, **s.plant})``.

    Parameters
    ----------
    s : PaperScenario
    backend : module or str, optional
        See :func:`resolve_backend`.

    Returns
    -------
    MovingSlide

    Examples
    --------
    >>> from mpctune.scenario import PaperScenario, make_plant
    >>> make_plant(PaperScenario(plant={"slider_friction": 40.0})).slider_friction
    40.0
    """
    be = resolve_backend(backend)
    return be.MovingSlide(**{**dict(s.robot), **dict(s.plant)})


def make_controller(
    s: PaperScenario,
    tuned: bool,
    phi: float | None = None,
    backend: ModuleType | str | None = None,
    *,
    law: str | None = None,
    tuning=None,
):
    """Untuned or tuned controller of DESIGN §4.

    Parameters
    ----------
    s : PaperScenario
    tuned : bool
        ``False``: ``Qy = qy I``, ``Qu = qu I``. ``True``: the same plus
        ``CovarianceTuning(forgetting, phi=phi, initial_dispersion, law, min_dispersion)``.
    phi : float, optional
        ``φ`` for the tuned controller; default ``s.phi`` or, if that is None, 1.
        (Use :func:`calibrate_phi` to get the paper's value.)
    backend : module or str, optional
        See :func:`resolve_backend`.
    law : str, optional
        Overrides ``s.law``.
    tuning : CovarianceTuning, optional
        A ready tuning for the tuned controller (then ``phi`` and ``law`` are not used).

    Returns
    -------
    Controller

    Examples
    --------
    >>> from mpctune.scenario import PaperScenario, make_controller
    >>> s = PaperScenario()
    >>> make_controller(s, tuned=False).tuning is None
    True
    >>> make_controller(s, tuned=True, phi=1e7).tuning.phi
    10000000.0
    """
    be = resolve_backend(backend)
    robot = make_robot(s, be)
    if not tuned:
        tuning = None
    elif tuning is None:
        if phi is None:
            phi = 1.0 if s.phi is None else s.phi
        tuning = be.CovarianceTuning(
            s.forgetting,
            phi=float(phi),
            initial_dispersion=s.initial_dispersion,
            law=s.law if law is None else law,
            min_dispersion=s.min_dispersion,
        )
    return be.Controller(
        robot,
        s.horizon,
        s.ts,
        s.qy * np.eye(3),
        s.qu * np.eye(4),
        tuning=tuning,
        solver=s.solver,
        **input_limits(s, robot),
    )


def input_limits(s: PaperScenario, robot) -> dict[str, Any]:
    """``u_min``/``u_max`` of ±``force_limit`` and ``limits`` when ``s.saturate``, else none.

    Parameters
    ----------
    s : PaperScenario
    robot : MovingSlide
        The controller's model (its ``force_limit``).

    Returns
    -------
    dict
        Keywords for ``Controller``.

    Examples
    --------
    >>> import mpctune as mt
    >>> from mpctune.scenario import PaperScenario, input_limits
    >>> input_limits(PaperScenario(saturate=True), mt.MovingSlide())
    {'u_min': -300.0, 'u_max': 300.0, 'limits': 'clip'}
    >>> input_limits(PaperScenario(), mt.MovingSlide())
    {}
    """
    if not s.saturate:
        return {}
    f = float(robot.force_limit)
    return {"u_min": -f, "u_max": f, "limits": s.limits}


# --------------------------------------------------------------------------- simulation
def simulate(
    s: PaperScenario,
    controller,
    seeds: Sequence[int],
    *,
    std: np.ndarray | None = None,
    reference: np.ndarray | None = None,
    backend: ModuleType | str | None = None,
) -> list[dict[str, np.ndarray]]:
    """Closed loop of ``controller`` on the plant for each seed.

    With a backend that has ``closed_loop_many`` (the compiled core), one call runs every
    seed in parallel with its seeded generator. Otherwise (the NumPy twin) each seed's
    noise is the core's ``measurement_noise(std, seed)`` (so both backends see the same
    samples) and ``closed_loop`` is
    called per seed. Either way a seed gives the same noise to every controller.

    Parameters
    ----------
    s : PaperScenario
    controller : Controller
        From :func:`make_controller` with the same backend.
    seeds : sequence of int
    std : ndarray (T, 6), optional
        Noise standard deviation; default :func:`noise_std` ``(s)``.
    reference : ndarray (T+N+1, 3), optional
        Default :func:`reference_path` ``(s)``.
    backend : module or str, optional

    Returns
    -------
    list of dict
        The closed-loop logs (keys of ``closed_loop``), one per seed.

    Examples
    --------
    >>> from mpctune.scenario import PaperScenario, make_controller, simulate
    >>> s = PaperScenario(duration=0.2)
    >>> logs = simulate(s, make_controller(s, tuned=False), [0, 1])
    >>> len(logs), logs[0]["u"].shape
    (2, (10, 4))
    """
    be = resolve_backend(backend)
    std = noise_std(s) if std is None else np.asarray(std, dtype=float)
    reference = reference_path(s) if reference is None else reference
    plant = make_plant(s, be)
    seeds = [int(k) for k in seeds]
    if hasattr(be, "closed_loop_many"):
        logs = be.closed_loop_many(plant, controller, reference, std, seeds, substeps=s.substeps)
        return [dict(log) for log in logs]
    core = importlib.import_module("mpctune._core")
    out = []
    for seed in seeds:
        noise = np.asarray(core.measurement_noise(std, seed))  # the core's noise: same numbers
        out.append(dict(be.closed_loop(plant, controller, reference, noise, substeps=s.substeps)))
    return out


def calibrate_phi(
    s: PaperScenario,
    seed: int | None = None,
    backend: ModuleType | str | None = None,
) -> float:
    """The paper's "automatic set-up" of ``φ`` (DESIGN §2.6).

    1. Run the **untuned** controller (``Qy = qy I``) in closed loop on the reference
       path with **nominal** measurement noise only (``noise_sigma``, no bursts) for
       ``calibration_steps`` steps (default: the scenario duration), noise seed ``seed``
       (default ``s.calibration_seed``).
    2. Collect the one-step prediction errors ``e_k`` (log key ``"prediction_error"``),
       dropping row 0 (no error yet) and the first ``calibration_skip`` steps
       (start-up transient; at most half of a short record).
    3. Return ``φ = ny / mean_k(e_kᵀ e_k)`` via the backend's ``calibrate_phi``.

    With this ``φ`` the filtered ``C̃ ≈ φ E[e eᵀ]`` has mean trace ``ny`` on nominal noise,
    so the tuned ``Qy`` sits near the untuned ``I`` in normal operation and drops by
    about ``burst_gain²`` during a burst.

    Parameters
    ----------
    s : PaperScenario
    seed : int, optional
        Noise seed of the calibration run (default ``s.calibration_seed``).
    backend : module or str, optional
        See :func:`resolve_backend`.

    Returns
    -------
    float

    Examples
    --------
    >>> from mpctune.scenario import PaperScenario, calibrate_phi
    >>> phi = calibrate_phi(PaperScenario(duration=1.0))
    >>> 1e6 < phi < 1e8  # about 1 / σ² of the 2e-4 position noise
    True
    """
    be = resolve_backend(backend)
    t_cal = steps(s) if s.calibration_steps is None else int(s.calibration_steps)
    cal = s.replace(duration=t_cal * s.ts)
    std = noise_std(cal, bursts=False)
    ctrl = make_controller(cal, tuned=False, backend=be)
    seed = s.calibration_seed if seed is None else int(seed)
    (log,) = simulate(cal, ctrl, [seed], std=std, backend=be)
    skip = max(1, min(int(s.calibration_skip), t_cal // 2))  # short runs: keep half
    errors = np.asarray(log["prediction_error"], dtype=float)[skip:]
    return float(be.calibrate_phi(errors))
