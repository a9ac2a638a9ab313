"""How long a hop takes to settle after its landing, against its landing capture error xi.

For each row of both launch-state tables (``jaxbal.multihop.LAUNCH_TABLES``, launches of 1.6
and 1.0 s) the commanded hop length L_H is swept over ``--span`` (default ±5 %) of the row's
in ``--n`` steps, the launch state held. Each hop starts at rest and runs ``T_AFTER`` s after
its launch (:func:`jaxbal.multihop.simulate_hops`, the config's step). Recorded per hop: xi
(:func:`jaxbal.hopsim.landing_capture_error`), the time from the hop's start to the capture
band (``CaptureBand()``, where a later launch may start) and to rest (``REST_BAND``, where the
last hop's time ends), and whether it rebalanced. Printed: per xi bin of 4 mm, the median of
each time over the hops that rebalanced. The bins whose times are least define
:data:`jaxbal.multihop.QUICK_XI` (docs/hopper.md, "Time").

Usage: ``python scripts/landing_time.py [--out FILE.json]`` (about 1 min).
"""

from __future__ import annotations

import argparse
import sys

import jax
import jax.numpy as jnp
import numpy as np

import jaxbal  # noqa: F401  (float64)
from jaxbal import multihop as mh
from jaxbal.io import write_json
from jaxbal.robots import hopper2d as hop


def sweep(params, table, launch_duration, factors):
    """One-hop runs of every row at every factor of its L_H: ``(xi, t_band, t_rest, ok)``."""
    seqs = [mh.sequence_settings([np.asarray(e)], [L * f], [p])
            for L, e, p in table for f in factors]
    batch = jax.tree_util.tree_map(lambda *a: jnp.stack(a), *seqs)
    out = {}
    for name, band in (("band", mh.CaptureBand()), ("rest", mh.REST_BAND)):
        r = jax.jit(jax.vmap(lambda s, band=band: mh.simulate_hops(
            params, s, band=band, t_after=mh.T_AFTER, launch_duration=launch_duration)))(batch)
        out[name] = np.asarray(r.t_hop[:, 0])
        out["cap_" + name] = np.asarray(r.captured[:, 0])
        out["xi"] = np.asarray(r.summary.landing_capture_error_m[:, 0])
        out["ok"] = np.asarray(r.summary.rebalanced[:, 0])
    ok = out["ok"] & out["cap_band"] & out["cap_rest"]
    return out["xi"], out["band"], out["rest"], ok


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--out", default=None)
    ap.add_argument("--span", type=float, default=0.05)
    ap.add_argument("--n", type=int, default=21)
    args = ap.parse_args(argv)
    params = hop.load_params()
    factors = np.linspace(1 - args.span, 1 + args.span, args.n)
    edges = np.arange(-0.04, 0.0441, 0.004)
    rec = {"factors": factors.tolist(), "bin_edges_m": edges.tolist(), "tables": {}}
    for d, table in mh.LAUNCH_TABLES.items():
        xi, tb, tr, ok = sweep(params, table, d, factors)
        rows = []
        print(f"launch {d:g} s: {int(ok.sum())} of {ok.size} hops rebalance")
        for lo, hi in zip(edges[:-1], edges[1:], strict=True):
            m = ok & (xi >= lo) & (xi < hi)
            if not m.any():
                continue
            row = {"xi_lo_m": float(lo), "xi_hi_m": float(hi), "hops": int(m.sum()),
                   "t_band_median_s": float(np.median(tb[m])),
                   "t_rest_median_s": float(np.median(tr[m]))}
            rows.append(row)
            print(f"  xi [{lo * 1e3:+5.0f}, {hi * 1e3:+5.0f}) mm: {row['hops']:3d} hops, to the "
                  f"band {row['t_band_median_s']:.3f} s, to rest {row['t_rest_median_s']:.3f} s")
        rec["tables"][f"{d:g}"] = {"bins": rows, "xi_m": xi.tolist(), "t_band_s": tb.tolist(),
                                   "t_rest_s": tr.tolist(), "ok": ok.tolist()}
    if args.out:
        write_json(args.out, rec)
    return 0


if __name__ == "__main__":
    sys.exit(main())
