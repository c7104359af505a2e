"""Offset-free tracking on the plant suite: a disturbance model against the plain model.

On every output-feedback plant of :mod:`mpctune.plants` (a Kalman filter from the measured
outputs) and the CTMS motor speed of ``held_out_plants.py`` (held out: seen by no choice,
``qd`` included), under the scenario kinds where the model is wrong on average (``load``: an
input step from 40 % of the run; ``model-error``: the plant's ``B`` ×1.3) and ``calm`` (where
it is not):

* ``plain``: today's controller and filter, the recommended set-up and tuning;
* ``d fixed``: an input disturbance model in the controller and the filter, at the level
  ``q₀`` its own set-up chose, held fixed;
* ``d tuned``: the same with the recommended tuning.

Medians over seeds 300..307 (none of the set-up's, nor of the choice of ``qd``) of the RMS
error, the RMS ``Δu`` and, under ``load``, the load's steady offset (the mean over the last 10 %
of the run of ``y`` minus ``y`` of the same run without the load, relative to the RMS
reference) and the RMS error over the 20 % of the run after the load step (how fast it is
rejected). ``python examples/offset_free_plants.py`` (about 25 s).
"""

from __future__ import annotations

import warnings

import mpctune as mt
import numpy as np
from mpctune import plants
from mpctune.autosetup import SetupWarning, sweep_levels
from mpctune.loop import feedback_loop, loop_metrics

SEEDS = range(300, 308)
KINDS = ("calm", "load", "model-error")


def level(p, dist):
    ctrl, kf = p.controller(1.0, disturbance=dist), p.estimator(disturbance=dist)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", SetupWarning)
        ch = sweep_levels(controller=ctrl, estimator=kf, reference=p.reference(),
                          noise_std=np.array(p.noise))  # fmt: skip
    return ch.level


def tuning(p, kind, q0, dist):
    """φ from one calm run at q₀ (as the plant study), then the recommended law at q₀."""
    s = plants.scenario_inputs(p, kind)
    noise = np.asarray(mt.measurement_noise(np.tile(np.asarray(p.noise), (p.steps, 1)), 999))
    log = feedback_loop(s.plant, p.controller(q0, disturbance=dist), p.reference(), noise,
                        estimator=p.estimator(disturbance=dist))  # fmt: skip
    return mt.CovarianceTuning.from_errors(log["prediction_error"][p.steps // 10 :], level=q0)


def measure(p, kind, q0, dist, tuned):
    s = plants.scenario_inputs(p, kind)
    t = tuning(p, kind, q0, dist) if tuned else None
    k0 = round(0.4 * p.steps)
    out = []
    for seed in SEEDS:
        noise = np.asarray(mt.measurement_noise(s.noise_std, seed))
        ctrl, kf = p.controller(q0, tuning=t, disturbance=dist), p.estimator(disturbance=dist)
        log = feedback_loop(s.plant, ctrl, p.reference(), noise, estimator=kf, load=s.load)
        e, du = loop_metrics(log)
        err = log["y"] - log["w"]
        scale = float(np.sqrt(np.mean(np.sum(log["w"] ** 2, axis=1)))) or 1.0
        offset, after = np.nan, np.nan
        if s.load is not None:  # the load's lasting effect: against the same run without it
            calm = feedback_loop(s.plant, ctrl, p.reference(), noise, estimator=kf)
            tail = (log["y"] - calm["y"])[-max(1, p.steps // 10) :].mean(axis=0)
            offset = float(np.linalg.norm(tail)) / scale
            window = err[k0 : k0 + max(1, p.steps // 5)]
            after = float(np.sqrt(np.mean(np.sum(window**2, axis=1))))
        out.append((e, du, offset, after))
    return np.median(np.array(out), axis=0)


def main():
    # The suite's output-feedback plants, then the held-out CTMS motor speed of
    # examples/held_out_plants.py, which no choice (level rule, law, qd) ever saw.
    from held_out_plants import register

    register()
    names = [n for n in plants.names() if plants.get(n).feedback == "output"]
    print(f"{'plant':15} {'kind':12} {'setting':8} {'q0':>9} {'RMS e':>10} {'RMS du':>10} "
          f"{'offset':>9} {'e after load':>12}")  # fmt: skip
    for name in names:
        p = plants.get(name)
        q = {None: level(p, None), "input": level(p, "input")}
        for kind in KINDS:
            for label, dist, tuned in (("plain", None, True), ("d fixed", "input", False),
                                       ("d tuned", "input", True)):  # fmt: skip
                e, du, off, after = measure(p, kind, q[dist], dist, tuned)
                load = f"{off:9.2e} {after:12.4g}" if kind == "load" else ""
                print(f"{name:15} {kind:12} {label:8} {q[dist]:9.3g} {e:10.4g} {du:10.4g} {load}")


if __name__ == "__main__":
    main()
