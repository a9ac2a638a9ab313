r"""Three balance controllers from the literature, compared with the momentum controller in §3.7.

All share the interface of :mod:`jaxbal.control`: a factory captures the model and gains and
returns ``controller(t, state, command) -> tau``. The command's ``q2d`` sets the balanced
configuration ``(q1d, q2d)`` to regulate to (``q1d`` from (3.10)); the figures of §3.7 use the
upright, ``q2d = 0``.

Spong's LQR (Spong 1995)
    The model (3.1)–(3.2) is linearised at the balanced configuration for ``q2_lin`` (default
    the upright), ``x = (q1, q2, q1', q2') - x_eq``, ``x' = A x + B (tau - tau_eq)``, and
    ``tau = tau_eq - K x`` with ``K = R^-1 B^T P`` and ``P`` the stabilising solution of the
    continuous algebraic Riccati equation ``A^T P + P A - P B R^-1 B^T P + Q = 0``; the thesis
    uses ``Q = I``, ``R = 100``. :func:`care` solves it in JAX: the matrix-sign-function
    iteration on the Hamiltonian ``H = [[A, -B R^-1 B^T], [-Q, -A^T]]`` (its stable invariant
    subspace is spanned by ``[I; P]``, and ``(sign(H) + I) [I; P] = 0``), followed by
    Newton–Kleinman refinement steps (a Lyapunov solve each). Everything is traceable.

Berkemeier & Fearing's linear feedback (Berkemeier & Fearing 1999)
    The same linearisation, with ``K`` from Ackermann's formula
    ``K = e_4^T C^-1 phi(A)``, ``C = [B, AB, A^2 B, A^3 B]``, ``phi(s) = (s + 5)^4``, so that all
    four closed-loop poles are at -5; Ackermann's formula needs no distinct poles.

Grizzle, Moog & Chevallereau's nonlinear controller (IEEE TAC 50(5), 2005), for the acrobot
    *Derivation.* The inertia matrix of (3.1)–(3.2) depends on ``q2`` only, so the unactuated
    ``q1`` is a cyclic variable of the kinetic energy T. Its conjugate momentum is the angular
    momentum about the ground joint (3.4),
    ``sigma = dT/dq1' = m11(q2) q1' + m12(q2) q2'``, and Lagrange's equation for q1 gives
    ``sigma' = -dV/dq1 = -c g X`` (3.5), which contains no torque. With
    ``gamma(q2) = int_0^q2 m12(s)/m11(s) ds`` the variable ``theta = q1 + gamma(q2)`` obeys
    ``theta' = sigma / m11(q2)``. (For ``m11 = a + b cos s``, ``a = c1 + c2``, ``b = 2 c3``,
    ``m12 = (m11 + c2 - c1)/2`` and ``gamma(q2) = q2/2 + (c2 - c1)/sqrt(a^2 - b^2)
    atan(sqrt((a - b)/(a + b)) tan(q2/2))`` for ``|q2| < pi``.) The output is built on the
    momentum and this one other state:

        y = sigma + kappa (theta - theta_d),        theta_d = q1d + gamma(q2d),  kappa > 0.

    Differentiating along the dynamics,

        y'   = -c g X + kappa sigma / m11                                             (no tau)
        y''  = -c g X' - kappa c g X / m11 - kappa sigma m11'(q2) q2' / m11^2          (no tau)
        y''' = alpha(q, q') + beta(q, q') tau,

    since ``q''`` (and so ``X''``) is affine in tau: the *third* derivative of the momentum is
    the first to contain the torque. The feedback

        tau = (v - alpha) / beta,     v = -3 p y'' - 3 p^2 y' - p^3 y

    gives the linear error dynamics ``(d/dt + p)^3 y = 0``: three eigenvalues at ``-p``, and
    ``y(t) = exp(-p t) (y0 + (y0' + p y0) t + (y0'' + 2 p y0' + p^2 y0) t^2 / 2)`` exactly. On
    ``y = 0`` the remaining (zero) dynamics are ``theta' = -(kappa / m11(q2)) (theta - theta_d)``;
    ``kappa = p m11(q2d)`` puts their linearised eigenvalue at ``-p`` as well, so all four
    eigenvalues of the linearised closed loop are at ``-p`` (``p = 7`` for the comparison with
    the momentum controller, §3.7). When ``theta = theta_d`` and ``y = y' = y'' = 0``:
    ``sigma = 0``, ``X = 0`` and ``X' = 0``: the robot rests balanced at ``(q1d, q2d)``.
    ``beta`` is proportional near the target to K of (3.14), so the law exists wherever the
    momentum controller's does (and demands large torques far from the target, §3.7).
    alpha and beta are computed with ``jax.jvp`` of ``y''`` along the model's vector field.

References: M. W. Spong, The swing up control problem for the acrobot, IEEE Control Systems
15(1), 1995; M. D. Berkemeier and R. S. Fearing, Tracking fast inverted trajectories of the
underactuated acrobot, IEEE T-RA 15(4), 1999; J. W. Grizzle, C. H. Moog and C. Chevallereau,
Nonlinear control of mechanical systems with an unactuated cyclic variable, IEEE TAC 50(5), 2005.
"""

from __future__ import annotations

from typing import Callable, NamedTuple

import jax
import jax.numpy as jnp
from jax import lax

from jaxbal.analysis import ackermann, charpoly_coeffs
from jaxbal.commands import Command
from jaxbal.robots import balancer2d as b2d

__all__ = [
    "Linearisation",
    "linearise",
    "care",
    "lqr_gain",
    "ackermann",
    "charpoly_coeffs",
    "state_feedback_controller",
    "lqr_controller",
    "bf_controller",
    "gamma",
    "grizzle_outputs",
    "grizzle_controller",
    "linear_gain",
    "bias_rest_offset",
    "CONTROLLERS",
]


class Linearisation(NamedTuple):
    """``x' = A (x - x_eq) + B (tau - tau_eq)`` at a balanced configuration."""

    A: jax.Array
    B: jax.Array
    x_eq: jax.Array
    tau_eq: jax.Array


def _flat_dynamics(p: b2d.Params, x, tau):
    d = b2d.dynamics(p, b2d.State(q=x[:2], dq=x[2:]), tau)
    return jnp.concatenate([d.q, d.dq])


def _equilibrium(p: b2d.Params, q2d):
    q2d = jnp.asarray(q2d, dtype=jnp.result_type(float))
    q1d = b2d.balanced_q1(p, q2d)
    k = b2d.coefficients(p)
    x_eq = jnp.stack([q1d, q2d, jnp.zeros_like(q2d), jnp.zeros_like(q2d)])
    return x_eq, k.c5 * p.g * jnp.cos(q1d + q2d)


def linearise(p: b2d.Params, q2d=0.0) -> Linearisation:
    """A, B of (3.1)–(3.2) at the balanced configuration for ``q2d`` (upright by default)."""
    x_eq, tau_eq = _equilibrium(p, q2d)
    A = jax.jacfwd(lambda x: _flat_dynamics(p, x, tau_eq))(x_eq)
    B = jax.jacfwd(lambda u: _flat_dynamics(p, x_eq, u))(tau_eq)[:, None]
    return Linearisation(A=A, B=B, x_eq=x_eq, tau_eq=tau_eq)


def care(A, B, Q, R, sign_iters: int = 60, newton_iters: int = 3):
    """Stabilising solution P of ``A^T P + P A - P B R^-1 B^T P + Q = 0`` (traceable).

    Matrix sign function of the Hamiltonian (Newton iteration with determinant scaling), then
    ``newton_iters`` Newton–Kleinman steps: with ``K = R^-1 B^T P`` solve the Lyapunov equation
    ``(A - B K)^T P + P (A - B K) + Q + K^T R K = 0`` (as a Kronecker-product linear system).
    """
    A, B, Q, R = (jnp.atleast_2d(jnp.asarray(m, dtype=jnp.result_type(float)))
                  for m in (A, B, Q, R))
    n = A.shape[0]
    Rinv = jnp.linalg.inv(R)
    G = B @ Rinv @ B.T
    H = jnp.block([[A, -G], [-Q, -A.T]])

    def sign_step(_, Z):
        c = jnp.abs(jnp.linalg.det(Z)) ** (-1.0 / (2 * n))
        return 0.5 * (c * Z + jnp.linalg.inv(Z) / c)

    W = lax.fori_loop(0, sign_iters, sign_step, H)
    eye = jnp.eye(n)
    lhs = jnp.concatenate([W[:n, n:], W[n:, n:] + eye], axis=0)
    rhs = -jnp.concatenate([W[:n, :n] + eye, W[n:, :n]], axis=0)
    P = jnp.linalg.solve(lhs.T @ lhs, lhs.T @ rhs)
    P = 0.5 * (P + P.T)

    def newton(_, P):
        K = Rinv @ B.T @ P
        Ac = A - B @ K
        L = jnp.kron(Ac.T, eye) + jnp.kron(eye, Ac.T)
        rhs = -(Q + K.T @ R @ K)
        P = jnp.linalg.solve(L, rhs.reshape(-1)).reshape(n, n)
        return 0.5 * (P + P.T)

    return lax.fori_loop(0, newton_iters, newton, P)


def lqr_gain(A, B, Q, R):
    """``K = R^-1 B^T P`` with P from :func:`care`; ``u = -K x`` minimises int x'Qx + u'Ru."""
    R = jnp.atleast_2d(jnp.asarray(R, dtype=jnp.result_type(float)))
    P = care(A, B, Q, R)
    return jnp.linalg.solve(R, B.T @ P), P


def state_feedback_controller(p: b2d.Params, K) -> Callable:
    """``tau = tau_eq(q2d) - K (x - x_eq(q2d))`` with a fixed gain row ``K`` (1 x 4)."""
    K = jnp.asarray(K).reshape(-1)

    def controller(t, state: b2d.State, command: Command):
        x_eq, tau_eq = _equilibrium(p, command.q2d)
        x = jnp.concatenate([state.q, state.dq], axis=-1)
        return tau_eq - jnp.sum(K * (x - x_eq), axis=-1)

    return controller


def lqr_controller(p: b2d.Params, Q=None, R=100.0, q2_lin=0.0) -> Callable:
    """Spong's LQR, ``Q = I``, ``R = 100`` (§3.7), linearised at ``q2_lin`` (the upright)."""
    lin = linearise(p, q2_lin)
    Q = jnp.eye(4) if Q is None else Q
    K, _ = lqr_gain(lin.A, lin.B, Q, R)
    return state_feedback_controller(p, K)


def bf_controller(p: b2d.Params, pole=5.0, q2_lin=0.0) -> Callable:
    """Berkemeier & Fearing's linear feedback, all four poles at ``-pole`` (-5, §3.7)."""
    lin = linearise(p, q2_lin)
    K = ackermann(lin.A, lin.B, -jnp.asarray(pole, dtype=jnp.result_type(float)) * jnp.ones(4))
    return state_feedback_controller(p, K)


def gamma(p: b2d.Params, q2):
    """``gamma(q2) = int_0^q2 m12/m11 ds`` in closed form (valid for |q2| < pi)."""
    k = b2d.coefficients(p)
    a, b = k.c1 + k.c2, 2 * k.c3
    r = jnp.sqrt(a**2 - b**2)
    return q2 / 2 + (k.c2 - k.c1) / r * jnp.arctan(jnp.sqrt((a - b) / (a + b)) * jnp.tan(q2 / 2))


def grizzle_outputs(p: b2d.Params, state: b2d.State, q2d, pole, zero_pole=None):
    """``(y, y', y'')`` of the Grizzle–Moog–Chevallereau output (module docstring).

    ``kappa = zero_pole m11(q2d)`` puts the zero dynamics' linearised eigenvalue at
    ``-zero_pole`` (default ``pole``).
    """
    k = b2d.coefficients(p)
    q, dq = state.q, state.dq
    q2d = jnp.asarray(q2d, dtype=jnp.result_type(float))
    q1d = b2d.balanced_q1(p, q2d)
    theta_d = q1d + gamma(p, q2d)
    zp = pole if zero_pole is None else zero_pole
    kappa = zp * (k.c1 + k.c2 + 2 * k.c3 * jnp.cos(q2d))
    m11 = k.c1 + k.c2 + 2 * k.c3 * jnp.cos(q[..., 1])
    m11p = -2 * k.c3 * jnp.sin(q[..., 1])
    sigma = b2d.angular_momentum(p, q, dq)
    X = b2d.com_offset(p, q)
    dX = b2d.com_velocity(p, q, dq)
    cg = k.c * p.g
    y = sigma + kappa * (q[..., 0] + gamma(p, q[..., 1]) - theta_d)
    y1 = -cg * X + kappa * sigma / m11
    y2 = -cg * dX - kappa * cg * X / m11 - kappa * sigma * m11p * dq[..., 1] / m11**2
    return y, y1, y2


def grizzle_controller(p: b2d.Params, pole=7.0, zero_pole=None) -> Callable:
    """The Grizzle–Moog–Chevallereau controller: ``(d/dt + pole)^3 y = 0`` (module docstring);
    ``zero_pole`` places the zero dynamics' eigenvalue (default ``pole``: all four at ``-pole``)."""

    def controller(t, state: b2d.State, command: Command):
        def y2(q, dq):
            return grizzle_outputs(p, b2d.State(q, dq), command.q2d, pole, zero_pole)[2]

        acc0 = b2d.dynamics(p, state, 0.0).dq
        acc1 = b2d.dynamics(p, state, 1.0).dq - acc0
        y, y1, y2v = grizzle_outputs(p, state, command.q2d, pole, zero_pole)
        _, alpha = jax.jvp(y2, (state.q, state.dq), (state.dq, acc0))
        _, beta = jax.jvp(y2, (state.q, state.dq), (jnp.zeros_like(state.q), acc1))
        v = -3 * pole * y2v - 3 * pole**2 * y1 - pole**3 * y
        return (v - alpha) / beta

    return controller


def linear_gain(p: b2d.Params, controller: Callable, q2d=0.0) -> jax.Array:
    """The gain row ``K = -d tau / d x`` of ``controller`` at the balanced configuration for
    ``q2d`` (velocities zero), ``x = (q1, q2, q1', q2')``: its linearisation ``tau = tau_eq - K x``."""
    x_eq, _ = _equilibrium(p, q2d)
    cmd = Command(jnp.asarray(q2d, dtype=x_eq.dtype), jnp.zeros((), x_eq.dtype))

    def tau(x):
        return controller(0.0, b2d.State(q=x[:2], dq=x[2:]), cmd)

    return -jax.jacfwd(tau)(x_eq)


def bias_rest_offset(p: b2d.Params, K, bias, q2d=0.0) -> jax.Array:
    """First-order rest state ``x* - x_eq`` of the linear law ``tau = tau_eq - K x`` when the
    passive joint's reading is ``q1 + bias``.

    At rest the true plant needs ``A x* + B u* = 0`` with ``u* = -K (x* + bias e1)``, so
    ``(A - B K) x* = B K_1 bias``. Equivalently (matrix determinant lemma, with ``A v = -B u_v``
    for the direction ``v = (dq1d/dq2, 1, 0, 0)`` of the balanced configurations and ``u_v`` the
    change of their gravity torque along it): ``x* = s v`` with
    ``s = -K_1 bias det(-A) / (u_v prod(-lambda_i))``, the lambda_i the closed-loop poles: the
    offset is the q1 gain divided by the product of the poles, so two laws with the same
    closed-loop poles have the same offset to first order (single-input pole placement has one
    solution).
    """
    lin = linearise(p, q2d)
    K = jnp.asarray(K).reshape(1, -1)
    rhs = lin.B[:, 0] * K[0, 0] * bias
    return jnp.linalg.solve(lin.A - lin.B @ K, rhs)


def _momentum(p, pole=7.0):
    from jaxbal.control.momentum import momentum_controller

    return momentum_controller(p, pole)


#: The four controllers of §3.7 with the thesis's gains: name -> factory(model) -> controller.
CONTROLLERS = {
    "momentum": lambda p: _momentum(p, 7.0),
    "lqr": lambda p: lqr_controller(p, R=100.0),
    "berkemeier_fearing": lambda p: bf_controller(p, 5.0),
    "grizzle": lambda p: grizzle_controller(p, 7.0),
}
