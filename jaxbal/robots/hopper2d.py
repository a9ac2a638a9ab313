"""The one-actuator planar hopper (thesis §4.1): a 2D balancer whose foot is free.

Generalised coordinates ``q = (x, y, q1, q2)``: the foot position (m) and the two joint angles of
chapter 3 (``q1`` from the ground, ``q2`` the knee). Equations of motion (4.1)–(4.4) read
``M(q) ddq + h(q, dq) = (f_x, f_y, 0, tau)`` with the same constants c, c1…c5 as the balancer
(:func:`jaxbal.robots.balancer2d.coefficients`); ``f_x``, ``f_y`` are the ground's forces on the
foot, the only point that touches the ground. With the foot pinned, rows 3–4 are the balancer's
(3.1)–(3.2) = (4.5)–(4.6).

The contact is the planar law (4.7)–(4.8) of :func:`jaxbal.contact.ground_contact_planar`:
penetration ``z = -y``, tangential velocity ``xdot`` and the ground's shear deformation ``u``,
which is part of the state.
"""

from __future__ import annotations

import functools
from pathlib import Path
from typing import NamedTuple

import jax
import jax.numpy as jnp

from jaxbal._fusion import keep
from jaxbal.config import ConfigError, Field, read_toml, validate_table
from jaxbal.contact import CONTACT_OPTIONAL, CONTACT_SCHEMA, ContactParams, ground_contact_planar
from jaxbal.robots import balancer2d as b2d

__all__ = [
    "HopperParams", "HopperState", "Params", "State", "load_params", "simulation_settings", "mass_matrix",
    "bias_forces", "contact_forces", "dynamics", "dynamics_matrix_form", "com", "com_velocity", "com_offset",
    "com_offset_rate", "Kinematics", "kinematics", "momentum_about_foot", "momentum_about_com",
    "energy", "stance_state", "sincos2",
]


class HopperParams(NamedTuple):
    """Body (the balancer's parameter set), contact constants and the torque limit."""

    body: b2d.Params
    contact: ContactParams
    tau_max: float = 160.0


class HopperState(NamedTuple):
    """``q = (x, y, q1, q2)``, ``dq`` its rate, ``u`` the ground's shear deformation (m)."""

    q: jnp.ndarray
    dq: jnp.ndarray
    u: jnp.ndarray


#: The uniform robot face (``Params``, ``State``) of every module in :mod:`jaxbal.robots`.
Params = HopperParams
State = HopperState

_BODY = {
    "m1": Field("positive", "lower-leg mass, kg"), "l1": Field("positive", "lower-leg length, m"),
    "lc1": Field("nonnegative", "foot to lower-leg CoM, m"),
    "I1": Field("nonnegative", "lower-leg inertia about its CoM, kg m^2"),
    "m2": Field("positive", "upper-body mass, kg"), "l2": Field("positive", "upper-body length, m"),
    "lc2": Field("positive", "knee to upper-body CoM, m"),
    "I2": Field("nonnegative", "upper-body inertia about its CoM, kg m^2"),
}
_ACT = {"tau_max": Field("positive", "knee torque limit, N m")}
_SIM = {"h": Field("positive", "plant RK4 substep, s"),
        "period": Field("positive", "controller period, s"),
        "launch_duration": Field("positive", "duration of the launch, s")}


def load_params(path: str | Path = "hopper2d") -> HopperParams:
    """The robot's parameters from ``jaxbal/configs/hopper2d.toml`` (or ``path``); the file's
    ``[simulation]`` table is read by :func:`simulation_settings`."""
    return _read(path)[0]


def _read(path: str | Path = "hopper2d") -> tuple[HopperParams, dict]:
    """The whole config, validated: the parameters and the ``[simulation]`` settings."""
    data = read_toml(path)
    where = str(path)
    known = {"g", "body", "contact", "actuator", "simulation"}
    unknown = sorted(set(data) - known)
    if unknown:
        raise ConfigError(f"{where}: unknown entry '{unknown[0]}' (known: {', '.join(sorted(known))})")
    g = validate_table({"g": data.get("g", 9.81)}, {"g": Field("positive", "gravity")}, where)["g"]
    body = validate_table(data.get("body"), _BODY, f"{where} [body]")
    contact = validate_table(data.get("contact"), CONTACT_SCHEMA, f"{where} [contact]",
                             optional=CONTACT_OPTIONAL)
    act = validate_table(data.get("actuator"), _ACT, f"{where} [actuator]")
    sim = validate_table(data.get("simulation"), _SIM, f"{where} [simulation]",
                         optional={"launch_duration": 1.6})
    n_sub = sim["period"] / sim["h"]
    if abs(n_sub - round(n_sub)) > 1e-9:
        raise ConfigError(f"{where} [simulation]: period {sim['period']} is not a whole number "
                          f"of substeps h = {sim['h']}")
    params = HopperParams(body=b2d.Params(**body, g=g), contact=ContactParams(**contact),
                          tau_max=act["tau_max"])
    return params, sim


@functools.lru_cache(maxsize=None)
def _default_simulation() -> tuple[tuple[str, float], ...]:
    return tuple(sorted(_read()[1].items()))


def simulation_settings(path: str | Path | None = None) -> dict:
    """The converged step of the hop: the ``[simulation]`` table of ``jaxbal/configs/hopper2d.toml``
    (``h``, the plant's RK4 substep; ``period``, the controller's; ``launch_duration``), the one
    place that holds them, or of the config file ``path``. :func:`jaxbal.hopsim.simulate_hop`
    uses the default file's for the step arguments it is not given."""
    return dict(_default_simulation()) if path is None else dict(_read(path)[1])


def _trig(q):
    q1, q2 = q[..., 2], q[..., 3]
    return jnp.cos(q1), jnp.sin(q1), jnp.cos(q1 + q2), jnp.sin(q1 + q2), jnp.cos(q2), jnp.sin(q2)


sincos2 = b2d.sincos2


def mass_matrix(body: b2d.Params, q) -> jnp.ndarray:
    """The 4x4 joint-space inertia matrix of (4.1)–(4.4)."""
    k = b2d.coefficients(body)
    c1q, s1q, c12, s12, c2q, _ = _trig(q)
    a = -(k.c4 * s1q + k.c5 * s12)
    b = k.c4 * c1q + k.c5 * c12
    m33 = k.c1 + k.c2 + 2 * k.c3 * c2q
    m34 = k.c2 + k.c3 * c2q
    z = jnp.zeros_like(a)
    cc = jnp.broadcast_to(k.c, a.shape)
    return jnp.stack([
        jnp.stack([cc, z, a, -k.c5 * s12], -1),
        jnp.stack([z, cc, b, k.c5 * c12], -1),
        jnp.stack([a, b, m33, m34], -1),
        jnp.stack([-k.c5 * s12, k.c5 * c12, m34, jnp.broadcast_to(k.c2, a.shape)], -1),
    ], -2)


def bias_forces(body: b2d.Params, q, dq) -> jnp.ndarray:
    """Velocity-product and gravity terms h(q, dq) of (4.1)–(4.4)."""
    k = b2d.coefficients(body)
    c1q, s1q, c12, s12, _, s2q = _trig(q)
    d1, d2 = dq[..., 2], dq[..., 3]
    d12 = d1 + d2
    g = body.g
    return jnp.stack([
        -k.c4 * c1q * d1**2 - k.c5 * c12 * d12**2,
        -k.c4 * s1q * d1**2 - k.c5 * s12 * d12**2 + k.c * g,
        -2 * k.c3 * s2q * d1 * d2 - k.c3 * s2q * d2**2 + k.c4 * g * c1q + k.c5 * g * c12,
        k.c3 * s2q * d1**2 + k.c5 * g * c12,
    ], -1)


def contact_forces(params: HopperParams, state: HopperState):
    """Ground forces on the foot (4.7)–(4.8) and ``du/dt``: ``(f_x, f_y, du)``."""
    y, dy, dx = state.q[..., 1], state.dq[..., 1], state.dq[..., 0]
    f_n, f_t, du = ground_contact_planar(params.contact, -y, -dy, dx, state.u)
    return f_t, f_n, du


def _block_solve_impl(c, m44, a, b, e, f, m33, m34, r0, r1, r2, r3):
    ic = 1.0 / c
    s11 = m33 - (a * a + b * b) * ic
    s12 = m34 - (a * e + b * f) * ic
    s22 = m44 - (e * e + f * f) * ic
    g1 = r2 - (a * r0 + b * r1) * ic
    g2 = r3 - (e * r0 + f * r1) * ic
    det = s11 * s22 - s12 * s12
    dd1 = (s22 * g1 - s12 * g2) / det
    dd2 = (s11 * g2 - s12 * g1) / det
    ddx = (r0 - a * dd1 - e * dd2) * ic
    ddy = (r1 - b * dd1 - f * dd2) * ic
    return (ddx, ddy, dd1, dd2), (s11, s12, s22, det)


@jax.custom_jvp
def _block_solve(c, m44, a, b, e, f, m33, m34, r0, r1, r2, r3):
    """Solve ``M x = r`` for ``M = [[c, 0, a, e], [0, c, b, f], [a, b, m33, m34], [e, f, m34,
    m44]]`` by block elimination (the 2x2 Schur complement of the foot block, in closed form)."""
    return _block_solve_impl(c, m44, a, b, e, f, m33, m34, r0, r1, r2, r3)[0]


@_block_solve.defjvp
def _block_solve_jvp(primals, tangents):
    # d(M^-1 r) = M^-1 (dr - dM x): the same elimination applied to the tangent right-hand side
    c, m44, a, b, e, f, m33, m34, *_ = primals
    x, (s11, s12, s22, det) = _block_solve_impl(*primals)
    dc, dm44, da, db, de, df, dm33, dm34, dr0, dr1, dr2, dr3 = tangents
    ddx, ddy, dd1, dd2 = x
    # dM x, row by row (M symmetric)
    v0 = dc * ddx + da * dd1 + de * dd2
    v1 = dc * ddy + db * dd1 + df * dd2
    v2 = da * ddx + db * ddy + dm33 * dd1 + dm34 * dd2
    v3 = de * ddx + df * ddy + dm34 * dd1 + dm44 * dd2
    t0, t1, t2, t3 = dr0 - v0, dr1 - v1, dr2 - v2, dr3 - v3
    ic = 1.0 / c
    g1 = t2 - (a * t0 + b * t1) * ic
    g2 = t3 - (e * t0 + f * t1) * ic
    idet = 1.0 / det
    y1 = (s22 * g1 - s12 * g2) * idet
    y2 = (s11 * g2 - s12 * g1) * idet
    yx = (t0 - a * y1 - e * y2) * ic
    yy = (t1 - b * y1 - f * y2) * ic
    return x, (yx, yy, y1, y2)


def dynamics(params: HopperParams, state: HopperState, tau) -> HopperState:
    """State derivative under knee torque ``tau`` (not saturated here): (4.1)–(4.4), (4.7)–(4.8).

    Solved in closed form by block elimination. The inertia matrix of (4.1)–(4.4) is
    ``M = [[c I, A], [A^T, D]]`` with ``A = [[a, e], [b, f]]``, ``a = -(c4 s1 + c5 s12)``,
    ``b = c4 c1 + c5 c12``, ``e = -c5 s12``, ``f = c5 c12`` and ``D`` the balancer's 2x2 matrix of
    (3.1)–(3.2); with ``r = (f_x, f_y, 0, tau) - h`` the joint accelerations solve the 2x2 system
    ``S ddq_j = r_j - A^T r_f / c`` with the Schur complement ``S = D - A^T A / c`` (the inertia
    of the joints with the CoM free, positive definite), and the foot's follow from
    ``c ddq_f = r_f - A ddq_j``. :func:`mass_matrix` and :func:`bias_forces` give the same
    terms in matrix form (the tests check that both agree). The angles enter through
    ``sin``/``cos`` of ``q1`` and ``q2`` only (``q1 + q2`` by the angle-sum identities), taken in
    one vectorised call (:func:`sincos2`).
    """
    body = params.body
    k = b2d.coefficients(body)
    q, dq = state.q, state.dq
    q1, q2 = q[..., 2], q[..., 3]
    d1, d2 = dq[..., 2], dq[..., 3]
    f_n, f_t, du = ground_contact_planar(params.contact, -q[..., 1], -dq[..., 1], dq[..., 0],
                                         state.u)
    s1, s2, c1, c2 = sincos2(q1, q2)
    # the contact forces and the sines feed most of what follows: kept in one buffer
    # (jaxbal._fusion; docs/performance.md)
    f_n, f_t, du, s1, s2, c1, c2 = keep((f_n, f_t, du, s1, s2, c1, c2), state.u)
    c12 = c1 * c2 - s1 * s2
    s12 = s1 * c2 + c1 * s2
    g = body.g
    d12 = d1 + d2
    # A's entries (the foot-joint coupling) and D's
    a = -(k.c4 * s1 + k.c5 * s12)
    b = k.c4 * c1 + k.c5 * c12
    e = -k.c5 * s12
    f = k.c5 * c12
    m34 = k.c2 + k.c3 * c2
    m33 = k.c1 + m34 + k.c3 * c2
    # r = generalised forces minus h(q, dq) of (4.1)-(4.4)
    r0 = f_t + k.c4 * c1 * d1 * d1 + k.c5 * c12 * d12 * d12
    r1 = f_n + k.c4 * s1 * d1 * d1 + k.c5 * s12 * d12 * d12 - k.c * g
    r2 = k.c3 * s2 * d2 * (2.0 * d1 + d2) - g * b
    r3 = tau - k.c3 * s2 * d1 * d1 - k.c5 * g * c12
    ddx, ddy, dd1, dd2 = _block_solve(k.c, k.c2, a, b, e, f, m33, m34, r0, r1, r2, r3)
    return HopperState(q=dq, dq=jnp.stack([ddx, ddy, dd1, dd2], -1), u=du)


def dynamics_matrix_form(params: HopperParams, state: HopperState, tau) -> HopperState:
    """:func:`dynamics` by a general linear solve of :func:`mass_matrix` (the reference form)."""
    f_x, f_y, du = contact_forces(params, state)
    rhs = jnp.stack([f_x, f_y, jnp.zeros_like(f_x), jnp.asarray(tau) + 0 * f_x], -1)
    rhs = rhs - bias_forces(params.body, state.q, state.dq)
    ddq = jnp.linalg.solve(mass_matrix(params.body, state.q), rhs[..., None])[..., 0]
    return HopperState(q=state.dq, dq=ddq, u=du)


class Kinematics(NamedTuple):
    """What the controllers read off a state: the CoM offset ``(X, Y)`` from the foot, its
    rate ``(dX, dY)``, the angular momentum ``L`` about the foot point, and the trigonometric
    terms the laws reuse: ``cos(q1 + q2)`` (gravity compensation of (3.11)), ``cos q2``, ``sin q2``
    (the gains of (4.9) at the current knee angle)."""

    X: jnp.ndarray
    Y: jnp.ndarray
    dX: jnp.ndarray
    dY: jnp.ndarray
    L: jnp.ndarray
    cos12: jnp.ndarray
    cos2: jnp.ndarray
    sin2: jnp.ndarray


def kinematics(body: b2d.Params, q, dq) -> Kinematics:
    """:func:`com_offset`, :func:`com_offset_rate` and :func:`momentum_about_foot` at once.

    One set of ``sin``/``cos`` of ``q1`` and ``q2`` is shared by all of them (``q1 + q2`` by the
    angle-sum identities), in the form :func:`dynamics` uses.
    """
    k = b2d.coefficients(body)
    q1, q2 = q[..., 2], q[..., 3]
    d1, d2 = dq[..., 2], dq[..., 3]
    s1, s2, c1, c2 = sincos2(q1, q2)
    c12 = c1 * c2 - s1 * s2
    s12 = s1 * c2 + c1 * s2
    d12 = d1 + d2
    ic = 1.0 / k.c
    X = (k.c4 * c1 + k.c5 * c12) * ic
    Y = (k.c4 * s1 + k.c5 * s12) * ic
    dX = -(k.c4 * s1 * d1 + k.c5 * s12 * d12) * ic
    dY = (k.c4 * c1 * d1 + k.c5 * c12 * d12) * ic
    m34 = k.c2 + k.c3 * c2
    L_rel = (k.c1 + m34 + k.c3 * c2) * d1 + m34 * d2      # (3.4)
    L = L_rel + k.c * (X * dq[..., 1] - Y * dq[..., 0])
    return Kinematics(X=X, Y=Y, dX=dX, dY=dY, L=L, cos12=c12, cos2=c2, sin2=s2)


def com_offset(body: b2d.Params, q) -> jnp.ndarray:
    """(X, Y): the CoM relative to the foot ((3.3) for X)."""
    return b2d.com(body, q[..., 2:])


def com_offset_rate(body: b2d.Params, q, dq) -> jnp.ndarray:
    """(dX, dY): rate of :func:`com_offset`."""
    k = b2d.coefficients(body)
    _, s1q, c12, s12, _, _ = _trig(q)
    c1q = jnp.cos(q[..., 2])
    d1, d12 = dq[..., 2], dq[..., 2] + dq[..., 3]
    dX = -(k.c4 * s1q * d1 + k.c5 * s12 * d12) / k.c
    dY = (k.c4 * c1q * d1 + k.c5 * c12 * d12) / k.c
    return jnp.stack([dX, dY], -1)


def com(body: b2d.Params, q) -> jnp.ndarray:
    """Absolute CoM position (X_G, Y_G)."""
    return q[..., :2] + com_offset(body, q)


def com_velocity(body: b2d.Params, q, dq) -> jnp.ndarray:
    """Absolute CoM velocity (dX_G, dY_G)."""
    return dq[..., :2] + com_offset_rate(body, q, dq)


def momentum_about_foot(body: b2d.Params, q, dq) -> jnp.ndarray:
    """Angular momentum about the (moving) foot point: (3.4) plus ``c (X ydot - Y xdot)``."""
    k = b2d.coefficients(body)
    XY = com_offset(body, q)
    L_rel = b2d.angular_momentum(body, q[..., 2:], dq[..., 2:])
    return L_rel + k.c * (XY[..., 0] * dq[..., 1] - XY[..., 1] * dq[..., 0])


def momentum_about_com(body: b2d.Params, q, dq) -> jnp.ndarray:
    """Angular momentum about the CoM (conserved in flight)."""
    k = b2d.coefficients(body)
    XY = com_offset(body, q)
    v = com_velocity(body, q, dq)
    return momentum_about_foot(body, q, dq) - k.c * (XY[..., 0] * v[..., 1] - XY[..., 1] * v[..., 0])


def energy(p: HopperParams, state: HopperState) -> jnp.ndarray:
    """Kinetic plus gravitational energy, ``1/2 dq^T M(q) dq + c g y_G`` (ground contact
    energy not included: conserved in flight without torque)."""
    body, q, dq = p.body, state.q, state.dq
    m = mass_matrix(body, q)
    t = 0.5 * jnp.einsum("...i,...ij,...j->...", dq, m, dq)
    k = b2d.coefficients(body)
    return t + body.g * k.c * com(body, q)[..., 1]


def static_penetration(params: HopperParams) -> jnp.ndarray:
    """Penetration at which the normal force carries the robot's weight: ``K_n z^1.5 = c g``."""
    k = b2d.coefficients(params.body)
    return (k.c * params.body.g / params.contact.kn) ** (2.0 / 3.0)


def stance_state(params: HopperParams, q12, dq12=None, settled: bool = True) -> HopperState:
    """A state with the foot at x = 0 on the ground (at static penetration if ``settled``)."""
    q12 = jnp.asarray(q12, dtype=jnp.result_type(float))
    dq12 = jnp.zeros(2) if dq12 is None else jnp.asarray(dq12)
    y0 = -static_penetration(params) if settled else jnp.zeros(())
    return HopperState(q=jnp.concatenate([jnp.stack([jnp.zeros(()), y0]), q12]),
                       dq=jnp.concatenate([jnp.zeros(2), dq12]), u=jnp.zeros(()))
