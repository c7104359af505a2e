"""Alias of :mod:`mpctune.paper`, kept for the code written before the package.

The paper's experiment used to live here (the scenario, path, noise, set-up and
simulation) and in the module ``mpctune.paper`` (the run). It is now the package
:mod:`mpctune.paper`; this module re-exports every public name of it, so
``from mpctune.scenario import PaperScenario`` and ``from mpctune import scenario as sc``
keep working. New code imports from :mod:`mpctune.paper`.

Examples
--------
>>> from mpctune import paper, scenario
>>> scenario.PaperScenario is paper.PaperScenario, scenario.__all__ == paper.__all__
(True, True)
"""

from __future__ import annotations

from mpctune import paper as _paper
from mpctune.paper import *  # noqa: F403  (the alias: every public name of mpctune.paper)

__all__ = list(_paper.__all__)
