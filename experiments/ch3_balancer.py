"""Chapter 3.1–3.6.1: the 2D balancer under the angular-momentum controller, perfect modelling.

Figures (thesis ids): fig3.2 straightening from the balanced crouch, fig3.3 crouching from
upright, fig3.4 trajectory following (two steps, a ramp and a sine), fig3.5 straightening for
several pole locations p. Run: ``python -m experiments.ch3_balancer --out DIR [--only IDS]``.
"""

from __future__ import annotations

import os
import sys
import time

import jax
import jax.numpy as jnp
import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

import jaxbal  # noqa: E402,F401  (float64)

if not __package__:  # run by path (python experiments/X.py): the repository root on the path
    sys.path.insert(0, os.path.dirname(os.path.dirname(os.path.abspath(__file__))))
from experiments._common import figure_args  # noqa: E402
from jaxbal import commands  # noqa: E402
from jaxbal.io import write_result  # noqa: E402
from jaxbal.metrics import step_metrics  # noqa: E402
from jaxbal.robots import balancer2d as b2d  # noqa: E402
from jaxbal.sim import balanced_state, simulate_balancer2d  # noqa: E402

CHAPTER = "Chapter 3.1-3.6.1: 2D balancer, perfect modelling"
IDS = ["fig3.2", "fig3.3", "fig3.4", "fig3.5", "roa", "pole_sweep"]
DT = 1e-3  # RK4 step; halving it changes q by < 1e-9 rad on these runs (tests/test_core_sim.py)
P = 7.0


def _run(plant, x0, pole, command, t_final, save_every=1):
    fn = jax.jit(lambda x0, pole: simulate_balancer2d(plant, x0, pole=pole, command=command,
                                                      t_final=t_final, dt=DT,
                                                      save_every=save_every))
    run = fn(x0, pole)
    if bool(run.traj.diverged):
        raise RuntimeError(f"simulation diverged at t = {float(run.traj.t_diverged):.3f} s")
    return run


def _data(run):
    return {"t": np.asarray(run.traj.ts), "q": np.asarray(run.traj.ys.q),
            "dq": np.asarray(run.traj.ys.dq), "tau": np.asarray(run.tau),
            "q2d": np.asarray(run.q2d)}


def _setpoint_metrics(plant, run, q0, q2d):
    t = np.asarray(run.traj.ts)
    q = np.asarray(run.traj.ys.q)
    q1d = float(b2d.balanced_q1(plant, q2d))
    m1 = step_metrics(t, q[:, 0], q0[0], q1d)
    m2 = step_metrics(t, q[:, 1], q0[1], q2d)
    out = {f"q1_{k}": v for k, v in m1.items()} | {f"q2_{k}": v for k, v in m2.items()}
    out["q1_settling_time_5pct_s"] = step_metrics(t, q[:, 0], q0[0], q1d, band=0.05)[
        "settling_time_s"]
    out["settling_time_s"] = max(m1["settling_time_s"], m2["settling_time_s"])
    out["peak_abs_tau_Nm"] = float(np.max(np.abs(np.asarray(run.tau))))
    out["q1d_rad"] = q1d
    return out


def _plot_setpoint(run, plant, q2d, title):
    t = np.asarray(run.traj.ts)
    q = np.asarray(run.traj.ys.q)
    fig, (ax1, ax2) = plt.subplots(2, 1, figsize=(7, 5.5), sharex=True,
                                   gridspec_kw={"height_ratios": [2, 1]})
    ax1.plot(t, q[:, 0], label="$q_1$")
    ax1.plot(t, q[:, 1], label="$q_2$")
    ax1.axhline(float(b2d.balanced_q1(plant, q2d)), color="C0", ls="--", lw=0.8,
                label="$q_1^d$")
    ax1.axhline(q2d, color="C1", ls="--", lw=0.8, label="$q_2^d$")
    ax1.set_ylabel("joint angle (rad)")
    ax1.legend(ncol=4, fontsize=8)
    ax1.set_title(title)
    ax1.grid(alpha=0.3)
    ax2.plot(t, np.asarray(run.tau), color="C3")
    ax2.set_ylabel(r"$\tau$ (N m)")
    ax2.set_xlabel("time (s)")
    ax2.grid(alpha=0.3)
    return fig


def fig_setpoint(out, plant, fig_id, q2_start, q2d, title, t_final=3.0):
    x0 = balanced_state(plant, q2_start)
    run = _run(plant, x0, P, q2d, t_final)
    m = _setpoint_metrics(plant, run, np.asarray(x0.q), q2d)
    thesis = {"settling_time_s": "about 1 (Fig. 3.2/3.3 text)"}
    notes = (f"From rest at the balanced configuration q2 = {q2_start:.4g} rad, command q2d = "
             f"{q2d:.4g} rad, all poles at -{P:g}, perfect model, RK4 dt = {DT:g} s. Settling "
             "times use a 2 % band of each joint's step (5 % also given for q1).")
    write_result(out, fig_id, title, fig=_plot_setpoint(run, plant, q2d, title), data=_data(run),
                 metrics=m, thesis=thesis, notes=notes, chapter=CHAPTER,
                 config={"q0": x0.q, "q2d": q2d, "pole": P, "dt": DT, "t_final": t_final,
                         "model": "simulator (Table 3.1)"})
    return m


def trajectory_command():
    """Two steps, a ramp and a sine (amplitudes chosen so that the controller follows them)."""
    segments = [
        ("step", 1.0, -0.5),
        ("step", 4.0, -1.0),
        ("ramp", (7.0, 10.0), (-1.0, -0.5)),
        ("sine", (12.0, 20.0), (-0.5, 0.4, 0.25)),
    ]

    def q2d(t):
        out = jnp.where(t >= 1.0, -0.5, 0.0)
        out = jnp.where(t >= 4.0, -1.0, out)
        out = jnp.where(t >= 7.0, jnp.interp(t, jnp.array([7.0, 10.0]),
                                             jnp.array([-1.0, -0.5])), out)
        sine = -0.5 + 0.4 * jnp.sin(2 * jnp.pi * 0.25 * (t - 12.0))
        out = jnp.where((t >= 12.0) & (t < 20.0), sine, out)
        return out

    return commands.from_function(q2d), segments


def fig3_4(out, plant):
    cmd, segments = trajectory_command()
    t_final = 24.0
    x0 = balanced_state(plant, 0.0)
    run = _run(plant, x0, P, cmd, t_final, save_every=5)
    t = np.asarray(run.traj.ts)
    q = np.asarray(run.traj.ys.q)
    q2d = np.asarray(run.q2d)
    err = q[:, 1] - q2d
    q1d = np.asarray(b2d.balanced_q1(plant, jnp.asarray(q2d)))
    m = {}
    windows = {"step1": (1.0, 4.0), "step2": (4.0, 7.0), "ramp": (7.0, 12.0),
               "sine": (12.0, 20.0), "hold": (20.0, 24.0)}
    for name, (a, b) in windows.items():
        sel = (t >= a) & (t < b)
        m[f"{name}_max_abs_q2_error_rad"] = float(np.max(np.abs(err[sel])))
        m[f"{name}_rms_q2_error_rad"] = float(np.sqrt(np.mean(err[sel] ** 2)))
    # opposite motion at the first step: q2 first moves up (towards +) before going to -0.5
    sel = (t >= 1.0) & (t < 4.0)
    m["step1_opposite_motion_rad"] = float(max(0.0, np.max(q[sel, 1] - 0.0)))
    m["final_error_q1_rad"] = float(q[-1, 0] - q1d[-1])
    m["final_error_q2_rad"] = float(err[-1])
    m["peak_abs_tau_Nm"] = float(np.max(np.abs(np.asarray(run.tau))))
    sine_sel = (t >= 14.0) & (t < 20.0)  # after the sine's start-up transient
    # lag of the sine response (cross-correlation peak)
    e_ref = q2d[sine_sel] - np.mean(q2d[sine_sel])
    e_out = q[sine_sel, 1] - np.mean(q[sine_sel, 1])
    lags = np.arange(-400, 401)
    dts = t[1] - t[0]
    xc = [np.dot(e_ref[400:-400], np.roll(e_out, -k)[400:-400]) for k in lags]
    m["sine_lag_s"] = float(lags[int(np.argmax(xc))] * dts)
    # "followed": balance kept throughout (no divergence, checked in _run), back at the final
    # set-point, and the sine tracked with an RMS error below half its amplitude
    m["followed"] = bool(abs(m["final_error_q2_rad"]) < 1e-3
                         and m["sine_rms_q2_error_rad"] < 0.5 * 0.4)

    fig, (ax1, ax2, ax3) = plt.subplots(3, 1, figsize=(8, 7), sharex=True,
                                        gridspec_kw={"height_ratios": [2, 1, 1]})
    ax1.plot(t, q[:, 0], label="$q_1$")
    ax1.plot(t, q1d, "C0--", lw=0.8, label="$q_1^d$ (balanced)")
    ax1.plot(t, q[:, 1], label="$q_2$")
    ax1.plot(t, q2d, "C1--", lw=0.8, label="$q_2^d(t)$")
    ax1.set_ylabel("joint angle (rad)")
    ax1.legend(ncol=4, fontsize=8)
    ax1.set_title("Trajectory following: two steps, a ramp and a sine (p = 7)")
    ax1.grid(alpha=0.3)
    ax2.plot(t, err, color="C2")
    ax2.set_ylabel("$q_2 - q_2^d$ (rad)")
    ax2.grid(alpha=0.3)
    ax3.plot(t, np.asarray(run.tau), color="C3")
    ax3.set_ylabel(r"$\tau$ (N m)")
    ax3.set_xlabel("time (s)")
    ax3.grid(alpha=0.3)
    notes = ("Command q2d(t): 0 until 1 s, step to -0.5 rad at 1 s, step to -1.0 rad at 4 s, "
             "ramp to -0.5 rad over 7-10 s, sine -0.5 + 0.4 sin(2 pi 0.25 (t - 12)) over "
             "12-20 s, then hold. These amplitudes are followed (see `followed`); L is "
             "replaced by L - L_d (3.33) and the gains are recomputed from q2d(t) at each "
             "instant. The tracking error right after each step is the physically unavoidable "
             "wrong-way motion of a balancer with negative velocity gain.")
    write_result(out, "fig3.4", "Trajectory-tracking performance, perfect modelling", fig=fig,
                 data=_data(run), metrics=m, notes=notes, chapter=CHAPTER,
                 config={"segments": segments, "pole": P, "dt": DT, "t_final": t_final,
                         "save_every": 5})
    return m


def fig3_5(out, plant, poles=(3.0, 5.0, 7.0, 10.0)):
    x0 = balanced_state(plant, -np.pi / 2)
    fn = jax.jit(jax.vmap(lambda pole: simulate_balancer2d(plant, x0, pole=pole, command=0.0,
                                                           t_final=4.0, dt=DT)))
    runs = fn(jnp.asarray(poles))
    if bool(jnp.any(runs.traj.diverged)):
        raise RuntimeError("a straightening run diverged")
    t = np.asarray(runs.traj.ts[0])
    q = np.asarray(runs.traj.ys.q)
    tau = np.asarray(runs.tau)
    fig, ax = plt.subplots(figsize=(7, 4))
    m = {}
    for i, pole in enumerate(poles):
        ax.plot(t, q[i, :, 0], label=f"p = {pole:g}")
        sm = step_metrics(t, q[i, :, 0], float(x0.q[0]), np.pi / 2)
        m[f"p{pole:g}"] = {"q1_settling_time_s": sm["settling_time_s"],
                           "q1_rise_time_90pct_s": sm["rise_time_90pct_s"],
                           "q1_overshoot_pct": sm["overshoot_pct"],
                           "q1_opposite_motion_rad": sm["opposite_motion_rad"],
                           "peak_abs_tau_Nm": float(np.max(np.abs(tau[i])))}
    ax.axhline(np.pi / 2, color="k", ls="--", lw=0.8)
    ax.set_xlabel("time (s)")
    ax.set_ylabel("$q_1$ (rad)")
    ax.set_title("Straightening from the crouch for several pole locations")
    ax.legend()
    ax.grid(alpha=0.3)
    def col(key):
        return np.array([m[f"p{p:g}"][key] for p in poles])

    m["rise_time_decreases_with_p"] = bool(np.all(np.diff(col("q1_rise_time_90pct_s")) < 0))
    m["opposite_motion_increases_with_p"] = bool(np.all(np.diff(col("q1_opposite_motion_rad"))
                                                        > 0))
    m["overshoot_increases_with_p"] = bool(np.all(np.diff(col("q1_overshoot_pct")) > 0))
    notes = ("One vmapped call simulates all poles. The thesis: larger p reaches the target "
             "faster but with larger initial opposite motion and overshoot; the booleans "
             "check those three statements on these runs. (The 2 % settling time is not "
             "monotonic in p because the overshoot grows; p = 14 from this crouch loses "
             "balance altogether, the shrinking region of stability the thesis warns of.)")
    data = {"t": t, "q": q, "dq": np.asarray(runs.traj.ys.dq), "tau": tau,
            "poles": np.asarray(poles)}
    write_result(out, "fig3.5", "Effect of the pole location on straightening", fig=fig,
                 data=data, metrics=m, notes=notes, chapter=CHAPTER,
                 config={"poles": poles, "dt": DT, "t_final": 4.0, "q0": x0.q})
    return m


def sweep_figure(out, plant, fig_id, cfg_name, title):
    """A batched sweep from a shipped config (the same one ``jaxbal sweep`` runs)."""
    from experiments._common import example
    from jaxbal.config import read_toml
    from jaxbal.sweep import build_grid, plot, simulate_batch

    cfg = read_toml(example(cfg_name))
    opts = {k: cfg["sweep"][k] for k in ("t_final", "dt", "tolerance")}
    cols, varying = build_grid(cfg["grid"], plant, cfg_name)
    t0 = time.perf_counter()
    res = simulate_batch(plant, cols, **opts, progress=False)
    wall = time.perf_counter() - t0
    st = res["settling_time_s"][res["success"]]
    m = {"runs": len(res["success"]), "success_rate": float(np.mean(res["success"])),
         "diverged": int(np.sum(res["diverged"])),
         "settling_time_median_s": float(np.median(st)),
         "wall_time_s_incl_compile": wall}
    if "pole" in varying:
        ok = cols["pole"][res["success"]]
        m["largest_pole_that_balances"] = float(np.max(ok))
        m["fastest_settling_pole"] = float(cols["pole"][res["success"]][np.argmin(st)])
        m["fastest_settling_time_s"] = float(np.min(st))
    notes = (f"`jaxbal sweep configs/{cfg_name}.toml` runs the same grid. Success: every joint "
             f"within {opts['tolerance']} rad (and rate within {opts['tolerance']} rad/s) of "
             f"the balanced target at t = {opts['t_final']} s; ideal torque source.")
    write_result(out, fig_id, title, fig=plot(cols, res, varying, title),
                 data={**{f"axis_{k}": v for k, v in cols.items()}, **res}, metrics=m,
                 notes=notes, chapter=CHAPTER, config={"file": f"configs/{cfg_name}.toml",
                                                       **opts})
    return m


def main(argv=None) -> int:
    args, ids = figure_args(__doc__, IDS, argv)
    plant = b2d.load_params("balancer2d", "simulator")
    for fid in ids:
        t0 = time.perf_counter()
        if fid == "fig3.2":
            fig_setpoint(args.out, plant, "fig3.2", -np.pi / 2, 0.0,
                         "Straightening from the balanced crouch, perfect modelling")
        elif fid == "fig3.3":
            fig_setpoint(args.out, plant, "fig3.3", 0.0, -np.pi / 2,
                         "Crouching from upright, perfect modelling")
        elif fid == "fig3.4":
            fig3_4(args.out, plant)
        elif fid == "fig3.5":
            fig3_5(args.out, plant)
        elif fid == "roa":
            sweep_figure(args.out, plant, "roa", "sweep_roa",
                         "Region of attraction over (q1(0), q2(0)), p = 7, upright set-point")
        elif fid == "pole_sweep":
            sweep_figure(args.out, plant, "pole_sweep", "sweep_poles",
                         "Straightening settling time against the pole location p")
        print(f"  {fid}: {time.perf_counter() - t0:.1f} s", flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
