"""Two masses joined by a spring, one force on each (2 inputs), positions measured; noise bursts.

The tuned controller (``CovarianceTuning.from_errors``) against its level ``q₀`` held fixed.
Run ``python examples/two_mass_spring.py [--plot FILE]``.
"""

import sys
from types import SimpleNamespace

import control
import mpctune as mt
import numpy as np
from matplotlib.figure import Figure
from mpctune.reference import closed_loop

plot = sys.argv[sys.argv.index("--plot") + 1] if "--plot" in sys.argv else None
m, kd = np.array([[1.0], [2.0]]), np.array([[1.0, -1.0], [-1.0, 1.0]])  # masses, coupling
a = np.block([[np.zeros((2, 2)), np.eye(2)], [-40.0 * kd / m, -0.4 * kd / m]])  # x = (p, v)
ss = control.ss(a, np.vstack([np.zeros((2, 2)), np.diag(1 / m[:, 0])]), np.eye(2, 4), 0)
ts, n, qu, rng = 0.05, 20, 1e-2 * np.eye(2), np.random.default_rng(1)
model, t = mt.LinearModel.from_control(ss, ts=ts), ts * np.arange(321)
w = np.tanh(3 * np.sin([0.3 * t, 0.2 * t + 1])).T  # smoothed set-point steps of both masses
std = np.full((300, 4), 0.001)  # nominal sensor noise; 20× in steps 60-99 and 200-239:
bursts = std * np.where(np.isin(np.arange(300) // 20, [3, 4, 10, 11]), 20.0, 1.0)[:, None]
plant = SimpleNamespace(simulate_step=lambda x, u, *_: model.a @ x + model.b @ u)  # x⁺ = Ax + Bu


def run(sigma, tuning=None, level=1.0):  # 300 steps; fixed Qy = level I unless tuned
    ctrl = mt.Controller(model, n, ts, level * np.eye(2), qu, tuning=tuning)
    return closed_loop(plant, ctrl, w, rng.normal(0.0, sigma))


calm = run(std)["prediction_error"][10:]  # nominal prediction errors, start-up dropped
tuning = mt.CovarianceTuning.from_errors(
    calm, model=model, horizon=n, ts=ts, qu=qu, reference=w, noise_std=std[0]
)
for name, log in (("fixed q0", run(bursts, level=tuning.level)), ("tuned", run(bursts, tuning))):
    e, du = log["x"][:-1, :2] - log["w"], np.diff(log["u"], axis=0)
    print(f"{name:8s} RMS error {np.sqrt(np.mean(e**2)):.4g}, RMS du {np.sqrt(np.mean(du**2)):.4g}")
if plot:
    ax_y, ax_q = Figure(figsize=(7, 4)).subplots(2, 1, sharex=True)
    ax_y.plot(log["t"], log["x"][:-1, :2], log["t"], log["w"], "--")
    ax_q.semilogy(log["t"], log["qy"][:, [0, 1], [0, 1]])  # the tuned Qy falls in the bursts
    ax_q.get_figure().savefig(plot)
