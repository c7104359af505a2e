"""The paper's robot measuring its pose only (encoders), velocities estimated by a Kalman filter.

The paper's run (figure-eight, noise bursts ×10 at 4, 6, 14 and 16 s): the controller is
fed either the noisy full state (as in the paper), or ``x̂ = kf.update(y, u_prev)`` from the
measured pose ``y = (x, y, ψ) + noise``, with the same noise samples (seeds 0..4). Tuned (φ
from the untuned run on nominal noise, the paper's set-up) against untuned; with encoders the
tuning takes the filter's innovation as its prediction error (``prediction_error=``).
Run ``python examples/robot_encoders.py``.
"""

import mpctune as mt
import numpy as np
from mpctune import paper
from mpctune.metrics import run_metrics

s = paper.PaperScenario()
t_len, ts, n = paper.steps(s), s.ts, s.horizon
w, robot, plant = paper.reference_path(s), paper.make_robot(s), paper.make_plant(s)
q = np.diag([1e-10] * 3 + [1e-6] * 3)  # process noise: model error, mostly in the velocities
r = np.diag(np.square(s.noise_sigma[:3]))  # the encoders' nominal noise


def estimated(ctrl, noise):
    """Closed loop on ``x̂`` from the pose measurement ``x[:3] + noise[:, :3]``."""
    ctrl.reset()
    kf = mt.KalmanFilter(robot, ts, q, r, p0=np.diag(np.r_[np.diag(r), [1e-6] * 3]))
    xs, us, es = [np.zeros(6)], [np.zeros(4)], []  # x_0 at rest at the centre; u_{-1} = 0
    for k in range(t_len):
        x_hat = kf.update(xs[k][:3] + noise[k, :3], us[k])  # y_k and u_{k-1}
        us.append(ctrl.step(x_hat, w[k + 1 : k + 1 + n], prediction_error=kf.innovation))
        es.append(ctrl.prediction_error)
        xs.append(plant.simulate_step(xs[k], us[-1], ts, s.substeps))
    return {"x": np.array(xs[:-1]), "u": np.array(us[1:]), "w": w[:t_len], "e": np.array(es)}


def full(ctrl, noise):
    return mt.closed_loop(plant, ctrl, w, noise, substeps=s.substeps)


SEEDS = range(5)  # the paper run's noise for seeds 0..4; the table shows means over them
noise = [np.asarray(mt.measurement_noise(paper.noise_std(s), seed)) for seed in SEEDS]
calm = np.asarray(mt.measurement_noise(paper.noise_std(s, bursts=False), s.calibration_seed))
print(
    f"{'feedback':10s} {'controller':10s} {'RMS error [mm]':>14s} {'peak |u| [N]':>12s}"
    f" {'RMS u [N]':>10s} {'RMS du [N]':>10s}"
)
for feedback, run, key in (("full state", full, "prediction_error"), ("encoders", estimated, "e")):
    untuned = paper.make_controller(s, tuned=False)
    phi = mt.calibrate_phi(run(untuned, calm)[key][s.calibration_skip :])  # nominal e → φ
    tuned = paper.make_controller(s.replace(phi=phi), tuned=True)
    for name, ctrl in (("untuned", untuned), ("tuned", tuned)):
        per_seed = [run_metrics(run(ctrl, v)) for v in noise]
        m = {k: np.mean([p[k] for p in per_seed]) for k in per_seed[0]}
        print(
            f"{feedback:10s} {name:10s} {m['rms_pos_mm']:14.4f} {m['max_abs_u']:12.2f}"
            f" {m['rms_u']:10.3f} {m['rms_du']:10.3f}"
        )
