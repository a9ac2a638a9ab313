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
           "LAUNCH_TABLE", "LAUNCH_TABLE_1S", "LAUNCH_TABLES", "launch_table", "HOP_RANGE",
           "warm_start", "sequence_settings", "MAX_TARGET", "Plan", "check_target", "make_sequence_fn", "make_batch_fn", "chaining_rows", "choose_hops",
           "plan", "plan_batch", "REST_BAND", "QUICK_XI", "PLAN_LAUNCHES", "T_AFTER", "naive_hops", "naive_plan",
           "compare_plans", "batch_figure", "finish_axes"]


class CaptureBand(NamedTuple):
    """Start states from which the next launch may begin (after a landing).

    ``|q1 - pi/2| <= angle`` and ``|q2| <= angle`` (rad), ``|dq1|, |dq2| <= rate`` (rad/s),
    ``|dx|, |dy| <= foot_rate`` (m/s), and at least ``settle`` seconds after the touch-down.
    """

    angle: float = 0.003
    rate: float = 0.01
    foot_rate: float = 0.003
    settle: float = 0.5


#: The robot at rest: the study's tight band (``docs/hopper.md``, "How tight the band must be"),
#: from which a second hop is the first one to within 0.1 mm. The sequences of
#: :func:`plan_batch` and :func:`naive_plan` are timed until the robot is in it after the last
#: hop; the naive plan also waits for it between hops.
REST_BAND = CaptureBand(angle=0.001, rate=0.003, foot_rate=0.001, settle=1.0)

#: The landing capture errors xi (m) into which :func:`plan_batch` steers every hop: those
#: after which the robot comes to rest soonest, with either launch table, and all of which
#: rebalance (``scripts/landing_time.py``; docs/hopper.md, "How long a landing takes to
#: settle"). It lies inside the errors that rebalance (:func:`jaxbal.hopsim.landing_capture_error`).
QUICK_XI = (-0.008, 0.004)

#: Seconds simulated after each launch by the planners: enough for every hop of the table to
#: reach :data:`REST_BAND` (the slowest took 4.4 s from its start with the 1.6-s launch).
T_AFTER = 3.5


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
    start; ``final``: the final state of the last launched hop; ``end``: the state at which
    each hop ended (its band entry, else its final state); ``ts``, ``ys``: each hop's
    saved samples (time from the hop's start; only those up to ``t_hop`` belong to the
    sequence, except for the last hop, whose whole run does).
    """

    summary: hopsim.HopSummary
    launched: jax.Array
    captured: jax.Array
    t_hop: jax.Array
    start: hop.HopperState
    final: hop.HopperState
    end: hop.HopperState
    ts: jax.Array
    ys: hop.HopperState

    @property
    def total_time_s(self):
        """Sum of the launched hops' times (s)."""
        return jnp.sum(jnp.where(self.launched, self.t_hop, 0.0))

    def samples(self):
        """The sequence's saved samples as one run (NumPy): ``(t, q)`` with ``t`` from the first
        launch's start; each hop's samples up to its band entry, the last hop's whole run."""
        import numpy as np

        t_hop = np.asarray(self.t_hop)
        n = t_hop.shape[0]
        offset = np.concatenate([[0.0], np.cumsum(t_hop)[:-1]])
        ts, qs = [], []
        for k in range(n):
            tk = np.asarray(self.ts[k])
            keep = tk <= t_hop[k] + 1e-9 if k < n - 1 else np.ones_like(tk, bool)
            ts.append(tk[keep] + offset[k])
            qs.append(np.asarray(self.ys.q[k])[keep])
        return np.concatenate(ts), np.concatenate(qs)


def stack_settings(settings) -> hc.HopSettings:
    """One :class:`HopSettings` with a leading hop axis from a sequence of them."""
    return jax.tree_util.tree_map(lambda *a: jnp.stack(a), *settings)


def simulate_hops(params: hop.HopperParams, settings: hc.HopSettings, *,
                  band: CaptureBand | None = None, t_after: float = 3.0, h=None, period=None,
                  save_every: int = 100, launch_duration="config",
                  start: hop.HopperState | None = None, final_band: CaptureBand | None = None,
                  couple_starts: bool = True) -> SequenceRun:
    """Simulate the hops of ``settings`` (leaves with a leading axis of N hops) one after another.

    Each hop is :func:`jaxbal.hopsim.simulate_hop` with ``max_launch`` equal to the launch's
    duration and ``t_after`` seconds after it; the next one starts from the state at which this
    one entered ``band`` (module docstring). ``start``: the first launch's start state (default
    upright at rest at x = 0). A one-hop sequence is ``simulate_hop`` with the same arguments.

    ``final_band``: the band whose entry ends the last hop's time (default ``band``; e.g.
    :data:`REST_BAND` to count the sequence until the robot is at rest). ``couple_starts=False``
    holds each hop's start state constant for differentiation (``lax.stop_gradient``; the values
    are unchanged): a derivative then only sees how a hop's own settings move it, the diagonal
    blocks of the sequence's Jacobian (:func:`make_batch_fn`).
    """
    band = CaptureBand() if band is None else band
    final_band = band if final_band is None else final_band
    h, period, launch_duration = hopsim._step_defaults(h, period, launch_duration)
    if launch_duration is None:
        raise ValueError("simulate_hops needs a fixed launch_duration (seconds or 'config')")
    n = jnp.shape(settings.hop_length)
    if len(n) != 1 or n[0] < 1 or jnp.shape(settings.eta_d) != (n[0], 4):
        raise ValueError("settings need a leading axis of N >= 1 hops (hop_length (N,), eta_d "
                         f"(N, 4)), got {n} and {jnp.shape(settings.eta_d)}")
    for b in (band, final_band):
        for name, v in b._asdict().items():
            if not float(v) >= 0:
                raise ValueError(f"capture band {name} = {v} must be >= 0")
    n_hops = int(n[0])

    def one(x0, s, last):
        def latch(t, x, c):
            return jnp.where(last, in_band(final_band, t, x, c), in_band(band, t, x, c))

        run = hopsim.simulate_hop(params, s, h=h, period=period, t_after=t_after,
                                  max_launch=launch_duration, save_every=save_every,
                                  checkpoint=False, launch_duration=launch_duration,
                                  start=x0, latch=latch)
        return run, hopsim.hop_summary(params, run)

    def body(carry, sk):
        x0, going = carry
        s, k = sk
        if not couple_starts:
            x0 = jax.lax.stop_gradient(x0)
        run, summ = one(x0, s, k == n_hops - 1)
        lt = run.latch
        final = jax.tree_util.tree_map(lambda a: a[-1], run.traj.ys)
        nxt = jax.tree_util.tree_map(lambda a, b: jnp.where(going & lt.found, a, b), lt.x, x0)
        t_hop = jnp.where(lt.found, lt.t, run.traj.ts[-1])
        end = jax.tree_util.tree_map(lambda a, b: jnp.where(lt.found, a, b), lt.x, final)
        out = (summ, going, lt.found & going, t_hop, x0, final, end, run.traj.ts, run.traj.ys)
        return (nxt, going & lt.found), out

    if start is None:
        start = hop.stance_state(params, jnp.array([jnp.pi / 2, 0.0]))
    (_, _), (summ, launched, captured, t_hop, starts, finals, ends, ts, ys) = jax.lax.scan(
        body, (start, jnp.array(True)), (settings, jnp.arange(n_hops)))
    last = jnp.sum(launched) - 1          # the last launched hop (the first is always)
    final = jax.tree_util.tree_map(lambda a: a[last], finals)
    return SequenceRun(summary=summ, launched=launched, captured=captured, t_hop=t_hop,
                       start=starts, final=final, end=ends, ts=ts, ys=ys)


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

#: Launch states for a launch of 1.0 s instead of the config's 1.6 s (the shortest launch of
#: the launch-duration study, docs/hopper.md), for the five lengths of :data:`LAUNCH_TABLE`:
#: ``python scripts/launch_table.py`` (results/launch_table_1s.json). Each is the launch
#: search's state (:func:`jaxbal.optimise.launch.search_launch` on
#: ``make_hop_fn(launch_duration=1.0)``, 4 starts from the row of :data:`LAUNCH_TABLE`, same
#: pole) whose hop is within 1 mm of its length, lands with xi in (-6, +2) mm, inside
#: :data:`QUICK_XI`, and chains three times. Used by :func:`plan_batch` with
#: ``launch_duration=1.0``.
LAUNCH_TABLE_1S = (
    (0.3, (2.073399135657934, -1.3441077158116808, -4.1526734339801346, 7.03054309682206), 6.312),
    (0.4, (2.033513294051698, -1.3230002154240394, -4.209228654339292, 6.877723892461474), 20.0),
    (0.5, (2.003864095427912, -1.368510287041555, -4.311707500743334, 7.252010085188453), 20.0),
    (0.6, (2.0505631678170926, -1.59776643985652, -4.354929535839983, 7.160736822365618), 20.0),
    (0.7, (1.9904866320469878, -1.587662511970346, -4.62512549869057, 7.818222399472691), 20.0),
)

#: The launch-state table for each launch duration (s) the planner knows.
LAUNCH_TABLES = {1.6: LAUNCH_TABLE, 1.0: LAUNCH_TABLE_1S}

#: The commanded hop lengths the table covers (m).
HOP_RANGE = (LAUNCH_TABLE[0][0], LAUNCH_TABLE[-1][0])


def _seconds(launch_duration):
    """A launch duration in seconds ("config": the config's; None stays None)."""
    return hopsim._step_defaults(None, None, launch_duration)[2]


def launch_table(launch_duration="config"):
    """The launch-state table for a launch of ``launch_duration`` s ("config": the config's)."""
    d = _seconds(launch_duration)
    for k, table in LAUNCH_TABLES.items():
        if d is not None and abs(float(d) - k) < 1e-9:
            return table
    raise ValueError(f"no launch-state table for a launch of {d} s (known: "
                     f"{', '.join(f'{k:g} s' for k in LAUNCH_TABLES)}); pass table=")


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


# --------------------------------------------------------------------------- planning

#: Farthest target :func:`plan` accepts (m).
MAX_TARGET = 20.0


class Plan(NamedTuple):
    """A planned hop sequence and its simulated outcome (NumPy values)."""

    target_m: float
    rows: tuple                 # the table row (its L_H) each hop was warm-started from
    hop_lengths: "object"       # (N,) commanded L_H
    etas: "object"              # (N, 4) launch states after refinement
    poles: "object"             # (N,) launch poles
    final_x_m: float
    error_m: float
    rebalanced: bool
    captured: "object"          # (N,) robot entered the band after each landing
    t_hop: "object"             # (N,) s
    total_time_s: float
    achieved_lengths: "object"  # (N,) hop_length_m
    xi: "object"                # (N,) landing capture errors, m
    contact_lost_s: "object"    # (N,) time without contact in each launch, s
    iterations: int
    met: bool
    history: list
    message: str
    launch_duration_s: float    # the launch of every hop, s


def check_target(x) -> float:
    """The target as a float, or a one-line ``ValueError`` saying why it cannot be planned."""
    import math

    try:
        xf = float(x)
    except (TypeError, ValueError):
        raise ValueError(f"target x = {x!r} is not a number") from None
    if not math.isfinite(xf):
        raise ValueError(f"target x = {x!r} is not a finite number")
    if xf <= 0:
        raise ValueError(f"target x = {xf:g} m is behind the robot (or at it): it hops forward "
                         "only")
    if xf > MAX_TARGET:
        raise ValueError(f"target x = {xf:g} m is beyond {MAX_TARGET:g} m, the farthest target "
                         f"the planner accepts (a plan for {MAX_TARGET:g} m is the nearest one)")
    return xf


def _outcome(r: SequenceRun) -> dict:
    """The per-sequence quantities a planner reads (JAX values)."""
    s = r.summary
    return {"final_x": r.final.q[0], "xi": s.landing_capture_error_m,
            "rebalanced": s.rebalanced[-1] & jnp.all(r.launched),
            "captured": r.captured, "launched": r.launched, "t_hop": r.t_hop,
            "total_time": r.total_time_s, "hop_length": s.hop_length_m,
            "contact_lost": s.contact_lost_in_launch_s}


def make_sequence_fn(params: hop.HopperParams, n_hops: int, *,
                     band: CaptureBand | None = None, t_after: float = T_AFTER,
                     final_band: CaptureBand | None = None, launch_duration="config",
                     h=None, period=None):
    """Jitted ``outcome(settings)`` and ``both(settings) -> (outcome, d r / d etas)``.

    ``r = (final foot x, xi_1, ..., xi_N)``: the final foot position and each hop's landing
    capture error (:func:`jaxbal.hopsim.landing_capture_error`); the Jacobian, ``(N + 1) x 4N``
    in the launch states, is forward mode through the whole sequence (4N tangents).
    """
    band = CaptureBand() if band is None else band
    kw = dict(band=band, final_band=final_band, t_after=t_after, launch_duration=launch_duration,
              h=h, period=period)

    def outcome(settings):
        return _outcome(simulate_hops(params, settings, **kw))

    def both(settings):
        def res(etas):
            o = outcome(settings._replace(eta_d=etas))
            return jnp.concatenate([o["final_x"][None], o["xi"]]), o

        jac, o = jax.jacfwd(res, has_aux=True)(settings.eta_d)
        return o, jac.reshape(jac.shape[0], -1)

    return jax.jit(outcome), jax.jit(both)


def make_batch_fn(params: hop.HopperParams, *, band: CaptureBand | None = None,
                  t_after: float = T_AFTER, final_band: CaptureBand | None = None,
                  launch_duration="config", h=None, period=None):
    r"""Jitted ``f(settings) -> (outcome, jac)`` vmapped over a batch of sequences.

    ``settings``: leaves ``(B, N, ...)``. ``jac`` (``(B, 2, N, 5)``): for each hop ``k``, the
    derivative of its displacement ``d_k`` (foot x at its end minus at its start; the last
    hop's end is the final state) and of its capture error ``xi_k`` with respect to its own
    ``z_k = (eta^d_k, L_H,k)``, each hop's start state held fixed (``couple_starts=False``).
    These are the diagonal blocks of the sequence's Jacobian; since the final position is
    ``x_0 + sum_k d_k``, ``d x_final / d z_k ~ d d_k / d z_k``. The neglected blocks are what
    a hop's start state (the previous hop's band entry) passes on, about a tenth of the
    diagonal ones on the table's rows. One forward pass with 5 tangents gives all of them,
    whatever N (the full Jacobian needs 5N).
    """
    band = CaptureBand() if band is None else band

    def per_hop(settings, w):
        s = settings._replace(eta_d=settings.eta_d + w[None, :4],
                              hop_length=settings.hop_length + w[4])
        r = simulate_hops(params, s, band=band, final_band=final_band, t_after=t_after,
                          launch_duration=launch_duration, couple_starts=False, h=h,
                          period=period)
        ends = r.end.q[:, 0].at[-1].set(r.final.q[0])
        return jnp.stack([ends - r.start.q[:, 0], r.summary.landing_capture_error_m]), \
            _outcome(r)

    def both(settings):
        jac, o = jax.jacfwd(lambda w: per_hop(settings, w), has_aux=True)(
            jnp.zeros(5, settings.eta_d.dtype))
        return o, jac

    return jax.jit(jax.vmap(both))


def chaining_rows(params: hop.HopperParams, *, band: CaptureBand | None = None,
                  t_after: float = T_AFTER, launch_duration="config", table=None, h=None,
                  period=None):
    """The rows of :data:`LAUNCH_TABLE` that chain, and their displacement per hop.

    Each row runs three times in a row (one vmapped three-hop sequence per row), each later
    hop launched from ``band``. A row chains when the robot enters the band after the first
    and the second hop and the third rebalances (a state at the edge of its rebalancing set
    can pass two hops and fall on the third); its displacement is the first hop's final foot
    position (hop length plus slip). Returns ``[(row index, displacement m), ...]``.
    ``table``: rows ``(L_H, eta^d, launch pole)`` (default :data:`LAUNCH_TABLE`).
    """
    import numpy as np

    band = CaptureBand() if band is None else band
    table = LAUNCH_TABLE if table is None else table
    seqs = [sequence_settings([np.asarray(e)] * 3, [L] * 3, [p] * 3) for L, e, p in table]
    batch = jax.tree_util.tree_map(lambda *a: jnp.stack(a), *seqs)
    r = jax.jit(jax.vmap(lambda s: simulate_hops(params, s, band=band, t_after=t_after,
                                                 launch_duration=launch_duration, h=h,
                                                 period=period)))(batch)
    ok = np.all(np.asarray(r.captured[:, :2]), axis=1) & np.asarray(r.summary.rebalanced[:, 2])
    x1 = np.asarray(r.summary.final_foot_x_m[:, 0])
    return [(i, float(x1[i])) for i in range(len(table)) if ok[i]]


def choose_hops(displacements, target: float, *, slack: float = 0.05, max_hops: int = 40):
    """Table rows for each hop: the fewest hops whose displacements add up to within ``slack``
    of ``target``, the smallest error among those, longest hops first.

    ``displacements``: ``[(row, m), ...]`` (:func:`chaining_rows`). Returns the list of rows, or
    raises ``ValueError`` when no combination of at most ``max_hops`` comes within ``slack``.
    """
    import itertools
    import math

    if not displacements:
        raise ValueError("no launch state of the table chains (none rebalances after another)")
    rows = [r for r, _ in displacements]
    d = dict(displacements)
    n0 = max(1, math.ceil((target - slack) / max(d.values()) - 1e-9))
    for n in range(n0, max_hops + 1):
        best = None
        for combo in itertools.combinations_with_replacement(rows, n):
            err = abs(sum(d[r] for r in combo) - target)
            if err <= slack and (best is None or err < best[0]):
                best = (err, combo)
        if best is not None:
            return sorted(best[1], key=lambda r: -d[r])
    raise ValueError(f"target x = {target:g} m: no sequence of at most {max_hops} tabulated "
                     f"hops ends within {slack * 100:g} cm of it (shortest hop "
                     f"{min(d.values()):.3f} m)")


def _group(sizes):
    """``{n: [indices with sizes[i] == n]}`` in first-seen order."""
    out: dict = {}
    for i, n in enumerate(sizes):
        out.setdefault(n, []).append(i)
    return out


def _batched(settings_list):
    """Stack sequences' settings (each leaves (N, ...)) into (B, N, ...) NumPy leaves."""
    import numpy as np

    return jax.tree_util.tree_map(lambda *a: np.stack([np.asarray(x) for x in a]),
                                  *settings_list)


def plan_batch(params: hop.HopperParams, targets, *, band: CaptureBand | None = None,
               final_band: CaptureBand | None = REST_BAND, t_after: float = T_AFTER,
               launch_duration="auto", tol: float = 1e-3, max_iter: int = 10,
               capture_band=(-0.03, 0.02), time_band=QUICK_XI, time_weight: float = 0.3,
               margin: float = 0.003, length_scale: float = 0.1,
               table=None, h=None, period=None, progress: bool = False) -> list:
    r"""Hops from rest at x = 0 to rest at each of ``targets`` (m); one :class:`Plan` each.

    1. The table's launch states that chain (:func:`chaining_rows`) and their displacement
       per hop (hop length plus slip).
    2. For each target the fewest hops, each from one of those rows, whose displacements add
       up to within 5 cm of it (:func:`choose_hops`): fewer hops, less time.
    3. Every hop's launch state and commanded length ``z_k = (eta^d_k, L_H,k)`` refined
       together, for all targets with the same number of hops in one vmapped call per
       iteration: Gauss-Newton on ``r = (final x - target, distance of each xi_k from
       capture_band, time_weight times its distance from time_band)``, each xi within
       ``margin`` of a band's edge held there to first order. ``capture_band``: the landing
       errors that rebalance; ``time_band`` (:data:`QUICK_XI`): those from which the robot
       settles soonest, the total time's smooth part (band entries are instants; None: no
       time term).
       The final position's derivative is ``sum_k d d_k / d z_k`` through each
       whole hop (:func:`make_batch_fn`, 5 tangents); the step is the minimum-norm one in
       ``z`` scaled by the thesis box and ``length_scale``
       (:func:`jaxbal.optimise.launch.gauss_newton_step`), within a trust region per target
       that doubles after an accepted step and shrinks fourfold after a refused one. A step is
       accepted when it lowers the merit ``|r|``, keeps every hop captured and the last
       rebalanced, and keeps a plan within ``tol`` there. A target is done when
       ``|final x - target| <= tol`` with every hop captured, the last one rebalanced and
       every xi in both bands (else after ``max_iter`` iterations).

    ``launch_duration``: the launch of every hop (s, or "config": the config's 1.6 s), with
    ``table`` (default :func:`launch_table` of that duration); "auto" (default): the
    durations of :data:`PLAN_LAUNCHES` in turn, each later one for the targets the earlier
    ones did not reach (the 1.0-s launch, :data:`LAUNCH_TABLE_1S`, takes 0.6 s less per hop;
    docs/hopper.md measures both). Each plan's ``launch_duration_s`` says which it used.

    ``h``, ``period``: the plant's and the controller's steps (default the config's,
    :func:`jaxbal.robots.hopper2d.simulation_settings`).

    Each later launch starts from ``band`` (the capture band); the sequence's time runs until
    the robot is in ``final_band`` (default :data:`REST_BAND`, at rest) after the last hop.
    The torque limit holds by saturation inside the simulation; the loss of contact in each
    launch is reported, not constrained (as in :func:`jaxbal.optimise.launch.search_launch`).
    Returns the best plan met for each target (``met`` says whether it reached ``tol``;
    ``message`` says why not).
    """
    import numpy as np

    band = CaptureBand() if band is None else band
    bands = [("capture_band", capture_band, 1.0)]
    if time_band is not None:
        bands.append(("time_band", time_band, float(time_weight)))
    for name, b, _ in bands:
        if not (len(b) == 2 and float(b[0]) < float(b[1])):
            raise ValueError(f"{name} = {b} must be (lo, hi) with lo < hi (m)")
    if time_band is not None and not (capture_band[0] <= time_band[0]
                                      and time_band[1] <= capture_band[1]):
        raise ValueError(f"time_band = {time_band} must lie inside capture_band = "
                         f"{capture_band}")
    if not float(time_weight) >= 0:
        raise ValueError(f"time_weight = {time_weight} must be >= 0")
    xs = [check_target(x) for x in np.atleast_1d(np.asarray(targets, dtype=object)).tolist()]
    if not xs:
        raise ValueError("no targets given")
    for name, v in (("tol", tol), ("length_scale", length_scale)):
        if not float(v) > 0:
            raise ValueError(f"{name} = {v} must be positive")

    def say(msg):
        if progress:
            print(f"hop-to: {msg}", flush=True)

    if isinstance(launch_duration, str) and launch_duration == "auto":
        if table is not None:
            raise ValueError("table= is for one launch duration; pass launch_duration too")
        durations = PLAN_LAUNCHES
    else:
        durations = (launch_duration,)
    kw = dict(band=band, final_band=final_band, t_after=t_after, tol=tol, max_iter=max_iter,
              bands=bands, margin=margin, length_scale=length_scale, table=table, say=say,
              h=h, period=period)
    plans: list = [None] * len(xs)
    todo = list(range(len(xs)))
    for d in durations:
        if not todo:
            break
        if len(durations) > 1:
            say(f"{len(todo)} target(s) with a launch of {d:g} s")
        got = _plan_with(params, [xs[i] for i in todo], launch_duration=d, **kw)
        for i, p in zip(todo, got, strict=True):
            if plans[i] is None or isinstance(plans[i], ValueError) or (
                    not isinstance(p, ValueError) and _better(p, plans[i])):
                plans[i] = p
        todo = [i for i in todo if isinstance(plans[i], ValueError) or not plans[i].met]
    bad = [(x, p) for x, p in zip(xs, plans, strict=True) if isinstance(p, ValueError)]
    if bad:
        raise ValueError(f"{len(bad)} of {len(xs)} targets cannot be planned; the first: "
                         f"{bad[0][1]}")
    return plans


#: Launch durations (s) that :func:`plan_batch` tries in turn by default: the 1.0-s launch
#: (0.6 s less per hop), then the config's 1.6 s for the targets it did not reach.
PLAN_LAUNCHES = (1.0, 1.6)


def _better(p: Plan, q: Plan) -> bool:
    """Whether plan ``p`` is better than ``q``: met before not met, at rest before falling,
    then the smaller final error."""
    return (not p.met, not _at_rest(p), abs(p.error_m)) < \
        (not q.met, not _at_rest(q), abs(q.error_m))


def _plan_with(params, xs, *, launch_duration, table, band, final_band, t_after, tol, max_iter,
               bands, margin, length_scale, say, h=None, period=None) -> list:
    """:func:`plan_batch` for one launch duration: a :class:`Plan` per target, or the
    ``ValueError`` saying why no hops of the table reach it."""
    import numpy as np

    from jaxbal.optimise.launch import THESIS_BOX, gauss_newton_step

    d_s = float(_seconds(launch_duration))
    table = launch_table(launch_duration) if table is None else table
    disp = chaining_rows(params, band=band, t_after=t_after, launch_duration=launch_duration,
                         table=table, h=h, period=period)
    say("displacement per hop of the chaining table rows: "
        + ", ".join(f"{table[r][0]} m -> {d:.4f} m" for r, d in disp))
    rows = []
    for x in xs:                    # every target planned, or one line naming those that cannot
        try:
            rows.append(choose_hops(disp, x))
        except ValueError as e:
            rows.append(e)
    fn = make_batch_fn(params, band=band, final_band=final_band, t_after=t_after,
                       launch_duration=launch_duration, h=h, period=period)
    lo, hi = THESIS_BOX
    hop_scale = np.concatenate([0.5 * np.abs(hi - lo), [length_scale]])
    plans: list = [r if isinstance(r, ValueError) else None for r in rows]
    for n, idx in _group([None if isinstance(r, ValueError) else len(r) for r in rows]).items():
        if n is None:
            continue
        seqs = [sequence_settings([np.asarray(table[r][1]) for r in rows[i]],
                                  [table[r][0] for r in rows[i]],
                                  [table[r][2] for r in rows[i]]) for i in idx]
        cur = _batched(seqs)
        tgt = np.asarray([xs[i] for i in idx])
        hist: list = [[] for _ in idx]

        def evaluate(settings, kind, hist=hist, tgt=tgt):
            o, jac = fn(settings)
            o = {k: np.array(v) for k, v in o.items()}
            jac = np.array(jac, float)
            err = o["final_x"] - tgt
            ok = np.all(o["captured"][:, :-1], axis=1) & o["rebalanced"]
            xi = o["xi"]
            r = np.concatenate([err[:, None]] + [w * (xi - np.clip(xi, *b))
                                                 for _, b, w in bands], axis=1)
            for b in range(len(tgt)):
                if kind[b] is not None:
                    hist[b].append({"step": kind[b], "final_x_m": float(o["final_x"][b]),
                                    "error_m": float(err[b]), "feasible": bool(ok[b]),
                                    "xi_m": xi[b].tolist(),
                                    "total_time_s": float(o["total_time"][b])})
            return o, jac, err, ok, r

        o, jac, err, ok, r = evaluate(cur, ["warm start"] * len(idx))
        radius = np.full(len(idx), 0.05)
        iters = np.zeros(len(idx), int)
        stop = np.zeros(len(idx), bool)
        for it in range(1, max_iter + 1):
            done = (ok & (np.abs(err) <= tol) & np.all(r[:, 1:] == 0, axis=1)) | stop
            say(f"{n} hop(s), {len(idx)} target(s): iteration {it - 1}, "
                f"{int(np.sum(ok & (np.abs(err) <= tol)))} within {tol * 1e3:g} mm, "
                f"median |error| {np.median(np.abs(err)) * 1e3:.2f} mm")
            if np.all(done):
                break
            eta = np.array(cur.eta_d, float)
            length = np.array(cur.hop_length, float)
            kinds: list = [None] * len(idx)
            for b in np.flatnonzero(~done):
                J = np.zeros((1 + n * len(bands), 5 * n))
                J[0] = jac[b, 0].reshape(-1)
                # xi outside a band, or within `margin` of its edge: its row (inside, with a
                # zero residual: the step keeps that xi where it is to first order)
                xb = o["xi"][b]
                for j, (_, (lo_b, hi_b), w) in enumerate(bands):
                    near = (xb < lo_b + margin) | (xb > hi_b - margin)
                    for k in np.flatnonzero(near):
                        J[1 + j * n + k, 5 * k:5 * k + 5] = w * jac[b, 1, k]
                if not np.all(np.isfinite(J)):
                    stop[b] = True      # a hop did not land within its horizon: no derivative
                    continue
                step = gauss_newton_step(r[b], J, np.tile(hop_scale, n),
                                         max_step=radius[b]).reshape(n, 5)
                eta[b] += step[:, :4]
                length[b] += step[:, 4]
                iters[b] = it
                kinds[b] = f"Gauss-Newton {it} (radius {radius[b]:g})"
            cand = cur._replace(eta_d=eta, hop_length=length)
            o2, jac2, err2, ok2, r2 = evaluate(cand, kinds)
            for b in range(len(idx)):
                if kinds[b] is None:
                    continue
                met_b = ok[b] and abs(err[b]) <= tol       # a plan met stays met
                if _merit(r2[b]) < _merit(r[b]) and (ok2[b] or not ok[b]) and (
                        not met_b or (ok2[b] and abs(err2[b]) <= tol)):
                    cur = jax.tree_util.tree_map(lambda c, d, b=b: _set_row(c, d, b), cur, cand)
                    for k in o:
                        o[k][b] = o2[k][b]
                    jac[b], err[b], ok[b], r[b] = jac2[b], err2[b], ok2[b], r2[b]
                    radius[b] = min(2 * radius[b], 0.5)
                else:
                    radius[b] *= 0.25
                    stop[b] |= radius[b] < 1e-4
        for b, i in enumerate(idx):
            plans[i] = _make_plan(xs[i], [table[r][0] for r in rows[i]],
                                  jax.tree_util.tree_map(lambda a, b=b: a[b], cur),
                                  {k: v[b] for k, v in o.items()}, float(err[b]), bool(ok[b]),
                                  int(iters[b]), hist[b], tol, bool(stop[b]), d_s)
    return plans


def _merit(r) -> float:
    """Merit of a plan's residuals (m): the Euclidean norm of the final error and of each xi's
    distance from its band."""
    import numpy as np

    return float(np.linalg.norm(r))


def _set_row(c, d, b):
    """``c`` (NumPy, leading batch axis) with row ``b`` taken from ``d``."""
    c = c.copy()
    c[b] = d[b]
    return c


def _make_plan(x, rows, settings, o, err, ok, iterations, history, tol, stopped,
               launch_duration_s) -> Plan:
    """A :class:`Plan` from one target's settings and outcome (``rows``: the table row, as its
    commanded length, each hop came from)."""
    import numpy as np

    n = len(rows)
    met = ok and abs(err) <= tol
    if met:
        msg = f"reached {x:g} m within {abs(err) * 1e3:.2f} mm in {n} hop(s), rebalanced"
    else:
        if not ok:
            why = "a hop was not captured or the last did not rebalance"
        elif stopped:
            why = "no step lowered the residuals any more (trust region below 1e-4)"
        else:
            why = f"not within {tol * 1e3:g} mm after {iterations} iterations"
        msg = f"best plan ends {err * 1e3:+.2f} mm from {x:g} m; {why}"
    return Plan(target_m=x, rows=tuple(float(r) for r in rows),
                hop_lengths=np.asarray(settings.hop_length), etas=np.asarray(settings.eta_d),
                poles=np.asarray(settings.pole_track), final_x_m=float(o["final_x"]),
                error_m=err, rebalanced=bool(o["rebalanced"]), captured=o["captured"],
                t_hop=o["t_hop"], total_time_s=float(o["total_time"]),
                achieved_lengths=o["hop_length"], xi=o["xi"], contact_lost_s=o["contact_lost"],
                iterations=iterations, met=met, history=history, message=msg,
                launch_duration_s=float(launch_duration_s))


def plan(params: hop.HopperParams, target, **kw) -> Plan:
    """One target's :func:`plan_batch` (same keywords)."""
    return plan_batch(params, [check_target(target)], **kw)[0]


def naive_hops(target: float) -> tuple[int, int]:
    """The naive plan's hops for ``target`` (m): ``(N, row)``, the fewest equal hops whose length
    ``target / N`` is at most the table's longest, and the index of the :data:`LAUNCH_TABLE`
    row nearest to ``target / N`` (the lower on a tie)."""
    import math

    x = check_target(target)
    lo, hi = HOP_RANGE
    n = max(1, math.ceil(x / hi - 1e-9))
    if x / n < lo - 0.05:
        raise ValueError(f"target x = {x:g} m: the shortest row of the table ({lo} m) is more "
                         f"than 5 cm longer than the target")
    row = min(range(len(LAUNCH_TABLE)), key=lambda i: (abs(LAUNCH_TABLE[i][0] - x / n), i))
    return n, row


def naive_plan(params: hop.HopperParams, targets, *, t_after: float = T_AFTER,
               launch_duration="config", tol: float = 1e-3, h=None, period=None,
               progress: bool = False) -> list:
    """The plan a user of the single-hop table alone would make, for comparison with
    :func:`plan_batch`: the fewest equal hops whose length ``X / N`` is at most the table's
    longest (0.7 m), each hop the table's row nearest to ``X / N`` (its launch state, launch
    pole and commanded length; not refined), and a full rebalance between hops (the next
    launch waits for :data:`REST_BAND`, as does the end of the sequence). Rows are looked up,
    not interpolated: a launch state between two rows is not one the launch search found, and
    most such states do not rebalance. Targets with the same N run in one vmapped call.
    ``met``: every hop captured, the last rebalanced and the final error within ``tol``.
    Returns one :class:`Plan` per target.
    """
    import numpy as np

    xs = [check_target(x) for x in np.atleast_1d(np.asarray(targets, dtype=object)).tolist()]
    plans: list = [None] * len(xs)
    hops = [naive_hops(x) for x in xs]
    ns = [n for n, _ in hops]
    fn = jax.jit(jax.vmap(lambda s: _outcome(simulate_hops(
        params, s, band=REST_BAND, final_band=REST_BAND, t_after=t_after,
        launch_duration=launch_duration, h=h, period=period))))
    for n, idx in _group(ns).items():
        seqs = []
        for i in idx:
            L, eta, pole = LAUNCH_TABLE[hops[i][1]]
            seqs.append(sequence_settings([np.asarray(eta)] * n, [L] * n, [pole] * n))
        cur = _batched(seqs)
        o = {k: np.asarray(v) for k, v in fn(cur).items()}
        if progress:
            print(f"hop-to (naive): {n} equal hop(s), {len(idx)} target(s) simulated", flush=True)
        for b, i in enumerate(idx):
            ob = {k: v[b] for k, v in o.items()}
            err = float(ob["final_x"]) - xs[i]
            ok = bool(np.all(ob["captured"][:-1]) and ob["rebalanced"])
            plans[i] = _make_plan(xs[i], cur.hop_length[b],
                                  jax.tree_util.tree_map(lambda a, b=b: a[b], cur), ob, err, ok,
                                  0, [], tol, False,
                                  _seconds(launch_duration))
    return plans


def _at_rest(p: Plan) -> bool:
    """Every hop captured and the last rebalanced (the sequence ended with the robot up)."""
    import numpy as np

    return bool(np.all(p.captured[:-1]) and p.rebalanced)


def compare_plans(plans, naive, *, tol: float = 1e-3, level: float = 0.95) -> dict:
    """Summary of :func:`plan_batch` against :func:`naive_plan` on the same targets.

    Shares carry Clopper-Pearson intervals; the time saving is the paired per-target ratio
    ``T_planned / T_naive`` on the targets where both sequences end at rest (a sequence
    whose robot falls has no time to rest), its median with the distribution-free interval of
    :func:`jaxbal.stats.median_interval`, next to the ratio of the two median times. ``tol``:
    the tolerance the plans were made with (m).
    """
    import numpy as np

    from jaxbal import stats

    if len(plans) != len(naive) or any(
            a.target_m != b.target_m for a, b in zip(plans, naive, strict=True)):
        raise ValueError("plans and naive must be for the same targets, in the same order")
    n = len(plans)
    met = np.array([p.met for p in plans])
    err = np.array([abs(p.error_m) for p in plans])
    t = np.array([p.total_time_s for p in plans])
    rest_n = np.array([_at_rest(p) for p in naive])
    err_n = np.array([abs(p.error_m) for p in naive])
    t_n = np.array([p.total_time_s for p in naive])
    both = met & rest_n
    out = {"targets": n, "tol_m": float(tol),
           "reached": int(met.sum()),
           "reached_interval": stats.clopper_pearson_interval(int(met.sum()), n, level),
           "median_abs_error_m": float(np.median(err)),
           "max_abs_error_reached_m": float(err[met].max()) if met.any() else None,
           "median_total_time_s": float(np.median(t[met])) if met.any() else None,
           "hops": {str(k): int(np.sum([len(p.rows) == k for p in plans]))
                    for k in sorted({len(p.rows) for p in plans})},
           "naive_at_rest": int(rest_n.sum()),
           "naive_at_rest_interval": stats.clopper_pearson_interval(int(rest_n.sum()), n, level),
           "naive_within_tol": int(np.sum(rest_n & (err_n <= tol))),
           "naive_within_1cm": int(np.sum(rest_n & (err_n <= 0.01))),
           "naive_median_abs_error_m": float(np.median(err_n[rest_n])) if rest_n.any()
           else None,
           "naive_median_total_time_s": float(np.median(t_n[rest_n])) if rest_n.any()
           else None,
           "both_at_rest": int(both.sum()),
           "not_reached": [{"target_m": p.target_m, "why": p.message} for p in plans
                           if not p.met],
           "naive_fell": [p.target_m for p in naive if not _at_rest(p)]}
    if both.any():
        ratio = t[both] / t_n[both]
        out.update({
            "time_ratio_median": float(np.median(ratio)),
            "time_ratio_median_interval": stats.median_interval(ratio, level)
            if both.sum() > 5 else None,
            "median_time_both_s": float(np.median(t[both])),
            "naive_median_time_both_s": float(np.median(t_n[both])),
            "ratio_of_median_times_both": float(np.median(t[both]) / np.median(t_n[both])),
            "time_saving_median": float(1 - np.median(ratio))})
    return out


def batch_figure(plans, naive, summary):
    """Figure: final error and total time against the target, :func:`plan_batch`'s and
    :func:`naive_plan`'s (hollow: the naive sequence fell or never came to rest). A
    ``matplotlib.figure.Figure`` outside pyplot (no backend chosen, nothing left open)."""
    import numpy as np
    from matplotlib.figure import Figure

    x = np.array([p.target_m for p in plans])
    fig = Figure(figsize=(8, 6.5))
    axs = fig.subplots(2, 1, sharex=True)
    for pls, name, m in ((plans, "planned (refined, capture band)", "o"),
                         (naive, "naive (equal table hops, full rebalance)", "s")):
        err = np.array([abs(p.error_m) for p in pls]) * 1e3
        rest = np.array([_at_rest(p) for p in pls])
        t = np.array([p.total_time_s for p in pls])
        for ok, face in ((rest, None), (~rest, "none")):
            if np.any(ok):
                kw = {"facecolors": face} if face else {}
                lab = name if face is None else f"{name.split(' ')[0]}: fell or never at rest"
                axs[0].scatter(x[ok], np.maximum(err[ok], 1e-3), marker=m, s=18, label=lab,
                               **kw, edgecolors=None if face is None else "grey")
                if face is None:
                    axs[1].scatter(x[ok], t[ok], marker=m, s=18, label=name)
    ld = np.array([p.launch_duration_s for p in plans])
    other = ld > ld.min() + 1e-9          # planned with a later launch of PLAN_LAUNCHES
    if np.any(other):
        t = np.array([p.total_time_s for p in plans])
        axs[1].scatter(x[other], t[other], marker="o", s=70, facecolors="none",
                       edgecolors="C3", label=f"planned with a {ld.max():g}-s launch "
                       f"({ld.min():g} s did not reach it)")
    axs[0].axhline(summary["tol_m"] * 1e3, color="k", ls="--", lw=0.8, label="tolerance")
    axs[0].set_yscale("log")
    axs[0].set_ylabel("|final x - target| (mm)")
    ne = summary["naive_median_abs_error_m"]
    axs[0].set_title(f"{summary['reached']} of {summary['targets']} targets reached; median "
                     f"|error| {summary['median_abs_error_m'] * 1e3:.2f} mm (naive, at rest: "
                     + ("none" if ne is None else f"{ne * 1e3:.0f} mm")
                     + f"; {summary['naive_at_rest']} at rest)", fontsize=10)
    axs[1].set_ylabel("total time to rest (s)")
    axs[1].set_xlabel("target x (m)")
    return finish_axes(fig, axs, fontsize=7)


def finish_axes(fig, axs, fontsize=8):
    """A light grid and a legend on every axis of ``fig``, then a tight layout; returns ``fig``."""
    for a in axs:
        a.grid(alpha=0.3)
        a.legend(fontsize=fontsize)
    fig.tight_layout()
    return fig
