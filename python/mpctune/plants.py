"""The plant suite: published benchmark plants beside the robot, each with a task and a sensor.

The recommended tuning must work on a user's own plant, not only on the robot it was first
studied on (DESIGN §2.8). Each :class:`Plant` here is a linear model from a textbook or a
toolbox example (cited in ``source``), a typical reference task, a nominal sensor (the whole
state measured with noise, or the outputs through a steady :class:`~mpctune.KalmanFilter`),
the controller's horizon, input weight and limits. :func:`scenario_inputs` turns a plant and a
scenario kind into what one closed loop needs: the plant it runs on, the noise and an input load.

==================  =====  ========================================================  =========
name                nx/nu  kind                                                      feedback
==================  =====  ========================================================  =========
``double-int``      2/1    integrator chain, SISO                                    state
``dc-servo``        3/1    DC-motor position servo, integrator, fast                 output
``dc-servo-12v``    3/1    the same servo, voltage limited to ±12 V                  output
``cart-pole``       4/1    inverted pendulum on a cart: unstable, 2 outputs          output
``aircraft-pitch``  3/1    aircraft pitch, integrator                                state
``afti16``          4/2    AFTI-16 aircraft: unstable, MIMO, inputs limited ±25°     state
``quad-tank``       4/2    quadruple tank, minimum phase: slow, coupled MIMO         output
``quad-tank-nmp``   4/2    quadruple tank, non-minimum phase                         output
``two-mass``        4/1    two masses and a spring: undamped mode, non-collocated    state
``quadcopter``      12/4   OSQP's quadcopter: MIMO, 12 states, input box             state
==================  =====  ========================================================  =========

Scenario kinds (:data:`KINDS`): ``calm`` (nominal noise), ``bursts`` (×10 noise in four
windows of 5 % of the run), ``drift`` (noise from ×0.3 to ×3 of nominal, geometric),
``load`` (an input step disturbance from 40 % of the run on, of size :attr:`Plant.load`, set
per plant), ``model-error`` (the plant's input gain ×1.3 of the model's, noise ×0.1: the
prediction errors come from the model).
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from types import ModuleType
from typing import Any

import numpy as np

from mpctune._backend import resolve_backend

__all__ = [
    "KINDS",
    "PLANTS",
    "Plant",
    "ScenarioInputs",
    "get",
    "names",
    "scenario_inputs",
    "select",
]

#: The scenario kinds every plant runs under.
KINDS = ("calm", "bursts", "drift", "load", "model-error")


def _square(t: np.ndarray, period: float, amp: float, offset: float = 0.0) -> np.ndarray:
    """A square wave starting high after a quarter period at rest (``offset`` while at rest)."""
    phase = np.floor((t - 0.25 * period) / (0.5 * period))
    wave = np.where(phase % 2 == 0, amp, -amp) + offset
    return np.where(t < 0.25 * period, offset, wave)


@dataclass(frozen=True)
class Plant:
    """A benchmark plant with its task, its sensor and its controller's set-up.

    Parameters
    ----------
    name, description, source : str
        Identifier, one line on what it tests, and the citation of its numbers.
    a, b, c : ndarray
        Continuous-time model ``ẋ = A x + B u``, ``y = C x`` (``discrete=False``), or the
        discrete one (``discrete=True``).
    ts : float
        Sample time [s].
    horizon : int
        Prediction horizon ``N``.
    qu : float
        Input weight scale: the controller's ``Qu = qu·I``.
    duration : float
        Length of the task [s].
    task : callable
        ``task(t) -> (len(t), ny)``: the output reference at times ``t``.
    noise : tuple of float
        Nominal sensor noise standard deviation: per state (``feedback="state"``) or per
        output (``"output"``).
    feedback : {"state", "output"}
        Whole state measured, or outputs through a steady Kalman filter.
    u_min, u_max : float, optional
        Input box (the same for every input), exact limits.
    load : tuple of float
        The ``load`` scenario's input disturbance (nu,).
    process_std : float
        Standard deviation of the input noise the Kalman filter assumes (``q = σ² B Bᵀ``,
        plus ``1e-9·σ²`` on the diagonal).
    discrete : bool
        Whether ``a, b`` are already discrete at ``ts``.
    """

    name: str
    description: str
    source: str
    a: Any
    b: Any
    c: Any
    ts: float
    horizon: int
    qu: float
    duration: float
    task: Callable[[np.ndarray], np.ndarray]
    noise: tuple[float, ...]
    feedback: str = "state"
    u_min: float | None = None
    u_max: float | None = None
    load: tuple[float, ...] = ()
    process_std: float = 0.1
    discrete: bool = False
    kind: tuple[str, ...] = field(default_factory=tuple)

    @property
    def steps(self) -> int:
        """Closed-loop steps ``T = round(duration / ts)``."""
        return round(self.duration / self.ts)

    def discrete_abc(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """The model at ``ts``: ``(A_d, B_d, C)`` (zero-order hold, the core's ``expm``)."""
        from mpctune import LinearModel

        if self.discrete:
            m = LinearModel(self.a, self.b, self.c)
        else:
            m = LinearModel.from_continuous(self.a, self.b, self.c, self.ts)
        return np.array(m.a), np.array(m.b), np.array(m.c)

    def model(self, backend: ModuleType | str | None = None):
        """The controller's :class:`~mpctune.LinearModel` (discrete, at ``ts``)."""
        a, b, c = self.discrete_abc()
        return resolve_backend(backend).LinearModel(a, b, c)

    def reference(self) -> np.ndarray:
        """The task's reference over ``T + N + 1`` steps, shape ``(T + N + 1, ny)``."""
        t = self.ts * np.arange(self.steps + self.horizon + 1)
        return np.asarray(self.task(t), dtype=float).reshape(t.size, -1)

    def controller_kwargs(self) -> dict[str, Any]:
        """The keywords of the controller beyond ``(model, N, ts, Qy, Qu)``: its limits."""
        kw: dict[str, Any] = {}
        if self.u_min is not None:
            kw["u_min"] = self.u_min
        if self.u_max is not None:
            kw["u_max"] = self.u_max
        return kw

    def controller(
        self, qy: float = 1.0, *, tuning=None, backend=None, model=None, disturbance=None
    ):
        """The plant's controller, ``Controller(model, N, ts, qy·I, qu·I, tuning=, limits)``.

        Parameters
        ----------
        qy : float
            The output weight scale (``Qy = qy·I``).
        tuning : CovarianceTuning, optional
            On-line tuning (default none).
        backend : module or str, optional
            Core (default) or ``"reference"``.
        model : LinearModel, optional
            The model to use (default :meth:`model`).
        disturbance : {None, "input", "output"} or (bd, cd), optional
            The controller's disturbance model (DESIGN §2.11; default none).

        Returns
        -------
        Controller
        """
        be = resolve_backend(backend)
        model = self.model(be) if model is None else model
        ny, nu = int(model.ny), int(model.nu)
        return be.Controller(
            model,
            self.horizon,
            self.ts,
            qy * np.eye(ny),
            self.qu * np.eye(nu),
            tuning=tuning,
            disturbance=disturbance,
            **self.controller_kwargs(),
        )

    def estimator(self, backend=None, model=None, disturbance=None):
        """The steady :class:`~mpctune.KalmanFilter` of an output-feedback plant, else ``None``.

        ``q = σ² B Bᵀ + 1e-9 σ² I`` (``σ`` = :attr:`process_std`, input noise), ``r`` the
        nominal sensor noise variances, the DARE gain (``steady=True``). With a disturbance
        model, ``d`` is a slow random walk whose steps have a tenth of the input noise's
        standard deviation, ``qd = 0.01 σ² I`` (chosen on seeds 200..203 of
        ``examples/offset_free_plants.py`` from factors 1, 0.1, 0.01, 1e-3, 1e-4: the only
        one with both the median error and the input motion below the plain model's on
        average, and the smallest worst case of those).

        Parameters
        ----------
        backend : module or str, optional
            Core (default) or ``"reference"``.
        model : LinearModel, optional
            The model to use (default :meth:`model`).
        disturbance : {None, "input", "output"} or (bd, cd), optional
            The filter's disturbance model (DESIGN §2.11; default none).

        Returns
        -------
        KalmanFilter or None
        """
        if self.feedback != "output":
            return None
        be = resolve_backend(backend)
        model = self.model(be) if model is None else model
        b = np.asarray(model.b)
        var = self.process_std**2
        q = var * (b @ b.T) + 1e-9 * var * np.eye(b.shape[0])
        r = np.diag(np.square(self.noise))
        if disturbance is None:
            return be.KalmanFilter(model, self.ts, q, r, steady=True)
        nd = {"input": b.shape[1], "output": r.shape[0]}.get(disturbance)
        if nd is None:
            nd = np.shape(disturbance[0])[1]
        return be.KalmanFilter(
            model, self.ts, q, r, steady=True, disturbance=disturbance, qd=0.01 * var * np.eye(nd)
        )


@dataclass(frozen=True)
class ScenarioInputs:
    """What one closed loop of a plant under a scenario kind needs.

    ``plant`` is ``(A_p, B_p, C)`` (the model's, or the mismatched one); ``noise_std``
    ``(T, n)`` per step and measured quantity; ``load`` ``(T, nu)`` or ``None``.
    """

    plant: tuple[np.ndarray, np.ndarray, np.ndarray]
    noise_std: np.ndarray
    load: np.ndarray | None


def scenario_inputs(p: Plant, kind: str) -> ScenarioInputs:
    """The plant, noise profile and load of plant ``p`` under scenario ``kind``.

    Parameters
    ----------
    p : Plant
    kind : str
        One of :data:`KINDS`.

    Returns
    -------
    ScenarioInputs

    Raises
    ------
    ValueError
        An unknown ``kind``.

    Examples
    --------
    >>> from mpctune.plants import get, scenario_inputs
    >>> s = scenario_inputs(get("double-int"), "drift")
    >>> s.noise_std.shape, round(float(s.noise_std[-1, 0] / s.noise_std[0, 0]), 9)
    ((400, 2), 10.0)
    """
    if kind not in KINDS:
        raise ValueError(f"kind: expected one of {', '.join(KINDS)} but found {kind!r}")
    a, b, c = p.discrete_abc()
    t_len = p.steps
    base = np.tile(np.asarray(p.noise, dtype=float), (t_len, 1))
    load = None
    if kind == "bursts":
        gain = np.ones(t_len)
        length = max(1, round(0.05 * t_len))
        for start in (0.15, 0.4, 0.6, 0.85):
            k0 = round(start * t_len)
            gain[k0 : k0 + length] = 10.0
        base = base * gain[:, None]
    elif kind == "drift":
        k = np.arange(t_len) / max(t_len - 1, 1)
        base = base * (0.3 * 10.0**k)[:, None]
    elif kind == "load":
        load = np.zeros((t_len, b.shape[1]))
        load[round(0.4 * t_len) :] = np.asarray(p.load, dtype=float)
    elif kind == "model-error":
        b = 1.3 * b
        base = 0.1 * base
    return ScenarioInputs((a, b, c), base, load)


def _dc_servo() -> dict[str, Any]:
    # University of Michigan, Control Tutorials for MATLAB and Simulink (CTMS), "DC Motor
    # Position: System Modeling": J = 3.2284e-6 kg m², b = 3.5077e-6 N m s, K = 0.0274,
    # R = 4 Ω, L = 2.75e-6 H; states (θ, θ̇, i), input voltage, output θ.
    j, bf, k, r, ind = 3.2284e-6, 3.5077e-6, 0.0274, 4.0, 2.75e-6
    return {
        "a": [[0, 1, 0], [0, -bf / j, k / j], [0, -k / ind, -r / ind]],
        "b": [[0], [0], [1 / ind]],
        "c": [[1, 0, 0]],
        "source": "CTMS (Univ. of Michigan), DC Motor Position: System Modeling",
    }


def _quad_tank(nmp: bool) -> dict[str, Any]:
    # K. H. Johansson, "The quadruple-tank process: a multivariable laboratory process with an
    # adjustable zero", IEEE Trans. Control Syst. Technol. 8(3), 2000, Table I and II:
    # linearised at the operating points P− (minimum phase) and P+ (non-minimum phase).
    area = (28.0, 32.0, 28.0, 32.0)  # cm²
    outlet = (0.071, 0.057, 0.071, 0.057)  # cm²
    kc, g = 0.5, 981.0
    if nmp:
        h0, kp, gam = (12.6, 13.0, 4.8, 4.9), (3.14, 3.29), (0.43, 0.34)
    else:
        h0, kp, gam = (12.4, 12.7, 1.8, 1.4), (3.33, 3.35), (0.70, 0.60)
    tau = [area[i] / outlet[i] * math.sqrt(2 * h0[i] / g) for i in range(4)]
    a = np.diag([-1 / t for t in tau])
    a[0, 2] = area[2] / (area[0] * tau[2])
    a[1, 3] = area[3] / (area[1] * tau[3])
    b = np.zeros((4, 2))
    b[0, 0] = gam[0] * kp[0] / area[0]
    b[1, 1] = gam[1] * kp[1] / area[1]
    b[2, 1] = (1 - gam[1]) * kp[1] / area[2]
    b[3, 0] = (1 - gam[0]) * kp[0] / area[3]
    c = np.zeros((2, 4))
    c[0, 0] = c[1, 1] = kc
    return {
        "a": a,
        "b": b,
        "c": c,
        "source": "K. H. Johansson, IEEE Trans. Control Syst. Technol. 8(3), 2000: "
        + ("P+ (non-minimum phase)" if nmp else "P- (minimum phase)"),
    }


def _cart_pole() -> dict[str, Any]:
    # CTMS, "Inverted Pendulum: System Modeling": M = 0.5 kg, m = 0.2 kg, b = 0.1 N/m/s,
    # I = 0.006 kg m², l = 0.3 m, g = 9.8; states (x, ẋ, φ, φ̇), input force, outputs x and φ.
    mc, m, bf, inertia, g, ell = 0.5, 0.2, 0.1, 0.006, 9.8, 0.3
    p = inertia * (mc + m) + mc * m * ell**2
    a = [
        [0, 1, 0, 0],
        [0, -(inertia + m * ell**2) * bf / p, m**2 * g * ell**2 / p, 0],
        [0, 0, 0, 1],
        [0, -m * ell * bf / p, m * g * ell * (mc + m) / p, 0],
    ]
    b = [[0], [(inertia + m * ell**2) / p], [0], [m * ell / p]]
    return {"a": a, "b": b, "c": [[1, 0, 0, 0], [0, 0, 1, 0]]}


# OSQP documentation, "Model predictive control (MPC)" example: a linearised quadcopter,
# discrete at 0.1 s, 12 states, 4 inputs (rotor thrusts about the hover value u0 = 10.5916).
_QUAD_A = [
    [1, 0, 0, 0, 0, 0, 0.1, 0, 0, 0, 0, 0],
    [0, 1, 0, 0, 0, 0, 0, 0.1, 0, 0, 0, 0],
    [0, 0, 1, 0, 0, 0, 0, 0, 0.1, 0, 0, 0],
    [0.0488, 0, 0, 1, 0, 0, 0.0016, 0, 0, 0.0992, 0, 0],
    [0, -0.0488, 0, 0, 1, 0, 0, -0.0016, 0, 0, 0.0992, 0],
    [0, 0, 0, 0, 0, 1, 0, 0, 0, 0, 0, 0.0992],
    [0, 0, 0, 0, 0, 0, 1, 0, 0, 0, 0, 0],
    [0, 0, 0, 0, 0, 0, 0, 1, 0, 0, 0, 0],
    [0, 0, 0, 0, 0, 0, 0, 0, 1, 0, 0, 0],
    [0.9734, 0, 0, 0, 0, 0, 0.0488, 0, 0, 0.9846, 0, 0],
    [0, -0.9734, 0, 0, 0, 0, 0, -0.0488, 0, 0, 0.9846, 0],
    [0, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0.9846],
]
_QUAD_B = [
    [0, -0.0726, 0, 0.0726],
    [-0.0726, 0, 0.0726, 0],
    [-0.0152, 0.0152, -0.0152, 0.0152],
    [0, -0.0006, 0, 0.0006],
    [0.0006, 0, -0.0006, 0],
    [0.0106, 0.0106, 0.0106, 0.0106],
    [0, -1.4512, 0, 1.4512],
    [-1.4512, 0, 1.4512, 0],
    [-0.3049, 0.3049, -0.3049, 0.3049],
    [0, -0.0236, 0, 0.0236],
    [0.0236, 0, -0.0236, 0],
    [0.2107, 0.2107, 0.2107, 0.2107],
]
_QUAD_U0 = 10.5916


def _quadcopter_task(t: np.ndarray) -> np.ndarray:
    # OSQP's set-point (its third state to 1), and a square wave on the vertical position.
    w = np.zeros((t.size, 4))
    w[:, 0] = np.where(t >= 0.5, 1.0, 0.0)
    w[:, 3] = _square(t, 8.0, 0.5)
    return w


def _build() -> dict[str, Plant]:
    servo = _dc_servo()
    servo_task = lambda t: _square(t, 0.4, 1.0)[:, None]  # noqa: E731
    servo_plant = Plant(
        "dc-servo",
        "DC-motor position servo, position measured, square wave ±1 rad",
        servo["source"],
        servo["a"],
        servo["b"],
        servo["c"],
        ts=0.002,
        horizon=20,
        qu=1.0,
        duration=1.6,
        task=servo_task,
        noise=(1e-3,),
        feedback="output",
        load=(0.5,),
        process_std=1.0,
        kind=("integrator", "SISO", "fast"),
    )
    limited = dataclasses.replace(
        servo_plant,
        name="dc-servo-12v",
        description="the DC-motor servo with its voltage limited to ±12 V",
        source=servo["source"] + "; ±12 V supply",
        u_min=-12.0,
        u_max=12.0,
        kind=(*servo_plant.kind, "limits"),
    )
    plants = [
        Plant(
            "double-int",
            "double integrator, position measured with its velocity",
            "the classic double integrator, e.g. Franklin, Powell & Workman, Digital Control "
            "of Dynamic Systems, 3rd ed., 1998",
            [[0, 1], [0, 0]],
            [[0], [1]],
            [[1, 0]],
            ts=0.1,
            horizon=20,
            qu=1.0,
            duration=40.0,
            task=lambda t: _square(t, 20.0, 1.0)[:, None],
            noise=(0.01, 0.01),
            load=(0.05,),
            kind=("integrator", "SISO"),
        ),
        servo_plant,
        limited,
        Plant(
            "cart-pole",
            "inverted pendulum on a cart, cart position and angle measured",
            "CTMS (Univ. of Michigan), Inverted Pendulum: System Modeling",
            **_cart_pole(),
            ts=0.02,
            horizon=30,
            qu=1.0,
            duration=16.0,
            task=lambda t: np.column_stack([_square(t, 8.0, 0.2), np.zeros(t.size)]),
            noise=(1e-3, 2e-3),
            feedback="output",
            load=(0.1,),
            process_std=0.5,
            kind=("unstable", "SIMO"),
        ),
        Plant(
            "aircraft-pitch",
            "aircraft pitch angle from the elevator, state measured",
            "CTMS (Univ. of Michigan), Aircraft Pitch: System Modeling (Boeing data)",
            [[-0.313, 56.7, 0], [-0.0139, -0.426, 0], [0, 56.7, 0]],
            [[0.232], [0.0203], [0]],
            [[0, 0, 1]],
            ts=0.05,
            horizon=20,
            qu=1.0,
            duration=20.0,
            task=lambda t: _square(t, 10.0, 0.2)[:, None],
            noise=(1e-3, 1e-3, 1e-3),
            load=(0.005,),
            kind=("integrator", "SISO"),
        ),
        Plant(
            "afti16",
            "AFTI-16 aircraft: attack and pitch angles [deg], elevator and flaperon ±25°",
            "Kapasouris, Athans & Stein (1988), as in Bemporad's MPC examples (MATLAB MPC "
            "Toolbox 'afti16')",
            [
                [-0.0151, -60.5651, 0, -32.174],
                [-0.0001, -1.3411, 0.9929, 0],
                [0.00018, 43.2541, -0.86939, 0],
                [0, 0, 1, 0],
            ],
            [[-2.516, -13.136], [-0.1689, -0.2514], [-17.251, -1.5766], [0, 0]],
            [[0, 1, 0, 0], [0, 0, 0, 1]],
            ts=0.05,
            horizon=10,
            qu=1.0,
            duration=10.0,
            task=lambda t: np.column_stack([np.zeros(t.size), _square(t, 5.0, 10.0)]),
            noise=(0.05, 0.01, 0.02, 0.01),
            u_min=-25.0,
            u_max=25.0,
            load=(0.5, 0.5),
            kind=("unstable", "MIMO", "limits"),
        ),
        Plant(
            "quad-tank",
            "quadruple tank, minimum phase: lower levels [V], steps on one and a sine on the other",
            _quad_tank(False)["source"],
            **{k: v for k, v in _quad_tank(False).items() if k != "source"},
            ts=5.0,
            horizon=20,
            qu=1.0,
            duration=1500.0,
            task=lambda t: np.column_stack(
                [_square(t, 600.0, 1.0), 0.5 * np.sin(2 * np.pi * t / 500.0)]
            ),
            noise=(0.02, 0.02),
            feedback="output",
            load=(0.2, 0.2),
            process_std=0.3,
            kind=("stable", "MIMO", "slow"),
        ),
        Plant(
            "quad-tank-nmp",
            "quadruple tank, non-minimum phase (its zero in the right half-plane)",
            _quad_tank(True)["source"],
            **{k: v for k, v in _quad_tank(True).items() if k != "source"},
            ts=5.0,
            horizon=30,
            qu=1.0,
            duration=2000.0,
            task=lambda t: np.column_stack([_square(t, 1000.0, 1.0), np.zeros(t.size)]),
            noise=(0.02, 0.02),
            feedback="output",
            load=(0.2, 0.2),
            process_std=0.3,
            kind=("stable", "MIMO", "slow", "non-minimum-phase"),
        ),
        Plant(
            "two-mass",
            "two masses and a spring, force on the first, position of the second (undamped)",
            "B. Wie and D. S. Bernstein, 'Benchmark problems for robust control design', "
            "J. Guidance, Control, and Dynamics 15(5), 1992 (m1 = m2 = 1, k = 1)",
            [[0, 0, 1, 0], [0, 0, 0, 1], [-1, 1, 0, 0], [1, -1, 0, 0]],
            [[0], [0], [1], [0]],
            [[0, 1, 0, 0]],
            ts=0.1,
            horizon=40,
            qu=1.0,
            duration=80.0,
            task=lambda t: _square(t, 40.0, 1.0)[:, None],
            noise=(1e-3, 1e-3, 1e-3, 1e-3),
            u_min=-1.0,
            u_max=1.0,
            load=(0.05,),
            kind=("lightly damped", "non-collocated", "SISO", "limits"),
        ),
        Plant(
            "quadcopter",
            "OSQP's linearised quadcopter: 12 states, 4 rotor thrusts in OSQP's box",
            "OSQP documentation, examples, 'Model predictive control (MPC)'",
            _QUAD_A,
            _QUAD_B,
            np.eye(12)[2:6],
            ts=0.1,
            horizon=10,
            qu=1.0,
            duration=16.0,
            task=_quadcopter_task,
            noise=tuple([1e-3] * 12),
            u_min=9.6 - _QUAD_U0,
            u_max=13.0 - _QUAD_U0,
            load=(0.1, 0.1, 0.1, 0.1),
            discrete=True,
            kind=("MIMO", "12 states", "limits"),
        ),
    ]
    return {p.name: p for p in plants}


#: The suite, by name.
PLANTS: dict[str, Plant] = _build()


def names() -> list[str]:
    """The plants' names, in suite order.

    Examples
    --------
    >>> from mpctune.plants import names
    >>> names()[:3]
    ['double-int', 'dc-servo', 'dc-servo-12v']
    """
    return list(PLANTS)


def get(name: str) -> Plant:
    """The plant called ``name``.

    Raises
    ------
    ValueError
        Naming the known plants, if there is none of that name.

    Examples
    --------
    >>> from mpctune.plants import get
    >>> get("quad-tank-nmp").kind
    ('stable', 'MIMO', 'slow', 'non-minimum-phase')
    """
    try:
        return PLANTS[name]
    except KeyError:
        raise ValueError(f"plant: unknown {name!r}; known: {', '.join(PLANTS)}") from None


def select(spec: str | Sequence[str]) -> list[Plant]:
    """Plants by comma-separated names or a list; ``"all"`` is the whole suite.

    Raises
    ------
    ValueError
        An unknown name (see :func:`get`).

    Examples
    --------
    >>> from mpctune.plants import select
    >>> [p.name for p in select("afti16, two-mass")], len(select("all"))
    (['afti16', 'two-mass'], 10)
    """
    items = [s.strip() for s in spec.split(",")] if isinstance(spec, str) else list(spec)
    if items == ["all"]:
        return list(PLANTS.values())
    return [get(n) for n in items if n]
