"""Balance controller of the curved-foot 2D balancer, (3.42) (thesis §3.8).

The law is (3.12) with ``L``, ``X`` and ``dX`` replaced by their counterparts about the contact
point (because the contact moves, (3.5)–(3.6) no longer hold and (3.11) ≠ (3.12))::

    tau = -kv dX_c - kx X_c + kp L_c + ks (q2d - q2) + tau_g,     tau_g = c5 g cos(q1 + q2)

with ``L_c`` the angular momentum about the contact point (3.43)/(3.49), ``X_c`` the horizontal
CoM position relative to it and ``dX_c`` its rate (which jumps where the foot's radius of
curvature does). Gains are found by linearising the closed loop about the balance for ``q2d``
(:func:`jaxbal.analysis.affine_charpoly`) and matching its characteristic polynomial to the one
with the requested roots, ``(lam + p)^4`` for four poles at ``-p`` (§3.4). With a point foot this
is exactly the plain balancer's (3.12) and (3.30)–(3.32).

Which angular momentum: ``momentum="moving"`` (the default) is (3.49) as written, with the links'
velocities taken relative to the moving contact point (3.46)–(3.47); ``momentum="fixed"`` is
the angular momentum about the fixed ground point under the contact (absolute velocities), i.e.
(3.49) without its ``ds/dt`` terms. They coincide while pivoting on a sharp point, so the
upright gains of the cam foot are the same for both, but not while rolling. It is a static
choice (a Python string), not a leaf.

Set-points only: the trajectory term ``L_d`` of (3.33) is not part of §3.8 and is not used here.
"""

from __future__ import annotations

from typing import Callable, NamedTuple, Sequence

import jax
import jax.numpy as jnp

from jaxbal import analysis
from jaxbal.commands import Command
from jaxbal.config import is_concrete
from jaxbal.integrate import Trajectory, horizon_steps, rollout
from jaxbal.robots import balancer2d as b2d
from jaxbal.robots import curved_foot as cf

__all__ = ["Gains", "features", "torque", "closed_loop_field", "charpoly_terms", "place_poles",
           "pole_placement", "controller", "CurvedFootRun", "simulate"]

GAIN_NAMES = analysis.BALANCER_GAINS


class Gains(NamedTuple):
    """Gains of (3.42) for the balance at (q1d, q2d)."""

    q1d: jax.Array
    q2d: jax.Array
    kv: jax.Array
    kx: jax.Array
    kp: jax.Array
    ks: jax.Array



MOMENTA = ("moving", "fixed")


def _check_momentum(momentum: str) -> None:
    if momentum not in MOMENTA:
        raise ValueError(f"momentum must be one of {MOMENTA}, got {momentum!r}")


def features(p: cf.Params, state: cf.State, q2d, t: cf.Terms | None = None,
             momentum: str = "moving") -> jax.Array:
    """The terms multiplying (kv, kx, kp, ks) in (3.42): ``(-dX_c, -X_c, L_c, q2d - q2)``."""
    _check_momentum(momentum)
    t = cf.terms(p, state.q, state.dq) if t is None else t
    L = t.Lc if momentum == "moving" else t.Lc_fixed
    return jnp.stack([-t.dXc, -t.Xc, L, q2d - state.q[..., 1]], -1)


def _tau_g(p: cf.Params, q):
    k = b2d.coefficients(p.body)
    return k.c5 * p.body.g * jnp.cos(q[..., 0] + q[..., 1])


def torque(p: cf.Params, gains: Gains, state: cf.State, q2d=None,
           t: cf.Terms | None = None, momentum: str = "moving") -> jax.Array:
    """Control law (3.42) with model ``p``; ``q2d`` defaults to the gains' set-point."""
    q2d = gains.q2d if q2d is None else q2d
    k = jnp.stack([gains.kv, gains.kx, gains.kp, gains.ks], -1)
    return jnp.sum(k * features(p, state, q2d, t, momentum), -1) + _tau_g(p, state.q)


def closed_loop_field(p: cf.Params, q2d, momentum: str = "moving") -> Callable:
    """``f(x, (kv, kx, kp, ks))``: the curved-foot robot under (3.42), on flat states."""
    q2d = jnp.asarray(q2d, float)

    def f(x, k):
        st = cf.State(q=x[:2], dq=x[2:])
        t = cf.terms(p, st.q, st.dq)
        tau = jnp.dot(k, features(p, st, q2d, t, momentum)) + _tau_g(p, st.q)
        d = cf.dynamics_from_terms(t, st.dq, tau)
        return jnp.concatenate([d.q, d.dq])

    return f


def charpoly_terms(p: cf.Params, q2d, momentum: str = "moving") -> analysis.AffineCharpoly:
    """Closed-loop characteristic polynomial at the balance for ``q2d``, affine in the gains.

    For concrete inputs the balance is validated with :func:`jaxbal.robots.curved_foot.
    check_balance` (bad foot, no balance, balance outside the foot raise ``ValueError``).
    """
    concrete = is_concrete(p, q2d)
    q2d = jnp.asarray(q2d, float)
    q1d = cf.check_balance(p, q2d) if concrete else cf.balanced_q1(p, q2d)
    x_eq = jnp.stack([q1d, q2d, 0.0 * q2d, 0.0 * q2d])
    return analysis.affine_charpoly(closed_loop_field(p, q2d, momentum), x_eq, len(GAIN_NAMES),
                                    check=concrete)


def place_poles(p: cf.Params, q2d, poles: Sequence, momentum: str = "moving") -> Gains:
    """Gains of (3.42) giving the linearised closed loop at ``q2d`` the roots ``poles``.

    Traceable in ``q2d`` and in the parameters (foot included), so it can be vmapped over a
    batch of feet.
    """
    ac = charpoly_terms(p, q2d, momentum)
    k = analysis.place_poles(ac, poles, GAIN_NAMES)
    return Gains(q1d=ac.x_eq[0], q2d=ac.x_eq[1], kv=k[0], kx=k[1], kp=k[2], ks=k[3])


def pole_placement(p: cf.Params, q2d, pole, momentum: str = "moving") -> Gains:
    """All four closed-loop poles at ``-pole``: the charpoly matched to ``(lam + pole)^4``.

    A pole that is not positive raises ``ValueError`` when concrete and gives NaN gains when
    traced (a rollout using them is then flagged as diverged)."""
    if is_concrete(pole) and not float(pole) > 0:
        raise ValueError(f"pole p = {float(pole)!r} must be positive: the gains place every "
                         f"closed-loop pole at -p (Routh-Hurwitz)")
    pole = jnp.asarray(pole, float)
    pole = jnp.where(pole > 0, pole, jnp.nan)   # traced: NaN gains, a diverged rollout
    return place_poles(p, q2d, -pole * jnp.ones(4), momentum)


def controller(p: cf.Params, gains: Gains, momentum: str = "moving") -> Callable:
    """``(t, state, command) -> tau``: (3.42) with fixed gains; the spring uses ``command.q2d``.

    The gains are those of the final set-point (compute them with :func:`pole_placement`), as in
    the step commands of §3.8.
    """

    def ctrl(t, state, command: Command):
        return torque(p, gains, state, command.q2d, momentum=momentum)

    return ctrl


class CurvedFootRun(NamedTuple):
    """A closed-loop run of a curved-foot balancer.

    Attributes:
        traj: the trajectory (check ``traj.diverged``).
        tau: knee torque at the saved samples.
        sdot: velocity of the contact point along the ground, ``-rho_c dq1`` (Figs 3.21, 3.23).
        rho: radius of curvature of the foot at the contact.
        off_foot: ``True`` if the contact left the foot at any saved sample (the model is then
            meaningless from there on, like a divergence).
    """

    traj: Trajectory
    tau: jax.Array
    sdot: jax.Array
    rho: jax.Array
    off_foot: jax.Array


def simulate(p: cf.Params, x0: cf.State, gains: Gains, *, q2d=None, model: cf.Params | None = None,
             t_final: float = 3.0, dt: float = 1e-3, save_every: int = 1,
             bound: float = 1e3, momentum: str = "moving") -> CurvedFootRun:
    """Closed loop (3.42) on the rolling robot ``p`` from ``x0`` towards the set-point ``q2d``
    (default: the gains' own), RK4 with step ``dt``. Traceable; jit it at the top."""
    model = p if model is None else model
    q2d = gains.q2d if q2d is None else jnp.asarray(q2d, float)
    same = model is p

    def f(t, y, args):
        tp = cf.terms(p, y.q, y.dq)
        tm = tp if same else cf.terms(model, y.q, y.dq)
        return cf.dynamics_from_terms(tp, y.dq, torque(model, gains, y, q2d, tm, momentum))

    n = horizon_steps(t_final, dt)
    traj = rollout(f, x0, dt=dt, n_steps=n, save_every=save_every, bound=bound)
    q, dq = traj.ys.q, traj.ys.dq
    tt = cf.terms(model, q, dq)
    tau = torque(model, gains, traj.ys, q2d, tt, momentum)
    ct = tt.contact if same else cf.contact(p.foot, q[..., 0])
    return CurvedFootRun(traj=traj, tau=tau, sdot=-ct.rho * dq[..., 0], rho=ct.rho,
                         off_foot=~jnp.all(ct.on_foot))
