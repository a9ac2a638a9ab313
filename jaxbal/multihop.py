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
           "LAUNCH_TABLE", "HOP_RANGE", "warm_start", "sequence_settings", "MAX_TARGET", "Plan",
           "check_target", "make_sequence_fn", "chaining_rows", "choose_hops", "plan"]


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


# --------------------------------------------------------------------------- planning

#: Farthest target :func:`plan` accepts (m).
MAX_TARGET = 20.0


class Plan(NamedTuple):
    """A planned hop sequence and its simulated outcome (NumPy values)."""

    target_m: float
    rows: tuple                 # the table row (commanded L_H) each hop was warm-started from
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


def make_sequence_fn(params: hop.HopperParams, n_hops: int, *,
                     band: CaptureBand | None = None, t_after: float = 3.0):
    """Jitted ``outcome(settings)`` and ``both(settings) -> (outcome, d r / d etas)``.

    ``r = (final foot x, xi_1, ..., xi_N)``: the final foot position and each hop's landing
    capture error (:func:`jaxbal.hopsim.landing_capture_error`); the Jacobian, ``(N + 1) x 4N``
    in the launch states, is forward mode through the whole sequence.
    """
    band = CaptureBand() if band is None else band

    def outcome(settings):
        r = simulate_hops(params, settings, band=band, t_after=t_after)
        s = r.summary
        return {"final_x": r.final.q[0], "xi": s["landing_capture_error_m"],
                "rebalanced": s["rebalanced"][-1] & jnp.all(r.launched),
                "captured": r.captured, "launched": r.launched, "t_hop": r.t_hop,
                "total_time": r.total_time_s, "hop_length": s["hop_length_m"],
                "contact_lost": s["contact_lost_in_launch_s"]}

    def both(settings):
        def res(etas):
            o = outcome(settings._replace(eta_d=etas))
            return jnp.concatenate([o["final_x"][None], o["xi"]]), o

        jac, o = jax.jacfwd(res, has_aux=True)(settings.eta_d)
        return o, jac.reshape(jac.shape[0], -1)

    return jax.jit(outcome), jax.jit(both)


def chaining_rows(params: hop.HopperParams, *, band: CaptureBand | None = None,
                  t_after: float = 3.0):
    """The rows of :data:`LAUNCH_TABLE` that chain, and their displacement per hop.

    Each row runs twice in a row (one vmapped two-hop sequence per row). A row chains when
    the robot enters the band after the first hop and the second hop, launched from there,
    rebalances; its displacement is the first hop's final foot position (hop length plus
    slip). Returns ``[(row index, displacement m), ...]``.
    """
    import numpy as np

    band = CaptureBand() if band is None else band
    seqs = [sequence_settings([np.asarray(e)] * 2, [L] * 2, [p] * 2) for L, e, p in LAUNCH_TABLE]
    batch = jax.tree_util.tree_map(lambda *a: jnp.stack(a), *seqs)
    r = jax.jit(jax.vmap(lambda s: simulate_hops(params, s, band=band, t_after=t_after)))(batch)
    ok = np.asarray(r.captured[:, 0]) & np.asarray(r.summary["rebalanced"][:, 1])
    x1 = np.asarray(r.summary["final_foot_x_m"][:, 0])
    return [(i, float(x1[i])) for i in range(len(LAUNCH_TABLE)) if ok[i]]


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


def plan(params: hop.HopperParams, target, *, band: CaptureBand | None = None,
         t_after: float = 3.0, tol: float = 1e-3, max_iter: int = 8,
         capture_band=(-0.03, 0.02), progress: bool = False) -> Plan:
    """Hops from rest at x = 0 to rest at ``target`` (m).

    1. The table's launch states that chain (:func:`chaining_rows`) and their displacement
       per hop (hop length plus slip).
    2. The fewest hops, each from one of those rows, whose displacements add up to within
       5 cm of the target (:func:`choose_hops`): fewer hops, less time.
    3. All launch states refined together: Gauss-Newton on ``r = (final x - target, distance
       of each xi_k from capture_band)`` with the Jacobian through the whole sequence
       (:func:`make_sequence_fn`; minimum-norm step in the launch states scaled by the thesis
       box, :func:`jaxbal.optimise.launch.gauss_newton_step`; a trust region that grows after
       an accepted step and shrinks after a refused one). A step is accepted when it lowers
       ``sum |r|`` and keeps every hop captured and the last rebalanced. It stops when
       ``|final x - target| <= tol`` with every hop captured and the last one rebalanced.

    The torque limit holds by saturation inside the simulation; the loss of contact in each
    launch is reported, not constrained (as in :func:`jaxbal.optimise.launch.search_launch`).
    Returns the best plan met (``met`` says whether it reached ``tol``).
    """
    import numpy as np

    from jaxbal.optimise.launch import THESIS_BOX, gauss_newton_step

    band = CaptureBand() if band is None else band
    x = check_target(target)

    def say(msg):
        if progress:
            print(f"hop-to {x:g} m: {msg}", flush=True)

    disp = chaining_rows(params, band=band, t_after=t_after)
    say("displacement per hop of the chaining table rows: "
        + ", ".join(f"{LAUNCH_TABLE[r][0]} m -> {d:.4f} m" for r, d in disp))
    rows = choose_hops(disp, x)
    n = len(rows)
    say(f"{n} hop(s) from the rows {[LAUNCH_TABLE[r][0] for r in rows]}")
    settings = sequence_settings([np.asarray(LAUNCH_TABLE[r][1]) for r in rows],
                                 [LAUNCH_TABLE[r][0] for r in rows],
                                 [LAUNCH_TABLE[r][2] for r in rows])
    _, both = make_sequence_fn(params, n, band=band, t_after=t_after)
    history = []

    def evaluate(s, kind):
        o, jac = both(s)
        o = {k: np.asarray(v) for k, v in o.items()}
        err = float(o["final_x"]) - x
        ok = bool(np.all(o["captured"][:-1]) and o["rebalanced"])
        xi = o["xi"]
        r = np.concatenate([[err], xi - np.clip(xi, *capture_band)])
        history.append({"step": kind, "final_x_m": float(o["final_x"]), "error_m": err,
                        "feasible": ok, "xi_m": xi.tolist(),
                        "total_time_s": float(o["total_time"])})
        say(f"{kind}: final x {float(o['final_x']):.5f} m (error {err * 1e3:+.2f} mm), "
            f"every hop captured and the last rebalanced: {ok}")
        return o, np.asarray(jac, float), err, ok, r

    cur = (settings, *evaluate(settings, "warm start"))
    lo, hi = THESIS_BOX
    scale = np.tile(0.5 * np.abs(hi - lo), n)
    radius, it = 0.05, 0
    while it < max_iter:
        settings, o, jac, err, ok, r = cur
        if ok and abs(err) <= tol:
            break
        it += 1
        J = jac.copy()
        xi = o["xi"]
        J[1:][(xi >= capture_band[0]) & (xi <= capture_band[1])] = 0.0
        if not np.all(np.isfinite(J)):
            say("no derivative (a hop did not land within its horizon): stopping")
            break
        step = gauss_newton_step(r, J, scale, max_step=radius)
        cand = settings._replace(eta_d=settings.eta_d + step.reshape(n, 4))
        new = (cand, *evaluate(cand, f"Gauss-Newton {it} (radius {radius:g})"))
        if np.sum(np.abs(new[5])) < np.sum(np.abs(r)) and (new[4] or not ok):
            cur = new
            radius = min(2 * radius, 0.5)
        else:
            radius *= 0.25
            if radius < 1e-4:
                break
    settings, o, jac, err, ok, r = cur
    met = ok and abs(err) <= tol
    if met:
        msg = f"reached {x:g} m within {abs(err) * 1e3:.2f} mm in {n} hop(s), rebalanced"
    else:
        msg = (f"best plan ends {err * 1e3:+.2f} mm from {x:g} m"
               + ("" if ok else "; a hop was not captured or the last did not rebalance"))
    return Plan(target_m=x, rows=tuple(LAUNCH_TABLE[r_][0] for r_ in rows),
                hop_lengths=np.asarray(settings.hop_length), etas=np.asarray(settings.eta_d),
                poles=np.asarray(settings.pole_track), final_x_m=float(o["final_x"]),
                error_m=err, rebalanced=bool(o["rebalanced"]), captured=o["captured"],
                t_hop=o["t_hop"], total_time_s=float(o["total_time"]),
                achieved_lengths=o["hop_length"], xi=o["xi"], contact_lost_s=o["contact_lost"],
                iterations=it, met=met, history=history, message=msg)
