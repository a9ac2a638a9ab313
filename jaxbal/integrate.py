"""Fixed-step integration engine: classical RK4 over pytrees, rollouts with ``lax.scan``.

Everything here is a pure, traceable function: wrap the *caller* in ``jax.jit`` (once, at the
top), ``jax.vmap`` it over a batch, differentiate it with ``jax.grad`` (reverse mode, optionally
with ``jax.checkpoint``) or ``jax.jacfwd`` (forward mode, best for a handful of parameters).

Two entry points:

* :func:`rollout` integrates ``dy/dt = f(t, y, args)`` with ``n_steps`` RK4 steps of size ``dt``
  and keeps every ``save_every``-th state, and the final one.
* :func:`sampled_rollout` runs a sampled-data loop: a discrete controller is evaluated once per
  ``period`` (e.g. 1 kHz); its output is held constant (zero-order hold) while the plant takes
  ``n_substeps`` RK4 steps of size ``period / n_substeps`` (or steps of another method,
  ``substep=``, with a per-substep accumulator, ``accumulate=``: the hardware chain's ETDRK4
  and actuator statistics, :mod:`jaxbal.hardware`).
* :func:`rollout_steps` takes RK4 steps of the given sizes (a graded grid: the impact of
  :mod:`jaxbal.restitution`).

A horizon that is not a multiple of ``save_every`` is simulated in full: the last saved sample
is the final state, closer to the one before it than ``save_every`` steps (``ts`` says when).
:func:`horizon_steps` turns a horizon and a step into a step count, refusing (with the fields
named) a step that is zero, non-finite or longer than the horizon.

Both return a :class:`Trajectory` whose ``diverged`` flag is set when any state component became
non-finite (or exceeded ``bound`` in magnitude) at any step; under ``vmap`` the flag is per
trajectory. States are *not* clipped or frozen after divergence: NaNs propagate, and the flag and
``t_diverged`` say where they began, so that nothing is plotted or optimised on NaNs silently.
"""

from __future__ import annotations

import math
from typing import Any, Callable, NamedTuple

import jax
import jax.numpy as jnp
from jax import lax

__all__ = ["Trajectory", "rk4_step", "rollout", "rollout_steps", "sampled_rollout",
           "tree_isfinite", "horizon_steps"]

PyTree = Any


class Trajectory(NamedTuple):
    """Result of a rollout.

    Attributes:
        ts: times of the saved samples, shape ``(N + 1,)`` (``t0`` and the end included).
        ys: saved states, a pytree whose leaves have a leading axis of length ``N + 1``.
        us: for :func:`sampled_rollout`, the held control computed at each saved instant
            (``None`` for :func:`rollout`).
        diverged: ``True`` if the state became non-finite (or left ``bound``) at any step.
        t_diverged: time of the first step at which that happened (``inf`` if never).
        cs: for :func:`sampled_rollout` with ``save_controller=True``, the controller state at
            each saved instant (before the controller runs there); otherwise ``None``.
        c_final: for :func:`sampled_rollout`, the controller state at the end.
        acc: for :func:`sampled_rollout` with ``accumulate``, the accumulator at the end.
    """

    ts: jax.Array
    ys: PyTree
    us: PyTree
    diverged: jax.Array
    t_diverged: jax.Array
    cs: PyTree = None
    c_final: PyTree = None
    acc: PyTree = None

    @property
    def y_final(self) -> PyTree:
        """The state at the end of the rollout."""
        return jax.tree_util.tree_map(lambda a: a[-1], self.ys)


def tree_isfinite(tree: PyTree, bound: float = float("inf"), lanes: bool = False) -> jax.Array:
    """``True`` if every leaf of ``tree`` is finite and no larger than ``bound`` in magnitude.

    One reduction over all leaves (``max |leaf|``, which is NaN if any entry is NaN): this runs
    at every step of every rollout, where a reduction per leaf and per test would cost more
    than the step's arithmetic on small states. With ``lanes``, the last axis of every leaf
    indexes independent states (:func:`rollout`), and the result has one flag per lane.
    """
    leaves = [jnp.asarray(leaf) for leaf in jax.tree_util.tree_leaves(tree)]
    if lanes:
        if not leaves or any(leaf.ndim == 0 for leaf in leaves):
            raise ValueError("lanes: every leaf of the state needs a trailing lane axis")
        leaves = [leaf.reshape(-1, leaf.shape[-1]) for leaf in leaves]
    else:
        leaves = [jnp.ravel(leaf) for leaf in leaves]
    if not leaves:
        return jnp.array(True)
    flat = leaves[0] if len(leaves) == 1 else jnp.concatenate(leaves)
    if not jnp.issubdtype(flat.dtype, jnp.inexact):
        flat = flat.astype(jnp.result_type(float))
    if lanes:
        m = jnp.max(jnp.abs(flat), axis=0)
    else:
        m = jnp.max(jnp.abs(flat)) if flat.size else jnp.zeros((), flat.dtype)
    ok = m < jnp.inf  # False for inf and for NaN
    if bound != float("inf"):
        ok = ok & (m <= bound)
    return ok


def _axpy(a, x, y):
    """``y + a * x`` leaf-wise over matching pytrees."""
    return jax.tree_util.tree_map(lambda xi, yi: yi + a * xi, x, y)


def rk4_step(f: Callable, t, y: PyTree, dt, args=None) -> PyTree:
    """One classical fourth-order Runge–Kutta step of ``dy/dt = f(t, y, args)``.

    Butcher tableau: c = (0, 1/2, 1/2, 1), b = (1/6, 1/3, 1/3, 1/6). Local error O(dt^5),
    global error O(dt^4).
    """
    k1 = f(t, y, args)
    k2 = f(t + 0.5 * dt, _axpy(0.5 * dt, k1, y), args)
    k3 = f(t + 0.5 * dt, _axpy(0.5 * dt, k2, y), args)
    k4 = f(t + dt, _axpy(dt, k3, y), args)
    return jax.tree_util.tree_map(
        lambda yi, a, b, c, d: yi + (dt / 6.0) * (a + 2.0 * b + 2.0 * c + d), y, k1, k2, k3, k4
    )


def horizon_steps(t_final, dt, *, t_name: str = "t_final", dt_name: str = "dt") -> int:
    """``round(t_final / dt)``, the number of steps of size ``dt`` covering ``t_final``.

    Raises ``ValueError`` naming the field (``t_name``/``dt_name``) when either is not a
    positive finite number, or when ``dt`` is so much longer than ``t_final`` that not one step
    fits (``t_final / dt < 0.5``).
    """
    vals = {}
    for name, x in ((t_name, t_final), (dt_name, dt)):
        try:
            v = float(x)
        except (TypeError, ValueError):
            raise ValueError(f"{name} must be a number, got {x!r}") from None
        if not (math.isfinite(v) and v > 0):
            raise ValueError(f"{name} must be a positive finite number, got {x!r}")
        vals[name] = v
    n = round(vals[t_name] / vals[dt_name])
    if n < 1:
        raise ValueError(f"{dt_name} = {dt!r} s is longer than {t_name} = {t_final!r} s: not one "
                         "step fits")
    return int(n)


def _check_counts(n_steps: int, save_every: int, what: str = "n_steps") -> tuple[int, int]:
    """Whole saved segments and the steps left over (a shorter last segment)."""
    if not isinstance(n_steps, int) or n_steps < 1:
        raise ValueError(f"{what} must be a positive integer, got {n_steps!r}")
    if not isinstance(save_every, int) or save_every < 1:
        raise ValueError(f"save_every must be a positive integer, got {save_every!r}")
    return divmod(n_steps, save_every)


def _append(ys, y):
    return jax.tree_util.tree_map(lambda a, b: jnp.concatenate([a, b[None]], axis=0), ys, y)


def _sample_times(t0, step, n_out: int, save_every: int, rem: int, first: int = 0):
    if first:
        t0 = t0 + first * step
    ts = t0 + step * save_every * jnp.arange(n_out + 1)
    if rem:
        ts = jnp.concatenate([ts, (t0 + step * (n_out * save_every + rem))[None]])
    return ts


def _stack0(first, rest):
    return jax.tree_util.tree_map(lambda a, b: jnp.concatenate([a[None], b], axis=0), first, rest)


def rollout(
    f: Callable,
    y0: PyTree,
    *,
    dt: float,
    n_steps: int,
    t0: float = 0.0,
    args: Any = None,
    save_every: int = 1,
    checkpoint: bool = False,
    bound: float = float("inf"),
    lanes: bool = False,
) -> Trajectory:
    """Integrate ``dy/dt = f(t, y, args)`` from ``y0`` with ``n_steps`` RK4 steps of size ``dt``.

    Args:
        f: vector field; ``f(t, y, args)`` returns a pytree shaped like ``y``. A time-varying
            command is simply a function of ``t`` inside ``f``.
        y0: initial state (any pytree of arrays).
        dt: step size (may be traced).
        n_steps: number of steps (static Python int).
        t0: initial time.
        args: passed through to ``f`` (a pytree of parameters you may vmap or differentiate).
        save_every: keep every k-th state; the result has ``n_steps // k + 1`` samples, one
            more (the final state) if ``k`` does not divide ``n_steps``.
        checkpoint: wrap each saved segment of ``save_every`` steps in ``jax.checkpoint`` so that
            reverse-mode differentiation stores one state per segment and recomputes the rest.
        bound: a state component larger than this in magnitude counts as divergence.
        lanes: the last axis of every leaf of ``y0`` indexes independent states of one batch
            (a structure-of-arrays batch: ``f`` must act on each lane alone, elementwise);
            ``diverged`` and ``t_diverged`` then have one entry per lane. Same results as
            ``jax.vmap`` over the lanes up to rounding, with each value of the batch stored
            contiguously, which XLA's CPU code vectorises better (docs/performance.md).

    Returns:
        A :class:`Trajectory` (``us`` is ``None``).
    """
    n_out, rem = _check_counts(n_steps, save_every)
    t0 = jnp.asarray(t0, dtype=jnp.result_type(float))
    dt = jnp.asarray(dt, dtype=t0.dtype)

    def step(carry, i):
        y, ok, t_bad = carry
        t = t0 + i * dt
        y = rk4_step(f, t, y, dt, args)
        ok_new = ok & tree_isfinite(y, bound, lanes)
        t_bad = jnp.where(ok & ~ok_new, t + dt, t_bad)
        return (y, ok_new, t_bad), None

    def segment(carry, j):
        idx = j * save_every + jnp.arange(save_every)
        carry, _ = lax.scan(step, carry, idx)
        return carry, carry[0]

    if checkpoint:
        segment = jax.checkpoint(segment)

    ok0 = tree_isfinite(y0, bound, lanes)
    carry0 = (y0, ok0, jnp.where(ok0, jnp.inf, t0))
    carry, ys = lax.scan(segment, carry0, jnp.arange(n_out))
    if rem:  # the steps after the last whole segment, then the final state saved
        carry, _ = lax.scan(step, carry, n_out * save_every + jnp.arange(rem))
        ys = _append(ys, carry[0])
    _, ok, t_bad = carry
    ts = _sample_times(t0, dt, n_out, save_every, rem)
    return Trajectory(ts=ts, ys=_stack0(y0, ys), us=None, diverged=~ok, t_diverged=t_bad)


def rollout_steps(f: Callable, y0: PyTree, hs, *, t0: float = 0.0, args: Any = None):
    """RK4 steps of the sizes ``hs`` (a 1-D array, may be traced) from ``y0`` at ``t0``.

    :func:`rollout` takes one fixed step; a graded grid (small steps where the solution changes
    fast, e.g. at first contact) needs the sizes given. Returns ``(ts, ys)``: the ``len(hs) + 1``
    times and every state (leading axis), ``y0`` first.
    """
    hs = jnp.asarray(hs)

    def step(carry, h):
        t, y = carry
        y = rk4_step(f, t, y, h, args)
        return (t + h, y), (t + h, y)

    t0 = jnp.asarray(t0, hs.dtype)
    _, (ts, ys) = lax.scan(step, (t0, y0), hs)
    return jnp.concatenate([t0[None], ts]), _stack0(y0, ys)


def sampled_rollout(
    plant: Callable,
    controller: Callable,
    x0: PyTree,
    c0: PyTree,
    *,
    period: float,
    n_substeps: int,
    n_periods: int,
    t0: float = 0.0,
    args: Any = None,
    save_every: int = 1,
    checkpoint: bool = False,
    bound: float = float("inf"),
    save_controller: bool = False,
    first_period: int = 0,
    substep: Callable | None = None,
    observe: Callable | None = None,
    accumulate: tuple | None = None,
) -> Trajectory:
    """Sampled-data closed loop: discrete controller with zero-order hold, RK4 plant substeps.

    At each sampling instant ``t_k = t0 + k * period``::

        u_k, c_{k+1} = controller(t_k, x(t_k), c_k, args)
        x(t_{k+1})   = n_substeps RK4 steps of  dx/dt = plant(t, x, u_k, args)

    The controller sees the whole plant state; a sensor model (quantisation, bias, an observer)
    belongs inside the controller function, with whatever memory it needs in ``c``.

    Args:
        plant: ``plant(t, x, u, args) -> dx/dt``.
        controller: ``controller(t, x, c, args) -> (u, c_next)``; ``c`` is the controller's own
            state (an observer, an integrator; use ``()`` if it has none).
        x0, c0: initial plant and controller states.
        period: sampling period of the controller (e.g. 1e-3 for 1 kHz).
        n_substeps: RK4 steps of the plant per period (static int).
        n_periods: number of controller periods (static int).
        save_every: keep every k-th sampling instant.
        checkpoint, bound: as in :func:`rollout`.
        save_controller: also keep the controller state at each saved instant (``cs``).
        first_period: index of the first sampling instant (static int): the loop runs the
            instants ``t0 + k * period`` for ``k = first_period ... first_period + n_periods -
            1``, with ``x0, c0`` the states at the first of them. A run split in two at instant
            ``K`` (the second part with ``first_period=K`` and the first part's final states)
            evaluates the same instants as one run.
        substep: ``substep(t, x, u, h, args) -> x`` advances the plant by one substep of size
            ``h`` from ``t`` under the held ``u`` (default: one RK4 step of ``plant``, which is
            then unused and may be ``None``).
        observe: ``observe(t, x, u, args)``, what is recorded in ``us`` at each saved instant
            (default the control ``u`` itself).
        accumulate: ``(a0, fn)``: ``a = fn(a, t, x, u, args)`` at the start of every substep, from
            ``a0``; the final value is the trajectory's ``acc`` (e.g. a running maximum).

    Returns:
        A :class:`Trajectory` with ``n_periods // save_every + 1`` samples (one more, the
        final state, if ``save_every`` does not divide ``n_periods``); ``us`` holds the
        control computed at each saved instant (the last one is evaluated at the final state and
        not applied).
    """
    n_out, rem = _check_counts(n_periods, save_every, "n_periods")
    if not isinstance(n_substeps, int) or n_substeps < 1:
        raise ValueError(f"n_substeps must be a positive integer, got {n_substeps!r}")
    if not isinstance(first_period, int) or first_period < 0:
        raise ValueError(f"first_period must be a non-negative integer, got {first_period!r}")
    t0 = jnp.asarray(t0, dtype=jnp.result_type(float))
    period = jnp.asarray(period, dtype=t0.dtype)
    h = period / n_substeps

    if substep is None:
        def substep(t, x, u, h, args):
            return rk4_step(lambda tt, xx, _: plant(tt, xx, u, args), t, x, h)
    if observe is None:
        def observe(t, x, u, args):
            return u
    acc_fn = None if accumulate is None else accumulate[1]

    def period_step(carry, k):
        x, c, ok, t_bad, a = carry
        t = t0 + k * period
        u, c = controller(t, x, c, args)
        rec = observe(t, x, u, args)

        def sub(xa, i):
            x, a = xa
            ti = t + i * h
            if acc_fn is not None:
                a = acc_fn(a, ti, x, u, args)
            return (substep(ti, x, u, h, args), a), None

        (x, a), _ = lax.scan(sub, (x, a), jnp.arange(n_substeps))
        ok_new = ok & tree_isfinite(x, bound) & tree_isfinite(u)
        t_bad = jnp.where(ok & ~ok_new, t + period, t_bad)
        return (x, c, ok_new, t_bad, a), rec

    def make_segment(length):
        def segment(carry, j):
            idx = first_period + j * save_every + jnp.arange(length)
            carry, us = lax.scan(period_step, carry, idx)
            # the saved sample is the state at the end of the segment; the control recorded with it
            # is the one computed at the segment's first instant (so it pairs with the state saved
            # at the end of the previous segment)
            out = (carry[0], jax.tree_util.tree_map(lambda a: a[0], us))
            if save_controller:
                out = out + (carry[1],)
            return carry, out

        return jax.checkpoint(segment) if checkpoint else segment

    segment = make_segment(save_every)

    ok0 = tree_isfinite(x0, bound)
    a0 = None if accumulate is None else accumulate[0]
    carry0 = (x0, c0, ok0, jnp.where(ok0, jnp.inf, t0), a0)
    carry, outs = lax.scan(segment, carry0, jnp.arange(n_out))
    if rem:  # the periods after the last whole segment, then the final state saved
        carry, tail = make_segment(rem)(carry, n_out)
        outs = _append(outs, tail)
    x_end, c_end, ok, t_bad, a_end = carry
    xs, us = outs[0], outs[1]
    cs = _stack0(c0, outs[2]) if save_controller else None
    t_end = t0 + (first_period + n_periods) * period
    u_end, _ = controller(t_end, x_end, c_end, args)
    rec_end = observe(t_end, x_end, u_end, args)
    us = jax.tree_util.tree_map(lambda a, b: jnp.concatenate([a, b[None]], axis=0), us, rec_end)
    ts = _sample_times(t0, period, n_out, save_every, rem, first_period)
    return Trajectory(ts=ts, ys=_stack0(x0, xs), us=us, diverged=~ok, t_diverged=t_bad, cs=cs,
                      c_final=c_end, acc=a_end)
