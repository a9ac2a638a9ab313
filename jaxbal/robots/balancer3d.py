"""The 3D balancer: two links, a passive spherical ground joint and a double-Cardan knee (ch. 5).

Coordinates (Tables 5.1–5.2). The spherical joint is three revolutes about z, y1, x2 with angles
``q1, q2, q3``: ``R3 = Rz(q1) Ry(q2) Rx(q3)`` (5.1)–(5.3); the lower body lies along ``z3`` with
its CoM at ``lc1`` (5.4). The knee is a double Cardan joint with the connecting link shrunk to
zero: revolutes about x0, y4, x5 with angles ``q4, q5, q6`` and the constant-velocity constraint
``q6 = q4`` (5.5), so ``0R6 = Rx(q4) Ry(q5) Rx(q4)`` (5.9); the upper body lies along ``z6`` with
its CoM at ``lc2`` from the knee (5.11)–(5.12).

Dynamics. The six-coordinate equations ``M(q) ddq + N(q, dq) = F`` (5.21) are derived from the
Lagrangian ``T - V`` by automatic differentiation (:func:`mass_matrix6`, :func:`bias6`):
``M = d^2 T / d dq^2`` is assembled from the linear and angular velocity Jacobians of the two
bodies (``jax.jacfwd`` of their CoM positions and rotation matrices), and
``N = dM/dt dq - dT/dq + dV/dq``. The explicit constraint ``dq = G dy`` (5.22) with
``y = (q1, ..., q5)`` gives ``G^T M G ddy = G^T (F - N)`` (5.24), whose actuated generalised
forces are ``tau4 + tau6`` and ``tau5`` (5.25). An independent derivation of the same
``G^T M G`` and ``G^T N`` (:func:`mass_matrix`, :func:`bias`) uses closed-form joint-axis
Jacobians and the Newton–Euler equations projected onto them; :func:`dynamics_matrix_form` solves
(5.24) with them. :func:`dynamics`, which simulations use, evaluates the same equations as scalar
closed forms in the lower body's frame with an unrolled ``L D L^T`` solve (no autodiff, no
LAPACK call, one :func:`jaxbal._fusion.sincos`); the tests check that the three agree to
rounding. The controller's robot-plane and momentum terms have the same kind of closed forms
(:func:`bend_swivel_frame`). :class:`State` holds ``y`` and ``dy``.

Kinematics (§5.2–5.3, §5.6): bend angle ``psi`` (5.13), bend axis ``B`` (5.14), swivel axis ``S``
(5.16), swivel angle ``sigma`` (5.17)–(5.20), the fixed-frame axes (5.31)–(5.32), tilt angle
``gamma`` (5.41), robot-plane angle ``theta``, lower-body angle ``phi`` and balance error
``X_err`` (5.42); the angular momentum about the passive joint ``L`` (5.26) and its rates from the
gravity moment (5.28).

Conventions for the angles the thesis defines only by words and figures. The robot plane is
oriented by ``B~ = R3 B`` (5.31). Its horizontal in-plane direction is ``e = z x B~ / |z x B~|``,
its upward in-plane direction ``n = B~ x e``, so that ``(e, n, B~)`` is right handed and rotating
by +psi about ``B~`` takes the lower body onto the upper one. Then ``theta = atan2(e_y, e_x)``,
``phi = atan2(l.n, l.e)`` (the lower body's angle from the ground in the robot plane) and
``X_err = com . e`` which equals (5.42). With these, Table 5.3's rows give the table's (psi, gamma,
X_err), and a robot bent slightly in ``q4`` has ``theta = pi/2`` as the thesis says of its
crouching examples.

Where the robot plane is undefined (``sin psi -> 0``, or a vertical bend axis for ``theta``) the
unit vectors are computed with a guarded normalisation (:func:`safe_unit`) that is continuous,
has norm <= 1 and finite gradients everywhere; :mod:`jaxbal.control.bend_swivel` relies on it.
"""

from __future__ import annotations

from pathlib import Path
from typing import NamedTuple

import jax
import jax.numpy as jnp

from jaxbal._fusion import atan2, keep, sincos
from jaxbal.config import (
    Field,
    read_gravity_and_table,
    read_toml,
    validate_table,
)
from jaxbal.robots import balancer2d as b2d

__all__ = [
    "Params",
    "State",
    "Plane",
    "PARAM_SCHEMA",
    "G",
    "load_params",
    "planar_params",
    "rot_x",
    "rot_y",
    "rot_z",
    "expand",
    "body_frames",
    "knee_rotation",
    "com_positions",
    "com",
    "com_velocity",
    "mass_matrix6",
    "bias6",
    "Kinematics",
    "kinematics",
    "potential_energy6",
    "mass_matrix",
    "bias",
    "dynamics",
    "dynamics_matrix_form",
    "knee_forces",
    "kinetic_energy",
    "potential_energy",
    "energy",
    "angular_momentum",
    "angular_momentum_rates",
    "joint_axes",
    "relative_omega_jacobian",
    "safe_norm",
    "safe_unit",
    "bend_angle",
    "bend_swivel_axes",
    "swivel_angle",
    "knee_from_bend_swivel",
    "plane",
    "plane_reference",
    "BendSwivelFrame",
    "bend_swivel_frame",
    "q_from_plane",
]


class Params(NamedTuple):
    """Physical parameters (5.40). Inertias are about each link's CoM in its own frame."""

    m1: float
    l1: float
    lc1: float
    I1x: float
    I1y: float
    I1z: float
    m2: float
    l2: float
    lc2: float
    I2x: float
    I2y: float
    I2z: float
    g: float = 9.81


class State(NamedTuple):
    """Independent coordinates ``y = (q1, ..., q5)`` and rates (5.22); ``q6 = q4``."""

    q: jnp.ndarray
    dq: jnp.ndarray


class Plane(NamedTuple):
    """Robot-plane description of a configuration (§5.2, (5.13)–(5.20), (5.41)–(5.42))."""

    psi: jax.Array      # bend angle, 0 <= psi <= pi (5.13)
    sigma: jax.Array    # swivel angle (5.17)-(5.18)
    gamma: jax.Array    # tilt angle (5.41)
    theta: jax.Array    # robot-plane angle
    phi: jax.Array      # angle of the lower body in the robot plane
    x_err: jax.Array    # balance error (5.42)
    B: jax.Array        # bend axis in the fixed frame (5.31)
    S: jax.Array        # swivel axis in the fixed frame (5.32)
    com: jax.Array      # CoM of the robot in the fixed frame


PARAM_SCHEMA = {
    "m1": Field("positive", "mass of the lower body, kg"),
    "l1": Field("positive", "length of the lower body (ground joint to knee), m"),
    "lc1": Field("positive", "ground joint to the lower body's CoM, m"),
    "I1x": Field("positive", "lower body's inertia about its CoM, x3 axis, kg m^2"),
    "I1y": Field("positive", "lower body's inertia about its CoM, y3 axis, kg m^2"),
    "I1z": Field("nonnegative", "lower body's axial inertia (z3), kg m^2"),
    "m2": Field("positive", "mass of the upper body, kg"),
    "l2": Field("positive", "length of the upper body, m"),
    "lc2": Field("positive", "knee to the upper body's CoM, m"),
    "I2x": Field("positive", "upper body's inertia about its CoM, x6 axis, kg m^2"),
    "I2y": Field("positive", "upper body's inertia about its CoM, y6 axis, kg m^2"),
    "I2z": Field("nonnegative", "upper body's axial inertia (z6), kg m^2"),
}

#: The explicit constraint matrix of (5.22): dq (6) = G dy (5).
G = jnp.array(
    [[1, 0, 0, 0, 0], [0, 1, 0, 0, 0], [0, 0, 1, 0, 0], [0, 0, 0, 1, 0], [0, 0, 0, 0, 1],
     [0, 0, 0, 1, 0]], dtype=float)


def load_params(path: str | Path = "balancer3d", table: str = "robot") -> Params:
    """Load the parameters (5.40) from a TOML file (default ``jaxbal/configs/balancer3d.toml``).

    Raises:
        ConfigError: naming the file, table, field and value of any missing, unknown,
            non-numeric or out-of-range entry.
    """
    data = read_toml(path)
    where = f"{path}"
    g, tab = read_gravity_and_table(data, where, table)
    vals = validate_table(tab, PARAM_SCHEMA, f"{where} [{table}]")
    return Params(**vals, g=g)


def planar_params(p: Params) -> b2d.Params:
    """The 2D balancer seen in the robot plane: in-plane inertias about the bend axis.

    The bend axis is perpendicular to both links, so each link's inertia about it is its
    transverse inertia (``I1x = I1y``, ``I2x = I2y`` for the mirror-symmetric links of (5.40)).
    """
    return b2d.Params(m1=p.m1, l1=p.l1, lc1=p.lc1, I1=p.I1x, m2=p.m2, l2=p.l2, lc2=p.lc2,
                      I2=p.I2x, g=p.g)


# --------------------------------------------------------------------------- rotations


def rot_x(a):
    """Rotation about x by ``a`` ((5.3), (5.6), (5.8))."""
    c, s = jnp.cos(a), jnp.sin(a)
    o, z = jnp.ones_like(a), jnp.zeros_like(a)
    return jnp.stack([jnp.stack([o, z, z]), jnp.stack([z, c, -s]), jnp.stack([z, s, c])])


def rot_y(a):
    """Rotation about y by ``a`` ((5.2), (5.7))."""
    c, s = jnp.cos(a), jnp.sin(a)
    o, z = jnp.ones_like(a), jnp.zeros_like(a)
    return jnp.stack([jnp.stack([c, z, s]), jnp.stack([z, o, z]), jnp.stack([-s, z, c])])


def rot_z(a):
    """Rotation about z by ``a`` (5.1)."""
    c, s = jnp.cos(a), jnp.sin(a)
    o, z = jnp.ones_like(a), jnp.zeros_like(a)
    return jnp.stack([jnp.stack([c, -s, z]), jnp.stack([s, c, z]), jnp.stack([z, z, o])])


def expand(y) -> jax.Array:
    """``q = G y``: the six coordinates from the five independent ones (5.5), (5.22)."""
    return G @ y


def knee_rotation(q4, q5, q6=None) -> jax.Array:
    """``0R6 = Rx(q4) Ry(q5) Rx(q6)`` (5.9); ``q6`` defaults to ``q4`` (double Cardan)."""
    q6 = q4 if q6 is None else q6
    return rot_x(q4) @ rot_y(q5) @ rot_x(q6)


def body_frames(q6) -> tuple[jax.Array, jax.Array]:
    """Rotation matrices of the lower body ``R3`` and of the upper body ``R3 0R6`` (six coords)."""
    R3 = rot_z(q6[0]) @ rot_y(q6[1]) @ rot_x(q6[2])
    return R3, R3 @ knee_rotation(q6[3], q6[4], q6[5])


def com_positions(p: Params, q6) -> tuple[jax.Array, jax.Array]:
    """CoM of the lower body C1 (5.4) and of the upper body C2 (5.12), fixed frame."""
    R3, R6 = body_frames(q6)
    ez = jnp.array([0.0, 0.0, 1.0])
    c1 = p.lc1 * (R3 @ ez)
    c2 = p.l1 * (R3 @ ez) + p.lc2 * (R6 @ ez)
    return c1, c2


def com(p: Params, y) -> jax.Array:
    """CoM of the robot (X, Y, Z) in the fixed frame, origin at the passive joint."""
    c1, c2 = com_positions(p, expand(y))
    return (p.m1 * c1 + p.m2 * c2) / (p.m1 + p.m2)


def com_velocity(p: Params, y, dy) -> jax.Array:
    """Time derivative of :func:`com`."""
    return jax.jvp(lambda yy: com(p, yy), (y,), (dy,))[1]


def _vee(W):
    return jnp.stack([W[2, 1], W[0, 2], W[1, 0]])


def _body_jacobians(p: Params, q6):
    """Linear (CoM) and angular velocity Jacobians of both bodies w.r.t. the six coordinates."""
    frames = lambda q: body_frames(q)  # noqa: E731
    R3, R6 = frames(q6)
    dR3, dR6 = jax.jacfwd(frames)(q6)  # (3, 3, 6) each
    Jw1 = jax.vmap(lambda dR: _vee(dR @ R3.T), in_axes=2, out_axes=1)(dR3)
    Jw2 = jax.vmap(lambda dR: _vee(dR @ R6.T), in_axes=2, out_axes=1)(dR6)
    Jv1, Jv2 = jax.jacfwd(lambda q: com_positions(p, q))(q6)
    return (R3, R6), (Jv1, Jv2), (Jw1, Jw2)


def _world_inertias(p: Params, R3, R6):
    I1 = R3 @ jnp.diag(jnp.stack([p.I1x, p.I1y, p.I1z]).astype(R3.dtype)) @ R3.T
    I2 = R6 @ jnp.diag(jnp.stack([p.I2x, p.I2y, p.I2z]).astype(R6.dtype)) @ R6.T
    return I1, I2


def mass_matrix6(p: Params, q6) -> jax.Array:
    """Inertia matrix M(q) of (5.21) in the six coordinates, from the Lagrangian by autodiff.

    ``T = sum_i (m_i |dC_i/dt|^2 + w_i^T I_i w_i) / 2`` with ``dC_i/dt`` from ``jax.jacfwd`` of
    the CoM positions (5.4), (5.12) and ``[w_i]_x = dR_i/dt R_i^T`` from ``jax.jacfwd`` of the
    rotation matrices; ``M = d^2 T / d dq^2``. This is the reference derivation; simulations use
    the equivalent closed-form :func:`mass_matrix`.
    """
    (R3, R6), (Jv1, Jv2), (Jw1, Jw2) = _body_jacobians(p, q6)
    I1, I2 = _world_inertias(p, R3, R6)
    return (p.m1 * Jv1.T @ Jv1 + p.m2 * Jv2.T @ Jv2 + Jw1.T @ I1 @ Jw1 + Jw2.T @ I2 @ Jw2)


def potential_energy6(p: Params, q6) -> jax.Array:
    c1, c2 = com_positions(p, q6)
    return p.g * (p.m1 * c1[2] + p.m2 * c2[2])


def bias6(p: Params, q6, dq6) -> jax.Array:
    """Bias forces N(q, dq) of (5.21): Coriolis, centrifugal and gravity terms.

    From Lagrange's equations with ``T = dq^T M(q) dq / 2``:
    ``N = (dM/dt) dq - dT/dq + dV/dq``.
    """
    Mdot_dq = jax.jvp(lambda q: mass_matrix6(p, q) @ dq6, (q6,), (dq6,))[1]
    dTdq = jax.grad(lambda q: 0.5 * dq6 @ mass_matrix6(p, q) @ dq6)(q6)
    dVdq = jax.grad(lambda q: potential_energy6(p, q))(q6)
    return Mdot_dq - dTdq + dVdq


class Kinematics(NamedTuple):
    """Frames, CoMs and velocity Jacobians (w.r.t. the five independent coordinates y)."""

    R3: jax.Array   # lower body's frame x3y3z3 (= x0y0z0)
    R6: jax.Array   # upper body's frame x6y6z6
    K: jax.Array    # knee position
    C1: jax.Array   # lower body's CoM (5.4)
    C2: jax.Array   # upper body's CoM (5.12)
    Jv1: jax.Array  # 3x5: dC1/dt = Jv1 dy
    Jv2: jax.Array
    Jw1: jax.Array  # 3x5: angular velocity of the lower body = Jw1 dy
    Jw2: jax.Array


def kinematics(p: Params, y) -> Kinematics:
    """Closed-form kinematics from the joint axes (Tables 5.1–5.2, (5.38)).

    Every joint axis passes through the passive joint (q1–q3) or the knee (q4–q6), so a joint's
    column of a body's angular velocity Jacobian is its unit axis ``a_i`` and of a CoM's linear
    velocity Jacobian ``a_i x (C - O_i)``; ``q6 = q4`` adds the columns of q4 and q6 (5.22).
    """
    q1, q2, q3, q4, q5 = y[0], y[1], y[2], y[3], y[4]
    R1 = rot_z(q1)
    R2 = R1 @ rot_y(q2)
    R3 = R2 @ rot_x(q3)
    R4 = R3 @ rot_x(q4)
    R5 = R4 @ rot_y(q5)
    R6 = R5 @ rot_x(q4)
    a1, a2, a3 = jnp.array([0.0, 0.0, 1.0], dtype=R1.dtype), R1[:, 1], R2[:, 0]
    a46, a5 = R3[:, 0] + R5[:, 0], R4[:, 1]
    K = p.l1 * R3[:, 2]
    C1 = p.lc1 * R3[:, 2]
    C2 = K + p.lc2 * R6[:, 2]
    z3 = jnp.zeros(3, dtype=R1.dtype)
    Jw1 = jnp.stack([a1, a2, a3, z3, z3], axis=1)
    Jw2 = jnp.stack([a1, a2, a3, a46, a5], axis=1)
    Jv1 = jnp.stack([jnp.cross(a1, C1), jnp.cross(a2, C1), jnp.cross(a3, C1), z3, z3], axis=1)
    r2 = C2 - K
    Jv2 = jnp.stack([jnp.cross(a1, C2), jnp.cross(a2, C2), jnp.cross(a3, C2),
                     jnp.cross(a46, r2), jnp.cross(a5, r2)], axis=1)
    return Kinematics(R3, R6, K, C1, C2, Jv1, Jv2, Jw1, Jw2)


def mass_matrix(p: Params, y) -> jax.Array:
    """``G^T M G`` of (5.24): the inertia matrix in the independent coordinates y.

    Assembled as ``sum_i m_i Jv_i^T Jv_i + Jw_i^T I_i Jw_i`` from :func:`kinematics` (the same
    matrix as ``G^T`` :func:`mass_matrix6` ``G``, derived independently; the tests compare them).
    """
    k = kinematics(p, y)
    I1, I2 = _world_inertias(p, k.R3, k.R6)
    return (p.m1 * k.Jv1.T @ k.Jv1 + p.m2 * k.Jv2.T @ k.Jv2 + k.Jw1.T @ I1 @ k.Jw1
            + k.Jw2.T @ I2 @ k.Jw2)


def _velocities(p: Params, y, dy):
    k = kinematics(p, y)
    return k.Jv1 @ dy, k.Jv2 @ dy, k.Jw1 @ dy, k.Jw2 @ dy


def bias(p: Params, y, dy) -> jax.Array:
    """``G^T N`` of (5.24) (``dG/dt = 0``, (5.23)), by projecting the Newton–Euler equations.

    With ``ddy = 0`` each body's CoM and angular accelerations are ``dJ/dt dy`` (one forward-mode
    derivative of the velocities along ``dy``), and
    ``N = sum_i Jv_i^T m_i (a_i + g z) + Jw_i^T (I_i alpha_i + w_i x I_i w_i)``.
    """
    k = kinematics(p, y)
    I1, I2 = _world_inertias(p, k.R3, k.R6)
    (v1, v2, w1, w2), (a1, a2, al1, al2) = jax.jvp(lambda yy: _velocities(p, yy, dy), (y,),
                                                   (dy,))
    del v1, v2
    gz = jnp.array([0.0, 0.0, 1.0], dtype=y.dtype) * p.g
    return (k.Jv1.T @ (p.m1 * (a1 + gz)) + k.Jv2.T @ (p.m2 * (a2 + gz))
            + k.Jw1.T @ (I1 @ al1 + jnp.cross(w1, I1 @ w1))
            + k.Jw2.T @ (I2 @ al2 + jnp.cross(w2, I2 @ w2)))


def knee_forces(tau4, tau5, tau6) -> jax.Array:
    """Generalised forces ``Q = G^T F`` (5.25) for joint torques ``F = (0, 0, 0, tau4, tau5, tau6)``."""
    return jnp.stack([tau4 + tau6, tau5])


# ------------------------------------------------------- closed forms for the simulation loop
#
# The functions below evaluate (5.24) and the bend/swivel quantities with scalar arithmetic on
# 3-vectors held as tuples of components in the lower body's frame x3y3z3 (= x0y0z0). Dot and
# cross products do not depend on the basis, so world vectors are represented there: the joint
# axes and the CoMs then have short closed forms, the lower body's inertia is constant, gravity
# points along the world z axis ``a1 = R3^T z`` and q1 drops out of the dynamics (yaw
# invariance). A Python ``int`` 0 or 1 in a tuple is a structural zero or one that the helpers
# fold away, so the sparsity of the axes costs no arithmetic.


def _is(x, v) -> bool:
    return isinstance(x, int) and x == v


def _mul(a, b):
    if _is(a, 0) or _is(b, 0):
        return 0
    if _is(a, 1):
        return b
    if _is(b, 1):
        return a
    return a * b


def _sum(*xs):
    xs = [x for x in xs if not _is(x, 0)]
    if not xs:
        return 0
    out = xs[0]
    for x in xs[1:]:
        out = out + x
    return out


def _sub(a, b):
    if _is(b, 0):
        return a
    if _is(a, 0):
        return -b
    return a - b


def _dot(a, b):
    return _sum(*(_mul(x, y) for x, y in zip(a, b, strict=True)))


def _cross(a, b):
    return (_sub(_mul(a[1], b[2]), _mul(a[2], b[1])), _sub(_mul(a[2], b[0]), _mul(a[0], b[2])),
            _sub(_mul(a[0], b[1]), _mul(a[1], b[0])))


def _vadd(*vs):
    return tuple(_sum(*c) for c in zip(*vs, strict=True))


def _vscale(k, a):
    return tuple(_mul(k, x) for x in a)


def _matvec(A, v):
    return tuple(_dot(row, v) for row in A)


_EX = (1, 0, 0)
_EZ = (0, 0, 1)


def _float_zero(x):
    """A parameter combination that is the Python float 0.0 becomes a structural zero."""
    return 0 if isinstance(x, float) and x == 0.0 else x


def _trig(y):
    """``(sin q_i, cos q_i)`` of y = (q1, ..., q5) (:func:`jaxbal._fusion.sincos`, vectorised
    arithmetic instead of a math-library call per element)."""
    s, c = sincos(y)
    return tuple(s[i] for i in range(5)), tuple(c[i] for i in range(5))


class _Axes(NamedTuple):
    """Joint axes and the upper body's frame in x3y3z3 (Tables 5.1-5.2, (5.9), (5.38))."""

    a1: tuple   # z0 (the world z axis): R3^T z = (-s2, c2 s3, c2 c3)
    a2: tuple   # y1: Rx(-q3) y = (0, c3, -s3)
    a5: tuple   # y4 = J5: Rx(q4) y = (0, c4, s4)
    a6: tuple   # x5 = J6 = x6: first column of 0R6 (5.9)
    a46: tuple  # J4 + J6 (the joint axis of q4 = q6, (5.22)); J4 = x3 = (1, 0, 0)
    cy: tuple   # y6: second column of 0R6
    u: tuple    # z6, the upper body's axis (5.11): third column of 0R6


def _axes(s, c) -> _Axes:
    _, s2, s3, s4, s5 = s
    _, c2, c3, c4, c5 = c
    s4s5, c4s5 = s4 * s5, c4 * s5
    w = s4 * c4 * (1.0 + c5)
    c44, s44 = c4 * c4, s4 * s4
    return _Axes(a1=(-s2, c2 * s3, c2 * c3), a2=(0, c3, -s3), a5=(0, c4, s4),
                 a6=(c5, s4s5, -c4s5), a46=(1.0 + c5, s4s5, -c4s5),
                 cy=(s4s5, c44 - s44 * c5, w), u=(c4s5, -w, c44 * c5 - s44))


def _inertia2(p: Params, ax: _Axes):
    """The upper body's inertia about its CoM in x3y3z3: ``0R6 diag(I2x, I2y, I2z) 0R6^T``,
    written ``I2y 1 + (I2x - I2y) x6 x6^T + (I2z - I2y) z6 z6^T`` (orthonormal columns)."""
    kx, kz = _float_zero(p.I2x - p.I2y), _float_zero(p.I2z - p.I2y)

    def e(i, j):
        return _sum(p.I2y if i == j else 0, _mul(kx, _mul(ax.a6[i], ax.a6[j])),
                    _mul(kz, _mul(ax.u[i], ax.u[j])))

    xy, xz, yz = e(0, 1), e(0, 2), e(1, 2)
    return ((e(0, 0), xy, xz), (xy, e(1, 1), yz), (xz, yz, e(2, 2)))


def _inertia1(p: Params, v):
    """The lower body's inertia about its CoM (constant in x3y3z3) applied to ``v``."""
    return (_mul(p.I1x, v[0]), _mul(p.I1y, v[1]), _mul(_float_zero(p.I1z), v[2]))


def _ldl_solve(M, b):
    """Solve ``M x = b`` for a symmetric positive definite ``M`` (nested lists) by an unrolled
    ``L D L^T`` factorisation: ``d_j = M_jj - sum_k L_jk^2 d_k``,
    ``L_ij = (M_ij - sum_k L_ik L_jk d_k) / d_j`` (k < j < i), then the two triangular solves."""
    n = len(b)
    L = [[None] * n for _ in range(n)]
    d, dinv = [], []
    for j in range(n):
        ld = [_mul(L[j][k], d[k]) for k in range(j)]
        col = [_sub(M[i][j], _sum(*(_mul(L[i][k], ld[k]) for k in range(j))))
               for i in range(j, n)]
        d.append(col[0])
        dinv.append(1.0 / col[0])
        for i in range(j + 1, n):
            L[i][j] = _mul(col[i - j], dinv[j])
    z = []
    for i in range(n):
        z.append(_sub(b[i], _sum(*(_mul(L[i][k], z[k]) for k in range(i)))))
    x = [None] * n
    for i in reversed(range(n)):
        x[i] = _sub(_mul(z[i], dinv[i]), _sum(*(_mul(L[k][i], x[k]) for k in range(i + 1, n))))
    return x


def _mass_matrix_closed(p: Params, ax: _Axes):
    """``G^T M G`` (5.24) from the composite inertias about the passive joint O and the knee K.

    A unit acceleration of joint j (zero velocity, no gravity) produces the moment ``J a_j``
    about its joint's point; ``M_ij`` is its projection on axis ``a_i``. With
    ``J_O = J1_O + I2 + m2 (|C2|^2 1 - C2 C2^T)`` (both bodies about O),
    ``H = I2 + m2 ((C2 . r2) 1 - r2 C2^T)`` (moment about O of a rotation about the knee) and
    ``J_K = I2 + m2 |r2|^2 (1 - z6 z6^T)`` (the upper body about K), ``r2 = lc2 z6``:
    ``M_ij = a_i^T J_O a_j`` for i, j in (q1, q2, q3), ``a_i^T H b_k`` across, ``b_k^T J_K b_l``
    with ``a = (a1, a2, x3)``, ``b = (J4 + J6, J5)``.

    Every term is a product of projections: with
    ``I2 = I2y 1 + (I2x - I2y) x6 x6^T + (I2z - I2y) z6 z6^T`` (:func:`_inertia2`),
    ``v^T I2 w = I2y v.w + (I2x - I2y)(v.x6)(w.x6) + (I2z - I2y)(v.z6)(w.z6)``, and the
    rank-one terms are ``(v.C2)(w.C2)`` and ``(v.z6)(w.z6)``; so the five axes' projections on
    x6, z6 and C2 and their pairwise dot products (1 for the unit axes a1, a2, x3, J5) give all
    15 entries.
    """
    u = ax.u
    kx, kz = _float_zero(p.I2x - p.I2y), _float_zero(p.I2z - p.I2y)
    C2 = (_mul(p.lc2, u[0]), _mul(p.lc2, u[1]), p.l1 + p.lc2 * u[2])
    c2sq = p.l1 * p.l1 + p.lc2 * p.lc2 + 2.0 * p.l1 * p.lc2 * u[2]
    c2r2 = p.lc2 * (p.l1 * u[2] + p.lc2)
    mr = p.m2 * p.lc2 * p.lc2
    j1 = (p.I1x + p.m1 * p.lc1 * p.lc1, p.I1y + p.m1 * p.lc1 * p.lc1, _float_zero(p.I1z))
    axes = (ax.a1, ax.a2, _EX, ax.a46, ax.a5)
    unit = (True, True, True, False, True)
    px6 = [_dot(v, ax.a6) for v in axes]
    pz6 = [_dot(v, u) for v in axes]
    pc2 = [_dot(v, C2) for v in axes]
    M = [[None] * 5 for _ in range(5)]
    for i in range(5):
        for j in range(i + 1):
            g = 1.0 if i == j and unit[i] else _dot(axes[i], axes[j])
            vi2w = _sum(_mul(p.I2y, g), _mul(kx, _mul(px6[i], px6[j])),
                        _mul(kz, _mul(pz6[i], pz6[j])))
            if i < 3:  # both in a: J_O
                j1_term = _dot(tuple(_mul(j1[k], axes[i][k]) for k in range(3)), axes[j])
                v = _sum(vi2w, j1_term, _mul(p.m2, _mul(c2sq, g)),
                         _sub(0, _mul(p.m2, _mul(pc2[i], pc2[j]))))
            elif j < 3:  # a_j^T H b_i, with a_j . r2 = lc2 (a_j . z6)
                v = _sum(vi2w, _mul(p.m2, _mul(c2r2, g)),
                         _sub(0, _mul(p.m2 * p.lc2, _mul(pz6[j], pc2[i]))))
            else:  # both in b: J_K
                v = _sum(vi2w, _mul(mr, g), _sub(0, _mul(mr, _mul(pz6[i], pz6[j]))))
            M[i][j] = M[j][i] = v
    return M


def _omegas(ax: _Axes, dy):
    """Angular velocities of the frames 1, 2, 3 (= the lower body), 4, 5 and 6 (= the upper
    body) in x3y3z3: each adds its joint's axis times its rate (Tables 5.1-5.2, q6 = q4)."""
    d1, d2, d3, d4, d5 = (dy[i] for i in range(5))
    w01 = _vscale(d1, ax.a1)
    w02 = _vadd(w01, _vscale(d2, ax.a2))
    w1 = _vadd(w02, _vscale(d3, _EX))
    w4 = _vadd(w1, _vscale(d4, _EX))
    w5 = _vadd(w4, _vscale(d5, ax.a5))
    w2 = _vadd(w5, _vscale(d4, ax.a6))
    return w01, w02, w1, w4, w5, w2


def _bias_closed(p: Params, ax: _Axes, I2, dy, anchor=None):
    """``G^T N`` (5.24) by Newton–Euler at ``ddy = 0``, moments about O and about the knee.

    Velocities: ``w^(1) = a1 dq1``, ``w^(2) = w^(1) + a2 dq2``, ``w1 = w^(2) + x3 dq3``,
    ``w^(4) = w1 + x3 dq4``, ``w^(5) = w^(4) + a5 dq5``, ``w2 = w^(5) + a6 dq4`` (each axis is
    fixed in the frame before it, so its rate is ``w^(k) x a``); accelerations
    ``alpha1 = (w^(1) x a2) dq2 + (w^(2) x x3) dq3``,
    ``alpha2 = alpha1 + (w1 x x3 + w^(5) x a6) dq4 + (w^(4) x a5) dq5`` and, for a point r fixed
    in a body, ``alpha x r + w x (w x r)``. With ``F_i = m_i (a_Ci + g z)``,
    ``n_i = I_i alpha_i + w_i x I_i w_i``, ``H_K = r2 x F2 + n2`` and
    ``H_O = C1 x F1 + n1 + K x F2 + H_K``:
    ``N = (a1 . H_O, a2 . H_O, x3 . H_O, (J4 + J6) . H_K, J5 . H_K)``.

    With ``anchor`` (an array of the state), ``H_O`` and ``H_K`` are kept in one buffer
    (:func:`jaxbal._fusion.keep`) before the projections.
    """
    d1, d2, d3, d4, d5 = (dy[i] for i in range(5))
    w01, w02, w1, w4, w5, w2 = _omegas(ax, dy)
    al1 = _vadd(_vscale(d2, _cross(w01, ax.a2)), _vscale(d3, _cross(w02, _EX)))
    al2 = _vadd(al1, _vscale(d4, _vadd(_cross(w1, _EX), _cross(w5, ax.a6))),
                _vscale(d5, _cross(w4, ax.a5)))
    r2 = _vscale(p.lc2, ax.u)

    def point_acc(al, w, r):
        return _vadd(_cross(al, r), _cross(w, _cross(w, r)))

    g1 = _vscale(p.g, ax.a1)
    acc_ez = point_acc(al1, w1, _EZ)  # the lower body's axis
    F1 = _vscale(p.m1, _vadd(_vscale(p.lc1, acc_ez), g1))
    F2 = _vscale(p.m2, _vadd(_vscale(p.l1, acc_ez), point_acc(al2, w2, r2), g1))
    Iw1 = _inertia1(p, w1)
    n1 = _vadd(_inertia1(p, al1), _cross(w1, Iw1))
    n2 = _vadd(_matvec(I2, al2), _cross(w2, _matvec(I2, w2)))
    HK = _vadd(_cross(r2, F2), n2)
    HO = _vadd(_cross(_EZ, _vadd(_vscale(p.lc1, F1), _vscale(p.l1, F2))), n1, HK)
    if anchor is not None:
        kept = keep(HO + HK, anchor)
        HO, HK = kept[:3], kept[3:]
    return (_dot(ax.a1, HO), _dot(ax.a2, HO), HO[0], _dot(ax.a46, HK), _dot(ax.a5, HK))



def dynamics_matrix_form(p: Params, state: State, tau) -> State:
    """:func:`dynamics` by assembling :func:`mass_matrix` and :func:`bias` (Newton–Euler on the
    Jacobians of :func:`kinematics`) and a general linear solve: the reference that the tests
    compare the closed forms with."""
    y, dy = state.q, state.dq
    M = mass_matrix(p, y)
    Q = jnp.concatenate([jnp.zeros(3, dtype=M.dtype), jnp.asarray(tau, dtype=M.dtype)])
    ddy = jnp.linalg.solve(M, Q - bias(p, y, dy))
    return State(q=dy, dq=ddy)


#: the (row, column) pairs of a symmetric 5x5 matrix's lower triangle, row by row
_LOWER5 = tuple((i, j) for i in range(5) for j in range(i + 1))


def dynamics(p: Params, state: State, tau) -> State:
    """``dy/dt`` and ``d^2y/dt^2`` from (5.24) under the knee forces ``tau = (tau4 + tau6, tau5)``.

    Closed forms in the lower body's frame (:func:`_mass_matrix_closed`, :func:`_bias_closed`,
    one :func:`jaxbal._fusion.sincos` for all the trigonometry) and an unrolled ``L D L^T``
    solve of the 5x5 ``G^T M G`` (:func:`_ldl_solve`); equal to :func:`dynamics_matrix_form`
    to rounding.
    """
    y, dy = state.q, state.dq
    s, c = _trig(y)
    # the ten sines feed every term below: kept in one buffer (jaxbal._fusion;
    # docs/performance.md)
    sc = keep(s + c, dy[0])
    ax = _axes(sc[:5], sc[5:])
    I2 = _inertia2(p, ax)
    M = _mass_matrix_closed(p, ax)
    # the two moments feed all five projections, each of which would otherwise repeat the
    # Newton-Euler sums: kept in one buffer
    N = _bias_closed(p, ax, I2, dy, anchor=dy[0])
    tau = jnp.asarray(tau, dtype=jnp.result_type(y))
    rhs = [_sub(0, N[0]), _sub(0, N[1]), _sub(0, N[2]), tau[0] - N[3], tau[1] - N[4]]
    # the system's 15 distinct entries and its right-hand side feed the factorisation, both
    # triangular solves and the five outputs: kept in one buffer
    kept = keep(tuple(M[i][j] for i, j in _LOWER5) + tuple(rhs), dy[0])
    Mk = [[None] * 5 for _ in range(5)]
    for (i, j), v in zip(_LOWER5, kept, strict=False):
        Mk[i][j] = Mk[j][i] = v
    return State(q=dy, dq=jnp.stack(_ldl_solve(Mk, list(kept[len(_LOWER5):]))))


def kinetic_energy(p: Params, y, dy) -> jax.Array:
    """``T = dy^T G^T M G dy / 2``."""
    return 0.5 * dy @ mass_matrix(p, y) @ dy


def potential_energy(p: Params, y) -> jax.Array:
    """``V = g (m1 C1z + m2 C2z)``, zero at the height of the passive joint."""
    return potential_energy6(p, expand(y))


def energy(p: Params, state: State) -> jax.Array:
    """Total mechanical energy T + V."""
    return kinetic_energy(p, state.q, state.dq) + potential_energy(p, state.q)


def angular_momentum(p: Params, y, dy) -> jax.Array:
    """Angular momentum L about the passive joint in the fixed frame (5.26).

    ``L = sum_i m_i C_i x v_i + I_i^world w_i``.
    """
    k = kinematics(p, y)
    I1, I2 = _world_inertias(p, k.R3, k.R6)
    return (p.m1 * jnp.cross(k.C1, k.Jv1 @ dy) + p.m2 * jnp.cross(k.C2, k.Jv2 @ dy)
            + I1 @ (k.Jw1 @ dy) + I2 @ (k.Jw2 @ dy))


def angular_momentum_rates(p: Params, y, dy) -> tuple[jax.Array, jax.Array]:
    """``dL/dt = c g (-Y, X, 0)`` and ``d^2L/dt^2 = c g (-dY, dX, 0)`` (5.28)."""
    c = p.m1 + p.m2
    X = com(p, y)
    dX = com_velocity(p, y, dy)
    z = jnp.zeros_like(X[0])
    return (c * p.g * jnp.stack([-X[1], X[0], z]), c * p.g * jnp.stack([-dX[1], dX[0], z]))


def joint_axes(y) -> tuple[jax.Array, jax.Array, jax.Array]:
    """Unit vectors J4, J5, J6 of the knee's revolute axes in the fixed frame (5.38)."""
    q6 = expand(y)
    R3 = body_frames(q6)[0]
    ex, ey = jnp.array([1.0, 0.0, 0.0]), jnp.array([0.0, 1.0, 0.0])
    R4 = R3 @ rot_x(q6[3])
    return R3 @ ex, R4 @ ey, R4 @ rot_y(q6[4]) @ ex


def relative_omega_jacobian(y) -> jax.Array:
    """3x2 matrix taking ``(dq4, dq5)`` to the upper body's angular velocity relative to the
    lower body (fixed frame): columns ``J4 + J6`` and ``J5`` (so power = tau . w = (5.39) . dq)."""
    J4, J5, J6 = joint_axes(y)
    return jnp.stack([J4 + J6, J5], axis=1)


# ----------------------------------------------------------------- bend / swivel / plane


def safe_norm(v, eps: float = 1e-12) -> jax.Array:
    """``|v|`` with a finite (zero) gradient at ``v = 0`` (the "double where" trick)."""
    sq = jnp.sum(v * v, axis=-1)
    ok = sq > eps**2
    return jnp.where(ok, jnp.sqrt(jnp.where(ok, sq, 1.0)), 0.0)


def safe_unit(v, eps: float) -> jax.Array:
    """``v / |v|`` for ``|v| >= eps`` and ``v / eps`` below: continuous, ``|.| <= 1``, and with
    finite values and gradients everywhere, including ``v = 0``."""
    sq = jnp.sum(v * v, axis=-1, keepdims=True)
    ok = sq > eps**2
    n = jnp.sqrt(jnp.where(ok, sq, 1.0))
    return jnp.where(ok, v / n, v / eps)


def _safe_atan2(s, c):
    ok = (s * s + c * c) > 0
    return jnp.where(ok, atan2(jnp.where(ok, s, 0.0), jnp.where(ok, c, 1.0)), 0.0)


def _local_axes(y):
    """``l`` (5.10) and ``u`` (5.11) in the frame x0y0z0 of the lower body."""
    u = knee_rotation(y[3], y[4]) @ jnp.array([0.0, 0.0, 1.0])
    return jnp.array([0.0, 0.0, 1.0], dtype=u.dtype), u


def bend_angle(y) -> jax.Array:
    """Bend angle ``psi`` in [0, pi], (5.13)/(5.15), via atan2 (accurate near 0 and pi)."""
    l, u = _local_axes(y)
    return _safe_atan2(safe_norm(jnp.cross(l, u)), l @ u)


def bend_swivel_axes(y, eps: float = 1e-6, local: bool = False) -> tuple[jax.Array, jax.Array]:
    """Bend and swivel unit axes, (5.14) and (5.16); fixed frame (5.31)–(5.32) unless ``local``.

    Guarded by :func:`safe_unit` with tolerance ``eps`` on ``|l x u| = sin psi`` and on
    ``|l - u| = 2 sin(psi / 2)``: below it the vectors shrink linearly to zero (at the upright
    configuration both axes are undefined).
    """
    l, u = _local_axes(y)
    B = safe_unit(jnp.cross(l, u), eps)
    S = safe_unit(l - u, eps)
    if local:
        return B, S
    R3 = body_frames(expand(y))[0]
    return R3 @ B, R3 @ S


def swivel_angle(y) -> jax.Array:
    """Swivel angle ``sigma``: azimuth of ``u`` in the x0y0 plane, (5.17)–(5.18)."""
    _, u = _local_axes(y)
    return _safe_atan2(u[1], u[0])


def knee_from_bend_swivel(psi, sigma) -> tuple[jax.Array, jax.Array]:
    """``(q4, q5)`` with bend angle ``psi`` and swivel angle ``sigma``: inverse of (5.13), (5.19)–(5.20).

    From (5.11) ``u_y = -tan(q4) (1 + cos psi)`` and ``cos^2(q4) (1 + cos q5) = 1 + cos psi``;
    valid for ``0 <= psi < pi`` (``|q4| < pi/2``).
    """
    ux, uy, uz = jnp.sin(psi) * jnp.cos(sigma), jnp.sin(psi) * jnp.sin(sigma), jnp.cos(psi)
    q4 = jnp.arctan(-uy / (1.0 + uz))
    c4 = jnp.cos(q4)
    q5 = jnp.arctan2(ux / c4, (1.0 + uz) / c4**2 - 1.0)
    return q4, q5


def plane_reference(p: Params, y, eps: float = 1e-6) -> Plane:
    """:func:`plane` from the composed rotation matrices (:func:`bend_swivel_axes`,
    :func:`com`): the reference for the closed forms of :func:`bend_swivel_frame`."""
    B, S = bend_swivel_axes(y, eps)
    R3 = body_frames(expand(y))[0]
    lw = R3[:, 2]
    ez = jnp.array([0.0, 0.0, 1.0], dtype=lw.dtype)
    e = safe_unit(jnp.cross(ez, B), eps)
    n = jnp.cross(B, e)
    X = com(p, y)
    psi = bend_angle(y)
    return Plane(
        psi=psi,
        sigma=swivel_angle(y),
        gamma=jnp.arcsin(jnp.clip(B[2], -1.0, 1.0)),
        theta=_safe_atan2(e[1], e[0]),
        phi=_safe_atan2(lw @ n, lw @ e),
        x_err=X @ e,
        B=B,
        S=S,
        com=X,
    )


def plane(p: Params, y, eps: float = 1e-6) -> Plane:
    """The robot-plane quantities of §5.2: psi, sigma, gamma (5.41), theta, phi, X_err (5.42).

    Evaluated in closed form by :func:`bend_swivel_frame` (equal to :func:`plane_reference` to
    rounding).
    """
    return bend_swivel_frame(p, y, None, eps).plane


def _where_rsqrt(sq, floor):
    """``1 / sqrt(sq)`` where ``sq > floor`` (else 1), with finite gradients (double where)."""
    ok = sq > floor
    return ok, jax.lax.rsqrt(jnp.where(ok, sq, 1.0))


class BendSwivelFrame(NamedTuple):
    """What the bend–swivel law (5.33)–(5.39) needs at one state, from :func:`bend_swivel_frame`.

    Vectors are 3-tuples of components in the lower body's frame x3y3z3 (dot products with them
    are those of the fixed-frame vectors).
    """

    plane: Plane      # the robot-plane quantities of :func:`plane`
    cos_upper: jax.Array  # cos(phi + psi): the gravity term of (5.33)
    Bw_x: jax.Array   # fixed-frame x and y of B~ (5.31): theta = atan2(Bw_x, -Bw_y)
    Bw_y: jax.Array
    B: tuple          # bend axis (5.14), guarded unit vector (:func:`safe_unit`)
    S: tuple          # swivel axis (5.16), guarded unit vector
    J46: tuple        # J4 + J6 (5.38)
    J5: tuple
    L: tuple | None   # angular momentum about the passive joint (5.26); None without dy
    dL: tuple | None  # its rates from the gravity moment (5.28)
    ddL: tuple | None


def bend_swivel_frame(p: Params, y, dy=None, eps: float = 1e-6) -> BendSwivelFrame:
    """Closed forms of :func:`plane`, :func:`angular_momentum`, :func:`angular_momentum_rates`
    and :func:`joint_axes` for the controller loop, from one :func:`jaxbal._fusion.sincos`.

    In x3y3z3 the lower body is ``l = z3`` and the upper body ``u = z6`` (third column of
    (5.9)); ``l x u = (-u_y, u_x, 0)`` has length ``sin psi`` and ``|l - u|^2`` is the swivel
    axis' squared length, normalised as in :func:`safe_unit` (tolerance ``eps``). With
    ``e ~ a1 x B`` (``a1`` the world z axis) and ``n = B x e``, ``l . e ~ a1_x B_y - a1_y B_x``
    and ``l . n ~ a1_z |B|^2`` (B has no z3 component), so ``phi`` is their angle and
    ``cos(phi + psi) = cos(phi) u_z - sin(phi) sin(psi)``. The momentum terms:
    ``L = J1_O w1 + I2 w2 + m2 C2 x v2`` with ``v2 = w1 x C2 + (w2 - w1) x r2``,
    ``dL = g (a1 x c X)`` and ``ddL = g (a1 x c dX)`` (5.28).
    """
    s, c = _trig(y)
    # kept in one buffer, as in dynamics
    sc = keep(s + c, y[0] if dy is None else dy[0])
    s, c = sc[:5], sc[5:]
    ax = _axes(s, c)
    ux, uy, uz = ax.u
    tiny = min(1e-24, eps * eps)
    # bend axis and bend angle (5.13)-(5.15)
    sq_b = ux * ux + uy * uy
    ok_b, r_b = _where_rsqrt(sq_b, tiny)
    spsi = jnp.where(sq_b > 1e-24, sq_b * r_b, 0.0)
    k_b = jnp.where(sq_b > eps * eps, r_b, 1.0 / eps)
    B = (-uy * k_b, ux * k_b, 0)
    psi = _safe_atan2(spsi, uz)
    # swivel axis (5.16)
    lz = 1.0 - uz
    sq_s = sq_b + lz * lz
    ok_s, r_s = _where_rsqrt(sq_s, eps * eps)
    k_s = jnp.where(ok_s, r_s, 1.0 / eps)
    S = (-ux * k_s, -uy * k_s, lz * k_s)
    # the robot plane: phi and cos(phi + psi)
    a1 = ax.a1
    le = a1[0] * B[1] - a1[1] * B[0]
    ln = a1[2] * (B[0] * B[0] + B[1] * B[1])
    sq_p = le * le + ln * ln
    ok_p, r_p = _where_rsqrt(sq_p, 0.0)
    cos_upper = jnp.where(ok_p, (le * uz - ln * spsi) * r_p, uz)
    phi = _safe_atan2(ln, le)
    # fixed-frame vectors: rows of R3 = Rz(q1) Ry(q2) Rx(q3)
    s1, s2, s3 = s[0], s[1], s[2]
    c1, c2, c3 = c[0], c[1], c[2]
    s2s3, s2c3 = s2 * s3, s2 * c3
    row0 = (c1 * c2, c1 * s2s3 - s1 * c3, c1 * s2c3 + s1 * s3)
    row1 = (s1 * c2, s1 * s2s3 + c1 * c3, s1 * s2c3 - c1 * s3)
    R3 = (row0, row1, a1)
    Bw_x, Bw_y = _dot(row0, B), _dot(row1, B)
    theta = _safe_atan2(Bw_x, -Bw_y)
    Bz = _dot(a1, B)
    gamma = jnp.arcsin(jnp.clip(Bz, -1.0, 1.0))
    # CoM (times the total mass) and the balance error (5.42)
    m_c = p.m1 + p.m2
    cX = (p.m2 * p.lc2 * ux, p.m2 * p.lc2 * uy, p.m1 * p.lc1 + p.m2 * (p.l1 + p.lc2 * uz))
    ev = _cross(a1, B)
    ok_e, r_e = _where_rsqrt(_dot(ev, ev), eps * eps)
    k_e = jnp.where(ok_e, r_e, 1.0 / eps)
    x_err = _dot(cX, ev) * k_e / m_c
    vec = lambda v: jnp.stack([_dot(row, v) for row in R3])  # noqa: E731
    pl = Plane(psi=psi, sigma=_safe_atan2(uy, ux), gamma=gamma, theta=theta, phi=phi,
               x_err=x_err, B=vec(B), S=vec(S), com=vec(cX) / m_c)
    L = dL = ddL = None
    if dy is not None:
        d1, d2, d3, d4, d5 = (dy[i] for i in range(5))
        w1 = _omegas(ax, dy)[2]
        wr = _vadd(_vscale(d4, ax.a46), _vscale(d5, ax.a5))
        r2 = _vscale(p.lc2, ax.u)
        C2 = (r2[0], r2[1], p.l1 + r2[2])
        v2 = _vadd(_cross(w1, C2), _cross(wr, r2))
        I2 = _inertia2(p, ax)
        j1 = (p.I1x + p.m1 * p.lc1 * p.lc1, p.I1y + p.m1 * p.lc1 * p.lc1, _float_zero(p.I1z))
        L = _vadd(tuple(_mul(j, w) for j, w in zip(j1, w1, strict=True)),
                  _matvec(I2, _vadd(w1, wr)), _vscale(p.m2, _cross(C2, v2)))
        cdX = _vadd(_vscale(p.m1 * p.lc1, _cross(w1, _EZ)), _vscale(p.m2, v2))
        dL = _vscale(p.g, _cross(a1, cX))
        ddL = _vscale(p.g, _cross(a1, cdX))
    return BendSwivelFrame(pl, cos_upper, Bw_x, Bw_y, B, S, ax.a46, ax.a5, L, dL, ddL)


def q_from_plane(p: Params, psi, gamma, x_err, theta, q1=0.0) -> jax.Array:
    """Inverse of :func:`plane`: the coordinates y with bend angle ``psi``, tilt ``gamma``,
    balance error ``x_err`` and robot-plane angle ``theta``, for the given yaw ``q1``.

    The lower body's angle ``phi`` solves (5.42) ``c4 cos(phi) + c5 cos(phi + psi) = c X_err`` on
    the upright branch (``X_err = 0`` gives the balanced ``q1`` of (3.10)). The lower body's axis
    ``l = cos(phi) e + sin(phi) n`` gives ``q2, q3`` from (5.4) and the upper body's axis gives
    ``q4, q5`` through :func:`knee_from_bend_swivel`. Used to build Table 5.3's initial conditions.
    """
    c4 = p.m1 * p.lc1 + p.m2 * p.l1
    c5 = p.m2 * p.lc2
    c = p.m1 + p.m2
    A, Bc = c4 + c5 * jnp.cos(psi), c5 * jnp.sin(psi)
    phi = jnp.arccos(c * x_err / jnp.hypot(A, Bc)) - jnp.arctan2(Bc, A)
    e = jnp.stack([jnp.cos(theta), jnp.sin(theta), 0.0 * theta])
    Bw = jnp.stack([jnp.cos(gamma) * jnp.sin(theta), -jnp.cos(gamma) * jnp.cos(theta),
                    jnp.sin(gamma)])
    n = jnp.cross(Bw, e)
    lw = jnp.cos(phi) * e + jnp.sin(phi) * n
    uw = jnp.cos(phi + psi) * e + jnp.sin(phi + psi) * n
    # (5.4) with q1 removed: l' = Rz(-q1) l = (sin q2 cos q3, -sin q3, cos q2 cos q3)
    l1 = rot_z(-q1) @ lw
    q3 = -jnp.arcsin(jnp.clip(l1[1], -1.0, 1.0))
    q2 = jnp.arctan2(l1[0], l1[2])
    R3 = rot_z(q1) @ rot_y(q2) @ rot_x(q3)
    u = R3.T @ uw
    sigma = jnp.arctan2(u[1], u[0])
    q4, q5 = knee_from_bend_swivel(psi, sigma)
    return jnp.stack([jnp.asarray(q1, dtype=q2.dtype), q2, q3, q4, q5])
