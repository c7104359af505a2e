"""Two masses on a spring, a force on each, positions measured: model, tuning, run, figure."""

import sys
import tempfile
from functools import partial
from types import SimpleNamespace

import control
import mpctune as mt
import numpy as np

k = np.array([[1.0, -1.0], [-1.0, 1.0]])  # spring 40 N/m, damper 0.4 N s/m, masses 1 kg
a = np.block([[0 * k, np.eye(2)], [-40 * k, -0.4 * k]])  # state x = (p1, p2, v1, v2)
model = mt.LinearModel.from_control(control.ss(a, np.eye(4, 2, -2), np.eye(2, 4), 0), ts=0.05)
plant = SimpleNamespace(simulate_step=lambda x, u, *_: model.a @ x + model.b @ u)
w = np.tanh(3 * np.sin(np.outer(0.05 * np.arange(221), [0.3, 0.2]) + np.array([0, 1])))
noise, qu = np.random.default_rng(0).normal(0, 1e-3, (200, 4)), 1e-2 * np.eye(2)
make = partial(mt.Controller, model, 20, 0.05, np.eye(2), qu)  # N = 20, Ts = 0.05 s, Qy = I
calm = mt.reference.closed_loop(plant, make(), w, noise)["prediction_error"][10:]
opts = dict(model=model, horizon=20, ts=0.05, qu=qu, reference=w, noise_std=np.full(4, 1e-3))
tuning = mt.CovarianceTuning.from_errors(calm, **opts)  # the recommended set-up
log = mt.reference.closed_loop(plant, make(tuning=tuning), w, noise)  # tuned closed loop
out = (sys.argv[1:] or [tempfile.mkdtemp()])[0] + "/two_mass_spring.png"  # a folder, not the repo
mt.plot_run(log, c=model, output_names=["mass 1", "mass 2"]).savefig(out)
print(f"RMS error {np.sqrt(np.mean((log['x'][:-1, :2] - log['w']) ** 2)):.4g}, wrote {out}")
