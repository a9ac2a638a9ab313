r"""A sequence of hops as one differentiable function (thesis §6.2, future work 3).

:func:`simulate_hops` chains single hops (:func:`jaxbal.hopsim.simulate_hop`) in one
``lax.scan`` over the hops. Each hop has its own launch state ``eta^d_k`` and commanded hop
length ``L_H,k`` (the leaves of a stacked :class:`jaxbal.control.hopping.HopSettings`) and runs
launch, flight, landing and rebalance. The next launch starts at the first sampling instant
after the landing at which the robot's state is inside the **capture band**
(:class:`CaptureBand`): the knee and lower-leg angles near upright, the joint and foot rates
small. The robot need not be fully at rest there; the band is the set of start states from
which the launch was measured to give the same hop (``docs/hopper.md``, "Hop sequences").

A hop whose robot never enters the band within its horizon ends the sequence: the later hops
are not launched (their ``launched`` flag is false and the state is carried unchanged), so a
sequence never starts a launch outside the band. The last hop runs its whole horizon, and
whether the robot rebalanced is read at its end (:func:`jaxbal.hopsim.hop_summary`).

Time. Hop ``k`` lasts from its launch's start to its band entry, ``t_k`` (launch, flight,
landing and the part of the rebalance until the band); the sequence's total time is the sum
over the hops. Everything is traceable in the settings, so the final foot position can be
differentiated with respect to every hop's launch state; the band entry instants are
piecewise constant in them (the derivative holds them fixed).
"""

from __future__ import annotations

from typing import NamedTuple

import jax
import jax.numpy as jnp

from jaxbal import hopsim
from jaxbal.control import hopping as hc
from jaxbal.robots import hopper2d as hop

__all__ = ["CaptureBand", "in_band", "SequenceRun", "simulate_hops", "stack_settings",
           "LAUNCH_TABLE", "HOP_RANGE", "warm_start", "sequence_settings"]


class CaptureBand(NamedTuple):
    """Start states from which the next launch may begin (after a landing).

    ``|q1 - pi/2| <= angle`` and ``|q2| <= angle`` (rad), ``|dq1|, |dq2| <= rate`` (rad/s),
    ``|dx|, |dy| <= foot_rate`` (m/s), and at least ``settle`` seconds after the touch-down.
    """

    angle: float = 0.003
    rate: float = 0.01
    foot_rate: float = 0.003
    settle: float = 0.5


def in_band(band: CaptureBand, t, x: hop.HopperState, c: hc.HopPhase) -> jax.Array:
    """Whether ``x`` at ``t`` (controller state ``c``) is inside ``band`` after a landing."""
    q, dq = x.q, x.dq
    return ((c.phase == hc.PHASE_BALANCE) & (t >= c.t_land + band.settle)
            & (jnp.abs(q[2] - jnp.pi / 2) <= band.angle) & (jnp.abs(q[3]) <= band.angle)
            & (jnp.abs(dq[2]) <= band.rate) & (jnp.abs(dq[3]) <= band.rate)
            & (jnp.abs(dq[0]) <= band.foot_rate) & (jnp.abs(dq[1]) <= band.foot_rate))


class SequenceRun(NamedTuple):
    """Per-hop results of :func:`simulate_hops` (leading axis: the hops).

    ``summary``: :func:`jaxbal.hopsim.hop_summary` of each hop (foot positions absolute);
    ``launched``: the hop was started (every earlier hop entered the band); ``captured``: the
    robot entered the band after this hop's landing; ``t_hop``: the hop's time from its start
    to that entry (its whole horizon if it never entered); ``start``: the state at the hop's
    start; ``final``: the final state of the last launched hop; ``ts``, ``ys``: each hop's
    saved samples (time from the hop's start; only those up to ``t_hop`` belong to the
    sequence, except for the last hop, whose whole run does).
    """

    summary: dict
    launched: jax.Array
    captured: jax.Array
    t_hop: jax.Array
    start: hop.HopperState
    final: hop.HopperState
    ts: jax.Array
    ys: hop.HopperState

    @property
    def total_time_s(self):
        """Sum of the launched hops' times (s)."""
        return jnp.sum(jnp.where(self.launched, self.t_hop, 0.0))


def stack_settings(settings) -> hc.HopSettings:
    """One :class:`HopSettings` with a leading hop axis from a sequence of them."""
    return jax.tree_util.tree_map(lambda *a: jnp.stack(a), *settings)


def simulate_hops(params: hop.HopperParams, settings: hc.HopSettings, *,
                  band: CaptureBand | None = None, t_after: float = 3.0, h=None, period=None,
                  save_every: int = 100, launch_duration="config",
                  start: hop.HopperState | None = None) -> SequenceRun:
    """Simulate the hops of ``settings`` (leaves with a leading axis of N hops) one after another.

    Each hop is :func:`jaxbal.hopsim.simulate_hop` with ``max_launch`` equal to the launch's
    duration and ``t_after`` seconds after it; the next one starts from the state at which this
    one entered ``band`` (module docstring). ``start``: the first launch's start state (default
    upright at rest at x = 0). A one-hop sequence is ``simulate_hop`` with the same arguments.
    """
    band = CaptureBand() if band is None else band
    h, period, launch_duration = hopsim._step_defaults(h, period, launch_duration)
    if launch_duration is None:
        raise ValueError("simulate_hops needs a fixed launch_duration (seconds or 'config')")
    n = jnp.shape(settings.hop_length)
    if len(n) != 1 or n[0] < 1 or jnp.shape(settings.eta_d) != (n[0], 4):
        raise ValueError("settings need a leading axis of N >= 1 hops (hop_length (N,), eta_d "
                         f"(N, 4)), got {n} and {jnp.shape(settings.eta_d)}")
    for name, v in band._asdict().items():
        if not float(v) >= 0:
            raise ValueError(f"capture band {name} = {v} must be >= 0")

    def one(x0, s):
        run = hopsim.simulate_hop(params, s, h=h, period=period, t_after=t_after,
                                  max_launch=launch_duration, save_every=save_every,
                                  checkpoint=False, launch_duration=launch_duration,
                                  start=x0, latch=lambda t, x, c: in_band(band, t, x, c))
        return run, hopsim.hop_summary(params, run)

    def body(carry, s):
        x0, going = carry
        run, summ = one(x0, s)
        lt = run.latch
        final = jax.tree_util.tree_map(lambda a: a[-1], run.traj.ys)
        nxt = jax.tree_util.tree_map(lambda a, b: jnp.where(going & lt.found, a, b), lt.x, x0)
        t_hop = jnp.where(lt.found, lt.t, run.traj.ts[-1])
        out = (summ, going, lt.found & going, t_hop, x0, final, run.traj.ts, run.traj.ys)
        return (nxt, going & lt.found), out

    if start is None:
        start = hop.stance_state(params, jnp.array([jnp.pi / 2, 0.0]))
    (_, _), (summ, launched, captured, t_hop, starts, finals, ts, ys) = jax.lax.scan(
        body, (start, jnp.array(True)), settings)
    last = jnp.sum(launched) - 1          # the last launched hop (the first is always)
    final = jax.tree_util.tree_map(lambda a: a[last], finals)
    return SequenceRun(summary=summ, launched=launched, captured=captured, t_hop=t_hop,
                       start=starts, final=final, ts=ts, ys=ys)


# --------------------------------------------------------------------------- launch states

#: Rebalancing launch states found by the launch search for five commanded hop lengths
#: (``docs/hopper.md``, table "target hop", each row's command there): ``(L_H (m), eta^d
#: (q1, q2, dq1, dq2), launch pole)``. The 0.3 m hop needs the softer launch pole the search
#: found; the others use the default pole 20. Hop lengths between the rows are warm-started by
#: linear interpolation (:func:`warm_start`).
LAUNCH_TABLE = (
    (0.3, (2.04421, -1.41521, -4.14546, 7.22399), 6.312),
    (0.4, (1.99972, -1.39509, -4.15783, 7.31564), 20.0),
    (0.5, (1.99004, -1.39445, -4.35152, 7.29527), 20.0),
    (0.6, (1.97807, -1.52507, -4.19469, 7.16003), 20.0),
    (0.7, (1.94199, -1.63905, -4.59141, 7.50647), 20.0),
)

#: The commanded hop lengths the table covers (m).
HOP_RANGE = (LAUNCH_TABLE[0][0], LAUNCH_TABLE[-1][0])

def warm_start(hop_length):
    """``(eta^d, launch pole)`` for a commanded hop length inside :data:`HOP_RANGE`, linearly
    interpolated between the rows of :data:`LAUNCH_TABLE`."""
    import numpy as np

    L = np.asarray([r[0] for r in LAUNCH_TABLE])
    if not HOP_RANGE[0] - 1e-12 <= hop_length <= HOP_RANGE[1] + 1e-12:
        raise ValueError(f"hop length {hop_length} m is outside the tabulated range "
                         f"{HOP_RANGE[0]}-{HOP_RANGE[1]} m")
    eta = np.stack([np.interp(hop_length, L, [r[1][i] for r in LAUNCH_TABLE]) for i in range(4)])
    pole = float(np.interp(hop_length, L, [r[2] for r in LAUNCH_TABLE]))
    return eta, pole


def sequence_settings(etas, hop_lengths, poles, pole_balance=5.0) -> hc.HopSettings:
    """Stacked settings of a sequence (:func:`jaxbal.hopsim.default_settings` per hop)."""
    return stack_settings([hopsim.default_settings(eta_d=e, hop_length=L, pole_track=p,
                                                   pole_balance=pole_balance)
                           for e, L, p in zip(etas, hop_lengths, poles, strict=True)])
