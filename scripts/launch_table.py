"""Search a launch-state table for a launch duration: one rebalancing state per hop length.

For each commanded hop length L_H of ``--lengths`` (default 0.3, 0.4, ..., 0.7 m),
:func:`jaxbal.optimise.launch.search_launch` looks for a launch state whose hop with a launch of
``--launch-duration`` s is ``L_H`` within ``--tol`` and lands with its capture error xi inside
``--xi LO HI`` (``require_band``), from ``--starts`` starts. The first start, and the launch
pole, are :func:`jaxbal.multihop.warm_start` of L_H (``LAUNCH_TABLE``, the 1.6-s launch's rows,
interpolated). A state found must also chain: three hops in a row from the capture band, at the
config's step (:func:`jaxbal.multihop.chaining_rows`); if not, the next seed is tried. Printed
and written (``--out``): each row's state at full precision, its hop, xi and seed.
``jaxbal.multihop.LAUNCH_TABLE_1S`` is this script's output with the defaults.

Usage: ``python scripts/launch_table.py [--launch-duration 1.0] [--out FILE.json]``
(about 2 min).
"""

from __future__ import annotations

import argparse
import sys

import numpy as np

import jaxbal  # noqa: F401  (float64)
from jaxbal import multihop as mh
from jaxbal.io import write_json
from jaxbal.optimise import launch as ol
from jaxbal.robots import hopper2d as hop


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--launch-duration", type=float, default=1.0)
    ap.add_argument("--xi", type=float, nargs=2, default=[-0.006, 0.002], metavar=("LO", "HI"))
    ap.add_argument("--tol", type=float, default=1e-3)
    ap.add_argument("--starts", type=int, default=4)
    ap.add_argument("--seeds", type=int, default=6)
    ap.add_argument("--lengths", type=float, nargs="+",
                    default=[0.3, 0.4, 0.5, 0.6, 0.7])
    ap.add_argument("--out", default=None)
    args = ap.parse_args(argv)
    if not args.xi[0] < args.xi[1]:
        ap.error(f"--xi LO HI needs LO < HI, got {args.xi}")
    params = hop.load_params()
    rows, rec = [], []
    for L in args.lengths:
        eta0, pole = mh.warm_start(L)
        pole = round(pole, 3)
        _, jac_fn = ol.make_hop_fn(params, hop_length=L, launch_duration=args.launch_duration,
                                   pole_track=pole)
        found = None
        for seed in range(args.seeds):
            res = ol.search_launch(jac_fn, L, tol=args.tol, seed=seed, starts=args.starts,
                                   x0=np.asarray(eta0), capture_band=tuple(args.xi),
                                   require_band=True, progress=False)
            if not res.success:
                print(f"  {L} m, seed {seed}: {res.message}", flush=True)
                continue
            row = (L, tuple(float(v) for v in res.eta), pole)
            chain = mh.chaining_rows(params, launch_duration=args.launch_duration, table=[row])
            if chain:
                found = (row, res, seed, chain[0][1])
                break
            print(f"  {L} m, seed {seed}: {res.hop_length_m:.5f} m, but it does not chain three "
                  "times", flush=True)
        if found is None:
            print(f"{L} m: no state found in {args.seeds} seeds", flush=True)
            continue
        row, res, seed, disp = found
        rows.append(row)
        xi = float(res.summary.landing_capture_error_m)
        rec.append({"hop_length_m": L, "eta_d": list(row[1]), "launch_pole": pole, "seed": seed,
                    "hop_m": res.hop_length_m, "xi_m": xi, "displacement_m": disp,
                    "hops_simulated": res.hops_simulated, "wall_time_s": res.wall_time_s})
        print(f"{L} m: eta^d {row[1]!r}, hop {res.hop_length_m:.5f} m (h = 1e-4), xi "
              f"{xi * 1e3:+.1f} mm, chains with {disp:.4f} m per hop; seed {seed}, "
              f"{res.hops_simulated} hops, {res.wall_time_s:.0f} s", flush=True)
    print("table = (")
    for L, e, p in rows:
        print(f"    ({L}, ({', '.join(repr(v) for v in e)}), {p}),")
    print(")")
    if args.out:
        write_json(args.out, {"launch_duration_s": args.launch_duration, "xi_band_m": args.xi,
                            "tol_m": args.tol, "rows": rec})
    return 0 if len(rows) == len(args.lengths) else 1


if __name__ == "__main__":
    sys.exit(main())
