"""Launch states found by differentiating through the whole hop (thesis §4.2.2, by gradients).

The thesis found its launch state ``eta^d = (q1, q2, dq1, dq2)`` by trial and error. Here the
hop is a differentiable function of ``eta^d`` (:func:`jaxbal.hopsim.simulate_hop`), so the
search is a batched Gauss–Newton iteration (:func:`search_launch`) on two residuals of the
launch state:

* the hop-length error ``hop(eta) - L*``, and
* the landing capture error ``xi(eta)`` (:func:`jaxbal.hopsim.landing_capture_error`), the
  offset of the capture point from the foot at touch-down. Whether a hop rebalances is a yes/no
  outcome with no useful gradient; ``xi`` is its smooth stand-in: over random launch states the
  hops that rebalance are those with ``xi`` in about [-0.06, 0.04] m (docs/hopper.md). Its
  residual is its distance from an inner band (-0.03, 0.02) m (:func:`band_residual`): inside
  the band the step spends all its freedom on the hop length.

Each iteration simulates every launch state of the batch once with four forward-mode tangents
(``jax.jacfwd`` inside ``jax.vmap``: forward mode is the cheap direction for four parameters;
the tangents ride only up to the touch-down horizon, :func:`make_hop_fn`) and moves each by the minimum-norm Gauss–Newton step, inside a trust region, backing off when a
step leaves the region where the hop is worth refining and starting afresh when a chain stalls
on a plateau of the hop length.

Two properties of the simulation make the derivative worth following (docs/hopper.md): the
controller runs at 10 kHz (with a 1 kHz hold the hop length is rough at the 1e-4 rad scale),
and the ground's deformation rate blends in over the first 0.1 mm of penetration
(``ContactParams.onset``; the switch of (2.30) leaves a fine staircase in the result whose
exact derivative misses the slope).

Why not Adam or L-BFGS from optax: the success criterion is a 1 mm root of the hop length and a
band of ``xi``; a Newton-type step on the residuals reaches them in a few hop-gradients, while a
fixed-rate first-order method on a squared loss needs many, and the hop length has kinks on a
1e-5 rad scale (stick/slip changes, saturation onsets) and plateaus at the 0.1-box scale that
disturb curvature estimates.

Every simulated hop (forward, or forward with tangents) is counted in the result.
"""

from __future__ import annotations

import math
import time
from collections.abc import Mapping
from typing import Any, NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from jaxbal import logs, parallel
from jaxbal.hopsim import (
    THESIS_ETA,
    HopSummary,
    continue_hop,
    default_settings,
    hop_summary,
    simulate_hop,
)
from jaxbal.robots import hopper2d as hop

__all__ = ["THESIS_BOX", "LaunchSearchResult", "make_hop_fn", "sample_box", "search_launch",
           "random_search"]

#: The thesis's range of suitable launch states (§4.2.2): (2, -1.4, -4.25, 7.2)…(2.07, -1.5,
#: -4.55, 7.8).
THESIS_BOX = (np.array([2.0, -1.4, -4.25, 7.2]), np.array([2.07, -1.5, -4.55, 7.8]))


class LaunchSearchResult(NamedTuple):
    success: bool
    eta: np.ndarray
    hop_length_m: float
    error_m: float
    rebalanced: bool
    hops_simulated: int
    wall_time_s: float
    history: list
    message: str
    summary: HopSummary | None  # the chosen hop's summary (None when no hop was chosen)


def sample_box(rng: np.random.Generator, n: int, scale: float = 2.0) -> np.ndarray:
    """``n`` launch states uniform in the thesis's box scaled by ``scale`` about its centre."""
    lo, hi = THESIS_BOX
    c, half = 0.5 * (lo + hi), 0.5 * np.abs(hi - lo) * scale
    return c + rng.uniform(-1.0, 1.0, (n, 4)) * half


def make_hop_fn(params: hop.HopperParams, *, hop_length: float = 0.5, pole_balance: float = 5.0,
                launch_duration: float = 1.6, h: float = 1e-4, t_after: float = 2.0,
                period: float = 1e-4, jac_horizon: float | None = 1.0,
                pole_track: float | None = None, search_pole: bool = False):
    """Jitted, batched ``summary(etas)`` and ``(summary, d r / d eta)`` over a leading axis.

    Called on arrays, both split the batch over all local devices and processes
    (:func:`jaxbal.parallel.sharded`: an even split, so the answers agree with one device's to
    rounding) and return NumPy arrays; under ``jax.jit`` or another transformation they are the
    plain jitted functions.

    The hop is simulated with RK4 substeps ``h`` and the controller at ``period`` (10 kHz by
    default, as in ``jaxbal/configs/hopper2d.toml``; see the module docstring for why not 1 kHz).

    ``r = (hop length, landing capture error xi)`` (:func:`jaxbal.hopsim.landing_capture_error`);
    its 2 x 4 Jacobian per launch state comes from ``jax.jacfwd`` (four tangents ride along one
    hop: forward mode is the cheap direction for four parameters). Both residuals are recorded
    at touch-down, so with ``jac_horizon`` (s after the launch) the tangents ride only along
    the launch and that much of the rest, and the same run then goes on without them
    (:func:`jaxbal.hopsim.continue_hop`) to the end of the hop of ``summary`` (whether the robot
    rebalanced); a hop not down within the horizon gets a NaN Jacobian (the search then treats
    it as not worth refining). ``jac_horizon=None``: tangents along the whole hop. The two give
    the same Jacobian and summary (tests/test_hopper_search.py) and the horizon saves the
    tangents' cost over the rest of the hop (docs/hopper.md).

    ``pole_track``: pole of the launch tracking law (4.9); None keeps the default of
    :func:`jaxbal.hopsim.default_settings` (20). ``search_pole=True``: each launch state carries
    the launch pole as a fifth component, ``(q1, q2, dq1, dq2, p)``, and the Jacobian is 2 x 5
    (the pole is an array leaf of the settings, so the hop is differentiable in it too).
    """
    if search_pole and pole_track is not None:
        raise ValueError("pass either pole_track (a fixed launch pole) or search_pole=True "
                         "(the pole is the fifth component of each launch state), not both")
    if launch_duration is None and jac_horizon is not None:
        raise ValueError("jac_horizon needs a fixed launch_duration (the launch's end is where "
                         "the tangent run is cut); pass jac_horizon=None")
    if pole_track is not None and not pole_track > 0:
        raise ValueError(f"pole_track = {pole_track} must be a positive pole")
    pole_kw = {} if pole_track is None else {"pole_track": float(pole_track)}
    save_every = int(round(0.05 / period))
    n_total = int(round((3.0 + t_after) / period)) // save_every * save_every
    if jac_horizon is not None:
        # the tangent run ends on a saved sample (simulate_hop trims to whole save intervals)
        n_short = int(round((launch_duration + jac_horizon) / period)) // save_every * save_every
        if not launch_duration < n_short * period < n_total * period:
            raise ValueError(f"jac_horizon = {jac_horizon} s must lie inside "
                             f"[{save_every * period:g}, {3.0 + t_after - launch_duration:g}) s, "
                             "the time after the launch")

    def run_of(eta, max_launch, t_sim):
        kw = {"pole_track": eta[4]} if search_pole else pole_kw
        s = default_settings(eta_d=eta[:4], hop_length=hop_length, pole_balance=pole_balance,
                             **kw)
        return simulate_hop(params, s, h=h, period=period, t_after=t_sim, max_launch=max_launch,
                            save_every=save_every, checkpoint=False,
                            launch_duration=launch_duration)

    def one(eta):
        return hop_summary(params, run_of(eta, 3.0, t_after))

    batch = jax.jit(jax.vmap(one))

    def residuals(e, max_launch, t_sim):
        run = run_of(e, max_launch, t_sim)
        s = hop_summary(params, run)
        return jnp.stack([s.hop_length_m, s.landing_capture_error_m]), (run, s)

    def with_jac(eta):
        if jac_horizon is None:
            jac, (_, summ) = jax.jacfwd(lambda e: residuals(e, 3.0, t_after), has_aux=True)(eta)
            return summ, jac
        # both residuals are fixed at touch-down: the tangents ride along the hop up to
        # ``jac_horizon`` seconds after the launch only, and the same run then goes on
        # without them to the end of the horizon of ``one`` (for "rebalanced")
        jac, (run, short) = jax.jacfwd(
            lambda e: residuals(e, launch_duration, jac_horizon), has_aux=True)(eta)
        rest = (n_total - n_short) * period
        summ = hop_summary(params, continue_hop(params, run, rest, h=h, period=period,
                                                save_every=save_every))
        late = ~short.landed  # not down within the horizon: no derivative
        return summ, jnp.where(late, jnp.nan, jac)

    # both split their batch over all local devices and all processes (jaxbal.parallel)
    return (parallel.sharded(batch, desc="hops"),
            parallel.sharded(jax.jit(jax.vmap(with_jac)), desc="hops with tangents"))


def _success(s, target, tol, band=None) -> bool:
    """One hop's summary ``s`` (scalars) is a success: it rebalances, its length is within
    ``tol`` of ``target`` and, with ``band``, its capture error lies in the band."""
    ok = bool(s.rebalanced) and abs(float(s.hop_length_m) - target) <= tol
    if band is not None:
        ok = ok and band[0] <= float(s.landing_capture_error_m) <= band[1]
    return ok


_NEEDED = ("hop_length_m", "landing_capture_error_m", "rebalanced", "landed", "hop_possible")


def _as_summary(summary) -> HopSummary:
    """A batch's summary as a :class:`~jaxbal.hopsim.HopSummary` of NumPy arrays. A hop function
    of one's own may return a mapping instead: it must hold the fields the searches read
    (``_NEEDED``); fields it leaves out are None in the record."""
    if not isinstance(summary, HopSummary):
        if not isinstance(summary, Mapping):
            raise TypeError(f"a hop function must return a HopSummary or a mapping of its fields, "
                            f"got {type(summary).__name__}")
        unknown = sorted(set(summary) - set(HopSummary._fields))
        missing = [k for k in _NEEDED if k not in summary]
        if unknown or missing:
            raise ValueError(f"hop summary: unknown fields {unknown}, missing fields {missing}")
        summary = HopSummary(**{f: summary.get(f) for f in HopSummary._fields})
    return jax.tree_util.tree_map(np.asarray, summary)


def _row(summary: HopSummary, i) -> HopSummary:
    """Hop ``i`` of a batch's summary (every field indexed)."""
    return jax.tree_util.tree_map(lambda v: v[i], summary)


def _ok(summary, i, target, tol, band=None):
    """:func:`_success` of hop ``i`` of a batch's summary."""
    return _success(_row(summary, i), target, tol, band)


def random_search(batch_fn, target: float, *, tol: float = 1e-3, seed: int = 0,
                  batch: int = 32, max_hops: int = 2000, scale: float = 2.0,
                  progress: bool = False) -> LaunchSearchResult:
    """Trial and error: sample the box until a hop lands within ``tol`` of ``target`` and
    rebalances (the baseline the gradient search races)."""
    rng = np.random.default_rng(seed)
    t0 = time.perf_counter()
    used, hist = 0, []
    best = None
    while used < max_hops:
        etas = sample_box(rng, batch, scale)
        summ = _as_summary(batch_fn(jnp.asarray(etas)))
        for i in range(batch):
            used += 1
            si = _row(summ, i)
            err = float(si.hop_length_m) - target
            hist.append({"hops": used, "error_m": err, "rebalanced": bool(si.rebalanced)})
            if si.rebalanced and (best is None or abs(err) < abs(best[1])):
                best = (etas[i], err, si)
            if _success(si, target, tol):
                return LaunchSearchResult(True, etas[i], float(si.hop_length_m), err,
                                          True, used, time.perf_counter() - t0, hist,
                                          "success", si)
    eta, err, s = best if best else (None, math.inf, None)
    return LaunchSearchResult(False, eta, target + err, err, best is not None, used,
                              time.perf_counter() - t0, hist,
                              f"no hop within {tol * 1e3:g} mm in {used} trials", s)


def _sane(summary, i, target) -> bool:
    """A hop worth refining: it landed, with finite numbers, within 10 cm of the target."""
    r = float(summary.hop_length_m[i]) - target
    xi = float(summary.landing_capture_error_m[i])
    return (bool(summary.landed[i]) and bool(summary.hop_possible[i])
            and math.isfinite(r) and math.isfinite(xi) and abs(r) < 0.1 and abs(xi) < 0.3)


def gauss_newton_step(r, jac, scale, max_step: float = 0.5, damping: float = 1e-6):
    """Minimum-norm Gauss–Newton step for ``r(eta) = 0`` (2 equations, 4 unknowns).

    In the variables ``eta / scale`` (``scale``: the box half-widths, so that the four
    components are comparable), ``d = -J^T (J J^T + damping I)^-1 r``, cut to a length of at
    most ``max_step`` (a trust region: a step of half the box is far outside where the
    linearisation holds).
    """
    Js = jac * scale
    d = -Js.T @ np.linalg.solve(Js @ Js.T + damping * np.eye(len(r)), r)
    n = np.linalg.norm(d)
    if n > max_step:
        d = d * (max_step / n)
    return d * scale


def band_residual(hop_error, xi, jac, band):
    """Residuals ``(hop error, distance of xi from band)`` and their 2 x 4 Jacobian.

    The capture error only has to lie in the band of recoverable landings, not at zero: inside
    ``band`` its residual and Jacobian row are zero, so the Gauss–Newton step spends all of its
    freedom on the hop length. (Driving ``xi`` to exactly zero pins the search to a curve on
    which the hop length hardly changes: along ``xi = 0`` the hops of the thesis's box stay
    4–6 mm long.)
    """
    lo, hi = band
    out = xi < lo or xi > hi
    r = np.array([hop_error, xi - min(max(xi, lo), hi)])
    j = np.array(jac, float).copy()
    if not out:
        j[1] = 0.0
    return r, j


def _merit(r) -> float:
    """Merit of the residuals of :func:`band_residual`: metres of hop error, xi weighs a tenth."""
    return math.hypot(float(r[0]), 0.1 * float(r[1]))


def search_launch(jac_fn, target: float, *, tol: float = 1e-3, seed: int = 0,
                  starts: int = 1, max_rounds: int = 40, max_newton: int = 8,
                  scale: float = 2.0, x0=None, max_step: float = 0.25,
                  capture_band=(-0.03, 0.02), patience: int = 2, stall_ratio: float = 0.7,
                  min_ratio: float = 0.25, max_radius: float | None = None,
                  pole_range: tuple[float, float] | None = None,
                  require_band: bool = False, progress: bool = True) -> LaunchSearchResult:
    """Launch state whose hop lands within ``tol`` of ``target`` and rebalances.

    A batch of ``starts`` launch states (``x0`` first, the rest drawn in the box ``scale``
    times the thesis's range) is refined together: every iteration simulates all of them once
    with tangents (one vmapped call of ``jac_fn``) and moves each by a Gauss–Newton step
    (:func:`gauss_newton_step`) on the two residuals of :func:`band_residual`: the hop-length
    error and the distance of ``xi``, the capture point's offset from the foot at touch-down
    (:func:`jaxbal.hopsim.landing_capture_error`), from ``capture_band``. Bringing ``xi`` into
    the band is what makes the landing recoverable, so the failure to rebalance enters the
    search as a smooth residual rather than a yes/no flag.

    Steps are limited to a trust radius of ``max_step`` (in box half-widths). After a step that
    reached the edge of its radius and delivered at least 3/4 of the merit cut the linear model
    predicted, the next radius is twice the last, up to ``max_radius`` (default 4 ``max_step``;
    ``max_radius = max_step`` keeps it fixed), as in the usual trust-region update (Nocedal &
    Wright, *Numerical Optimization*, 2nd ed., Algorithm 4.1); such a step does not count as a
    stall either (its cut was small because the region was, not because the hop length has a
    floor there). A step whose hop is not worth
    refining (the launch failed, the robot tumbled; see :func:`_sane`) is retried from the last
    good state at half its length. A chain starts afresh from a new draw when its start is not
    worth refining, after ``max_newton`` steps, or after ``patience`` consecutive steps that
    did not bring its merit (hop error, and a tenth of the capture residual) below
    ``stall_ratio`` times its best: the hop length has plateaus, a few millimetres off the
    target, that the local derivative cannot lead out of. A chain also starts afresh after one
    step whose actual cut of the merit is less than ``min_ratio`` of the cut the linear model
    predicted (the trust-region ratio rho of a Gauss–Newton step; 1/4 is the usual threshold
    below which the model is not trusted, e.g. Nocedal & Wright, *Numerical Optimization*,
    2nd ed., Algorithm 4.1): on a plateau a shorter step does not help, since the local slope
    is right but the hop length has a floor above the target along it (``min_ratio = -inf``
    turns the test off). The search stops at the first
    success or after ``max_rounds`` iterations and returns the best hop found (rebalancing
    hops first, then the smallest hop-length error).

    ``require_band=True``: a success also needs ``xi`` inside ``capture_band`` (e.g. the
    landing errors from which the robot settles soonest, :data:`jaxbal.multihop.QUICK_XI`).

    ``pole_range = (lo, hi)``: the launch pole is searched too, as a fifth component of every
    state (``jac_fn`` from :func:`make_hop_fn` with ``search_pole=True``): drawn uniformly in
    ``[lo, hi]`` with each start, scaled by half that width in the step, and kept inside it.

    The torque limit is enforced by saturation inside the simulation and the loss of contact
    in the crouch is reported (``contact_lost_in_launch_s``); neither enters the step.
    Every simulated hop counts in ``hops_simulated`` (a hop with tangents counts as one hop;
    its wall-time cost, about two to three forward hops, shows in ``wall_time_s``).
    """
    max_radius = 4.0 * max_step if max_radius is None else float(max_radius)
    if not max_step > 0 or not max_radius >= max_step:
        raise ValueError(f"need 0 < max_step <= max_radius (got max_step = {max_step}, "
                         f"max_radius = {max_radius})")
    for name, val in (("tol", tol), ("scale", scale), ("target", target)):
        if not (math.isfinite(val) and val > 0):
            raise ValueError(f"search_launch: {name} must be a positive finite number, got {val!r}")
    for name, val in (("starts", starts), ("max_rounds", max_rounds)):
        if not (isinstance(val, int) and val >= 1):
            raise ValueError(f"search_launch: {name} must be a positive integer, got {val!r}")
    if pole_range is not None and not (0 < pole_range[0] < pole_range[1] < math.inf):
        raise ValueError(f"search_launch: pole_range needs 0 < lo < hi < inf, got {pole_range}")
    rng = np.random.default_rng(seed)
    lo, hi = THESIS_BOX
    half = 0.5 * np.abs(hi - lo) * scale
    if pole_range is not None:
        p_lo, p_hi = (float(v) for v in pole_range)
        if not 0 < p_lo < p_hi:
            raise ValueError(f"pole_range = {pole_range} must be (lo, hi) with 0 < lo < hi")
        half = np.append(half, 0.5 * (p_hi - p_lo))

    def draw(k):
        e = sample_box(rng, k, scale)
        if pole_range is None:
            return e
        return np.column_stack([e, rng.uniform(p_lo, p_hi, k)])

    def keep_in(e):
        if pole_range is not None:
            e[4] = min(max(e[4], p_lo), p_hi)
        return e

    t0 = time.perf_counter()
    used, hist = 0, []
    bar = None
    if progress and not logs.is_quiet():
        bar = logs.progress(total=None, desc="optimise-launch", unit="hop")
    etas = draw(starts)
    if x0 is not None:
        x0 = np.asarray(x0, float)
        if x0.shape != etas[0].shape:
            raise ValueError(f"x0 has {x0.size} components, the search {etas.shape[1]} "
                             "(q1, q2, dq1, dq2" + (", launch pole)" if pole_range else ")"))
        etas[0] = x0
    age = np.zeros(starts, int)
    best_m = np.full(starts, np.inf)  # best merit of the current chain
    stalls = np.zeros(starts, int)  # consecutive steps that did not cut the merit enough
    radius = np.full(starts, max_step)
    step_len = np.zeros(starts)  # length of the last step taken (box half-widths)
    used_radius = np.full(starts, max_step)  # trust radius the last step was cut to
    anchor: list = [None] * starts  # (eta, r, jac) of the last hop worth refining
    m_pred = np.full(starts, np.nan)  # merit the linear model predicted for the last step
    m_anchor = np.full(starts, np.nan)  # merit at the anchor of the last step
    best = None

    def key(summ_i):
        return (not bool(summ_i.rebalanced), abs(float(summ_i.hop_length_m) - target))

    for _ in range(max_rounds):
        summ, jac = jac_fn(jnp.asarray(etas))
        summ = _as_summary(summ)
        jac = np.asarray(jac)
        used += starts
        if bar is not None:
            bar.update(starts)
        done = None
        for i in range(starts):
            si = _row(summ, i)
            err = float(si.hop_length_m) - target
            hist.append({"hops": used, "stage": "newton" if age[i] else "start", "error_m": err,
                         "capture_error_m": float(si.landing_capture_error_m),
                         "rebalanced": bool(si.rebalanced),
                         "eta": [float(x) for x in etas[i]]})
            if np.isfinite(err) and (best is None or key(si) < key(best[1])):
                best = (etas[i].copy(), si)
            if done is None and _success(si, target, tol,
                                         capture_band if require_band else None):
                done, s_done = i, si
        if done is not None:
            if require_band:      # the success, not a closer hop that lands outside the band
                best = (etas[done].copy(), s_done)
            break
        for i in range(starts):
            sane = _sane(summ, i, target) and np.all(np.isfinite(jac[i]))
            if sane:
                r, j = band_residual(float(summ.hop_length_m[i]) - target,
                                     float(summ.landing_capture_error_m[i]), jac[i],
                                     capture_band)
                anchor[i] = (etas[i].copy(), r, j)
                m = _merit(r)
                cut = m_anchor[i] - m_pred[i]
                rho = (m_anchor[i] - m) / cut if (age[i] and cut > 0) else 1.0
                # a step cut short by its radius that delivered what the model predicted
                grow = bool(age[i]) and rho > 0.75 and step_len[i] >= 0.999 * used_radius[i]
                radius[i] = max(max_step, min(2.0 * used_radius[i], max_radius)) if grow \
                    else max_step
                stalls[i] = stalls[i] + 1 if (age[i] and not grow
                                              and m > stall_ratio * best_m[i]) else 0
                best_m[i] = min(best_m[i], m)
                m_anchor[i] = m
                if rho < min_ratio:
                    anchor[i], age[i], radius[i] = None, 0, max_step
                    best_m[i], stalls[i] = np.inf, 0
                    etas[i] = draw(1)[0]
                    continue
            elif anchor[i] is not None and 0.5 * step_len[i] > max_step / 16:
                # the step left the region worth refining: back off to half of its length
                # (halving the radius alone would repeat a step shorter than the radius)
                radius[i] = 0.5 * step_len[i]
            else:
                anchor[i], age[i], radius[i] = None, 0, max_step
                best_m[i], stalls[i] = np.inf, 0
                etas[i] = draw(1)[0]
                continue
            if age[i] >= max_newton or stalls[i] >= patience:
                # an old chain, or one stuck on a plateau of the hop length: start afresh
                anchor[i], age[i], radius[i] = None, 0, max_step
                best_m[i], stalls[i] = np.inf, 0
                etas[i] = draw(1)[0]
                continue
            e0, r0, j0 = anchor[i]
            d = gauss_newton_step(r0, j0, half, max_step=radius[i])
            if pole_range is not None:
                d = keep_in(e0 + d) - e0  # the step actually taken (pole kept in its range)
            used_radius[i] = radius[i]
            m_pred[i] = _merit(r0 + j0 @ d)
            step_len[i] = float(np.linalg.norm(d / half))
            etas[i] = e0 + d
            age[i] += 1
    if bar is not None:
        bar.close()
    wall = time.perf_counter() - t0
    if best is None:
        return LaunchSearchResult(False, None, math.nan, math.inf, False, used, wall, hist,
                                  f"no launch state among {used} simulated hops gave a hop "
                                  "(every launch failed or the robot fell before landing)", None)
    eta, s = best
    hl = float(s.hop_length_m)
    success = _success(s, target, tol, capture_band if require_band else None)
    if success:
        msg = "success"
    elif bool(s.rebalanced) and abs(hl - target) <= tol:
        msg = (f"no hop within {tol * 1e3:g} mm of {target} m landed with xi inside "
               f"{tuple(capture_band)} m after {used} hops (best: xi = "
               f"{float(s.landing_capture_error_m):+.4f} m)")
    elif bool(s.rebalanced):
        msg = (f"best rebalancing hop {hl:.4f} m misses {target} m by more than "
               f"{tol * 1e3:g} mm after {used} hops")
    else:
        msg = (f"no rebalancing hop within {tol * 1e3:g} mm of {target} m after {used} hops; "
               f"the closest hop ({hl:.4f} m) falls after landing")
    return LaunchSearchResult(success, np.asarray(eta), hl, hl - target, bool(s.rebalanced),
                              used, wall, hist, msg, s)


def thesis_eta() -> np.ndarray:
    return np.asarray(THESIS_ETA)


def to_json(res: LaunchSearchResult) -> dict[str, Any]:
    from jaxbal.io import to_jsonable

    return to_jsonable({"success": res.success, "eta": res.eta, "hop_length_m": res.hop_length_m,
                        "error_m": res.error_m, "rebalanced": res.rebalanced,
                        "hops_simulated": res.hops_simulated, "wall_time_s": res.wall_time_s,
                        "message": res.message,
                        "summary": {} if res.summary is None else dict(res.summary),
                        "history": res.history})
