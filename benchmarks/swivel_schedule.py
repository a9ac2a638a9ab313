"""Swivel gains scheduled on the tilt against the hand-tuned set (thesis ch. 5, §5.5, extended).

The success-settling front of ``benchmarks/swivel_front.py`` says that within the four constant
gains of (5.35) recovering more tilted starts costs settling time. The gains that recover large
tilts need not act near upright, though: :class:`jaxbal.control.bend_swivel.ScheduledSwivel`
keeps the hand-tuned set for ``|gamma| <= gamma_lo`` and blends to another set up to
``gamma_hi``. In one run this script measures a grid of such schedules (far sets x blend edges)
on the training draws, picks one by a rule fixed in advance (the highest success rate among the
schedules whose paired median and mean settling-time differences from the hand-tuned set are
<= 0 and <= +5 ms), and re-measures the hand-tuned set, the pick and the committed
``[swivel_optimised]`` set on held-out draws with the settling time resolved to the step.

The pick is the starting point of ``jaxbal tune-swivel --schedule 5 20``, which searches the
schedule's gains (docs/balancer3d.md, "Searched tilt schedule").

Usage: ``python benchmarks/swivel_schedule.py --json out/swivel_schedule.json [--n 300 --seed 0
--n-check 1000 --check-seed 1000]``; the picture goes next to ``--json`` (``.png``).
"""

from __future__ import annotations

import argparse
import os
import sys
import time

import numpy as np

import jaxbal  # noqa: F401

EDGES_DEG = ((5.0, 20.0), (10.0, 25.0), (15.0, 30.0))


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--json", required=True)
    ap.add_argument("--n", type=int, default=300, help="training draws")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--n-check", type=int, default=1000, help="held-out draws")
    ap.add_argument("--check-seed", type=int, default=1000)
    args = ap.parse_args(argv)
    if args.n < 10 or args.n_check < 10:
        ap.error(f"--n and --n-check must be >= 10 (got {args.n}, {args.n_check})")
    if args.seed == args.check_seed:
        ap.error("--seed and --check-seed must differ (the check is on held-out draws)")

    import jax.numpy as jnp
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from jaxbal.control import bend_swivel as bs
    from jaxbal.optimise.gains import robustness
    from jaxbal.robots import balancer3d as b3

    p = b3.load_params()
    hand = bs.HAND_TUNED

    def k(*v):
        return bs.SwivelGains(*(jnp.asarray(float(x)) for x in v))

    far = {"k1=0.7": k(0.7, 8, 24, -3), "k1=1": k(1.0, 8, 24, -3),
           "poles -8": bs.swivel_pole_placement(p, np.radians(60), 8.0, k4=-3.0),
           "poles -10": bs.swivel_pole_placement(p, np.radians(60), 10.0, k4=-3.0)}
    sets = {"hand_tuned": hand}
    for fname, g in far.items():
        for lo, hi in EDGES_DEG:
            sets[f"hand|{fname}|{lo:g}-{hi:g}deg"] = bs.scheduled(hand, g, lo, hi)
    t0 = time.perf_counter()
    train = robustness(p, sets, n=args.n, seed=args.seed)
    t_train = time.perf_counter() - t0
    rows = {}
    for name, s in train["sets"].items():
        pr = s.get("paired", {})
        rows[name] = {"gains": s["gains"], "success_rate": s["success_rate"],
                      "settle_median_s": s["settle_median_s"],
                      "paired_settle_diff_median_s": pr.get("settle_diff_median_s", 0.0),
                      "paired_settle_diff_mean_s": pr.get("settle_diff_mean_s", 0.0),
                      "only_this": pr.get("only_this", 0), "only_ref": pr.get("only_ref", 0)}
        print(f"{name:34s} success {s['success_rate']:.3f}  median settling "
              f"{s['settle_median_s']:.3f} s  paired diff "
              f"{rows[name]['paired_settle_diff_median_s']:+.3f}/"
              f"{rows[name]['paired_settle_diff_mean_s']:+.4f} s", flush=True)
    ok = [n for n, r in rows.items() if n != "hand_tuned"
          and r["paired_settle_diff_median_s"] <= 0.0 and r["paired_settle_diff_mean_s"] <= 5e-3]
    if not ok:
        print("no schedule keeps the hand-tuned settling time on the training draws")
        return 1
    pick = max(ok, key=lambda n: (rows[n]["success_rate"], -rows[n]["paired_settle_diff_mean_s"]))
    print(f"picked on the training draws: {pick}", flush=True)
    check_sets = {"hand_tuned": hand, pick: sets[pick],
                  "optimised": bs.load_swivel_gains("balancer3d", "swivel_optimised")}
    t0 = time.perf_counter()
    check = robustness(p, check_sets, n=args.n_check, seed=args.check_seed, save_every=1)
    t_check = time.perf_counter() - t0
    held = {}
    for name, s in check["sets"].items():
        pr = s.get("paired", {})
        held[name] = {"gains": s["gains"], "success_rate": s["success_rate"],
                      "n_success": s["n_success"], "settle_median_s": s["settle_median_s"],
                      "settle_p90_s": s["settle_p90_s"],
                      "paired": {k2: v for k2, v in pr.items() if k2 != "reference"}}
        both = s["success"] & check["sets"]["hand_tuned"]["success"]
        d = s["settle"][both] - check["sets"]["hand_tuned"]["settle"][both]
        held[name]["paired_share_slower"] = float((d > 1e-9).mean()) if both.any() else 0.0
        held[name]["paired_share_faster"] = float((d < -1e-9).mean()) if both.any() else 0.0
        print(f"held out  {name:34s} success {s['success_rate']:.3f}  median settling "
              f"{s['settle_median_s']:.3f} s  p90 {s['settle_p90_s']:.3f} s  {pr}", flush=True)

    stem = os.path.splitext(os.path.abspath(args.json))[0]
    fig, ax = plt.subplots(figsize=(7, 4.5))
    for name, r in rows.items():
        mk = "*" if name == "hand_tuned" else ("D" if name == pick else "o")
        ax.scatter(r["settle_median_s"], 100 * r["success_rate"], marker=mk,
                   s=120 if mk != "o" else 30, color="k" if mk == "*" else None)
    for name, r in held.items():
        ax.scatter(r["settle_median_s"], 100 * r["success_rate"], marker="s", facecolors="none",
                   edgecolors="r", s=60)
        ax.annotate(f"{name} (held out)", (r["settle_median_s"], 100 * r["success_rate"]),
                    fontsize=6, color="r")
    ax.set_xlabel("median settling time of the successes (s)")
    ax.set_ylabel("success rate (%)")
    ax.set_title(f"tilt-scheduled swivel gains: {args.n} training draws (dots; star hand-tuned, "
                 f"diamond the pick), {args.n_check} held out (red)", fontsize=8)
    ax.grid(alpha=0.3)
    fig.tight_layout()
    fig.savefig(stem + ".png", dpi=120)
    rec = {"training": {"n": args.n, "seed": args.seed, "wall_s": t_train, "sets": rows},
           "rule": "max success among schedules with paired median settling diff <= 0 and "
                   "paired mean <= +5 ms (training draws)",
           "pick": pick,
           "held_out": {"n": args.n_check, "seed": args.check_seed, "wall_s": t_check,
                        "settle_resolution_s": check["dt"], "sets": held}}
    from jaxbal.io import write_json

    write_json(args.json, rec, indent=2)  # strict JSON, via a temporary name
    print(f"-> {args.json} ({t_train:.0f} s training, {t_check:.0f} s held out)")
    return 0


if __name__ == "__main__":
    sys.exit(main())
