"""The paper's experiment (DESIGN §4): its scenario, path, noise, set-up and runs.

:class:`PaperScenario` holds every number of the experiment as a frozen dataclass; the
functions turn it into arrays, robots and controllers and run them:

* :mod:`~mpctune.paper.scenario` — :class:`PaperScenario`, :func:`steps`,
  :func:`resolve_backend`;
* :mod:`~mpctune.paper.path` — :func:`reference_path`, the closed, C²-smooth figure-eight
  driven ``cycles`` times, previewed by the horizon (:func:`time_law`,
  :func:`path_amplitude`, :func:`reference_velocity`);
* :mod:`~mpctune.paper.noise` — :func:`noise_std` / :func:`burst_mask`, the nominal
  measurement noise with the ×``burst_gain`` windows, and :func:`shared_noise`;
* :mod:`~mpctune.paper.setup` — :func:`make_robot`, :func:`make_plant`,
  :func:`make_controller` (model, "real" plant, untuned / tuned controller),
  :func:`input_limits`, :func:`robot_parameters`;
* :mod:`~mpctune.paper.run` — :func:`simulate` (closed loop for several seeds),
  :func:`calibrate_phi` (the paper's automatic set-up of ``φ``) and :func:`run_paper`
  (the experiment);
* :mod:`~mpctune.paper.result` — :class:`PaperResult`, its metrics table and captions.

The tuned controller's law and ``φ`` are the scenario's fields: override them like any
other, ``s.replace(law="factor", phi=1e7)``.

Backends: functions take ``backend`` — the compiled ``mpctune`` package (default, also
``"rust"``), or the NumPy twin ``mpctune.reference`` (``"reference"``), or any module
with the same names. See :func:`resolve_backend`. :mod:`mpctune.scenario` is an alias of
this package, kept for the code written before it.

Examples
--------
>>> from mpctune.paper import PaperScenario, run_paper
>>> r = run_paper(PaperScenario(duration=0.5, phi=1e7), seeds=[0])
>>> r.describe().split(", ", 1)[1]
'law=precision, phi=1e+07, seed=0, 0.5 s (T=25 steps)'
"""

from __future__ import annotations

from .noise import burst_mask, noise_std, shared_noise
from .path import path_amplitude, reference_path, reference_velocity, time_law
from .result import PaperResult, seed_label
from .run import calibrate_phi, run_paper, simulate
from .scenario import PaperScenario, resolve_backend, steps
from .setup import input_limits, make_controller, make_plant, make_robot, robot_parameters

__all__ = [
    "PaperResult",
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
    "robot_parameters",
    "run_paper",
    "seed_label",
    "shared_noise",
    "simulate",
    "steps",
    "time_law",
]
