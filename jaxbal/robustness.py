"""Robustness sweep: the four balance controllers of §3.7 and the bias-robust one on perturbed plants.

A result the thesis does not have. Each *draw* is a plant whose eight parameters of Table 3.1
(m1, l1, lc1, I1, m2, l2, lc2, I2) are each scaled by an independent uniform factor in
``1 +- param_rel`` (10 %), a constant bias of the passive joint's encoder uniform in
``+- bias_deg`` (2 deg), and an initial balanced crouch ``q2(0)`` uniform in
``[q2_min, q2_max]`` (the true plant at rest, balanced, at that knee angle). All four controllers
and the bias-robust one (:mod:`jaxbal.control.bias_robust`, poles at -7; a fifth column), built
on the *nominal* model (the simulator row of Table 3.1) with the thesis's gains, start from
the same draws and are commanded to the upright; they run in the sampled-data hardware loop of
:mod:`jaxbal.hardware` with the parts switched on in ``[chain]`` (default: 1 kHz, encoders and
observer, ideal torque source). One ``jit(vmap(...))`` call simulates all five controllers on a
chunk of draws; chunks run in turn (progress bar), each split over all local devices and
the draws over all processes (:func:`jaxbal.parallel.batch_map`).

Per controller and draw: ``success`` = balanced within ``t_final`` (5 s): no divergence, the
robot never fell (CoM height stayed positive), and it is still at the end: over the last
``rest_window`` s each joint stays within a ``settle_band_deg`` (1 deg) wide band (joint *speeds*
are no criterion: the encoder quantisation leaves a limit cycle of a few counts whose speed
reaches ~0.1 rad/s); the steady-state errors of q1 and q2 against the
upright (mean over the rest window, deg); the settling time (the last instant either joint was
more than ``settle_band_deg`` from its final value).

Run with ``jaxbal sweep configs/sweep_robustness.toml [--out DIR] [--chunk N]``.
"""

from __future__ import annotations

import math
import time
from pathlib import Path
from typing import Any, NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from jaxbal import hardware as hwm
from jaxbal import logs, parallel, stats
from jaxbal.commands import Command
from jaxbal.config import ConfigError, Field, read_toml, validate_switches, validate_table
from jaxbal.control import baselines as bl
from jaxbal.control import bias_robust as br
from jaxbal.integrate import horizon_steps
from jaxbal.robots import balancer2d as b2d

__all__ = ["SweepConfig", "load_sweep", "parse_sweep", "draw", "simulate_chunk", "run_sweep",
           "summarise", "write_sweep_result", "run"]

NAMES = tuple(bl.CONTROLLERS) + ("bias_robust",)
PARAM_FIELDS = ("m1", "l1", "lc1", "I1", "m2", "l2", "lc2", "I2")


class SweepConfig(NamedTuple):
    """Sweep settings (static Python values)."""

    n_draws: int = 4000
    chunk: int = 1000
    seed: int = 0
    t_final: float = 5.0
    param_rel: float = 0.10
    bias_deg: float = 2.0
    q2_min: float = -math.pi / 2
    q2_max: float = 0.0
    n_substeps: int = 1
    save_every: int = 10
    rest_window: float = 0.5
    settle_band_deg: float = 1.0
    quantise: bool = True
    observer: bool = True
    motor: bool = False
    servo_side: str = "joint"
    hardware: str = "hardware"
    model: str = "balancer2d"
    out: str = "out/robustness"


_NUM = {
    "n_draws": Field("positive", "number of random draws"),
    "chunk": Field("positive", "draws per device and vmapped call"),
    "seed": Field("nonnegative", "PRNG seed"),
    "t_final": Field("positive", "horizon, s"),
    "param_rel": Field("nonnegative", "relative half-width of the parameter errors"),
    "bias_deg": Field("nonnegative", "half-width of the encoder bias, deg"),
    "q2_min": Field("any", "lowest initial knee angle, rad"),
    "q2_max": Field("any", "highest initial knee angle, rad"),
    "n_substeps": Field("positive", "plant substeps per 1 ms period"),
    "save_every": Field("positive", "periods between saved samples"),
    "rest_window": Field("positive", "s"),
    "settle_band_deg": Field("positive", "deg"),
}
#: Largest number of draws a sweep makes (about 400 bytes of draws and results each).
MAX_DRAWS = 10_000_000
_INTS = ("n_draws", "chunk", "seed", "n_substeps", "save_every")
_STR = ("kind", "hardware", "model", "out")
_CHAIN = ("quantise", "observer", "motor")


def parse_sweep(data: dict, where: str) -> SweepConfig:
    """Validate a parsed sweep TOML (tables ``[sweep]`` and optional ``[chain]``)."""
    table = dict(data.get("sweep") or {})
    strs = {k: table.pop(k) for k in list(table) if k in _STR}
    for k, v in strs.items():
        if not isinstance(v, str):
            raise ConfigError(f"{where} [sweep]: field '{k}' must be a string, got {v!r}")
    if strs.get("kind", "robustness") != "robustness":
        raise ConfigError(f"{where} [sweep]: kind must be 'robustness', got {strs['kind']!r}")
    defaults = SweepConfig()
    vals = validate_table(table, _NUM, f"{where} [sweep]",
                          optional={k: getattr(defaults, k) for k in _NUM})
    for k in _INTS:
        if vals[k] != int(vals[k]):
            raise ConfigError(f"{where} [sweep]: field '{k}' must be an integer, got {vals[k]}")
    if vals["q2_min"] > vals["q2_max"]:
        raise ConfigError(f"{where} [sweep]: q2_min = {vals['q2_min']} > q2_max = "
                          f"{vals['q2_max']}")
    if not -math.pi < vals["q2_min"] <= vals["q2_max"] < math.pi:
        raise ConfigError(f"{where} [sweep]: initial knee angles must lie in (-pi, pi)")
    if vals["param_rel"] >= 1:
        raise ConfigError(f"{where} [sweep]: param_rel must be < 1, got {vals['param_rel']}")
    if vals["n_draws"] > MAX_DRAWS:
        raise ConfigError(f"{where} [sweep]: n_draws = {vals['n_draws']:.0f} exceeds the largest "
                          f"sweep ({MAX_DRAWS} draws; its draws and results take about "
                          f"{vals['n_draws'] * 400 / 1e9:.3g} GB)")
    chain = dict(data.get("chain") or {})
    side = chain.pop("servo_side", "joint")
    if side not in ("joint", "motor"):
        raise ConfigError(f"{where} [chain]: servo_side must be 'joint' or 'motor', got {side!r}")
    chain = validate_switches(chain, _CHAIN, f"{where} [chain]")
    kw = {k: (int(v) if k in _INTS else v) for k, v in vals.items()}
    kw.update({k: v for k, v in strs.items() if k != "kind"})
    kw.update({k: chain.get(k, getattr(defaults, k)) for k in _CHAIN})
    return SweepConfig(**kw, servo_side=side)


def load_sweep(path: str | Path) -> SweepConfig:
    """Read and validate a sweep TOML file."""
    return parse_sweep(read_toml(path), str(path))


def draw(key, n: int, nominal: b2d.Params, cfg: SweepConfig):
    """``n`` random draws: perturbed plants (a Params of arrays), biases (rad), initial q2."""
    k1, k2, k3 = jax.random.split(key, 3)
    scale = jax.random.uniform(k1, (n, len(PARAM_FIELDS)), minval=1 - cfg.param_rel,
                               maxval=1 + cfg.param_rel)
    fields = {f: getattr(nominal, f) * scale[:, j] for j, f in enumerate(PARAM_FIELDS)}
    plants = b2d.Params(**fields, g=jnp.full((n,), nominal.g))
    bias = jnp.radians(cfg.bias_deg) * jax.random.uniform(k2, (n,), minval=-1.0, maxval=1.0)
    q2_0 = jax.random.uniform(k3, (n,), minval=cfg.q2_min, maxval=cfg.q2_max)
    return plants, bias, q2_0


def _chain(cfg: SweepConfig) -> hwm.Chain:
    return hwm.Chain(quantise=cfg.quantise, observer=cfg.observer, motor=cfg.motor, bias=True,
                     model_error=True, servo_side=cfg.servo_side)


def _one(plant: b2d.Params, bias, q2_0, *, hw, chain, model, cfg: SweepConfig, balances):
    """Every controller on one draw -> dict of per-controller summaries (arrays of len(NAMES))."""
    n_per = horizon_steps(cfg.t_final, float(hw.period), dt_name="period")
    h = hw._replace(bias1=bias)
    cmd0 = Command(jnp.asarray(0.0), jnp.asarray(0.0))
    q0 = jnp.stack([b2d.balanced_q1(plant, q2_0), q2_0])
    x0 = hwm.rest_state(plant, h, chain, q0)
    dt_s = float(hw.period) * cfg.save_every
    n_rest = max(1, int(round(cfg.rest_window / dt_s)))
    band = math.radians(cfg.settle_band_deg)
    out = []
    for balance in balances:
        ctrl = hwm.sampled_controller(balance, model, h, chain, lambda t: cmd0)
        c0 = hwm.controller_init(h, chain, x0, balance, lambda t: cmd0)
        run = hwm.hardware_rollout(plant, h, chain, ctrl, x0, c0, n_substeps=cfg.n_substeps,
                                   n_periods=n_per, save_every=cfg.save_every, bound=1e3)
        q, ts = run.traj.ys.q, run.traj.ts
        height = b2d.com(plant, q)[:, 1]
        fell = jnp.any(~(height > 0))
        q_end = jnp.mean(q[-n_rest:], axis=0)
        tail = q[-n_rest:]
        at_rest = jnp.all(jnp.max(tail, axis=0) - jnp.min(tail, axis=0) < band)
        settle = stats.settling_time(ts, jnp.any(~(jnp.abs(q - q_end) <= band), axis=1))
        ok = ~run.traj.diverged & ~fell & at_rest
        out.append({"success": ok, "diverged": run.traj.diverged, "fell": fell,
                    "q1_err_deg": jnp.degrees(q_end[0] - jnp.pi / 2),
                    "q2_err_deg": jnp.degrees(q_end[1]), "settling_s": settle,
                    "peak_tau": run.stats.tau_max})
    return {k: jnp.stack([o[k] for o in out]) for k in out[0]}


def simulate_chunk(cfg: SweepConfig):
    """The jitted ``(plants, bias, q2_0) -> summaries`` (vmapped over draws) and the nominal."""
    hw, _, _ = hwm.load_hardware(cfg.hardware)
    nominal = b2d.load_params(cfg.model, "simulator")
    balances = [bl.CONTROLLERS[n](nominal) if n in bl.CONTROLLERS
                else br.rest_integral_controller(nominal, period=float(hw.period))
                for n in NAMES]
    fn = lambda p, b, q2: _one(p, b, q2, hw=hw, chain=_chain(cfg), model=nominal,  # noqa: E731
                               cfg=cfg, balances=balances)
    return jax.jit(jax.vmap(fn)), nominal


def run_sweep(cfg: SweepConfig, progress: bool = True) -> dict[str, Any]:
    """Draw ``cfg.n_draws`` cases and simulate every controller of NAMES on each, in chunks."""
    t0 = time.perf_counter()
    fn, nominal = simulate_chunk(cfg)
    plants, bias, q2_0 = draw(jax.random.PRNGKey(cfg.seed), cfg.n_draws, nominal, cfg)
    # chunks of ``cfg.chunk`` draws, each split over the local devices (draws over processes)
    times: list[float] = []
    out = parallel.batch_map(lambda a: fn(*a), (plants, bias, q2_0), chunk=cfg.chunk,
                             progress=progress, desc="robustness sweep", jit=False, times=times)
    t_compile = times[0] - t0
    wall = time.perf_counter() - t0
    out["bias_deg"] = np.degrees(np.asarray(bias))
    out["q2_0"] = np.asarray(q2_0)
    out["param_scale"] = np.stack([np.asarray(getattr(plants, f)) / float(getattr(nominal, f))
                                   for f in PARAM_FIELDS], 1)
    out["wall_s"] = wall
    out["first_chunk_s"] = t_compile
    out["backend"] = jax.default_backend()
    return out


def summarise(res: dict[str, Any], cfg: SweepConfig) -> dict[str, Any]:
    """Success rates and the distributions of steady-state errors and settling times."""
    m: dict[str, Any] = {"n_draws": cfg.n_draws, "n_controllers": len(NAMES),
                         "wall_time_s": float(res["wall_s"]),
                         "first_chunk_incl_compile_s": float(res["first_chunk_s"]),
                         "trajectories_per_s": len(NAMES) * cfg.n_draws / float(res["wall_s"]),
                         "backend": res["backend"]}
    for j, name in enumerate(NAMES):
        ok = res["success"][:, j]
        m[f"{name}_success_rate"] = float(np.mean(ok))
        m[f"{name}_diverged_rate"] = float(np.mean(res["diverged"][:, j]))
        m[f"{name}_fell_rate"] = float(np.mean(res["fell"][:, j]))
        if ok.any():
            for k in ("q1_err_deg", "q2_err_deg"):
                a = np.abs(res[k][ok, j])
                m[f"{name}_{k}_abs_median"] = float(np.median(a))
                m[f"{name}_{k}_abs_p95"] = float(np.percentile(a, 95))
            st = res["settling_s"][ok, j]
            m[f"{name}_settling_s_median"] = float(np.median(st))
            m[f"{name}_settling_s_p95"] = float(np.percentile(st, 95))
    return m


def write_sweep_result(out, res, cfg: SweepConfig, fig_id: str = "robustness",
                       chapter: str = "Chapter 3.6-3.7: hardware and baselines",
                       extra_note: str = "") -> dict:
    """Plot the distributions and write ``<fig_id>.png/.npz/.json`` with the metrics."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from jaxbal.io import write_result

    m = summarise(res, cfg)
    fig, axs = plt.subplots(2, 2, figsize=(10, 7))
    rates = [m[f"{n}_success_rate"] * 100 for n in NAMES]
    axs[0, 0].bar(range(len(NAMES)), rates, color=[f"C{j}" for j in range(len(NAMES))])
    axs[0, 0].set_xticks(range(len(NAMES)), [n.replace("_", "\n") for n in NAMES], fontsize=8)
    axs[0, 0].set_ylabel("balanced within %g s (%%)" % cfg.t_final)
    axs[0, 0].set_ylim(0, 105)
    for j, r in enumerate(rates):
        axs[0, 0].text(j, r + 1, f"{r:.1f}", ha="center", fontsize=8)
    for ax, key, lab in ((axs[0, 1], "q1_err_deg", "steady-state error of $q_1$ (deg)"),
                         (axs[1, 0], "q2_err_deg", "steady-state error of $q_2$ (deg)"),
                         (axs[1, 1], "settling_s", "settling time (s), 1 deg band")):
        for j, name in enumerate(NAMES):
            ok = res["success"][:, j]
            if ok.sum() > 1:
                ax.hist(res[key][ok, j], bins=60, histtype="step", color=f"C{j}", label=name)
        ax.set_xlabel(lab)
        ax.set_ylabel("draws")
    axs[0, 1].legend(fontsize=7)
    parts = [k for k in ("quantise", "observer", "motor") if getattr(cfg, k)]
    fig.suptitle(f"Robustness: {cfg.n_draws} draws x {len(NAMES)} controllers "
                 f"(params +-{cfg.param_rel * 100:g} %, bias +-{cfg.bias_deg:g} deg, random "
                 f"crouch; 1 kHz + {', '.join(parts) or 'no other parts'})", fontsize=9)
    notes = (f"{cfg.n_draws} draws; each of the plant's 8 parameters scaled by U(1 +- "
             f"{cfg.param_rel:g}), passive-joint encoder bias U(+-{cfg.bias_deg:g} deg), initial "
             f"balanced crouch q2(0) ~ U[{cfg.q2_min:.3g}, {cfg.q2_max:.3g}] rad; controllers on "
             "the nominal model with the thesis's gains, commanded to the upright; sampled 1 kHz "
             f"loop with {', '.join(parts) or 'an ideal torque source only'}"
             f"{'' if cfg.motor else ' (ideal torque source)'}, {cfg.n_substeps} RK4 "
             f"substep(s)/period. Success: no divergence, never fell, and each joint within a "
             f"{cfg.settle_band_deg:g} deg band over the last {cfg.rest_window:g} s of "
             f"{cfg.t_final:g} s. "
             "Errors and settling times are over the successful draws. Timing: "
             f"{m['wall_time_s']:.1f} s wall for all {len(NAMES) * cfg.n_draws} trajectories "
             f"({m['first_chunk_incl_compile_s']:.1f} s of it the first chunk with compilation), "
             f"backend {m['backend']}. {extra_note}")
    data = {k: v for k, v in res.items() if isinstance(v, np.ndarray)}
    return write_result(out, fig_id, "Robustness sweep of the balance controllers", fig=fig,
                        data=data, metrics=m, notes=notes, chapter=chapter,
                        config=cfg._asdict())


def run(cfg: dict, path, out=None, chunk=None) -> int:
    """Entry point of ``jaxbal sweep`` for ``[sweep] kind = "robustness"``."""
    sc = parse_sweep(cfg, str(path))
    if chunk is not None:
        if chunk < 1:
            raise ConfigError(f"--chunk must be a positive integer, got {chunk}")
        sc = sc._replace(chunk=int(chunk))
    sc = sc._replace(chunk=min(sc.chunk, sc.n_draws))
    out = out or sc.out
    from jaxbal.io import check_out_dir

    check_out_dir(out, "--out" if out != sc.out else f"{path} [sweep]: field 'out'")  # first
    res = run_sweep(sc, progress=True)
    if not parallel.is_writer():  # a multi-process run: process 0 writes the merged outputs
        return 0
    rec = write_sweep_result(out, res, sc)
    m = rec["metrics"]
    log = logs.get(__name__)
    log.info(f"robustness sweep: {sc.n_draws} draws x {len(NAMES)} controllers in "
             f"{m['wall_time_s']:.1f} s ({m['trajectories_per_s']:.0f} trajectories/s, "
             f"backend {m['backend']}) -> {out}")
    for name in NAMES:
        log.info(f"  {name:20s} success {100 * m[f'{name}_success_rate']:5.1f} %")
    return 0
