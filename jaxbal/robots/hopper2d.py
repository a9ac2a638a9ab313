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
from jaxbal.contact import (
    CONTACT_OPTIONAL,
    CONTACT_SCHEMA,
    ContactParams,
    constants_tangent,
    ground_contact_planar,
    planar_partials,
    zero_if_symbolic,
)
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

    Its derivative with respect to the state and the torque is written out (a custom JVP,
    :func:`_dynamics_jvp`): the tangent of the accelerations is ``M^-1 (dr - dM ddq)``, with
    ``dr - dM ddq`` a linear combination of the tangents of ``q1, q2, dq1, dq2``, the torque
    and the contact forces whose coefficients are computed once from the value and kept
    (:func:`jaxbal._fusion.keep`); derivatives with respect to the parameters are left to
    automatic differentiation.
    """
    q, dq = state.q, state.dq
    contact = ground_contact_planar(params.contact, -q[..., 1], -dq[..., 1], dq[..., 0], state.u)
    return _rigid_terms(params, state, tau, contact)[0]


def _rigid_terms(params: HopperParams, state: HopperState, tau, contact):
    """:func:`dynamics` from the contact law's outputs ``(f_n, f_t, du)``, and the terms its
    derivative reuses."""
    body = params.body
    k = b2d.coefficients(body)
    q, dq = state.q, state.dq
    q1, q2 = q[..., 2], q[..., 3]
    d1, d2 = dq[..., 2], dq[..., 3]
    f_n, f_t, du = contact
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
    x, schur = _block_solve_impl(k.c, k.c2, a, b, e, f, m33, m34, r0, r1, r2, r3)
    out = HopperState(q=dq, dq=jnp.stack(x, -1), u=du)
    return out, dict(k=k, g=g, s1=s1, s2=s2, c1=c1, c2=c2, c12=c12, s12=s12, d1=d1, d2=d2,
                     d12=d12, a=a, b=b, e=e, f=f, x=x, schur=schur)


def _dynamics_jvp(primals, tangents):
    """Tangent of :func:`dynamics` (forward mode; reverse mode transposes it).

    ``ddq' = M^-1 (r' - M' ddq)``. With ``w = r' - M' ddq`` written out from (4.1)-(4.4),

    * ``w_0 = f_x' + a_1 q1' + a_12 (q1' + q2') + b_1 dq1' + b_12 (dq1' + dq2')``, where
      ``a_1 = c4 (cos q1 ddq1 - sin q1 dq1^2)``, ``a_12 = c5 (cos q12 (ddq1 + ddq2) - sin q12
      dq12^2)``, ``b_1 = 2 c4 cos q1 dq1``, ``b_12 = 2 c5 cos q12 dq12`` (``q12 = q1 + q2``);
    * ``w_1`` the same with sine and cosine exchanged (``g_1 = c4 (cos q1 dq1^2 + sin q1
      ddq1)``, ...) and ``f_y'``;
    * ``w_2 = e_1 q1' + e_12 (q1' + q2') + e_2 q2' + 2 c3 sin q2 (dq2 dq1' + dq12 dq2')``,
      ``e_1 = c4 (g sin q1 + cos q1 ddx + sin q1 ddy)``, ``e_12`` likewise with c5 and q12,
      ``e_2 = c3 (cos q2 dq2 (2 dq1 + dq2) + sin q2 (2 ddq1 + ddq2))``;
    * ``w_3 = tau' + e_12 (q1' + q2') + z_2 q2' - 2 c3 sin q2 dq1 dq1'``, ``z_2 = c3 (sin q2
      ddq1 - cos q2 dq1^2)``,

    the tangent is ``ddq' = sum_j w_j m_j`` with ``m_j`` the columns of ``M^-1`` (by blocks:
    ``S^-1`` for the joints, ``-A S^-1 / c`` across, ``I / c + A S^-1 A^T / c^2`` for the
    foot). The value side computes, once per evaluation, ``m_0, m_1, m_3`` and the four
    vectors ``sum_i (dw_i / dv) m_i`` for ``v = q1', q2', dq1', dq2'``, and keeps them in one
    buffer (:func:`jaxbal._fusion.keep`); each tangent is then seven 4-vector products. The
    contact forces' tangents are those of :func:`jaxbal.contact.planar_partials`. Derivatives
    with respect to the parameters are left to automatic differentiation.
    """
    params, state, tau = primals
    t_params, t_state, t_tau = tangents
    q, dq, u = state.q, state.dq, state.u
    contact, cp = planar_partials(params.contact, -q[..., 1], -dq[..., 1], dq[..., 0], u,
                                  anchor=u)
    out, tm = _rigid_terms(params, state, tau, contact)
    k, g = tm["k"], tm["g"]
    s1, s2, c1, c2, c12, s12 = (tm[n] for n in ("s1", "s2", "c1", "c2", "c12", "s12"))
    d1, d2, d12 = tm["d1"], tm["d2"], tm["d12"]
    ddx, ddy, dd1, dd2 = tm["x"]
    s11, s12m, s22, det = tm["schur"]
    a, b, e, f = tm["a"], tm["b"], tm["e"], tm["f"]
    c3, c4, c5 = k.c3, k.c4, k.c5
    dds = dd1 + dd2
    a1, a12 = c4 * (c1 * dd1 - s1 * d1 * d1), c5 * (c12 * dds - s12 * d12 * d12)
    g1, g12 = c4 * (c1 * d1 * d1 + s1 * dd1), c5 * (c12 * d12 * d12 + s12 * dds)
    e1 = c4 * (g * s1 + c1 * ddx + s1 * ddy)
    e12 = c5 * (g * s12 + c12 * ddx + s12 * ddy)
    e2 = c3 * (c2 * d2 * (2.0 * d1 + d2) + s2 * (dd1 + dds))
    z2 = c3 * (s2 * dd1 - c2 * d1 * d1)
    b1, b12 = 2.0 * c4 * c1 * d1, 2.0 * c5 * c12 * d12
    h1, h12 = 2.0 * c4 * s1 * d1, 2.0 * c5 * s12 * d12
    k1, k2 = 2.0 * c3 * s2 * d1, 2.0 * c3 * s2 * d2
    # the columns of M^-1
    ic, idet = 1.0 / k.c, 1.0 / det
    p11, p12, p22 = s22 * idet, -s12m * idet, s11 * idet
    mx1, mx2 = -ic * (a * p11 + e * p12), -ic * (a * p12 + e * p22)
    my1, my2 = -ic * (b * p11 + f * p12), -ic * (b * p12 + f * p22)
    mxx = ic - ic * (mx1 * a + mx2 * e)
    mxy = -ic * (mx1 * b + mx2 * f)
    myy = ic - ic * (my1 * b + my2 * f)
    m0 = jnp.stack([mxx, mxy, mx1, mx2], -1)
    m1 = jnp.stack([mxy, myy, my1, my2], -1)
    m2 = jnp.stack([mx1, my1, p11, p12], -1)
    m3 = jnp.stack([mx2, my2, p12, p22], -1)

    def ex(v):
        return v[..., None]

    j_q1 = ex(a1 + a12) * m0 + ex(g1 + g12) * m1 + ex(e1 + e12) * m2 + ex(e12) * m3
    j_q2 = ex(a12) * m0 + ex(g12) * m1 + ex(e12 + e2) * m2 + ex(e12 + z2) * m3
    j_d1 = ex(b1 + b12) * m0 + ex(h1 + h12) * m1 + ex(k2) * m2 - ex(k1) * m3
    j_d2 = ex(b12) * m0 + ex(h12) * m1 + ex(2.0 * c3 * s2 * d12) * m2
    # kept in buffers of at most eight entries (jaxbal._fusion: a longer one is split)
    m0, m1, m3, j_q1, j_q2, j_d1, j_d2 = keep((m0, m1, m3, j_q1, j_q2, j_d1, j_d2), ex(u))
    cp = type(cp)(*(keep(tuple(cp)[:5], u) + keep(tuple(cp)[5:], u)))
    t_q = zero_if_symbolic(t_state.q, q)
    t_dq = zero_if_symbolic(t_state.dq, dq)
    t_u = zero_if_symbolic(t_state.u, u)
    t_tau = zero_if_symbolic(t_tau, tau + 0.0 * u)
    ty, t1, t2 = t_q[..., 1], t_q[..., 2], t_q[..., 3]
    tvx, tvy, td1, td2 = t_dq[..., 0], t_dq[..., 1], t_dq[..., 2], t_dq[..., 3]
    # the contact law's tangents (z = -y, z' = -vy, v_t = vx)
    dfn = -(cp.fn_z * ty + cp.fn_zd * tvy)
    dft = cp.ft_v * tvx + cp.ft_u * t_u - (cp.ft_z * ty + cp.ft_zd * tvy)
    ddu = cp.du_v * tvx + cp.du_u * t_u - (cp.du_z * ty + cp.du_zd * tvy)
    t_ddq = (ex(dft) * m0 + ex(dfn) * m1 + ex(t_tau) * m3 + ex(t1) * j_q1 + ex(t2) * j_q2
             + ex(td1) * j_d1 + ex(td2) * j_d2)
    t_out = HopperState(q=t_dq, dq=t_ddq, u=ddu)
    t_p = constants_tangent(lambda p: dynamics.fun(p, state, tau), params, t_params)
    if t_p is not None:
        t_out = jax.tree_util.tree_map(jnp.add, t_out, t_p)
    return out, t_out


dynamics.defjvp(_dynamics_jvp, symbolic_zeros=True)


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
