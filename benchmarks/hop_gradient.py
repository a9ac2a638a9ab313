"""Cost of one hop and of its gradient with respect to the launch state (thesis ch. 4).

Times, separately for compilation and for the run (median of ``--repeats`` calls, one process):
the forward hop (hop length), its forward-mode Jacobian with respect to eta^d (``jax.jacfwd``,
four tangents), reverse mode (``jax.grad`` with ``jax.checkpoint`` on each saved segment), and
what the launch search calls per hop (:func:`jaxbal.optimise.launch.make_hop_fn`: the whole
hop's summary plus the Jacobian of hop length and capture error, with the tangents riding only
up to 1 s after the launch; batch of one).

Usage: ``python benchmarks/hop_gradient.py --json out/bench_hop_gradient.json``
"""

from __future__ import annotations

import argparse
import os
import platform
import statistics
import sys
import time

import jax
import jax.numpy as jnp

import jaxbal  # noqa: F401
from jaxbal.hopsim import default_settings, hop_summary, simulate_hop
from jaxbal.optimise.launch import make_hop_fn
from jaxbal.robots import hopper2d as hop

ETA = jnp.array([2.01982666, -1.37194513, -4.56370544, 7.64782457])


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--json", required=True)
    ap.add_argument("--repeats", type=int, default=3)
    args = ap.parse_args(argv)
    P = hop.load_params()
    sim = hop.simulation_settings()

    def hop_length(eta, checkpoint):
        s = default_settings(eta_d=eta, hop_length=0.5, pole_balance=5.0)
        run = simulate_hop(P, s, h=sim["h"], period=sim["period"], save_every=50,
                           checkpoint=checkpoint, launch_duration=1.6)
        return hop_summary(P, run)["hop_length_m"]

    _, search_jac = make_hop_fn(P, h=sim["h"], period=sim["period"], launch_duration=1.6)
    fns = {
        "forward": jax.jit(lambda e: hop_length(e, False)),
        "jacfwd": jax.jit(jax.jacfwd(lambda e: hop_length(e, False))),
        "grad_checkpointed": jax.jit(jax.grad(lambda e: hop_length(e, True))),
        "search_jacobian": jax.jit(lambda e: search_jac(e[None])),
    }
    res = {}
    for name, fn in fns.items():
        t0 = time.perf_counter()
        compiled = fn.lower(ETA).compile()
        comp = time.perf_counter() - t0
        runs = []
        for _ in range(args.repeats):
            t0 = time.perf_counter()
            jax.block_until_ready(compiled(ETA))
            runs.append(time.perf_counter() - t0)
        res[name] = {"compile_s": comp, "run_s": runs, "run_median_s": statistics.median(runs)}
        print(f"{name:>18}: compile {comp:.1f} s, run median {statistics.median(runs):.3f} s",
              flush=True)
    fwd = res["forward"]["run_median_s"]
    res["ratio_jacfwd_over_forward"] = res["jacfwd"]["run_median_s"] / fwd
    res["ratio_grad_over_forward"] = res["grad_checkpointed"]["run_median_s"] / fwd
    res["ratio_search_jacobian_over_forward"] = res["search_jacobian"]["run_median_s"] / fwd
    res["setup"] = {"h_s": sim["h"], "period_s": sim["period"], "horizon_s": 5.0,
                    "rk4_steps": int(round(5.0 / sim["h"])), "precision": "float64"}
    res["machine"] = {"platform": platform.platform(), "cpu_count": os.cpu_count(),
                      "jax": jax.__version__}
    os.makedirs(os.path.dirname(os.path.abspath(args.json)), exist_ok=True)
    from jaxbal.io import write_json

    write_json(args.json, res, indent=2)  # strict JSON, via a temporary name
    print(f"gradient / forward: jacfwd x{res['ratio_jacfwd_over_forward']:.2f}, "
          f"reverse x{res['ratio_grad_over_forward']:.2f}, search Jacobian "
          f"x{res['ratio_search_jacobian_over_forward']:.2f}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
