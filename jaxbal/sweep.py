"""Batched parameter sweeps of the 2D balancer (``jaxbal sweep CONFIG.toml``, kind "grid").

A sweep is a Cartesian grid over any of the axes ``q1_0, q2_0, dq1_0, dq2_0`` (initial state),
``pole`` (closed-loop pole -p) and ``q2d`` (set-point). Each axis is a number, a list, or a
range ``{start, stop, num}``. Every grid point is one closed-loop simulation; all of them run as
vmapped, jit-compiled chunks of ``chunk`` trajectories (the last chunk is padded, so there is one
compilation), with a progress bar when there is more than one chunk. Each chunk is split over
all local devices and the grid over all processes (:func:`jaxbal.parallel.batch_map`); process
0 writes the outputs, which equal the one-device run's.

Per trajectory: ``diverged`` (non-finite or |state| > 1e3), ``success`` (not diverged and, at the
end, every joint within ``tolerance`` rad of the balanced target and every rate within
``tolerance`` rad/s), ``settling_time_s`` (the last saved instant at which some joint was
further than ``tolerance`` from the target, ``inf`` without success), final errors and peak
|tau| (``nan`` on a diverged row, whose torque is meaningless; the row's ``diverged`` is 1).
Output: ``sweep.csv``, ``sweep.png`` (a map over two varying axes, a curve over one, a
histogram otherwise) and ``sweep.json`` (summary), written to a temporary folder and renamed
into place together (an interrupted run leaves the previous outputs or none). A grid larger
than :data:`MAX_GRID_POINTS`, or a chunk whose trajectories would need more than
:data:`MAX_CHUNK_BYTES`, is refused before anything is allocated.

Example (``configs/sweep_roa.toml``; a test checks that the two agree)::

    [sweep]
    kind = "grid"
    params = "balancer2d"   # a shipped parameter set (jaxbal/configs/) or a path
    model = "simulator"
    t_final = 5.0
    dt = 1e-3
    tolerance = 0.01
    chunk = 1024
    out = "out/sweep_roa"
    # controller = "bias_robust"   # optional: "momentum" (default) or "bias_robust"

    [grid]
    q1_0 = {start = 0.2, stop = 2.95, num = 48}
    q2_0 = {start = -3.1, stop = 3.1, num = 48}
    pole = 7.0
    q2d = 0.0
"""

from __future__ import annotations

import csv
import functools
import math
import time
from pathlib import Path
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np

from jaxbal import logs, parallel
from jaxbal.config import ConfigError, Field, validate_table
from jaxbal.control import bias_robust
from jaxbal.integrate import horizon_steps
from jaxbal.io import check_out_dir, dumps, staged_dir
from jaxbal.robots import balancer2d as b2d
from jaxbal.sim import simulate_balancer2d

log = logs.get(__name__)

__all__ = ["GRID_AXES", "parse_axis", "build_grid", "simulate_batch", "plot", "run_grid"]

GRID_AXES = ("q1_0", "q2_0", "dq1_0", "dq2_0", "pole", "q2d")
_DEFAULTS = {"q1_0": None, "q2_0": 0.0, "dq1_0": 0.0, "dq2_0": 0.0, "pole": 7.0, "q2d": 0.0}
_SWEEP_SCHEMA = {
    "t_final": Field("positive", "simulated time, s"),
    "dt": Field("positive", "RK4 step, s"),
    "tolerance": Field("positive", "success / settling tolerance, rad and rad/s"),
    "chunk": Field("positive", "trajectories per device and vmapped call"),
    "save_dt": Field("positive", "spacing of the samples used for the settling time, s"),
}
_SWEEP_DEFAULTS = {"t_final": 4.0, "dt": 1e-3, "tolerance": 0.01, "chunk": 1024.0,
                   "save_dt": 0.01}
_STR_KEYS = {"kind", "params", "model", "out", "robot", "controller"}
#: ``[sweep] controller``: name -> continuous closed-loop simulation with simulate_balancer2d's call
CONTROLLERS = {"momentum": simulate_balancer2d, "bias_robust": bias_robust.simulate}
#: Largest grid a sweep builds (its table of inputs and results is ~100 bytes a point, its CSV
#: about as much).
MAX_GRID_POINTS = 10_000_000
#: Largest memory one chunk's saved trajectories may take (states, torques, errors: about
#: 80 bytes per trajectory and saved sample), so that a huge ``chunk`` is refused, not swapped.
MAX_CHUNK_BYTES = 4 * 2**30


def parse_axis(name: str, spec: Any, where: str) -> np.ndarray:
    """Turn a grid-axis specification (number, list, or {start, stop, num}) into values."""
    if isinstance(spec, bool):
        raise ConfigError(f"{where}: axis '{name}' must be numeric, got {spec!r}")
    if isinstance(spec, (int, float)):
        vals = np.array([float(spec)])
    elif isinstance(spec, list):
        if not spec or any(isinstance(v, bool) or not isinstance(v, (int, float)) for v in spec):
            raise ConfigError(f"{where}: axis '{name}' must be a non-empty list of numbers, "
                              f"got {spec!r}")
        vals = np.array(spec, dtype=float)
    elif isinstance(spec, dict):
        unknown = set(spec) - {"start", "stop", "num"}
        if unknown or not {"start", "stop", "num"} <= set(spec):
            raise ConfigError(f"{where}: axis '{name}' range needs exactly start, stop, num; "
                              f"got {spec!r}")
        num = spec["num"]
        if isinstance(num, bool) or not isinstance(num, int) or num < 1:
            raise ConfigError(f"{where}: axis '{name}' num must be a positive integer, got {num!r}")
        if num > MAX_GRID_POINTS:
            raise ConfigError(f"{where}: axis '{name}' num = {num} exceeds the largest grid a "
                              f"sweep builds ({MAX_GRID_POINTS} points)")
        for k in ("start", "stop"):
            if isinstance(spec[k], bool) or not isinstance(spec[k], (int, float)):
                raise ConfigError(f"{where}: axis '{name}' {k} must be a number, got "
                                  f"{spec[k]!r}")
        vals = np.linspace(float(spec["start"]), float(spec["stop"]), num)
    else:
        raise ConfigError(f"{where}: axis '{name}' must be a number, a list or a range, "
                          f"got {spec!r}")
    if not np.all(np.isfinite(vals)):
        raise ConfigError(f"{where}: axis '{name}' has non-finite values {vals}")
    if name == "pole" and np.any(vals <= 0):
        raise ConfigError(f"{where}: axis 'pole' must be positive (poles at -p), got "
                          f"{vals[vals <= 0][0]:g}")
    return vals


def build_grid(grid: dict, params: b2d.Params, where: str) -> tuple[dict, list[str]]:
    """Cartesian product of the axes; returns columns (name -> values) and the varying axes.

    ``q1_0`` defaults to the balanced q1 of each ``q2_0`` (a start at rest in balance).
    """
    unknown = sorted(set(grid) - set(GRID_AXES))
    if unknown:
        raise ConfigError(f"{where}: unknown axis '{unknown[0]}' (known: {', '.join(GRID_AXES)})")
    axes = {}
    for name in GRID_AXES:
        if name in grid:
            axes[name] = parse_axis(name, grid[name], where)
        elif _DEFAULTS[name] is not None:
            axes[name] = np.array([_DEFAULTS[name]])
    names = list(axes)
    sizes = [axes[n].size for n in names]
    n_points = math.prod(sizes)
    if n_points > MAX_GRID_POINTS:
        raise ConfigError(
            f"{where}: the grid has {n_points:.3g} points ({' x '.join(map(str, sizes))}), "
            f"needing about {n_points * 200 / 1e9:.3g} GB for its table and CSV; the limit is "
            f"{MAX_GRID_POINTS} points (use fewer or coarser axes)")
    mesh = np.meshgrid(*[axes[n] for n in names], indexing="ij")
    cols = {n: m.ravel() for n, m in zip(names, mesh, strict=True)}
    if "q1_0" not in cols:
        cols["q1_0"] = np.asarray(b2d.balanced_q1(params, jnp.asarray(cols["q2_0"])))
    varying = [n for n in names if axes[n].size > 1]
    return cols, varying


def check_chunk_memory(n: int, chunk: int, t_final: float, dt: float, save_dt: float,
                       name: str = "chunk") -> int:
    """Refuse (``ValueError`` naming ``name``) a chunk whose saved trajectories would take more
    than :data:`MAX_CHUNK_BYTES`; returns the save interval in steps."""
    n_steps = horizon_steps(t_final, dt)
    horizon_steps(save_dt, dt, t_name="save_dt")  # finite, positive
    save_every = max(1, int(round(save_dt / dt)))
    chunk = int(min(chunk, n))
    per_traj = 80 * (n_steps // save_every + 2)
    if chunk * per_traj > MAX_CHUNK_BYTES:
        raise ValueError(
            f"{name} = {chunk}: {chunk} trajectories of {n_steps // save_every + 1} saved "
            f"samples need about {chunk * per_traj / 2**30:.3g} GiB at once (limit "
            f"{MAX_CHUNK_BYTES / 2**30:g} GiB); use {name} <= "
            f"{max(1, MAX_CHUNK_BYTES // per_traj)}")
    return save_every


def _values(p: b2d.Params) -> tuple:
    """A parameter set as a hashable tuple of floats (a cache key)."""
    return tuple(float(x) for x in p)


@functools.lru_cache(maxsize=16)
def _batched_run(key: tuple):
    """The jitted, vmapped closed loop of one grid row, for the static settings ``key``.

    Cached so that sweeps with the same settings reuse the compiled program
    instead of tracing and compiling it again; the key holds the parameter values, not arrays.
    """
    pvals, mvals, t_final, dt, tolerance, save_every, controller = key
    params = b2d.Params(*pvals)
    model = None if mvals is None else b2d.Params(*mvals)
    simulate = CONTROLLERS[controller]

    def one(q1, q2, d1, d2, pole, q2d):
        x0 = b2d.State(q=jnp.stack([q1, q2]), dq=jnp.stack([d1, d2]))
        run = simulate(params, x0, pole=pole, command=q2d, model=model,
                       t_final=t_final, dt=dt, save_every=save_every)
        qd = jnp.stack([b2d.balanced_q1(model or params, q2d), q2d])
        err = jnp.max(jnp.abs(run.traj.ys.q - qd), axis=-1)
        rate = jnp.max(jnp.abs(run.traj.ys.dq), axis=-1)
        ok_end = (err[-1] < tolerance) & (rate[-1] < tolerance)
        success = ok_end & ~run.traj.diverged
        outside = ~(err <= tolerance)
        last = jnp.max(jnp.where(outside, jnp.arange(outside.size), -1))
        ts = run.traj.ts
        settle = jnp.where(success, jnp.where(last < 0, ts[0], ts[jnp.minimum(last + 1,
                                                                              ts.size - 1)]),
                           jnp.inf)
        fin = run.traj.ys.q[-1] - qd
        # a diverged run's torque is meaningless (and a reduction over NaNs is not guaranteed
        # to give NaN under every batch size): nan, with the row flagged diverged
        peak = jnp.where(run.traj.diverged, jnp.nan, jnp.max(jnp.abs(run.tau)))
        return {"success": success, "diverged": run.traj.diverged, "settling_time_s": settle,
                "final_error_q1_rad": fin[0], "final_error_q2_rad": fin[1],
                "peak_abs_tau_Nm": peak}

    return jax.jit(jax.vmap(lambda b: one(*[b[..., i] for i in range(6)])))


def simulate_batch(params: b2d.Params, cols: dict, *, t_final: float, dt: float,
                   tolerance: float, save_dt: float = 0.01, chunk: int = 1024,
                   progress: bool = True, model: b2d.Params | None = None,
                   controller: str = "momentum") -> dict:
    """Simulate every grid point; returns per-point result arrays (numpy)."""
    save_every = check_chunk_memory(len(cols["q1_0"]), chunk, t_final, dt, save_dt)
    n = len(cols["q1_0"])
    chunk = int(min(chunk, n))

    key = (_values(params), None if model is None else _values(model), float(t_final),
           float(dt), float(tolerance), save_every, controller)
    fn = _batched_run(key)
    keys = ("q1_0", "q2_0", "dq1_0", "dq2_0", "pole", "q2d")
    data = np.stack([np.broadcast_to(cols[k], (n,)) for k in keys], -1)
    # chunks of ``chunk`` rows, each split over the local devices (and the rows over processes)
    res = parallel.batch_map(fn, data, chunk=chunk, progress=progress, desc="sweep", jit=False)
    order = ("success", "diverged", "settling_time_s", "final_error_q1_rad",
             "final_error_q2_rad", "peak_abs_tau_Nm")
    return {k: res[k] for k in order}


def plot(cols: dict, res: dict, varying: list[str], title: str):
    """Figure of a sweep: a settling-time map (2 varying axes), a curve (1) or a histogram."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    st = np.where(res["success"], res["settling_time_s"], np.nan)
    if len(varying) == 2:
        a, b = varying
        ua, ub = np.unique(cols[a]), np.unique(cols[b])
        grid = np.full((ub.size, ua.size), np.nan)
        ia = np.searchsorted(ua, cols[a])
        ib = np.searchsorted(ub, cols[b])
        grid[ib, ia] = st
        fig, ax = plt.subplots(figsize=(6.5, 5))
        mesh = ax.pcolormesh(ua, ub, grid, shading="nearest", cmap="viridis")
        fail = ~res["success"]
        ax.scatter(cols[a][fail], cols[b][fail], marker="x", s=6, c="tab:red", lw=0.6,
                   label="not balanced")
        fig.colorbar(mesh, ax=ax, label="settling time (s)")
        ax.set_xlabel(a)
        ax.set_ylabel(b)
        ax.legend(loc="best", fontsize=8)
    elif len(varying) == 1:
        a = varying[0]
        order = np.argsort(cols[a])
        fig, ax = plt.subplots(figsize=(6.5, 4))
        ax.plot(cols[a][order], st[order], "o-", ms=3)
        fail = ~res["success"]
        if fail.any():
            ax.plot(cols[a][fail], np.zeros(fail.sum()), "rx", label="not balanced")
            ax.legend()
        ax.set_xlabel(a)
        ax.set_ylabel("settling time (s)")
        ax.grid(alpha=0.3)
    else:
        fig, ax = plt.subplots(figsize=(6.5, 4))
        ax.hist(st[np.isfinite(st)], bins=40)
        ax.set_xlabel("settling time (s)")
        ax.set_ylabel("count")
    ax.set_title(title)
    return fig


def run_grid(cfg: dict, path, out=None, chunk=None, progress: bool = True) -> dict:
    """Run the grid sweep described by ``cfg`` (parsed TOML); write CSV, PNG and JSON."""
    where = f"{path} [sweep]"
    table = dict(cfg.get("sweep", {}))
    strs = {k: table.pop(k) for k in list(table) if k in _STR_KEYS}
    for k, v in strs.items():
        if not isinstance(v, str):
            raise ConfigError(f"{where}: field '{k}' must be a string, got {v!r}")
    if strs.get("controller", "momentum") not in CONTROLLERS:
        raise ConfigError(f"{where}: unknown controller {strs['controller']!r} "
                          f"(known: {', '.join(CONTROLLERS)})")
    if strs.get("robot", "balancer2d") != "balancer2d":
        raise ConfigError(f"{where}: robot {strs['robot']!r} is not supported by kind 'grid' "
                          "(supported: balancer2d)")
    opts = validate_table(table, _SWEEP_SCHEMA, where, optional=_SWEEP_DEFAULTS)
    if opts["chunk"] != int(opts["chunk"]):
        raise ConfigError(f"{where}: field 'chunk' must be an integer, got {opts['chunk']!r}")
    params = b2d.load_params(strs.get("params", "balancer2d"), strs.get("model", "simulator"))
    if "grid" not in cfg or not isinstance(cfg["grid"], dict):
        raise ConfigError(f"{path}: missing table [grid]")
    try:
        horizon_steps(opts["t_final"], opts["dt"])
        horizon_steps(opts["t_final"], opts["save_dt"], dt_name="save_dt")
    except ValueError as exc:
        raise ConfigError(f"{where}: {exc}") from None
    cols, varying = build_grid(cfg["grid"], params, f"{path} [grid]")
    try:
        check_chunk_memory(len(cols["q1_0"]), int(chunk or opts["chunk"]), opts["t_final"],
                           opts["dt"], opts["save_dt"], "--chunk" if chunk else "field 'chunk'")
    except ValueError as exc:
        raise ConfigError(f"{where}: {exc}") from None
    out_dir = check_out_dir(out or strs.get("out", "out/sweep"),
                            "--out" if out else f"{where}: field 'out'")
    t0 = time.perf_counter()
    res = simulate_batch(params, cols, t_final=opts["t_final"], dt=opts["dt"],
                         tolerance=opts["tolerance"], save_dt=opts["save_dt"],
                         chunk=int(chunk or opts["chunk"]), progress=progress,
                         controller=strs.get("controller", "momentum"))
    wall = time.perf_counter() - t0
    if not parallel.is_writer():  # a multi-process run: process 0 writes the merged outputs
        return {"cols": cols, "results": res, "summary": None, "out": out_dir}
    with staged_dir(out_dir) as stage:  # sweep.csv, .png and .json together or not at all
        summary = _write_outputs(stage, cols, res, varying, opts, strs, cfg, wall)
    log.info(f"{summary['n']} runs in {wall:.1f} s: success {summary['success_rate']:.1%}, "
             f"median settling {summary['settling_time_median_s']:.3g} s -> {out_dir}")
    return {"cols": cols, "results": res, "summary": summary, "out": out_dir}


def _write_outputs(out_dir: Path, cols, res, varying, opts, strs, cfg, wall) -> dict:
    n = len(cols["q1_0"])
    with open(out_dir / "sweep.csv", "w", newline="") as fh:
        w = csv.writer(fh)
        head = list(GRID_AXES) + list(res)
        w.writerow(head)
        for i in range(n):
            w.writerow([f"{cols[k][i]:.10g}" for k in GRID_AXES]
                       + [int(res[k][i]) if res[k].dtype == bool else f"{res[k][i]:.10g}"
                          for k in res])
    title = f"{n} closed-loop runs, {opts['t_final']:g} s each"
    import matplotlib.pyplot as plt

    fig = plot(cols, res, varying, title)
    fig.savefig(out_dir / "sweep.png", dpi=120, bbox_inches="tight")
    plt.close(fig)
    st = res["settling_time_s"][res["success"]]
    summary = {
        "n": n, "varying": varying, "success_rate": float(np.mean(res["success"])),
        "diverged": int(np.sum(res["diverged"])),
        "settling_time_median_s": float(np.median(st)) if st.size else float("inf"),
        "settling_time_max_s": float(np.max(st)) if st.size else float("inf"),
        "wall_time_s": wall, "trajectories_per_s": n / wall,
        "config": {"sweep": strs | opts, "grid": cfg["grid"]},
    }
    (out_dir / "sweep.json").write_text(dumps(summary, indent=2))
    return summary
