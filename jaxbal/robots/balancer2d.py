"""The 2D balancer: a planar double inverted pendulum with a passive ground joint (thesis §3.1).

Coordinates: ``q1`` is the angle of the lower link measured from the horizontal ground (upright is
``q1 = pi/2``), ``q2`` the knee angle of the upper link relative to the lower one (straight is
``q2 = 0``). Only the knee is actuated (torque ``tau``).

Equations of motion (3.1)–(3.2), with the constants of the thesis::

    c  = m1 + m2
    c1 = m1 lc1^2 + m2 l1^2 + I1      c2 = m2 lc2^2 + I2
    c3 = m2 l1 lc2                    c4 = m1 lc1 + m2 l1      c5 = m2 lc2

written as ``M(q) ddq + h(q, dq) = (0, tau)`` with
``M = [[c1 + c2 + 2 c3 cos q2, c2 + c3 cos q2], [c2 + c3 cos q2, c2]]``.
"""

from __future__ import annotations

from pathlib import Path
from typing import NamedTuple

import jax
import jax.numpy as jnp

from jaxbal._fusion import keep
from jaxbal.config import Field, read_gravity_and_table, read_toml, validate_table

__all__ = [
    "Params",
    "State",
    "Coefficients",
    "coefficients",
    "sincos2",
    "mass_matrix",
    "bias_forces",
    "dynamics",
    "com",
    "com_offset",
    "com_velocity",
    "angular_momentum",
    "balanced_q1",
    "balanced_dq1",
    "velocity_gain_general",
    "velocity_gain",
    "energy",
    "load_params",
    "PARAM_SCHEMA",
]


class Params(NamedTuple):
    """Physical parameters (Table 3.1). Every field is a scalar array leaf."""

    m1: float
    l1: float
    lc1: float
    I1: float
    m2: float
    l2: float
    lc2: float
    I2: float
    g: float = 9.81


class State(NamedTuple):
    """Joint angles ``q = (q1, q2)`` and rates ``dq`` (rad, rad/s)."""

    q: jnp.ndarray
    dq: jnp.ndarray


class Coefficients(NamedTuple):
    """The lumped constants c, c1, ..., c5 of (3.1)–(3.2)."""

    c: jnp.ndarray
    c1: jnp.ndarray
    c2: jnp.ndarray
    c3: jnp.ndarray
    c4: jnp.ndarray
    c5: jnp.ndarray


PARAM_SCHEMA = {
    "m1": Field("positive", "mass of the lower link, kg"),
    "l1": Field("positive", "length of the lower link (ground joint to knee), m"),
    "lc1": Field("positive", "ground joint to the lower link's CoM, m"),
    "I1": Field("positive", "lower link's inertia about its CoM, kg m^2"),
    "m2": Field("positive", "mass of the upper link, kg"),
    "l2": Field("positive", "length of the upper link, m"),
    "lc2": Field("positive", "knee to the upper link's CoM, m"),
    "I2": Field("positive", "upper link's inertia about its CoM, kg m^2"),
}


def load_params(path: str | Path = "balancer2d", model: str = "simulator") -> Params:
    """Load one parameter row (``"simulator"`` or ``"controller"``) from a TOML file.

    Raises:
        ConfigError: naming the file, table, field and value of any missing, unknown,
            non-numeric or non-positive entry.
    """
    data = read_toml(path)
    where = f"{path}"
    g, table = read_gravity_and_table(data, where, model)
    vals = validate_table(table, PARAM_SCHEMA, f"{where} [{model}]")
    return Params(**vals, g=g)


def coefficients(p: Params) -> Coefficients:
    """c, c1…c5 of (3.1)–(3.2)."""
    return Coefficients(
        c=p.m1 + p.m2,
        c1=p.m1 * p.lc1**2 + p.m2 * p.l1**2 + p.I1,
        c2=p.m2 * p.lc2**2 + p.I2,
        c3=p.m2 * p.l1 * p.lc2,
        c4=p.m1 * p.lc1 + p.m2 * p.l1,
        c5=p.m2 * p.lc2,
    )


@jax.custom_jvp
def sincos2(a, b):
    """``(sin a, sin b, cos a, cos b)`` in one vectorised call (``cos x = sin(x + pi / 2)``).

    Its derivative reuses the four values (``d sin a = cos a da``, ``d cos a = -sin a da``), so a
    forward-mode tangent costs no further trigonometric call; under differentiation the four
    values are kept in one buffer (:func:`jaxbal._fusion.keep`).
    """
    sv = jnp.sin(jnp.stack([a, b, a + 0.5 * jnp.pi, b + 0.5 * jnp.pi], -1))
    # computed once and kept: without the barrier XLA recomputes the sines inside every fusion
    # that reads them (many, in a forward-mode tangent run)
    sv = jax.lax.optimization_barrier(sv)
    return sv[..., 0], sv[..., 1], sv[..., 2], sv[..., 3]


@sincos2.defjvp
def _sincos2_jvp(primals, tangents):
    # kept in one buffer (jaxbal._fusion.keep): XLA's CPU code counts a sine as cheap and
    # would evaluate it again inside every kernel of the tangents that reads it
    sa, sb, ca, cb = keep(sincos2(*primals), primals[0])
    ta, tb = tangents
    return (sa, sb, ca, cb), (ca * ta, cb * tb, -sa * ta, -sb * tb)


def mass_matrix(p: Params, q) -> jnp.ndarray:
    """Joint-space inertia matrix M(q) of (3.1)–(3.2)."""
    k = coefficients(p)
    c2q = jnp.cos(q[..., 1])
    m11 = k.c1 + k.c2 + 2 * k.c3 * c2q
    m12 = k.c2 + k.c3 * c2q
    m22 = jnp.broadcast_to(k.c2, c2q.shape)
    return jnp.stack([jnp.stack([m11, m12], -1), jnp.stack([m12, m22], -1)], -2)


def bias_forces(p: Params, q, dq) -> jnp.ndarray:
    """Velocity-product and gravity terms h(q, dq) of (3.1)–(3.2) (left-hand side)."""
    k = coefficients(p)
    q1, q2 = q[..., 0], q[..., 1]
    d1, d2 = dq[..., 0], dq[..., 1]
    s2 = jnp.sin(q2)
    g12 = k.c5 * p.g * jnp.cos(q1 + q2)
    h1 = -(2 * k.c3 * s2 * d1 * d2 + k.c3 * s2 * d2**2) + k.c4 * p.g * jnp.cos(q1) + g12
    h2 = k.c3 * s2 * d1**2 + g12
    return jnp.stack([h1, h2], -1)


def dynamics(p: Params, state: State, tau) -> State:
    """Time derivative of the state under knee torque ``tau``: solves (3.1)–(3.2) for ddq.

    Written component-wise (closed-form 2x2 solve; the sines and cosines of q1 and q2 from one
    :func:`sincos2` call, ``q1 + q2`` by the angle-sum identities) because it is the innermost
    function of every rollout; :func:`mass_matrix` and :func:`bias_forces` give
    the same terms in matrix form (the tests check they agree).
    """
    k = coefficients(p)
    q1, q2 = state.q[..., 0], state.q[..., 1]
    d1, d2 = state.dq[..., 0], state.dq[..., 1]
    s1q, s2q, c1q, c2q = sincos2(q1, q2)
    g12 = k.c5 * p.g * (c1q * c2q - s1q * s2q)  # cos(q1 + q2) by the angle-sum identity
    m11 = k.c1 + k.c2 + 2 * k.c3 * c2q
    m12 = k.c2 + k.c3 * c2q
    r1 = (2 * k.c3 * s2q * d1 * d2 + k.c3 * s2q * d2**2) - k.c4 * p.g * c1q - g12
    r2 = tau - k.c3 * s2q * d1**2 - g12
    det = m11 * k.c2 - m12**2
    dd1 = (k.c2 * r1 - m12 * r2) / det
    dd2 = (m11 * r2 - m12 * r1) / det
    return State(q=state.dq, dq=jnp.stack([dd1, dd2], -1))


def com(p: Params, q) -> jnp.ndarray:
    """CoM position (x, y) relative to the ground joint."""
    k = coefficients(p)
    q1, q12 = q[..., 0], q[..., 0] + q[..., 1]
    x = (k.c4 * jnp.cos(q1) + k.c5 * jnp.cos(q12)) / k.c
    y = (k.c4 * jnp.sin(q1) + k.c5 * jnp.sin(q12)) / k.c
    return jnp.stack([x, y], -1)


def com_offset(p: Params, q) -> jnp.ndarray:
    """Horizontal CoM offset X from the ground joint, (3.3)."""
    return com(p, q)[..., 0]


def com_velocity(p: Params, q, dq) -> jnp.ndarray:
    """dX/dt, the time derivative of (3.3)."""
    k = coefficients(p)
    q1, q12 = q[..., 0], q[..., 0] + q[..., 1]
    d1, d12 = dq[..., 0], dq[..., 0] + dq[..., 1]
    return -(k.c4 * jnp.sin(q1) * d1 + k.c5 * jnp.sin(q12) * d12) / k.c


def angular_momentum(p: Params, q, dq) -> jnp.ndarray:
    """Angular momentum L about the ground joint, (3.4)."""
    k = coefficients(p)
    c2q = jnp.cos(q[..., 1])
    return (k.c1 + k.c2 + 2 * k.c3 * c2q) * dq[..., 0] + (k.c2 + k.c3 * c2q) * dq[..., 1]


def balanced_q1(p: Params, q2) -> jnp.ndarray:
    """The q1 that balances the robot (X = 0, CoM above the joint) for knee angle q2, (3.10).

    ``c4 cos q1 + c5 cos(q1 + q2) = 0`` gives ``tan q1 = (c4 + c5 cos q2) / (c5 sin q2)``; of the
    two solutions the one with the CoM *above* the ground joint (the unstable balance) is taken.
    """
    k = coefficients(p)
    return jnp.arctan2(k.c4 + k.c5 * jnp.cos(q2), k.c5 * jnp.sin(q2))


def balanced_dq1(p: Params, q2, dq2) -> jnp.ndarray:
    """dq1 that keeps dX/dt = 0 on the balanced manifold while q2 moves at dq2 (used in (3.33))."""
    k = coefficients(p)
    q1 = balanced_q1(p, q2)
    s1, s12 = jnp.sin(q1), jnp.sin(q1 + q2)
    return -k.c5 * s12 * dq2 / (k.c4 * s1 + k.c5 * s12)


def velocity_gain(p: Params, q2) -> jnp.ndarray:
    """Featherstone's velocity gain G_V at a balanced configuration, (3.22) (= (3.21) there)."""
    k = coefficients(p)
    c2q = jnp.cos(q2)
    first = (k.c5**2 + k.c4 * k.c5 * c2q) / (k.c4**2 + k.c5**2 + 2 * k.c4 * k.c5 * c2q)
    return first - (k.c2 + k.c3 * c2q) / (k.c1 + k.c2 + 2 * k.c3 * c2q)


def velocity_gain_general(p: Params, q2) -> jnp.ndarray:
    """G_V from the general formula (3.21), valid at any q2 (not only balanced ones)."""
    k = coefficients(p)
    c2q, s2q = jnp.cos(q2), jnp.sin(q2)
    cx = (k.c4 + k.c5 * c2q) / k.c
    cy = k.c5 * s2q / k.c
    c2x = p.lc2 * c2q
    h11 = k.c1 + k.c2 + 2 * k.c3 * c2q
    h12 = k.c2 + k.c3 * c2q
    return (cy**2 + p.m2 * cx * c2x / (p.m1 + p.m2)) / (cx**2 + cy**2) - h12 / h11


def energy(p: Params, state: State) -> jnp.ndarray:
    """Total mechanical energy T + V (V measured from the ground joint's height)."""
    m = mass_matrix(p, state.q)
    t = 0.5 * jnp.einsum("...i,...ij,...j->...", state.dq, m, state.dq)
    k = coefficients(p)
    q1, q12 = state.q[..., 0], state.q[..., 0] + state.q[..., 1]
    v = p.g * (k.c4 * jnp.sin(q1) + k.c5 * jnp.sin(q12))
    return t + v
