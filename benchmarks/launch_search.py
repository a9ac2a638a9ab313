"""Gradient search vs trial and error for the hop's launch state (thesis ch. 4).

In one run, for each seed: the gradient search (:func:`jaxbal.optimise.launch.search_launch`)
and the trial-and-error baseline (random sampling of eta^d in a box twice the size of the
thesis's range) race to a launch state whose hop lands within 1 mm of the target and rebalances.
Reported: simulated hops and wall time to success for each, their medians over the seeds, and the
ratio. Every simulated hop counts, forward or with tangents (a Gauss–Newton hop-gradient costs
two to four forward hops of wall time at 10 kHz; the wall times show that).

Usage: ``python benchmarks/launch_search.py --json out/bench_launch.json [--seeds 5]
[--first-seed 0]``

``--map N`` instead draws the batched map: hop length and success over an N x N grid of
(q1, dq2) around a launch state (the other two components fixed), N^2 hops in one vmapped,
jitted function, evaluated in chunks of ``--chunk`` hops (one vmap over all N^2 hops at once
ran for more than 49 min on the 2-core machine without finishing; chunks keep the working set
in cache), saved as JSON/NPZ and a picture next to ``--json``.

``--box-rate N`` instead measures the baseline's per-draw success rate on N uniform draws in
the box (chunks of ``--chunk``; seed ``--first-seed`` + 5000, unused by the race): with it the
median hops of trial and error, and the highest ratio a search can reach that needs two hops
(its first hop not already a success), follow without running the race (:func:`box_rate`).
"""

from __future__ import annotations

import argparse
import os
import statistics
import sys
import time

import jaxbal  # noqa: F401
from jaxbal.optimise.launch import make_hop_fn, random_search, search_launch, to_json
from jaxbal.robots import hopper2d as hop
from jaxbal.stats import bootstrap_median_ratio_interval, geometric_count_median, wilson_interval


def hop_map(params, args) -> int:
    import jax.numpy as jnp
    import matplotlib
    import numpy as np

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    # a 0.5 m launch state of the race (seed 24), inside the thesis's range
    base = np.array([2.01503881, -1.4686716, -4.36683942, 7.4897698])
    n = args.map
    q1 = np.linspace(1.95, 2.10, n)
    dq2 = np.linspace(6.9, 8.1, n)
    Q1, DQ2 = np.meshgrid(q1, dq2)
    etas = np.tile(base, (n * n, 1))
    etas[:, 0], etas[:, 3] = Q1.ravel(), DQ2.ravel()
    batch_fn, _ = make_hop_fn(params, hop_length=args.target)
    from tqdm import tqdm

    chunk = min(args.chunk, n * n)
    pad = (-len(etas)) % chunk
    etas_p = np.vstack([etas, np.repeat(etas[-1:], pad, 0)])
    t0 = time.perf_counter()
    parts = []
    for k in tqdm(range(0, len(etas_p), chunk), desc="hop map", unit="chunk"):
        s = batch_fn(jnp.asarray(etas_p[k:k + chunk]))
        parts.append({key: np.asarray(s[key]) for key in ("hop_length_m", "rebalanced",
                                                          "landing_capture_error_m")})
    s = {key: np.concatenate([p[key] for p in parts])[: n * n] for key in parts[0]}
    hl = s["hop_length_m"].reshape(n, n)
    ok = s["rebalanced"].reshape(n, n)
    xi = s["landing_capture_error_m"].reshape(n, n)
    wall = time.perf_counter() - t0
    stem = os.path.splitext(os.path.abspath(args.json))[0]
    np.savez(stem + ".npz", q1=q1, dq2=dq2, hop_length_m=hl, rebalanced=ok, base=base,
             landing_capture_error_m=xi)
    fig, (a1, a2, a3) = plt.subplots(1, 3, figsize=(16, 4.2), sharey=True)
    m = a1.pcolormesh(q1, dq2, np.where(np.isfinite(hl), hl, np.nan), shading="nearest",
                      cmap="viridis", vmin=0.0, vmax=1.0)
    fig.colorbar(m, ax=a1, label="hop length (m)")
    a1.set_title("hop length")
    err = np.where(ok, np.abs(hl - args.target) * 1e3, np.nan)
    m2 = a2.pcolormesh(q1, dq2, err, shading="nearest", cmap="magma_r", vmin=0, vmax=20)
    fig.colorbar(m2, ax=a2, label="|hop - 0.5 m| (mm), rebalancing hops only")
    a2.set_title(f"rebalancing hops: {ok.mean():.1%} of {n * n}")
    m3 = a3.pcolormesh(q1, dq2, np.clip(xi, -0.3, 0.3), shading="nearest", cmap="coolwarm",
                       vmin=-0.3, vmax=0.3)
    a3.contour(q1, dq2, ok.astype(float), levels=[0.5], colors="k", linewidths=0.8)
    fig.colorbar(m3, ax=a3, label="capture-point offset at touch-down $\\xi$ (m)")
    a3.set_title("landing capture error (black: rebalancing set)")
    for a in (a1, a2, a3):
        a.set_xlabel("$q_1$ of the launch state (rad)")
    a1.set_ylabel("$\\dot q_2$ of the launch state (rad/s)")
    fig.suptitle(f"{n * n} hops, vmapped in chunks of {chunk} ({wall:.0f} s); q2, dq1 fixed at "
                 f"{base[1]:.4f}, {base[2]:.4f}")
    fig.savefig(stem + ".png", dpi=110, bbox_inches="tight")
    out = {"n_hops": n * n, "chunk": chunk, "wall_s": wall, "hops_per_s": n * n / wall,
           "rebalanced_fraction": float(ok.mean()),
           "within_1mm_fraction": float(np.mean(ok & (np.abs(hl - args.target) <= 1e-3))),
           "base_eta": base.tolist(), "q1_range": [q1[0], q1[-1]],
           "dq2_range": [dq2[0], dq2[-1]], "precision": "float64"}
    from jaxbal.io import dumps, write_json

    write_json(args.json, out, indent=2)  # strict JSON, via a temporary name
    print(dumps(out))
    return 0


def box_rate(params, args) -> int:
    """Success rate of one trial of the baseline, measured on ``--box-rate N`` box draws.

    A trial of the baseline is one uniform draw in the box; its count of hops to success is
    geometric with the per-draw success probability ``p`` (within ``--tol`` of the target and
    rebalancing), so its median over many seeds is the smallest n with 1 - (1 - p)^n >= 1/2.
    With ``p`` measured on N draws (Wilson 95 % interval) this gives the trial median the race
    estimates with a few dozen seeds, and the largest ratio any search can reach whose first
    hop is not already a success: median / 2.
    """
    import jax.numpy as jnp
    import numpy as np
    from tqdm import tqdm

    from jaxbal.optimise.launch import sample_box

    n = args.box_rate
    chunk = min(args.chunk, n)
    batch_fn, _ = make_hop_fn(params, hop_length=args.target)
    etas = sample_box(np.random.default_rng(args.first_seed + 5000), n)
    etas_p = np.vstack([etas, np.repeat(etas[-1:], (-n) % chunk, 0)])
    t0 = time.perf_counter()
    hl, ok, xi = [], [], []
    for k in tqdm(range(0, len(etas_p), chunk), desc="box draws", unit="chunk"):
        s = batch_fn(jnp.asarray(etas_p[k:k + chunk]))
        hl.append(np.asarray(s["hop_length_m"]))
        ok.append(np.asarray(s["rebalanced"]))
        xi.append(np.asarray(s["landing_capture_error_m"]))
    hl, ok, xi = (np.concatenate(a)[:n] for a in (hl, ok, xi))
    wall = time.perf_counter() - t0
    stem = os.path.splitext(os.path.abspath(args.json))[0]
    os.makedirs(os.path.dirname(stem), exist_ok=True)
    np.savez(stem + ".npz", eta=etas, hop_length_m=hl, rebalanced=ok,
             landing_capture_error_m=xi)
    plot_box_rate(stem + ".npz", stem + ".png", args.target, args.tol)
    win = ok & (np.abs(hl - args.target) <= args.tol)
    k = int(win.sum())
    p_lo, p_hi = wilson_interval(k, n)

    med = geometric_count_median(k / n)
    out = {"n_draws": n, "tol_m": args.tol, "target_m": args.target, "wall_s": wall,
           "successes": k, "rebalanced_fraction": float(ok.mean()),
           "success_rate": k / n, "success_rate_95ci": [p_lo, p_hi],
           "trial_median_hops": med,
           "trial_median_hops_95ci": [geometric_count_median(p_hi), geometric_count_median(p_lo)],
           "ratio_ceiling_if_gradient_needs_2_hops": med / 2,
           "ratio_ceiling_95ci": [geometric_count_median(p_hi) / 2, geometric_count_median(p_lo) / 2],
           "seed": args.first_seed + 5000, "precision": "float64"}
    from jaxbal.io import to_jsonable

    out = to_jsonable(out)  # no success: the medians are "inf", as jaxbal's JSON writes them
    from jaxbal.io import dumps, write_json

    write_json(args.json, out, indent=2)  # strict JSON, via a temporary name
    print(dumps(out))
    return 0


def plot_box_rate(npz: str, png: str, target: float, tol: float) -> None:
    """Picture of the box draws of :func:`box_rate`: the hop-length error of the rebalancing
    hops (with the +-tol window of the race), and the share of hops that rebalance against the
    capture-point offset xi at touch-down."""
    import matplotlib
    import numpy as np

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    d = np.load(npz)
    hl, ok, xi = d["hop_length_m"], d["rebalanced"], d["landing_capture_error_m"]
    err = (hl - target) * 1e3
    win = ok & (np.abs(err) <= tol * 1e3)
    fig, (a1, a2) = plt.subplots(1, 2, figsize=(12, 4.2))
    a1.hist(np.clip(err[ok], -10, 10), bins=np.linspace(-10, 10, 81), color="tab:blue")
    a1.axvspan(-tol * 1e3, tol * 1e3, color="tab:green", alpha=0.25,
               label=f"within {tol * 1e3:g} mm: {win.sum()} of {ok.sum()} rebalancing hops")
    a1.set_xlabel(f"hop length - {target} m (mm), clipped to +-10")
    a1.set_ylabel("rebalancing hops")
    a1.set_title(f"{len(hl)} draws in the box: {ok.mean():.1%} rebalance, "
                 f"{win.mean():.1%} succeed")
    a1.legend(loc="upper left", fontsize=8)
    edges = np.linspace(-0.15, 0.1, 26)
    mid = 0.5 * (edges[1:] + edges[:-1])
    sel = np.isfinite(xi)
    cnt, _ = np.histogram(xi[sel], edges)
    reb, _ = np.histogram(xi[sel & ok], edges)
    share = np.where(cnt > 0, reb / np.maximum(cnt, 1), np.nan)
    a2.bar(mid, share, width=0.9 * (edges[1] - edges[0]), color="tab:orange")
    for x, c in zip(mid, cnt, strict=True):
        a2.text(x, 1.02, str(c), ha="center", fontsize=6, rotation=90)
    a2.set_ylim(0, 1.15)
    a2.set_xlabel("capture-point offset at touch-down $\\xi$ (m)")
    a2.set_ylabel("share of hops that rebalance")
    a2.set_title("rebalancing against $\\xi$ (numbers: draws per bin)")
    for a in (a1, a2):
        a.grid(alpha=0.3)
    fig.tight_layout()
    fig.savefig(png, dpi=110)
    plt.close(fig)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--json", required=True)
    ap.add_argument("--seeds", type=int, default=5)
    ap.add_argument("--first-seed", type=int, default=0,
                    help="seeds first-seed ... first-seed + seeds - 1 (to extend a run)")
    ap.add_argument("--target", type=float, default=0.5)
    ap.add_argument("--tol", type=float, default=1e-3)
    ap.add_argument("--starts", type=int, default=1,
                    help="launch states refined together by the gradient search")
    ap.add_argument("--batch", type=int, default=32, help="trial-and-error batch per call")
    ap.add_argument("--map", type=int, default=0, help="draw an N x N map instead (N^2 hops)")
    ap.add_argument("--chunk", type=int, default=256,
                    help="hops per vmapped call in --map and --box-rate")
    ap.add_argument("--box-rate", type=int, default=0,
                    help="measure the baseline's per-draw success rate on N box draws instead")
    args = ap.parse_args(argv)
    params = hop.load_params()
    if args.map < 0 or args.box_rate < 0 or args.chunk < 1:
        ap.error(f"--map and --box-rate must be >= 0 and --chunk >= 1 (got {args.map}, "
                 f"{args.box_rate}, {args.chunk})")
    if args.map:
        return hop_map(params, args)
    if args.box_rate:
        return box_rate(params, args)
    batch_fn, jac_fn = make_hop_fn(params, hop_length=args.target)
    t0 = time.perf_counter()
    import jax.numpy as jnp
    import numpy as np

    from jaxbal.optimise.launch import sample_box

    batch_fn(jnp.asarray(sample_box(np.random.default_rng(99), args.batch)))
    jac_fn(jnp.asarray(sample_box(np.random.default_rng(99), args.starts)))
    compile_s = time.perf_counter() - t0
    rows = []
    if args.seeds < 1 or args.first_seed < 0:
        ap.error(f"--seeds must be >= 1 and --first-seed >= 0 (got {args.seeds}, "
                 f"{args.first_seed})")
    for seed in range(args.first_seed, args.first_seed + args.seeds):
        g = search_launch(jac_fn, args.target, tol=args.tol, seed=seed,
                          starts=args.starts, progress=False)
        r = random_search(batch_fn, args.target, tol=args.tol, seed=1000 + seed, batch=args.batch)
        rows.append({"seed": seed, "gradient": to_json(g), "trial_and_error": to_json(r)})
        print(f"seed {seed}: gradient {g.hops_simulated} hops {g.wall_time_s:.0f} s "
              f"({g.message}); trial and error {r.hops_simulated} hops {r.wall_time_s:.0f} s "
              f"({r.message})", flush=True)
    gh = [row["gradient"]["hops_simulated"] for row in rows]
    rh = [row["trial_and_error"]["hops_simulated"] for row in rows]
    gw = [row["gradient"]["wall_time_s"] for row in rows]
    rw = [row["trial_and_error"]["wall_time_s"] for row in rows]
    out = {
        "target_m": args.target, "tol_m": args.tol, "box": "twice the thesis's range",
        "compile_s": compile_s,
        "gradient_success": [row["gradient"]["success"] for row in rows],
        "trial_success": [row["trial_and_error"]["success"] for row in rows],
        "gradient_hops": gh, "trial_hops": rh,
        "gradient_hops_median": statistics.median(gh), "trial_hops_median": statistics.median(rh),
        "hops_ratio_trial_over_gradient": statistics.median(rh) / statistics.median(gh),
        "hops_ratio_bootstrap_95ci": bootstrap_median_ratio_interval(rh, gh),
        "gradient_wall_median_s": statistics.median(gw), "trial_wall_median_s": statistics.median(rw),
        "wall_ratio_trial_over_gradient": statistics.median(rw) / statistics.median(gw),
        "runs": rows, "precision": "float64",
    }
    os.makedirs(os.path.dirname(os.path.abspath(args.json)), exist_ok=True)
    from jaxbal.io import write_json

    write_json(args.json, out, indent=2)  # strict JSON, via a temporary name
    print(f"median hops: gradient {out['gradient_hops_median']}, trial and error "
          f"{out['trial_hops_median']} (x{out['hops_ratio_trial_over_gradient']:.1f}, bootstrap "
          f"95 % interval {out['hops_ratio_bootstrap_95ci'][0]:.1f}"
          f"-{out['hops_ratio_bootstrap_95ci'][1]:.1f}); median wall "
          f"{out['gradient_wall_median_s']:.0f} s vs {out['trial_wall_median_s']:.0f} s")
    return 0


if __name__ == "__main__":
    sys.exit(main())
