"""Cost of the hop's tangents: forward, one jvp, two and four tangents (jacfwd), the four
tangents each with its own copy of the primal (jvp_b4), the four tangents through
``jax.linearize`` (linearize_4), 5 primals; and the launch search's own pair of functions
(:func:`jaxbal.optimise.launch.make_hop_fn` at the same step, one launch state): its summary
(search_forward) and its summary with the 2 x 4 Jacobian, whose tangents ride along the launch
and ``jac_horizon`` seconds after it only (search_jac_1.0 and search_jac_0.5).

Each workload is compiled once and timed in turns (one process, ``--rounds`` rounds), so the
ratios to the forward hop are read round by round (this machine's speed drifts over minutes)::

    python benchmarks/hop_tangents.py --rounds 5 [--json FILE]
"""

from __future__ import annotations

import argparse
import json
import statistics
import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
sys.path.insert(0, str(Path(__file__).resolve().parent))

from contact_throughput import THESIS_ETA, hop_functions  # noqa: E402

import jaxbal  # noqa: E402,F401  (float64, loop compilation: import before JAX computes)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--rounds", type=int, default=5)
    ap.add_argument("--json", help="write the timings here")
    args = ap.parse_args(argv)
    if args.rounds < 1:
        ap.error(f"--rounds must be >= 1, got {args.rounds}")

    import jax
    import jax.numpy as jnp

    from jaxbal.optimise.launch import make_hop_fn
    from jaxbal.robots import hopper2d as hop

    _, _, pair = hop_functions()
    eta = jnp.asarray(THESIS_ETA)
    P = hop.load_params()
    sim = hop.simulation_settings()
    step = dict(h=sim["h"], period=sim["period"], launch_duration=1.6)
    search_fwd, search_jac = (f.__wrapped__ for f in make_hop_fn(P, **step))
    search_jac_05 = make_hop_fn(P, jac_horizon=0.5, **step)[1].__wrapped__
    e1 = jnp.eye(4)
    fns = {"forward": (pair, (eta,)),
           "jvp_1": (lambda e: jax.jvp(pair, (e,), (e1[0],)), (eta,)),
           "jvp_2": (lambda e: jax.vmap(lambda t: jax.jvp(pair, (e,), (t,))[1])(e1[:2]), (eta,)),
           "jacfwd_4": (jax.jacfwd(pair), (eta,)),
           # the primal batched with the tangents: four (primal, tangent) pairs in one vmap
           "jvp_b4": (lambda e: jax.vmap(lambda x, t: jax.jvp(pair, (x,), (t,))[1])(
               jnp.broadcast_to(e, (4, 4)), e1).T, (eta,)),
           # linearise once (the primal and its partial derivatives, stored per step), then
           # push the four tangents through the linear map in one vmap
           "linearize_4": (lambda e: jax.vmap(jax.linearize(pair, e)[1])(e1).T, (eta,)),
           "forward_b5": (jax.vmap(pair), (eta + jnp.zeros((5, 4)),)),
           "search_forward": (search_fwd, (eta[None],)),
           "search_jac_1.0": (search_jac, (eta[None],)),
           "search_jac_0.5": (search_jac_05, (eta[None],))}
    compiled = {k: jax.jit(f).lower(*a).compile() for k, (f, a) in fns.items()}
    times = {k: [] for k in compiled}
    for _ in range(args.rounds):
        for k, c in compiled.items():
            t0 = time.perf_counter()
            jax.block_until_ready(c(*fns[k][1]))
            times[k].append(time.perf_counter() - t0)
    out = {}
    for k, t in times.items():
        of = "search_forward" if k.startswith("search_jac") else "forward"
        r = [a / b for a, b in zip(t, times[of], strict=True)]
        out[k] = {"median_s": statistics.median(t), "over": of,
                  "over_forward_median": statistics.median(r),
                  "over_forward_min": min(r), "over_forward_max": max(r)}
        print(f"{k:14s} {statistics.median(t) * 1e3:8.1f} ms   {statistics.median(r):5.2f}x "
              f"{of} (range {min(r):.2f}-{max(r):.2f})")
    if args.json:
        tmp = Path(args.json).with_suffix(".tmp")
        tmp.write_text(json.dumps({"rounds": args.rounds, "workloads": out}, indent=1))
        tmp.replace(args.json)
    return 0


if __name__ == "__main__":
    sys.exit(main())
