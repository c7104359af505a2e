"""``mt.plot_run``: the panels, lines and labels of a closed-loop run's figure; bad arguments."""

from __future__ import annotations

from types import SimpleNamespace

import matplotlib

matplotlib.use("Agg")

import mpctune as mt
import numpy as np
import pytest
from matplotlib.figure import Figure
from mpctune import plots
from mpctune import scenario as sc
from mpctune.reference import closed_loop as reference_closed_loop

T_ROBOT = 60


@pytest.fixture(scope="module")
def robot_logs():
    """A short robot run, untuned and tuned, with a noise burst in steps 20..29."""
    s = sc.PaperScenario(duration=T_ROBOT * 0.02, burst_starts=(0.4,), burst_length=0.2)
    std, ref, burst = sc.noise_std(s), sc.reference_path(s), sc.burst_mask(s)
    assert burst.sum() == 10 and burst[20] and burst[29] and not burst[30]
    robot = mt.MovingSlide()
    logs = {}
    for name, tuning in (("untuned", None), ("tuned", mt.CovarianceTuning(phi=1e7))):
        ctrl = mt.Controller(robot, 10, 0.02, np.eye(3), 1e-8 * np.eye(4), tuning=tuning)
        logs[name] = mt.closed_loop(robot, ctrl, ref, noise_std=std, seed=0)
    return logs, burst


@pytest.fixture(scope="module")
def linear_run():
    """A 3-state, 2-input, 2-output LinearModel whose outputs are not the first states."""
    a = np.array([[1.0, 0.1, 0.0], [0.0, 1.0, 0.1], [0.0, 0.0, 0.9]])
    b = np.array([[0.0, 0.0], [0.1, 0.0], [0.0, 0.1]])
    c = np.array([[0.0, 1.0, 0.0], [1.0, 0.0, 1.0]])
    model = mt.LinearModel(a, b, c)
    ctrl = mt.Controller(model, 8, 0.1, np.eye(2), 1e-2 * np.eye(2))
    plant = SimpleNamespace(simulate_step=lambda x, u, *_: a @ x + b @ u)
    noise = np.random.default_rng(3).normal(0.0, 1e-3, (30, 3))
    log = reference_closed_loop(plant, ctrl, np.ones((40, 2)), noise, x0=np.zeros(3))
    return model, log


def _ylabels(fig):
    return [ax.get_ylabel() for ax in fig.axes]


def test_tuned_robot_run_has_every_panel(robot_logs):
    logs, burst = robot_logs
    log = logs["tuned"]
    fig = mt.plot_run(log, burst=burst, u_min=-300.0, u_max=300.0, output_names=["x", "y", "ψ"])
    assert isinstance(fig, Figure)
    assert _ylabels(fig) == ["x, y, ψ", "u", "Qy (diagonal)", "C̃ (diagonal)"]
    assert fig.axes[-1].get_xlabel() == "t [s]"
    outputs, inputs, qy, cov = fig.axes
    labels = [ln.get_label() for ln in outputs.lines]
    assert labels == ["x", "x reference", "y", "y reference", "ψ", "ψ reference"]
    for i in range(3):  # y = the first three states (C = [I 0]); w dashed
        np.testing.assert_array_equal(outputs.lines[2 * i].get_ydata(), log["x"][:T_ROBOT, i])
        np.testing.assert_array_equal(outputs.lines[2 * i + 1].get_ydata(), log["w"][:, i])
        assert outputs.lines[2 * i + 1].get_linestyle() == "--"
    steps = [ln for ln in inputs.lines if ln.get_label().startswith("u")]
    limits = [ln for ln in inputs.lines if ln.get_linestyle() == ":"]
    assert [ln.get_label() for ln in steps] == ["u1", "u2", "u3", "u4"]
    assert len(limits) == 8 and {float(ln.get_ydata()[0]) for ln in limits} == {-300.0, 300.0}
    assert qy.get_yscale() == "log" and len(qy.lines) == 3
    np.testing.assert_array_equal(qy.lines[2].get_ydata(), log["qy"][:, 2, 2])
    np.testing.assert_array_equal(cov.lines[0].get_ydata(), log["covariance"][:, 0, 0])
    for ax in fig.axes:  # the one burst window, steps 20..29 → [0.4, 0.6) s, on every panel
        assert len(ax.patches) == 1
        x0, x1 = ax.patches[0].get_bbox().x0, ax.patches[0].get_bbox().x1
        assert (x0, x1) == pytest.approx((0.4, 0.6))


def test_output_names_label_the_axis_and_lose_their_units_in_qy(robot_logs):
    logs, _ = robot_logs
    names = ["x [mm]", "y [mm]", "ψ [mrad]"]
    panels = ["outputs", "errors", "qy", "qy_offdiag", "covariance"]
    fig = mt.plot_run(logs["tuned"], panels=panels, output_names=names)
    out, err, qy, off, cov = fig.axes
    assert out.get_ylabel() == "x [mm], y [mm], ψ [mrad]"  # two units: the names as given
    assert err.get_ylabel() == "error: x [mm], y [mm], ψ [mrad]"
    assert [ln.get_label() for ln in qy.lines] == ["Qy[x,x]", "Qy[y,y]", "Qy[ψ,ψ]"]
    assert [ln.get_label() for ln in off.lines] == ["Qy[x,y]", "Qy[x,ψ]", "Qy[y,ψ]"]
    assert [ln.get_label() for ln in cov.lines] == ["C̃[x,x]", "C̃[y,y]", "C̃[ψ,ψ]"]
    legend = [t.get_text() for t in qy.get_legend().get_texts()]
    assert legend == ["Qy[x,x]", "Qy[y,y]", "Qy[ψ,ψ]"] and not any("[mm" in t for t in legend)
    one_unit = mt.plot_run(
        logs["tuned"], panels=["outputs", "errors"], output_names=[*names[:2], "z [mm]"]
    )
    assert _ylabels(one_unit) == ["x, y, z [mm]", "error: x, y, z [mm]"]
    given = mt.plot_run(logs["tuned"], panels=["outputs"], output_names=names, output_label="pose")
    assert _ylabels(given) == ["pose"]


def test_untuned_run_has_no_tuning_panels(robot_logs):
    logs, _ = robot_logs
    fig = mt.plot_run(logs["untuned"])
    assert _ylabels(fig) == ["y", "u"]
    assert [ln.get_label() for ln in fig.axes[1].lines] == ["u1", "u2", "u3", "u4"]  # no limits
    assert all(len(ax.patches) == 0 for ax in fig.axes)


def test_linear_model_outputs_use_c(linear_run):
    model, log = linear_run
    fig = mt.plot_run(log, c=model, input_names=["push", "pull"], windows=[(0.5, 1.0), (2, 2.5)])
    assert _ylabels(fig) == ["y", "u"]
    y = log["x"][:30] @ np.array([[0.0, 1.0, 0.0], [1.0, 0.0, 1.0]]).T
    np.testing.assert_allclose(fig.axes[0].lines[0].get_ydata(), y[:, 0], rtol=0, atol=1e-15)
    np.testing.assert_allclose(fig.axes[0].lines[2].get_ydata(), y[:, 1], rtol=0, atol=1e-15)
    assert [ln.get_label() for ln in fig.axes[1].lines] == ["push", "pull"]
    assert [len(ax.patches) for ax in fig.axes] == [2, 2]
    same = mt.plot_run(log, c=model.c)  # the matrix itself works as well as the model
    np.testing.assert_array_equal(
        same.axes[0].lines[2].get_ydata(), fig.axes[0].lines[2].get_ydata()
    )


def test_errors_split_per_output_scaled(robot_logs):
    logs, _ = robot_logs
    log = logs["tuned"]
    names = ["e_x [mm]", "e_y [mm]", "e_ψ [mrad]"]
    fig = mt.plot_run(
        log, panels=["inputs", "errors"], split_outputs=True, output_scale=1e3, output_names=names
    )
    assert _ylabels(fig) == [*names, "u"]  # drawn in PANELS order, whatever the order asked
    e = 1e3 * (log["x"][:T_ROBOT, 1] - log["w"][:, 1])
    np.testing.assert_allclose(fig.axes[1].lines[0].get_ydata(), e, rtol=1e-12, atol=1e-15)


def test_draws_into_given_axes(robot_logs):
    logs, _ = robot_logs
    fig = Figure()
    axes = fig.subplots(2, 2)
    out = mt.plot_run(logs["tuned"], panels=("qy", "qy_offdiag"), axes=axes[:, 1], title="T")
    assert out is fig
    assert axes[0, 1].get_title() == "T" and len(axes[1, 1].lines) == 3  # 3 off-diagonals
    assert len(axes[0, 0].lines) == 0


def test_plot_run_is_exported_lazily():
    assert mt.plot_run is plots.plot_run and "plot_run" in mt.__all__


def _bad_cases():
    ok = {"t": np.arange(3.0), "x": np.zeros((4, 2)), "w": np.zeros((3, 1)), "u": np.zeros((3, 1))}
    no_u = {k: v for k, v in ok.items() if k != "u"}
    return [
        ([1, 2], {}, TypeError, "log"),
        (no_u, {}, ValueError, "log: no 'u'"),
        ({**ok, "w": np.zeros(3)}, {}, ValueError, "log: 'w'"),
        (ok, {"panels": "outputs"}, TypeError, "panels"),
        (ok, {"panels": ["outputs", "states"]}, ValueError, "panels"),
        (ok, {"panels": []}, ValueError, "panels"),
        (ok, {"panels": ["qy"]}, ValueError, "panels: 'qy' needs"),
        (ok, {"c": np.ones((2, 2))}, ValueError, "c: expected shape"),
        (ok, {"u_min": [1.0, 2.0]}, ValueError, "u_min"),
        (ok, {"u_max": "high"}, ValueError, "u_max"),
        (ok, {"u_min": 1.0, "u_max": 0.0}, ValueError, "u_min"),
        (ok, {"windows": 5}, TypeError, "windows"),
        (ok, {"windows": [(2.0, 1.0)]}, ValueError, "windows"),
        (ok, {"windows": [(0.0, 1.0, 2.0)]}, ValueError, "windows"),
        (ok, {"burst": np.ones(2, dtype=bool)}, ValueError, "burst"),
        (ok, {"burst": np.ones(3)}, TypeError, "burst"),
        (ok, {"output_names": ["a", "b"]}, ValueError, "output_names"),
        (ok, {"input_names": "u"}, TypeError, "input_names"),
        (ok, {"output_scale": float("nan")}, ValueError, "output_scale"),
        (ok, {"axes": [Figure().subplots()]}, ValueError, "axes"),
    ]


@pytest.mark.parametrize(("log", "kwargs", "exc", "match"), _bad_cases())
def test_bad_arguments_name_the_argument(log, kwargs, exc, match):
    with pytest.raises(exc, match=match):
        mt.plot_run(log, **kwargs)


def test_good_minimal_log_draws():
    ok = {"t": np.arange(3.0), "x": np.zeros((4, 2)), "w": np.zeros((3, 1)), "u": np.zeros((3, 1))}
    assert _ylabels(mt.plot_run(ok)) == ["y", "u"]
