"""Swivel-gain search for the 3D balancer's bend–swivel controller (thesis §5.5, future work).

The thesis tuned the swivel gains k1…k4 of (5.35) by hand. Here they are searched for on a
batch of scenarios simulated together (:func:`simulate_batch`):

* the three straightening motions of Table 5.3,
* random tilted, bent, slightly unbalanced stationary starts (straightening),
* rotating ramps of the robot-plane command from a crouched balanced configuration.

The cost (:func:`batch_cost`) is the time average, over the batch, of
``gamma^2 + (X_err / x_scale)^2 + (psi - psi_d)^2 + w_tau |tau|^2`` plus, for the ramps,
``w_theta wrap(theta - theta_d)^2`` (without a tracking term the cheapest way to avoid bend
disturbance would be not to rotate at all). The magnitudes are optimised in log space with the
signs of the starting set fixed. A diverged scenario costs a fixed penalty (see
:func:`batch_cost`).

Two searches: :func:`optimise_swivel`, Adam (optax) with forward-mode gradients of the batch
cost or of a capped-lean cost, and :func:`search_swivel`, Nelder–Mead on :func:`sweep_cost`
(the batch cost plus the time spent outside the upright band, i.e. what the robustness sweep
measures) over a large batch of random starts. Only the second improves the robustness sweep:
the sweep's failures are all rollouts whose knee folds to ψ ≈ 180° (a singular configuration of
the double-Cardan knee, where the state blows up), a jump of the cost that gradients do not see.
:func:`search_swivel` also searches a tilt schedule
(:class:`~jaxbal.control.bend_swivel.ScheduledSwivel`: k1…k3 of its near and far sets), which is
what beats the hand-tuned set on both the batch cost and the robustness sweep
(``jaxbal tune-swivel --schedule LO HI``; docs/balancer3d.md).

:func:`robustness` simulates any number of gain sets on the same random initial conditions
(success rate and settling time to the upright configuration), so that two sets are compared in
one run. The CLI verb ``jaxbal tune-swivel`` (``jaxbal.cli.balancer3d``) drives all of this.
"""

from __future__ import annotations

import math
from typing import NamedTuple, Sequence

import jax
import jax.numpy as jnp
import numpy as np
import optax

from jaxbal import logs, parallel, stats
from jaxbal.control import bend_swivel as bs
from jaxbal.robots import balancer3d as b3
from jaxbal.sim import Balancer3DRun, simulate_balancer3d, simulate_balancer3d_batch
from jaxbal.stats import mcnemar_exact_p  # noqa: F401  (kept as a name of this module)

__all__ = [
    "TABLE_5_3",
    "Scenario",
    "CostWeights",
    "table53_initial",
    "draw_starts",
    "scenario_batch",
    "simulate",
    "simulate_batch",
    "batch_cost",
    "optimise_swivel",
    "sweep_cost",
    "search_swivel",
    "upright_error",
    "robustness",
    "paired_outcomes",
]

#: Table 5.3: (psi, gamma, X_err) and the q2…q5 columns (q1 = 0) of the straightening motions.
TABLE_5_3 = (
    {"psi_deg": 90.0, "gamma_deg": 15.0, "x_err": 0.0, "q": (-0.4034, -0.1829, 0.7158, 0.7131)},
    {"psi_deg": 90.0, "gamma_deg": 5.0, "x_err": 0.05, "q": (-0.3485, -0.4810, 0.7183, 0.7015)},
    {"psi_deg": 120.0, "gamma_deg": 45.0, "x_err": 0.0, "q": (-0.8490, 0.1124, 0.9998, 0.7789)},
)


class Scenario(NamedTuple):
    """One simulated case (every field an array, so a batch is a Scenario of stacked arrays)."""

    y0: jax.Array        # initial coordinates (5,), at rest
    psi_d: jax.Array     # bend command (constant)
    theta_d0: jax.Array  # robot-plane command at t = 0
    rate: jax.Array      # d theta_d / dt (rotating ramp; 0 for straightening)
    theta_on: jax.Array  # 1: plane command in use ((5.35), tracking cost); 0: (5.34), k4 off


class CostWeights(NamedTuple):
    x_scale: float = 0.05
    w_tau: float = 0.01
    w_theta: float = 1.0
    penalty: float = 10.0  # cost of a diverged scenario (a fall), with zero gradient
    lean_cap: float = 1.0  # rad: lean at which the "lean" objective saturates (a fall)


def table53_initial() -> jax.Array:
    """The three initial configurations of Table 5.3 (rows of y = (q1, ..., q5), q1 = 0)."""
    return jnp.array([(0.0,) + row["q"] for row in TABLE_5_3])


def _straighten(y0) -> Scenario:
    z = jnp.zeros(y0.shape[:-1])
    return Scenario(y0=y0, psi_d=z, theta_d0=z, rate=z, theta_on=z)


def draw_starts(n: int, seed: int, psi_max_deg: float = 130.0, gamma_max_deg: float = 45.0,
                x_max: float = 0.05) -> dict:
    """Random stationary starts: psi ~ U(0, psi_max), gamma ~ U(-gamma_max, gamma_max),
    X_err ~ U(-x_max, x_max), theta ~ U(-pi, pi) (the robustness sweep's distribution)."""
    rng = np.random.default_rng(seed)
    return {
        "psi": np.radians(rng.uniform(0.0, psi_max_deg, n)),
        "gamma": np.radians(rng.uniform(-gamma_max_deg, gamma_max_deg, n)),
        "x_err": rng.uniform(-x_max, x_max, n),
        "theta": rng.uniform(-np.pi, np.pi, n),
    }


def scenario_batch(p: b3.Params, seed: int = 0, n_random: int = 12,
                   rates: Sequence[float] = (0.2, 0.5)) -> Scenario:
    """The optimisation batch: Table 5.3, ``n_random`` random stationary starts, and ramps.

    Random starts come from :func:`draw_starts` (the robustness sweep's distribution, with its
    own seed), built with :func:`jaxbal.robots.balancer3d.q_from_plane`. Ramps start crouched
    and balanced (psi = pi/2, gamma = X_err = 0, theta = 0) with ``theta_d = rate t``.
    """
    d = draw_starts(n_random, seed)
    psi, gam, xe, th = d["psi"], d["gamma"], d["x_err"], d["theta"]
    inv = jax.vmap(lambda a, b, c, d: b3.q_from_plane(p, a, b, c, d))
    y_rand = inv(jnp.asarray(psi), jnp.asarray(gam), jnp.asarray(xe), jnp.asarray(th))
    straight = _straighten(jnp.concatenate([table53_initial(), y_rand]))
    n_r = len(rates)
    y_c = b3.q_from_plane(p, jnp.pi / 2, 0.0, 0.0, 0.0)
    ramps = Scenario(y0=jnp.tile(y_c, (n_r, 1)), psi_d=jnp.full(n_r, jnp.pi / 2),
                     theta_d0=jnp.zeros(n_r), rate=jnp.asarray(rates, dtype=float),
                     theta_on=jnp.ones(n_r))
    return jax.tree_util.tree_map(lambda a, b: jnp.concatenate([a, b]), straight, ramps)


#: A closed-loop run of :func:`simulate` (:class:`jaxbal.sim.Balancer3DRun`).
Sim = Balancer3DRun


def simulate(p: b3.Params, gains: bs.SwivelGains, sc: Scenario, *, dt: float, T: float,
             save_every: int = 1, pole: float = 7.0) -> Sim:
    """One closed-loop rollout of scenario ``sc`` (traceable; vmap it over a batch):
    :func:`jaxbal.sim.simulate_balancer3d` with the bend–swivel controller and the scenario's
    constant bend and plane-angle ramp.

    Straightening scenarios (``theta_on = 0``) use (5.34), i.e. ``k4 = 0``: the robot plane is
    undefined at the upright target, so a plane command there makes no sense.
    """
    ctrl, command = _closed_loop(p, gains, sc.psi_d, sc.theta_d0, sc.rate, sc.theta_on, pole)
    return simulate_balancer3d(p, ctrl, command, sc.y0, dt=dt, T=T, save_every=save_every)


def _closed_loop(p, gains, psi_d, theta_d0, rate, theta_on, pole):
    """The bend–swivel controller of a scenario (or of a batch of them, per-run arrays) and its
    command: constant bend, plane angle ``theta_d0 + rate t``, ``k4 = 0`` unless ``theta_on``."""
    ctrl = bs.bend_swivel_controller(p, bs.without_plane_term(gains, theta_on), pole)

    def command(t):
        z = jnp.zeros_like(t)
        return bs.Command3D(psi_d + z, z, theta_d0 + rate * t, rate + z)

    return ctrl, command


def simulate_batch(p: b3.Params, gains: bs.SwivelGains, batch: Scenario, *, dt: float, T: float,
                   save_every: int = 1, pole: float = 7.0) -> Sim:
    """:func:`simulate` for every scenario of ``batch`` (each field with a leading batch axis):
    the :class:`~jaxbal.sim.Balancer3DRun` of ``jax.vmap(simulate)`` over it, to rounding, from
    :func:`jaxbal.sim.simulate_balancer3d_batch` (the batch as the last axis of one state, which
    the CPU runs faster than ``vmap``). The searches, costs and the robustness sweep use it."""
    y0 = jnp.asarray(batch.y0)
    if y0.ndim != 2:
        raise ValueError(f"batch.y0 must have shape (B, 5), got {y0.shape}")
    n = y0.shape[0]
    par = [jnp.broadcast_to(jnp.asarray(x, dtype=jnp.result_type(float)), (n,))
           for x in (batch.psi_d, batch.theta_d0, batch.rate, batch.theta_on)]
    ctrl, command = _closed_loop(p, gains, *par, pole)
    return simulate_balancer3d_batch(p, ctrl, command, y0, dt=dt, T=T, save_every=save_every)


def _default_cost(s: Sim, sc: Scenario, w: CostWeights):
    """The default cost of rollout ``s`` and the mask of its finite, pre-divergence samples."""
    pl = s.plane
    integrand = (pl.gamma**2 + (pl.x_err / w.x_scale) ** 2 + (pl.psi - sc.psi_d) ** 2
                 + w.w_tau * jnp.sum(s.tau**2, -1)
                 + sc.theta_on * w.w_theta * bs.wrap(pl.theta - s.theta_d) ** 2)
    # samples after a divergence are NaN: count them at the penalty rate, keep the (finite,
    # differentiable) cost of the fall before it, so the gradient sees the robot falling
    # (each sample's cost is capped at the penalty: a fall is no worse than a divergence)
    ok = jnp.isfinite(integrand) & (s.ts < s.t_diverged)
    n = integrand.shape[0]
    capped = jnp.minimum(jnp.where(ok, integrand, 0.0), w.penalty)
    c = (jnp.sum(capped) + w.penalty * jnp.sum(~ok)) / n
    return c, ok


def _run_cost(s: Sim, sc: Scenario, w: CostWeights):
    return _default_cost(s, sc, w)[0], s.diverged


def _run_lean_cost(s: Sim, sc: Scenario, w: CostWeights):
    """Robustness-minded cost: the time average of min(lean, cap)^2 / cap^2 with ``lean`` the
    larger angle of either link from the vertical (:func:`upright_error`), plus the wrapped plane
    tracking error on the ramps. A fall saturates at 1 per sample; delaying or preventing it
    lowers the cost, so the gradient of a falling scenario points the right way."""
    lean = jax.vmap(upright_error)(s.y)
    cap = w.lean_cap
    ok = jnp.isfinite(lean) & (s.ts < s.t_diverged)
    lean_c = jnp.where(ok, jnp.minimum(jnp.where(ok, lean, 0.0), cap), cap)
    track = jnp.where(ok, bs.wrap(jnp.where(ok, s.plane.theta, 0.0) - s.theta_d) ** 2, 1.0)
    lean_target = jnp.where(sc.theta_on > 0, 0.0, 1.0)  # ramps: lean is the crouch, not a fall
    c = jnp.mean(lean_target * (lean_c / cap) ** 2 + sc.theta_on * w.w_theta * track)
    return c, s.diverged


def batch_cost(p: b3.Params, gains: bs.SwivelGains, batch: Scenario, *, dt: float = 2e-3,
               T: float = 3.0, save_every: int = 5, weights: CostWeights | None = None):
    """Mean over the batch of each scenario's time-averaged cost.

    A diverged scenario (the rollout's state became non-finite: the robot fell) costs ``weights.penalty`` with zero gradient (forward mode picks
    the constant's tangent, so the NaNs of the failed rollout do not leak into the gradient).
    Returns ``(mean cost, per-scenario costs, per-scenario diverged flags)``.
    """
    weights = CostWeights() if weights is None else weights
    s = simulate_batch(p, gains, batch, dt=dt, T=T, save_every=save_every)
    per, bad = jax.vmap(lambda si, sc: _run_cost(si, sc, weights))(s, batch)
    return jnp.mean(per), per, bad


def optimise_swivel(p: b3.Params, start, batch: Scenario, *, steps: int = 20,
                    lr: float = 0.1, dt: float = 2e-3, T: float = 3.0, save_every: int = 5,
                    weights: CostWeights | None = None, log=None, objective: str = "default"):
    """Adam on ``log |k_i|`` (signs of ``start`` kept) with forward-mode gradients.

    ``start`` is a :class:`~jaxbal.control.bend_swivel.SwivelGains` or a
    :class:`~jaxbal.control.bend_swivel.ScheduledSwivel` (then k1…k3 of its near and far sets
    are optimised, as in :func:`search_swivel`).

    The gradient is the batch mean of per-scenario gradients, leaving out (and counting, in the
    log) scenarios that fell or whose gradient is not finite. A step that raises the full cost
    (falls included) is undone and the learning rate halved, so the cost never increases.

    Returns ``(best gains, history)`` where history lists ``(step, cost, gains)``; the best set
    seen (lowest finite cost) is returned, never a diverged one. ``log`` (a callable taking a
    string; default: the ``jaxbal`` logger at INFO) receives one line per step.
    """
    log = log or logs.get(__name__).info
    w0, to_gains = _search_vector(start)
    w0 = jnp.asarray(w0)

    weights = CostWeights() if weights is None else weights

    if objective not in ("default", "lean"):
        raise ValueError(f"unknown objective {objective!r} (known: default, lean)")
    if not (math.isfinite(lr) and lr > 0):
        raise ValueError(f"optimise_swivel: lr must be a positive finite number, got {lr!r}")
    if not (isinstance(steps, int) and steps >= 1):
        raise ValueError(f"optimise_swivel: steps must be a positive integer, got {steps!r}")
    cost_fn = _run_cost if objective == "default" else _run_lean_cost

    def costs(w):
        # one batched rollout: per-scenario costs, and the fall flags (the lean objective keeps
        # the gradients of falling scenarios)
        s = simulate_batch(p, to_gains(w), batch, dt=dt, T=T, save_every=save_every)
        c, fell = jax.vmap(lambda si, sc: cost_fn(si, sc, weights))(s, batch)
        return c, (c, fell & (objective == "default"))

    def val_grad_fn(w):
        # per-scenario forward-mode gradients (the costs are computed in the same pass);
        # scenarios that fell are constants here (their pre-fall cost would reward falling
        # differently, not falling less), as are any whose tangents blew up (a violent fall
        # can overflow them before the state itself)
        g, (c, fell) = jax.jacfwd(costs, has_aux=True)(w)
        use = jnp.all(jnp.isfinite(g), axis=1) & ~fell
        g = jnp.where(use[:, None], g, 0.0)
        return jnp.mean(c), jnp.mean(g, axis=0), jnp.sum(~use)

    val_grad = jax.jit(val_grad_fn)
    opt = optax.adam(lr)
    state = opt.init(w0)
    w = w0
    best_w, best_c, best_g = w0, float("inf"), jnp.zeros_like(w0)
    history = []
    for i in range(steps):
        c, g, n_bad = val_grad(w)
        c = float(c)
        rec = _gains_record(jax.tree_util.tree_map(float, to_gains(w)))
        history.append((i, c, rec))
        if log:
            log(f"  step {i:3d}: cost {c:.6g}  gains {rec}"
                f"  ({int(n_bad)} scenario gradients left out, lr {lr:.3g})")
        if not np.isfinite(c) or not np.all(np.isfinite(np.asarray(g))) or c > best_c:
            # monotone on the full cost (falls included): back to the best point with a
            # halved learning rate
            lr = 0.5 * lr
            opt = optax.adam(lr)
            state = opt.init(best_w)
            w = best_w
            g = best_g
        else:
            best_c, best_w, best_g = c, w, g
        upd, state = opt.update(g, state, w)
        w = optax.apply_updates(w, upd)
    return jax.tree_util.tree_map(jnp.asarray, to_gains(best_w)), history


def _run_costs(s: Sim, sc: Scenario, w: CostWeights, band):
    """One rollout, two costs: the default cost (:func:`batch_cost`) and the fraction of the
    samples at which the upright error (:func:`upright_error`) is outside ``band`` (a sample
    after a divergence counts as outside)."""
    c, ok = _default_cost(s, sc, w)
    err = jax.vmap(upright_error)(s.y)
    outside = jnp.mean(~(ok & (err <= band)))
    return c, outside, s.diverged


def sweep_cost(p: b3.Params, gains: bs.SwivelGains, batch: Scenario, *, dt: float = 2e-3,
               T: float = 3.0, save_every: int = 5, weights: CostWeights | None = None,
               band_deg: float = 2.0, w_settle: float = 10.0):
    """The cost that :func:`search_swivel` minimises: what the acceptance check compares, on the
    training batch.

    ``J = batch cost`` (:func:`batch_cost`, the mean default cost, falls at the penalty rate)
    ``+ w_settle * mean over the straightening scenarios of the fraction of [0, T] spent outside
    the band``. The second term is the robustness sweep's measure (:func:`robustness`) in one
    number: a start that settles at ``t_s`` scores about ``t_s / T``, one that falls (or never
    settles) scores 1, so it rewards a higher success rate and a shorter settling time.
    Ramps (``theta_on = 1``) are crouched on purpose and do not enter the second term.

    Returns ``(J, batch cost, settle term, per-scenario diverged flags)``.
    """
    weights = CostWeights() if weights is None else weights
    band = jnp.radians(band_deg)
    s = simulate_batch(p, gains, batch, dt=dt, T=T, save_every=save_every)
    c, out, bad = jax.vmap(lambda si, sc: _run_costs(si, sc, weights, band))(s, batch)
    straight = 1.0 - batch.theta_on
    settle = jnp.sum(straight * out) / jnp.maximum(jnp.sum(straight), 1.0)
    return jnp.mean(c) + w_settle * settle, jnp.mean(c), settle, bad


def _search_vector(start):
    """``(w0, to_gains)`` for :func:`search_swivel`: the searched vector is ``log |k|`` of k1, k2,
    k3, k4 for constant gains, and of the ``near`` and ``far`` sets' k1, k2, k3 for a
    :class:`~jaxbal.control.bend_swivel.ScheduledSwivel` (its k4s and blend edges are kept:
    k4 does not act in straightening, and the edges are a design choice, not a gain). Signs are
    those of ``start``. ``to_gains`` is traceable."""
    if isinstance(start, bs.ScheduledSwivel):
        k = np.array([float(x) for x in (*start.near[:3], *start.far[:3])])
        if np.any(k == 0.0):
            raise ValueError(f"search_swivel: schedule gains must be non-zero, got {k.tolist()}")
        signs = np.sign(k)

        def to_gains(w):
            g = jnp.asarray(signs) * jnp.exp(w)
            return start._replace(near=bs.SwivelGains(*g[:3], start.near.k4),
                                  far=bs.SwivelGains(*g[3:], start.far.k4))
        return np.log(np.abs(k)), to_gains
    k = np.array([float(x) for x in start])
    if np.any(k == 0.0):
        raise ValueError(f"search_swivel: gains must be non-zero (searched in log|k|), got "
                         f"{k.tolist()}")
    signs = np.sign(k)

    def to_gains(w):
        return bs.SwivelGains(*(jnp.asarray(signs) * jnp.exp(w)))
    return np.log(np.abs(k)), to_gains


def search_swivel(p: b3.Params, start, batch: Scenario, *, steps: int = 25,
                  simplex: float = 0.3, dt: float = 2e-3, T: float = 3.0, save_every: int = 5,
                  weights: CostWeights | None = None, band_deg: float = 2.0,
                  w_settle: float = 10.0, log=None):
    """Derivative-free search (Nelder–Mead on ``log |k_i|``, signs of ``start`` kept) of
    :func:`sweep_cost` over ``batch``.

    Gradients cannot see the falls that decide the robustness sweep (a fall is a jump of the
    cost, and the trajectories just before one pass the folded knee, ψ → 180°, where the
    tangents blow up), so the search compares cost values only. Each evaluation is one jitted,
    vmapped simulation of the whole batch. The initial simplex is ``start`` and ``start`` with
    one ``log |k_i|`` raised by ``simplex``; each of ``steps`` iterations costs one to six
    evaluations (one to eight for a schedule). The best point never gets worse.

    ``start`` is a :class:`~jaxbal.control.bend_swivel.SwivelGains` (four searched gains) or a
    :class:`~jaxbal.control.bend_swivel.ScheduledSwivel` (the six gains k1…k3 of its near and
    far sets; see :func:`_search_vector`).

    Returns ``(best gains, history)`` (same type as ``start``); history lists ``(iteration,
    best cost, best gains)`` with the gains as in :func:`_gains_record`.
    """
    log = log or logs.get(__name__).info
    if steps < 0 or not (simplex > 0 and math.isfinite(simplex)):
        raise ValueError(f"search_swivel: steps = {steps} must be >= 0 and simplex = {simplex} "
                         "positive")
    w0, to_gains = _search_vector(start)

    jcost = jax.jit(lambda w: sweep_cost(p, to_gains(w), batch, dt=dt, T=T,
                                         save_every=save_every, weights=weights,
                                         band_deg=band_deg, w_settle=w_settle)[0])
    n_eval = [0]

    def f(w):
        n_eval[0] += 1
        c = float(jcost(jnp.asarray(w)))
        return c if np.isfinite(c) else float("inf")

    def rec(w):
        return _gains_record(jax.tree_util.tree_map(float, to_gains(jnp.asarray(w))))

    dim = w0.size
    X = [w0] + [w0 + simplex * np.eye(dim)[i] for i in range(dim)]
    F = [f(x) for x in X]
    history = []
    for it in range(steps):
        order = np.argsort(F, kind="stable")
        X, F = [X[i] for i in order], [F[i] for i in order]
        history.append((it, F[0], rec(X[0])))
        if log:
            log(f"  iteration {it:3d}: cost {F[0]:.6g}  gains {rec(X[0])}  ({n_eval[0]} "
                "evaluations)")
        xc = np.mean(X[:-1], axis=0)
        xr = xc + (xc - X[-1])
        fr = f(xr)
        if fr < F[0]:
            xe = xc + 2.0 * (xc - X[-1])
            fe = f(xe)
            X[-1], F[-1] = (xe, fe) if fe < fr else (xr, fr)
        elif fr < F[-2]:
            X[-1], F[-1] = xr, fr
        else:
            xk = xc + 0.5 * ((xr if fr < F[-1] else X[-1]) - xc)
            fk = f(xk)
            if fk < min(fr, F[-1]):
                X[-1], F[-1] = xk, fk
            else:  # shrink towards the best point
                X = [X[0]] + [X[0] + 0.5 * (x - X[0]) for x in X[1:]]
                F = [F[0]] + [f(x) for x in X[1:]]
    i = int(np.argmin(F))
    history.append((steps, F[i], rec(X[i])))
    best = jax.tree_util.tree_map(jnp.asarray, to_gains(jnp.asarray(X[i])))
    return best, history


def paired_outcomes(success, settle, success_ref, settle_ref) -> dict:
    """Compare two gain sets on the same draws (outputs of :func:`robustness`).

    Returns the number of draws only this set recovers (``only_this``) and only the reference
    does (``only_ref``), the exact (binomial) McNemar p-value for those discordant counts
    (:func:`jaxbal.stats.mcnemar`: the two-sided probability that the difference in success
    rate is sampling noise of the draws), and the median and mean settling-time difference on the draws
    both recover (a paired comparison: the medians of each set's own successes are over
    different draws, so a set that recovers harder starts is charged for their slower settling).
    """
    success, success_ref = np.asarray(success, bool), np.asarray(success_ref, bool)
    if success.shape != success_ref.shape:
        raise ValueError(f"success {success.shape} and success_ref {success_ref.shape}: "
                         "the two sets must be evaluated on the same draws")
    test = stats.mcnemar(success, success_ref)
    both = success & success_ref
    d = np.asarray(settle)[both] - np.asarray(settle_ref)[both]
    return {"only_this": test.only_first, "only_ref": test.only_second, "mcnemar_p": test.p_value,
            "settle_diff_median_s": float(np.median(d)) if both.any() else float("nan"),
            "settle_diff_mean_s": float(np.mean(d)) if both.any() else float("nan")}


def _gains_record(gains):
    """``[k1, k2, k3, k4]``, or for a :class:`~jaxbal.control.bend_swivel.ScheduledSwivel`
    ``{"near": [...], "far": [...], "gamma_lo_deg": ..., "gamma_hi_deg": ...}``."""
    if isinstance(gains, bs.ScheduledSwivel):
        return {"near": [float(x) for x in gains.near], "far": [float(x) for x in gains.far],
                "gamma_lo_deg": float(np.degrees(gains.gamma_lo)),
                "gamma_hi_deg": float(np.degrees(gains.gamma_hi))}
    return [float(x) for x in gains]


def upright_error(y) -> jax.Array:
    """Largest angle of either link from the vertical (rad): zero only at the upright pose."""
    R3, R6 = b3.body_frames(b3.expand(y))
    return jnp.maximum(jnp.arccos(jnp.clip(R3[2, 2], -1, 1)), jnp.arccos(jnp.clip(R6[2, 2], -1, 1)))


def robustness(p: b3.Params, gain_sets: dict[str, bs.SwivelGains], *, n: int = 1000,
               seed: int = 1, T: float = 3.0, dt: float = 2e-3, band_deg: float = 2.0,
               chunk: int = 250, psi_max_deg: float = 130.0, gamma_max_deg: float = 45.0,
               x_max: float = 0.05, save_every: int = 10) -> dict:
    """Straighten from ``n`` random stationary starts with each gain set (the same draws).

    Draws: psi ~ U(0, psi_max), gamma ~ U(-gamma_max, gamma_max), X_err ~ U(-x_max, x_max),
    theta ~ U(-pi, pi). Success: no divergence and the upright error (:func:`upright_error`)
    below ``band_deg`` from the settling time to the end; the settling time is the first time
    after which it stays below ``band_deg``.

    The upright error is sampled every ``save_every`` steps (20 ms by default; 1 for the
    settling time to the step). ``gain_sets`` values may also be
    :class:`~jaxbal.control.bend_swivel.ScheduledSwivel`.

    Returns a dict with, for each set, the success rate, median and 90th-percentile settling
    time of the successes, the raw per-draw arrays (``settle`` and ``success``) and, for every
    set after the first, ``paired``: :func:`paired_outcomes` against the first set.
    """
    draws = draw_starts(n, seed, psi_max_deg, gamma_max_deg, x_max)
    inv = jax.jit(jax.vmap(lambda a, b, c, d: b3.q_from_plane(p, a, b, c, d)))
    y0 = np.asarray(inv(*(jnp.asarray(draws[k]) for k in ("psi", "gamma", "x_err", "theta"))))
    band = np.radians(band_deg)

    def run(gains, y):
        s = simulate_batch(p, gains, _straighten(y), dt=dt, T=T, save_every=save_every)
        return s.ts, jax.vmap(jax.vmap(upright_error))(s.y), s.diverged

    run = jax.jit(run)
    out: dict = {"n": n, "seed": seed, "T": T, "dt": dt, "band_deg": band_deg,
                 "draw_ranges": {"psi_deg": [0.0, psi_max_deg],
                                 "gamma_deg": [-gamma_max_deg, gamma_max_deg],
                                 "x_err_m": [-x_max, x_max], "theta_rad": [-np.pi, np.pi]},
                 "sets": {}}
    for name, gains in gain_sets.items():
        # blocks of ``chunk`` starts per device and call, over all devices and processes
        ts, err, div = parallel.batch_map(lambda y, g=gains: run(g, y), y0, chunk=chunk,
                                          jit=False, desc=f"swivel sweep {name}")
        settle = np.where(div, np.inf, stats.settling_time(ts[0], ~(err <= band)))
        ok = np.isfinite(settle)
        out["sets"][name] = {
            "gains": _gains_record(gains),
            "success_rate": float(ok.mean()),
            "n_success": int(ok.sum()),
            "n_diverged": int(div.sum()),
            "settle_median_s": float(np.median(settle[ok])) if ok.any() else float("inf"),
            "settle_p90_s": float(np.percentile(settle[ok], 90)) if ok.any() else float("inf"),
            "settle": settle,
            "success": ok,
        }
    names = list(out["sets"])
    for name in names[1:]:
        a, r = out["sets"][name], out["sets"][names[0]]
        out["sets"][name]["paired"] = {"reference": names[0], **paired_outcomes(
            a["success"], a["settle"], r["success"], r["settle"])}
    out["draws"] = draws
    return out
