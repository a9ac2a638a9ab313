"""Chapter 3.8: curved-foot balancers (wheel-foot and cam-foot) under the controller (3.42).

Figures: fig3.15/fig3.16 wheel-foot (R = 5 cm) straightening and crouching, fig3.17 a clothoid,
fig3.18 the cam-foot shape used here, fig3.19 its radius of curvature at the contact against q1,
fig3.20-fig3.23 cam-foot straightening and crouching (joint angles and ds/dt), ch3.8_compare
(point-, wheel- and cam-foot straightening on one plot) and ch3.8_radius_sweep (a vmapped sweep
of the wheel radius 0-20 cm: settling time and region of attraction).
Run: ``python -m experiments.ch3_curved_foot --out DIR [--only IDS]``.

All runs: Table 3.1 simulator model, all four closed-loop poles at -7, perfect modelling, RK4.
The point foot is the curved-foot model with a point foot, which equals the plain 2D balancer and
its controller (3.12) exactly (tests/test_curved_foot_model.py, tests/test_analysis_charpoly.py).
"""

from __future__ import annotations

import functools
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
from jaxbal import analysis  # noqa: E402
from jaxbal.config import Field, read_toml, validate_table  # noqa: E402
from jaxbal.control import curved_foot as cfc  # noqa: E402
from jaxbal.io import write_result  # noqa: E402
from jaxbal.metrics import step_metrics  # noqa: E402
from jaxbal.robots import curved_foot as cf  # noqa: E402
from jaxbal.robots.balancer2d import coefficients as b2d_coefficients  # noqa: E402

CHAPTER = "Chapter 3.8: curved-foot balancers"
IDS = ["fig3.15", "fig3.16", "fig3.17", "fig3.18", "fig3.19", "fig3.20", "fig3.21", "fig3.22",
       "fig3.23", "ch3.8_compare", "ch3.8_radius_sweep"]
PI2 = np.pi / 2
T_FINAL = 4.0
# RK4 steps. Smooth feet: halving 1 ms changes q by < 1e-9 rad. The cam foot's vector field
# steps where the radius of curvature does; 0.5 ms keeps q within ~1e-3 rad of a 0.25 ms run.
DT = {"point": 1e-3, "wheel": 1e-3, "cam": 5e-4}
SAVE_DT = 5e-3
MOMENTA = {"moving": "L_c of (3.49) as written (velocities relative to the moving contact)",
           "fixed": "L_c about the fixed ground point under the contact"}


def _config():
    cfg = read_toml("curved_foot")
    ctl = validate_table(cfg.get("control"), {"pole": Field("positive", "closed-loop pole")},
                         "jaxbal/configs/curved_foot.toml [control]")
    return (cf.load_params("curved_foot", "point"), cf.load_params("curved_foot", "wheelfoot"),
            cf.load_params("curved_foot", "camfoot"), ctl["pole"])


@functools.lru_cache(maxsize=None)
def _sim_fn(kind: str, momentum: str):
    dt = DT[kind]
    return jax.jit(lambda p, x0, g: cfc.simulate(p, x0, g, t_final=T_FINAL, dt=dt,
                                                 save_every=int(round(SAVE_DT / dt)),
                                                 momentum=momentum))


@functools.lru_cache(maxsize=None)
def _gains_fn(momentum: str):
    return jax.jit(functools.partial(cfc.pole_placement, momentum=momentum))


def _run(kind, p, q2_from, q2_to, pole, momentum="moving"):
    """Set-point run from the balance at ``q2_from`` to ``q2_to`` (concrete checks first)."""
    cf.check_balance(p, q2_from)
    cf.check_balance(p, q2_to)
    gains = _gains_fn(momentum)(p, q2_to, pole)
    x0 = cf.balanced_state(p, q2_from)
    run = _sim_fn(kind, momentum)(p, x0, gains)
    return run, gains, x0


def _valid(run, p=None):
    """Mask of samples before the run diverged or (given ``p``) left the foot."""
    t = np.asarray(run.traj.ts)
    ok = np.all(np.isfinite(np.asarray(run.traj.ys.q)), -1) & (t < float(run.traj.t_diverged))
    if p is not None:
        ok &= t < _off_foot_time(p, run)
    return ok


def _off_foot_time(p, run):
    on = np.asarray(cf.contact(p.foot, run.traj.ys.q[:, 0]).on_foot)
    t = np.asarray(run.traj.ts)
    return float(t[np.argmin(on)]) if not on.all() else float("inf")


def _rolling_intervals(p, run):
    """Rolling intervals, counted only while the run is valid (before it left the foot)."""
    ct = cf.contact(p.foot, run.traj.ys.q[:, 0])
    t = np.asarray(run.traj.ts)
    keep = _valid(run, p)
    roll = np.asarray(ct.rolling)[keep]
    t = t[keep]
    starts = np.nonzero(np.diff(roll.astype(int)) == 1)[0] + 1
    ends = np.nonzero(np.diff(roll.astype(int)) == -1)[0] + 1
    n = len(starts) + int(roll[0])
    return n, [float(t[i]) for i in starts], [float(t[i]) for i in ends]


def _metrics(p, run, gains, x0, q2_to, prefix=""):
    t = np.asarray(run.traj.ts)
    q = np.asarray(run.traj.ys.q)
    q1d = float(gains.q1d)
    m1 = step_metrics(t, q[:, 0], float(x0.q[0]), q1d)
    m2 = step_metrics(t, q[:, 1], float(x0.q[1]), q2_to)
    fell = bool(run.traj.diverged) or bool(run.off_foot)
    out = {f"{prefix}q1_{k}": v for k, v in m1.items()}
    out |= {f"{prefix}q2_{k}": v for k, v in m2.items()}
    out[f"{prefix}settling_time_s"] = max(m1["settling_time_s"], m2["settling_time_s"])
    out[f"{prefix}q1d_rad"] = q1d
    out[f"{prefix}fell_or_diverged"] = fell
    out[f"{prefix}left_foot_at_s"] = _off_foot_time(p, run)
    ok = _valid(run, p)
    out[f"{prefix}peak_abs_sdot_m_s"] = float(np.nanmax(np.abs(np.asarray(run.sdot)[ok])))
    out[f"{prefix}peak_abs_tau_Nm"] = float(np.nanmax(np.abs(np.asarray(run.tau)[ok])))
    return out


def _data(run):
    return {"t": np.asarray(run.traj.ts), "q": np.asarray(run.traj.ys.q),
            "dq": np.asarray(run.traj.ys.dq), "tau": np.asarray(run.tau),
            "sdot": np.asarray(run.sdot), "rho": np.asarray(run.rho)}


def _plot_angles(ax, run, gains, q2_to, label="", ls="-", alpha=1.0, p=None):
    t = np.asarray(run.traj.ts)
    q = np.asarray(run.traj.ys.q).copy()
    q[~_valid(run, p)] = np.nan
    ax.plot(t, q[:, 0], "C0", ls=ls, alpha=alpha, label=f"$q_1$ {label}")
    ax.plot(t, q[:, 1], "C1", ls=ls, alpha=alpha, label=f"$q_2$ {label}")
    ax.axhline(float(gains.q1d), color="C0", lw=0.6, ls=":")
    ax.axhline(q2_to, color="C1", lw=0.6, ls=":")
    ax.set_ylabel("joint angle (rad)")
    ax.grid(alpha=0.3)


# ------------------------------------------------------------------ figures


def wheel_figures(out, only, point, wheel, pole, cache):
    for fid, (a, b), what in (("fig3.15", (-PI2, 0.0), "straightening"),
                              ("fig3.16", (0.0, -PI2), "crouching")):
        if fid not in only:
            continue
        rw, gw, xw = cache.run("wheel", wheel, a, b, pole)
        rp, gp, xp = cache.run("point", point, a, b, pole)
        mw = _metrics(wheel, rw, gw, xw, b)
        mp = _metrics(point, rp, gp, xp, b, prefix="point_")
        metrics = mw | {k: v for k, v in mp.items() if "settling" in k or "opposite" in k
                        or "overshoot" in k}
        for j in (1, 2):
            metrics[f"opposite_motion_ratio_q{j}_wheel_to_point"] = (
                mw[f"q{j}_opposite_motion_rad"] / mp[f"point_q{j}_opposite_motion_rad"])
        metrics["n_rolling_intervals"] = _rolling_intervals(wheel, rw)[0]
        if fid == "fig3.16":  # the same with the fixed-point L_c, for comparison
            rf, gf, xf = cache.run("wheel", wheel, a, b, pole, "fixed")
            mf = _metrics(wheel, rf, gf, xf, b, prefix="fixed_")
            metrics["fixed_momentum_opposite_motion_ratio_q1_wheel_to_point"] = (
                mf["fixed_q1_opposite_motion_rad"] / mp["point_q1_opposite_motion_rad"])
            metrics["fixed_momentum_settling_time_s"] = mf["fixed_settling_time_s"]
        fig, ax = plt.subplots(figsize=(7, 4))
        _plot_angles(ax, rw, gw, b, "wheel-foot R = 5 cm")
        _plot_angles(ax, rp, gp, b, "point foot (2D balancer)", ls="--", alpha=0.6)
        ax.set_xlabel("t (s)")
        ax.legend(fontsize=8, ncol=2)
        ax.set_title(f"Wheel-foot balancer {what} (R = {float(wheel.foot.radius):g} m, "
                     f"poles at -{pole:g})")
        thesis = {}
        if fid == "fig3.16":
            thesis = {"opposite_motion_ratio_q1_wheel_to_point": "about 2.5 (crouching)",
                      "opposite_motion_ratio_q2_wheel_to_point": "about 2.5 (crouching)"}
            note = (f"Initial opposite motion of the wheel-foot relative to the point-foot when "
                    f"crouching: q1 {metrics['opposite_motion_ratio_q1_wheel_to_point']:.2f}x, "
                    f"q2 {metrics['opposite_motion_ratio_q2_wheel_to_point']:.2f}x (thesis: "
                    f"'almost 2.5 times'). Settling (2 %): wheel {mw['settling_time_s']:.2f} s, "
                    f"point {mp['point_settling_time_s']:.2f} s (thesis: the wheel-foot converges"
                    f" 'a bit quicker'). q1 settles at {mw['q1_settling_time_s']:.2f} s, q2 at "
                    f"{mw['q2_settling_time_s']:.2f} s; q1 first reaches 90 % at "
                    f"{mw['q1_rise_time_90pct_s']:.2f} s, q2 at {mw['q2_rise_time_90pct_s']:.2f} "
                    f"s (thesis: q1 reaches its final value ~0.5 s before q2). With the "
                    f"fixed-point L_c instead of (3.49) the q1 ratio would be "
                    f"{metrics['fixed_momentum_opposite_motion_ratio_q1_wheel_to_point']:.2f}x.")
        else:
            note = (f"Settling (2 %): wheel {mw['settling_time_s']:.2f} s, point "
                    f"{mp['point_settling_time_s']:.2f} s (thesis: the wheel-foot's straightening "
                    f"is 'noticeably slower' than the 2D balancer's).")
        write_result(out, fid, f"Wheel-foot balancer: {what} (R = 5 cm, poles at -{pole:g})",
                     fig=fig, data=_data(rw), metrics=metrics, thesis=thesis, notes=note,
                     chapter=CHAPTER,
                     config={"radius_m": float(wheel.foot.radius), "pole": pole,
                             "q2_from": a, "q2d": b, "dt": DT["wheel"], "momentum": "moving"})


def clothoid_figure(out):
    theta = jnp.linspace(-10.0, 10.0, 4001)
    u, w = (np.asarray(a) for a in cf._fresnel_scaled(theta))
    rho = 0.1
    fig, ax = plt.subplots(figsize=(5, 5))
    ax.plot(rho * w, rho * u)
    ax.set_aspect("equal")
    ax.set_xlabel("w (m)")
    ax.set_ylabel("u (m)")
    ax.grid(alpha=0.3)
    ax.set_title(r"Clothoid (3.58)-(3.59), $\rho$ = 0.1, $\theta \in [-10, 10]$")
    lim = rho * np.sqrt(np.pi) / 2
    write_result(out, "fig3.17", "A clothoid, rho = 0.1, theta in [-10, 10]", fig=fig,
                 data={"theta": np.asarray(theta), "u": rho * u, "w": rho * w},
                 metrics={"limit_point_m": [float(lim), float(lim)],
                          "end_point_m": [float(rho * w[-1]), float(rho * u[-1])]},
                 notes="u = rho sqrt(pi) S(theta/sqrt(pi)), w = rho sqrt(pi) C(theta/sqrt(pi)) "
                       "with jax.scipy.special.fresnel; the spirals wind onto "
                       "+-(rho sqrt(pi)/2)(1, 1).", chapter=CHAPTER,
                 config={"rho": rho, "theta_range": [-10, 10]})


def cam_shape_figures(out, only, cam, pole):
    foot = cam.foot
    psi0, psi_max = float(foot.psi0), float(foot.psi_max)
    q1c = float(cf.check_balance(cam, -PI2))
    if "fig3.18" in only:
        psi = jnp.linspace(-psi_max, psi_max, 1201)
        u, v, _ = (np.asarray(a) for a in cf.foot_curve(foot, psi))
        fig, ax = plt.subplots(figsize=(5.5, 4.5))
        ax.plot(u, v, "k", lw=2, label="cam foot")
        ax.plot([0, 0], [0, max(v) * 1.3], "C7", ls="--", label="lower body axis")
        ax.plot(0, 0, "ro", label="sharp point P (upright contact)")
        L = 0.03
        for sgn in (1, -1):
            ax.plot([0, sgn * L * np.cos(psi0)], [0, L * np.sin(psi0)], "C3", lw=0.8)
        psic = -(q1c - PI2)
        uc, vc, _ = (float(a) for a in cf.foot_curve(foot, psic))
        ax.plot(uc, vc, "bs", label=f"contact at crouched balance ($\\psi$ = {psic:.2f})")
        ax.set_aspect("equal")
        ax.set_xlabel("u across the body (m)")
        ax.set_ylabel("v along the body from P (m)")
        ax.legend(fontsize=7, loc="upper center")
        ax.grid(alpha=0.3)
        ax.set_title(f"Cam foot: clothoid branches, psi0 = {psi0:g} rad")
        write_result(out, "fig3.18", "The cam-foot shape used here (placement psi0 = "
                     f"{psi0:g} rad)", fig=fig, data={"psi": np.asarray(psi), "u": u, "v": v},
                     metrics={"width_m": float(2 * u.max()), "height_m": float(v.max()),
                              "corner_angle_rad": float(np.pi - 2 * psi0),
                              "crouched_contact_psi_rad": psic,
                              "radius_at_P_m": float(foot.rho / foot.theta0),
                              "radius_at_branch_end_m": float(
                                  foot.rho / np.sqrt(foot.theta0**2 + 2 * (psi_max - psi0)))},
                     notes=("Fig. 3.18 is not available. Placement: the clothoid's theta0 = 1.5 "
                            "point is P; each branch leaves P at psi0 above the body's horizontal"
                            " (the robot pivots on P while |tilt| <= psi0) and ends where its "
                            "tangent is parallel to the body. psi0 = 0.3 rad satisfies the text:"
                            " the crouched balance (the point-foot tilt there is 0.359 rad) lies "
                            "on the clothoid, and the crouching motion pivots through its "
                            "opposite motion before rolling once. See docs/curved_foot.md."),
                     chapter=CHAPTER, config={k: float(v) for k, v in foot._asdict().items()})
    if "fig3.19" in only:
        q1 = jnp.linspace(PI2 - psi_max, PI2 + psi_max, 2001)
        rho = np.asarray(cf.contact(foot, q1).rho)
        fig, ax = plt.subplots(figsize=(6, 3.5))
        ax.plot(np.asarray(q1), rho, "k")
        ax.axvline(q1c, color="C0", ls=":", label="crouched balance")
        ax.set_xlabel("$q_1$ (rad)")
        ax.set_ylabel(r"$\rho_c$ (m)")
        ax.grid(alpha=0.3)
        ax.legend(fontsize=8)
        ax.set_title("Cam foot: radius of curvature at the contact")
        write_result(out, "fig3.19", "Cam foot: radius of curvature at the contact vs q1",
                     fig=fig, data={"q1": np.asarray(q1), "rho_c": rho},
                     metrics={"step_at_q1_rad": [PI2 - psi0, PI2 + psi0],
                              "step_size_m": float(foot.rho / foot.theta0),
                              "rho_c_at_crouched_balance_m": float(
                                  cf.contact(foot, q1c).rho)},
                     notes="Zero while pivoting on the sharp point, a step to rho/theta0 = 1/15 m "
                           "on both sides of q1 = pi/2, then decreasing as rho/theta.",
                     chapter=CHAPTER, config={"psi0": psi0})


def cam_motion_figures(out, only, cam, pole, cache):
    for fa, fs, (a, b), what in (("fig3.20", "fig3.21", (-PI2, 0.0), "straightening"),
                                 ("fig3.22", "fig3.23", (0.0, -PI2), "crouching")):
        if fa not in only and fs not in only:
            continue
        runs = {m: cache.run("cam", cam, a, b, pole, m) for m in MOMENTA}
        metrics, notes = {}, []
        for m, (run, g, x0) in runs.items():
            mm = _metrics(cam, run, g, x0, b, prefix=f"{m}_")
            n, starts, ends = _rolling_intervals(cam, run)
            mm[f"{m}_n_rolling_intervals"] = n
            mm[f"{m}_rolling_starts_s"] = starts[:6]
            mm[f"{m}_rolling_ends_s"] = ends[:6]
            metrics |= mm
            state = ("FELL (left the foot at t = "
                     f"{mm[f'{m}_left_foot_at_s']:.2f} s)" if mm[f"{m}_fell_or_diverged"]
                     else f"balanced, settling {mm[f'{m}_settling_time_s']:.2f} s")
            notes.append(f"{MOMENTA[m]}: {state}; {n} rolling interval(s); peak |ds/dt| "
                         f"{mm[f'{m}_peak_abs_sdot_m_s']:.2f} m/s; gains kv, kx, kp, ks = "
                         f"{float(g.kv):.3g}, {float(g.kx):.3g}, {float(g.kp):.3g}, "
                         f"{float(g.ks):.3g}.")
        thesis = ({"fixed_n_rolling_intervals": 2, "moving_n_rolling_intervals": 2,
                   "fixed_peak_abs_sdot_m_s": "> 0.55", "moving_peak_abs_sdot_m_s": "> 0.55"}
                  if what == "straightening" else
                  {"fixed_n_rolling_intervals": 1, "moving_n_rolling_intervals": 1,
                   "fixed_rolling_starts_s": "about 0.8", "moving_rolling_starts_s": "about 0.8"})
        cfg = {"psi0": float(cam.foot.psi0), "pole": pole, "q2_from": a, "q2d": b,
               "dt": DT["cam"]}
        note = " ".join(notes)
        if fa in only:
            fig, axs = plt.subplots(2, 1, figsize=(7, 6), sharex=True)
            for ax, (m, (run, g, _)) in zip(axs, runs.items(), strict=True):
                _plot_angles(ax, run, g, b, p=cam)
                ax.set_title(MOMENTA[m] + (" (fell: curves end where the contact leaves the "
                                           "foot)" if bool(run.off_foot) else ""), fontsize=8)
                ax.legend(fontsize=8)
            axs[-1].set_xlabel("t (s)")
            fig.suptitle(f"Cam-foot balancer {what} (poles at -{pole:g})")
            write_result(out, fa, f"Cam-foot balancer: {what}, joint angles", fig=fig,
                         data={f"{m}_{k}": v for m, r in runs.items()
                               for k, v in _data(r[0]).items()},
                         metrics=metrics, thesis=thesis, notes=note, chapter=CHAPTER, config=cfg)
        if fs in only:
            fig, ax = plt.subplots(figsize=(7, 3.5))
            for m, (run, _, _) in runs.items():
                sd = np.asarray(run.sdot).copy()
                sd[~_valid(run, cam)] = np.nan
                ax.plot(np.asarray(run.traj.ts), sd, label=MOMENTA[m])
            ax.set_xlabel("t (s)")
            ax.set_ylabel("ds/dt (m/s)")
            ax.grid(alpha=0.3)
            ax.legend(fontsize=7)
            ax.set_title(f"Cam foot {what}: velocity of the contact point (0 = pivoting)")
            write_result(out, fs, f"Cam-foot balancer: {what}, contact-point velocity",
                         fig=fig, data={f"{m}_sdot": np.asarray(r[0].sdot)
                                        for m, r in runs.items()},
                         metrics={k: v for k, v in metrics.items()
                                  if "rolling" in k or "sdot" in k},
                         thesis=thesis, notes=note, chapter=CHAPTER, config=cfg)


def compare_figure(out, point, wheel, cam, pole, cache):
    runs = {"point foot": cache.run("point", point, -PI2, 0.0, pole) + (point,),
            "wheel foot R = 5 cm": cache.run("wheel", wheel, -PI2, 0.0, pole) + (wheel,),
            "cam foot, (3.49)": cache.run("cam", cam, -PI2, 0.0, pole, "moving") + (cam,),
            "cam foot, fixed-point L_c": cache.run("cam", cam, -PI2, 0.0, pole, "fixed") + (cam,)}
    fig, (a1, a2) = plt.subplots(2, 1, figsize=(7, 6), sharex=True)
    metrics = {}
    for i, (name, (run, g, x0, p)) in enumerate(runs.items()):
        t = np.asarray(run.traj.ts)
        q = np.asarray(run.traj.ys.q).copy()
        q[~_valid(run, p)] = np.nan
        a1.plot(t, q[:, 0], f"C{i}", label=name)
        a2.plot(t, q[:, 1], f"C{i}", label=name)
        m = _metrics(p, run, g, x0, 0.0)
        key = name.replace(" ", "_").replace(",", "").replace("=", "").replace("(", "").replace(
            ")", "").replace("__", "_")
        metrics[f"{key}_settling_time_s"] = m["settling_time_s"]
        metrics[f"{key}_fell"] = m["fell_or_diverged"]
        metrics[f"{key}_q1_overshoot_pct"] = m["q1_overshoot_pct"]
    a1.set_ylabel("$q_1$ (rad)")
    a2.set_ylabel("$q_2$ (rad)")
    a2.set_xlabel("t (s)")
    a1.set_ylim(0.5, 2.8)
    a2.set_ylim(-3.5, 3.5)
    for a in (a1, a2):
        a.grid(alpha=0.3)
    a1.legend(fontsize=7)
    fig.suptitle("Straightening from the balanced crouch: point, wheel and cam feet")
    write_result(out, "ch3.8_compare", "Point-, wheel- and cam-foot straightening", fig=fig,
                 metrics=metrics, chapter=CHAPTER, config={"pole": pole},
                 notes="Curves stop where a run left its foot or diverged.")


ROA_OFFSETS = np.arange(0.05, 0.81, 0.05)  # initial tilts tried for the region of attraction


def radius_sweep(out, wheel, pole, n_r=21, offsets=ROA_OFFSETS):
    """Settling time of straightening and region of attraction of upright against R."""
    radii = np.linspace(0.0, 0.2, n_r)
    half = float(wheel.foot.half_angle)

    def make(R):
        return cf.Params(wheel.body, cf.WheelFoot(R, jnp.asarray(half)))

    # linearisation on a fine grid of R (for the controllability check), gains on the sweep's
    fine = np.linspace(0.0, 0.2, 10 * (n_r - 1) + 1)
    ac = jax.jit(jax.vmap(lambda R: cfc.charpoly_terms(make(R), 0.0)))(fine)
    mat = np.asarray(ac.per_gain)[:, :, 1:]
    cond = np.linalg.cond(mat / np.max(np.abs(mat), axis=1, keepdims=True))

    def roots(y):
        i = np.nonzero(np.sign(y[1:]) != np.sign(y[:-1]))[0]
        return [float(fine[j] - y[j] * (fine[j + 1] - fine[j]) / (y[j + 1] - y[j])) for j in i]

    # the gain matrix is triangular-like: it is singular where kv's lam^3 coefficient (the
    # analogue of g K / a in (3.13)) or kp's lam^1 coefficient vanishes
    r_kv = roots(mat[:, 0, 0])
    r_kp = roots(mat[:, 2, 2])
    r_sing = sorted(r_kv + r_kp)

    # controllability of the linearised plant (A, B) at upright, independent of the output
    def ctrb_sv(R):
        p = make(R)
        x_eq = jnp.array([PI2, 0.0, 0.0, 0.0])
        u_eq = b2d_coefficients(p.body).c5 * p.body.g * jnp.cos(jnp.pi / 2)

        def plant(x, u):
            d = cf.dynamics(p, cf.State(x[:2], x[2:]), u)
            return jnp.concatenate([d.q, d.dq])

        return analysis.controllability_sv(*analysis.linearise(plant, x_eq, u_eq))

    sv = np.asarray(jax.jit(jax.vmap(ctrb_sv))(fine))
    r_ctrb = float(fine[np.argmin(sv)])
    # the gains of (3.42) for all four poles at -pole, on the sweep's radii (traced: no check,
    # so the gains near the singular radii come out as large as they are)
    g = jax.jit(jax.vmap(lambda R: cfc.pole_placement(make(R), 0.0, pole)))(radii)
    gains_up = cfc.Gains(q1d=jnp.full(n_r, PI2), q2d=jnp.zeros(n_r), kv=g.kv, kx=g.kx,
                         kp=g.kp, ks=g.ks)
    x_crouch = jax.jit(jax.vmap(lambda R: cf.balanced_state(make(R), -PI2)))(radii)
    # one batch: n_r straightening runs + n_r * len(offsets) upright-recovery runs
    R_b = np.concatenate([radii, np.repeat(radii, len(offsets))])
    g_b = jax.tree_util.tree_map(lambda a: jnp.concatenate([a, jnp.repeat(a, len(offsets))]),
                                 gains_up)
    d_b = np.tile(offsets, n_r)
    q0 = jnp.concatenate([x_crouch.q, jnp.stack([PI2 + d_b, 0 * d_b], -1)])
    x_b = cf.State(q=q0, dq=jnp.zeros_like(q0))
    dt = DT["wheel"]

    @jax.jit
    @jax.vmap
    def sim(R, x0, g):
        run = cfc.simulate(make(R), x0, g, t_final=T_FINAL, dt=dt,
                           save_every=int(round(SAVE_DT / dt)))
        return run.traj.ts, run.traj.ys.q, run.traj.diverged, run.off_foot

    t0 = time.perf_counter()
    ts, qs, div, off = (np.asarray(a) for a in sim(jnp.asarray(R_b), x_b, g_b))
    wall = time.perf_counter() - t0
    t = ts[0]
    settle, fell = [], []
    for i in range(n_r):
        q = qs[i]
        ok = not (div[i] or off[i])
        fell.append(not ok)
        m1 = step_metrics(t, q[:, 0], float(x_crouch.q[i, 0]), PI2)
        m2 = step_metrics(t, q[:, 1], -PI2, 0.0)
        settle.append(max(m1["settling_time_s"], m2["settling_time_s"]) if ok else np.inf)
    rec = qs[n_r:].reshape(n_r, len(offsets), -1, 2)
    okr = ~(div[n_r:] | off[n_r:]).reshape(n_r, len(offsets))
    conv = okr & (np.abs(rec[:, :, -1, 0] - PI2) < 1e-2) & (np.abs(rec[:, :, -1, 1]) < 1e-2)
    roa = []
    for i in range(n_r):
        bad = np.nonzero(~conv[i])[0]
        k = bad[0] if bad.size else len(offsets)
        roa.append(float(offsets[k - 1]) if k > 0 else 0.0)
    settle = np.asarray(settle)
    roa = np.asarray(roa)
    fig, (a1, a2) = plt.subplots(2, 1, figsize=(6.5, 5.5), sharex=True)
    a1.plot(100 * radii, np.where(np.isfinite(settle), settle, np.nan), "o-")
    for r in r_sing:
        for a in (a1, a2):
            a.axvline(100 * r, color="k", ls=":", lw=0.8)
    a1.plot(100 * radii[np.asarray(fell)], np.zeros(int(np.sum(fell))), "kx",
            label="fell / diverged (no settling time)")
    a1.legend(fontsize=8)
    a1.set_ylabel("settling time (s)")
    a1.set_title("Wheel foot: straightening from the crouch (2 % band)")
    a2.plot(100 * radii, roa, "s-", color="C3")
    a2.set_ylabel("max initial tilt recovered (rad)")
    a2.set_xlabel("wheel radius R (cm)")
    a2.set_title(f"Region of attraction of upright (q2 = 0, at rest; grid step "
                 f"{offsets[1] - offsets[0]:.2f} rad)", fontsize=9)
    for a in (a1, a2):
        a.grid(alpha=0.3)
    metrics = {"radius_m": radii, "settling_time_s": settle, "roa_tilt_rad": roa,
               "straightening_fell": fell, "n_trajectories": int(len(R_b)),
               "batched_sim_wall_s": wall, "singular_radius_m": r_sing,
               "kv_lambda3_coefficient_zero_at_m": r_kv, "kp_lambda1_coefficient_zero_at_m": r_kp,
               "min_controllability_sv": float(sv.min()),
               "min_controllability_sv_at_m": r_ctrb,
               "kv": np.asarray(g.kv), "max_condition_number": float(np.max(cond)),
               "roa_grid_max_rad": float(offsets[-1])}
    write_result(out, "ch3.8_radius_sweep", "Wheel radius sweep: settling time and region of "
                 "attraction", fig=fig, data={"radius_m": radii, "settling_time_s": settle,
                                               "roa_tilt_rad": roa, "converged": conv,
                                               "offsets_rad": offsets},
                 metrics=metrics, chapter=CHAPTER,
                 config={"pole": pole, "t_final": T_FINAL, "dt": dt, "offsets_rad": offsets,
                         "converged_if": "|q1 - pi/2| < 0.01 and |q2| < 0.01 at t_final, "
                                         "no divergence, contact on the half wheel"},
                 notes=(f"{len(R_b)} trajectories in one vmapped, jitted call "
                        f"({wall:.1f} s including compilation). R = 0 is the plain 2D balancer. "
                        "Region of attraction: the largest initial lower-body tilt on the grid "
                        f"(capped at {offsets[-1]:.2f} rad) up to which every start (upright "
                        "knee, at rest) returns to upright. The gain equations of (3.42) are "
                        "singular (dotted lines) where kv's lam^3 coefficient vanishes (R = "
                        + ", ".join(f"{r:.4f}" for r in r_kv) + " m, the analogue of K = 0 in "
                        "(3.18)) and where kp's lam^1 coefficient does (R = "
                        + ", ".join(f"{r:.4f}" for r in r_kp) + " m); the gains grow without "
                        "bound and change sign there, the region of attraction collapses and "
                        "straightening fails. The linearised plant itself is least controllable "
                        f"at R = {r_ctrb:.3f} m (smallest normalised singular value of [B, AB, "
                        f"A^2 B, A^3 B]: {float(sv.min()):.2e})."))


class _Cache:
    """Runs shared between figures (each set-point run is simulated once)."""

    def __init__(self):
        self._runs = {}

    def run(self, kind, p, a, b, pole, momentum="moving"):
        key = (kind, a, b, momentum)
        if key not in self._runs:
            self._runs[key] = _run(kind, p, a, b, pole, momentum)
        return self._runs[key]


def main(argv: list[str] | None = None) -> int:
    args, only = figure_args(__doc__.splitlines()[0], IDS, argv,
                             default_out="out/ch3_curved_foot")
    point, wheel, cam, pole = _config()
    cache = _Cache()
    t0 = time.perf_counter()
    wheel_figures(args.out, only, point, wheel, pole, cache)
    if "fig3.17" in only:
        clothoid_figure(args.out)
    cam_shape_figures(args.out, only, cam, pole)
    cam_motion_figures(args.out, only, cam, pole, cache)
    if "ch3.8_compare" in only:
        compare_figure(args.out, point, wheel, cam, pole, cache)
    if "ch3.8_radius_sweep" in only:
        radius_sweep(args.out, wheel, pole)
    print(f"ch3_curved_foot: {len(only)} figure(s) in {time.perf_counter() - t0:.1f} s")
    return 0


if __name__ == "__main__":
    sys.exit(main())
