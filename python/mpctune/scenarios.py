"""The scenario suite: named variations of the paper's experiment for sweeps.

A :class:`Scenario` is a plain frozen dataclass: a ``name``, a one-line ``description``,
the :class:`~mpctune.paper.PaperScenario` it runs (``params``, every field
overridable) and a geometric noise drift (``drift``) that the paper's scenario cannot
express. Everything else (reference path, controller, plant, φ calibration) is
:mod:`mpctune.paper`'s.

The suite (:data:`SUITE`, :func:`suite`, :func:`get`):

==============  ==============================================================
``paper``       the paper's experiment: nominal noise with four ×10 bursts
``noise-low``   constant noise ×0.3 of nominal, no bursts
``noise-high``  constant noise ×3 of nominal, no bursts
``noise-drift`` noise drifting geometrically from ×0.3 to ×3 of nominal, no bursts
``mass-heavy``  plant masses and inertia ×1.5 the model's, paper's noise
``mass-light``  plant masses and inertia ×0.5 the model's, paper's noise
``fast``        the same path (same amplitude, same 20 s) driven at ×3 speed
``model-error`` plant friction ×2 the model's, sensor noise ×0.01, no bursts
==============  ==============================================================

In ``model-error`` the one-step prediction errors come from the model, not from the
noise: the friction error alone gives prediction errors about 27× the variance that
the residual sensor noise gives on a matched plant (``tests/test_scenarios.py``).
"""

from __future__ import annotations

import dataclasses
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from mpctune._core import MovingSlide
from mpctune.paper import PaperScenario, noise_std

__all__ = ["SUITE", "Scenario", "get", "names", "suite"]

#: The Moving-Slide parameters that carry mass (scaled by the ``mass-*`` scenarios).
MASS_FIELDS = ("platform_mass", "platform_inertia", "slider_mass")
#: The model's parameters (``MovingSlide()``) the plant's are scaled against.
_MODEL = MovingSlide()
_ROBOT_DEFAULTS = {f: float(getattr(_MODEL, f)) for f in (*MASS_FIELDS, "slider_friction")}


@dataclass(frozen=True)
class Scenario:
    """A named closed-loop experiment: the paper's scenario plus a noise drift.

    Parameters
    ----------
    name : str
        Short identifier (used in tables and file names).
    description : str
        One line saying what the scenario tests.
    params : PaperScenario
        Every number of the experiment (path, noise, bursts, robot, plant, controller).
    drift : tuple of 2 float
        ``(a, b)``: the noise standard deviation is multiplied by ``a·(b/a)^(k/(T−1))``
        at step ``k`` (geometric from ``a`` to ``b`` over the run); default ``(1, 1)``.

    Raises
    ------
    ValueError
        An empty ``name``, ``params`` not a ``PaperScenario``, or ``drift`` not two
        positive numbers.

    Examples
    --------
    >>> from mpctune.paper import PaperScenario
    >>> from mpctune.scenarios import Scenario
    >>> s = Scenario("short-drift", "noise x0.5 to x2", PaperScenario(duration=1.0), (0.5, 2.0))
    >>> std = s.noise_std()
    >>> std.shape, round(float(std[-1, 0] / std[0, 0]), 12)
    ((50, 6), 4.0)
    """

    name: str
    description: str
    params: PaperScenario = field(default_factory=PaperScenario)
    drift: tuple[float, float] = (1.0, 1.0)

    def __post_init__(self) -> None:
        if not isinstance(self.name, str) or not self.name:
            raise ValueError(f"name: expected a non-empty string but found {self.name!r}")
        if not isinstance(self.params, PaperScenario):
            raise TypeError(
                f"params: expected a PaperScenario but found {type(self.params).__name__}"
            )
        if len(self.drift) != 2 or not all(float(d) > 0 for d in self.drift):
            raise ValueError(f"drift: expected two factors > 0 but found {self.drift}")
        object.__setattr__(self, "drift", (float(self.drift[0]), float(self.drift[1])))

    def replace(self, **changes: Any) -> Scenario:
        """A copy with fields replaced; unknown names are passed to ``params``.

        ``s.replace(duration=5.0)`` is ``s.replace(params=s.params.replace(duration=5.0))``.

        Parameters
        ----------
        **changes
            Fields of the scenario or of its ``PaperScenario``.

        Returns
        -------
        Scenario

        Examples
        --------
        >>> from mpctune.scenarios import get
        >>> get("fast").replace(duration=5.0).params.duration
        5.0
        """
        own = {f.name for f in dataclasses.fields(self)}
        mine = {k: v for k, v in changes.items() if k in own}
        theirs = {k: v for k, v in changes.items() if k not in own}
        if theirs:
            mine["params"] = mine.get("params", self.params).replace(**theirs)
        return dataclasses.replace(self, **mine)

    def noise_std(self) -> np.ndarray:
        """Measurement-noise standard deviation per step, bursts and drift included.

        Returns
        -------
        ndarray, shape (T, 6)

        Examples
        --------
        >>> from mpctune.scenarios import get
        >>> get("noise-low").noise_std().shape
        (1000, 6)
        """
        std = noise_std(self.params)
        a, b = self.drift
        if (a, b) != (1.0, 1.0):
            t_len = std.shape[0]
            std = std * np.geomspace(a, b, t_len)[:, None] if t_len > 1 else std * a
        return std

    def to_dict(self) -> dict[str, Any]:
        """Plain JSON-friendly dict of every field (``params`` as its own dict).

        Returns
        -------
        dict

        Examples
        --------
        >>> from mpctune.scenarios import Scenario, get
        >>> d = get("paper").to_dict()
        >>> d["name"], Scenario.from_dict(d) == get("paper")
        ('paper', True)
        """
        return {
            "name": self.name,
            "description": self.description,
            "params": self.params.to_dict(),
            "drift": list(self.drift),
        }

    @classmethod
    def from_dict(cls, d: Mapping[str, Any]) -> Scenario:
        """Inverse of :meth:`to_dict` (lists become tuples where the dataclass has them).

        Parameters
        ----------
        d : mapping
            As written by :meth:`to_dict` (e.g. read back from JSON).

        Returns
        -------
        Scenario

        Examples
        --------
        >>> import json
        >>> from mpctune.scenarios import Scenario, get
        >>> Scenario.from_dict(json.loads(json.dumps(get("mass-heavy").to_dict()))).name
        'mass-heavy'
        """
        p = dict(d.get("params", {}))
        for k in ("path_centre", "noise_sigma", "burst_starts"):
            if k in p:
                p[k] = tuple(p[k])
        return cls(
            name=d["name"],
            description=d.get("description", ""),
            params=PaperScenario(**p),
            drift=tuple(d.get("drift", (1.0, 1.0))),
        )


def _scaled(sigma: Sequence[float], k: float) -> tuple[float, ...]:
    return tuple(k * s for s in sigma)


def _masses(k: float) -> dict[str, float]:
    return {f: k * _ROBOT_DEFAULTS[f] for f in MASS_FIELDS}


def _build_suite() -> dict[str, Scenario]:
    p = PaperScenario()
    quiet = {"burst_starts": ()}
    out = [
        Scenario("paper", "the paper's experiment: nominal noise with four x10 bursts", p),
        Scenario(
            "noise-low",
            "constant noise x0.3 of nominal, no bursts",
            p.replace(noise_sigma=_scaled(p.noise_sigma, 0.3), **quiet),
        ),
        Scenario(
            "noise-high",
            "constant noise x3 of nominal, no bursts",
            p.replace(noise_sigma=_scaled(p.noise_sigma, 3.0), **quiet),
        ),
        Scenario(
            "noise-drift",
            "noise drifting geometrically from x0.3 to x3 of nominal over the run, no bursts",
            p.replace(**quiet),
            drift=(0.3, 3.0),
        ),
        Scenario(
            "mass-heavy",
            "plant masses and inertia x1.5 the model's, paper's noise and bursts",
            p.replace(plant=_masses(1.5)),
        ),
        Scenario(
            "mass-light",
            "plant masses and inertia x0.5 the model's, paper's noise and bursts",
            p.replace(plant=_masses(0.5)),
        ),
        Scenario(
            "fast",
            "the same path (amplitude, 20 s) at x3 speed: 6 cycles of 3.33 s, paper's noise",
            p.replace(peak_speed=3 * p.peak_speed, cycle=p.cycle / 3, cycles=3 * p.cycles),
        ),
        Scenario(
            "model-error",
            "plant friction x2 the model's, sensor noise x0.01, no bursts: model errors dominate",
            p.replace(
                plant={"slider_friction": 2.0 * _ROBOT_DEFAULTS["slider_friction"]},
                noise_sigma=_scaled(p.noise_sigma, 0.01),
                **quiet,
            ),
        ),
    ]
    return {s.name: s for s in out}


#: The named scenarios, in table order.
SUITE: Mapping[str, Scenario] = _build_suite()


def names() -> list[str]:
    """Names of the suite's scenarios, in table order.

    Returns
    -------
    list of str

    Examples
    --------
    >>> from mpctune.scenarios import names
    >>> names()[:3]
    ['paper', 'noise-low', 'noise-high']
    """
    return list(SUITE)


def get(name: str) -> Scenario:
    """The suite's scenario ``name``.

    Parameters
    ----------
    name : str

    Returns
    -------
    Scenario

    Raises
    ------
    ValueError
        Unknown ``name`` (the message lists the names).

    Examples
    --------
    >>> from mpctune.scenarios import get
    >>> p = get("model-error").params
    >>> p.plant["slider_friction"] / p.robot.get("slider_friction", 20.0), p.burst_starts
    (2.0, ())
    """
    try:
        return SUITE[name]
    except KeyError:
        raise ValueError(
            f"scenario: unknown name {name!r}; expected one of {', '.join(SUITE)}"
        ) from None


def suite(selection: Sequence[str] | str | None = None, **overrides: Any) -> list[Scenario]:
    """Scenarios of the suite, optionally selected and with fields overridden.

    Parameters
    ----------
    selection : sequence of str or comma-separated str, optional
        Names (default all, in table order).
    **overrides
        Applied to every scenario with :meth:`Scenario.replace` (e.g. ``duration=2.0``).

    Returns
    -------
    list of Scenario

    Raises
    ------
    ValueError
        An empty selection, a repeated or unknown name.

    Examples
    --------
    >>> from mpctune.scenarios import suite
    >>> [s.name for s in suite("paper,fast", duration=2.0)], suite("fast")[0].params.duration
    (['paper', 'fast'], 20.0)
    """
    if selection is None:
        chosen = names()
    elif isinstance(selection, str):
        chosen = [n.strip() for n in selection.split(",") if n.strip()]
    else:
        chosen = list(selection)
    if not chosen:
        raise ValueError("scenarios: the selection is empty")
    if len(set(chosen)) != len(chosen):
        raise ValueError(f"scenarios: names repeated in {chosen}")
    return [get(n).replace(**overrides) if overrides else get(n) for n in chosen]
