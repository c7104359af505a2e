"""The paper's experiment (DESIGN §4) as a dataclass of plain parameters.

:class:`PaperScenario` holds every number of the experiment, including the tuning law
``law`` and the scale ``phi`` of the tuned controller: they reach the controller only
through these fields (``PaperScenario(law="factor")`` or ``s.replace(phi=1e7)``).
:func:`steps` gives the number of closed-loop steps and :func:`resolve_backend` the
module (compiled core or NumPy twin) the other functions of :mod:`mpctune.paper` build on.
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Mapping
from dataclasses import dataclass, field
from typing import Any

from mpctune._backend import resolve_backend

__all__ = ["PaperScenario", "resolve_backend", "steps"]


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
        Tuning law of the tuned controller, ``Qy = C̃⁻¹`` or ``C̃⁻²`` (default "precision").
    phi : float or None
        Fixed ``φ`` of the tuned controller; ``None`` (default): :func:`run_paper`
        calibrates it with :func:`calibrate_phi` (:func:`make_controller` alone uses 1).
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

    Notes
    -----
    ``law`` and ``phi`` reach the tuned controller only through these fields: override
    them like any other field, ``s.replace(law="factor", phi=1e7)``. The keywords
    ``law=``/``phi=`` of :func:`make_controller` and :func:`run_paper` are deprecated
    aliases of exactly that.

    Examples
    --------
    >>> from mpctune.paper import PaperScenario, steps
    >>> s = PaperScenario(duration=2.0)
    >>> steps(s), s.law, s.burst_starts
    (100, 'precision', (4.0, 6.0, 14.0, 16.0))
    >>> s.replace(law="factor", phi=1e7).phi
    10000000.0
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
        >>> from mpctune.paper import PaperScenario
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
        >>> from mpctune.paper import PaperScenario
        >>> d = PaperScenario().to_dict()
        >>> d["ts"], d["horizon"], d["robot"]
        (0.02, 10, {})
        """
        d = dataclasses.asdict(self)
        d["robot"] = dict(self.robot)
        d["plant"] = dict(self.plant)
        return d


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
    >>> from mpctune.paper import PaperScenario, steps
    >>> steps(PaperScenario())
    1000
    """
    return round(s.duration / s.ts)
