"""How much the second of two identical hops depends on where the first left the robot.

For each launch state (the thesis's, and the five rows of ``jaxbal.multihop.LAUNCH_TABLE``) a
two-hop sequence (:func:`jaxbal.multihop.simulate_hops`, the config's step, ``t_after`` 3 s)
runs with each capture band: the second launch starts at the first instant after the landing
at which the robot is inside the band. Printed per band and state: whether the robot entered
the band, the first hop's time to it, and the second hop's length minus the first's (the
first starts exactly at rest, so the difference is what the band's looseness costs).

Usage: ``python scripts/capture_band.py [--out FILE.json]`` (about 1 min).
"""

from __future__ import annotations

import argparse
import sys

import jax
import jax.numpy as jnp
import numpy as np

import jaxbal  # noqa: F401  (float64)
from jaxbal import hopsim
from jaxbal import multihop as mh
from jaxbal.io import write_json
from jaxbal.robots import hopper2d as hop

BANDS = {"loose (0.01 rad, 0.05 rad/s, 0.01 m/s, 0.3 s)": mh.CaptureBand(0.01, 0.05, 0.01, 0.3),
         "default (0.003 rad, 0.01 rad/s, 0.003 m/s, 0.5 s)": mh.CaptureBand(),
         "tight (0.001 rad, 0.003 rad/s, 0.001 m/s, 1 s)": mh.CaptureBand(0.001, 0.003, 0.001,
                                                                          1.0)}


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--out", default=None)
    args = ap.parse_args(argv)
    params = hop.load_params()
    states = [("thesis, L_H 0.5 m", np.asarray(hopsim.THESIS_ETA), 0.5, 20.0)]
    states += [(f"table {L} m", np.asarray(e), L, p) for L, e, p in mh.LAUNCH_TABLE]
    seqs = [mh.sequence_settings([e, e], [L, L], [p, p]) for _, e, L, p in states]
    batch = jax.tree_util.tree_map(lambda *a: jnp.stack(a), *seqs)
    out = {}
    for name, band in BANDS.items():
        f = jax.jit(jax.vmap(lambda s, band=band: mh.simulate_hops(params, s, band=band)))
        r = f(batch)
        rows = []
        for i, (label, *_rest) in enumerate(states):
            ln = np.asarray(r.summary.hop_length_m[i])
            row = {"state": label, "captured": bool(r.captured[i, 0]),
                   "t_first_hop_s": float(r.t_hop[i, 0]),
                   "second_minus_first_mm": float((ln[1] - ln[0]) * 1e3),
                   "second_captured": bool(r.captured[i, 1]),
                   "second_rebalanced": bool(r.summary.rebalanced[i, 1])}
            rows.append(row)
            print(f"{name:52s} {label:18s} captured {row['captured']!s:5s} "
                  f"t {row['t_first_hop_s']:.3f} s  second - first "
                  f"{row['second_minus_first_mm']:+8.3f} mm  second rebalanced "
                  f"{row['second_rebalanced']}", flush=True)
        out[name] = {"band": band._asdict(), "rows": rows}
    if args.out:
        write_json(args.out, out)
    return 0


if __name__ == "__main__":
    sys.exit(main())
