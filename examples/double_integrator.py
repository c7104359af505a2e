"""Double integrator from python-control, a tuned controller, a noisy closed loop.

Run ``python examples/double_integrator.py [--plot FILE]``.
"""

import sys
from types import SimpleNamespace

import control
import mpctune as mt
import numpy as np
from matplotlib.figure import Figure
from mpctune.reference import closed_loop

plot = sys.argv[sys.argv.index("--plot") + 1] if "--plot" in sys.argv else None
ts, n, qu, std = 0.1, 20, 1e-2 * np.eye(1), np.full(2, 0.001)  # std: state measurement noise
ss = control.ss([[0, 1], [0, 0]], [[0], [1]], [[1, 0]], 0)  # position y = x₁, force u
model, rng = mt.LinearModel.from_control(ss, ts=ts), np.random.default_rng(0)
w = np.tanh(3 * np.sin(0.3 * ts * np.arange(221)))[:, None]  # smoothed set-point steps
plant = SimpleNamespace(simulate_step=lambda x, u, *_: model.a @ x + model.b @ u)  # x⁺ = Ax + Bu


def run(tuning=None):  # 200 steps; Qy = I unless tuned
    ctrl = mt.Controller(model, n, ts, np.eye(1), qu, tuning=tuning)
    return closed_loop(plant, ctrl, w, rng.normal(0, std, (200, 2)))


errors = run()["prediction_error"][10:]  # nominal prediction errors, start-up dropped
tuning = mt.CovarianceTuning.from_errors(
    errors, model=model, horizon=n, ts=ts, qu=qu, reference=w, noise_std=std
)
log = run(tuning)
e, du = log["x"][:-1, :1] - log["w"], np.diff(log["u"], axis=0)
print(f"{tuning}\nRMS error {np.sqrt(np.mean(e**2)):.4g}, RMS du {np.sqrt(np.mean(du**2)):.4g}")
if plot:
    fig = Figure(figsize=(7, 4))
    ax_y, ax_u = fig.subplots(2, 1, sharex=True)
    ax_y.plot(log["t"], log["x"][:-1, 0], log["t"], log["w"][:, 0], "--")
    ax_u.step(log["t"], log["u"][:, 0], where="post")
    fig.savefig(plot)
