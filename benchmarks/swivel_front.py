"""Success rate against settling time over a grid of swivel gains (thesis ch. 5, §5.5).

The robustness sweep of ``jaxbal tune-swivel`` scores a gain set by two numbers: the share of
random stationary starts it straightens (success rate) and the median settling time of those
it does. This script maps both over a grid of (k1, k2, k3) (k4 does not act in straightening:
(5.34)) on one set of draws, marks the sets that no other set beats on both numbers (the
non-dominated front), and re-measures the hand-tuned set, the committed ``[swivel_optimised]``
set and the front's fastest-at-least-as-robust members on held-out draws, all in one run.

Usage: ``python benchmarks/swivel_front.py --json out/swivel_front.json [--n 300 --seed 0
--n-check 1000 --check-seed 1000]``; the picture goes next to ``--json`` (``.png``).
"""

from __future__ import annotations

import argparse
import itertools
import os
import sys
import time

import numpy as np

import jaxbal  # noqa: F401
from jaxbal.stats import pareto_front

K1 = (0.35, 0.5, 0.7, 1.0, 1.3, 1.6, 2.0)
K23 = ((5.0, 16.0), (8.0, 24.0), (12.0, 36.0), (16.0, 48.0), (20.0, 60.0), (24.0, 72.0))


def summary(rob, ref="hand_tuned"):
    """Per set: gains, success rate, settling times and the paired comparison with ``ref``."""
    from jaxbal.optimise.gains import paired_outcomes

    out = {}
    h = rob["sets"][ref]
    for name, s in rob["sets"].items():
        out[name] = {"gains": s["gains"], "success_rate": s["success_rate"],
                     "settle_median_s": s["settle_median_s"], "settle_p90_s": s["settle_p90_s"],
                     "vs_" + ref: paired_outcomes(s["success"], s["settle"], h["success"],
                                                  h["settle"])}
    return out


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--json", required=True)
    ap.add_argument("--n", type=int, default=300, help="draws for the grid")
    ap.add_argument("--seed", type=int, default=0, help="seed of the grid's draws")
    ap.add_argument("--n-check", type=int, default=1000, help="held-out draws")
    ap.add_argument("--check-seed", type=int, default=1000)
    args = ap.parse_args(argv)
    for name in ("n", "n_check"):
        if getattr(args, name) < 1:
            ap.error(f"--{name.replace('_', '-')} must be >= 1, got {getattr(args, name)}")

    import jax.numpy as jnp
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from jaxbal.control import bend_swivel as bs
    from jaxbal.optimise import gains as og
    from jaxbal.robots import balancer3d as b3

    p = b3.load_params()
    hand = bs.HAND_TUNED
    opt = bs.load_swivel_gains("balancer3d", "swivel_optimised")

    def mk(k1, k2, k3):
        return bs.SwivelGains(*(jnp.asarray(float(x)) for x in (k1, k2, k3, hand.k4)))

    sets = {"hand_tuned": hand, "optimised": opt}
    for k1, (k2, k3) in itertools.product(K1, K23):
        sets[f"{k1:g}_{k2:g}_{k3:g}"] = mk(k1, k2, k3)
    t0 = time.perf_counter()
    rob = og.robustness(p, sets, n=args.n, seed=args.seed)
    t_grid = time.perf_counter() - t0
    grid = summary(rob)
    names = list(grid)
    succ = [grid[k]["success_rate"] for k in names]
    med = [grid[k]["settle_median_s"] for k in names]
    fr = [names[i] for i in pareto_front(succ, med)]
    h = grid["hand_tuned"]
    # held out: the front's sets at least as robust as the hand-tuned one (its fastest three),
    # the front's sets at least as fast (its most robust three), and the two named sets
    robust = sorted((k for k in fr if grid[k]["success_rate"] >= h["success_rate"]),
                    key=lambda k: grid[k]["settle_median_s"])[:3]
    fast = sorted((k for k in fr if grid[k]["settle_median_s"] <= h["settle_median_s"]),
                  key=lambda k: -grid[k]["success_rate"])[:3]
    check = {"hand_tuned": hand, "optimised": opt}
    for k in robust + fast:
        check.setdefault(k, sets[k])
    t1 = time.perf_counter()
    rob_c = og.robustness(p, check, n=args.n_check, seed=args.check_seed)
    t_check = time.perf_counter() - t1
    held = summary(rob_c)
    for k, v in held.items():
        print(f"held out {k:14s} success {v['success_rate']:.3f} median settle "
              f"{v['settle_median_s']:.2f} s  vs hand: +{v['vs_hand_tuned']['only_this']} "
              f"-{v['vs_hand_tuned']['only_ref']} draws (McNemar p "
              f"{v['vs_hand_tuned']['mcnemar_p']:.2g}), paired settle "
              f"{v['vs_hand_tuned']['settle_diff_median_s']:+.3f} s")
    dominates = [k for k, v in held.items() if k != "hand_tuned"
                 and v["success_rate"] > held["hand_tuned"]["success_rate"]
                 and v["settle_median_s"] < held["hand_tuned"]["settle_median_s"]]
    out = {"grid_draws": {"n": args.n, "seed": args.seed}, "grid": grid, "front": fr,
           "held_out_draws": {"n": args.n_check, "seed": args.check_seed}, "held_out": held,
           "held_out_sets_beating_hand_tuned_on_both": dominates,
           "wall_s": {"grid": t_grid, "held_out": t_check}, "precision": "float64"}
    os.makedirs(os.path.dirname(os.path.abspath(args.json)), exist_ok=True)
    from jaxbal.io import write_json

    write_json(args.json, out, indent=2)  # strict JSON, via a temporary name

    fig, ax = plt.subplots(figsize=(7.5, 5.0))
    k1s = np.array([float(k.split("_")[0]) for k in names[2:]])
    sc = ax.scatter(np.array(med[2:]), 100 * np.array(succ[2:]), c=np.log(k1s), cmap="viridis",
                    s=28, label="grid (k1, k2, k3 = 3 k2)")
    cb = fig.colorbar(sc, ax=ax)
    ticks = np.log(np.array(K1))
    cb.set_ticks(ticks, labels=[f"{k:g}" for k in K1])
    cb.set_label("k1")
    fi = sorted((names.index(k) for k in fr), key=lambda i: med[i])
    ax.plot([med[i] for i in fi], [100 * succ[i] for i in fi], "k--", lw=0.8,
            label="non-dominated front")
    for k, mkr, col in (("hand_tuned", "*", "C3"), ("optimised", "D", "C1")):
        ax.plot(grid[k]["settle_median_s"], 100 * grid[k]["success_rate"], mkr, color=col, ms=11,
                label=k.replace("_", "-"))
    ax.set_xlabel("median settling time of the successes (s)")
    ax.set_ylabel("success rate (%)")
    ax.set_title(f"Straightening from {args.n} random starts (seed {args.seed}), k4 = "
                 f"{float(hand.k4):g}", fontsize=10)
    ax.grid(alpha=0.3)
    ax.legend(fontsize=8, loc="lower right")
    fig.tight_layout()
    fig.savefig(os.path.splitext(args.json)[0] + ".png", dpi=120)
    print(f"grid {len(names)} sets x {args.n} draws: {t_grid:.0f} s; held out {len(check)} x "
          f"{args.n_check}: {t_check:.0f} s; front: {fr}; beating hand-tuned on both (held out): "
          f"{dominates or 'none'}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
