"""Controller settings and the sweep grid (settings × scenarios × seeds).

A :class:`Setting` is one controller: either **fixed**, ``Qy = qy·I``, or **tuned**, a
free mapping of :class:`mpctune.CovarianceTuning` keyword arguments (``law``,
``forgetting`` or ``half_time``, ``initial_dispersion``, ``min_dispersion`` and any
keyword a newer law adds) plus the φ mode: φ from the scenario's automatic set-up
(:func:`mpctune.paper.calibrate_phi`) times ``phi_factor``, or a fixed ``phi``.
Both kinds may override the scenario's ``Qu`` scale (``qu``) and ``solver``.

A :class:`Grid` is the product of settings, scenarios and seeds; :func:`default_grid`
answers "is on-line tuning better than the best fixed weight?", :func:`load_grid`
reads a TOML file (Python ≥ 3.11's ``tomllib``, or the ``tomli`` package on 3.10).
"""

from __future__ import annotations

import dataclasses
import hashlib
import json
import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from mpctune import scenarios as _suite
from mpctune.scenarios import Scenario

__all__ = [
    "DEFAULT_FIXED_QY",
    "Grid",
    "Setting",
    "cell_key",
    "default_grid",
    "default_settings",
    "fixed_settings",
    "load_grid",
]

#: Fixed weights of the default grid: ``Qy = c·I``, c = 10^-3 … 10^3, six per decade
#: (37 values, with the paper's baseline c = 1). A coarser front flatters a tuned setting
#: that falls between two of its points (log–log interpolation across a bend): with two per
#: decade the recommended setting's regret in ``noise-low`` read −42 % / −38 %, with six
#: −10 % / −13 %.
DEFAULT_FIXED_QY: tuple[float, ...] = tuple(float(10.0 ** (k / 6)) for k in range(-18, 19))


def _fmt_c(c: float) -> str:
    return f"{c:.3g}"


@dataclass(frozen=True)
class Setting:
    """One controller setting of a sweep.

    Parameters
    ----------
    name : str
        Identifier in tables (unique within a grid).
    qy : float
        ``Qy = qy·I`` of the fixed controller; for a tuned one, the weight before the
        first tuning step (default 1).
    tuning : mapping or None
        ``None``: fixed weight. Otherwise keyword arguments of ``CovarianceTuning``
        over the scenario's own ``forgetting``, ``initial_dispersion``, ``law`` and
        ``min_dispersion`` (``half_time`` replaces ``forgetting``); ``phi`` must not be
        in it (see ``phi``/``phi_factor``).
    phi : float or None
        Fixed φ; ``None`` (default) takes the scenario's calibrated φ.
    phi_factor : float
        Multiplies the calibrated φ (default 1); only with ``phi=None``.
    qu : float or None
        ``Qu = qu·I``; ``None`` keeps the scenario's.
    solver : {"qr", "riccati"} or None
        ``None`` keeps the scenario's.
    setup : {"auto"} or None
        ``"auto"``: the level ``q₀`` and φ come from the automatic set-up on the scenario's
        calm conditions (:func:`mpctune.sweep.engine.auto_setup`), not from ``phi``.

    Examples
    --------
    >>> from mpctune.sweep.grid import Setting
    >>> s = Setting("precision-fast", tuning={"law": "precision", "half_time": 2.0})
    >>> s.tuned, s.calibrated, Setting.fixed(0.03).name
    (True, True, 'fixed-0.03')
    """

    name: str
    qy: float = 1.0
    tuning: Mapping[str, Any] | None = None
    phi: float | None = None
    phi_factor: float = 1.0
    qu: float | None = None
    solver: str | None = None
    setup: str | None = None

    def __post_init__(self) -> None:
        if not isinstance(self.name, str) or not self.name or "," in self.name:
            raise ValueError(
                f"name: expected a non-empty string without ',' but found {self.name!r}"
            )
        if not (self.qy > 0 and math.isfinite(self.qy)):
            raise ValueError(f"qy: must be a finite number > 0 but found {self.qy}")
        if self.tuning is not None:
            if not isinstance(self.tuning, Mapping):
                raise TypeError(
                    f"tuning: expected a mapping or None but found {type(self.tuning).__name__}"
                )
            if "phi" in self.tuning:
                raise ValueError("tuning: give φ as Setting.phi or Setting.phi_factor, not 'phi'")
            object.__setattr__(self, "tuning", dict(self.tuning))
        if self.phi is not None and not (self.phi > 0 and math.isfinite(self.phi)):
            raise ValueError(f"phi: must be a finite number > 0 but found {self.phi}")
        if not (self.phi_factor > 0 and math.isfinite(self.phi_factor)):
            raise ValueError(f"phi_factor: must be a finite number > 0 but found {self.phi_factor}")
        if self.phi is not None and self.phi_factor != 1.0:
            raise ValueError("phi_factor: only with phi=None (a calibrated φ)")
        if self.qu is not None and not (self.qu > 0 and math.isfinite(self.qu)):
            raise ValueError(f"qu: must be a finite number > 0 but found {self.qu}")
        if self.solver not in (None, "qr", "riccati"):
            raise ValueError(f"solver: must be 'qr', 'riccati' or None but found {self.solver!r}")
        if self.setup not in (None, "auto"):
            raise ValueError(f"setup: must be 'auto' or None but found {self.setup!r}")
        if self.setup == "auto":
            if self.tuning is None:
                raise ValueError("setup: 'auto' needs a tuning mapping")
            if "level" in self.tuning or self.phi is not None or self.phi_factor != 1.0:
                raise ValueError("setup: 'auto' chooses level and φ; give neither")

    @property
    def tuned(self) -> bool:
        """Whether ``Qy`` is tuned on line."""
        return self.tuning is not None

    @property
    def calibrated(self) -> bool:
        """Whether the setting needs the scenario's calibrated φ."""
        return self.tuned and self.phi is None

    def to_dict(self) -> dict[str, Any]:
        """Plain JSON-friendly dict of every field.

        Examples
        --------
        >>> from mpctune.sweep.grid import Setting
        >>> Setting.fixed(0.5).to_dict()["qy"]
        0.5
        """
        d = dataclasses.asdict(self)
        d["tuning"] = None if self.tuning is None else dict(self.tuning)
        return d

    @classmethod
    def fixed(cls, c: float, **kw: Any) -> Setting:
        """The fixed setting ``Qy = c·I``, named ``fixed-<c>``.

        Examples
        --------
        >>> from mpctune.sweep.grid import Setting
        >>> s = Setting.fixed(1e-3, qu=1e-6)
        >>> s.name, s.qy, s.qu, s.tuned
        ('fixed-0.001', 0.001, 1e-06, False)
        """
        return cls(name=kw.pop("name", f"fixed-{_fmt_c(c)}"), qy=float(c), **kw)


def fixed_settings(values: Sequence[float] = DEFAULT_FIXED_QY, **kw: Any) -> list[Setting]:
    """Fixed settings ``Qy = c·I`` for every ``c`` in ``values``.

    Examples
    --------
    >>> from mpctune.sweep.grid import fixed_settings
    >>> [s.name for s in fixed_settings([0.01, 0.1, 1.0])]
    ['fixed-0.01', 'fixed-0.1', 'fixed-1']
    """
    return [Setting.fixed(c, **kw) for c in values]


def default_settings() -> list[Setting]:
    """The default grid's settings: 37 fixed weights and 4 tuned laws.

    Tuned: ``recommended`` (the package's recommendation, :data:`mpctune.autosetup.RECOMMENDED`
    with level and φ from the automatic set-up), ``precision`` (the paper's law, calibrated
    φ), ``factor`` (``Qy = C̃⁻²``, calibrated φ) and ``precision-phi/0.03`` (the paper's law
    with φ ×1/0.03, so that ``Qy`` sits near ``0.03·I`` on nominal noise).

    Examples
    --------
    >>> from mpctune.sweep.grid import default_settings
    >>> settings = default_settings()
    >>> len(settings), sum(s.tuned for s in settings), settings[-4].name
    (41, 4, 'recommended')
    """
    from mpctune.autosetup import RECOMMENDED

    return [
        *fixed_settings(),
        Setting("recommended", tuning=dict(RECOMMENDED), setup="auto"),
        Setting("precision", tuning={"law": "precision"}),
        Setting("factor", tuning={"law": "factor"}),
        Setting("precision-phi/0.03", tuning={"law": "precision"}, phi_factor=1 / 0.03),
    ]


def _canon(obj: Any) -> Any:
    """JSON-canonical form: tuples → lists, floats exact (repr), mapping keys sorted."""
    if isinstance(obj, Mapping):
        return {str(k): _canon(v) for k, v in sorted(obj.items(), key=lambda kv: str(kv[0]))}
    if isinstance(obj, (list, tuple)):
        return [_canon(v) for v in obj]
    if isinstance(obj, (np.floating, float)):
        return float(obj)
    if isinstance(obj, np.integer):
        return int(obj)
    return obj


def _digest(obj: Any) -> str:
    text = json.dumps(_canon(obj), sort_keys=True, allow_nan=True, separators=(",", ":"))
    return hashlib.sha256(text.encode()).hexdigest()


def cell_key(scenario: Scenario, setting: Setting, seed: int, version: str) -> str:
    """Key of one run: hash of the scenario's and setting's full parameters, seed, version.

    Every field counts (names too, as the rows carry them) except the scenario's
    ``description``, which is prose.

    Examples
    --------
    >>> from mpctune.scenarios import get
    >>> from mpctune.sweep.grid import Setting, cell_key
    >>> key = [cell_key(get("paper"), Setting.fixed(1.0), seed, "0.1.0") for seed in (0, 0, 1)]
    >>> key[0] == key[1] != key[2]
    True
    """
    sc = {k: v for k, v in scenario.to_dict().items() if k != "description"}
    return _digest(
        {
            "scenario": sc,
            "setting": setting.to_dict(),
            "seed": int(seed),
            "version": str(version),
        }
    )[:24]


@dataclass(frozen=True)
class Grid:
    """Settings × scenarios × seeds.

    Parameters
    ----------
    scenarios : sequence of Scenario
    settings : sequence of Setting
    seeds : sequence of int

    Examples
    --------
    >>> from mpctune.scenarios import suite
    >>> from mpctune.sweep.grid import Grid, fixed_settings
    >>> grid = Grid(suite("paper,fast"), fixed_settings([0.01, 1.0]), seeds=range(3))
    >>> grid.n_cells
    12
    """

    scenarios: Sequence[Scenario]
    settings: Sequence[Setting]
    seeds: Sequence[int] = field(default_factory=lambda: tuple(range(20)))

    def __post_init__(self) -> None:
        object.__setattr__(self, "scenarios", tuple(self.scenarios))
        object.__setattr__(self, "settings", tuple(self.settings))
        object.__setattr__(self, "seeds", tuple(int(s) for s in self.seeds))
        for what, items in (("scenarios", self.scenarios), ("settings", self.settings)):
            if not items:
                raise ValueError(f"{what}: the grid needs at least one")
            names = [x.name for x in items]
            if len(set(names)) != len(names):
                raise ValueError(f"{what}: names must be unique but found {names}")
        if not self.seeds:
            raise ValueError("seeds: the grid needs at least one")
        if len(set(self.seeds)) != len(self.seeds):
            raise ValueError(f"seeds: repeated in {self.seeds}")
        if any(s < 0 for s in self.seeds):
            raise ValueError(f"seeds: must be >= 0 but found {self.seeds}")

    @property
    def n_cells(self) -> int:
        """Number of closed-loop runs."""
        return len(self.scenarios) * len(self.settings) * len(self.seeds)

    def select(
        self,
        *,
        scenarios: Sequence[str] | None = None,
        settings: Sequence[str] | None = None,
        seeds: Sequence[int] | None = None,
    ) -> Grid:
        """A sub-grid by names (in the grid's order) and/or other seeds.

        Examples
        --------
        >>> from mpctune.sweep import default_grid
        >>> names = ["fixed-1", "recommended"]
        >>> g = default_grid().select(scenarios=["paper"], settings=names, seeds=[7])
        >>> g.n_cells, [s.name for s in g.settings]
        (2, ['fixed-1', 'recommended'])
        """

        def pick(items, wanted, what):
            if wanted is None:
                return items
            known = {x.name: x for x in items}
            bad = [w for w in wanted if w not in known]
            if bad:
                raise ValueError(f"{what}: unknown {bad}; expected some of {list(known)}")
            return [x for x in items if x.name in set(wanted)]

        return Grid(
            pick(self.scenarios, scenarios, "scenarios"),
            pick(self.settings, settings, "settings"),
            self.seeds if seeds is None else seeds,
        )

    def with_overrides(self, **overrides: Any) -> Grid:
        """Every scenario with :meth:`Scenario.replace` ``(**overrides)`` (e.g. duration).

        Examples
        --------
        >>> from mpctune.sweep import default_grid
        >>> default_grid(1).with_overrides(duration=2.0).scenarios[0].params.duration
        2.0
        """
        if not overrides:
            return self
        return Grid([s.replace(**overrides) for s in self.scenarios], self.settings, self.seeds)


def default_grid(seeds: int | Sequence[int] = 20) -> Grid:
    """The whole suite × :func:`default_settings` × seeds ``0..seeds-1`` (default 20).

    Examples
    --------
    >>> from mpctune.sweep import default_grid
    >>> g = default_grid()
    >>> len(g.scenarios), len(g.settings), len(g.seeds), g.n_cells
    (8, 41, 20, 6560)
    """
    seq = range(seeds) if isinstance(seeds, int) else seeds
    return Grid(_suite.suite(), default_settings(), seq)


# --------------------------------------------------------------------------- TOML
def _toml_loads(text: str) -> dict[str, Any]:
    try:
        import tomllib
    except ModuleNotFoundError:  # Python 3.10
        try:
            import tomli as tomllib  # type: ignore[no-redef]
        except ModuleNotFoundError:
            raise RuntimeError(
                "grid: reading a TOML grid needs Python >= 3.11 or the 'tomli' package"
            ) from None
    return tomllib.loads(text)


_SETTING_KEYS = {f.name for f in dataclasses.fields(Setting)}


def _setting(d: Mapping[str, Any], where: str) -> Setting:
    bad = set(d) - _SETTING_KEYS
    if bad:
        raise ValueError(
            f"{where}: unknown keys {sorted(bad)}; expected some of {sorted(_SETTING_KEYS)}"
        )
    if "name" not in d:
        raise ValueError(f"{where}: needs a 'name'")
    try:
        return Setting(**d)
    except (TypeError, ValueError) as exc:
        raise ValueError(f"{where}: {exc}") from None


def parse_grid(data: Mapping[str, Any]) -> Grid:
    """A :class:`Grid` from the parsed TOML structure (see :func:`load_grid`)."""
    known = {"seeds", "scenarios", "overrides", "fixed", "settings", "scenario"}
    bad = set(data) - known
    if bad:
        raise ValueError(
            f"grid: unknown top-level keys {sorted(bad)}; expected some of {sorted(known)}"
        )
    seeds = data.get("seeds", 20)
    seeds = range(seeds) if isinstance(seeds, int) else seeds
    custom = {}
    for i, sd in enumerate(data.get("scenario", [])):
        where = f"scenario[{i}]"
        sd = dict(sd)
        base = _suite.get(sd.pop("base", "paper"))
        name = sd.pop("name", None)
        if name is None:
            raise ValueError(f"{where}: needs a 'name'")
        desc = sd.pop("description", base.description)
        try:
            custom[name] = base.replace(name=name, description=desc, **sd)
        except (TypeError, ValueError) as exc:
            raise ValueError(f"{where}: {exc}") from None
    names = data.get("scenarios")
    if names is None:
        names = [*_suite.names(), *(n for n in custom if n not in _suite.SUITE)]
    scen = [custom[n] if n in custom else _suite.get(n) for n in names]
    settings: list[Setting] = []
    fixed = data.get("fixed")
    if fixed is not None:
        fixed = dict(fixed)
        if "geomspace" in fixed:
            lo, hi, n = fixed.pop("geomspace")
            values = [float(v) for v in np.geomspace(float(lo), float(hi), int(n))]
        else:
            values = [float(v) for v in fixed.pop("qy", DEFAULT_FIXED_QY)]
        bad = set(fixed) - {"qu", "solver"}
        if bad:
            raise ValueError(
                f"fixed: unknown keys {sorted(bad)}; expected qy or geomspace, qu, solver"
            )
        settings += fixed_settings(values, **fixed)
    for i, sd in enumerate(data.get("settings", [])):
        settings.append(_setting(sd, f"settings[{i}]"))
    if not settings:
        settings = default_settings()
    grid = Grid(scen, settings, seeds)
    return grid.with_overrides(**dict(data.get("overrides", {})))


def load_grid(path: str | Path) -> Grid:
    """Read a grid from a TOML file.

    Format (every table optional; missing parts take the defaults)::

        seeds = 20                      # or a list [0, 1, 5]
        scenarios = ["paper", "fast"]   # default: the whole suite (+ custom scenarios)

        [overrides]                     # applied to every scenario (PaperScenario fields)
        duration = 20.0

        [fixed]                         # fixed weights Qy = c I
        geomspace = [1e-5, 1.0, 16]     # or qy = [0.01, 0.03, 1.0]
        # qu = 1e-8, solver = "qr"

        [[settings]]                    # tuned (or extra fixed) settings
        name = "precision"
        tuning = { law = "precision", forgetting = 0.93 }
        phi_factor = 1.0                # or phi = 1.2e7

        [[scenario]]                    # a custom scenario, from a suite member
        name = "paper-slow"
        base = "paper"
        peak_speed = 0.03

    Without a ``[fixed]`` table and ``[[settings]]``, the settings are
    :func:`default_settings`.

    Examples
    --------
    >>> import os, tempfile
    >>> from mpctune.sweep import load_grid
    >>> path = os.path.join(tempfile.mkdtemp(), "grid.toml")
    >>> with open(path, "w") as f:
    ...     _ = f.write('seeds = 2\\nscenarios = ["paper"]\\n[fixed]\\nqy = [0.01, 1.0]\\n')
    >>> g = load_grid(path)
    >>> [s.name for s in g.settings], list(g.seeds), g.n_cells
    (['fixed-0.01', 'fixed-1'], [0, 1], 4)
    """
    text = Path(path).read_text(encoding="utf-8")
    return parse_grid(_toml_loads(text))
