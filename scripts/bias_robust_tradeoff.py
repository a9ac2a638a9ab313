"""The integral pole of the bias-robust controller against robustness to parameter errors.

For each integral pole r (poles of the linearised loop at (s + 7)^4 (s + r)) and for the momentum
controller, on the robustness sweep's draws (``configs/sweep_robustness.toml``, seed 0):

* ``linear_stable_share``: the share of perturbed plants whose *continuous* closed loop,
  linearised at the upright (plant parameters of the draw, controller on the nominal model), has
  every eigenvalue in the open left half plane;
* ``success_rate`` and the medians of the sweep (sampled 1 kHz loop with the ``[chain]`` parts,
  the same metrics as ``jaxbal.robustness``), unless ``--linear-only``.

Usage: ``python scripts/bias_robust_tradeoff.py [--poles 7,3,1.5,0.75] [--out FILE.json]
[--linear-only]``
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
from jaxbal.commands import constant
from jaxbal.control import bias_robust as br
from jaxbal.control import momentum as mc
from jaxbal.io import write_json
from jaxbal.robots import balancer2d as b2d

ROOT = Path(__file__).resolve().parents[1]

UPRIGHT = jnp.array([np.pi / 2, 0.0, 0.0, 0.0])


def _f(p, x, tau):
    r = b2d.dynamics(p, b2d.State(q=x[:2], dq=x[2:]), tau)
    return jnp.concatenate([r.q, r.dq])


def linear_stable_share(plants, law, ki=None) -> float:
    """Share of ``plants`` whose loop with ``law`` (state -> tau, nominal model) linearised at
    the upright is asymptotically stable; ``ki`` adds the memory ``xi' = -q2``."""
    A = np.asarray(jax.vmap(lambda p: jax.jacfwd(lambda x: _f(p, x, 0.0))(UPRIGHT))(plants))
    B = np.asarray(jax.vmap(lambda p: jax.jacfwd(lambda t: _f(p, UPRIGHT, t))(0.0))(plants))
    K = np.asarray(jax.grad(lambda x: law(b2d.State(q=x[:2], dq=x[2:])))(UPRIGHT))
    n = 4 if ki is None else 5
    M = np.zeros((A.shape[0], n, n))
    M[:, :4, :4] = A + B[:, :, None] * K[None, None, :]
    if ki is not None:
        M[:, :4, 4] = B * ki
        M[:, 4, 1] = -1.0
    return float(np.mean(np.linalg.eigvals(M).real.max(1) < 0))


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--poles", default="7,3,1.5,0.75", help="integral poles r, comma-separated")
    ap.add_argument("--out", default=None, help="write the results to this JSON file")
    ap.add_argument("--linear-only", action="store_true", help="skip the sampled-loop sweep")
    args = ap.parse_args(argv)
    rs = [float(x) for x in args.poles.split(",")]
    cfg = rb.load_sweep(ROOT / "configs" / "sweep_robustness.toml")
    hw, _, _ = hwm.load_hardware(cfg.hardware)
    nominal = b2d.load_params(cfg.model, "simulator")
    plants, bias, q2_0 = rb.draw(jax.random.PRNGKey(cfg.seed), cfg.n_draws, nominal, cfg)
    cmd = constant(0.0)(0.0)
    mom = mc.momentum_controller(nominal, 7.0)
    out = {"momentum": {"linear_stable_share": linear_stable_share(
        plants, lambda st: mom(0.0, st, cmd))}}
    for r in rs:
        g = br.pole_placement(nominal, 0.0, 7.0, r)
        out[f"bias_robust_r{r:g}"] = {"linear_stable_share": linear_stable_share(
            plants, lambda st, g=g: br.torque(nominal, g, st, 0.0), float(g.ki))}
    if not args.linear_only:
        names = ["momentum"] + [f"bias_robust_r{r:g}" for r in rs]
        balances = [mom] + [br.bias_robust_controller(nominal, 7.0, r) for r in rs]
        fn = jax.jit(jax.vmap(lambda p, b, q2: rb._one(p, b, q2, hw=hw, chain=rb._chain(cfg),
                                                       model=nominal, cfg=cfg,
                                                       balances=balances)))
        t0 = time.perf_counter()
        chunks = [jax.device_get(fn(*jax.tree_util.tree_map(lambda a, s=s: a[s:s + cfg.chunk],
                                                            (plants, bias, q2_0))))
                  for s in range(0, cfg.n_draws, cfg.chunk)]
        res = {k: np.concatenate([c[k] for c in chunks]) for k in chunks[0]}
        for j, name in enumerate(names):
            ok = res["success"][:, j]
            out[name].update(
                success_rate=float(ok.mean()), diverged_rate=float(res["diverged"][:, j].mean()),
                q1_err_deg_abs_median=float(np.median(np.abs(res["q1_err_deg"][ok, j]))),
                q2_err_deg_abs_median=float(np.median(np.abs(res["q2_err_deg"][ok, j]))),
                settling_s_median=float(np.median(res["settling_s"][ok, j])))
        out["wall_s"] = time.perf_counter() - t0
    for name, v in out.items():
        print(name, v)
    if args.out:
        write_json(args.out, out)
    return 0


if __name__ == "__main__":
    sys.exit(main())
