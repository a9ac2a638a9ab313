"""The thesis's hop (§4.2.2-§4.3) against the two poles chapter 4 leaves unstated.

Chapter 4 gives no gains for the launch: neither the pole of the balancing run (3.11) whose time
reversal is the launch reference (``pole_reference``) nor the pole of the tracking law (4.9)
(``pole_track``). This script simulates the hop from the thesis's launch state
eta^d = (2.04, -1.45, -4.4, 7.5), L_H = 0.5 m, over a grid of both (one vmapped call per
feedforward setting, at the configured step sizes), and prints, for each pair, the numbers
the thesis reports: the launch error TEP at eta^a (thesis 0.020), the flight time (0.286 s),
the total slip (4.07 cm), the hop length (49.26 cm), the final foot position (53.39 cm), and
whether the robot rebalances, how long the launch loses contact in the crouch (the thesis: about
0.1 s at about 1.1 s) and whether the reversed balancing run is upright at the cut.

With ``--range N`` it instead draws N launch states uniformly in the thesis's range
(2, -1.4, -4.25, 7.2)...(2.07, -1.5, -4.55, 7.8) (§4.2.2; seed 2026) and, for each pole pair of
``--pairs``, prints the median TEP, how many launches reach TEP <= 0.05, how many hops rebalance
and the median flight time and slip of those that do: whether a pair that fits the thesis's
one hop also suits the launch states around it (h = 1e-4 s).

Usage: ``python benchmarks/launch_fidelity.py [--json FILE] [--track 20,40,60] [--ref 5,6]
[--no-feedforward]``; ``python benchmarks/launch_fidelity.py --range 128 [--pairs 20:5,100:5.5]``.
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))  # this checkout's jaxbal
import jaxbal  # noqa: E402,F401  (float64)

THESIS = {"tep_min": 0.020, "flight_duration_s": 0.286, "total_slip_m": 0.0407,
          "hop_length_m": 0.4926, "final_foot_x_m": 0.5339}
KEYS = ("tep_min", "flight_duration_s", "total_slip_m", "hop_length_m", "final_foot_x_m",
        "contact_lost_in_launch_s", "rebalanced", "takeoff_time_s")


def sweep(tracks, refs, feedforward=True, h=None):
    import jax
    import jax.numpy as jnp

    from jaxbal.hopsim import default_settings, hop_summary, simulate_hop
    from jaxbal.robots import hopper2d as hop

    P = hop.load_params()
    sim = hop.simulation_settings()
    h = sim["h"] if h is None else h

    def one(pt, pr):
        s = default_settings(pole_track=pt, pole_reference=pr)
        run = simulate_hop(P, s, h=h, save_every=100, feedforward=feedforward)
        r = hop_summary(P, run)
        out = {k: r[k] for k in KEYS}
        out["eta_actual"] = r["eta_actual"]
        out["reference_upright"] = run.ref.found_upright
        return out

    PT, PR = (a.ravel() for a in np.meshgrid(np.asarray(tracks, float), np.asarray(refs, float),
                                             indexing="ij"))
    res = jax.jit(jax.vmap(one))(jnp.asarray(PT), jnp.asarray(PR))
    rows = []
    for i in range(PT.size):
        row = {"pole_track": float(PT[i]), "pole_reference": float(PR[i]),
               "feedforward": feedforward}
        for k, v in res.items():
            v = np.asarray(v[i])
            row[k] = v.tolist() if v.ndim else (bool(v) if v.dtype == bool else float(v))
        rows.append(row)
    return rows


RANGE_LO = (2.0, -1.4, -4.25, 7.2)
RANGE_HI = (2.07, -1.5, -4.55, 7.8)


def range_check(n, pairs, seed=2026):
    import jax
    import jax.numpy as jnp

    from jaxbal.hopsim import default_settings, hop_summary, simulate_hop
    from jaxbal.robots import hopper2d as hop

    P = hop.load_params()
    lo, hi = np.asarray(RANGE_LO), np.asarray(RANGE_HI)
    etas = lo + np.random.default_rng(seed).random((n, 4)) * (hi - lo)

    def one(eta, pt, pr):
        s = default_settings(eta_d=eta, pole_track=pt, pole_reference=pr)
        r = hop_summary(P, simulate_hop(P, s, h=1e-4, save_every=200))
        return {k: r[k] for k in ("tep_min", "rebalanced", "flight_duration_s", "total_slip_m")}

    f = jax.jit(jax.vmap(one, in_axes=(0, None, None)))
    print(f"{n} launch states in the thesis's range (seed {seed}), h = 1e-4 s")
    print("  p_tr p_ref  median_TEP  TEP<=0.05  rebalanced  flight_s  slip_cm (rebalanced)")
    for pt, pr in pairs:
        r = jax.tree_util.tree_map(np.asarray, f(jnp.asarray(etas), pt, pr))
        ok = r["rebalanced"].astype(bool)
        fl = np.median(r["flight_duration_s"][ok]) if ok.any() else np.nan
        sl = 100 * np.median(r["total_slip_m"][ok]) if ok.any() else np.nan
        print(f"{pt:6.1f} {pr:5.2f}  {np.median(r['tep_min']):10.3f}  {int(np.sum(r['tep_min'] <= 0.05)):9d}"
              f"  {int(ok.sum()):6d}/{n}  {fl:8.3f}  {sl:7.2f}")


def _fmt(r):
    return (f"{r['pole_track']:6.1f} {r['pole_reference']:5.2f} {r['tep_min']:7.4f} "
            f"{r['flight_duration_s']:7.4f} {100 * r['total_slip_m']:7.2f} "
            f"{100 * r['hop_length_m']:7.2f} {100 * r['final_foot_x_m']:7.2f} "
            f"{r['contact_lost_in_launch_s']:6.3f} {int(r['rebalanced']):3d} "
            f"{int(r['reference_upright']):3d}  "
            + " ".join(f"{e:7.4f}" for e in r["eta_actual"]))


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--track", default="20,30,40,50,60,70,80,90,100,110,120",
                    help="poles of the tracking law (4.9), comma-separated")
    ap.add_argument("--ref", default="5,5.25,5.4,5.5,5.6,5.75,6",
                    help="poles of the reversed balancing run (3.11), comma-separated")
    ap.add_argument("--no-feedforward", action="store_true",
                    help="the thesis's law (4.9) without the reference torque")
    ap.add_argument("--json", help="write the rows to this file")
    ap.add_argument("--range", type=int, default=0,
                    help="instead: N random launch states of the thesis's range per pole pair")
    ap.add_argument("--pairs", default="20:5,100:5.5,110:5.4,90:5.6,60:6",
                    help="pole pairs track:reference for --range")
    a = ap.parse_args(argv)
    if a.range:
        try:
            pairs = [tuple(float(x) for x in v.split(":")) for v in a.pairs.split(",")]
            assert all(len(q) == 2 and min(q) > 0 for q in pairs)
        except (ValueError, AssertionError):
            print("launch_fidelity: --pairs must be positive track:reference pairs, "
                  "comma-separated", file=sys.stderr)
            return 2
        if a.range < 1:
            print("launch_fidelity: --range must be positive", file=sys.stderr)
            return 2
        range_check(a.range, pairs)
        return 0
    try:
        tracks = [float(v) for v in a.track.split(",")]
        refs = [float(v) for v in a.ref.split(",")]
    except ValueError:
        print("launch_fidelity: --track/--ref must be comma-separated numbers", file=sys.stderr)
        return 2
    if min(tracks + refs) <= 0:
        print("launch_fidelity: poles must be positive", file=sys.stderr)
        return 2
    t0 = time.perf_counter()
    rows = sweep(tracks, refs, feedforward=not a.no_feedforward)
    print(f"{len(rows)} hops in {time.perf_counter() - t0:.0f} s (thesis: TEP 0.020, flight "
          f"0.286 s, slip 4.07 cm, hop 49.26 cm, final foot 53.39 cm)")
    print("  p_tr p_ref     TEP  flight  slip_cm  hop_cm final_cm lost_s reb upr  eta_actual")
    for r in rows:
        print(_fmt(r))
    if a.json:
        from jaxbal.io import write_json

        write_json(a.json, {"thesis": THESIS, "rows": rows}, indent=1)
    return 0


if __name__ == "__main__":
    sys.exit(main())
