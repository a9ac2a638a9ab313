"""The angular-momentum balance controller of the 2D balancer (thesis §3.2–3.5).

Control law (3.12), the form implemented here::

    tau = -kv dX - kx X + kp (L - L_d) + ks (q2d - q2) + tau_g,      tau_g = c5 g cos(q1 + q2)

with ``kv = c g kdd`` and ``kx = c g kd``. It equals (3.11)
``tau = kdd ddL + kd dL + kp L + ks (q2d - q2) + tau_g`` because the rate of change of the angular
momentum about the passive joint is the gravity moment, ``dL = -c g X`` (3.5) and
``ddL = -c g dX`` (3.6); :func:`torque_311` evaluates (3.11) literally for cross-checks.

For trajectory following (§3.5) ``L`` is replaced by ``L - L_d`` with ``L_d`` from (3.33) and the
gains are recomputed from ``q2d(t)`` at every instant; a set-point is the special case of a
constant command, for which ``L_d = 0``.

Gains (§3.4): the closed-loop characteristic polynomial (3.13)
``a s^4 + g K kdd s^3 + (g K kd + beta + gamma1 ks) s^2 + g K kp s + gamma2 ks`` with the
configuration constants (3.14) is matched to a monic polynomial with the requested roots. For
four poles at ``-p`` this gives (3.30)–(3.32). The Routh–Hurwitz conditions (3.15)–(3.17) reduce
to ``gamma2 != 0`` (not neutrally balanced) and ``K != 0`` (controllable, ``G_V != 0``) (3.18);
asking for gains where they fail raises :class:`ValueError` saying which and why.
"""

from __future__ import annotations

from typing import Callable, NamedTuple, Sequence

import jax
import jax.numpy as jnp
import numpy as np

from jaxbal import analysis
from jaxbal.commands import Command
from jaxbal.config import is_concrete
from jaxbal.robots import balancer2d as b2d

__all__ = [
    "balancer2d_charpoly",
    "balancer2d_field",
    "ConfigTerms",
    "Gains",
    "config_terms",
    "config_terms_cs",
    "place_poles",
    "pole_placement",
    "check_request",
    "torque",
    "torque_311",
    "desired_momentum",
    "momentum_controller",
    "charpoly",
    "gains_from_coefficients",
]

#: Relative size below which gamma2 or K count as zero in :func:`check_request`.
ZERO_TOL = 1e-9


class ConfigTerms(NamedTuple):
    """The configuration-dependent constants a, K, beta, gamma1, gamma2 of (3.14)."""

    a: jax.Array
    K: jax.Array
    beta: jax.Array
    gamma1: jax.Array
    gamma2: jax.Array


class Gains(NamedTuple):
    """Gains of (3.11)/(3.12) at the balanced configuration (q1d, q2d)."""

    q1d: jax.Array
    q2d: jax.Array
    kdd: jax.Array
    kd: jax.Array
    kp: jax.Array
    ks: jax.Array
    kv: jax.Array
    kx: jax.Array


def config_terms(p: b2d.Params, q2d) -> ConfigTerms:
    """a, K, beta, gamma1, gamma2 of (3.14) at the balanced configuration for ``q2d``."""
    return config_terms_cs(p, jnp.cos(q2d), jnp.sin(q2d))


def config_terms_cs(p: b2d.Params, cos_q2d, sin_q2d) -> ConfigTerms:
    """:func:`config_terms` from ``cos q2d`` and ``sin q2d``, without a trigonometric call.

    The balanced ``q1d`` of (3.10) is the angle of the vector ``(c5 sin q2d, c4 + c5 cos q2d)``,
    so ``sin q1d`` and ``sin(q1d + q2d)`` follow from that vector's components and length.
    """
    k = b2d.coefficients(p)
    c2d, s2d = cos_q2d, sin_q2d
    nx, ny = k.c5 * s2d, k.c4 + k.c5 * c2d
    inv_r = 1.0 / jnp.sqrt(nx * nx + ny * ny)
    s1 = ny * inv_r                         # sin q1d
    s12 = (ny * c2d + nx * s2d) * inv_r     # sin(q1d + q2d)
    a = k.c1 * k.c2 - (k.c3 * c2d) ** 2
    K = k.c4 * s1 * (k.c2 + k.c3 * c2d) - k.c5 * s12 * (k.c1 + k.c3 * c2d)
    beta = p.g * (k.c3 * k.c5 * c2d * s12 - k.c2 * k.c4 * s1)
    gamma1 = k.c1 + k.c2 + 2 * k.c3 * c2d
    gamma2 = -p.g * (k.c4 * s1 + k.c5 * s12)
    return ConfigTerms(a, K, beta, gamma1, gamma2)



def check_request(p: b2d.Params, q2d, poles) -> None:
    """Raise ``ValueError`` if gains cannot stabilise the balance at ``q2d`` with ``poles``.

    Checks, in order: the poles are in the open left half plane (a pole ``-p`` needs ``p > 0``)
    and come in conjugate pairs; ``gamma2 != 0`` (3.18, the robot is not neutrally balanced);
    ``K != 0`` (3.18, equivalently ``G_V != 0``: the robot is controllable there).
    Only concrete (non-traced) inputs are checked.
    """
    poles = np.atleast_1d(np.asarray(poles))
    if poles.shape != (4,):
        raise ValueError(f"need exactly 4 closed-loop poles, got {poles.shape[0]}: {poles}")
    if np.any(~np.isfinite(poles)):
        raise ValueError(f"closed-loop poles must be finite, got {poles}")
    if np.any(poles.real >= 0):
        bad = poles[poles.real >= 0][0]
        raise ValueError(
            f"pole {bad} is not in the left half plane: the gains of (3.30)-(3.32) place the "
            f"closed-loop poles at -p, so p must be positive (Routh-Hurwitz (3.15)-(3.17))"
        )
    coeffs = np.poly(poles)
    if np.max(np.abs(coeffs.imag)) > 1e-9 * np.max(np.abs(coeffs)):
        raise ValueError(f"complex poles must come in conjugate pairs, got {poles}")
    with jax.ensure_compile_time_eval():
        _check_configuration(p, q2d)


def _check_configuration(p: b2d.Params, q2d) -> None:
    k = b2d.coefficients(p)
    terms = config_terms(p, q2d)
    g2 = float(terms.gamma2)
    scale_g2 = float(p.g * (k.c4 + k.c5))
    if abs(g2) <= ZERO_TOL * scale_g2:
        raise ValueError(
            f"q2d={float(q2d):.6g}: gamma2 = {g2:.3g} = 0 violates (3.18): the configuration is "
            f"neutrally balanced (the CoM lies on the passive joint, which needs c4 = c5 and "
            f"q2d = +-pi), so the virtual-spring term cannot move any pole"
        )
    K = float(terms.K)
    scale_K = float((k.c4 + k.c5) * (k.c1 + k.c2 + k.c3))
    if abs(K) <= ZERO_TOL * scale_K:
        gv = float(b2d.velocity_gain(p, q2d))
        raise ValueError(
            f"q2d={float(q2d):.6g}: K = {K:.3g} = 0 violates (3.18): the robot is uncontrollable "
            f"at this configuration (velocity gain G_V = {gv:.3g} = 0: knee torque cannot move "
            f"the CoM), so no gains kdd, kd, kp exist"
        )


def place_poles(p: b2d.Params, q2d, poles: Sequence) -> Gains:
    """Gains that give the linearised closed loop (3.13) the characteristic roots ``poles``.

    Matching ``(3.13) / a`` to ``s^4 + s3 s^3 + s2 s^2 + s1 s + s0`` gives
    ``ks = a s0 / gamma2``, ``kdd = a s3 / (g K)``, ``kp = a s1 / (g K)`` and
    ``kd = (a s2 - beta - gamma1 ks) / (g K)``; for four poles at -p these are (3.30)–(3.32).
    Traceable in ``q2d`` and in the model parameters; validated with :func:`check_request`
    when the inputs are concrete.
    """
    if is_concrete(q2d, p):
        check_request(p, q2d, np.asarray(poles))
    poles = jnp.asarray(poles)
    # coefficients of prod (s - pole): elementary symmetric polynomials, real for conj. pairs
    e1 = jnp.sum(poles)
    e2 = sum(poles[i] * poles[j] for i in range(4) for j in range(i + 1, 4))
    e3 = sum(poles[i] * poles[j] * poles[k] for i in range(4) for j in range(i + 1, 4)
             for k in range(j + 1, 4))
    e4 = jnp.prod(poles)
    s3, s2, s1, s0 = (jnp.real(-e1), jnp.real(e2), jnp.real(-e3), jnp.real(e4))
    return _gains_from_coeffs(p, q2d, s3, s2, s1, s0)


def gains_from_coefficients(p: b2d.Params, q2d, s3, s2, s1, s0) -> Gains:
    """Gains making (3.13)/a equal ``s^4 + s3 s^3 + s2 s^2 + s1 s + s0`` (no validation).

    ``s0 = 0`` gives ``ks = 0``: the law (3.8) without virtual spring, whose fourth pole sits at
    the origin (the knee angle is then not regulated); the hopper's tracking law (4.9) uses it.
    """
    return _gains_from_coeffs(p, q2d, s3, s2, s1, s0)


def _gains_from_coeffs(p, q2d, s3, s2, s1, s0) -> Gains:
    k = b2d.coefficients(p)
    t = config_terms(p, q2d)
    gK = p.g * t.K
    ks = t.a * s0 / t.gamma2
    kdd = t.a * s3 / gK
    kp = t.a * s1 / gK
    kd = (t.a * s2 - t.beta - t.gamma1 * ks) / gK
    q1d = b2d.balanced_q1(p, q2d)
    return Gains(q1d=q1d, q2d=jnp.asarray(q2d, dtype=q1d.dtype), kdd=kdd, kd=kd, kp=kp, ks=ks,
                 kv=k.c * p.g * kdd, kx=k.c * p.g * kd)


def pole_placement(p: b2d.Params, q2d, pole) -> Gains:
    """Gains (3.30)–(3.32) placing all four closed-loop poles at ``-pole`` (``pole > 0``).

    ``ks = a p^4 / gamma2``, ``kp = 4 p^3 a / (g K)``, ``kd = (6 p^2 a - beta - gamma1 ks) / (g K)``,
    ``kdd = 4 p a / (g K)``. Traceable (and differentiable) in ``pole``, ``q2d`` and ``p``.
    A pole that is not positive raises ``ValueError`` for concrete inputs; traced (under
    ``jit`` or ``vmap``), it gives NaN gains, so that a rollout using them is flagged as
    diverged at its first step instead of running an unstable loop.
    """
    if is_concrete(q2d, p, pole):
        # every distinct set point of an array of them (a batch of runs, jaxbal.sim)
        for q in np.unique(np.asarray(q2d, dtype=float)):
            check_request(p, q, -float(pole) * np.ones(4))
    pole = jnp.asarray(pole, dtype=jnp.result_type(float))
    pole = jnp.where(pole > 0, pole, jnp.nan)
    return _gains_from_coeffs(p, q2d, 4 * pole, 6 * pole**2, 4 * pole**3, pole**4)


def desired_momentum(p: b2d.Params, q2d, dq2d) -> jax.Array:
    """L_d of (3.33): the momentum of the balanced robot moving along q2d(t) with dX = 0."""
    k = b2d.coefficients(p)
    dq1d = b2d.balanced_dq1(p, q2d, dq2d)
    c2d = jnp.cos(q2d)
    return (k.c1 + k.c2 + 2 * k.c3 * c2d) * dq1d + (k.c2 + k.c3 * c2d) * dq2d


def torque(p: b2d.Params, gains: Gains, state: b2d.State, L_d=0.0) -> jax.Array:
    """Control law (3.12) with gravity compensation and virtual spring (model ``p``)."""
    k = b2d.coefficients(p)
    q, dq = state.q, state.dq
    d1, d2 = dq[..., 0], dq[..., 1]
    # X (3.3), dX and L (3.4) from one sin/cos call, as in b2d.dynamics (the closed loop then
    # evaluates the trigonometric terms once per RK4 stage)
    s1, s2, c1, c2 = b2d.sincos2(q[..., 0], q[..., 1])
    c12, s12 = c1 * c2 - s1 * s2, s1 * c2 + c1 * s2
    X = (k.c4 * c1 + k.c5 * c12) / k.c
    dX = -(k.c4 * s1 * d1 + k.c5 * s12 * (d1 + d2)) / k.c
    L = (k.c1 + k.c2 + 2 * k.c3 * c2) * d1 + (k.c2 + k.c3 * c2) * d2
    tau_g = k.c5 * p.g * c12
    return (-gains.kv * dX - gains.kx * X + gains.kp * (L - L_d)
            + gains.ks * (gains.q2d - q[..., 1]) + tau_g)


def torque_311(p: b2d.Params, gains: Gains, state: b2d.State, L_d=0.0) -> jax.Array:
    """Control law (3.11), with dL and ddL of the model from (3.5)–(3.6)."""
    k = b2d.coefficients(p)
    q, dq = state.q, state.dq
    L = b2d.angular_momentum(p, q, dq)
    dL = -k.c * p.g * b2d.com_offset(p, q)
    ddL = -k.c * p.g * b2d.com_velocity(p, q, dq)
    tau_g = k.c5 * p.g * jnp.cos(q[..., 0] + q[..., 1])
    return (gains.kdd * ddL + gains.kd * dL + gains.kp * (L - L_d)
            + gains.ks * (gains.q2d - q[..., 1]) + tau_g)


def momentum_controller(p: b2d.Params, pole, tracking: bool = True) -> Callable:
    """The controller ``(t, state, command) -> tau`` of §3.2–3.5 with model ``p``.

    Gains are recomputed from ``command.q2d`` at each call by pole placement at ``-pole``; with
    ``tracking`` the trajectory term ``L_d`` (3.33) is used (it vanishes for set-points).
    The validity of the request is checked once here for the initial command if it is concrete;
    inside traced code the caller is responsible (see :func:`check_request`).
    """

    def controller(t, state, command: Command):
        gains = pole_placement(p, command.q2d, pole)
        L_d = desired_momentum(p, command.q2d, command.dq2d) if tracking else 0.0
        return torque(p, gains, state, L_d)

    return controller


def charpoly(p: b2d.Params, q2d, gains: Gains) -> jax.Array:
    """Monic closed-loop characteristic polynomial (3.13)/a: coefficients of s^4 … s^0."""
    t = config_terms(p, q2d)
    gK = p.g * t.K
    return jnp.stack([jnp.ones_like(t.a), gK * gains.kdd / t.a,
                      (gK * gains.kd + t.beta + t.gamma1 * gains.ks) / t.a,
                      gK * gains.kp / t.a, t.gamma2 * gains.ks / t.a])


def balancer2d_field(p, q2d) -> Callable:
    """Closed loop of the plain 2D balancer under (3.12), ``f(x, (kv, kx, kp, ks))``."""
    q2d = jnp.asarray(q2d, float)
    q1d = b2d.balanced_q1(p, q2d)

    def f(x, k):
        st = b2d.State(q=x[:2], dq=x[2:])
        g = Gains(q1d=q1d, q2d=q2d, kdd=0.0, kd=0.0, kp=k[2], ks=k[3], kv=k[0], kx=k[1])
        d = b2d.dynamics(p, st, torque(p, g, st))
        return jnp.concatenate([d.q, d.dq])

    return f


def balancer2d_charpoly(p, q2d) -> analysis.AffineCharpoly:
    """Affine charpoly of the plain 2D balancer under (3.12) at its balance for ``q2d``
    (gain order :data:`jaxbal.analysis.BALANCER_GAINS`), split by
    :func:`jaxbal.analysis.affine_charpoly`; the numerical counterpart of (3.13)–(3.14)."""
    q2d = jnp.asarray(q2d, float)
    x_eq = jnp.stack([b2d.balanced_q1(p, q2d), q2d, 0.0 * q2d, 0.0 * q2d])
    return analysis.affine_charpoly(balancer2d_field(p, q2d), x_eq,
                                   len(analysis.BALANCER_GAINS))
