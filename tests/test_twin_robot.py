"""The Rust Moving-Slide robot against its NumPy twin and outside oracles (issue 3).

Poses are drawn across the whole workspace of DESIGN §3 (|x| ≤ 0.20 m, |y| ≤ 0.15 m,
|ψ| ≤ 10°), its eight corners included; velocities and forces at the scale of the paper run.
"""

from __future__ import annotations

import itertools

import mpctune as mt
import mpctune.reference as ref
import numpy as np
import pytest
import scipy.linalg

PSI_MAX = np.deg2rad(10.0)
BOX = np.array([0.20, 0.15, PSI_MAX])
CORNERS = np.array(list(itertools.product(*[(-b, b) for b in BOX])))
TS = 0.02


def poses(seed: int, count: int = 64) -> np.ndarray:
    """Uniform random poses in the workspace box, followed by its eight corners."""
    rng = np.random.default_rng(seed)
    return np.vstack([rng.uniform(-BOX, BOX, size=(count, 3)), CORNERS])


def states(seed: int, count: int = 64) -> np.ndarray:
    rng = np.random.default_rng(seed + 1000)
    p = poses(seed, count)
    v = rng.uniform(-1, 1, size=p.shape) * np.array([0.3, 0.3, 1.0])
    return np.hstack([p, v])


@pytest.fixture(scope="module")
def robots():
    return mt.MovingSlide(), ref.MovingSlide()


def test_same_parameters(robots):
    rust, twin = robots
    for name in (
        "rail_y",
        "link_length",
        "platform_mass",
        "platform_inertia",
        "slider_mass",
        "slider_friction",
        "force_limit",
    ):
        assert getattr(rust, name) == getattr(twin, name), name
    assert np.array_equal(rust.joints, twin.joints)
    assert np.array_equal(rust.c, twin.c)


def test_kinematics_twin(robots, twin):
    rust, reference = robots
    p = poses(1)
    x = states(1)
    twin.close(
        "robot.inverse_kinematics", rust.inverse_kinematics(p), reference.inverse_kinematics(p)
    )
    twin.close("robot.jacobian", rust.jacobian(p), reference.jacobian(p))
    twin.close(
        "robot.jacobian_dot",
        rust.jacobian_dot(x[:, :3], x[:, 3:]),
        reference.jacobian_dot(x[:, :3], x[:, 3:]),
    )
    twin.close("robot.mass_matrix", rust.mass_matrix(p), reference.mass_matrix(p))


def test_dynamics_twin(robots, twin):
    rust, reference = robots
    x = states(2)
    u = np.random.default_rng(3).uniform(-300, 300, size=(x.shape[0], 4))
    twin.close("robot.acceleration", rust.acceleration(x, u), reference.acceleration(x, u))
    for xi in x:
        for got, want, name in zip(
            rust.continuous(xi), reference.continuous(xi), ("A_c", "B_c"), strict=True
        ):
            twin.close(f"robot.continuous {name}", got, want)


def test_linearize_twin_and_expm_oracle(robots, twin):
    rust, reference = robots
    for xi in states(4, count=24):
        a, b = rust.linearize(xi, TS)
        a_ref, b_ref = reference.linearize(xi, TS)
        twin.close("robot.linearize A", a, a_ref)
        twin.close("robot.linearize B", b, b_ref)
        # Outside oracle: exp([[A_c, B_c], [0, 0]] ts) = [[A, B], [0, I]].
        ac, bc = rust.continuous(xi)
        aug = np.zeros((10, 10))
        aug[:6, :6], aug[:6, 6:] = ac, bc
        e = scipy.linalg.expm(aug * TS)
        twin.close("oracle:scipy expm A", a, e[:6, :6], rtol=1e-12)
        twin.close("oracle:scipy expm B", b, e[:6, 6:], rtol=1e-12)


def test_simulate_step_twin(robots, twin):
    rust, reference = robots
    rng = np.random.default_rng(5)
    for xi in states(5, count=16):
        u = rng.uniform(-300, 300, size=4)
        for substeps in (1, 10):
            twin.close(
                "robot.simulate_step",
                rust.simulate_step(xi, u, TS, substeps),
                reference.simulate_step(xi, u, TS, substeps),
            )


def test_jacobians_vs_central_differences(robots, twin):
    rust, _ = robots
    h = 1e-6
    for x in states(6, count=16):
        p, v = x[:3], x[3:]
        fd = np.column_stack(
            [
                (rust.inverse_kinematics(p + h * e) - rust.inverse_kinematics(p - h * e)) / (2 * h)
                for e in np.eye(3)
            ]
        )
        twin.close("oracle:finite-difference J", rust.jacobian(p), fd, rtol=1e-8)
        # J̇ = d/dt J(p + t v) at t = 0.
        fd_dot = (rust.jacobian(p + h * v) - rust.jacobian(p - h * v)) / (2 * h)
        twin.close("oracle:finite-difference J_dot", rust.jacobian_dot(p, v), fd_dot, rtol=1e-7)


def test_singular_values_symmetric_over_corners(robots):
    rust, _ = robots
    sv = np.linalg.svd(rust.jacobian(CORNERS), compute_uv=False)
    # The geometry is mirror-symmetric in x and y (and in ψ with it): every corner alike.
    np.testing.assert_allclose(sv, np.broadcast_to(sv[0], sv.shape), rtol=1e-12)
    assert np.all(sv[:, -1] > 0.1), sv


@pytest.mark.parametrize(
    "pose",
    [[0.0, 0.9, 0.0], [0.0, -0.9, 0.0], [0.0, 0.7, 0.0], [np.nan, 0.0, 0.0]],
    ids=["above", "below", "lower-links-short", "nan"],
)
def test_unreachable_poses_raise_value_error_in_both(robots, pose):
    rust, reference = robots
    for robot in (rust, reference):
        with pytest.raises(ValueError, match=r"^pose"):
            robot.inverse_kinematics(np.array(pose))


def test_unreachable_pose_names_the_link(robots):
    rust, _ = robots
    with pytest.raises(ValueError, match=r"link"):
        rust.inverse_kinematics(np.array([0.0, 0.9, 0.0]))


def test_controller_on_the_robot_twin(twin):
    """A tuned controller on the robot over a short orbit, Rust against the reference."""
    kw = {"tuning_args": dict(forgetting=0.93, phi=1e7, initial_dispersion=100.0)}
    ctrls = [
        mod.Controller(
            mod.MovingSlide(),
            10,
            TS,
            np.eye(3),
            1e-8 * np.eye(4),
            tuning=mod.CovarianceTuning(**kw["tuning_args"]),
            u_min=-300.0,
            u_max=300.0,
        )
        for mod in (mt, ref)
    ]
    plant = mt.MovingSlide()
    rng = np.random.default_rng(7)
    x = np.zeros(6)
    for k in range(60):
        t = (k + np.arange(10)) * TS
        w = np.column_stack([0.05 * np.sin(t), 0.03 * np.sin(2 * t), np.zeros(10)])
        xm = x + rng.normal(0, 1, 6) * np.array([2e-4, 2e-4, 2e-4, 1e-3, 1e-3, 1e-3])
        u_rust, u_ref = (c.step(xm, w) for c in ctrls)
        twin.close("robot controller u", u_rust, u_ref, rtol=1e-9)
        twin.close("robot controller qy", ctrls[0].qy, ctrls[1].qy, rtol=1e-9)
        x = plant.simulate_step(x, u_rust, TS, 10)
