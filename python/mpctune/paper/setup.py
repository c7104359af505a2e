"""The robots and controllers of the paper's experiment, built from a :class:`PaperScenario`.

* :func:`make_robot` — the controller's model, or with ``plant=True`` the simulated "real"
  robot (:func:`make_plant`); :func:`robot_parameters` reads back what was built;
* :func:`input_limits` — the force limits of a saturated run;
* :func:`make_controller` — the untuned or the tuned controller.

The tuning law and ``φ`` of the tuned controller are the scenario's fields ``law`` and
``phi`` (override them with ``s.replace(law=..., phi=...)``).
"""

from __future__ import annotations

import warnings
from types import ModuleType
from typing import Any

import numpy as np

from .scenario import PaperScenario, resolve_backend

__all__ = ["input_limits", "make_controller", "make_plant", "make_robot", "robot_parameters"]


def make_robot(s: PaperScenario, backend: ModuleType | str | None = None, *, plant: bool = False):
    """The controller's robot model ``MovingSlide(**s.robot)``, or the simulated plant.

    Parameters
    ----------
    s : PaperScenario
    backend : module or str, optional
        See :func:`resolve_backend`.
    plant : bool
        ``True``: the simulated "real" robot, ``MovingSlide(**{**s.robot, **s.plant})``
        (the model with the plant's overrides: a model mismatch); default False.

    Returns
    -------
    MovingSlide

    Examples
    --------
    >>> from mpctune.paper import PaperScenario, make_robot
    >>> s = PaperScenario(robot={"slider_mass": 3.0}, plant={"slider_mass": 4.0})
    >>> make_robot(s).slider_mass, make_robot(s, plant=True).slider_mass
    (3.0, 4.0)
    """
    params = {**dict(s.robot), **dict(s.plant)} if plant else dict(s.robot)
    return resolve_backend(backend).MovingSlide(**params)


def make_plant(s: PaperScenario, backend: ModuleType | str | None = None):
    """The simulated "real" robot: :func:`make_robot` with ``plant=True``.

    Parameters
    ----------
    s : PaperScenario
    backend : module or str, optional
        See :func:`resolve_backend`.

    Returns
    -------
    MovingSlide
        ``MovingSlide(**{**s.robot, **s.plant})``.
    """
    return make_robot(s, backend, plant=True)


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
    >>> from mpctune.paper import PaperScenario, input_limits
    >>> input_limits(PaperScenario(saturate=True), mt.MovingSlide())
    {'u_min': -300.0, 'u_max': 300.0, 'limits': 'clip'}
    >>> input_limits(PaperScenario(), mt.MovingSlide())
    {}
    """
    if not s.saturate:
        return {}
    f = float(robot.force_limit)
    return {"u_min": -f, "u_max": f, "limits": s.limits}


def _with_tuning(
    s: PaperScenario, law: str | None, phi: float | None, caller: str = "make_controller"
) -> PaperScenario:
    """``s.replace(law=law, phi=phi)`` for the given ones: the deprecated keywords' route.

    Warns (``DeprecationWarning``, pointing at the caller's line) when a keyword is given.
    """
    if law is not None or phi is not None:
        given = ", ".join(f"{n}=..." for n, v in (("law", law), ("phi", phi)) if v is not None)
        warnings.warn(
            f"{caller}(s, ..., {given}) is deprecated: set the scenario's fields instead, "
            f"{caller}(s.replace({given}), ...)",
            DeprecationWarning,
            stacklevel=3,
        )
    changes: dict[str, Any] = {}
    if law is not None:
        changes["law"] = law
    if phi is not None:
        changes["phi"] = float(phi)
    return s.replace(**changes) if changes else s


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
        Every parameter of the controller, including the tuned one's ``law`` and ``phi``
        (``s.phi = None``: ``φ = 1``; :func:`calibrate_phi` gives the paper's value).
    tuned : bool
        ``False``: ``Qy = qy I``, ``Qu = qu I``. ``True``: the same plus
        ``CovarianceTuning(forgetting, phi, initial_dispersion, law, min_dispersion)``.
    phi : float, optional
        Deprecated alias: ``make_controller(s.replace(phi=phi), ...)``.
    backend : module or str, optional
        See :func:`resolve_backend`.
    law : str, optional
        Deprecated alias: ``make_controller(s.replace(law=law), ...)``.
    tuning : CovarianceTuning, optional
        A ready tuning for the tuned controller, e.g. a sweep setting's (then the
        scenario's tuning fields are not used).

    Returns
    -------
    Controller

    Raises
    ------
    ValueError
        A bad ``law`` or ``phi`` (as :class:`PaperScenario` raises), or a rejected
        controller parameter.

    Examples
    --------
    >>> from mpctune.paper import PaperScenario, make_controller
    >>> s = PaperScenario()
    >>> make_controller(s, tuned=False).tuning is None
    True
    >>> t = make_controller(s.replace(law="factor", phi=1e7), tuned=True).tuning
    >>> t.phi, t.law
    (10000000.0, 'factor')
    """
    s = _with_tuning(s, law, phi)
    be = resolve_backend(backend)
    robot = make_robot(s, be)
    if not tuned:
        tuning = None
    elif tuning is None:
        tuning = be.CovarianceTuning(
            s.forgetting,
            phi=1.0 if s.phi is None else float(s.phi),
            initial_dispersion=s.initial_dispersion,
            law=s.law,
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


_ROBOT_FIELDS = (
    "rail_y",
    "joints",
    "link_length",
    "platform_mass",
    "platform_inertia",
    "slider_mass",
    "slider_friction",
    "force_limit",
)


def robot_parameters(robot: Any) -> dict[str, Any]:
    """The constructor parameters of a ``MovingSlide`` (either backend), as plain numbers.

    Parameters
    ----------
    robot : MovingSlide
        Core or twin.

    Returns
    -------
    dict
        ``MovingSlide(**robot_parameters(robot))`` rebuilds it.

    Examples
    --------
    >>> import mpctune as mt
    >>> from mpctune.paper import robot_parameters
    >>> p = robot_parameters(mt.MovingSlide(link_length=0.65))
    >>> p["link_length"], p["joints"][0], mt.MovingSlide(**p).link_length
    (0.65, [-0.15, 0.05], 0.65)
    """
    out: dict[str, Any] = {}
    for name in _ROBOT_FIELDS:
        v = np.asarray(getattr(robot, name), dtype=float)
        out[name] = v.tolist() if v.ndim else float(v)
    return out
