"""A free rigid sphere on a compliant ground plane (thesis §2.3).

State: CoM position ``c`` (world, m), orientation as a unit quaternion ``q = (w, x, y, z)``
(body to world), CoM velocity ``v`` (m/s), angular velocity ``w`` (world frame, rad/s) and the
ground's tangential deformation ``u`` (m) at the contact point (the pre-sliding state of
:mod:`jaxbal.contact`). The ground is the plane ``z = 0``.

Equations of motion (2.31)–(2.32): ``f = m c''`` and ``n_C = I w' + w x I w`` (for a uniform
sphere ``I = (2/5) m R^2`` is isotropic, so the gyroscopic term vanishes). The contact point is
the lowest point of the undeformed sphere, ``CP = (0, 0, -R)``; its velocity (2.33) is
``V_P = c' + w x CP``. The penetration is ``z = R - c_z``, the normal force follows (2.22), and
the friction force and ``du/dt`` follow (2.26)–(2.30) (:func:`jaxbal.contact.ground_contact_3d`).
The quaternion obeys ``q' = (1/2) (0, w) * q``; RK4 does not keep ``|q| = 1`` exactly, so the
experiment reports the drift.
"""

from __future__ import annotations

from pathlib import Path
from typing import NamedTuple

import jax.numpy as jnp

from jaxbal.config import ConfigError, Field, read_gravity_and_table, read_toml, validate_table
from jaxbal.contact import CONTACT_OPTIONAL, CONTACT_SCHEMA, ContactParams, ground_contact_3d
from jaxbal.contact import sticking as sticking_law

__all__ = [
    "Params",
    "State",
    "thesis_params",
    "load_params",
    "initial_state",
    "contact_point_velocity",
    "lowest_point_height",
    "contact_forces",
    "sticking",
    "dynamics",
    "energy",
    "quat_mul",
]


class Params(NamedTuple):
    """Sphere and ground constants (every field an array leaf)."""

    m: float  # mass, kg
    R: float  # radius, m
    I: float  # moment of inertia about the CoM, kg m^2 (isotropic)
    g: float  # gravity, m/s^2
    contact: ContactParams


class State(NamedTuple):
    c: jnp.ndarray  # (3,) CoM position
    q: jnp.ndarray  # (4,) unit quaternion (w, x, y, z)
    v: jnp.ndarray  # (3,) CoM velocity
    w: jnp.ndarray  # (3,) angular velocity, world frame
    u: jnp.ndarray  # (2,) ground tangential deformation


def thesis_params(mu: float = 0.2) -> Params:
    """The values of §2.3: steel sphere on cork, R = 1.65 cm, m = 154 g, K_n = 8.5e6,
    K_t = 12.75e6, D_n = D_t = 3.1e3, mu = 0.2, g = 9.81."""
    m, R = 0.154, 0.0165
    return Params(m=m, R=R, I=0.4 * m * R**2, g=9.81,
                  contact=ContactParams(kn=8.5e6, dn=3.1e3, kt=12.75e6, dt=3.1e3, mu=mu))


_SPHERE = {"m": Field("positive", "mass, kg"), "R": Field("positive", "radius, m")}


def load_params(path: str | Path = "sphere") -> Params:
    """The sphere's parameters from ``jaxbal/configs/sphere.toml`` (or ``path``): tables
    ``[sphere]`` (m, R; the inertia is a solid sphere's 2/5 m R^2) and ``[contact]``
    (:data:`jaxbal.contact.CONTACT_SCHEMA`), top-level ``g``. The shipped file holds the values of §2.3 (:func:`thesis_params`).

    Raises:
        ConfigError: naming the file, table, field and value of any missing, unknown,
            non-numeric or out-of-range entry.
    """
    data = read_toml(path)
    where = str(path)
    g, body = read_gravity_and_table(data, where, "sphere")
    _, con = read_gravity_and_table(data, where, "contact")
    unknown = sorted(set(data) - {"g", "sphere", "contact"})
    if unknown:
        raise ConfigError(f"{where}: unknown table [{unknown[0]}]")
    b = validate_table(body, _SPHERE, f"{where} [sphere]")
    c = validate_table(con, CONTACT_SCHEMA, f"{where} [contact]", optional=CONTACT_OPTIONAL)
    m, R = b["m"], b["R"]
    return Params(m=m, R=R, I=0.4 * m * R**2, g=g, contact=ContactParams(**c))


def initial_state(height: float = 0.10, vx: float = 0.5, vy: float = 0.5) -> State:
    """CoM at ``height`` with velocity ``(vx, vy, 0)``, no spin, undeformed ground."""
    return State(c=jnp.array([0.0, 0.0, height]), q=jnp.array([1.0, 0.0, 0.0, 0.0]),
                 v=jnp.array([vx, vy, 0.0]), w=jnp.zeros(3), u=jnp.zeros(2))


def quat_mul(a, b):
    """Hamilton product of quaternions ``(w, x, y, z)``."""
    aw, ax, ay, az = a[..., 0], a[..., 1], a[..., 2], a[..., 3]
    bw, bx, by, bz = b[..., 0], b[..., 1], b[..., 2], b[..., 3]
    return jnp.stack([
        aw * bw - ax * bx - ay * by - az * bz,
        aw * bx + ax * bw + ay * bz - az * by,
        aw * by - ax * bz + ay * bw + az * bx,
        aw * bz + ax * by - ay * bx + az * bw,
    ], -1)


def _cp(p: Params, like):
    zero = jnp.zeros_like(like[..., 0])
    return jnp.stack([zero, zero, zero - p.R], -1)


def lowest_point_height(p: Params, s: State):
    """Height of the sphere's lowest point above the ground (negative: penetration)."""
    return s.c[..., 2] - p.R


def contact_point_velocity(p: Params, s: State):
    """``V_P = c' + w x CP`` (2.33), world frame, shape ``(..., 3)``."""
    return s.v + jnp.cross(s.w, _cp(p, s.c))


def contact_forces(p: Params, s: State):
    """Normal force, friction force (2-vector) and ``du/dt`` at state ``s``."""
    z = -lowest_point_height(p, s)
    zdot = -s.v[..., 2]
    vp = contact_point_velocity(p, s)
    return ground_contact_3d(p.contact, z, zdot, vp[..., :2], s.u)


def sticking(p: Params, s: State):
    """Where the contact sticks (:func:`jaxbal.contact.sticking`): in contact, with the stick
    force (2.26) inside the friction cone."""
    z = -lowest_point_height(p, s)
    f_n, _, _ = contact_forces(p, s)
    c = p.contact
    return sticking_law(z, contact_point_velocity(p, s)[..., :2], s.u, f_n, c.kt, c.dt, c.mu,
                        c.root_eps)


def dynamics(p: Params, s: State, u=None) -> State:
    """Time derivative of the state, (2.31)–(2.33) with the contact of §2.1–2.2.

    The sphere is unactuated: ``u`` is there for the face every robot shares,
    ``dynamics(p, state, u)``, and must be ``None``.
    """
    if u is not None:
        raise ValueError(f"the sphere has no input: u must be None, got {u!r}")
    f_n, f_t, du = contact_forces(p, s)
    force = jnp.concatenate([f_t, f_n[..., None]], -1)
    torque = jnp.cross(_cp(p, s.c), force)
    gvec = jnp.zeros(3).at[2].set(-p.g)
    dv = force / p.m + gvec
    dw = torque / p.I  # isotropic inertia: w x I w = 0
    omega_q = jnp.concatenate([jnp.zeros_like(s.w[..., :1]), s.w], -1)
    dq = 0.5 * quat_mul(omega_q, s.q)
    return State(c=s.v, q=dq, v=dv, w=dw, u=du)


def energy(p: Params, s: State):
    """The sphere's mechanical energy ``m |v|^2 / 2 + I |w|^2 / 2 + m g c_z`` (J), zero at rest
    on the undeformed ground's plane at height 0; the energy stored in the ground's deformation
    is not included, so in contact it is not conserved (the contact dissipates, (2.22))."""
    return (0.5 * p.m * jnp.sum(s.v**2, -1) + 0.5 * p.I * jnp.sum(s.w**2, -1)
            + p.m * p.g * s.c[..., 2])
