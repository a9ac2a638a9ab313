"""Chapter 3.6.2-3.7: the balancer with realistic hardware, and the three baseline controllers.

Figures (thesis ids): fig3.7 straightening, fig3.8 crouching and fig3.9 trajectory following with
every imperfection of §3.6.2 (1 kHz sampling, controller's model, encoders, observer, DC motor
and velocity servo) but no bias; fig3.10 / fig3.11 the same set-points with the 1 degree bias of
the passive joint's encoder as well; fig3.12 the four controllers of §3.7 straightening with a
perfect model; fig3.13 the same with only the 1 degree bias; tab3.7 the comparison table;
robustness: a reduced robustness sweep (the full one is ``jaxbal sweep
configs/sweep_robustness.toml``); bias_robust: the momentum and the bias-robust controller
(jaxbal.control.bias_robust) in the fig3.10 / fig3.11 conditions. Run:
``python -m experiments.ch3_hardware --out DIR [--only ID,...]``.
"""

from __future__ import annotations

import argparse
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
from jaxbal import commands  # noqa: E402
from jaxbal import hardware as hwm  # noqa: E402
from jaxbal.commands import Command  # noqa: E402
from jaxbal.control import baselines as bl  # noqa: E402
from jaxbal.integrate import rollout  # noqa: E402
from jaxbal.io import write_result  # noqa: E402
from jaxbal.metrics import step_metrics  # noqa: E402
from jaxbal.robots import balancer2d as b2d  # noqa: E402

CHAPTER = "Chapter 3.6-3.7: hardware and baselines"
IDS = ["fig3.6", "fig3.7", "fig3.8", "fig3.9", "fig3.10", "fig3.11", "fig3.12", "fig3.13", "tab3.7",
       "robustness", "bias_robust"]
P = 7.0
T_SET = 10.0       # s, horizon of the set-point runs (the hardware runs settle in ~7 s)
DT_CONT = 5e-4     # RK4 step of fig3.12/3.13; halving it moves the metrics by < 1e-4 (notes)
LABELS = {"momentum": "momentum (p=7)", "lqr": "Spong LQR (Q=I, R=100)",
          "berkemeier_fearing": "Berkemeier-Fearing (poles -5)",
          "grizzle": "Grizzle-Moog-Chevallereau (p=7)"}
ROBUST_DRAWS = 500  # reduced sweep for the demo


def _load():
    hw, chain, nsub = hwm.load_hardware()
    plant = b2d.load_params("balancer2d", "simulator")
    model = b2d.load_params("balancer2d", "controller")
    return hw, chain, nsub, plant, model


def trajectory_q2d(t):
    """The command of fig3.4 (experiments/ch3_balancer.py): two steps, a ramp and a sine."""
    out = jnp.where(t >= 1.0, -0.5, 0.0)
    out = jnp.where(t >= 4.0, -1.0, out)
    out = jnp.where(t >= 7.0, jnp.interp(t, jnp.array([7.0, 10.0]), jnp.array([-1.0, -0.5])), out)
    sine = -0.5 + 0.4 * jnp.sin(2 * jnp.pi * 0.25 * (t - 12.0))
    return jnp.where((t >= 12.0) & (t < 20.0), sine, out)


# ----------------------------------------------------------------------------- runners


def hardware_runner(plant, model, hw, chain, nsub, seconds, save_every=10, command_fn=None,
                    balance=None):
    """jit-ed ``(q0, q2d, bias) -> HardwareRun`` of ``balance`` (default: the momentum
    controller on ``model``) in ``chain``."""
    n = int(round(seconds / float(hw.period)))
    balance = bl.CONTROLLERS["momentum"](model) if balance is None else balance

    def run(q0, q2d, bias):
        h = hw._replace(bias1=bias)
        cmd = commands.from_function(command_fn) if command_fn else commands.constant(q2d)
        x0 = hwm.rest_state(plant, h, chain, q0)
        c0 = hwm.controller_init(h, chain, x0, balance, cmd)
        ctrl = hwm.sampled_controller(balance, model, h, chain, cmd)
        return hwm.hardware_rollout(plant, h, chain, ctrl, x0, c0, n_substeps=nsub,
                                    n_periods=n, save_every=save_every)

    return jax.jit(run)


def continuous_runner(plant, ctrl, seconds, dt=DT_CONT, save_every=1):
    """jit-ed ``(q0, bias) -> (traj, tau)``: controller ``ctrl`` on the plant, continuous, with
    a constant ``bias`` on the passive joint's reading."""
    cmd = Command(jnp.asarray(0.0), jnp.asarray(0.0))
    n = int(round(seconds / dt))

    def run(q0, bias):
        def law(t, y):
            return ctrl(t, b2d.State(q=y.q + jnp.stack([bias, 0.0]), dq=y.dq), cmd)

        f = lambda t, y, a: b2d.dynamics(plant, y, law(t, y))  # noqa: E731
        tr = rollout(f, b2d.State(q=q0, dq=jnp.zeros(2)), dt=dt, n_steps=n,
                     save_every=save_every, bound=1e3)
        return tr, jax.vmap(law)(tr.ts, tr.ys)

    return jax.jit(run)


def _q0(plant, q2):
    return jnp.array([float(b2d.balanced_q1(plant, q2)), q2])


# ----------------------------------------------------------------------------- metrics


def curve_metrics(t, q, q0, q1d, q2d, tau_peak, v_stats=None, tail=1.0):
    """Per-curve metrics of the issue: settling, overshoot, steady-state error (deg), peak |tau|,
    voltage saturation."""
    t, q = np.asarray(t), np.asarray(q)
    sel = t >= t[-1] - tail
    m = {}
    for j, (name, target) in enumerate((("q1", q1d), ("q2", q2d))):
        sm = step_metrics(t, q[:, j], q0[j], target)
        final = float(np.mean(q[sel, j]))
        m[f"{name}_settling_time_s"] = sm["settling_time_s"]
        m[f"{name}_overshoot_pct"] = sm["overshoot_pct"]
        m[f"{name}_ss_error_deg"] = float(np.degrees(final - target))
        # settling to wherever it ends (2 % of the step), meaningful when there is an offset
        m[f"{name}_settling_to_final_s"] = step_metrics(t, q[:, j], q0[j], final)[
            "settling_time_s"] if abs(final - q0[j]) > 1e-9 else 0.0
        m[f"{name}_limit_cycle_deg"] = float(np.degrees(np.ptp(q[sel, j])))
    m["peak_abs_tau_Nm"] = float(tau_peak)
    if v_stats is not None:
        m["peak_abs_V"] = float(v_stats.v_max)
        m["peak_requested_V"] = float(v_stats.v_cmd_max)
        m["voltage_saturated"] = bool(float(v_stats.v_cmd_max) > float(48.0))
        m["saturated_fraction_of_time"] = float(v_stats.sat_fraction)
    return m


def _check(run, what):
    if bool(run.traj.diverged):
        raise RuntimeError(f"{what}: simulation diverged at t = {float(run.traj.t_diverged):.3f} s")


# ----------------------------------------------------------------------------- plots


def _plot_hw(run, q1d, q2d, title, q2d_t=None):
    t = np.asarray(run.traj.ts)
    q = np.asarray(run.traj.ys.q)
    fig, axs = plt.subplots(3, 1, figsize=(7, 7), sharex=True,
                            gridspec_kw={"height_ratios": [2, 1, 1]})
    axs[0].plot(t, q[:, 0], label="$q_1$")
    axs[0].plot(t, q[:, 1], label="$q_2$")
    if q2d_t is None:
        axs[0].axhline(q1d, color="C0", ls="--", lw=0.8, label="$q_1^d$")
        axs[0].axhline(q2d, color="C1", ls="--", lw=0.8, label="$q_2^d$")
    else:
        axs[0].plot(t, q2d_t, color="C1", ls="--", lw=0.8, label="$q_2^d(t)$")
    axs[0].set_ylabel("joint angle (rad)")
    axs[0].legend(ncol=4, fontsize=8)
    axs[0].set_title(title, fontsize=10)
    axs[1].plot(t, np.asarray(run.traj.us["tau"]), color="C3", lw=0.8, label="knee torque")
    axs[1].plot(t, np.asarray(run.traj.us["tau_d"]), color="k", lw=0.5, alpha=0.5,
                label=r"$\tau_d$ (balance law)")
    axs[1].set_ylabel(r"$\tau$ (N m)")
    axs[1].legend(fontsize=7)
    axs[2].plot(t, np.asarray(run.traj.us["V"]), color="C2", lw=0.8)
    axs[2].axhline(48, color="k", ls=":", lw=0.8)
    axs[2].axhline(-48, color="k", ls=":", lw=0.8)
    axs[2].set_ylabel("V (volt)")
    axs[2].set_xlabel("time (s)")
    for a in axs:
        a.grid(alpha=0.3)
    return fig


def _hw_data(run):
    return {"t": np.asarray(run.traj.ts), "q": np.asarray(run.traj.ys.q),
            "dq": np.asarray(run.traj.ys.dq), "i": np.asarray(run.traj.ys.i),
            "tau": np.asarray(run.traj.us["tau"]), "tau_d": np.asarray(run.traj.us["tau_d"]),
            "V": np.asarray(run.traj.us["V"]), "u": np.asarray(run.traj.us["u"])}


# ----------------------------------------------------------------------------- figures


def _chain_cfg(chain, hw, nsub, bias_deg):
    return {"chain": {k: getattr(chain, k) for k in ("model_error", "quantise", "observer",
                                                     "motor")} | {"bias_deg": bias_deg},
            "servo_side": chain.servo_side, "period_s": float(hw.period), "n_substeps": nsub,
            "pole": P, "controller_model": "controller row of Table 3.1",
            "plant": "simulator row of Table 3.1 + rotor inertia 66^2 J_r on the knee"}


def fig_hw_setpoint(out, ctx, fig_id, q2_start, q2d, bias_deg):
    hw, chain, nsub, plant, model, runner, balance = ctx
    bias = np.radians(bias_deg)
    run = runner(_q0(plant, q2_start), jnp.asarray(q2d), jnp.asarray(bias))
    _check(run, fig_id)
    q1d = float(b2d.balanced_q1(model, q2d))
    q0 = np.asarray(_q0(plant, q2_start))
    m = curve_metrics(run.traj.ts, run.traj.ys.q, q0, q1d, q2d, run.stats.tau_max, run.stats)
    hwb = hw._replace(bias1=jnp.asarray(bias))
    q_star = np.asarray(hwm.static_balance(plant, hwb, chain, balance, model,
                                           commands.constant(q2d), [q1d, q2d]))
    m["static_balance_q1_error_deg"] = float(np.degrees(q_star[0] - q1d))
    m["static_balance_q2_error_deg"] = float(np.degrees(q_star[1] - q2d))
    what = {"fig3.7": "straightening", "fig3.8": "crouching", "fig3.10": "straightening",
            "fig3.11": "crouching"}[fig_id]
    title = (f"{what.capitalize()} with imperfections"
             + (f" and {bias_deg:g} deg encoder bias" if bias_deg else ""))
    notes = (
        f"From rest at the balanced q2 = {q2_start:.4g} rad to q2d = {q2d:.4g} rad. Imperfections: "
        "1 kHz sampled controller with zero-order hold, controller's model (Table 3.1), encoders "
        "(8192 counts/rev; 512 counts/rev behind the 66:1 gearbox), observer (3.34)-(3.35) with "
        "rho = 200, DC motor (Table 3.2) with 70 % gearbox, PI servo (15, 200) on the knee "
        "velocity, +-48 V supply"
        + (f", and a {bias_deg:g} deg bias on the passive joint's encoder" if bias_deg else "")
        + ". Steady-state errors are the mean over the last second minus the command (q1d from "
        "the controller's model). *Static balance*: at rest the passive joint carries no torque, "
        "so the true CoM is over the ground joint, X(q*) = 0 (3.3); with the velocity servo the "
        "knee rests where the forward dynamics of the estimated model, fed the balance law's "
        "torque at the (biased) readings, gives zero desired acceleration (otherwise the "
        "desired-velocity integrator moves on). Solving these two equations by Newton's method "
        "(jaxbal.hardware.static_balance) gives the static_balance_* errors, to compare with the "
        "simulated ss_error_* (the residual difference is the quantisation limit cycle). ")
    if fig_id == "fig3.8":
        notes += ("Without bias the controller's model has the same c4/c5 as the plant, so q1d "
                  "is right; the offset left comes from the wrong gravity torque c5 g cos(q1+q2) "
                  "of the estimated model (§3.6.2), and vanishes at the upright (fig3.7). ")
    write_result(out, fig_id, title, fig=_plot_hw(run, q1d, q2d, title), data=_hw_data(run),
                 metrics=m, chapter=CHAPTER, notes=notes,
                 thesis={"q1_ss_error_deg": "[withheld]" if bias_deg else "",
                         "voltage_saturated": "yes (wobble, Fig. 3.11)" if fig_id == "fig3.11"
                         else ""},
                 config=_chain_cfg(chain, hw, nsub, bias_deg) | {"q0": np.asarray(q0),
                                                                  "q2d": q2d, "t_final": T_SET})
    return m


def fig3_9(out, hw, chain, nsub, plant, model):
    seconds = 24.0
    runner = hardware_runner(plant, model, hw, chain, nsub, seconds, save_every=10,
                             command_fn=trajectory_q2d)
    run = runner(_q0(plant, 0.0), jnp.asarray(0.0), jnp.asarray(0.0))
    _check(run, "fig3.9")
    t = np.asarray(run.traj.ts)
    q = np.asarray(run.traj.ys.q)
    q2d_t = np.asarray(jax.vmap(trajectory_q2d)(jnp.asarray(t)))
    balance = bl.CONTROLLERS["momentum"](model)
    m = {}
    holds = {"hold_-0.5": (3.0, 4.0, -0.5), "hold_-1.0": (6.0, 7.0, -1.0),
             "hold_-0.5_after_ramp": (11.0, 12.0, -0.5), "hold_-0.5_end": (23.0, 24.0, -0.5)}
    for name, (a, b, q2c) in holds.items():
        sel = (t >= a) & (t < b)
        m[f"{name}_q2_offset_deg"] = float(np.degrees(np.mean(q[sel, 1]) - q2c))
        if q2c != 0.0:
            q_star = np.asarray(hwm.static_balance(
                plant, hw, chain, balance, model,
                commands.constant(q2c), [float(b2d.balanced_q1(model, q2c)), q2c]))
            m[f"{name}_static_balance_q2_offset_deg"] = float(np.degrees(q_star[1] - q2c))
    ramp = (t >= 7.5) & (t < 10.0)
    # lag behind the ramp: the mean error along it, less the static offset at the ramp's middle
    # command (-0.75 rad), over the ramp's slope (1/6 rad/s); positive when the output trails
    q_mid = np.asarray(hwm.static_balance(plant, hw, chain, balance, model,
                                          commands.constant(-0.75),
                                          [float(b2d.balanced_q1(model, -0.75)), -0.75]))
    m["ramp_q2_mean_error_deg"] = float(np.degrees(np.mean(q[ramp, 1] - q2d_t[ramp])))
    m["ramp_lag_s"] = float((np.mean(q2d_t[ramp] - q[ramp, 1]) + (q_mid[1] + 0.75))
                            / (0.5 / 3.0))
    sine = (t >= 14.0) & (t < 20.0)
    m["sine_rms_q2_error_rad"] = float(np.sqrt(np.mean((q[sine, 1] - q2d_t[sine]) ** 2)))
    m["peak_abs_tau_Nm"] = float(run.stats.tau_max)
    m["peak_requested_V"] = float(run.stats.v_cmd_max)
    m["voltage_saturated"] = bool(float(run.stats.v_cmd_max) > 48.0)
    title = "Trajectory following with imperfections (no bias)"
    notes = ("The command of fig3.4 (steps to -0.5 and -1 rad, a ramp back to -0.5, a sine of "
             "0.4 rad at 0.25 Hz) with every imperfection of §3.6.2 except the bias. The offsets "
             "at the holds come from the estimated model's gravity torque; *_static_balance_* "
             "gives the offset that the static balance predicts for each hold (see fig3.8). The "
             "ramp_lag_s is the mean error along the ramp, less the static offset at the ramp's "
             "middle command, over its slope (1/6 rad/s), positive when the output trails.")
    write_result(out, "fig3.9", title, fig=_plot_hw(run, 0, 0, title, q2d_t=q2d_t),
                 data=_hw_data(run) | {"q2d": q2d_t}, metrics=m, chapter=CHAPTER, notes=notes,
                 config=_chain_cfg(chain, hw, nsub, 0.0) | {"t_final": seconds})
    return m


def fig_compare(out, plant, fig_id, bias_deg, runners):
    bias = np.radians(bias_deg)
    q2_start = -np.pi / 2
    q0 = _q0(plant, q2_start)
    q1d = float(b2d.balanced_q1(plant, 0.0))
    fig, axs = plt.subplots(3, 1, figsize=(7, 7.5), sharex=True)
    metrics, data, table = {}, {}, {}
    hw0 = hwm.load_hardware()[0]._replace(bias1=jnp.asarray(bias))
    for name, (runner, ctrl) in runners.items():
        tr, tau = runner(q0, jnp.asarray(bias))
        if bool(tr.diverged):
            metrics[f"{name}_diverged_at_s"] = float(tr.t_diverged)
            table[name] = {"diverged_at_s": float(tr.t_diverged)}
            continue
        t, q, tau = np.asarray(tr.ts), np.asarray(tr.ys.q), np.asarray(tau)
        m = curve_metrics(t, q, np.asarray(q0), q1d, 0.0, np.max(np.abs(tau)))
        q_star = (np.asarray(hwm.static_balance(plant, hw0, hwm.Chain(bias=True), ctrl, plant,
                                                commands.constant(0.0), [q1d, 0.0]))
                  if bias_deg else np.array([q1d, 0.0]))
        m["static_balance_q1_error_deg"] = float(np.degrees(q_star[0] - q1d))
        m["static_balance_q2_error_deg"] = float(np.degrees(q_star[1]))
        table[name] = m
        for k in ("q1_settling_time_s", "q1_overshoot_pct", "q1_ss_error_deg",
                  "q2_settling_time_s", "q2_overshoot_pct", "q2_ss_error_deg",
                  "q1_settling_to_final_s", "peak_abs_tau_Nm", "static_balance_q1_error_deg",
                  "static_balance_q2_error_deg"):
            metrics[f"{name}_{k}"] = m[k]
        data[f"{name}_q"] = q
        data[f"{name}_tau"] = tau
        data["t"] = t
        axs[0].plot(t, q[:, 0], label=LABELS[name])
        axs[1].plot(t, q[:, 1])
        axs[2].plot(t, tau, lw=0.8)
    axs[0].axhline(q1d, color="k", ls="--", lw=0.6)
    axs[0].set_ylabel("$q_1$ (rad)")
    axs[0].legend(fontsize=7)
    axs[1].set_ylabel("$q_2$ (rad)")
    axs[2].set_ylabel(r"$\tau$ (N m)")
    axs[2].set_yscale("symlog", linthresh=1.0)
    axs[2].set_xlabel("time (s)")
    title = ("Four controllers straightening, perfect modelling" if not bias_deg else
             f"Four controllers straightening with a {bias_deg:g} deg encoder bias")
    axs[0].set_title(title, fontsize=10)
    for a in axs:
        a.grid(alpha=0.3)
    notes = (f"From rest at the balanced crouch (q2 = -pi/2) to the upright, continuous loop "
             f"(RK4, dt = {DT_CONT:g} s), ideal torque source, controllers on the exact model "
             "with the thesis's gains (momentum p = 7; LQR Q = I, R = 100 on the upright "
             "linearisation; Berkemeier-Fearing poles at -5; Grizzle p = 7)."
             + (f" The only imperfection is a {bias_deg:g} deg bias on the passive joint's "
                "reading. The offsets are predicted by the static balance: at rest X(q*) = 0 "
                "(the true CoM over the joint) and the torque the controller computes from the "
                "biased reading must equal the true gravity torque c5 g cos(q1* + q2*) (3.2); "
                "static_balance_* are the Newton solutions of these two equations."
                if bias_deg else "") + " Torque axis is symlog. Ideal torque source: there is "
             "no motor voltage to saturate here.")
    write_result(out, fig_id, title, fig=fig, data=data, metrics=metrics, chapter=CHAPTER,
                 notes=notes, config={"q0": np.asarray(q0), "bias_deg": bias_deg,
                                      "dt": DT_CONT, "t_final": T_SET})
    return table


def fig_bias_robust(out, hw, chain, nsub, plant, model, bias_deg=1.0, robust=None):
    """Momentum vs bias-robust controller in the fig3.10 / fig3.11 conditions (``robust``: the
    bias-robust law on ``model``; default :func:`jaxbal.control.bias_robust.rest_integral_controller`:
    the momentum law through the transient, the integral law from the first calm instant)."""
    from jaxbal.control import bias_robust as br

    bias = jnp.asarray(np.radians(bias_deg))
    default = robust is None
    if default:
        robust = br.rest_integral_controller(model, period=float(hw.period))
    runners = {"momentum": hardware_runner(plant, model, hw, chain, nsub, T_SET),
               "bias_robust": hardware_runner(plant, model, hw, chain, nsub, T_SET,
                                              balance=robust)}
    cases = {"straighten": (-np.pi / 2, 0.0), "crouch": (0.0, -np.pi / 2)}
    fig, axs = plt.subplots(3, 2, figsize=(11, 7.5), sharex=True)
    m, data = {}, {}
    for col, (case, (q2_start, q2d)) in enumerate(cases.items()):
        q0 = np.asarray(_q0(plant, q2_start))
        q1d = float(b2d.balanced_q1(model, q2d))
        per = {}
        for name, runner in runners.items():
            run = runner(jnp.asarray(q0), jnp.asarray(q2d), bias)
            _check(run, f"bias_robust {case} {name}")
            per[name] = curve_metrics(run.traj.ts, run.traj.ys.q, q0, q1d, q2d,
                                      run.stats.tau_max, run.stats)
            t, q = np.asarray(run.traj.ts), np.asarray(run.traj.ys.q)
            data[f"{case}_{name}_q"] = q
            data[f"{case}_{name}_V"] = np.asarray(run.traj.us["V"])
            data["t"] = t
            ls = "-" if name == "bias_robust" else "--"
            lab = ("bias-robust (momentum, then integral at rest)" if name == "bias_robust"
                   else "momentum (p=7)")
            axs[0, col].plot(t, np.degrees(q[:, 0] - q1d), ls, label=lab)
            axs[1, col].plot(t, np.degrees(q[:, 1] - q2d), ls, label=lab)
            axs[2, col].plot(t, data[f"{case}_{name}_V"], ls, lw=0.7, label=lab)
        r, mo = per["bias_robust"], per["momentum"]
        for j in ("q1", "q2"):
            m[f"{case}_{j}_ss_error_deg"] = r[f"{j}_ss_error_deg"]
            m[f"{case}_{j}_settling_time_s"] = r[f"{j}_settling_time_s"]
            m[f"{case}_{j}_limit_cycle_deg"] = r[f"{j}_limit_cycle_deg"]
            m[f"{case}_{j}_overshoot_pct"] = r[f"{j}_overshoot_pct"]
            m[f"momentum_{case}_{j}_ss_error_deg"] = mo[f"{j}_ss_error_deg"]
            m[f"momentum_{case}_{j}_settling_to_final_s"] = mo[f"{j}_settling_to_final_s"]
            m[f"{case}_{j}_settling_ratio_to_momentum"] = (
                r[f"{j}_settling_time_s"] / mo[f"{j}_settling_to_final_s"])
        for k in ("peak_abs_tau_Nm", "peak_abs_V", "peak_requested_V", "voltage_saturated",
                  "saturated_fraction_of_time"):
            m[f"{case}_{k}"] = r[k]
            m[f"momentum_{case}_{k}"] = mo[k]
        what = "Straightening" if case == "straighten" else "Crouching"
        axs[0, col].set_title(f"{what}, q2: {q2_start:.3g} -> {q2d:.3g} rad, {bias_deg:g} deg "
                              "bias", fontsize=9)
    for col in range(2):
        axs[0, col].set_ylabel("$q_1 - q_1^d$ (deg)")
        axs[1, col].set_ylabel("$q_2 - q_2^d$ (deg)")
        axs[2, col].set_ylabel("motor voltage (V)")
        axs[2, col].axhline(48, color="k", ls=":", lw=0.8)
        axs[2, col].axhline(-48, color="k", ls=":", lw=0.8)
        axs[2, col].set_xlabel("time (s)")
        for a in axs[:, col]:
            a.grid(alpha=0.3)
        axs[0, col].set_ylim(-30, 30)
        axs[1, col].set_ylim(-40, 40)
    axs[0, 0].legend(fontsize=8)
    fig.suptitle("Every imperfection of §3.6.2 and a 1 deg encoder bias: momentum vs "
                 "bias-robust controller (angle axes clipped at the start of the step)",
                 fontsize=10)
    notes = (
        "The fig3.10 (straightening) and fig3.11 (crouching) conditions: 1 kHz sampled "
        "controller, the controller's model (Table 3.1), encoders, observer (3.34)-(3.35), DC "
        f"motor and PI velocity servo, +-48 V, and a {bias_deg:g} deg bias on the passive "
        "joint's encoder. Both controllers run on the controller's model. The bias-robust law "
        "(jaxbal.control.bias_robust.RestIntegralController) is (3.12) at the reading "
        "calibrated at rest until the first calm sample after 0.6 s (observer rates below "
        "0.3 rad/s), then (3.12) with an integral of the knee error, linearised poles "
        "(s + 7)^4 (s + 3) and the command weighted so that the integral's pole is cancelled "
        "in the command's transfer function; it falls back to (3.12) if a rate then exceeds "
        "0.5 rad/s. Steady-state errors are the mean over "
        "the last second minus the command; settling times are the 2 % band of each joint's "
        "step around the command (bias-robust) and, for the momentum controller, around the "
        "value where it ends (momentum_*_settling_to_final_s: it never reaches the command); "
        "*_settling_ratio_to_momentum divides the two. *_limit_cycle_deg is the peak-to-peak "
        "motion over the last second (encoder quantisation). voltage_saturated: the servo "
        "asked for more than 48 V at some substep.")
    write_result(out, "bias_robust", "A balance controller that rejects a constant sensor bias",
                 fig=fig, data=data, metrics=m, chapter=CHAPTER, notes=notes,
                 config=_chain_cfg(chain, hw, nsub, bias_deg)
                 | {"t_final": T_SET}
                 | ({"law": "RestIntegralController", "t_on": robust.t_on,
                     "w_rest": robust.w_rest, "w_lim": robust.w_lim,
                     "integral_pole": robust.integral.integral_pole} if default else {}))
    return m


def tab3_7(out, t12, t13):
    rows = ["| controller | settling q1 (s) | overshoot q1 (%) | peak abs tau (N m) | "
            "q1 error, 1 deg bias (deg) | q2 error, 1 deg bias (deg) | static balance q1, q2 "
            "(deg) | settling to offset (s) |", "|---|---|---|---|---|---|---|---|"]
    metrics = {}
    for name in bl.CONTROLLERS:
        a, b = t12.get(name, {}), t13.get(name, {})
        if "q1_settling_time_s" not in a or "q1_ss_error_deg" not in b:
            rows.append(f"| {LABELS[name]} | diverged | | | | | | |")
            continue
        rows.append(
            f"| {LABELS[name]} | {a['q1_settling_time_s']:.2f} | {a['q1_overshoot_pct']:.1f} | "
            f"{a['peak_abs_tau_Nm']:.3g} | {b['q1_ss_error_deg']:.3f} | {b['q2_ss_error_deg']:.3f}"
            f" | {b['static_balance_q1_error_deg']:.3f}, {b['static_balance_q2_error_deg']:.3f} |"
            f" {b['q1_settling_to_final_s']:.2f} |")
        metrics[f"{name}_settling_s"] = a["q1_settling_time_s"]
        metrics[f"{name}_overshoot_pct"] = a["q1_overshoot_pct"]
        metrics[f"{name}_peak_tau_Nm"] = a["peak_abs_tau_Nm"]
        metrics[f"{name}_bias_q1_error_deg"] = b["q1_ss_error_deg"]
        metrics[f"{name}_bias_q2_error_deg"] = b["q2_ss_error_deg"]
    notes = ("Straightening from the crouch (fig3.12: perfect model; fig3.13: 1 deg bias only). "
             "Settling: 2 % band of the q1 step around pi/2.\n\n" + "\n".join(rows))
    write_result(out, "tab3.7", "Comparison of the four balance controllers", metrics=metrics,
                 chapter=CHAPTER, notes=notes,
                 thesis={"note": "thesis: Spong fastest but larger overshoot; Berkemeier-Fearing "
                                 "large overshoot and long settling; all four offset with bias "
                                 "(sizes withheld)"})


def robustness_demo(out, n_draws):
    from experiments._common import example
    from jaxbal import robustness

    cfg = robustness.load_sweep(example("sweep_robustness"))
    cfg = cfg._replace(n_draws=n_draws, chunk=min(cfg.chunk, n_draws))
    res = robustness.run_sweep(cfg, progress=False)
    robustness.write_sweep_result(out, res, cfg, fig_id="robustness", chapter=CHAPTER,
                                  extra_note=f"Reduced demo sweep ({n_draws} draws); the full "
                                  f"sweep is `jaxbal sweep configs/sweep_robustness.toml`.")


def block_diagram():
    """Fig. 3.6: the signal flow of the hardware chain (jaxbal.hardware), drawn with matplotlib."""
    from matplotlib.patches import FancyBboxPatch

    fig, ax = plt.subplots(figsize=(11, 4.6))
    ax.set_xlim(0, 11)
    ax.set_ylim(0, 4.6)
    ax.axis("off")
    ax.add_patch(FancyBboxPatch((0.15, 0.15), 4.3, 4.2, boxstyle="round,pad=0.02", fc="#eef5ff",
                                ec="#5577aa", lw=1, ls="--"))
    ax.add_patch(FancyBboxPatch((4.75, 0.15), 6.1, 4.2, boxstyle="round,pad=0.02", fc="#fff6ea",
                                ec="#aa7733", lw=1, ls="--"))
    ax.text(0.3, 4.15, "plant: continuous (ETDRK4 substeps)", fontsize=8, color="#335588")
    ax.text(4.9, 4.15, "sampled at 1 kHz, zero-order hold", fontsize=8, color="#885522")
    boxes = {
        "mech": (0.4, 2.9, 3.8, 0.85, "mechanism (3.1)-(3.2)\nsimulator's model + $66^2 J_r$ on "
                 "the knee"),
        "motor": (0.4, 1.65, 3.8, 0.85, "DC motor (3.36)-(3.37), Table 3.2\n"
                  r"$|V|\leq 48$ V, $\tau = 0.7\cdot 66\, K_t i$"),
        "servo": (0.4, 0.4, 3.8, 0.85, "PI velocity servo (15, 200)\n"
                  r"on the knee velocity $\dot q_2^d-\dot q_2$"),
        "enc": (5.0, 2.9, 2.6, 0.85, "encoders: bias on $q_1$,\n8192 / 512x66 counts/rev"),
        "obs": (8.0, 2.9, 2.6, 0.85, "observer (3.34)-(3.35)\n" r"$\rho = 200$, $T_s$ = 1 ms"),
        "law": (8.0, 1.65, 2.6, 0.85, "balance law (model:\ncontroller's row of Table 3.1)"),
        "fd": (5.0, 1.65, 2.6, 0.85, "forward dynamics of\nthe estimated model"),
        "int": (5.0, 0.4, 2.6, 0.85, r"integrator $v_d \leftarrow v_d + T_s\ddot q_2^d$"),
    }
    for x, y, w, h, txt in boxes.values():
        ax.add_patch(FancyBboxPatch((x, y), w, h, boxstyle="round,pad=0.03", fc="white", ec="k"))
        ax.text(x + w / 2, y + h / 2, txt, ha="center", va="center", fontsize=7.5)

    def arrow(p0, p1, label="", off=(0, 0.08)):
        ax.annotate("", xy=p1, xytext=p0, arrowprops=dict(arrowstyle="->", lw=1.1))
        if label:
            ax.text((p0[0] + p1[0]) / 2 + off[0], (p0[1] + p1[1]) / 2 + off[1], label,
                    ha="center", fontsize=7.5)

    arrow((4.2, 3.33), (5.0, 3.33), "$q_1, q_2$")
    arrow((7.6, 3.33), (8.0, 3.33), r"$\hat q$")
    arrow((9.3, 2.9), (9.3, 2.5), r"$\hat q, \hat{\dot q}$", off=(0.35, -0.05))
    arrow((8.0, 2.07), (7.6, 2.07), r"$\tau_d$")
    arrow((6.3, 1.65), (6.3, 1.25), r"$\ddot q_2^d$", off=(0.3, -0.05))
    arrow((5.0, 0.82), (4.2, 0.82), r"$v_d=\dot q_2^d$", off=(0, 0.2))
    arrow((2.3, 1.25), (2.3, 1.65), "V", off=(0.2, -0.05))
    arrow((2.3, 2.5), (2.3, 2.9), r"$\tau$", off=(0.2, -0.05))
    ax.plot([0.4, 0.27, 0.27], [3.1, 3.1, 0.6], color="k", lw=0.9)
    arrow((0.27, 0.6), (0.4, 0.6))
    ax.text(0.2, 1.9, r"$\dot q_2$ (exact)", rotation=90, fontsize=7, va="center", ha="center")
    ax.text(9.3, 1.2, "command $q_2^d(t)$", ha="center", fontsize=7.5)
    arrow((9.3, 1.35), (9.3, 1.65))
    ax.set_title("Fig. 3.6: signal flow of the balancer with hardware imperfections "
                 "(each block switchable in jaxbal/configs/hardware.toml [chain])", fontsize=9)
    return fig


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--out", default="out/ch3_hardware")
    ap.add_argument("--only", default=None, help=f"comma-separated ids from {IDS}")
    ap.add_argument("--robust-draws", type=int, default=ROBUST_DRAWS)
    ap.add_argument("--diagram", default=None,
                    help="only draw the block diagram to this PNG path (docs/hardware_chain.png)")
    args = ap.parse_args(argv)
    from experiments._common import check_out_arg

    check_out_arg(ap, args.out)
    if args.diagram:
        block_diagram().savefig(args.diagram, dpi=130, bbox_inches="tight")
        return 0
    ids = IDS if not args.only else args.only.split(",")
    bad = [i for i in ids if i not in IDS]
    if bad:
        ap.error(f"unknown id(s) {bad}; known: {IDS}")
    hw, chain, nsub, plant, model = _load()
    if not chain.model_error:  # [chain] model_error = false: the controller knows the plant
        model = plant
    chain = chain.replace(bias=True)   # bias value is a traced argument (0 for fig3.7-3.9)
    t_start = time.perf_counter()
    if "fig3.6" in ids:
        write_result(args.out, "fig3.6", "Block diagram of the system with imperfections",
                     fig=block_diagram(), chapter=CHAPTER,
                     notes="The chain of jaxbal.hardware (see docs/hardware.md).")
    setp = [i for i in ids if i in ("fig3.7", "fig3.8", "fig3.10", "fig3.11")]
    if setp:
        runner = hardware_runner(plant, model, hw, chain, nsub, T_SET)
        ctx = (hw, chain, nsub, plant, model, runner, bl.CONTROLLERS["momentum"](model))
        specs = {"fig3.7": (-np.pi / 2, 0.0, 0.0), "fig3.8": (0.0, -np.pi / 2, 0.0),
                 "fig3.10": (-np.pi / 2, 0.0, 1.0), "fig3.11": (0.0, -np.pi / 2, 1.0)}
        for fid in setp:
            fig_hw_setpoint(args.out, ctx, fid, *specs[fid])
            print(f"{fid}: {time.perf_counter() - t_start:.1f} s", flush=True)
    if "fig3.9" in ids:
        fig3_9(args.out, hw, chain.replace(bias=False), nsub, plant, model)
        print(f"fig3.9: {time.perf_counter() - t_start:.1f} s", flush=True)
    t12 = t13 = None
    if any(i in ids for i in ("fig3.12", "fig3.13", "tab3.7")):
        ctrls = {name: fac(plant) for name, fac in bl.CONTROLLERS.items()}
        runners = {name: (continuous_runner(plant, c, T_SET), c) for name, c in ctrls.items()}
        t12 = fig_compare(args.out, plant, "fig3.12", 0.0, runners)
        t13 = fig_compare(args.out, plant, "fig3.13", 1.0, runners)
        tab3_7(args.out, t12, t13)
        print(f"fig3.12/13, tab3.7: {time.perf_counter() - t_start:.1f} s", flush=True)
    if "bias_robust" in ids:
        fig_bias_robust(args.out, hw, chain, nsub, plant, model)
        print(f"bias_robust: {time.perf_counter() - t_start:.1f} s", flush=True)
    if "robustness" in ids:
        robustness_demo(args.out, args.robust_draws)
        print(f"robustness: {time.perf_counter() - t_start:.1f} s", flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
