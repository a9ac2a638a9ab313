"""The whole single hop as one differentiable function (thesis ch. 4).

:func:`simulate_hop` builds the launch reference by time reversal, then runs the hopper with the
phase-switching controller of :mod:`jaxbal.control.hopping` in one ``lax.scan``
(:func:`jaxbal.integrate.sampled_rollout`: controller at ``period``, RK4 plant substeps ``h``).
:func:`hop_summary` turns the run into the numbers of ``hop.json``; all of them are traceable, so a
loss built from them can be differentiated with respect to the launch state and the reference
parameters.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from typing import NamedTuple

import jax
import jax.numpy as jnp

from jaxbal.control import hopping as hc
from jaxbal.integrate import Trajectory, sampled_rollout
from jaxbal.robots import balancer2d as b2d
from jaxbal.robots import hopper2d as hop
from jaxbal.sim import simulate_balancer2d

__all__ = ["HopRun", "Latch", "launch_reference", "simulate_hop", "continue_hop", "hop_summary",
           "HopSummary",
           "landing_capture_error", "default_settings"]

THESIS_ETA = (2.04, -1.45, -4.4, 7.5)


def launch_reference(body: b2d.Params, eta_d, *, pole=5.0, t_balance=3.0, period=1e-3,
                     cut_tol=0.05, tau_max=None, duration=None) -> hc.LaunchReference:
    """Time-reversal launch reference (§4.2.2) for the launch state ``eta_d = (q1, q2, dq1, dq2)``.

    The balancing run uses the momentum controller (3.11) with poles at ``-pole`` and, if given,
    the actuator's torque limit, so that the reversed reference is feasible for the actuator
    (time reversal maps a trajectory of the frictionless robot driven by ``tau(t)`` onto one
    driven by ``tau(T - t)``). Its torque is kept as a feedforward for the launch.

    The cut: the first sample after which the balancing run stays near upright,
    ``|q1 - pi/2| + |q2| + (|dq1| + |dq2|) * 1 s < cut_tol``; earlier samples become the reference.
    With a fixed ``duration`` (s) the reference is instead the first ``duration`` seconds of the
    balancing run: the launch then lasts the same time for every launch state, which makes the
    hop a smooth function of ``eta_d`` (the data-dependent cut moves by whole samples), and
    ``found_upright`` says whether the run was near upright there.
    """
    eta_d = jnp.asarray(eta_d, dtype=jnp.result_type(float))
    x0 = b2d.State(q=eta_d[:2], dq=-eta_d[2:])
    run = simulate_balancer2d(body, x0, pole=pole, command=0.0, t_final=t_balance, dt=period,
                              tau_max=tau_max)
    q, dq = run.traj.ys.q, run.traj.ys.dq
    d = jnp.abs(q[:, 0] - jnp.pi / 2) + jnp.abs(q[:, 1]) + jnp.sum(jnp.abs(dq), -1)
    near = d < cut_tol
    stays = jnp.flip(jnp.cumprod(jnp.flip(near).astype(jnp.int32))).astype(bool)
    if duration is None:
        found = jnp.any(stays) & ~run.traj.diverged
        k_cut = jnp.where(found, jnp.argmax(stays), q.shape[0] - 1)
    else:
        k = int(round(duration / period))
        if not 0 < k < q.shape[0]:
            raise ValueError(f"launch duration {duration} s must lie inside the balancing run "
                             f"(0, {t_balance}) s")
        k_cut = jnp.asarray(k)
        found = near[k] & ~run.traj.diverged
    return hc.LaunchReference(q=q, dq=dq, tau=run.tau, k_cut=k_cut, period=jnp.asarray(period),
                              found_upright=found)


class Latch(NamedTuple):
    """The first sampling instant at which a run's ``latch`` condition held: whether there was
    one (``found``), its time ``t`` (s, from the hop's start) and the plant state ``x`` there
    (the start state where none was found)."""

    found: jax.Array
    t: jax.Array
    x: hop.HopperState


class HopRun(NamedTuple):
    traj: Trajectory
    ref: hc.LaunchReference
    settings: hc.HopSettings
    latch: Latch | None = None


def default_settings(eta_d=THESIS_ETA, hop_length=0.5, pole_track=20.0, pole_balance=5.0,
                     pole_reference=5.0, pole_flight=7.0):
    """Reference parameters of a hop (:class:`jaxbal.control.hopping.HopSettings`).

    Poles p of the gains s (s + p)^3 (the thesis gives none for chapter 4):

    * ``pole_track`` = 20: the launch's tracking law (4.9), chosen by the median launch error
      TEP (§4.2.2) and the share of rebalancing hops over random launch states in the thesis's
      range (docs/hopper.md, "Choices, and why"). Stiffer tracking keeps the launch closer to
      its reference through the loss of contact in the crouch.
    * ``pole_flight`` = 7: the flight law (4.13).
    * ``pole_balance`` = 5: the landing's balance law (3.11) (the hop of ``hop.json``);
      ``pole_reference`` = 5: the balancing run that makes the launch reference (§4.2.2).

    With these settings and no step arguments, :func:`simulate_hop` gives the thesis's hop of
    the report (``hop.json``).
    """
    f = jnp.result_type(float)
    for name, v in (("pole_track", pole_track), ("pole_balance", pole_balance),
                    ("pole_reference", pole_reference), ("pole_flight", pole_flight)):
        if isinstance(v, (int, float)) and not v > 0:
            raise ValueError(f"{name} = {v} must be a positive pole (gains s (s + p)^3)")
    return hc.HopSettings(eta_d=jnp.asarray(eta_d, f), hop_length=jnp.asarray(hop_length, f),
                          pole_track=jnp.asarray(pole_track, f),
                          pole_balance=jnp.asarray(pole_balance, f),
                          pole_reference=jnp.asarray(pole_reference, f),
                          pole_flight=jnp.asarray(pole_flight, f))


def _step_defaults(h, period, launch_duration="config"):
    cfg = hop.simulation_settings()
    h = cfg["h"] if h is None else h
    period = cfg["period"] if period is None else period
    if isinstance(launch_duration, str):
        if launch_duration != "config":
            raise ValueError(f"launch_duration = {launch_duration!r}: pass seconds, None (the "
                             "data-dependent cut) or 'config'")
        launch_duration = cfg["launch_duration"]
    try:
        h, period = float(h), float(period)
    except (TypeError, ValueError):
        raise ValueError(f"h = {h!r} and period = {period!r} must be numbers of seconds (static "
                         "step sizes, not traced values)") from None
    for name, v in (("h", h), ("period", period)):
        if not (math.isfinite(v) and v > 0):
            raise ValueError(f"{name} = {v!r} s must be a positive, finite step")
    n_sub = period / h
    if abs(n_sub - round(n_sub)) > 1e-9 or round(n_sub) < 1:
        raise ValueError(f"period = {period} s must be a whole number of substeps h = {h} s")
    return h, period, launch_duration


def simulate_hop(params: hop.HopperParams, settings: hc.HopSettings, *, h=None, period=None,
                 t_after=2.0, t_balance=None, save_every=1, checkpoint=True,
                 max_launch=3.0, feedforward=True, save_controller=False,
                 launch_duration="config", from_launch_state=False, start=None,
                 latch=None) -> HopRun:
    """Simulate one hop: launch (reference duration), then ``t_after`` seconds of flight+balance.

    ``h`` (plant RK4 substep), ``period`` (controller) and ``launch_duration`` default to the
    converged values of ``jaxbal/configs/hopper2d.toml`` (:func:`jaxbal.robots.hopper2d.
    simulation_settings`: 5e-5 s, 1e-4 s, 1.6 s); ``launch_duration=None`` cuts the launch
    reference where the reversed balancing run becomes upright instead (§4.2.2).

    The simulated horizon is fixed (``max_launch + t_after``) so that the function can be
    vmapped over launch states; a launch reference longer than ``max_launch`` is cut.

    ``t_balance``: length of the time-reversed balancing run that makes the launch reference
    (default: 3 s with the data-dependent cut, else 50 ms beyond ``launch_duration``; the
    reference only uses the run up to the cut, so a longer run gives the same hop).

    ``from_launch_state`` skips the launch: the robot starts exactly at ``eta_d`` with the foot
    on the ground surface (foot at rest, joints at the rates of eta_d) and the flight law takes
    over at t = 0. This is the hop an ideal launch would give, which separates what the launch
    state implies from how well the launch tracking reaches it. (The launch reference is still
    built, and unused, so that both variants share one code path.)

    ``start``: the plant state (:class:`jaxbal.robots.hopper2d.HopperState`) at the start of the
    launch, for a hop that follows another (:mod:`jaxbal.multihop`); default the robot upright
    at rest at its static penetration with the foot at x = 0. The launch law and the hop's
    bookkeeping are relative to the start (the foot path of (4.11) starts at the lift-off foot
    position), so a start shifted along the ground gives the same hop, shifted.

    ``latch``: ``latch(t, x, c) -> bool`` on the sampling instants (``c`` the controller state,
    a :class:`jaxbal.control.hopping.HopPhase`); the run's :class:`Latch` records the first
    instant at which it holds and the state there (``run.latch``; None without ``latch``).
    """
    h, period, launch_duration = _step_defaults(h, period, launch_duration)
    if start is not None and from_launch_state:
        raise ValueError("pass either start (the launch's start state) or from_launch_state "
                         "(no launch), not both")
    if start is not None and not isinstance(start, hop.HopperState):
        raise ValueError(f"start must be a hopper2d.HopperState, got {type(start).__name__}")
    n_sub = int(round(period / h))
    if launch_duration is not None and not 0 < launch_duration <= max_launch:
        raise ValueError(f"launch_duration = {launch_duration} s must lie in (0, max_launch = "
                         f"{max_launch}] s")
    if t_balance is None:
        # the reversed balancing run is used up to the launch's duration (and checked for being
        # upright there), or, with the data-dependent cut, until it stays upright
        t_balance = 3.0 if launch_duration is None else launch_duration + 0.05
    ref = launch_reference(params.body, settings.eta_d, pole=settings.pole_reference,
                           t_balance=t_balance, period=period, tau_max=params.tau_max,
                           duration=launch_duration)
    n_ref_max = int(round(max_launch / period))
    ref = ref._replace(k_cut=jnp.minimum(ref.k_cut, n_ref_max))
    # start: the reference's first configuration is near upright; the robot starts exactly
    # upright, at rest, standing at its static penetration
    x0 = hop.stance_state(params, jnp.array([jnp.pi / 2, 0.0]))
    if start is not None:
        x0 = jax.tree_util.tree_map(lambda a, b: jnp.asarray(b, a.dtype), x0, start)
    if from_launch_state:
        ref = ref._replace(k_cut=jnp.zeros_like(ref.k_cut))
        x0 = hop.stance_state(params, settings.eta_d[:2], settings.eta_d[2:], settled=False)
    n_periods = int(round((max_launch + t_after) / period))
    plant = lambda t, x, u, a: hop.dynamics(params, x, u)  # noqa: E731
    latch0 = None if latch is None else Latch(found=jnp.array(False),
                                              t=jnp.full((), jnp.nan, x0.q.dtype), x=x0)

    def watched(ctrl):
        # the controller state carries the latch: (c, Latch), updated at every instant
        if latch is None:
            return ctrl

        def f(t, x, cl, args):
            c, lt = cl
            first = ~lt.found & latch(t, x, c)
            lt = Latch(found=lt.found | first, t=jnp.where(first, t, lt.t),
                       x=jax.tree_util.tree_map(lambda a, b: jnp.where(first, a, b), x, lt.x))
            u, c = ctrl(t, x, c, args)
            return u, (c, lt)

        return f

    def rollout(ctrl, x, c, latch0, **kw):
        c = c if latch is None else (c, latch0)
        tr = sampled_rollout(plant, watched(ctrl), x, c, period=period, n_substeps=n_sub,
                             save_every=save_every, checkpoint=checkpoint, bound=1e4,
                             save_controller=save_controller, **kw)
        if latch is None:
            return tr, None
        cs = None if tr.cs is None else tr.cs[0]
        return tr._replace(c_final=tr.c_final[0], cs=cs), tr.c_final[1]

    # with a fixed launch duration the planned lift-off is the known instant k_launch: the
    # ticks before it run the launch-only controller, the rest the controller without the
    # launch law (the same hop, with less work per tick), as two scans
    k_launch = (0 if from_launch_state or launch_duration is None
                else min(int(round(launch_duration / period)), n_ref_max))
    if 0 < k_launch < n_periods and k_launch % save_every == 0:
        first, lt = rollout(hc.hop_controller(params, settings, ref, feedforward=feedforward,
                                              stage="launch"), x0, hc.initial_phase(), latch0,
                            n_periods=k_launch)
        x_k = jax.tree_util.tree_map(lambda a: a[-1], first.ys)
        c_k = hc.liftoff_switch(params, settings, ref, k_launch * jnp.asarray(period), x_k,
                                first.c_final)
        rest, lt = rollout(hc.hop_controller(params, settings, ref, feedforward=feedforward,
                                             stage="after"), x_k, c_k, lt,
                           n_periods=n_periods - k_launch, first_period=k_launch)
        traj = _join(first, rest)
    else:
        traj, lt = rollout(hc.hop_controller(params, settings, ref, feedforward=feedforward), x0,
                           hc.initial_phase(), latch0, n_periods=n_periods)
    return HopRun(traj=traj, ref=ref, settings=settings, latch=lt)


def _join(first: Trajectory, rest: Trajectory) -> Trajectory:
    """One trajectory from two consecutive sampled rollouts (``rest`` starts at ``first``'s
    end). The control recorded at the joint is ``rest``'s (``first``'s last one is evaluated by
    its own controller there and not applied)."""
    def cat(a, b):
        return jnp.concatenate([a, b[1:]], axis=0)

    cs = (None if first.cs is None
          else jax.tree_util.tree_map(cat, first.cs, rest.cs))
    return Trajectory(ts=cat(first.ts, rest.ts), ys=jax.tree_util.tree_map(cat, first.ys, rest.ys),
                      us=jax.tree_util.tree_map(lambda a, b: jnp.concatenate([a[:-1], b], 0),
                                                first.us, rest.us),
                      diverged=first.diverged | rest.diverged,
                      t_diverged=jnp.minimum(first.t_diverged, rest.t_diverged), cs=cs,
                      c_final=rest.c_final)


def continue_hop(params: hop.HopperParams, run: HopRun, t_more: float, *, h=None, period=None,
                 save_every=1, feedforward=True) -> HopRun:
    """Run ``run`` on for ``t_more`` seconds from its last state and controller state.

    ``simulate_hop`` for a horizon ``T`` followed by ``continue_hop`` for ``t_more`` is the
    same hop as one run for ``T + t_more`` (up to the rounding of the sampling instants), so
    a derivative that only needs the first part of the hop (the touch-down) can ride along that
    part alone (:func:`jaxbal.optimise.launch.make_hop_fn`). ``h``, ``period``,
    ``save_every`` and ``feedforward`` must be those of ``run`` (``h`` and ``period`` default
    to the config's, as in :func:`simulate_hop`).
    """
    h, period, _ = _step_defaults(h, period)
    n_sub = int(round(period / h))
    n_periods = int(round(t_more / period))
    if n_periods < save_every or n_periods % save_every:
        raise ValueError(f"t_more = {t_more} s must be a positive multiple of save_every "
                         f"({save_every}) controller periods of {period} s")
    tr = run.traj
    x0 = jax.tree_util.tree_map(lambda a: a[-1], tr.ys)
    ctrl = hc.hop_controller(params, run.settings, run.ref, feedforward=feedforward)
    more = sampled_rollout(lambda t, x, u, a: hop.dynamics(params, x, u), ctrl, x0, tr.c_final,
                           period=period, n_substeps=n_sub, n_periods=n_periods, t0=tr.ts[-1],
                           save_every=save_every, checkpoint=False, bound=1e4)
    return HopRun(traj=_join(tr._replace(cs=None), more), ref=run.ref, settings=run.settings)


def landing_capture_error(params: hop.HopperParams, land_state):
    """Offset of the capture point from the foot at touch-down, ``xi = X - L / (c sqrt(g Y))``.

    ``land_state = (X, Y, dX, L, ...)`` is recorded by the hop controller at touch-down (interpolated
    between the controller ticks around it):
    the CoM offset (X, Y) from the foot and the angular momentum L about the foot, which the
    impact leaves unchanged (the impulse acts at the foot). Treating the robot as a point-mass
    inverted pendulum of height Y (``L = -c Y v_x``, ``omega = sqrt(g / Y)``), ``xi = X +
    v_x / omega`` is the instantaneous capture point of Pratt et al. (2006) / the extrapolated
    CoM of Hof et al. (2005): the robot can come to rest over the foot only if ``xi`` is near
    zero. Measured over random launch states in twice the thesis's box, the hops that rebalance
    have ``xi`` in about [-0.06, 0.04] m (docs/hopper.md), so ``xi`` is a smooth, differentiable
    stand-in for the yes/no "rebalanced" in the launch search.
    """
    k = b2d.coefficients(params.body)
    X, Y, L = land_state[..., 0], land_state[..., 1], land_state[..., 3]
    Y = jnp.maximum(Y, 1e-3)
    return X - L / (k.c * jnp.sqrt(params.body.g * Y))


class HopSummary(NamedTuple):
    """The numbers of a hop (:func:`hop_summary`; the record of ``hop.json``). Times in s from
    the run's start, lengths in m, along the ground from the run's start state.

    A typed record: read it by attribute (``s.hop_length_m``). It also reads as the mapping it
    was before (``s["hop_length_m"]``, ``keys()``, ``items()``, ``dict(s)``; it is registered as
    a ``collections.abc.Mapping``), and JAX treats it as a pytree of its fields."""

    landing_capture_error_m: jax.Array  # xi at touch-down (landing_capture_error)
    eta_actual: jax.Array               # (q1, q2, dq1, dq2) at the end of the launch
    tep_min: jax.Array                  # smallest launch-state error TEP (§4.2.2)
    launch_duration_s: jax.Array
    takeoff_time_s: jax.Array
    landing_time_s: jax.Array
    flight_duration_s: jax.Array
    predicted_flight_duration_s: jax.Array   # T_H of (4.11)
    hop_length_m: jax.Array             # foot x at touch-down minus at lift-off
    final_foot_x_m: jax.Array
    total_slip_m: jax.Array             # final foot x minus the hop length
    max_abs_torque_nm: jax.Array        # over every controller tick
    contact_lost_in_launch_s: jax.Array
    rebalanced: jax.Array               # balancing, upright within 1 deg, rates < 0.01 rad/s
    final_q: jax.Array
    diverged: jax.Array
    landed: jax.Array
    hop_possible: jax.Array             # CoM rising fast enough at the planned lift-off
    com_vy_at_liftoff_m_s: jax.Array

    def __getitem__(self, key):
        if isinstance(key, str):
            if key not in self._fields:
                raise KeyError(key)
            return getattr(self, key)
        return tuple.__getitem__(self, key)

    def __contains__(self, key) -> bool:
        return key in self._fields

    def keys(self):
        return self._fields

    def values(self):
        return tuple(self)

    def items(self):
        return tuple(zip(self._fields, self, strict=True))

    def get(self, key, default=None):
        return getattr(self, key) if key in self._fields else default


Mapping.register(HopSummary)


def hop_summary(params: hop.HopperParams, run: HopRun) -> HopSummary:
    """The numbers of ``hop.json`` (traceable)."""
    c = run.traj.c_final
    q, dq = run.traj.ys.q, run.traj.ys.dq
    qf, dqf = q[-1], dq[-1]
    upright_err = jnp.max(jnp.abs(qf[2:] - jnp.array([jnp.pi / 2, 0.0])))
    hop_possible = c.vy_switch > params.body.g * run.ref.period
    rebalanced = ((c.phase == hc.PHASE_BALANCE) & hop_possible
                  & (upright_err < jnp.deg2rad(1.0))
                  & (jnp.max(jnp.abs(dqf[2:])) < 0.01) & ~run.traj.diverged)
    hop_len = c.x_land - c.x_liftoff
    return HopSummary(
        landing_capture_error_m=landing_capture_error(params, c.land_state),
        eta_actual=c.eta_actual,
        tep_min=c.tep_min,
        launch_duration_s=run.ref.duration,
        takeoff_time_s=c.t_liftoff,
        landing_time_s=c.t_land,
        flight_duration_s=c.t_land - c.t_liftoff,
        predicted_flight_duration_s=c.T_H,
        hop_length_m=hop_len,
        final_foot_x_m=qf[0],
        total_slip_m=qf[0] - hop_len,
        # every controller tick (the saved samples are sparser and could miss the peak)
        max_abs_torque_nm=c.max_abs_tau,
        contact_lost_in_launch_s=c.contact_lost_launch_s,
        rebalanced=rebalanced,
        final_q=qf,
        diverged=run.traj.diverged,
        landed=c.phase == hc.PHASE_BALANCE,
        # the CoM must be rising at the planned lift-off fast enough for a ballistic flight of
        # at least two controller periods (2 vy / g >= 2 period), or no hop is possible
        hop_possible=hop_possible,
        com_vy_at_liftoff_m_s=c.vy_switch)
