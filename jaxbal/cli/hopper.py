"""Hopper verbs: ``jaxbal optimise-launch`` and ``jaxbal hop-to``."""

from __future__ import annotations

from pathlib import Path

from jaxbal.cli._args import nonnegative_int, positive_float, positive_int


def _optimise_launch(args) -> int:
    import numpy as np

    import jaxbal  # noqa: F401
    from jaxbal.hopsim import default_settings
    from jaxbal.io import check_out_dir, dumps, staged_dir
    from jaxbal.optimise.launch import make_hop_fn, search_launch, to_json
    from jaxbal.robots import hopper2d as hop

    if not 0.05 <= args.hop_length <= 2.0:
        raise ValueError(f"--hop-length {args.hop_length} m is outside the range this robot can "
                         "hop (0.05 to 2 m)")
    if args.starts < 1:
        raise ValueError(f"--starts must be a positive integer, got {args.starts}")
    if args.box_scale <= 0:
        raise ValueError(f"--box-scale must be positive, got {args.box_scale}")
    if args.tol <= 0:
        raise ValueError(f"--tol must be positive, got {args.tol}")
    if args.launch_pole is not None and not args.launch_pole > 0:
        raise ValueError(f"--launch-pole must be positive, got {args.launch_pole}")
    prange = args.search_launch_pole
    if prange is not None:
        if args.launch_pole is not None:
            raise ValueError("--launch-pole and --search-launch-pole exclude each other (a fixed "
                             "launch pole, or one searched in a range)")
        if not 0 < prange[0] < prange[1]:
            raise ValueError(f"--search-launch-pole LO HI needs 0 < LO < HI, got {prange}")
    check_out_dir(args.out)  # before the search, not after it
    params = hop.load_params(args.config)
    sim_cfg = hop.simulation_settings(args.config)
    _, jac_fn = make_hop_fn(params, hop_length=args.hop_length, pole_track=args.launch_pole,
                            search_pole=prange is not None)
    res = search_launch(jac_fn, args.hop_length, tol=args.tol, seed=args.seed,
                        starts=args.starts, max_rounds=args.rounds, scale=args.box_scale,
                        pole_range=None if prange is None else tuple(prange), progress=True)
    pole = args.launch_pole if args.launch_pole is not None else float(
        default_settings().pole_track)
    if prange is not None and res.eta is not None:
        # the search's fifth component is the launch pole; eta stays the launch state
        pole = float(res.eta[4])
        res = res._replace(eta=np.asarray(res.eta[:4]))
    out = Path(args.out)
    rec = to_json(res)
    rec["hop_length_target_m"] = args.hop_length
    rec["launch_pole"] = pole
    rec["launch_pole_searched"] = prange is not None
    if res.eta is not None:
        # the search runs at its coarser step (h = 1e-4 s); the found state is checked again at
        # the converged step of the config (jaxbal/configs/hopper2d.toml [simulation])
        rec["at_config_step"] = _recheck(params, sim_cfg, np.asarray(res.eta), args.hop_length,
                                         pole)
    text = dumps(rec, indent=2)
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    h = res.history
    fig, ax = plt.subplots(figsize=(6.5, 4))
    for stage, marker in (("start", "o"), ("newton", "s")):
        pts = [(r["hops"], abs(r["error_m"]) * 1e3, r["rebalanced"]) for r in h
               if r["stage"] == stage and np.isfinite(r["error_m"])]
        if pts:
            x, y, ok = map(np.array, zip(*pts, strict=True))
            ax.scatter(x[ok], y[ok], marker=marker, label=f"{stage} (rebalanced)")
            ax.scatter(x[~ok], y[~ok], marker=marker, facecolors="none", edgecolors="grey",
                       label=f"{stage} (fell)")
    ax.axhline(args.tol * 1e3, color="k", ls="--", lw=0.8)
    ax.set_yscale("log")
    ax.set_xlabel("simulated hops")
    ax.set_ylabel("|hop length - target| (mm)")
    ax.set_title(f"Launch search for a {args.hop_length} m hop")
    ax.legend(fontsize=7)
    with staged_dir(out) as stage:  # launch.json and launch.png together or not at all
        (stage / "launch.json").write_text(text)
        fig.savefig(stage / "launch.png", dpi=120, bbox_inches="tight")
    plt.close(fig)
    if res.success:
        print(f"launch state {np.round(res.eta, 5).tolist()} (launch pole {pole:.4g}) hops "
              f"{res.hop_length_m:.5f} m and rebalances ({res.hops_simulated} simulated hops, "
              f"{res.wall_time_s:.0f} s) -> {out}")
        return 0
    eta = None if res.eta is None else np.round(res.eta, 5).tolist()
    print(f"jaxbal optimise-launch: {res.message}; best launch state found: {eta} "
          f"(launch pole {pole:.4g}; hop {res.hop_length_m:.4f} m, rebalanced: "
          f"{res.rebalanced}) -> {out}")
    return 1


def _recheck(params, sim, eta, hop_length, pole) -> dict:
    import jax
    import jax.numpy as jnp

    from jaxbal.hopsim import default_settings, hop_summary, simulate_hop

    s = default_settings(eta_d=jnp.asarray(eta), hop_length=hop_length, pole_track=pole)
    summ = jax.jit(lambda: hop_summary(params, simulate_hop(
        params, s, h=sim["h"], period=sim["period"], launch_duration=sim["launch_duration"],
        save_every=100, checkpoint=False)))()
    return {"h_s": sim["h"], "period_s": sim["period"],
            "launch_duration_s": sim["launch_duration"],
            "hop_length_m": float(summ.hop_length_m),
            "rebalanced": bool(summ.rebalanced),
            "landing_capture_error_m": float(summ.landing_capture_error_m)}


def _plan_record(pl) -> dict:
    """A :class:`jaxbal.multihop.Plan` as the JSON record of ``hop_to.json``."""
    import numpy as np

    return {"target_x_m": pl.target_m, "final_x_m": pl.final_x_m, "error_m": pl.error_m,
            "rebalanced": pl.rebalanced, "hops": len(pl.rows), "total_time_s": pl.total_time_s,
            "met": pl.met, "message": pl.message, "launch_duration_s": pl.launch_duration_s,
            "per_hop": [{"table_row_m": row, "commanded_length_m": float(L),
                         "launch_state": np.asarray(e).tolist(), "launch_pole": float(p),
                         "hop_length_m": float(a), "time_s": float(t),
                         "captured": bool(c), "landing_capture_error_m": float(xi),
                         "contact_lost_in_launch_s": float(cl)}
                        for row, L, e, p, a, t, c, xi, cl in zip(
                            pl.rows, pl.hop_lengths, pl.etas, pl.poles, pl.achieved_lengths,
                            pl.t_hop, pl.captured, pl.xi, pl.contact_lost_s, strict=True)],
            "iterations": pl.iterations}


def _targets(args) -> list:
    """The targets of ``--x`` / ``--x-range``, each checked (one line naming a bad one)."""
    import numpy as np

    from jaxbal import multihop as mh

    if (args.x is None) == (args.x_range is None):
        raise ValueError("give the target(s) with --x X [X ...] or --x-range LO HI N (one of "
                         "the two)")
    if args.x is not None:
        return [mh.check_target(x) for x in args.x]
    lo, hi, n = args.x_range
    lo, hi = mh.check_target(lo), mh.check_target(hi)
    try:
        nf = float(n)
    except ValueError:
        nf = float("nan")
    if not (np.isfinite(nf) and nf.is_integer() and 1 <= nf <= 1024):
        raise ValueError(f"--x-range N = {n!r} must be a whole number of targets from 1 to 1024")
    if not lo <= hi:
        raise ValueError(f"--x-range LO = {lo:g} m must not exceed HI = {hi:g} m")
    return np.linspace(lo, hi, int(nf)).tolist()


def _launch_s(args) -> float:
    """The launch duration (s, or "auto"): ``--launch-duration``, or the config's (also for
    ``None``)."""
    from jaxbal.robots import hopper2d as hop

    if args is None or args.launch_duration is None:
        return float(hop.simulation_settings()["launch_duration"])
    if args.launch_duration == "auto":
        return "auto"
    return float(args.launch_duration)


def _hop_to(args) -> int:
    import jaxbal  # noqa: F401
    from jaxbal import multihop as mh
    from jaxbal.io import check_out_dir, dumps, staged_dir
    from jaxbal.robots import hopper2d as hop

    xs = _targets(args)                    # one line naming the value, before any work
    if args.out is not None:
        check_out_dir(args.out)
    params = hop.load_params(args.config)
    sim = hop.simulation_settings(args.config)
    step = {"h": sim["h"], "period": sim["period"]}     # the config's step, as the hop's
    if len(xs) > 1:
        return _hop_to_batch(args, params, xs, step)
    pl = mh.plan(params, xs[0], tol=args.tol, progress=not args.quiet,
                 launch_duration=_launch_s(args), **step)
    rec = {**_plan_record(pl), "tol_m": args.tol, "launch_duration_s": pl.launch_duration_s,
           "history": pl.history,
           "capture_band": mh.CaptureBand()._asdict(), "rest_band": mh.REST_BAND._asdict()}
    if args.out is not None:
        fig, gif = _sequence_figures(params, pl, step)
        with staged_dir(args.out) as stage:   # hop_to.json, .png, .gif together or not at all
            (stage / "hop_to.json").write_text(dumps(rec, indent=2))
            fig.savefig(stage / "hop_to.png", dpi=120, bbox_inches="tight")
            gif(stage / "hop_to.gif")
    where = f" -> {args.out}" if args.out is not None else ""
    if pl.met:
        print(f"{pl.message}: final x {pl.final_x_m:.4f} m, {len(pl.rows)} hop(s), "
              f"{pl.total_time_s:.2f} s{where}")
        return 0
    print(f"jaxbal hop-to: {pl.message}; best plan: {len(pl.rows)} hop(s) from the table rows "
          f"{list(pl.rows)}, final x {pl.final_x_m:.4f} m, rebalanced {pl.rebalanced}{where}")
    return 1


def _hop_to_batch(args, params, xs, step) -> int:
    """Several targets: the planner and the naive plan for each, ``hop_to_batch.json`` and
    ``hop_to_batch.png``."""
    import time

    from jaxbal import multihop as mh
    from jaxbal.io import dumps, staged_dir

    t0 = time.perf_counter()
    plans = mh.plan_batch(params, xs, tol=args.tol, progress=not args.quiet,
                          launch_duration=_launch_s(args), **step)
    t_plan = time.perf_counter() - t0
    t0 = time.perf_counter()
    naive = mh.naive_plan(params, xs, tol=args.tol, progress=not args.quiet, **step)
    t_naive = time.perf_counter() - t0
    summary = mh.compare_plans(plans, naive, tol=args.tol)
    rec = {"targets_m": xs, "tol_m": args.tol, "launch_duration": args.launch_duration,
           "naive_launch_duration_s": _launch_s(None), "summary": summary,
           "wall_time_s": {"planner": t_plan, "naive": t_naive},
           "capture_band": mh.CaptureBand()._asdict(), "rest_band": mh.REST_BAND._asdict(),
           "plans": [_plan_record(p) for p in plans],
           "naive": [_plan_record(p) for p in naive]}
    where = ""
    if args.out is not None:
        fig = mh.batch_figure(plans, naive, summary)
        with staged_dir(args.out) as stage:   # hop_to_batch.json and .png together or not at all
            (stage / "hop_to_batch.json").write_text(dumps(rec, indent=2))
            fig.savefig(stage / "hop_to_batch.png", dpi=120, bbox_inches="tight")
        where = f" -> {args.out}"
    s = summary
    print(f"jaxbal hop-to: {s['reached']} of {s['targets']} targets reached within "
          f"{args.tol * 1e3:g} mm (median |error| {s['median_abs_error_m'] * 1e3:.2f} mm, "
          f"median time {_fmt(s['median_total_time_s'], unit=' s')}); naive plan: "
          f"{s['naive_at_rest']} at rest, median |error| "
          f"{_fmt(s['naive_median_abs_error_m'], 1e3, '.1f', ' mm')}; time ratio planned/naive "
          f"(both at rest, median) {_fmt(s.get('time_ratio_median'), spec='.3f')}; "
          f"{t_plan:.0f} s{where}")
    for p in plans:
        if not p.met:
            print(f"  {p.target_m:g} m: {p.message}")
    return 0 if s["reached"] == s["targets"] else 1


def _fmt(v, scale=1.0, spec=".2f", unit="") -> str:
    """``v * scale`` formatted, or "none" where a summary has no value (no target qualified)."""
    return "none" if v is None else f"{v * scale:{spec}}{unit}"


def _sequence_figures(params, pl, step):
    """The plan's CoM and foot path (figure) and a function writing the GIF of the sequence."""
    import jax
    import jax.numpy as jnp
    import matplotlib
    import numpy as np

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from matplotlib.animation import FuncAnimation, PillowWriter

    from jaxbal import multihop as mh
    from jaxbal.robots import hopper2d as hop

    s = mh.sequence_settings(list(pl.etas), list(pl.hop_lengths), list(pl.poles))
    r = jax.jit(lambda q: mh.simulate_hops(params, q, t_after=mh.T_AFTER,
                                           final_band=mh.REST_BAND,
                                           launch_duration=pl.launch_duration_s, **step))(s)
    n = len(pl.rows)
    offset = np.concatenate([[0.0], np.cumsum(np.asarray(r.t_hop))[:-1]])
    t, q = r.samples()
    com = np.asarray(hop.com(params.body, jnp.asarray(q)))
    fig, axs = plt.subplots(2, 1, figsize=(9, 6))
    axs[0].plot(com[:, 0], com[:, 1], label="CoM")
    axs[0].plot(q[:, 0], np.maximum(q[:, 1], 0.0), label="foot")
    axs[0].axvline(pl.target_m, color="k", ls="--", lw=0.8, label=f"target {pl.target_m:g} m")
    axs[0].set_xlabel("x (m)")
    axs[0].set_ylabel("height (m)")
    axs[0].set_title(f"{n} hop(s) to {pl.target_m:g} m: final foot x {pl.final_x_m:.4f} m "
                     f"({pl.error_m * 1e3:+.2f} mm), {pl.total_time_s:.2f} s", fontsize=10)
    axs[1].plot(t, q[:, 0], label="foot x")
    axs[1].plot(t, com[:, 0], label="CoM x")
    for t0 in offset[1:]:
        axs[1].axvline(t0, color="k", ls=":", lw=0.8)
    axs[1].set_xlabel("time (s); dotted: next launch (capture band entered)")
    axs[1].set_ylabel("x (m)")
    mh.finish_axes(fig, axs)
    body = params.body

    def gif(path, fps=20):
        idx = np.arange(0, len(t), max(1, int(round(1.0 / (fps * np.median(np.diff(t)))))))
        g, ax = plt.subplots(figsize=(8, 2.8))
        ax.set_xlim(-0.4, pl.target_m + 0.6)
        ax.set_ylim(-0.05, 1.3)
        ax.set_aspect("equal")
        ax.axhline(0, color="k", lw=1)
        ax.axvline(pl.target_m, color="k", ls="--", lw=0.8)
        (leg,) = ax.plot([], [], "o-", lw=3, color="C0")
        txt = ax.text(0.02, 0.88, "", transform=ax.transAxes)

        def draw(k):
            x, y, q1, q2 = q[idx[k]]
            knee = (x + body.l1 * np.cos(q1), y + body.l1 * np.sin(q1))
            head = (knee[0] + body.l2 * np.cos(q1 + q2), knee[1] + body.l2 * np.sin(q1 + q2))
            leg.set_data([x, knee[0], head[0]], [y, knee[1], head[1]])
            txt.set_text(f"t = {t[idx[k]]:.2f} s")
            return leg, txt

        FuncAnimation(g, draw, frames=len(idx), blit=True).save(path, writer=PillowWriter(fps=fps))
        plt.close(g)

    return fig, gif


def register(sub) -> None:
    p = sub.add_parser("hop-to",
                       help="plan and simulate hops from rest at x = 0 to rest at a target")
    p.add_argument("--x", nargs="+", default=None,
                   help="target foot position(s), m (0 < x <= 20); several: a batch")
    p.add_argument("--x-range", nargs=3, default=None, metavar=("LO", "HI", "N"),
                   help="a batch of N targets evenly spaced from LO to HI m")
    p.add_argument("--out", default=None,
                   help="output folder (one target: hop_to.json, .png, .gif; several: "
                        "hop_to_batch.json, .png)")
    p.add_argument("--tol", type=positive_float, default=1e-3,
                   help="tolerance on the final position, m (1 mm)")
    p.add_argument("--launch-duration", choices=("auto", "1.0", "1.6"), default="auto",
                   help="launch of each hop, s: 1.0 (its own launch-state table; 0.6 s less "
                        "per hop), 1.6 (the config's), or auto (default: 1.0, then 1.6 for the "
                        "targets 1.0 does not reach)")
    p.add_argument("--config", default="hopper2d", help="hopper parameter file")
    p.set_defaults(func=_hop_to)
    p = sub.add_parser("optimise-launch",
                       help="find a launch state for a given hop length by gradient descent")
    p.add_argument("--hop-length", type=positive_float, required=True, help="target hop length, m")
    p.add_argument("--starts", type=positive_int, default=16,
                   help="launch states refined together (one vmapped hop-with-gradient each "
                        "per iteration)")
    p.add_argument("--out", required=True, help="output folder (launch.json, launch.png)")
    p.add_argument("--tol", type=positive_float, default=1e-3, help="success tolerance, m (1 mm)")
    p.add_argument("--seed", type=nonnegative_int, default=0)
    p.add_argument("--rounds", type=positive_int, default=8, help="iterations before giving up")
    p.add_argument("--box-scale", type=positive_float, default=2.0,
                   help="size of the screening box relative to the thesis's range (default 2)")
    p.add_argument("--launch-pole", type=positive_float, default=None,
                   help="pole p of the launch tracking gains s (s + p)^3 (default 20)")
    p.add_argument("--search-launch-pole", type=positive_float, nargs=2, default=None,
                   metavar=("LO", "HI"),
                   help="search the launch pole too, in [LO, HI] (a fifth variable of the "
                        "Gauss-Newton step; launch.json records the pole found)")
    p.add_argument("--config", default="hopper2d", help="hopper parameter file")
    p.set_defaults(func=_optimise_launch)
