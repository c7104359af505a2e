"""Two masses joined by a spring, one force on each (2 inputs), positions measured; noise bursts.

The tuned controller (``CovarianceTuning.from_errors``) against its level ``q₀`` held fixed and
against nine fixed weights around it, all on the same noise: the tuned point is beyond that front.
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


def run(sigma, tuning=None, level=1.0, seed=None):  # 300 steps; fixed Qy = level I unless tuned
    ctrl = mt.Controller(model, n, ts, level * np.eye(2), qu, tuning=tuning)
    noise = (rng if seed is None else np.random.default_rng(seed)).normal(0.0, sigma)
    return closed_loop(plant, ctrl, w, noise)


def score(log):  # RMS position error, RMS Δu
    e, du = log["x"][:-1, :2] - log["w"], np.diff(log["u"], axis=0)
    return np.sqrt(np.mean(e**2)), np.sqrt(np.mean(du**2))


calm = run(std)["prediction_error"][10:]  # nominal prediction errors, start-up dropped
tuning = mt.CovarianceTuning.from_errors(
    calm, model=model, horizon=n, ts=ts, qu=qu, reference=w, noise_std=std[0]
)
log = run(bursts, tuning, seed=5)
for name, (e, du) in (
    ("fixed q0", score(run(bursts, level=tuning.level, seed=5))),
    ("tuned", score(log)),
):
    print(f"{name:8s} RMS error {e:.4g}, RMS du {du:.4g}")
e_t, du_t = score(log)
fixed = [score(run(bursts, level=tuning.level * 10**k, seed=5)) for k in np.linspace(-1, 1, 9)]
better = sum(e <= e_t and d <= du_t for e, d in fixed)
print(f"fixed weights q0·10^(-1..1) better in both: {better} of 9")
if plot:
    ax_y, ax_q = Figure(figsize=(7, 4)).subplots(2, 1, sharex=True)
    ax_y.plot(log["t"], log["x"][:-1, :2], log["t"], log["w"], "--")
    ax_q.semilogy(log["t"], log["qy"][:, [0, 1], [0, 1]])  # the tuned Qy falls in the bursts
    ax_q.get_figure().savefig(plot)
