"""The recommended set-up on two plants that no choice of the rule or the law ever saw.

CTMS (Univ. of Michigan Control Tutorials) "DC Motor Speed" (J = 0.01, b = 0.1, K = 0.01,
R = 1, L = 0.5; speed measured through a Kalman filter, ±1 rad/s square wave) and "Cruise
Control" (m = 1000 kg, b = 50 N s/m; speed measured, ±2 m/s steps, ±1000 N). Both join the
suite for this run only, then the plant study of README "On other plants" runs on them:
``python examples/held_out_plants.py`` (seeds 300..307, about a minute).
"""

import numpy as np
from mpctune import plants
from mpctune.sweep import plants as study


def square(t, period, amp):
    return np.where(np.floor(t / (0.5 * period)) % 2 == 0, amp, -amp)


j, b, k, r, ind = 0.01, 0.1, 0.01, 1.0, 0.5
extra = [
    plants.Plant(
        "motor-speed", "DC-motor speed, speed through a filter", "CTMS, DC Motor Speed",
        [[-b / j, k / j], [-k / ind, -r / ind]], [[0], [1 / ind]], [[1, 0]],
        ts=0.05, horizon=20, qu=1.0, duration=20.0,
        task=lambda t: square(t, 8.0, 1.0)[:, None], noise=(0.01,), feedback="output",
        load=(0.5,), process_std=1.0, kind=("stable", "SISO"),
    ),
    plants.Plant(
        "cruise", "car speed from the engine force", "CTMS, Cruise Control",
        [[-50 / 1000]], [[1 / 1000]], [[1]],
        ts=0.5, horizon=20, qu=1e-6, duration=200.0,
        task=lambda t: square(t, 100.0, 2.0)[:, None], noise=(0.05,),
        u_min=-1000.0, u_max=1000.0, load=(50.0,), kind=("stable", "SISO", "slow", "limits"),
    ),
]  # fmt: skip


def register():
    """Add the two plants to :data:`mpctune.plants.PLANTS` (for this process); their names."""
    for p in extra:
        plants.PLANTS[p.name] = p
    return [p.name for p in extra]


if __name__ == "__main__":
    names = register()
    rows, setups = study.run_study(names, seeds=range(300, 308), workers=0)
    print(study.format_report(study.analyse(rows), setups, list(range(300, 308))))
