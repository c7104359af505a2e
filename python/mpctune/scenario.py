"""Alias of :mod:`mpctune.paper`, kept for the code written before the package.

The paper's experiment used to live here (the scenario, path, noise, set-up and
simulation) and in the module ``mpctune.paper`` (the run). It is now the package
:mod:`mpctune.paper`; this module re-exports every public name this module had, so
``from mpctune.scenario import PaperScenario`` and ``from mpctune import scenario as sc``
keep working. New code imports from :mod:`mpctune.paper`.

Examples
--------
>>> from mpctune import paper, scenario
>>> scenario.PaperScenario is paper.PaperScenario
True
"""

from __future__ import annotations

from mpctune.paper import (
    PaperScenario,
    burst_mask,
    calibrate_phi,
    input_limits,
    make_controller,
    make_plant,
    make_robot,
    noise_std,
    path_amplitude,
    reference_path,
    reference_velocity,
    resolve_backend,
    simulate,
    steps,
    time_law,
)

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
