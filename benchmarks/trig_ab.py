"""The 3D balancer's closed loop with jaxbal's vectorisable trigonometry
(:func:`jaxbal._fusion.sincos`, :func:`jaxbal._fusion.atan2`) against the same loop with XLA's
``sin`` and ``atan2`` (a math-library call per element), Table 5.3 case 1, hand-tuned gains,
5 s of 1-ms steps, ``--batch`` perturbed starts under ``jit(vmap)`` on one device.

Both programs are compiled once in this process and timed in turns (``--rounds``), so the
ratio is read round by round (this machine's speed drifts over minutes)::

    python benchmarks/trig_ab.py --batch 500 --rounds 5 [--json FILE]
"""

from __future__ import annotations

import argparse
import statistics
import sys
import time

import jax
import jax.numpy as jnp
import numpy as np
from contact_throughput import b3d_closed_loop

import jaxbal  # noqa: F401  (float64)
from jaxbal import _fusion
from jaxbal.control import bend_swivel as bs
from jaxbal.io import write_json
from jaxbal.robots import balancer3d as b3


def _library_sincos(x):
    x = jnp.asarray(x)
    sc = jnp.sin(jnp.stack([x, x + 0.5 * jnp.pi]))
    return sc[0], sc[1]


def _use(trig: str) -> None:
    """Point the 3D model's and the controller's trigonometry at ``trig`` ('jaxbal'/'xla')."""
    sincos, atan2 = ((_fusion.sincos, _fusion.atan2) if trig == "jaxbal"
                     else (_library_sincos, jnp.arctan2))
    for mod in (b3, bs):
        mod.sincos, mod.atan2 = sincos, atan2


def _program(batch: int):
    one, y1, starts = b3d_closed_loop()
    if batch == 1:
        return jax.jit(one), y1
    return jax.jit(jax.vmap(one)), jnp.asarray(starts(batch))


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--batch", type=int, default=500)
    ap.add_argument("--rounds", type=int, default=5)
    ap.add_argument("--json")
    args = ap.parse_args(argv)
    if args.batch < 1 or args.rounds < 1:
        ap.error("--batch and --rounds must be positive")
    progs, out = {}, {}
    for trig in ("jaxbal", "xla"):
        _use(trig)
        f, x = _program(args.batch)
        t0 = time.perf_counter()
        y = jax.block_until_ready(f(x))
        progs[trig] = (f, x, y)
        out[trig] = {"compile_s": time.perf_counter() - t0, "run_s": []}
    _use("jaxbal")
    for _ in range(args.rounds):
        for trig, (f, x, _) in progs.items():
            t0 = time.perf_counter()
            jax.block_until_ready(f(x))
            out[trig]["run_s"].append(time.perf_counter() - t0)
    ratios = [b / a for a, b in zip(out["jaxbal"]["run_s"], out["xla"]["run_s"], strict=True)]
    diff = float(jnp.max(jnp.abs(progs["jaxbal"][2][0] - progs["xla"][2][0])))
    rec = {"batch": args.batch, "rounds": args.rounds, **out,
           "ratio_xla_over_jaxbal": ratios, "ratio_median": statistics.median(ratios),
           "max_abs_diff_final_state_rad": diff,
           "diverged": [bool(np.any(progs[t][2][1])) for t in progs]}
    for trig in progs:
        print(f"{trig:6s} compile {out[trig]['compile_s']:.1f} s, run median "
              f"{statistics.median(out[trig]['run_s']):.4f} s {['%.4f' % t for t in out[trig]['run_s']]}")
    print(f"xla / jaxbal per round: {['%.2f' % r for r in ratios]} (median "
          f"{rec['ratio_median']:.2f}); final states differ by {diff:.1e} rad")
    if args.json:
        write_json(args.json, rec, indent=2)
    return 0


if __name__ == "__main__":
    sys.exit(main())
