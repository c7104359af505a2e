"""Tests of the NumPy reference Moving-Slide robot against outside oracles.

Oracles: central finite differences (J, J-dot), the energy balance of the mechanism,
RK4's order of convergence, SciPy's independent ZOH (``cont2discrete``), quadrature of
the ZOH integral, an ODE solver, and hand-computed kinematics at the centre.
"""

import itertools

import numpy as np
import pytest
import scipy.integrate
import scipy.linalg
import scipy.signal

try:
    from mpctune import reference as ref

    MovingSlide = ref.MovingSlide
except ImportError:  # extension not built yet
    import importlib.util
    import pathlib

    _p = pathlib.Path(__file__).resolve().parents[1] / "python" / "mpctune" / "reference"
    _p = _p / "robot.py"
    _spec = importlib.util.spec_from_file_location("_ref_robot", _p)
    _m = importlib.util.module_from_spec(_spec)
    _spec.loader.exec_module(_m)
    MovingSlide = _m.MovingSlide

PSI_MAX = np.deg2rad(10.0)
CORNERS = [np.array(c) for c in itertools.product((-0.2, 0.2), (-0.15, 0.15), (-PSI_MAX, PSI_MAX))]


@pytest.fixture(scope="module")
def robot():
    return MovingSlide()


def _poses(n=12, seed=0):
    """Centre, the 8 workspace corners and random poses inside the workspace."""
    rng = np.random.default_rng(seed)
    rand = rng.uniform(-1.0, 1.0, (n, 3)) * np.array([0.2, 0.15, PSI_MAX])
    return [np.zeros(3), *CORNERS, *rand]


def _states(n=10, seed=1):
    rng = np.random.default_rng(seed)
    out = []
    for pose in _poses(n, seed):
        vel = rng.normal(size=3) * np.array([0.3, 0.3, 1.0])
        out.append(np.concatenate([pose, vel]))
    return out


def _fd_jacobian(robot, pose, h=1e-6):
    cols = []
    for j in range(3):
        e = np.zeros(3)
        e[j] = h
        cols.append(
            (robot.inverse_kinematics(pose + e) - robot.inverse_kinematics(pose - e)) / 2 / h
        )
    return np.stack(cols, axis=1)


# --------------------------------------------------------------------------- construction


def test_defaults_and_attributes(robot):
    assert robot.rail_y == 0.45
    assert robot.link_length == 0.60
    assert robot.platform_mass == 6.0
    assert robot.platform_inertia == 0.06
    assert robot.slider_mass == 2.0
    assert robot.slider_friction == 20.0
    assert robot.force_limit == 300.0
    assert isinstance(robot.joints, np.ndarray)
    np.testing.assert_array_equal(
        robot.joints, [[-0.15, 0.05], [0.15, 0.05], [-0.15, -0.05], [0.15, -0.05]]
    )
    assert (robot.nx, robot.nu, robot.ny) == (6, 4, 3)
    np.testing.assert_array_equal(robot.c, np.hstack([np.eye(3), np.zeros((3, 3))]))
    assert robot.c.shape == (3, 6)


def test_keyword_overrides():
    r = MovingSlide(
        rail_y=0.5,
        joints=[[-0.1, 0.04], [0.1, 0.04], [-0.1, -0.04], [0.1, -0.04]],
        link_length=0.7,
        platform_mass=5.0,
        platform_inertia=0.05,
        slider_mass=1.5,
        slider_friction=0.0,
        force_limit=100.0,
    )
    assert r.rail_y == 0.5 and r.link_length == 0.7 and r.slider_friction == 0.0
    assert r.joints.shape == (4, 2) and r.joints[0, 1] == 0.04
    # the numbers are used: IK at the centre with the new geometry
    expected = -0.1 - np.sqrt(0.7**2 - (0.04 - 0.5) ** 2)
    assert r.inverse_kinematics(np.zeros(3))[0] == pytest.approx(expected, rel=1e-14)


@pytest.mark.parametrize(
    "name",
    ["rail_y", "link_length", "platform_mass", "platform_inertia", "slider_mass", "force_limit"],
)
@pytest.mark.parametrize("bad", [0.0, -1.0, np.nan, np.inf])
def test_positive_parameters_validated(name, bad):
    if name == "force_limit" and bad == np.inf:
        assert MovingSlide(force_limit=bad).force_limit == np.inf  # inf: no limit, as the core
        return
    with pytest.raises(ValueError, match=name):
        MovingSlide(**{name: bad})


@pytest.mark.parametrize("bad", [-0.1, np.nan, np.inf])
def test_friction_validated(bad):
    with pytest.raises(ValueError, match=r"slider_friction"):
        MovingSlide(slider_friction=bad)


@pytest.mark.parametrize("name", ["platform_mass", "slider_friction", "link_length"])
def test_non_numeric_parameters_rejected(name):
    with pytest.raises((ValueError, TypeError), match=name):
        MovingSlide(**{name: "heavy"})
    with pytest.raises((ValueError, TypeError), match=name):
        MovingSlide(**{name: [1.0, 2.0]})


@pytest.mark.parametrize(
    "bad",
    [
        np.zeros((3, 2)),
        np.zeros((4, 3)),
        np.zeros(8),
        [[0, 0], [0, 0], [0, 0], [0, np.nan]],
        [[0, 0], [0, 0], [0, 0], [np.inf, 0]],
        [["a", "b"]] * 4,
    ],
)
def test_joints_validated(bad):
    with pytest.raises((ValueError, TypeError), match=r"joints"):
        MovingSlide(joints=bad)


def test_links_must_reach_the_whole_workspace():
    # At y = -0.15, psi = +10 deg joint 1 is 0.5768 m below its rail: L = 0.57 fails ...
    with pytest.raises(ValueError, match=r"link_length"):
        MovingSlide(link_length=0.57)
    # ... L = 0.58 reaches everywhere
    MovingSlide(link_length=0.58)
    with pytest.raises(ValueError, match=r"link_length"):
        MovingSlide(rail_y=0.6)
    # links far too short for the rails at all
    with pytest.raises(ValueError, match=r"link_length"):
        MovingSlide(link_length=0.3)


# --------------------------------------------------------------------------- kinematics


def test_ik_at_centre_by_hand(robot):
    # Joint 1 at (-0.15, 0.05), rail at 0.45: vertical offset 0.40, horizontal reach
    # sqrt(0.36 - 0.16) = sqrt(0.2); slider 1 goes left (sigma = -1).
    r = np.sqrt(0.2)
    expected = np.array([-0.15 - r, 0.15 + r, -0.15 - r, 0.15 + r])
    np.testing.assert_allclose(robot.inverse_kinematics([0.0, 0.0, 0.0]), expected, rtol=1e-15)
    np.testing.assert_allclose(expected, [-0.5972135955, 0.5972135955] * 2, atol=1e-10)


def test_jacobian_at_centre_by_hand(robot):
    k = 0.4 / np.sqrt(0.2)  # = 2/sqrt(5)
    t = 0.15 * k - 0.05
    expected = np.array([[1, -k, t], [1, k, t], [1, k, -t], [1, -k, -t]])
    np.testing.assert_allclose(robot.jacobian(np.zeros(3)), expected, rtol=1e-14, atol=1e-15)


def test_ik_is_a_pure_translation_in_x(robot):
    pose = np.array([0.0, 0.07, 0.1])
    shift = np.array([0.13, 0.0, 0.0])
    np.testing.assert_allclose(
        robot.inverse_kinematics(pose + shift), robot.inverse_kinematics(pose) + 0.13, atol=1e-15
    )


def test_ik_satisfies_link_constraint(robot):
    """Independent check: each link has length L between slider and joint."""
    for pose in _poses():
        s = robot.inverse_kinematics(pose)
        c, sn = np.cos(pose[2]), np.sin(pose[2])
        rot = np.array([[c, -sn], [sn, c]])
        joints = pose[:2] + robot.joints @ rot.T
        sliders = np.stack([s, [0.45, 0.45, -0.45, -0.45]], axis=1)
        np.testing.assert_allclose(np.linalg.norm(joints - sliders, axis=1), 0.6, rtol=1e-13)
        # branch: sliders 1, 3 left of their joints, 2, 4 right
        assert np.all(np.sign(sliders[:, 0] - joints[:, 0]) == [-1, 1, -1, 1])


@pytest.mark.parametrize("pose", _poses(), ids=lambda p: np.array2string(p, precision=3))
def test_jacobian_vs_central_differences(robot, pose):
    np.testing.assert_allclose(robot.jacobian(pose), _fd_jacobian(robot, pose), atol=1e-8)


@pytest.mark.parametrize("x", _states(), ids=lambda x: np.array2string(x[:3], precision=3))
def test_jacobian_dot_vs_central_differences(robot, x):
    pose, vel = x[:3], x[3:]
    h = 1e-6
    fd = (robot.jacobian(pose + h * vel) - robot.jacobian(pose - h * vel)) / (2 * h)
    np.testing.assert_allclose(robot.jacobian_dot(pose, vel), fd, atol=1e-7)


def test_jacobian_dot_is_linear_in_velocity(robot):
    pose = np.array([0.05, -0.1, 0.1])
    v1, v2 = np.array([0.1, 0.2, -0.3]), np.array([-0.4, 0.05, 0.7])
    np.testing.assert_allclose(
        robot.jacobian_dot(pose, 2 * v1 - 3 * v2),
        2 * robot.jacobian_dot(pose, v1) - 3 * robot.jacobian_dot(pose, v2),
        atol=1e-13,
    )
    np.testing.assert_array_equal(robot.jacobian_dot(pose, np.zeros(3)), np.zeros((4, 3)))


def test_vectorised_kinematics_match_loops(robot):
    states = np.array(_states())
    poses, vels = states[:, :3], states[:, 3:]
    us = np.random.default_rng(3).normal(size=(len(states), 4)) * 50
    s = robot.inverse_kinematics(poses)
    j = robot.jacobian(poses)
    jd = robot.jacobian_dot(poses, vels)
    m = robot.mass_matrix(poses)
    acc = robot.acceleration(states, us)
    assert s.shape == (len(states), 4) and j.shape == (len(states), 4, 3)
    assert jd.shape == j.shape and m.shape == (len(states), 3, 3) and acc.shape == (len(states), 3)
    for k in range(len(states)):
        np.testing.assert_allclose(s[k], robot.inverse_kinematics(poses[k]), rtol=1e-15)
        np.testing.assert_allclose(j[k], robot.jacobian(poses[k]), rtol=1e-15)
        np.testing.assert_allclose(jd[k], robot.jacobian_dot(poses[k], vels[k]), rtol=1e-15)
        np.testing.assert_allclose(m[k], robot.mass_matrix(poses[k]), rtol=1e-15)
        np.testing.assert_allclose(acc[k], robot.acceleration(states[k], us[k]), rtol=1e-12)


def test_jacobian_full_rank_in_workspace(robot):
    for pose in _poses(50, seed=7):
        sv = np.linalg.svd(robot.jacobian(pose), compute_uv=False)
        assert sv[-1] > 0.1


# --------------------------------------------------------------------------- unreachable


@pytest.mark.parametrize(
    "pose, link",
    [
        ([0.0, -0.3, 0.0], 1),  # links 1 and 2 too short: the first is named
        ([0.0, 0.3, 0.0], 3),
        ([0.0, 0.2, 0.3], 4),  # only link 4 is out of reach
        ([0.0, -0.2, 0.3], 1),
        ([0.0, -0.2, -0.3], 2),  # only link 2
    ],
)
def test_unreachable_pose_names_the_link(robot, pose, link):
    methods = [
        lambda: robot.inverse_kinematics(pose),
        lambda: robot.jacobian(pose),
        lambda: robot.jacobian_dot(pose, [0.1, 0.1, 0.1]),
        lambda: robot.mass_matrix(pose),
        lambda: robot.acceleration(np.r_[pose, 0, 0, 0], np.zeros(4)),
        lambda: robot.continuous(np.r_[pose, 0, 0, 0]),
        lambda: robot.linearize(np.r_[pose, 0, 0, 0], 0.02),
        lambda: robot.simulate_step(np.r_[pose, 0, 0, 0], np.zeros(4), 0.02),
    ]
    for call in methods:
        with pytest.raises(ValueError, match=f"link {link} cannot reach") as info:
            call()
        others = {1, 2, 3, 4} - {link}
        assert not any(f"link {o} " in str(info.value) for o in others)


def test_unreachable_pose_message(robot):
    with pytest.raises(ValueError, match=r"^pose: link 3 cannot reach its rail"):
        robot.inverse_kinematics([0.0, 0.3, 0.0])


def test_unreachable_row_in_batch(robot):
    poses = np.zeros((5, 3))
    poses[3] = [0.0, 0.2, 0.3]
    with pytest.raises(ValueError, match=r"link 4 .*row 3"):
        robot.jacobian(poses)


def test_fully_stretched_link_is_an_error_not_inf(robot):
    # joint 3 exactly L away from its rail: y - 0.05 + 0.45 = 0.6
    with pytest.raises(ValueError, match=r"link 3"):
        robot.jacobian([0.0, 0.2, 0.0])
    # just inside: finite
    assert np.all(np.isfinite(robot.jacobian([0.0, 0.199, 0.0])))


def test_simulation_leaving_reach_raises(robot):
    x = np.array([0.0, 0.1, 0.0, 0.0, 5.0, 0.0])  # fast upwards
    with pytest.raises(ValueError, match=r"link [34] cannot reach"):
        robot.simulate_step(x, np.zeros(4), 0.1)


# --------------------------------------------------------------------------- dynamics


def test_mass_matrix_definition(robot):
    for pose in _poses():
        j = robot.jacobian(pose)
        m = robot.mass_matrix(pose)
        expected = np.diag([6.0, 6.0, 0.06]) + 2.0 * j.T @ j
        np.testing.assert_allclose(m, expected, rtol=1e-14, atol=1e-14)
        np.testing.assert_allclose(m, m.T, atol=0)
        assert np.all(np.linalg.eigvalsh(m) > 0)


def test_acceleration_from_newton_euler_of_sliders(robot):
    """Independent derivation: slider i obeys m_s s_dd = u_i - b s_d - lambda_i (link force
    lambda along the rail), the platform obeys Mp y_dd = J^T lambda (virtual power of the
    massless links), and s_dd = J y_dd + J_dot y_d.  Solve the 7x7 linear system."""
    rng = np.random.default_rng(5)
    for x in _states():
        u = rng.normal(size=4) * 80
        pose, vel = x[:3], x[3:]
        j, jd = robot.jacobian(pose), robot.jacobian_dot(pose, vel)
        mp = np.diag([6.0, 6.0, 0.06])
        # unknowns: y_dd (3), lambda (4)
        a = np.zeros((7, 7))
        rhs = np.zeros(7)
        a[:3, :3] = mp
        a[:3, 3:] = -j.T
        a[3:, :3] = 2.0 * j
        a[3:, 3:] = np.eye(4)
        rhs[3:] = u - 20.0 * (j @ vel) - 2.0 * (jd @ vel)
        sol = np.linalg.solve(a, rhs)
        np.testing.assert_allclose(robot.acceleration(x, u), sol[:3], rtol=1e-11, atol=1e-11)


def test_factorisation_is_exact(robot):
    rng = np.random.default_rng(11)
    for x in _states():
        u = rng.normal(size=4) * 100
        a_c, b_c = robot.continuous(x)
        assert a_c.shape == (6, 6) and b_c.shape == (6, 4)
        np.testing.assert_array_equal(a_c[:3, :3], 0)
        np.testing.assert_array_equal(a_c[:3, 3:], np.eye(3))
        np.testing.assert_array_equal(a_c[3:, :3], 0)
        np.testing.assert_array_equal(b_c[:3], 0)
        f = a_c[3:, 3:]
        # F(x) y_dot = f(y, y_dot), the drift of the nonlinear model
        np.testing.assert_allclose(f @ x[3:], robot.acceleration(x, np.zeros(4)), atol=1e-12)
        # g(y) = M^-1 J^T: the part linear in u
        g = b_c[3:]
        j = robot.jacobian(x[:3])
        np.testing.assert_allclose(robot.mass_matrix(x[:3]) @ g, j.T, atol=1e-12)
        xdot = np.concatenate([x[3:], robot.acceleration(x, u)])
        np.testing.assert_allclose(a_c @ x + b_c @ u, xdot, rtol=1e-12, atol=1e-12)


def test_power_balance_along_trajectory(robot):
    """dT/dt = u^T s_dot - b s_dot^T s_dot, T = 1/2 y_dot^T M y_dot (+ slider KE inside M)."""
    h = 2e-4
    n = 1000
    x = np.array([0.0, 0.0, 0.0, 0.12, -0.08, 0.4])
    traj = [x]
    inputs = []
    for k in range(n):
        t = k * h
        u = np.array([30 * np.sin(7 * t), -20.0, 15 * np.cos(5 * t), 10.0])
        inputs.append(u)
        x = robot.simulate_step(x, u, h, substeps=1)
        traj.append(x)
    traj = np.array(traj)
    inputs = np.array(inputs)
    m = robot.mass_matrix(traj[:, :3])
    energy = 0.5 * np.einsum("ki,kij,kj->k", traj[:, 3:], m, traj[:, 3:])
    sdot = np.einsum("kij,kj->ki", robot.jacobian(traj[:, :3]), traj[:, 3:])
    # (1) pointwise: central difference of T at step k, input held over [k h, (k+1) h]
    #     so use mid-interval values (T_{k+1} - T_k)/h vs power at the midpoint (RK4 state)
    power_mid = []
    for k in range(n):
        xm = robot.simulate_step(traj[k], inputs[k], h / 2, substeps=1)
        sm = robot.jacobian(xm[:3]) @ xm[3:]
        power_mid.append(inputs[k] @ sm - 20.0 * sm @ sm)
    power_mid = np.array(power_mid)
    dT = np.diff(energy) / h
    scale = np.max(np.abs(power_mid))
    assert scale > 1.0  # a non-trivial trajectory
    np.testing.assert_allclose(dT, power_mid, atol=1e-5 * scale)
    # (2) integral form over the whole run (trapezoid within each held-input interval)
    power_left = np.einsum("ki,ki->k", inputs, sdot[:-1]) - 20.0 * np.sum(sdot[:-1] ** 2, 1)
    power_right = np.einsum("ki,ki->k", inputs, sdot[1:]) - 20.0 * np.sum(sdot[1:] ** 2, 1)
    work = np.sum(h / 6 * (power_left + 4 * power_mid + power_right))  # Simpson per step
    assert energy[-1] - energy[0] == pytest.approx(work, rel=1e-8, abs=1e-10)


def test_power_balance_without_friction_conserves_energy():
    r = MovingSlide(slider_friction=0.0)
    x = np.array([0.0, 0.0, 0.0, 0.15, -0.1, 0.5])
    m0 = r.mass_matrix(x[:3])
    e0 = 0.5 * x[3:] @ m0 @ x[3:]
    for _ in range(20):
        x = r.simulate_step(x, np.zeros(4), 0.01, substeps=10)
    e1 = 0.5 * x[3:] @ r.mass_matrix(x[:3]) @ x[3:]
    assert e1 == pytest.approx(e0, rel=1e-9)


# --------------------------------------------------------------------------- simulation


def _nonlinear_case():
    x = np.array([0.02, -0.03, 0.05, 0.3, 0.2, 1.0])
    u = np.array([20.0, -15.0, 10.0, -25.0])
    return x, u


def test_rk4_fourth_order_convergence(robot):
    x, u = _nonlinear_case()
    ts = 0.1
    exact = robot.simulate_step(x, u, ts, substeps=1024)
    errs = [
        np.linalg.norm(robot.simulate_step(x, u, ts, substeps=n) - exact) for n in (2, 4, 8, 16)
    ]
    orders = np.log2(np.array(errs[:-1]) / np.array(errs[1:]))
    assert np.all(orders > 3.6) and np.all(orders < 4.4), orders


def test_simulate_step_vs_ode_solver(robot):
    x, u = _nonlinear_case()
    ts = 0.05

    def rhs(_t, z):
        return np.concatenate([z[3:], robot.acceleration(z, u)])

    sol = scipy.integrate.solve_ivp(rhs, (0, ts), x, method="DOP853", rtol=1e-12, atol=1e-14)
    np.testing.assert_allclose(
        robot.simulate_step(x, u, ts, substeps=50), sol.y[:, -1], rtol=1e-9, atol=1e-11
    )
    # default substeps = 10 is reasonably accurate at the paper's Ts = 0.02 s
    sol = scipy.integrate.solve_ivp(rhs, (0, 0.02), x, method="DOP853", rtol=1e-12, atol=1e-14)
    np.testing.assert_allclose(robot.simulate_step(x, u, 0.02), sol.y[:, -1], atol=1e-9)


def test_simulate_step_at_rest_without_force_stays(robot):
    x = np.array([0.05, -0.02, 0.03, 0, 0, 0])
    np.testing.assert_array_equal(robot.simulate_step(x, np.zeros(4), 0.02), x)


# --------------------------------------------------------------------------- discretisation


@pytest.mark.parametrize("ts", [0.02, 0.1])
def test_linearize_vs_cont2discrete(robot, ts):
    for x in _states(4):
        a_c, b_c = robot.continuous(x)
        a, b = robot.linearize(x, ts)
        assert a.shape == (6, 6) and b.shape == (6, 4)
        ad, bd, *_ = scipy.signal.cont2discrete(
            (a_c, b_c, np.eye(6), np.zeros((6, 4))), ts, method="zoh"
        )
        np.testing.assert_allclose(a, ad, rtol=1e-12, atol=1e-14)
        np.testing.assert_allclose(b, bd, rtol=1e-12, atol=1e-15)


def test_linearize_vs_quadrature_and_ode(robot):
    """A = Phi(Ts) from dPhi/dt = A_c Phi (ODE solver); B = int_0^Ts e^{A_c tau} dtau B_c
    (adaptive quadrature)."""
    ts = 0.02
    x = np.array([0.1, -0.12, 0.15, 0.2, -0.1, 0.6])
    a_c, b_c = robot.continuous(x)
    a, b = robot.linearize(x, ts)

    sol = scipy.integrate.solve_ivp(
        lambda _t, p: (a_c @ p.reshape(6, 6)).ravel(),
        (0, ts),
        np.eye(6).ravel(),
        method="DOP853",
        rtol=1e-13,
        atol=1e-15,
    )
    np.testing.assert_allclose(a, sol.y[:, -1].reshape(6, 6), rtol=1e-10, atol=1e-13)

    integral, _ = scipy.integrate.quad_vec(
        lambda tau: scipy.linalg.expm(a_c * tau) @ b_c, 0, ts, epsabs=1e-15, epsrel=1e-13
    )
    np.testing.assert_allclose(b, integral, rtol=1e-10, atol=1e-15)


def test_linearized_model_predicts_the_plant(robot):
    """One step of the frozen factorised model is close to the nonlinear plant."""
    ts = 0.02
    x, u = _nonlinear_case()
    a, b = robot.linearize(x, ts)
    x_lin = a @ x + b @ u
    x_nl = robot.simulate_step(x, u, ts, substeps=20)
    step = np.linalg.norm(x_nl - x)
    assert np.linalg.norm(x_lin - x_nl) < 0.15 * step
    # and the error shrinks like ts^2 (first-order-accurate freezing, local error O(ts^2))
    a2, b2 = robot.linearize(x, ts / 2)
    err2 = np.linalg.norm(a2 @ x + b2 @ u - robot.simulate_step(x, u, ts / 2, substeps=20))
    assert np.linalg.norm(x_lin - x_nl) / err2 == pytest.approx(4.0, rel=0.2)


def test_singular_values_symmetric_over_corners(robot):
    sv = [np.linalg.svd(robot.jacobian(c), compute_uv=False) for c in CORNERS]
    for s in sv[1:]:
        np.testing.assert_allclose(s, sv[0], rtol=1e-12)
    centre = np.linalg.svd(robot.jacobian(np.zeros(3)), compute_uv=False)
    np.testing.assert_allclose(centre[:2], [2.0, 4 / np.sqrt(5)], rtol=1e-14)


# --------------------------------------------------------------------------- argument checks


@pytest.mark.parametrize(
    "call, name, shape",
    [
        (lambda r: r.inverse_kinematics(np.zeros(2)), "pose", r"\(2,\)"),
        (lambda r: r.inverse_kinematics(np.zeros((2, 4))), "pose", r"\(2, 4\)"),
        (lambda r: r.jacobian(np.zeros((2, 2, 3))), "pose", r"\(2, 2, 3\)"),
        (lambda r: r.jacobian_dot(np.zeros(3), np.zeros(4)), "velocity", r"\(4,\)"),
        (lambda r: r.jacobian_dot(np.zeros((2, 3)), np.zeros((3, 3))), "velocity", ""),
        (lambda r: r.jacobian_dot(np.zeros((1, 3)), np.zeros(3)), "velocity", ""),
        (lambda r: r.mass_matrix(np.zeros(4)), "pose", r"\(4,\)"),
        (lambda r: r.acceleration(np.zeros(5), np.zeros(4)), "x", r"\(6,\) or \(M, 6\)"),
        (lambda r: r.acceleration(np.zeros(6), np.zeros(3)), "u", r"\(3,\)"),
        (lambda r: r.acceleration(np.zeros((2, 6)), np.zeros((3, 4))), "u", ""),
        (lambda r: r.acceleration(np.zeros((2, 6)), np.zeros(4)), "u", ""),
        (lambda r: r.continuous(np.zeros(5)), "x", r"expected \(6,\) but found \(5,\)"),
        (lambda r: r.continuous(np.zeros((1, 6))), "x", r"\(1, 6\)"),
        (lambda r: r.linearize(np.zeros(7), 0.02), "x", r"\(7,\)"),
        (lambda r: r.simulate_step(np.zeros(5), np.zeros(4), 0.02), "x", r"\(5,\)"),
        (lambda r: r.simulate_step(np.zeros(6), np.zeros(5), 0.02), "u", r"\(5,\)"),
    ],
)
def test_shape_errors_name_the_argument(robot, call, name, shape):
    with pytest.raises(ValueError, match=rf"^{name}: .*{shape}"):
        call(robot)


def test_exact_shape_message(robot):
    with pytest.raises(ValueError, match=r"^x: expected \(6,\) but found \(5,\)$"):
        robot.linearize(np.zeros(5), 0.02)


@pytest.mark.parametrize("bad", [np.nan, np.inf, -np.inf])
def test_non_finite_arguments(robot, bad):
    p = np.array([0.0, bad, 0.0])
    x = np.array([0.0, 0.0, 0.0, bad, 0.0, 0.0])
    u = np.array([0.0, 0.0, bad, 0.0])
    with pytest.raises(ValueError, match=r"^pose: contains NaN or Inf"):
        robot.inverse_kinematics(p)
    with pytest.raises(ValueError, match=r"^pose: contains NaN or Inf"):
        robot.jacobian(p)
    with pytest.raises(ValueError, match=r"^velocity: contains NaN or Inf"):
        robot.jacobian_dot(np.zeros(3), p)
    with pytest.raises(ValueError, match=r"^x: contains NaN or Inf"):
        robot.acceleration(x, np.zeros(4))
    with pytest.raises(ValueError, match=r"^u: contains NaN or Inf"):
        robot.acceleration(np.zeros(6), u)
    with pytest.raises(ValueError, match=r"^x: contains NaN or Inf"):
        robot.continuous(x)
    with pytest.raises(ValueError, match=r"^u: contains NaN or Inf"):
        robot.simulate_step(np.zeros(6), u, 0.02)
    with pytest.raises(ValueError, match=r"^ts: "):
        robot.linearize(np.zeros(6), bad)
    with pytest.raises(ValueError, match=r"^ts: "):
        robot.simulate_step(np.zeros(6), np.zeros(4), bad)


def test_non_numeric_arguments(robot):
    with pytest.raises((ValueError, TypeError), match=r"^pose: "):
        robot.jacobian(["a", "b", "c"])
    with pytest.raises((ValueError, TypeError), match=r"^x: "):
        robot.acceleration(np.zeros(6, dtype=complex), np.zeros(4))
    with pytest.raises((ValueError, TypeError), match=r"^ts: "):
        robot.linearize(np.zeros(6), "0.02")


@pytest.mark.parametrize("ts", [0.0, -0.02])
def test_ts_must_be_positive(robot, ts):
    with pytest.raises(ValueError, match=r"^ts: "):
        robot.linearize(np.zeros(6), ts)
    with pytest.raises(ValueError, match=r"^ts: "):
        robot.simulate_step(np.zeros(6), np.zeros(4), ts)


@pytest.mark.parametrize("substeps", [0, -3, 2.5, True, "10"])
def test_substeps_validated(robot, substeps):
    with pytest.raises((ValueError, TypeError), match=r"^substeps: "):
        robot.simulate_step(np.zeros(6), np.zeros(4), 0.02, substeps=substeps)


def test_accepts_lists_and_integers(robot):
    np.testing.assert_allclose(
        robot.inverse_kinematics([0, 0, 0]), robot.inverse_kinematics(np.zeros(3))
    )
    x1 = robot.simulate_step([0, 0, 0, 0, 0, 0], [1, 2, 3, 4], 0.02, substeps=np.int64(5))
    assert x1.shape == (6,) and np.all(np.isfinite(x1))


def test_inputs_not_modified(robot):
    x = np.array([0.01, 0.02, 0.03, 0.1, 0.2, 0.3])
    u = np.array([1.0, 2.0, 3.0, 4.0])
    x0, u0 = x.copy(), u.copy()
    robot.simulate_step(x, u, 0.02)
    robot.linearize(x, 0.02)
    robot.acceleration(x, u)
    np.testing.assert_array_equal(x, x0)
    np.testing.assert_array_equal(u, u0)
