"""Ready-made closed-loop simulations: the 2D balancer with the momentum controller, and the
3D balancer under any controller and command.

:func:`simulate_balancer2d` is the function the experiments, the sweep and the benchmark call;
:func:`simulate_balancer3d` is the one the ch. 5 experiments, the swivel-gain searches and the
benchmark call. Both are traceable in the initial state, the gains and the model parameters,
so that they can be ``jit``-ed, ``vmap``-ped over a batch and differentiated.
:func:`simulate_balancer3d_batch` is :func:`simulate_balancer3d` for a batch of starts, with
the batch carried as the last axis of every array (:func:`jaxbal.integrate.rollout`'s
``lanes``) instead of ``vmap``: the same runs to rounding, faster on the CPU.
"""

from __future__ import annotations

from typing import Callable, NamedTuple

import jax
import jax.numpy as jnp

from jaxbal.commands import constant
from jaxbal.control import closed_loop
from jaxbal.control.momentum import momentum_controller
from jaxbal.integrate import Trajectory, horizon_steps, rollout
from jaxbal.robots import balancer2d as b2d
from jaxbal.robots import balancer3d as b3

__all__ = ["BalancerRun", "simulate_balancer2d", "balanced_state", "Balancer3DRun",
           "simulate_balancer3d", "simulate_balancer3d_batch"]


class BalancerRun(NamedTuple):
    """A closed-loop run: the trajectory, the torque and command along it."""

    traj: Trajectory
    tau: jax.Array
    q2d: jax.Array


def balanced_state(p: b2d.Params, q2) -> b2d.State:
    """The robot at rest in the (unstable) balanced configuration for knee angle ``q2``."""
    q2 = jnp.asarray(q2, dtype=jnp.result_type(float))
    return b2d.State(q=jnp.stack([b2d.balanced_q1(p, q2), q2], -1), dq=jnp.zeros(q2.shape + (2,)))


def simulate_balancer2d(
    plant: b2d.Params,
    x0: b2d.State,
    *,
    pole,
    command: Callable | float = 0.0,
    model: b2d.Params | None = None,
    t_final: float = 3.0,
    dt: float = 1e-3,
    save_every: int = 1,
    tracking: bool = True,
    checkpoint: bool = False,
    bound: float = 1e3,
    tau_max=None,
) -> BalancerRun:
    """Continuous closed loop: the momentum controller (model ``model``) on plant ``plant``.

    Args:
        plant: parameters of the simulated robot.
        x0: initial state.
        pole: closed-loop pole location ``-pole`` (gains (3.30)–(3.32)).
        command: a command function ``t -> Command`` or a constant ``q2d`` set-point.
        model: the controller's model (defaults to the plant: perfect modelling, §3.6.1).
        t_final, dt: horizon and RK4 step; ``round(t_final / dt)`` steps, all simulated (the
            last saved sample is the final state even when ``save_every`` does not divide them).
        bound: |state| above this (rad, rad/s) counts as divergence (a fallen robot spins up).
        tau_max: if given, the torque is saturated at +-tau_max (an actuator limit).
    """
    model = plant if model is None else model
    cmd = command if callable(command) else constant(command)
    ctrl = momentum_controller(model, pole, tracking=tracking)
    if tau_max is not None:
        raw = ctrl

        def ctrl(t, y, c):
            return jnp.clip(raw(t, y, c), -tau_max, tau_max)

    f = closed_loop(lambda y, u: b2d.dynamics(plant, y, u), ctrl, cmd)
    n = horizon_steps(t_final, dt)
    traj = rollout(f, x0, dt=dt, n_steps=n, save_every=save_every, checkpoint=checkpoint,
                   bound=bound)
    cmds = jax.vmap(cmd)(traj.ts)
    tau = jax.vmap(ctrl)(traj.ts, traj.ys, cmds)
    return BalancerRun(traj=traj, tau=tau, q2d=cmds.q2d)


class Balancer3DRun(NamedTuple):
    """A closed-loop run of the 3D balancer: the saved samples, the torques
    ``(tau4 + tau6, tau5)`` and the robot plane (:func:`jaxbal.robots.balancer3d.plane`) along
    them, the commanded plane angle ``theta_d``, and the divergence flag and time of
    :func:`jaxbal.integrate.rollout`."""

    ts: jax.Array
    y: jax.Array
    dy: jax.Array
    tau: jax.Array
    plane: b3.Plane
    theta_d: jax.Array
    diverged: jax.Array
    t_diverged: jax.Array


def simulate_balancer3d(p: b3.Params, controller: Callable, command: Callable, y0, *,
                        dt: float, T: float, save_every: int = 1) -> Balancer3DRun:
    """The 3D balancer (5.24) from rest at ``y0`` under ``controller(t, state, command(t))``
    (e.g. :func:`jaxbal.control.bend_swivel.bend_swivel_controller`), for ``T`` s in RK4 steps of
    ``dt`` (the controller evaluated at every stage), every ``save_every``-th step saved."""
    return _run3d(p, controller, command, y0, dt=dt, T=T, save_every=save_every, lanes=False)


def _run3d(p, controller, command, y0, *, dt, T, save_every, lanes) -> Balancer3DRun:
    """The closed-loop rollout from rest at ``y0`` and the recorded torques, robot plane and
    plane command; with ``lanes`` every array keeps the batch as its last axis."""
    f = closed_loop(lambda s, u: b3.dynamics(p, s, u), controller, command)
    n = horizon_steps(T, dt, t_name="T")
    tr = rollout(f, b3.State(y0, jnp.zeros_like(y0)), dt=dt, n_steps=n, save_every=save_every,
                 lanes=lanes)
    tau = jax.vmap(lambda t, q, dq: controller(t, b3.State(q, dq), command(t)))(tr.ts, tr.ys.q,
                                                                               tr.ys.dq)
    pl = jax.vmap(lambda q: b3.plane(p, q))(tr.ys.q)
    theta_d = jax.vmap(command)(tr.ts).theta_d
    return Balancer3DRun(tr.ts, tr.ys.q, tr.ys.dq, tau, pl, theta_d, tr.diverged,
                         tr.t_diverged)


def simulate_balancer3d_batch(p: b3.Params, controller: Callable, command: Callable, y0s, *,
                              dt: float, T: float, save_every: int = 1) -> Balancer3DRun:
    """:func:`simulate_balancer3d` from each row of ``y0s`` (shape ``(B, 5)``): the
    :class:`Balancer3DRun` of ``jax.vmap`` over the rows (every field with a leading batch axis),
    equal to it to rounding.

    The batch is simulated as one structure-of-arrays state: every array has the batch as its
    last axis (``q`` is ``(5, B)``; :func:`jaxbal.integrate.rollout` with ``lanes``), so each
    coordinate of the batch is one contiguous row and XLA's CPU kernels run on whole rows; the
    divergence flag and time are per run. ``controller(t, state, command(t))`` and ``command``
    must therefore act on each lane alone, elementwise: :func:`jaxbal.robots.balancer3d.dynamics`
    and the bend–swivel controller (:func:`jaxbal.control.bend_swivel.bend_swivel_controller`)
    do, and a per-run parameter inside them is an array of shape ``(B,)``.

    Raises:
        ValueError: ``y0s`` is not a ``(B, 5)`` array with ``B >= 1``.
    """
    y0s = jnp.asarray(y0s, dtype=jnp.result_type(float))
    if y0s.ndim != 2 or y0s.shape[1] != 5 or y0s.shape[0] < 1:
        raise ValueError(f"y0s must have shape (B, 5) with B >= 1 (one start per row), got "
                         f"{y0s.shape}")
    n_runs = y0s.shape[0]
    r = _run3d(p, controller, command, y0s.T, dt=dt, T=T, save_every=save_every, lanes=True)

    def runs_first(a):
        # (time, ..., lane) -> (lane, time, ...); a command without per-run parameters gives
        # one value per time, the same for every run
        a = jnp.asarray(a)
        if a.ndim == 1:
            a = a[:, None]
        a = jnp.broadcast_to(a, a.shape[:-1] + (n_runs,))
        return jnp.moveaxis(a, -1, 0)

    ts = jnp.broadcast_to(r.ts, (n_runs,) + r.ts.shape)
    q, dq, tau, theta_d = (runs_first(a) for a in (r.y, r.dy, r.tau, r.theta_d))
    return Balancer3DRun(ts, q, dq, tau, jax.tree_util.tree_map(runs_first, r.plane), theta_d,
                         r.diverged, r.t_diverged)
