"""The rest-update laws (``jaxbal.control.bias_robust.RestUpdateController`` and
``RestDetectController``) on the robustness sweep's draws, against the momentum controller.

Same draws (``configs/sweep_robustness.toml``, seed 0 unless ``--seed``), chain and metrics as
``jaxbal.robustness``. Prints, per update schedule (``--times``) and per rest-detector law
(``--detect``), the balanced share with its Clopper-Pearson 95 % interval, the exact McNemar test against the momentum controller on the paired outcomes
(``jaxbal.stats.mcnemar``: binomial on the discordant pairs), the diverged share and the medians. The
schedule (1.2, 2.0) s and the detector's defaults were chosen on training draws (``--seed 1
--n 1000``), not on the sweep's. ``--hardware DIR`` also writes the ``bias_robust`` figure of
``experiments.ch3_hardware`` with each law in place of its default.

Usage: ``python scripts/bias_robust_rest.py [--seed 0] [--n 4000] [--times 1.2,2.0;1.2,2.2]
[--detect 0.1,0.1,0.4[,max_updates,gain,deadline]] [--late t_on,w_rest,w_lim,pole]
[--hardware DIR] [--no-sweep]
[--out FILE.json]``
"""

from __future__ import annotations

import argparse
import os
import sys
from pathlib import Path

import jax
import numpy as np

import jaxbal  # noqa: F401  (float64)
from jaxbal import hardware as hwm
from jaxbal import parallel
from jaxbal import robustness as rb
from jaxbal.control import bias_robust as br
from jaxbal.control import momentum as mc
from jaxbal.io import write_json
from jaxbal.robots import balancer2d as b2d

sys.path.insert(0, str(Path(__file__).resolve().parent))
from bias_robust_design import clopper_pearson, mcnemar  # noqa: E402

ROOT = Path(__file__).resolve().parents[1]


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--seed", type=int, default=None, help="draw seed (default: the sweep's)")
    ap.add_argument("--n", type=int, default=None, help="number of draws (default: the sweep's)")
    ap.add_argument("--times", default="1.2,2.0;1.2,2.2", help="schedules, ';'-separated")
    ap.add_argument("--detect", default="",
                    help="rest-detector laws w_rest,window,spacing[,max_updates[,gain[,deadline]]] "
                    "(rad/s, s, s, -, -, s; max_updates or deadline 0: none; omitted: the "
                    "class defaults), ';'-separated")
    ap.add_argument("--late", default="",
                    help="RestIntegralController laws t_on,w_rest,w_lim,integral_pole "
                    "(s, rad/s, rad/s, rad/s), ';'-separated")
    ap.add_argument("--out", default=None)
    ap.add_argument("--hardware", default=None, metavar="DIR",
                    help="also write the bias_robust hardware-chain figure of "
                    "experiments.ch3_hardware for each law to DIR/<law>/bias_robust.json")
    ap.add_argument("--no-sweep", action="store_true", help="skip the sweep draws")
    args = ap.parse_args(argv)
    cfg = rb.load_sweep(ROOT / "configs" / "sweep_robustness.toml")
    seed = cfg.seed if args.seed is None else args.seed
    n = cfg.n_draws if args.n is None else args.n
    hw, _, _ = hwm.load_hardware(cfg.hardware)
    nominal = b2d.load_params(cfg.model, "simulator")
    plants, bias, q2_0 = rb.draw(jax.random.PRNGKey(seed), n, nominal, cfg)
    scheds = [tuple(float(x) for x in s.split(",")) for s in args.times.split(";") if s]
    dets = [tuple(float(x) for x in s.split(",")) for s in args.detect.split(";") if s]
    if any(len(d) not in (3, 4, 5, 6) for d in dets):
        ap.error("--detect: each law is w_rest,window,spacing[,max_updates[,gain[,deadline]]], "
                 f"got {args.detect!r}")
    keys = ("w_rest", "window", "spacing", "max_updates", "gain", "deadline")
    dets = [dict(zip(keys, d, strict=False)) for d in dets]
    for d in dets:
        for k in ("max_updates", "deadline"):
            if k in d and d[k] == 0:
                d[k] = None
        if d.get("max_updates") is not None:
            d["max_updates"] = int(d["max_updates"])
    probe = [br.rest_detect_controller(nominal, **d) for d in dets]
    lates = [tuple(float(x) for x in s.split(",")) for s in args.late.split(";") if s]
    if any(len(v) != 4 for v in lates):
        ap.error(f"--late: each law is t_on,w_rest,w_lim,integral_pole, got {args.late!r}")
    names = (["momentum"] + [f"rest_update_{'_'.join(f'{t:g}' for t in s)}" for s in scheds]
             + [_name(c, keys) for c in probe]
             + [f"rest_integral_{'_'.join(f'{x:g}' for x in v)}" for v in lates])
    balances = ([mc.momentum_controller(nominal, 7.0)]
                + [br.rest_update_controller(nominal, s, period=float(hw.period)) for s in scheds]
                + [br.rest_detect_controller(nominal, **d, period=float(hw.period)) for d in dets]
                + [br.rest_integral_controller(nominal, t_on=v[0], w_rest=v[1], w_lim=v[2],
                                               integral_pole=v[3], period=float(hw.period))
                   for v in lates])
    out = {"seed": seed, "n": n}
    if args.hardware:
        out["hardware"] = hardware(args.hardware, names[1:], scheds, dets, lates)
    if args.no_sweep:
        _write(args.out, out)
        return 0
    fn = jax.jit(jax.vmap(lambda p, b, q2: rb._one(p, b, q2, hw=hw, chain=rb._chain(cfg),
                                                   model=nominal, cfg=cfg, balances=balances)))
    res = parallel.batch_map(lambda a: fn(*a), (plants, bias, q2_0), chunk=cfg.chunk, jit=False)
    mom = np.asarray(res["success"][:, 0], bool)
    for j, name in enumerate(names):
        ok = np.asarray(res["success"][:, j], bool)
        row = {"balanced": int(ok.sum()), "ci95": clopper_pearson(int(ok.sum()), ok.size),
               "diverged_rate": float(res["diverged"][:, j].mean()),
               "q1_err_deg_abs_median": float(np.median(np.abs(res["q1_err_deg"][ok, j]))),
               "q2_err_deg_abs_median": float(np.median(np.abs(res["q2_err_deg"][ok, j]))),
               "q2_err_deg_abs_p95": float(np.percentile(np.abs(res["q2_err_deg"][ok, j]), 95)),
               "settling_s_median": float(np.median(res["settling_s"][ok, j]))}
        if j:
            m = mcnemar(ok, mom)
            row["mcnemar_vs_momentum"] = {"only_this": m["only_first"],
                                          "only_momentum": m["only_second"],
                                          "p_value": m["p_value"]}
        out[name] = row
        print(name, row, flush=True)
    _write(args.out, out)
    return 0


def _name(c, keys):
    """``rest_detect_<w_rest>_<window>_<spacing>_<max_updates>_<gain>_<deadline>`` (0: none)."""
    vals = [getattr(c, k) for k in keys]
    return "rest_detect_" + "_".join(f"{0 if v == np.inf else v:g}" for v in vals)


def _write(path, out):
    if path:
        write_json(path, out)


def hardware(root, names, scheds, dets, lates=()):
    """The bias_robust figure of experiments.ch3_hardware (fig3.10 / fig3.11 conditions, the
    whole chain, 1 deg bias) with each law in place of the default, on the controller's model.
    Returns ``{law: metrics}`` (ss errors, settling ratios, peak and saturated voltage)."""
    from experiments import ch3_hardware as ch

    hw, chain, nsub, plant, model = ch._load()
    if not chain.model_error:
        model = plant
    chain = chain.replace(bias=True)          # as ch3_hardware.main
    laws = ([br.rest_update_controller(model, s, period=float(hw.period)) for s in scheds]
            + [br.rest_detect_controller(model, **d, period=float(hw.period)) for d in dets]
            + [br.rest_integral_controller(model, t_on=v[0], w_rest=v[1], w_lim=v[2],
                                           integral_pole=v[3], period=float(hw.period))
               for v in lates])
    res = {}
    for name, law in zip(names, laws, strict=True):
        m = ch.fig_bias_robust(os.path.join(root, name), hw, chain, nsub, plant, model,
                               robust=law)
        res[name] = {k: float(v) for k, v in m.items() if not k.startswith("momentum_") and (
            "ss_error" in k or "ratio" in k or "_V" in k or "saturated" in k)}
        print(name, "hardware", res[name], flush=True)
    return res


if __name__ == "__main__":
    sys.exit(main())
