"""Chapter 4: the one-actuator planar hopper.

Figures: fig4.2 — the tracking law (4.9) following ``L^d = rho cos(wt)``,
``X^d = A sin(wt)`` (``rho = pi/2``, ``w = pi``, ``A = rho w / (c g)``) with the foot standing on
the compliant ground (4.7)–(4.8); fig4.3–fig4.8 and ``hop.gif`` — a whole hop of 0.5 m
(launch, flight, landing, rebalancing); ``hop.json`` — the numbers of the hop with the thesis's
launch state, and of the hop with the launch state found by the gradient search
(:mod:`jaxbal.optimise.launch`), which the figures show; ``hop_sequence`` — three hops with
the thesis's launch state chained by :func:`jaxbal.multihop.simulate_hops`, each launched from
the capture band after the landing before it; ``hop_to_batch`` — hops planned to eight targets
in [1, 3] m (:func:`jaxbal.multihop.plan_batch`, one call) against the naive plan (equal table
hops, full rebalance between them; ``jaxbal hop-to --x-range 1 3 64`` is the 64-target run).
Run: ``python -m experiments.ch4_hopper --out DIR [--only IDS]``.
"""

from __future__ import annotations

import os
import sys
import time
from pathlib import Path

import jax
import jax.numpy as jnp
import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

import jaxbal  # noqa: E402,F401

if not __package__:  # run by path (python experiments/X.py): the repository root on the path
    sys.path.insert(0, os.path.dirname(os.path.dirname(os.path.abspath(__file__))))
from experiments._common import figure_args  # noqa: E402
from jaxbal.control import hopping as hc  # noqa: E402
from jaxbal.integrate import sampled_rollout  # noqa: E402
from jaxbal.io import write_result  # noqa: E402
from jaxbal.robots import hopper2d as hop  # noqa: E402

CHAPTER = "Chapter 4: planar hopper"
IDS = ["fig4.2", "hop", "hop_sequence", "hop_to_batch"]
RHO, OMEGA, POLE, T_FINAL = np.pi / 2, np.pi, 7.0, 6.0


def fig4_2(out):
    P = hop.load_params()
    sim = hop.simulation_settings()
    body = P.body
    n_sub = int(round(sim["period"] / sim["h"]))

    def ctrl(t, x, c, a):
        Xd, dXd, Ld = hc.sine_reference(body, t, RHO, OMEGA)
        g = hc.tracking_gains(body, x.q[3], POLE)
        tau = jnp.clip(hc.tracking_torque(body, g, x, Xd, dXd, Ld), -P.tau_max, P.tau_max)
        return tau, c

    x0 = hop.stance_state(P, jnp.array([jnp.pi / 2, 0.0]))
    run = jax.jit(lambda x0: sampled_rollout(lambda t, x, u, a: hop.dynamics(P, x, u), ctrl, x0,
                                             (), period=sim["period"], n_substeps=n_sub,
                                             n_periods=int(round(T_FINAL / sim["period"])),
                                             save_every=int(round(5e-3 / sim["period"]))))(x0)
    if bool(run.diverged):
        raise RuntimeError("fig4.2 simulation diverged")
    t = np.asarray(run.ts)
    X = np.asarray(hop.com_offset(body, run.ys.q)[:, 0])
    L = np.asarray(hop.momentum_about_foot(body, run.ys.q, run.ys.dq))
    Xd, _, Ld = (np.asarray(v) for v in hc.sine_reference(body, jnp.asarray(t), RHO, OMEGA))
    fy = np.asarray(jax.vmap(lambda x: hop.contact_forces(P, x)[1])(run.ys))
    late = t > 2.0
    A = float(np.max(np.abs(Xd)))
    lags = np.arange(-200, 201)
    e_ref, e_out = Xd[late] - Xd[late].mean(), X[late] - X[late].mean()
    xc = [np.dot(e_ref[200:-200], np.roll(e_out, -k)[200:-200]) for k in lags]
    m = {
        "amplitude_A_m": A,
        "X_amplitude_m": float(0.5 * (X[late].max() - X[late].min())),
        "max_abs_X_error_m": float(np.max(np.abs(X[late] - Xd[late]))),
        "rms_X_error_m": float(np.sqrt(np.mean((X[late] - Xd[late]) ** 2))),
        "X_lag_s": float(lags[int(np.argmax(xc))] * (t[1] - t[0])),
        "rms_L_error": float(np.sqrt(np.mean((L[late] - Ld[late]) ** 2))),
        "min_normal_force_N": float(fy[1:].min()),
        "peak_abs_tau_Nm": float(np.max(np.abs(np.asarray(run.us)))),
        "foot_slip_m": float(abs(np.asarray(run.ys.q[-1, 0]))),
    }
    fig, (a1, a2, a3) = plt.subplots(3, 1, figsize=(7.5, 7), sharex=True)
    a1.plot(t, X, label="$X$")
    a1.plot(t, Xd, "--", label="$X^d = A\\sin\\omega t$")
    a1.set_ylabel("X (m)")
    a1.legend()
    a1.set_title("Tracking a sine wave with (4.9), foot on the compliant ground")
    a2.plot(t, L, label="$L$")
    a2.plot(t, Ld, "--", label="$L^d = \\rho\\cos\\omega t$")
    a2.set_ylabel("L (N m s)")
    a2.legend()
    a3.plot(t, np.asarray(run.us), color="C3")
    a3.set_ylabel(r"$\tau$ (N m)")
    a3.set_xlabel("time (s)")
    for a in (a1, a2, a3):
        a.grid(alpha=0.3)
    notes = (f"rho = pi/2, omega = pi, A = rho omega/(c g) = {A:.4f} m; gains of (3.8) with poles "
             f"s(s + {POLE:g})^3 at the current knee angle; torque limit {P.tau_max:g} N m; "
             f"controller at {1e-3 / sim['period']:g} kHz, plant RK4 substeps of "
             f"{sim['h']:g} s. The robot follows the nearest feasible motion, with a phase lag "
             "(the thesis notes relatively large tracking errors for this test).")
    write_result(out, "fig4.2", "Trajectory-tracking controller following a sine wave", fig=fig,
                 data={"t": t, "q": np.asarray(run.ys.q), "dq": np.asarray(run.ys.dq),
                       "tau": np.asarray(run.us), "X": X, "X_d": Xd, "L": L, "L_d": Ld},
                 metrics=m, notes=notes, chapter=CHAPTER,
                 config={"rho": RHO, "omega": OMEGA, "pole": POLE, "t_final": T_FINAL, **sim})
    return m


def _np(tree):
    return jax.tree_util.tree_map(np.asarray, tree)


def hop_figures(out):
    from jaxbal.control import hopping as hcm
    from jaxbal.hopsim import THESIS_ETA, default_settings, hop_summary, simulate_hop
    from jaxbal.io import dumps, staged_dir
    from jaxbal.optimise.launch import make_hop_fn, search_launch

    P = hop.load_params()
    sim = hop.simulation_settings()
    body = P.body
    L_H, DUR = 0.5, 1.6
    kw = dict(h=sim["h"], period=sim["period"], save_every=1, save_controller=True,
              checkpoint=False, launch_duration=DUR)
    sim_fn = jax.jit(lambda eta: simulate_hop(P, default_settings(eta_d=eta, hop_length=L_H,
                                                                  pole_balance=5.0), **kw))
    # 1. the thesis's launch state
    run_thesis = sim_fn(jnp.asarray(THESIS_ETA))
    thesis = _np(hop_summary(P, run_thesis))
    # 2. the launch state found by the gradient search, starting from the thesis's one
    # the search at its own step (h = 1e-4 s, as the CLI and the race); the found state is
    # then re-simulated at the configured step for hop.json and the figures
    _, jac_fn = make_hop_fn(P, hop_length=L_H, launch_duration=DUR, h=1e-4,
                            period=sim["period"])
    t0 = time.perf_counter()
    res = search_launch(jac_fn, L_H, seed=0, starts=1, x0=THESIS_ETA, progress=False)
    search_s = time.perf_counter() - t0
    eta_show = res.eta if res.eta is not None else np.asarray(THESIS_ETA)
    run = sim_fn(jnp.asarray(eta_show))
    summ = _np(hop_summary(P, run))

    keys = ["eta_actual", "takeoff_time_s", "flight_duration_s", "hop_length_m",
            "final_foot_x_m", "total_slip_m", "max_abs_torque_nm", "rebalanced", "final_q",
            "landing_capture_error_m", "tep_min"]
    record = {k: thesis[k] for k in keys}
    record.update({"eta_desired": THESIS_ETA, "hop_length_target_m": L_H,
                   "landing_time_s": thesis["landing_time_s"],
                   "contact_lost_in_launch_s": thesis["contact_lost_in_launch_s"]})
    record["searched"] = {k: summ[k] for k in keys} | {
        "eta_desired": eta_show, "search_success": res.success,
        "hops_simulated": res.hops_simulated, "search_wall_time_s": search_s,
        "landing_time_s": summ["landing_time_s"],
        "contact_lost_in_launch_s": summ["contact_lost_in_launch_s"]}
    # step-size study of the thesis's hop at the configured step h, h/2 and h/4
    study = []
    for div in (1, 2, 4):
        h_i = sim["h"] / div
        f_i = jax.jit(lambda eta, h_i=h_i: hop_summary(P, simulate_hop(
            P, default_settings(eta_d=eta, hop_length=L_H, pole_balance=5.0), h=h_i,
            period=sim["period"], save_every=100, checkpoint=False, launch_duration=DUR)))
        s_i = _np(f_i(jnp.asarray(THESIS_ETA)))
        study.append({"h_s": h_i, **{k: s_i[k] for k in (
            "hop_length_m", "landing_capture_error_m", "final_foot_x_m", "flight_duration_s",
            "rebalanced")}})
    record["step_study"] = study
    text = dumps(record, indent=2)  # strict JSON, built before anything is written
    with staged_dir(out) as stage:  # hop.json appears complete or not at all
        (stage / "hop.json").write_text(text)

    tr = run.traj
    t = np.asarray(tr.ts)
    q, dq = np.asarray(tr.ys.q), np.asarray(tr.ys.dq)
    tau = np.asarray(tr.us)
    c = run.traj.c_final
    t_sw, t_lo, t_ld = float(c.t_switch), float(c.t_liftoff), float(c.t_land)
    fx, fy, _ = (np.asarray(v) for v in jax.vmap(lambda x: hop.contact_forces(P, x))(tr.ys))
    X = np.asarray(hop.com_offset(body, tr.ys.q)[:, 0])
    G = np.asarray(hop.com(body, tr.ys.q))
    vG = np.asarray(hop.com_velocity(body, tr.ys.q, tr.ys.dq))
    ref = run.ref
    launch = t <= t_sw
    Xd = np.asarray(jax.vmap(lambda tt: hcm.reference_at(body, ref, tt)[2])(jnp.asarray(t)))
    data = {"t": t, "q": q, "dq": dq, "tau": tau, "f_x": fx, "f_y": fy, "X": X, "X_d": Xd,
            "com": G, "com_velocity": vG, "phase": np.asarray(tr.cs.phase)}
    common = {"eta_desired": eta_show, "hop_length_target_m": L_H, "launch_duration_s": DUR,
              **sim}
    note_eta = (f"Launch state {np.round(eta_show, 4).tolist()} found by the gradient search "
                f"({res.hops_simulated} simulated hops from the thesis's "
                f"{list(THESIS_ETA)}); with the thesis's launch state itself the hop is "
                f"{thesis['hop_length_m']:.4f} m and rebalanced = {bool(thesis['rebalanced'])} "
                "(hop.json).")

    def save(fid, title, fig, metrics, notes=""):
        write_result(out, fid, title, fig=fig, data=data, metrics=metrics, config=common,
                     notes=(notes + " " + note_eta).strip(), chapter=CHAPTER)

    # fig4.3 X tracking in the launch
    fig, ax = plt.subplots(figsize=(7, 3.5))
    ax.plot(t[launch], X[launch], label="$X$")
    ax.plot(t[launch], Xd[launch], "--", label="$X^d$ (time-reversed reference)")
    ax.set_xlabel("time (s)")
    ax.set_ylabel("X (m)")
    ax.legend()
    ax.grid(alpha=0.3)
    ax.set_title("CoM offset from the foot during the launch")
    tep_min = float(summ["tep_min"]) if "tep_min" in summ else float("nan")
    save("fig4.3", "Horizontal CoM offset during the launch", fig,
         {"max_abs_X_error_m": float(np.max(np.abs(X[launch] - Xd[launch]))),
          "eta_actual": summ["eta_actual"], "tep_min": tep_min})
    # fig4.4 normal force and friction ratio
    fig, (a1, a2) = plt.subplots(2, 1, figsize=(7, 5), sharex=True)
    a1.plot(t[launch], fy[launch])
    a1.set_ylabel("$f_y$ (N)")
    ratio = np.where(fy > 1e-6, fx / np.maximum(fy, 1e-6), np.nan)
    a2.plot(t[launch], ratio[launch])
    for s_ in (-1, 1):
        a2.axhline(s_ * float(P.contact.mu), color="k", ls="--", lw=0.8)
    a2.set_ylabel("$f_x / f_y$")
    a2.set_xlabel("time (s)")
    a1.set_title("Ground reaction during the launch (friction cone +-0.4)")
    for a in (a1, a2):
        a.grid(alpha=0.3)
    on_cone = np.abs(ratio[launch]) >= float(P.contact.mu) - 1e-9
    save("fig4.4", "Normal force and friction ratio during the launch", fig,
         {"contact_lost_s": float(np.sum(fy[launch] <= 0) * sim["period"]),
          "slipping_s": float(np.nansum(on_cone) * sim["period"]),
          "max_abs_ratio": float(np.nanmax(np.abs(ratio[launch])))})
    # fig4.5 foot x in flight
    fl = (t >= t_sw) & (t <= t_ld + 0.05)
    xd = np.asarray(jax.vmap(lambda tt: hcm.sigmoid_path(tt - c.t_switch, L_H, c.T_H)[0])(
        jnp.asarray(t[fl]))) + float(c.x_switch)
    fig, ax = plt.subplots(figsize=(7, 3.5))
    ax.plot(t[fl], q[fl, 0], label="foot x")
    ax.plot(t[fl], xd, "--", label="reference (4.11)")
    ax.axvline(t_lo, color="grey", lw=0.8)
    ax.axvline(t_ld, color="grey", lw=0.8)
    ax.set_xlabel("time (s)")
    ax.set_ylabel("x (m)")
    ax.legend()
    ax.grid(alpha=0.3)
    ax.set_title("Foot position in flight (lift-off and touch-down marked)")
    save("fig4.5", "Horizontal foot position during the flight", fig,
         {"hop_length_m": summ["hop_length_m"], "flight_duration_s": summ["flight_duration_s"],
          "predicted_flight_duration_s": summ["predicted_flight_duration_s"]})
    # fig4.6 foot state around landing
    w = (t >= t_sw) & (t <= t_ld + 0.2)
    fig, ax = plt.subplots(2, 2, figsize=(8, 5), sharex=True)
    for a, y_, lab in ((ax[0, 0], q[w, 0], "x (m)"), (ax[0, 1], q[w, 1], "y (m)"),
                       (ax[1, 0], dq[w, 0], "dx/dt (m/s)"), (ax[1, 1], dq[w, 1], "dy/dt (m/s)")):
        a.plot(t[w], y_)
        a.axvline(t_ld, color="grey", lw=0.8)
        a.set_ylabel(lab)
        a.grid(alpha=0.3)
    ax[1, 0].set_xlabel("time (s)")
    ax[1, 1].set_xlabel("time (s)")
    fig.suptitle("Foot position and velocity: flight and the first 0.2 s of rebalancing")
    i_ld = int(np.argmin(np.abs(t - t_ld)))
    save("fig4.6", "Foot position and velocity around landing", fig,
         {"landing_time_s": t_ld, "foot_dx_at_landing_m_s": float(dq[i_ld - 1, 0]),
          "foot_dy_at_landing_m_s": float(dq[i_ld - 1, 1])})
    # fig4.7 CoM path
    fig, ax = plt.subplots(figsize=(7, 3.5))
    ax.plot(G[:, 0], G[:, 1])
    ax.set_xlabel("$X_G$ (m)")
    ax.set_ylabel("$Y_G$ (m)")
    ax.set_aspect("equal")
    ax.grid(alpha=0.3)
    ax.set_title("Path of the CoM over the whole hop")
    save("fig4.7", "Footprint of the CoM during a complete hop", fig,
         {"min_YG_m": float(G[:, 1].min()), "final_XG_m": float(G[-1, 0]),
          "final_foot_x_m": summ["final_foot_x_m"]})
    # fig4.8 CoM velocity and torque
    fig, (a1, a2, a3) = plt.subplots(3, 1, figsize=(7, 6), sharex=True)
    a1.plot(t, vG[:, 0])
    a1.set_ylabel("$V_x$ (m/s)")
    a2.plot(t, vG[:, 1])
    a2.set_ylabel("$V_y$ (m/s)")
    a3.plot(t, tau, color="C3")
    a3.set_ylabel(r"$\tau$ (N m)")
    a3.set_xlabel("time (s)")
    for a in (a1, a2, a3):
        for tt in (t_lo, t_ld):
            a.axvline(tt, color="grey", lw=0.8)
        a.grid(alpha=0.3)
    a1.set_title("CoM velocity and knee torque over the whole hop")
    steps = {f"step_study_{k}_h{d}": study[i][k] for i, d in enumerate(("", "_over_2", "_over_4"))
             for k in ("hop_length_m", "landing_capture_error_m", "rebalanced")}
    save("fig4.8", "Velocity of the CoM and control torque during a complete hop", fig,
         {"max_abs_torque_nm": summ["max_abs_torque_nm"], "rebalanced": summ["rebalanced"],
          "final_q": summ["final_q"], **steps},
         notes=(f"Torque limit {P.tau_max:g} N m. Step-size study (thesis launch state): hop "
                "length, landing capture error and rebalanced at h = "
                f"{sim['h']:g} s, h/2 and h/4 (step_study_*; hop.json 'step_study'): hop length "
                f"{study[0]['hop_length_m']:.6f} / {study[1]['hop_length_m']:.6f} / "
                f"{study[2]['hop_length_m']:.6f} m."))
    _animate(out, body, t, q, fy, fx)
    _thesis_eta_sweep(out, P, sim, THESIS_ETA, DUR, save)
    _launch_duration_sweep(P, sim, THESIS_ETA, L_H, DUR, save)
    _launch_pole_sweep(P, sim, THESIS_ETA, L_H, DUR, save)
    return record


def _outcomes(rows):
    """(hop length, capture error, rebalanced, TEP, contact lost) arrays of hop summaries."""
    keys = ("hop_length_m", "landing_capture_error_m", "rebalanced", "tep_min",
            "contact_lost_in_launch_s")
    out = [np.array([r[k] for r in rows], dtype=float) for k in keys]
    out[2] = out[2].astype(bool)
    return tuple(out)


def _outcome_axes(x, hop_m, xi, ok, lh, mark, title):
    """Three stacked panels; the top two show hop length (filled: rebalances) and xi vs x; all
    three gridded, with a grey line at ``mark`` (the value in use)."""
    fig, axes = plt.subplots(3, 1, figsize=(7, 7), sharex=True)
    a1, a2, _ = axes
    for a in axes:
        a.grid(alpha=0.3)
        a.axvline(mark, color="grey", lw=0.8)
    a1.set_title(title, fontsize=10)
    a1.plot(x, hop_m, "-", color="C0", lw=0.8)
    a1.scatter(x[ok], hop_m[ok], color="C0", label="rebalances")
    a1.scatter(x[~ok], hop_m[~ok], facecolors="none", edgecolors="C0", label="falls")
    a1.axhline(lh, color="k", ls="--", lw=0.8)
    a1.set_ylabel("hop length (m)")
    a1.legend(fontsize=8)
    a2.plot(x, xi, "o-", ms=4)
    a2.axhspan(-0.06, 0.04, color="g", alpha=0.12, label="rebalancing band (measured)")
    a2.set_ylabel("capture error $\\xi$ (m)")
    a2.legend(fontsize=8)
    return fig, axes


def _launch_duration_sweep(P, sim, eta, lh, dur, save):
    """The thesis's launch state against the launch duration (how much of the time-reversed
    balancing run is kept as the launch reference; §4.2.2 cuts off its near-upright start
    without saying how much)."""
    from jaxbal.hopsim import default_settings, hop_summary, simulate_hop

    durations = (1.0, 1.2, 1.4, 1.6, 1.8, 2.0, 2.4)
    rows = []
    for d in durations:
        def one(e, d=d):
            s = default_settings(eta_d=e, hop_length=lh, pole_balance=5.0)
            run = simulate_hop(P, s, h=sim["h"], period=sim["period"], save_every=50,
                               checkpoint=False, launch_duration=d)
            ts, y = run.traj.ts, run.traj.ys.q[:, 1]
            t_off = jnp.min(jnp.where((y > 0) & (ts < d), ts, jnp.inf))
            return hop_summary(P, run), t_off

        summ, t_off = jax.jit(one)(jnp.asarray(eta))
        rows.append((_np(summ), float(t_off)))
    hop_m, xi, ok, tep, lost = _outcomes([r[0] for r in rows])
    t_off = np.array([r[1] for r in rows])
    D = np.array(durations)
    fig, (a1, a2, a3) = _outcome_axes(
        D, hop_m, xi, ok, lh, dur,
        f"Thesis launch state {list(eta)}, $L_H$ = {lh} m: effect of the launch duration")
    a3.plot(D, t_off, "o-", ms=4, label="our launch: contact first lost")
    a3.axhline(1.1, color="k", ls="--", lw=0.8, label="thesis (§4.2.2): about 1.1 s")
    a3.set_ylabel("time (s)")
    a3.set_xlabel("launch duration (s of the time-reversed run kept)")
    a3.legend(fontsize=8)
    save("launch_duration", "Thesis launch state: hop and rebalancing vs launch duration", fig,
         {"launch_durations_s": D, "hop_length_m": hop_m, "capture_error_m": xi,
          "rebalanced": ok, "tep_min": tep, "contact_lost_in_launch_s": lost,
          "contact_first_lost_at_s": t_off, "used_duration_s": dur},
         notes=f"The hop of hop.json uses {dur:g} s (grey line): with it the launch loses "
               "contact at the time the thesis describes (about 1.1 s); longer launches lose it "
               "later. Hollow markers: the robot falls after landing.")


def _launch_pole_sweep(P, sim, eta, lh, dur, save):
    """The thesis's launch state against the pole of the launch tracking law (4.9) (the thesis
    gives no gains for chapter 4; the default, 20, was chosen over 128 launch states of the
    thesis's range, docs/hopper.md)."""
    from jaxbal.hopsim import default_settings, hop_summary, simulate_hop

    poles = np.array([7.0, 10.0, 12.0, 14.0, 16.0, 18.0, 20.0, 24.0, 28.0])
    p_default = float(default_settings().pole_track)

    def one(e, p):
        s = default_settings(eta_d=e, hop_length=lh, pole_balance=5.0, pole_track=p)
        return hop_summary(P, simulate_hop(P, s, h=sim["h"], period=sim["period"],
                                           save_every=50, checkpoint=False,
                                           launch_duration=dur))

    f = jax.jit(one)
    rows = [_np(f(jnp.asarray(eta), p)) for p in poles]
    hop_m, xi, ok, tep, lost = _outcomes(rows)
    fig, (a1, a2, a3) = _outcome_axes(
        poles, hop_m, xi, ok, lh, p_default,
        f"Thesis launch state {list(eta)}, $L_H$ = {lh} m: launch tracking pole")
    a3.plot(poles, tep, "o-", ms=4, label="launch error TEP (min over the launch)")
    a3.plot(poles, lost, "s-", ms=4, label="contact lost in the crouch (s)")
    a3.set_xlabel("pole p of the launch tracking gains s (s + p)$^3$")
    a3.legend(fontsize=8)
    save("launch_pole", "Thesis launch state: hop and rebalancing vs launch tracking pole", fig,
         {"poles": poles, "hop_length_m": hop_m, "capture_error_m": xi, "rebalanced": ok,
          "tep_min": tep, "contact_lost_in_launch_s": lost, "default_pole": p_default},
         notes=f"The default pole {p_default:g} (grey line) was chosen by the median TEP and the "
               "rebalancing fraction over 128 launch states of the thesis's range, not at this "
               "state (docs/hopper.md). Hollow markers: the robot falls after landing.")


def _thesis_eta_sweep(out, P, sim, eta, dur, save):
    """fig4.9: the thesis's launch state, hop vs commanded L_H, with our launch and ideal."""
    from jaxbal.hopsim import default_settings, hop_summary, simulate_hop

    L = np.round(np.arange(0.36, 0.601, 0.02), 4)

    def make(ideal):
        def one(lh):
            s = default_settings(eta_d=jnp.asarray(eta), hop_length=lh, pole_balance=5.0)
            run = simulate_hop(P, s, h=sim["h"], period=sim["period"], save_every=50,
                               checkpoint=False, launch_duration=dur, from_launch_state=ideal)
            return hop_summary(P, run)

        return _np(jax.jit(jax.vmap(one))(jnp.asarray(L)))

    ours, ideal = make(False), make(True)
    fig, (a1, a2) = plt.subplots(2, 1, figsize=(7, 5.5), sharex=True)
    for r, lab, mk in ((ours, "launch tracked from rest (ours)", "o"),
                       (ideal, "exact take-off at $\\eta^d$", "s")):
        ok = r["rebalanced"].astype(bool)
        line = a1.plot(L, r["hop_length_m"], "-", lw=0.8)[0]
        a1.scatter(L[ok], r["hop_length_m"][ok], marker=mk, color=line.get_color(), label=lab)
        a1.scatter(L[~ok], r["hop_length_m"][~ok], marker=mk, facecolors="none",
                   edgecolors=line.get_color())
        a2.plot(L, r["landing_capture_error_m"], mk + "-", color=line.get_color(), ms=4)
    a1.axhline(0.5, color="k", ls="--", lw=0.8)
    a1.set_ylabel("hop length (m)")
    a1.legend(fontsize=8, title="filled: rebalances", title_fontsize=8)
    a2.axhspan(-0.06, 0.04, color="g", alpha=0.12, label="rebalancing band (measured)")
    a2.set_ylabel("capture error at touch-down $\\xi$ (m)")
    a2.set_xlabel("commanded hop length $L_H$ of (4.11) (m)")
    a2.legend(fontsize=8)
    for a in (a1, a2):
        a.grid(alpha=0.3)
    a1.set_title(f"Thesis launch state {list(eta)}: which commanded hops rebalance")

    def band(r):
        ok = r["rebalanced"].astype(bool)
        return [float(r["hop_length_m"][ok].min()), float(r["hop_length_m"][ok].max())] \
            if ok.any() else None

    save("fig4.9", "Thesis launch state: rebalancing hops vs commanded hop length", fig,
         {"commanded_hop_lengths_m": L, "rebalancing_hops_ours_m": band(ours),
          "rebalancing_hops_exact_takeoff_m": band(ideal),
          "capture_error_ours_m": ours["landing_capture_error_m"],
          "capture_error_exact_takeoff_m": ideal["landing_capture_error_m"],
          "tep_ours": float(ours["tep_min"][0])},
         notes="Ours: launch from rest tracking the time-reversed reference (TEP as given), "
               "then flight and landing. Exact take-off: the hop started at eta^d itself, "
               "which isolates the launch-tracking error. Hollow markers: the robot falls "
               "after landing.")


def _animate(out, body, t, q, fy, fx, fps=25):
    from matplotlib.animation import FuncAnimation, PillowWriter

    idx = np.arange(0, len(t), int(round(1.0 / (fps * (t[1] - t[0])))))
    fig, ax = plt.subplots(figsize=(6, 3.2))
    ax.set_xlim(-0.6, 1.4)
    ax.set_ylim(-0.05, 1.3)
    ax.set_aspect("equal")
    ax.axhline(0, color="k", lw=1)
    (leg,) = ax.plot([], [], "o-", lw=3, color="C0")
    arrow = ax.quiver([0], [0], [0], [0], angles="xy", scale_units="xy", scale=2000,
                      color="C3")
    txt = ax.text(0.02, 0.92, "", transform=ax.transAxes)

    def draw(k):
        i = idx[k]
        x, y, q1, q2 = q[i]
        knee = (x + body.l1 * np.cos(q1), y + body.l1 * np.sin(q1))
        head = (knee[0] + body.l2 * np.cos(q1 + q2), knee[1] + body.l2 * np.sin(q1 + q2))
        leg.set_data([x, knee[0], head[0]], [y, knee[1], head[1]])
        arrow.set_offsets([[x, max(y, 0.0)]])
        arrow.set_UVC([fx[i]], [fy[i]])
        txt.set_text(f"t = {t[i]:.2f} s")
        return leg, arrow, txt

    anim = FuncAnimation(fig, draw, frames=len(idx), blit=True)
    anim.save(Path(out) / "hop.gif", writer=PillowWriter(fps=fps))
    plt.close(fig)


def hop_sequence(out, n_hops=3):
    """Three thesis hops in a row (jaxbal.multihop): foot and CoM path, joint angles."""
    from jaxbal import hopsim
    from jaxbal import multihop as mh

    P = hop.load_params()
    s = hopsim.default_settings()
    band = mh.CaptureBand()
    r = jax.jit(lambda q: mh.simulate_hops(P, q, band=band))(mh.stack_settings([s] * n_hops))
    if not bool(np.all(np.asarray(r.launched))):
        print(f"  hop_sequence: only {int(np.sum(np.asarray(r.launched)))} of {n_hops} hops "
              "launched (the robot did not enter the capture band)", file=sys.stderr)
    t_hop = np.asarray(r.t_hop)
    offset = np.concatenate([[0.0], np.cumsum(t_hop)[:-1]])
    t, q = r.samples()
    com = np.asarray(hop.com(P.body, jnp.asarray(q)))
    fig, axs = plt.subplots(2, 1, figsize=(9, 6), sharex=True)
    axs[0].plot(t, q[:, 0], label="foot x")
    axs[0].plot(t, com[:, 0], label="CoM x")
    axs[0].plot(t, com[:, 1], label="CoM height")
    axs[1].plot(t, np.degrees(q[:, 2] - np.pi / 2), label="q1 - 90 deg")
    axs[1].plot(t, np.degrees(q[:, 3]), label="q2")
    for a in axs:
        for t0 in offset[1:]:
            a.axvline(t0, color="k", ls=":", lw=0.8)
        a.grid(alpha=0.3)
        a.legend(fontsize=8)
    axs[0].set_ylabel("m")
    axs[1].set_ylabel("deg")
    axs[1].set_xlabel("time (s); dotted: next launch (capture band entered)")
    axs[0].set_title(f"{n_hops} hops with the thesis's launch state, each launched from the "
                     "capture band", fontsize=10)
    summ = {k: np.asarray(v) for k, v in r.summary.items()}
    m = {"n_hops": n_hops, "hop_lengths_m": summ["hop_length_m"].tolist(),
         "hop_times_s": t_hop.tolist(), "total_time_s": float(r.total_time_s),
         "final_x_m": float(r.final.q[0]), "all_captured": bool(np.all(np.asarray(r.captured))),
         "rebalanced": bool(summ["rebalanced"][-1]),
         "max_hop_length_spread_mm": float(np.ptp(summ["hop_length_m"]) * 1e3)}
    notes = ("jaxbal.multihop.simulate_hops: each hop is jaxbal.hopsim.simulate_hop (config "
             "step, launch 1.6 s, 3 s after it) from the state at which the robot entered the "
             f"capture band after the landing before it (|q1 - pi/2|, |q2| <= {band.angle} rad, "
             f"joint rates <= {band.rate} rad/s, foot rates <= {band.foot_rate} m/s, at least "
             f"{band.settle} s after the touch-down). A hop's time runs from its start to that "
             "entry; the last hop's run is shown whole.")
    write_result(out, "hop_sequence", "Hops in a row, each from the capture band", fig=fig,
                 data={"t": t, "q": q, "com": com}, metrics=m, chapter=CHAPTER, notes=notes,
                 config={"eta_d": list(hopsim.THESIS_ETA), "hop_length": 0.5,
                         "band": band._asdict(), "t_after": 3.0})
    return m


def hop_to_batch(out, n_targets=8, lo=1.0, hi=3.0):
    """Hops to ``n_targets`` targets in [lo, hi] m, planned in one call, against the naive plan."""
    from jaxbal import multihop as mh

    P = hop.load_params()
    xs = np.linspace(lo, hi, n_targets)
    t0 = time.perf_counter()
    plans = mh.plan_batch(P, xs)
    t_plan = time.perf_counter() - t0
    naive = mh.naive_plan(P, xs)
    s = mh.compare_plans(plans, naive)
    fig = mh.batch_figure(plans, naive, s)
    for p in plans:
        if not p.met:
            print(f"  hop_to_batch: {p.target_m:g} m not reached: {p.message}", file=sys.stderr)
    m = {k: v for k, v in s.items() if k not in ("not_reached",)}
    m.update({"not_reached": s["not_reached"], "planner_wall_time_s": t_plan,
              "final_errors_mm": [p.error_m * 1e3 for p in plans],
              "total_times_s": [p.total_time_s for p in plans],
              "hops_per_target": [len(p.rows) for p in plans],
              "launch_duration_s": [p.launch_duration_s for p in plans],
              "naive_errors_mm": [q.error_m * 1e3 for q in naive],
              "naive_total_times_s": [q.total_time_s for q in naive]})
    band = mh.CaptureBand()
    notes = (f"jaxbal.multihop.plan_batch: for each target the fewest hops from the launch-state "
             "rows that chain, within 5 cm, then every hop's launch state and commanded length "
             "refined together by Gauss-Newton through the whole sequence (tolerance 1 mm), "
             f"each landing's capture error steered into {mh.QUICK_XI} m (the landings that "
             "settle soonest); launches of 1.0 s (LAUNCH_TABLE_1S), then 1.6 s for the targets "
             "not reached; "
             f"each later launch from the capture band ({band.angle} rad, {band.rate} rad/s, "
             f"{band.foot_rate} m/s, {band.settle} s after touch-down), the time counted until "
             "the robot is at rest after the last hop (REST_BAND: 1 mrad, 3 mrad/s, 1 mm/s). "
             "The naive plan: the fewest equal hops of at most 0.7 m, each the table row nearest "
             "X/N, not refined, waiting for rest between hops. Time ratio: paired, on the "
             "targets where both end at rest (median and its distribution-free 95 % interval).")
    write_result(out, "hop_to_batch", "Hops to a batch of targets: planned against naive",
                 fig=fig, data={"targets": xs}, metrics=m, chapter=CHAPTER, notes=notes,
                 config={"targets_m": xs.tolist(), "tol_m": 1e-3, "band": band._asdict(),
                         "rest_band": mh.REST_BAND._asdict(), "t_after": mh.T_AFTER,
                         "launch_durations_s": list(mh.PLAN_LAUNCHES),
                         "time_band_m": list(mh.QUICK_XI)})
    return m


def main(argv=None) -> int:
    args, ids = figure_args(__doc__, IDS, argv)
    for fid in ids:
        t0 = time.perf_counter()
        if fid == "fig4.2":
            fig4_2(args.out)
        elif fid == "hop":
            hop_figures(args.out)
        elif fid == "hop_sequence":
            hop_sequence(args.out)
        elif fid == "hop_to_batch":
            hop_to_batch(args.out)
        print(f"  {fid}: {time.perf_counter() - t0:.1f} s", flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
