"""Plain NumPy/SciPy reference model of the Moving-Slide parallel robot.

This module is the *reference twin* of the Rust robot in ``mpctune._core``: it is
written for clarity, not speed, and the test-suite holds the Rust core against it.
It depends only on NumPy and SciPy.

The robot (DESIGN §3)
---------------------
A platform moves in the horizontal plane (no gravity).  Its pose is
:math:`\\mathbf{y} = [x, y, \\psi]^T` (centre position and heading).  Four sliders run on
two rails parallel to the x axis, sliders 1, 2 on :math:`Y = +Y_r`, sliders 3, 4 on
:math:`Y = -Y_r`.  Slider :math:`i` is joined to platform joint :math:`i` (position
:math:`\\mathbf{r}_i` in the platform frame) by a rigid massless link of length
:math:`L`, revolute at both ends.

Inverse kinematics, with :math:`\\mathbf{p} = [x, y]^T` and :math:`R(\\psi)` the
rotation by :math:`\\psi`:

.. math::

    \\mathbf{P}_i = \\mathbf{p} + R(\\psi)\\,\\mathbf{r}_i, \\qquad
    s_i = P_{ix} + \\sigma_i \\sqrt{L^2 - (P_{iy} - Y_i)^2},

with the branch :math:`\\sigma = (-1, +1, -1, +1)` (sliders 1, 3 outboard to the left,
sliders 2, 4 to the right).

Dynamics from the principle of virtual power with :math:`\\dot{\\mathbf{s}} = J\\dot{\\mathbf{y}}`,
:math:`J = \\partial \\mathbf{s} / \\partial \\mathbf{y}` (4×3):

.. math::

    M(\\mathbf{y})\\,\\ddot{\\mathbf{y}} = J^T\\mathbf{u}
        - J^T\\left(b J + m_s \\dot J\\right)\\dot{\\mathbf{y}}, \\qquad
    M = \\operatorname{diag}(m, m, I) + m_s J^T J,

where :math:`\\mathbf{u}` are the four slider drive forces, :math:`m, I` the platform
mass and inertia, :math:`m_s` the slider mass and :math:`b` the viscous slider friction.
State :math:`\\mathbf{x} = [\\mathbf{y}; \\dot{\\mathbf{y}}]` (6), output
:math:`\\mathbf{y} = C\\mathbf{x}` with :math:`C = [I_3\\;0]`.
"""

from __future__ import annotations

import numbers

import numpy as np
import scipy.linalg

from mpctune import _core

from ._state import field, open_payload, payload, restoring
from ._validate import (
    MpctuneError,
    NumericalError,
    ShapeError,
    as_real_array,
    check_positive_int,
)

__all__ = ["MovingSlide"]

# The robot's constants are the core's (rust/robot/params.rs), read from ``mpctune._core``.

#: Branch signs sigma_i of the four sliders (1, 3 to the left, 2, 4 to the right).
_SIGMA = np.array(_core.BRANCH)

#: Workspace half-widths ``(x̄, ȳ, ψ̄)`` (DESIGN §3): |x| <= 0.20 m, |y| <= 0.15 m, |psi| <= 10 deg.
_WORKSPACE = tuple(_core.WORKSPACE)

#: Reach margin μ: every link must satisfy sqrt(L² − (P_iy − Y_i)²) >= μ L over the workspace.
_REACH_MARGIN = _core.REACH_MARGIN

#: Largest length [m] accepted for ``rail_y``, ``link_length`` and the joint coordinates.
_MAX_LENGTH = _core.MAX_LENGTH

#: The parameters a robot takes when they are left out (the core's ``MovingSlideParams::default``).
DEFAULTS = _core.MovingSlide.DEFAULTS

#: RK4 sub-steps of :meth:`MovingSlide.simulate_step` when ``substeps`` is left out.
DEFAULT_SUBSTEPS = _core.DEFAULT_SUBSTEPS

#: A pose where a link's remaining "horizontal reach" sqrt(L^2 - dy^2) is at most this fraction
#: of L is unreachable (fully stretched: J and M blow up there); the core's ``L² − d² <= τ L²``
#: with τ = 1e-12.
_STRETCH_TOL = 1e-6
_FORMAT = "mpctune.reference.MovingSlide"


# --------------------------------------------------------------------------- helpers


def _real_scalar(name, value):
    """``value`` as a float (NaN and ±inf pass: the caller checks the range).

    ``TypeError`` naming the argument unless it is a real number (a 0-d real array included,
    ``bool`` not), as the core's ``real_arg``.
    """
    if isinstance(value, (bool, np.bool_)):
        raise TypeError(f"{name}: expected a real number but found {type(value).__name__}")
    if isinstance(value, numbers.Real):
        return float(value)
    if isinstance(value, np.ndarray) and value.ndim == 0 and value.dtype.kind in "iuf":
        return float(value)
    raise TypeError(f"{name}: expected a real number but found {type(value).__name__}")


def _positive_ts(ts):
    """``ts`` as a float, positive and finite (``MpctuneError`` naming ``ts`` otherwise)."""
    ts = _real_scalar("ts", ts)
    if not (np.isfinite(ts) and ts > 0.0):
        raise MpctuneError(f"ts: must be positive and finite, found {ts}")
    return ts


def _real_array(name, value, n, batch):
    """Validate a real, finite array of shape ``(n,)`` (or ``(M, n)`` if ``batch``).

    Returns ``(array2d, batched)`` where ``array2d`` has shape ``(M, n)`` (``M = 1`` for
    a single vector) and ``batched`` says whether the input was 2-D. ``TypeError`` for a
    non-real input, ``ShapeError`` for a wrong shape, ``MpctuneError`` for NaN/Inf.
    """
    expected = f"({n},) or (M, {n})" if batch else f"({n},)"
    arr = as_real_array(name, value)
    ok = arr.shape == (n,) or (batch and arr.ndim == 2 and arr.shape[1] == n)
    if not ok:
        found = f"({arr.shape[0]},)" if arr.ndim == 1 else str(arr.shape)
        raise ShapeError(f"{name}: expected {expected} but found {found}")
    if not np.all(np.isfinite(arr)):
        raise MpctuneError(f"{name}: contains NaN or Inf")
    if arr.ndim == 1:
        return arr[None, :], False
    return arr, True


def _positive_finite(name, v):
    if not (np.isfinite(v) and v > 0.0):
        raise MpctuneError(f"{name}: must be positive and finite, found {v}")


def _length(name, v):
    _positive_finite(name, v)
    if v > _MAX_LENGTH:
        raise MpctuneError(f"{name}: must be at most {_MAX_LENGTH} m, found {v}")


def _solve(m, rhs):
    """Batched solve ``m @ z = rhs`` for ``m`` (K, 3, 3) and ``rhs`` (K, 3) or (K, 3, p)."""
    if rhs.ndim == 2:
        return np.linalg.solve(m, rhs[..., None])[..., 0]
    return np.linalg.solve(m, rhs)


# --------------------------------------------------------------------------- model


class MovingSlide:
    """Moving-Slide redundantly actuated planar parallel robot (4 drives, 3 outputs).

    Every parameter left out (or ``None``) takes its value from :attr:`DEFAULTS`, the core's
    ``mpctune.MovingSlide.DEFAULTS`` (``MovingSlideParams::default``, DESIGN §3); the rules are
    the core's, with its constants ``MAX_LENGTH``, ``WORKSPACE`` and ``REACH_MARGIN``.

    Parameters
    ----------
    rail_y : float, optional
        Half distance :math:`Y_r` [m] between the two rails; sliders 1, 2 run on
        :math:`Y = +Y_r`, sliders 3, 4 on :math:`Y = -Y_r`.  In ``(0, MAX_LENGTH]``.
    joints : array_like, shape (4, 2), optional
        Platform joints :math:`\\mathbf{r}_i` in the platform frame [m], finite, within
        ``±MAX_LENGTH``.
    link_length : float, optional
        Link length :math:`L` [m], in ``(0, MAX_LENGTH]``.  Every link must reach its rail over
        the whole workspace with the margin :math:`\\sqrt{L^2 - (P_{iy} - Y_i)^2} \\ge \\mu L`,
        :math:`\\mu` = ``REACH_MARGIN``.
    platform_mass : float, optional
        Platform mass :math:`m` [kg], positive and finite.
    platform_inertia : float, optional
        Platform moment of inertia :math:`I` about its centre [kg m²], positive and finite.
    slider_mass : float, optional
        Mass :math:`m_s` of each slider [kg], positive and finite.
    slider_friction : float, optional
        Viscous friction :math:`b` of each slider [N s/m], finite and non-negative.
    force_limit : float, optional
        Drive force limit [N] (for saturation and constraints of a controller; the
        plant model itself does not clip the inputs).  Positive; ``inf``: none.

    Attributes
    ----------
    nx, nu, ny : int
        6 states :math:`[x, y, \\psi, \\dot x, \\dot y, \\dot\\psi]`, 4 inputs (slider
        forces), 3 outputs (the pose).
    c : ndarray, shape (3, 6)
        Output matrix :math:`C = [I_3\\; 0]`.

    Raises
    ------
    TypeError
        A parameter that is not a real number (``bool`` included), or ``joints`` not real.
    ValueError
        :class:`~mpctune.MpctuneError` if a parameter is out of range or the links cannot
        reach their rails everywhere in the workspace, :class:`~mpctune.ShapeError` for
        ``joints`` of the wrong shape.  The message names the argument.

    Notes
    -----
    Every pose-taking method raises ``ValueError`` naming the link ("link 3 cannot
    reach its rail ...") when :math:`|P_{iy} - Y_i| \\ge L` for some link; NaN is never
    returned.

    Examples
    --------
    >>> import numpy as np
    >>> from mpctune.reference import MovingSlide
    >>> robot = MovingSlide()
    >>> robot.nx, robot.nu, robot.ny, robot.c.shape
    (6, 4, 3, (3, 6))
    """

    nx = 6
    nu = 4
    ny = 3
    #: The parameters a robot takes when they are left out: the core's
    #: ``mpctune.MovingSlide.DEFAULTS`` (``MovingSlideParams::default``, DESIGN §3), read-only.
    DEFAULTS = DEFAULTS

    def __init__(
        self,
        rail_y=None,
        joints=None,
        link_length=None,
        platform_mass=None,
        platform_inertia=None,
        slider_mass=None,
        slider_friction=None,
        force_limit=None,
    ):
        given = {
            "rail_y": rail_y,
            "link_length": link_length,
            "platform_mass": platform_mass,
            "platform_inertia": platform_inertia,
            "slider_mass": slider_mass,
            "slider_friction": slider_friction,
            "force_limit": force_limit,
        }
        # Types first (as the binding converts its arguments), then the core's checks in its
        # order: rail_y, joints, link_length, the masses, friction, force limit, the reach.
        values = {k: DEFAULTS[k] if v is None else _real_scalar(k, v) for k, v in given.items()}
        jarr = as_real_array("joints", DEFAULTS["joints"] if joints is None else joints)
        if jarr.ndim != 2:
            raise ShapeError(f"joints: expected a 2-D array but found {jarr.shape}")
        if jarr.shape != (4, 2):
            raise ShapeError(f"joints: expected (4, 2) but found {jarr.shape}")
        _length("rail_y", values["rail_y"])
        if not (np.all(np.isfinite(jarr)) and np.all(np.abs(jarr) <= _MAX_LENGTH)):
            raise MpctuneError(
                f"joints: must be finite and within ±{_MAX_LENGTH} m, found {jarr.tolist()}"
            )
        _length("link_length", values["link_length"])
        for name in ("platform_mass", "platform_inertia", "slider_mass"):
            _positive_finite(name, values[name])
        b = values["slider_friction"]
        if not (np.isfinite(b) and b >= 0.0):
            raise MpctuneError(f"slider_friction: must be finite and >= 0, found {b}")
        # +inf is accepted and means "no force limit"; NaN, 0 and negatives are not.
        if np.isnan(values["force_limit"]) or values["force_limit"] <= 0.0:
            raise MpctuneError(f"force_limit: must be positive, found {values['force_limit']}")

        self._rail_y = values["rail_y"]
        self._joints = jarr
        self._joints.setflags(write=False)
        self._link_length = values["link_length"]
        self._platform_mass = values["platform_mass"]
        self._platform_inertia = values["platform_inertia"]
        self._slider_mass = values["slider_mass"]
        self._slider_friction = b
        self._force_limit = values["force_limit"]
        self._rails = np.array([1.0, 1.0, -1.0, -1.0]) * self._rail_y
        self._mp = np.diag([self._platform_mass, self._platform_mass, self._platform_inertia])
        self._check_workspace_reach()

    # ------------------------------------------------------------------ parameters

    @property
    def rail_y(self):
        """float: rail offset :math:`Y_r` [m] (rails at :math:`Y = \\pm Y_r`)."""
        return self._rail_y

    @property
    def joints(self):
        """ndarray (4, 2): platform joints :math:`\\mathbf{r}_i` in the platform frame [m]."""
        return self._joints.copy()

    @property
    def link_length(self):
        """float: link length :math:`L` [m]."""
        return self._link_length

    @property
    def platform_mass(self):
        """float: platform mass :math:`m` [kg]."""
        return self._platform_mass

    @property
    def platform_inertia(self):
        """float: platform inertia :math:`I` about its centre [kg m²]."""
        return self._platform_inertia

    @property
    def slider_mass(self):
        """float: mass :math:`m_s` of each slider [kg]."""
        return self._slider_mass

    @property
    def slider_friction(self):
        """float: viscous slider friction :math:`b` [N s/m]."""
        return self._slider_friction

    @property
    def force_limit(self):
        """float: drive force limit [N] (symmetric, :math:`\\pm`)."""
        return self._force_limit

    @property
    def c(self):
        """ndarray (3, 6): output matrix :math:`C = [I_3\\; 0]`."""
        return np.hstack([np.eye(3), np.zeros((3, 3))])

    def _params(self):
        """dict: the constructor's keyword arguments that rebuild this robot."""
        return {
            "rail_y": self._rail_y,
            "joints": self._joints.copy(),
            "link_length": self._link_length,
            "platform_mass": self._platform_mass,
            "platform_inertia": self._platform_inertia,
            "slider_mass": self._slider_mass,
            "slider_friction": self._slider_friction,
            "force_limit": self._force_limit,
        }

    def __reduce__(self):
        return (type(self)._from_state, (payload(_FORMAT, params=self._params()),))

    @classmethod
    def _from_state(cls, state):
        """A robot from a ``__reduce__`` payload (``ValueError`` if foreign or corrupt)."""
        d = open_payload(state, _FORMAT)
        return restoring(_FORMAT, lambda: cls(**field(d, _FORMAT, "params")))

    def __repr__(self):
        j = tuple(tuple(float(v) for v in row) for row in self._joints)
        return (
            f"MovingSlide(rail_y={self._rail_y!r}, joints={j!r}, "
            f"link_length={self._link_length!r}, platform_mass={self._platform_mass!r}, "
            f"platform_inertia={self._platform_inertia!r}, slider_mass={self._slider_mass!r}, "
            f"slider_friction={self._slider_friction!r}, force_limit={self._force_limit!r})"
        )

    def _check_workspace_reach(self):
        """Check :math:`\\sqrt{L^2 - (P_{iy} - Y_i)^2} \\ge \\mu L` over the workspace, per link.

        :math:`P_{iy} - Y_i = y + a_i\\sin\\psi + b_i\\cos\\psi - Y_i` is affine in
        :math:`y` and a sinusoid in :math:`\\psi`, so its extremes over the box lie at
        :math:`y = \\pm\\bar y` and at :math:`\\psi \\in \\{-\\bar\\psi, 0, \\bar\\psi\\}` or at a
        stationary point :math:`\\tan\\psi = a_i / b_i` inside the range; μ is the core's
        ``REACH_MARGIN``. The first link that fails is named, with the shortest length that
        reaches.
        """
        x_max, y_max, psi_max = _WORKSPACE
        length = self._link_length
        for i, (a, bb) in enumerate(self._joints):
            crit = np.arctan2(a, bb)
            psis = np.array([-psi_max, 0.0, psi_max, crit, crit - np.sign(crit) * np.pi])
            psis = psis[np.abs(psis) <= psi_max]
            height = a * np.sin(psis) + bb * np.cos(psis) - self._rails[i]
            d = np.abs(np.concatenate([height - y_max, height + y_max]))
            worst = int(np.argmax(d))
            if length**2 - d[worst] ** 2 < (_REACH_MARGIN * length) ** 2:
                y = -y_max if worst < psis.size else y_max
                psi = psis[worst % psis.size]
                need = d[worst] / np.sqrt(1.0 - _REACH_MARGIN**2)
                raise MpctuneError(
                    f"link_length: link {i + 1} must be at least {need:.6f} m to reach its rail "
                    f"(Y = {self._rails[i]:.6f} m) with margin {_REACH_MARGIN} over the "
                    f"workspace (worst pose x = ±{x_max}, y = {y:.3f}, "
                    f"psi = {np.rad2deg(psi):.3f} deg), found {length} m"
                )

    # ------------------------------------------------------------------ kinematics

    def _geometry(self, pose, name):
        """Rotated joint vectors, vertical link offsets and reaches for poses (K, 3).

        Returns ``rx, ry, px, d, h`` each of shape (K, 4) with
        :math:`[r_x, r_y]^T = R(\\psi)\\mathbf{r}_i`, :math:`P_{ix} = x + r_x`,
        :math:`d_i = P_{iy} - Y_i` and :math:`h_i = \\sqrt{L^2 - d_i^2} > 0`.
        """
        a = self._joints[:, 0][None, :]
        bb = self._joints[:, 1][None, :]
        cpsi = np.cos(pose[:, 2:3])
        spsi = np.sin(pose[:, 2:3])
        rx = a * cpsi - bb * spsi
        ry = a * spsi + bb * cpsi
        px = pose[:, 0:1] + rx
        d = pose[:, 1:2] + ry - self._rails[None, :]
        length = self._link_length
        h2 = length**2 - d**2
        bad = h2 <= (_STRETCH_TOL * length) ** 2
        if np.any(bad):
            row, link = (int(v) for v in np.argwhere(bad)[0])
            where = f" (row {row})" if pose.shape[0] > 1 else ""
            raise MpctuneError(
                f"{name}: link {link + 1} cannot reach its rail{where}: "
                f"|P_y - Y| = {abs(d[row, link]):.6g} m >= L = {length:g} m "
                f"at pose {pose[row].tolist()}"
            )
        return rx, ry, px, d, np.sqrt(h2)

    def _jacobian2d(self, pose, name):
        rx, ry, _, d, h = self._geometry(pose, name)
        k = -_SIGMA * d / h  # ds_i/dy
        jac = np.empty((*pose.shape[:1], 4, 3))
        jac[:, :, 0] = 1.0
        jac[:, :, 1] = k
        jac[:, :, 2] = -ry + k * rx
        return jac

    def _jacobian_dot2d(self, pose, vel, name):
        rx, ry, _, d, h = self._geometry(pose, name)
        k = -_SIGMA * d / h
        omega = vel[:, 2:3]
        d_dot = vel[:, 1:2] + rx * omega  # d/dt (P_iy - Y_i)
        k_dot = -_SIGMA * d_dot * self._link_length**2 / h**3
        jd = np.empty((*pose.shape[:1], 4, 3))
        jd[:, :, 0] = 0.0
        jd[:, :, 1] = k_dot
        jd[:, :, 2] = -rx * omega + k_dot * rx - k * ry * omega
        return jd

    def inverse_kinematics(self, pose):
        """Slider positions for a platform pose.

        .. math::

            s_i = P_{ix} + \\sigma_i\\sqrt{L^2 - (P_{iy} - Y_i)^2}, \\qquad
            \\mathbf{P}_i = \\mathbf{p} + R(\\psi)\\mathbf{r}_i .

        Parameters
        ----------
        pose : array_like, shape (3,) or (M, 3)
            Platform pose(s) :math:`[x, y, \\psi]` [m, m, rad].

        Returns
        -------
        ndarray, shape (4,) or (M, 4)
            Slider positions :math:`\\mathbf{s}` along the rails [m].

        Raises
        ------
        ValueError
            On a bad shape / non-finite value ("pose: ..."), or if a link cannot reach
            its rail ("pose: link 3 cannot reach its rail ...").

        Examples
        --------
        >>> import numpy as np
        >>> from mpctune.reference import MovingSlide
        >>> s = MovingSlide().inverse_kinematics(np.zeros(3))  # centred pose: symmetric sliders
        >>> bool(np.allclose(s[0], -s[1])), bool(np.allclose(s[:2], s[2:]))
        (True, True)
        """
        p, batched = _real_array("pose", pose, 3, batch=True)
        _, _, px, _, h = self._geometry(p, "pose")
        s = px + _SIGMA[None, :] * h
        return s if batched else s[0]

    def jacobian(self, pose):
        """Analytic Jacobian :math:`J = \\partial\\mathbf{s}/\\partial\\mathbf{y}`.

        With :math:`[r_x, r_y]^T = R(\\psi)\\mathbf{r}_i`, :math:`d_i = P_{iy} - Y_i`,
        :math:`h_i = \\sqrt{L^2 - d_i^2}` and :math:`k_i = -\\sigma_i d_i / h_i`, row
        :math:`i` of :math:`J` is

        .. math::

            J_i = \\left[\\,1,\\; k_i,\\; -r_{y,i} + k_i r_{x,i}\\,\\right].

        Parameters
        ----------
        pose : array_like, shape (3,) or (M, 3)

        Returns
        -------
        ndarray, shape (4, 3) or (M, 4, 3)

        Raises
        ------
        ValueError
            Bad shape / non-finite input, or an unreachable pose (names the link).

        Examples
        --------
        >>> import numpy as np
        >>> from mpctune.reference import MovingSlide
        >>> robot, pose, dp = MovingSlide(), np.array([0.01, 0.0, 0.0]), np.array([1e-6, 0, 0])
        >>> ds = robot.inverse_kinematics(pose + dp) - robot.inverse_kinematics(pose - dp)
        >>> bool(np.allclose(robot.jacobian(pose) @ (2 * dp), ds, rtol=1e-6))  # ∂s/∂y
        True
        """
        p, batched = _real_array("pose", pose, 3, batch=True)
        jac = self._jacobian2d(p, "pose")
        return jac if batched else jac[0]

    def jacobian_dot(self, pose, velocity):
        """Analytic time derivative :math:`\\dot J` along the velocity :math:`\\dot{\\mathbf{y}}`.

        With :math:`\\dot d_i = \\dot y + r_{x,i}\\dot\\psi` and
        :math:`\\dot k_i = -\\sigma_i L^2 \\dot d_i / h_i^3`,

        .. math::

            \\dot J_i = \\left[\\,0,\\; \\dot k_i,\\;
                -r_{x,i}\\dot\\psi + \\dot k_i r_{x,i} - k_i r_{y,i}\\dot\\psi\\,\\right].

        Parameters
        ----------
        pose : array_like, shape (3,) or (M, 3)
        velocity : array_like, shape (3,) or (M, 3)
            Pose rate :math:`[\\dot x, \\dot y, \\dot\\psi]`; same leading shape as ``pose``.

        Returns
        -------
        ndarray, shape (4, 3) or (M, 4, 3)

        Raises
        ------
        ValueError
            Bad shapes / non-finite input, mismatched batch sizes, or an unreachable pose.

        Examples
        --------
        >>> import numpy as np
        >>> from mpctune.reference import MovingSlide
        >>> jd = MovingSlide().jacobian_dot(np.zeros(3), np.zeros(3))  # no velocity: J̇ = 0
        >>> jd.shape, bool(np.all(jd == 0))
        ((4, 3), True)
        """
        p, pb = _real_array("pose", pose, 3, batch=True)
        v, vb = _real_array("velocity", velocity, 3, batch=True)
        if pb != vb or p.shape != v.shape:
            raise ShapeError(
                f"velocity: expected the shape of pose {np.shape(pose)} but found "
                f"{np.shape(velocity)}"
            )
        jd = self._jacobian_dot2d(p, v, "pose")
        return jd if pb else jd[0]

    # ------------------------------------------------------------------ dynamics

    def _mass2d(self, jac):
        return self._mp[None, :, :] + self._slider_mass * np.einsum("kij,kil->kjl", jac, jac)

    def mass_matrix(self, pose):
        """Generalised mass matrix :math:`M = \\operatorname{diag}(m, m, I) + m_s J^T J`.

        Parameters
        ----------
        pose : array_like, shape (3,) or (M, 3)

        Returns
        -------
        ndarray, shape (3, 3) or (M, 3, 3)
            Symmetric positive definite.

        Examples
        --------
        >>> import numpy as np
        >>> from mpctune.reference import MovingSlide
        >>> m = MovingSlide().mass_matrix(np.zeros(3))
        >>> m.shape, bool(np.allclose(m, m.T)), bool(np.all(np.linalg.eigvalsh(m) > 0))
        ((3, 3), True, True)
        """
        p, batched = _real_array("pose", pose, 3, batch=True)
        m = self._mass2d(self._jacobian2d(p, "pose"))
        return m if batched else m[0]

    def _acceleration2d(self, x, u, name):
        pose, vel = x[:, :3], x[:, 3:]
        jac = self._jacobian2d(pose, name)
        jd = self._jacobian_dot2d(pose, vel, name)
        sdot = np.einsum("kij,kj->ki", jac, vel)
        jd_v = np.einsum("kij,kj->ki", jd, vel)
        forces = u - self._slider_friction * sdot - self._slider_mass * jd_v
        rhs = np.einsum("kij,ki->kj", jac, forces)  # J^T (u - b s_dot - m_s Jdot y_dot)
        return _solve(self._mass2d(jac), rhs)

    def acceleration(self, x, u):
        """Platform acceleration of the nonlinear model.

        .. math::

            \\ddot{\\mathbf{y}} = M^{-1}\\left(J^T\\mathbf{u}
                - J^T\\left(bJ + m_s\\dot J\\right)\\dot{\\mathbf{y}}\\right)
                = \\mathbf{f}(\\mathbf{y}, \\dot{\\mathbf{y}}) + g(\\mathbf{y})\\,\\mathbf{u}.

        Parameters
        ----------
        x : array_like, shape (6,) or (M, 6)
            State(s) :math:`[\\mathbf{y}; \\dot{\\mathbf{y}}]`.
        u : array_like, shape (4,) or (M, 4)
            Slider drive forces [N]; same leading shape as ``x``.  Not clipped.

        Returns
        -------
        ndarray, shape (3,) or (M, 3)

        Examples
        --------
        >>> import numpy as np
        >>> from mpctune.reference import MovingSlide
        >>> MovingSlide().acceleration(np.zeros(6), np.zeros(4)).tolist()  # at rest, no force
        [0.0, 0.0, 0.0]
        """
        xs, xb = _real_array("x", x, 6, batch=True)
        us, ub = _real_array("u", u, 4, batch=True)
        if xb != ub or xs.shape[0] != us.shape[0]:
            expected = f"({xs.shape[0]}, 4)" if xb else "(4,)"
            raise ShapeError(f"u: expected {expected} to match x but found {np.shape(u)}")
        acc = self._acceleration2d(xs, us, "x")
        return acc if xb else acc[0]

    def continuous(self, x):
        """State-dependent factorisation :math:`(A_c(\\mathbf{x}), B_c(\\mathbf{x}))`.

        :math:`\\dot{\\mathbf{x}} = A_c(\\mathbf{x})\\mathbf{x} + B_c(\\mathbf{x})\\mathbf{u}`:

        .. math::

            A_c = \\begin{bmatrix} 0 & I_3 \\\\ 0 & F \\end{bmatrix}, \\quad
            F = -M^{-1}J^T\\left(bJ + m_s\\dot J\\right), \\qquad
            B_c = \\begin{bmatrix} 0 \\\\ M^{-1}J^T \\end{bmatrix},

        with :math:`J, \\dot J, M` evaluated at :math:`\\mathbf{x}`.  It is exact at the
        point: :math:`A_c\\mathbf{x} + B_c\\mathbf{u} = [\\dot{\\mathbf{y}};
        \\ddot{\\mathbf{y}}]` (it is not the Jacobian linearisation).

        Parameters
        ----------
        x : array_like, shape (6,)

        Returns
        -------
        a_c : ndarray, shape (6, 6)
        b_c : ndarray, shape (6, 4)

        Examples
        --------
        >>> import numpy as np
        >>> from mpctune.reference import MovingSlide
        >>> a_c, b_c = MovingSlide().continuous(np.zeros(6))
        >>> a_c.shape, b_c.shape, a_c[:3, 3:].tolist() == np.eye(3).tolist()  # ẏ is the velocity
        ((6, 6), (6, 4), True)
        """
        xs, _ = _real_array("x", x, 6, batch=False)
        pose, vel = xs[:, :3], xs[:, 3:]
        jac = self._jacobian2d(pose, "x")[0]
        jd = self._jacobian_dot2d(pose, vel, "x")[0]
        m = self._mass2d(jac[None])[0]
        g = np.linalg.solve(m, jac.T)  # M^-1 J^T, (3, 4)
        f = -g @ (self._slider_friction * jac + self._slider_mass * jd)
        a_c = np.zeros((6, 6))
        a_c[:3, 3:] = np.eye(3)
        a_c[3:, 3:] = f
        b_c = np.zeros((6, 4))
        b_c[3:, :] = g
        return a_c, b_c

    def linearize(self, x, ts):
        """Discrete model :math:`(A_k, B_k)` by exact zero-order hold of :meth:`continuous`.

        .. math::

            \\exp\\left(\\begin{bmatrix} A_c & B_c \\\\ 0 & 0 \\end{bmatrix} T_s\\right)
            = \\begin{bmatrix} A_k & B_k \\\\ 0 & I \\end{bmatrix}, \\qquad
            A_k = e^{A_c T_s},\\;
            B_k = \\int_0^{T_s} e^{A_c\\tau}\\,d\\tau\\, B_c .

        Parameters
        ----------
        x : array_like, shape (6,)
            State at which the factorisation is frozen.
        ts : float
            Sampling period [s], positive.

        Returns
        -------
        a : ndarray, shape (6, 6)
        b : ndarray, shape (6, 4)

        Examples
        --------
        >>> import numpy as np
        >>> from mpctune.reference import MovingSlide
        >>> a, b = MovingSlide().linearize(np.zeros(6), 0.02)
        >>> a.shape, b.shape
        ((6, 6), (6, 4))
        """
        xs, _ = _real_array("x", x, 6, batch=False)  # x first, then ts, as the core
        ts = _positive_ts(ts)
        a_c, b_c = self.continuous(xs[0])
        aug = np.zeros((10, 10))
        aug[:6, :6] = a_c
        aug[:6, 6:] = b_c
        e = scipy.linalg.expm(aug * ts)
        a, b = e[:6, :6].copy(), e[:6, 6:].copy()
        if not (np.all(np.isfinite(a)) and np.all(np.isfinite(b))):
            raise NumericalError("numerical failure: discrete model is not finite (ts too large?)")
        return a, b

    def simulate_step(self, x, u, ts, substeps=None):
        """Advance the nonlinear plant by one sampling period (classic RK4, input held).

        With :math:`h = T_s / n` and :math:`\\phi(\\mathbf{x}) = [\\dot{\\mathbf{y}};
        \\ddot{\\mathbf{y}}(\\mathbf{x}, \\mathbf{u})]`, each of the :math:`n` sub-steps is

        .. math::

            \\mathbf{k}_1 = \\phi(\\mathbf{x}),\\;
            \\mathbf{k}_2 = \\phi(\\mathbf{x} + \\tfrac h2\\mathbf{k}_1),\\;
            \\mathbf{k}_3 = \\phi(\\mathbf{x} + \\tfrac h2\\mathbf{k}_2),\\;
            \\mathbf{k}_4 = \\phi(\\mathbf{x} + h\\mathbf{k}_3),\\;
            \\mathbf{x} \\leftarrow \\mathbf{x}
                + \\tfrac h6(\\mathbf{k}_1 + 2\\mathbf{k}_2 + 2\\mathbf{k}_3 + \\mathbf{k}_4).

        Parameters
        ----------
        x : array_like, shape (6,)
        u : array_like, shape (4,)
            Slider forces held over the period (zero-order hold, not clipped).
        ts : float
            Sampling period [s], positive.
        substeps : int, optional
            Number of RK4 sub-steps in ``[1, MAX_SUBSTEPS]``; default ``DEFAULT_SUBSTEPS``
            (the core's constants).

        Returns
        -------
        ndarray, shape (6,)

        Raises
        ------
        ValueError
            Bad arguments, or if the trajectory leaves the reachable set (names the link).

        Examples
        --------
        >>> import numpy as np
        >>> from mpctune.reference import MovingSlide
        >>> x1 = MovingSlide().simulate_step(np.zeros(6), np.array([1.0, 1.0, 1.0, 1.0]), 0.02)
        >>> x1.shape, bool(np.all(np.isfinite(x1)))
        ((6,), True)
        """
        xs, _ = _real_array("x", x, 6, batch=False)
        us, _ = _real_array("u", u, 4, batch=False)
        n = (
            DEFAULT_SUBSTEPS
            if substeps is None
            else check_positive_int("substeps", substeps, 1, _core.MAX_SUBSTEPS)
        )
        ts = _positive_ts(ts)
        h = ts / n
        name = "x (during simulate_step)"

        def rhs(z):
            return np.hstack([z[:, 3:], self._acceleration2d(z, us, name)])

        z = xs
        for _ in range(n):
            k1 = rhs(z)
            k2 = rhs(z + 0.5 * h * k1)
            k3 = rhs(z + 0.5 * h * k2)
            k4 = rhs(z + h * k3)
            z = z + (h / 6.0) * (k1 + 2.0 * k2 + 2.0 * k3 + k4)
        if not np.all(np.isfinite(z)):
            raise NumericalError("numerical failure: RK4 stage state is not finite")
        return z[0]
