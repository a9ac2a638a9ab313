"""Robust poles for the bias-robust controller: gradient design on a training batch, then tests.

1. :func:`jaxbal.control.bias_robust.design_poles` chooses five poles on a TRAINING batch of
   perturbed plants (``--seed``, default 1; the robustness sweep's own draws use seed 0).
2. The linearised closed loops at the upright are checked on plants the design never saw: a
   fresh batch (seed ``--seed + 1``) and the sweep's draws (``configs/sweep_robustness.toml``).
3. With ``--sampled``, the sampled 1 kHz loop of the sweep (same chain, metrics and draws as
   ``jaxbal.robustness``) compares the momentum controller, ``(s + 7)^5``,
   ``(s + 7)^4 (s + 0.75)`` and the designed poles: balanced share with its Clopper-Pearson 95 %
   interval, exact McNemar test against the momentum controller on the paired outcomes
   (``jaxbal.stats.mcnemar``: binomial on the discordant pairs), medians of the errors.

Usage: ``python scripts/bias_robust_design.py [--seed 1] [--n 1024] [--integral-floor 0.75]
[--margin 0.6] [--sampled] [--out FILE.json]``
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np

import jaxbal  # noqa: F401  (float64)
from jaxbal import hardware as hwm
from jaxbal import robustness as rb
from jaxbal import stats
from jaxbal.commands import constant
from jaxbal.control import bias_robust as br
from jaxbal.control import momentum as mc
from jaxbal.io import write_json
from jaxbal.robots import balancer2d as b2d

ROOT = Path(__file__).resolve().parents[1]


def clopper_pearson(k: int, n: int, level=0.95) -> list[float]:
    return list(stats.clopper_pearson_interval(k, n, level))


def mcnemar(a: np.ndarray, b: np.ndarray) -> dict:
    """Exact McNemar test of paired successes (``jaxbal.stats.mcnemar``) as a JSON record."""
    return stats.mcnemar(a, b)._asdict()


def momentum_abscissa(model, plants):
    mom = mc.momentum_controller(model, 7.0)
    up = jnp.asarray(br.UPRIGHT)
    A = jax.vmap(lambda p: jax.jacfwd(lambda x: br._vector_field(p, x, 0.0))(up))(plants)
    B = jax.vmap(lambda p: jax.jacfwd(lambda t: br._vector_field(p, up, t))(0.0))(plants)
    K = jax.grad(lambda x: mom(0.0, b2d.State(q=x[:2], dq=x[2:]), constant(0.0)(0.0)))(up)
    return np.linalg.eigvals(np.asarray(A + B[:, :, None] * K[None, None, :])).real.max(1)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--seed", type=int, default=1, help="training batch seed (sweep uses 0)")
    ap.add_argument("--n", type=int, default=1024, help="training batch size")
    ap.add_argument("--integral-floor", type=float, default=0.75)
    ap.add_argument("--margin", type=float, default=0.6)
    ap.add_argument("--sampled", action="store_true", help="run the sampled loop on the sweep")
    ap.add_argument("--out", default=None)
    args = ap.parse_args(argv)
    cfg = rb.load_sweep(ROOT / "configs" / "sweep_robustness.toml")
    nominal = b2d.load_params(cfg.model, "simulator")
    t0 = time.perf_counter()
    poles, info = br.design_poles(nominal, seed=args.seed, n_draws=args.n,
                                  param_rel=cfg.param_rel,
                                  integral_floor=args.integral_floor, margin=args.margin,
                                  sweep_cfg=cfg)
    info["design_s"] = time.perf_counter() - t0
    info["poles"] = [[float(z.real), float(z.imag)] for z in poles]
    print("designed poles", np.round(poles, 4), info, flush=True)
    cands = {"bias_robust_p7": -7.0 * np.ones(5), "bias_robust_p7_r0.75": np.r_[-7.0 * np.ones(4),
                                                                                  -0.75],
             "bias_robust_designed": poles}
    out = {"design": info, "linear": {}}
    fresh, _, _ = rb.draw(jax.random.PRNGKey(args.seed + 1), args.n, nominal, cfg)
    test, bias, q2_0 = rb.draw(jax.random.PRNGKey(cfg.seed), cfg.n_draws, nominal, cfg)
    for tag, pl in (("fresh", fresh), ("sweep", test)):
        n = int(pl.m1.shape[0])
        k = int(np.sum(momentum_abscissa(nominal, pl) < 0))
        out["linear"][f"momentum_{tag}"] = {"stable": k, "n": n, "ci95": clopper_pearson(k, n)}
        for name, pp in cands.items():
            a = np.asarray(br.spectral_abscissa(nominal, pl, jnp.asarray(pp, complex)))
            k = int(np.sum(a < 0))
            out["linear"][f"{name}_{tag}"] = {"stable": k, "n": n, "ci95": clopper_pearson(k, n)}
    for k, v in out["linear"].items():
        print(f"linear {k:36s} {v['stable']}/{v['n']} = {v['stable'] / v['n']:.4f} {v['ci95']}")
    if args.sampled:
        hw, _, _ = hwm.load_hardware(cfg.hardware)
        names = ["momentum"] + list(cands)
        balances = [mc.momentum_controller(nominal, 7.0)] + [
            br.bias_robust_controller(nominal, poles=pp) for pp in cands.values()]
        fn = jax.jit(jax.vmap(lambda p, b, q2: rb._one(p, b, q2, hw=hw, chain=rb._chain(cfg),
                                                       model=nominal, cfg=cfg,
                                                       balances=balances)))
        chunks = [jax.device_get(fn(*jax.tree_util.tree_map(lambda a, s=s: a[s:s + cfg.chunk],
                                                            (test, bias, q2_0))))
                  for s in range(0, cfg.n_draws, cfg.chunk)]
        res = {k: np.concatenate([c[k] for c in chunks]) for k in chunks[0]}
        out["sampled"] = {}
        for j, name in enumerate(names):
            ok = np.asarray(res["success"][:, j], bool)
            row = {"balanced": int(ok.sum()), "n": int(ok.size),
                   "ci95": clopper_pearson(int(ok.sum()), int(ok.size)),
                   "diverged_rate": float(res["diverged"][:, j].mean()),
                   "q1_err_deg_abs_median": float(np.median(np.abs(res["q1_err_deg"][ok, j]))),
                   "q2_err_deg_abs_median": float(np.median(np.abs(res["q2_err_deg"][ok, j]))),
                   "settling_s_median": float(np.median(res["settling_s"][ok, j]))}
            if j:
                row["mcnemar_vs_momentum"] = mcnemar(ok, np.asarray(res["success"][:, 0], bool))
            out["sampled"][name] = row
            print(f"sampled {name:24s} {row}", flush=True)
    if args.out:
        write_json(args.out, out)
    return 0


if __name__ == "__main__":
    sys.exit(main())
