"""Chapter 5: the 3D balancer under the bend–swivel controller.

Figures (thesis ids): fig5.9–fig5.20 the three straightening motions of Table 5.3 (joint angles,
bend angle psi, tilt angle gamma, balance error X_err), fig5.21–fig5.24 the crouches to
psi_d = pi/2 in the planes theta_d = pi/6 and pi/3, fig5.25–fig5.26 the crouch–rotate–straighten
command, ``swivel_compare`` (both swivel gain sets on every case above), ``anim5`` (a 3D GIF of
the third straightening), ``swivel_poles`` (the linearised swivel direction) and
``swivel_schedule`` (the tilt-scheduled gains against the hand-tuned set on 300 fresh starts). Run: ``python -m experiments.ch5_balancer3d --out DIR [--only IDS]``.

Two swivel gain sets are simulated side by side: the hand-tuned set
(:data:`jaxbal.control.bend_swivel.HAND_TUNED`) and the optimised set read from the
``[swivel_optimised]`` table of ``jaxbal/configs/balancer3d.toml``, which was produced by
``jaxbal tune-swivel`` (see docs/balancer3d.md; that verb also runs the 1000-draw robustness
sweep, which is too long for this script). Figures show the hand-tuned set (the thesis also used
hand-tuned gains); the optimised set is dashed where drawn.
"""

from __future__ import annotations

import argparse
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

import jaxbal  # noqa: E402,F401  (float64)

if not __package__:  # run by path (python experiments/X.py): the repository root on the path
    sys.path.insert(0, os.path.dirname(os.path.dirname(os.path.abspath(__file__))))
from jaxbal.config import ConfigError  # noqa: E402
from jaxbal.control import bend_swivel as bs  # noqa: E402
from jaxbal.io import write_result  # noqa: E402
from jaxbal.metrics import settling_time, step_metrics  # noqa: E402
from jaxbal.optimise import gains as og  # noqa: E402
from jaxbal.robots import balancer3d as b3  # noqa: E402
from jaxbal.sim import simulate_balancer3d  # noqa: E402

CHAPTER = "Chapter 5: 3D balancer"
STRAIGHT_IDS = [f"fig5.{i}" for i in range(9, 21)]
CROUCH_IDS = [f"fig5.{i}" for i in range(21, 25)]
ROTATE_IDS = ["fig5.25", "fig5.26"]
IDS = STRAIGHT_IDS + CROUCH_IDS + ROTATE_IDS + ["swivel_compare", "anim5", "swivel_poles",
                                                "swivel_schedule"]
DT = 1e-3          # RK4 step of the 5 s runs (straightening, crouching)
DT_LONG = 2e-3     # RK4 step of the 26 s crouch-rotate-straighten run
POLE = 7.0         # bend law poles at -7, as in chapter 3
# The crouch-rotate-straighten run (fig5.25-5.26) uses the bend law in whichever description,
# (psi, theta) or (-psi, theta + pi), is nearer the commanded plane (bend_swivel.terms,
# signed_bend). Its crouch goes into the start plane. The knee first swings the opposite way,
# through psi = 0, where the plane turns by pi. The plain law then fights a plane error of pi,
# and its peak bend depends on rounding (1.75-2.88 rad). The signed law gives the planar crouch
# (peak 1.647 rad). The crouches into other planes (fig5.21-5.24) keep the plain law: there the
# plane must turn while psi ~ 0, which neither law does reliably (docs/balancer3d.md).
ROTATE_SIGNED_BEND = True
CROUCH_PLANES = (np.pi / 6, np.pi / 3)
N_KNOTS = 12

# The crouch-rotate-straighten command of Figs 5.25-5.26: bend steps at t = 0 (to pi/2) and
# t = 22 s (to 0); the robot plane: a step at 5 s and ramps of 1, 0.5 and 0.2 rad/s. The thesis
# gives the times of the steps and the ramp rates but not the step size or the ramp durations.
T_LONG = 26.0
THETA0 = np.pi / 2  # the plane of the near-upright start (q4 = 1e-4), as in §5.6
RAMPS = ((8.0, 9.0, 1.0), (12.0, 14.0, 0.5), (16.5, 21.0, 0.2))  # (start, end, rate)
STEP = (5.0, np.pi / 8)


def _long_theta_knots():
    t = [0.0, STEP[0], STEP[0] + 1e-6]
    v = [THETA0, THETA0, THETA0 + STEP[1]]
    for a, b, r in RAMPS:
        t += [a, b]
        v += [v[-1], v[-1] + r * (b - a)]
    t += [T_LONG + 1.0]
    v += [v[-1]]
    while len(t) < N_KNOTS:
        t.append(t[-1] + 1.0)
        v.append(v[-1])
    return np.array(t), np.array(v)


def _case(y0, psi_times, psi_vals, theta_t, theta_v):
    return {"y0": jnp.asarray(y0, dtype=float), "pt": jnp.asarray(psi_times, dtype=float),
            "pv": jnp.asarray(psi_vals, dtype=float), "tt": jnp.asarray(theta_t, dtype=float),
            "tv": jnp.asarray(theta_v, dtype=float)}


def _flat(v):
    return np.full(N_KNOTS, v), np.arange(N_KNOTS) * 100.0


def _simulate(p, gains, case, dt, T, save_every, pole=POLE, signed_bend=False):
    """Closed loop with a piecewise-constant psi_d and piecewise-linear theta_d; the bend law's
    poles at ``-pole``.

    The plane command (the k4 term of (5.35)) is used only while psi_d > 0: the robot plane is
    undefined at the straight target, where the law is (5.34).
    """
    def command(t):
        i = jnp.sum(t >= case["pt"]) - 1
        psi_d = case["pv"][jnp.clip(i, 0, case["pv"].shape[0] - 1)]
        th, dth = jax.jvp(lambda s: jnp.interp(s, case["tt"], case["tv"]), (t,),
                          (jnp.ones_like(t),))
        return bs.Command3D(psi_d, jnp.zeros_like(t), th, dth)

    def ctrl(t, state, cmd):
        k = gains._replace(k4=gains.k4 * (cmd.psi_d > 0))
        return bs.bend_swivel_controller(p, k, pole, signed_bend=signed_bend)(t, state, cmd)

    r = simulate_balancer3d(p, ctrl, command, case["y0"], dt=dt, T=T, save_every=save_every)
    pl = r.plane
    cmds = jax.vmap(command)(r.ts)
    err = jax.vmap(og.upright_error)(r.y)
    return {"t": r.ts, "q": r.y, "dq": r.dy, "tau": r.tau, "psi": pl.psi,
            "gamma": pl.gamma, "theta": pl.theta, "phi": pl.phi, "x_err": pl.x_err,
            "psi_d": cmds.psi_d, "theta_d": r.theta_d, "upright_error": err,
            "diverged": r.diverged, "t_diverged": r.t_diverged}


def _batched(p, dt, T, save_every, signed_bend=False):
    one = lambda g, c: _simulate(p, g, c, dt, T, save_every, signed_bend=signed_bend)  # noqa: E731
    return jax.jit(jax.vmap(jax.vmap(one, in_axes=(None, 0)), in_axes=(0, None)))


def _stack(cases):
    return jax.tree_util.tree_map(lambda *a: jnp.stack(a), *cases)


def _gain_sets():
    sets = {"hand_tuned": bs.HAND_TUNED}
    note = ""
    try:
        sets["optimised"] = bs.load_swivel_gains("balancer3d", "swivel_optimised")
    except ConfigError as exc:
        note = f"optimised gains unavailable ({exc}); only the hand-tuned set was simulated"
    return sets, note


def _np(tree, g, c):
    return {k: np.asarray(v[g, c]) for k, v in tree.items()}


def _check(run, what):
    if bool(run["diverged"]):
        return f"{what}: DIVERGED at t = {float(run['t_diverged']):.3f} s (not plotted past it)"
    return ""


def _straight_metrics(r):
    t = r["t"]
    err = r["upright_error"]
    return {
        "settling_time_upright_2deg_s": settling_time(t, err, err[0], 0.0,
                                                      band_abs=np.radians(2.0)),
        "final_upright_error_deg": float(np.degrees(err[-1])),
        "final_q1_rad": float(r["q"][-1, 0]),
        "psi_settling_time_2deg_s": settling_time(t, r["psi"], r["psi"][0], 0.0,
                                                  band_abs=np.radians(2.0)),
        "max_abs_gamma_after_0.5s_deg": float(np.degrees(np.max(np.abs(r["gamma"][t > 0.5])))),
        "max_abs_tau46_Nm": float(np.max(np.abs(r["tau"][:, 0]))),
        "max_abs_tau5_Nm": float(np.max(np.abs(r["tau"][:, 1]))),
        "diverged": bool(r["diverged"]),
    }


def _plot_series(t, ys, labels, ylabel, tmax, title):
    fig, ax = plt.subplots(figsize=(6, 3.2))
    for y, lab, style in zip(ys, labels, ["-", "--", "-.", ":", "-"], strict=False):
        ax.plot(t, y, style, label=lab)
    ax.set_xlim(0, tmax)
    ax.set_xlabel("time (s)")
    ax.set_ylabel(ylabel)
    ax.set_title(title, fontsize=9)
    ax.grid(alpha=0.3)
    ax.legend(fontsize=7)
    return fig


def _joint_fig(r, tmax, title, skip_q1=False):
    fig, ax = plt.subplots(figsize=(6, 3.2))
    for j in range(5):
        if j == 0 and skip_q1:
            continue
        ax.plot(r["t"], r["q"][:, j], label=f"q{j + 1}")
    ax.plot(r["t"], r["q"][:, 3], ":", color="grey", label="q6 = q4")
    ax.set_xlim(0, tmax)
    ax.set_xlabel("time (s)")
    ax.set_ylabel("joint angle (rad)")
    ax.set_title(title, fontsize=9)
    ax.grid(alpha=0.3)
    ax.legend(fontsize=7, ncol=3)
    return fig


def _want(only, ids):
    return only is None or any(i in only for i in ids)


def _animation(p, r, path: Path, n_frames: int = 24, t_end: float = 1.2):
    """A small 3D GIF of a straightening motion (matplotlib mplot3d + PillowWriter)."""
    from matplotlib.animation import FuncAnimation, PillowWriter

    t = r["t"]
    idx = np.searchsorted(t, np.linspace(0, t_end, n_frames))
    frames = []
    for i in idx:
        y = jnp.asarray(r["q"][i])
        R3, R6 = b3.body_frames(b3.expand(y))
        knee = p.l1 * np.asarray(R3[:, 2])
        tip = knee + p.l2 * np.asarray(R6[:, 2])
        frames.append((np.zeros(3), knee, tip, np.asarray(b3.com(p, y))))
    fig = plt.figure(figsize=(3.2, 3.2))
    ax = fig.add_subplot(projection="3d")
    (line,) = ax.plot([], [], [], "o-", lw=3, color="tab:blue")
    (cm,) = ax.plot([], [], [], "x", color="tab:red")
    ax.set_xlim(-0.6, 0.6)
    ax.set_ylim(-0.6, 0.6)
    ax.set_zlim(0, 1.0)
    ax.set_xlabel("x")
    ax.set_ylabel("y")
    ax.set_zlabel("z")
    txt = ax.set_title("")

    def draw(k):
        o, kn, tp, c = frames[k]
        pts = np.stack([o, kn, tp])
        line.set_data(pts[:, 0], pts[:, 1])
        line.set_3d_properties(pts[:, 2])
        cm.set_data([c[0]], [c[1]])
        cm.set_3d_properties([c[2]])
        txt.set_text(f"t = {t[idx[k]]:.2f} s")
        return line, cm

    anim = FuncAnimation(fig, draw, frames=len(frames))
    anim.save(path, writer=PillowWriter(fps=8), dpi=60)
    # the last frame stays on the figure for the report's PNG
    return fig


PSI_GRID_DEG = (5, 15, 30, 45, 60, 75, 90, 105, 120, 135, 150)


def _swivel_poles(out, p, sets):
    """The swivel direction linearised at crouched balance (``dddL_s = a dL_s + b tau_s``) and the
    three swivel poles each gain set places, over the bend angle."""
    psi = np.radians(PSI_GRID_DEG)
    models = [bs.swivel_model(p, x, POLE) for x in psi]
    poles = {n: np.array([bs.swivel_poles(p, x, g, m) for x, m in zip(psi, models, strict=True)])
             for n, g in sets.items()}
    fig, (a1, a2) = plt.subplots(1, 2, figsize=(11, 4))
    a1.plot(PSI_GRID_DEG, [m.a for m in models], "o-", label="a (1/s^2): open-loop poles 0, ±sqrt(a)")
    a1.plot(PSI_GRID_DEG, [-m.b for m in models], "s-", label="-b: dddL_s / dtau_s at rest")
    a1.set_xlabel("bend angle psi (deg)")
    a1.set_title("swivel direction, linearised at crouched balance", fontsize=9)
    a1.grid(alpha=0.3)
    a1.legend(fontsize=7)
    for (name, P), mk in zip(poles.items(), ["o", "x", "^"], strict=False):
        sc = a2.scatter(P.real.ravel(), P.imag.ravel(), c=np.repeat(PSI_GRID_DEG, 3),
                        marker=mk, cmap="viridis", label=f"{name} {tuple(round(float(k), 3) for k in sets[name][:3])}")
    fig.colorbar(sc, ax=a2, label="psi (deg)")
    a2.axvline(0, color="k", lw=0.8)
    a2.set_xlabel("Re (1/s)")
    a2.set_ylabel("Im (1/s)")
    a2.set_title("swivel poles of (5.34) with k1, k2, k3 (bend poles at -7 not shown)", fontsize=9)
    a2.grid(alpha=0.3)
    a2.legend(fontsize=7)
    fig.tight_layout()
    at90 = PSI_GRID_DEG.index(90)
    metrics = {"a_per_s2": [m.a for m in models], "b": [m.b for m in models]}
    for name, P in poles.items():
        metrics[f"{name}.poles_at_90deg_re"] = [float(z.real) for z in P[at90]]
        metrics[f"{name}.poles_at_90deg_im"] = [float(z.imag) for z in P[at90]]
        metrics[f"{name}.slowest_pole_re"] = float(P.real.max())
    write_result(out, "swivel_poles", "Swivel direction: linear model and placed poles vs bend",
                 fig=fig, metrics=metrics, config={"psi_deg": list(PSI_GRID_DEG), "pole": POLE},
                 notes=("jaxbal.control.bend_swivel.swivel_model / swivel_poles: at rest the "
                        "third derivative of L_s is linear in the accelerations; b is its "
                        "derivative with respect to tau_s, a the square of the one unstable pole "
                        "of the linearised closed loop with the bend law on and the swivel law "
                        "off. swivel_pole_placement inverts this for requested poles (tests check "
                        "it against the full 10-state linearisation)."), chapter=CHAPTER)


SCHEDULE_DRAWS = (300, 2000)  # (n, seed) of the demo's check: not the search's (seed 0) nor
                              # tune-swivel's held-out draws (seed 1000)


def _swivel_schedule(out, p):
    """The committed tilt-scheduled swivel gains (``[swivel_scheduled]``) against the hand-tuned
    set: the blend of each gain over the tilt, and success and settling on fresh random starts."""
    try:
        sch = bs.load_swivel_schedule("balancer3d", "swivel_scheduled")
    except ConfigError as exc:
        print(f"swivel_schedule skipped: {exc}")
        return
    n, seed = SCHEDULE_DRAWS
    rob = og.robustness(p, {"hand_tuned": bs.HAND_TUNED, "scheduled": sch}, n=n, seed=seed,
                        save_every=5)
    h, s = rob["sets"]["hand_tuned"], rob["sets"]["scheduled"]
    pr = s["paired"]
    gam = np.radians(np.linspace(0.0, 45.0, 181))
    blend = np.array([[float(k) for k in bs.blend_gains(sch, g)] for g in gam])
    fig, (a1, a2, a3) = plt.subplots(1, 3, figsize=(14, 4))
    for i, (name, c) in enumerate(zip(("k1", "k2", "k3"), ("C0", "C1", "C2"), strict=True)):
        a1.plot(np.degrees(gam), blend[:, i] / float(bs.HAND_TUNED[i]), color=c,
                label=f"{name} (hand-tuned {float(bs.HAND_TUNED[i]):g})")
    a1.axhline(1.0, color="k", lw=0.8, ls=":")
    for e in (sch.gamma_lo, sch.gamma_hi):
        a1.axvline(np.degrees(float(e)), color="grey", lw=0.8, ls="--")
    a1.set_xlabel("|tilt gamma| (deg)")
    a1.set_ylabel("scheduled gain / hand-tuned gain")
    a1.set_title("gains of the tilt schedule (C1 blend between the dashed edges)", fontsize=9)
    a1.legend(fontsize=7)
    a1.grid(alpha=0.3)
    g0 = np.degrees(np.abs(rob["draws"]["gamma"]))
    bins = np.linspace(0.0, 45.0, 10)
    mid = 0.5 * (bins[1:] + bins[:-1])
    which = np.clip(np.digitize(g0, bins) - 1, 0, len(mid) - 1)
    for name, r, mk in (("hand-tuned", h, "o-"), ("scheduled", s, "s-")):
        rate = [r["success"][which == b].mean() * 100 if (which == b).any() else np.nan
                for b in range(len(mid))]
        a2.plot(mid, rate, mk, label=f"{name}: {r['success_rate']:.1%} in all")
    a2.set_xlabel("initial |tilt| (deg)")
    a2.set_ylabel("recovered (%)")
    a2.set_title(f"{n} random starts (seed {seed}), straightening", fontsize=9)
    a2.legend(fontsize=7)
    a2.grid(alpha=0.3)
    both = h["success"] & s["success"]
    d = s["settle"][both] - h["settle"][both]
    a3.hist(d * 1e3, bins=30)
    a3.axvline(0.0, color="k", lw=0.8)
    a3.set_xlabel("settling time, scheduled minus hand-tuned (ms)")
    a3.set_ylabel("starts both recover")
    a3.set_title(f"paired: median {pr['settle_diff_median_s'] * 1e3:+.0f} ms, earlier on "
                 f"{(d < 0).mean():.0%}, later on {(d > 0).mean():.0%}", fontsize=9)
    a3.grid(alpha=0.3)
    fig.tight_layout()
    metrics = {"success_rate_hand_tuned": h["success_rate"],
               "success_rate_scheduled": s["success_rate"],
               "settle_median_hand_tuned_s": h["settle_median_s"],
               "settle_median_scheduled_s": s["settle_median_s"],
               "only_scheduled": pr["only_this"], "only_hand_tuned": pr["only_ref"],
               "mcnemar_p": pr["mcnemar_p"],
               "settle_paired_median_diff_s": pr["settle_diff_median_s"],
               "settle_paired_mean_diff_s": pr["settle_diff_mean_s"]}
    write_result(out, "swivel_schedule", "Tilt-scheduled swivel gains vs hand-tuned",
                 fig=fig, metrics=metrics,
                 data={"settle_hand_tuned": h["settle"], "settle_scheduled": s["settle"],
                       **{f"draw_{k}": v for k, v in rob["draws"].items()}},
                 config={"scheduled": og._gains_record(sch), "n": n, "seed": seed,
                         "settle_resolution_s": rob["dt"] * 5, "band_deg": rob["band_deg"]},
                 notes=("The [swivel_scheduled] gains of jaxbal/configs/balancer3d.toml (found by "
                        "`jaxbal tune-swivel --schedule 5 20 --steps 40` on 300 starts of seed 0) "
                        "against the hand-tuned set on fresh starts, both simulated in this run. "
                        "The 1000-draw comparison is in docs/balancer3d.md."), chapter=CHAPTER)


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--out", required=True)
    ap.add_argument("--only", default=None, help="comma-separated figure ids")
    args = ap.parse_args(argv)
    from experiments._common import check_out_arg

    check_out_arg(ap, args.out)
    only = set(args.only.split(",")) if args.only else None
    if only:
        unknown = sorted(only - set(IDS))
        if unknown:
            ap.error(f"unknown id(s) {unknown}; known: {IDS}")
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    t_start = time.perf_counter()
    p = b3.load_params()
    sets, set_note = _gain_sets()
    names = list(sets)
    G = bs.SwivelGains(*(jnp.stack([sets[n][i] for n in names]) for i in range(4)))
    gains_cfg = {n: [float(x) for x in sets[n]] for n in names}
    cfg_common = {"dt": DT, "pole": POLE, "swivel_gains": gains_cfg,
                  "params": {k: float(v) for k, v in p._asdict().items()}}
    compare: dict = {}

    # ---------------------------------------------------------------- straightening + crouching
    need_short = _want(only, STRAIGHT_IDS + CROUCH_IDS + ["swivel_compare", "anim5"])
    if need_short:
        cases = []
        for y in og.table53_initial():
            pv, pt = _flat(0.0)
            tv, tt = _flat(0.0)
            cases.append(_case(y, pt, pv, tt, tv))
        for th in CROUCH_PLANES:
            pv, pt = _flat(np.pi / 2)
            tv, tt = _flat(th)
            cases.append(_case([0.0, 0.0, 0.0, 1e-4, 0.0], pt, pv, tt, tv))
        runs = _batched(p, DT, 5.0, 10)(G, _stack(cases))
        runs = jax.tree_util.tree_map(np.asarray, runs)

        for c, row in enumerate(og.TABLE_5_3):
            ids = STRAIGHT_IDS[4 * c: 4 * c + 4]
            r = _np(runs, 0, c)
            warn = _check(r, f"Table 5.3 case {c + 1}, hand-tuned")
            m = {f"{n}_{k}": v for n_i, n in enumerate(names)
                 for k, v in _straight_metrics(_np(runs, n_i, c)).items()}
            compare[f"straighten_{c + 1}"] = m
            thesis = {"hand_tuned_final_q1_rad": -16.52} if c == 2 else {}
            cfg = cfg_common | {"initial": {"psi_deg": row["psi_deg"],
                                            "gamma_deg": row["gamma_deg"],
                                            "x_err_m": row["x_err"], "q2..q5": row["q"]}}
            data = {k: r[k] for k in ("t", "q", "dq", "tau", "psi", "gamma", "x_err", "theta")}
            if len(names) > 1:
                r2 = _np(runs, 1, c)
                data |= {f"opt_{k}": r2[k] for k in ("q", "psi", "gamma", "x_err")}
            sel = [(ids[0], "joints"), (ids[1], "psi"), (ids[2], "gamma"), (ids[3], "x_err")]
            for fid, what in sel:
                if only and fid not in only:
                    continue
                title = f"Straightening {c + 1} (psi={row['psi_deg']:.0f} deg, " \
                        f"gamma={row['gamma_deg']:.0f} deg, X_err={100 * row['x_err']:.0f} cm)"
                if what == "joints":
                    fig = _joint_fig(r, 1.0, f"{title}: joint angles", skip_q1=(c == 2))
                else:
                    scale = 100.0 if what == "x_err" else np.degrees(1.0)
                    ys = [r[what] * scale]
                    labels = ["hand-tuned swivel gains"]
                    if len(names) > 1:
                        ys.append(_np(runs, 1, c)[what] * scale)
                        labels.append("optimised swivel gains")
                    unit = "cm" if what == "x_err" else "deg"
                    fig = _plot_series(r["t"], ys, labels, f"{what} ({unit})", 2.0,
                                       f"{title}: {what}")
                notes = ("q1 (the uncontrolled yaw) is left out of the plot, as in the thesis; "
                         "its final value is a metric. " if what == "joints" and c == 2 else "")
                notes += ("Settling: the larger angle of either link from the vertical stays "
                          "within 2 deg. " + warn + (f" {set_note}" if set_note else ""))
                write_result(out, fid, f"{title}: {what}", fig=fig, data=data, metrics=m,
                             config=cfg, thesis=thesis, notes=notes.strip(), chapter=CHAPTER)

        for j, th in enumerate(CROUCH_PLANES):
            c = 3 + j
            ids = CROUCH_IDS[2 * j: 2 * j + 2]
            r = _np(runs, 0, c)
            m = {}
            for n_i, n in enumerate(names):
                rr = _np(runs, n_i, c)
                sm = step_metrics(rr["t"], rr["psi"], rr["psi"][0], np.pi / 2)
                m |= {f"{n}_psi_{k}": v for k, v in sm.items()}
                m[f"{n}_final_theta_error_deg"] = float(np.degrees(
                    bs.wrap(rr["theta"][-1] - th)))
                m[f"{n}_theta_settling_time_2deg_s"] = settling_time(
                    rr["t"], np.degrees(np.asarray(bs.wrap(rr["theta"] - th))), 0.0, 0.0,
                    band_abs=2.0)
                m[f"{n}_final_gamma_deg"] = float(np.degrees(rr["gamma"][-1]))
                m[f"{n}_diverged"] = bool(rr["diverged"])
            compare[f"crouch_{j + 1}"] = m
            warn = _check(r, f"crouch {j + 1}")
            data = {k: r[k] for k in ("t", "q", "dq", "tau", "psi", "theta", "gamma", "x_err")}
            cfg = cfg_common | {"psi_d": np.pi / 2, "theta_d": th,
                                "initial_q": [0, 0, 0, 1e-4, 0]}
            if not only or ids[0] in only:
                fig = _joint_fig(r, 5.0, f"Crouch {j + 1} (theta_d = {np.degrees(th):.0f} deg): "
                                         "joint angles")
                write_result(out, ids[0], f"Crouching motion {j + 1}: joint angles", fig=fig,
                             data=data, metrics=m, config=cfg, notes=warn or None,
                             chapter=CHAPTER)
            if not only or ids[1] in only:
                fig = _plot_series(r["t"], [r["psi"], r["theta"], np.full_like(r["t"], th)],
                                   ["psi", "theta", "theta_d"], "angle (rad)", 5.0,
                                   f"Crouch {j + 1}: bend and robot-plane angles")
                write_result(out, ids[1], f"Crouching motion {j + 1}: psi and theta", fig=fig,
                             data=data, metrics=m, config=cfg,
                             notes=("theta jumps while psi is near 0, where the robot plane is "
                                    "undefined (as in the thesis). " + warn).strip(),
                             chapter=CHAPTER)

        if not only or "anim5" in only:
            r = _np(runs, 0, 2)
            fig = _animation(p, r, out / "anim5.gif")
            write_result(out, "anim5", "3D animation: straightening 3 (hand-tuned), anim5.gif",
                         fig=fig, metrics={"frames": 24, "t_end_s": 1.2},
                         notes="The GIF is anim5.gif in this folder; the PNG is its last frame.",
                         chapter=CHAPTER)

    # ---------------------------------------------------------------- crouch, rotate, straighten
    if _want(only, ROTATE_IDS + ["swivel_compare"]):
        tt, tv = _long_theta_knots()
        pt = np.array([0.0, 22.0] + [1e9] * (N_KNOTS - 2))
        pv = np.array([np.pi / 2, 0.0] + [0.0] * (N_KNOTS - 2))
        case = _case([0.0, 0.0, 0.0, 1e-4, 0.0], pt, pv, tt, tv)
        runs_l = _batched(p, DT_LONG, T_LONG, 10, ROTATE_SIGNED_BEND)(G, _stack([case]))
        runs_l = jax.tree_util.tree_map(np.asarray, runs_l)
        m = {}
        for n_i, n in enumerate(names):
            r = _np(runs_l, n_i, 0)
            t = r["t"]
            theta = np.unwrap(r["theta"])
            # unwrap from a point where the plane is defined
            rates, errs = [], []
            for a, b, rate in RAMPS:
                win = (t >= a) & (t <= b + 1.0)
                e = float(np.max(np.abs(r["psi"][win] - np.pi / 2)))
                k_end = np.searchsorted(t, b)
                lag_angle = float(bs.wrap(r["theta_d"][k_end] - theta[k_end]))
                m[f"{n}_max_bend_error_ramp_{rate:g}_deg"] = float(np.degrees(e))
                # steady rotation: the mean bend error over the ramp's second half
                steady = (t >= 0.5 * (a + b)) & (t <= b)
                m[f"{n}_steady_bend_error_ramp_{rate:g}_deg"] = float(np.degrees(np.mean(
                    np.abs(r["psi"][steady] - np.pi / 2))))
                m[f"{n}_theta_lag_end_ramp_{rate:g}_s"] = lag_angle / rate
                rates.append(rate)
                errs.append(e)
            win = (t >= STEP[0]) & (t < RAMPS[0][0])
            m[f"{n}_max_bend_error_step_deg"] = float(np.degrees(np.max(np.abs(
                r["psi"][win] - np.pi / 2))))
            m[f"{n}_theta_step_settling_2deg_s"] = settling_time(
                t[win] - STEP[0], np.degrees(np.asarray(bs.wrap(r["theta"][win]
                                                                - r["theta_d"][win]))),
                0.0, 0.0, band_abs=2.0)
            slope = np.polyfit(np.log(rates), np.log(errs), 1)[0]
            m[f"{n}_bend_error_exponent"] = float(slope)
            m[f"{n}_final_upright_error_deg"] = float(np.degrees(r["upright_error"][-1]))
            m[f"{n}_final_q1_rad"] = float(r["q"][-1, 0])
            m[f"{n}_crouch_peak_psi_rad"] = float(np.max(r["psi"][t < STEP[0]]))
            m[f"{n}_diverged"] = bool(r["diverged"])
        compare["crouch_rotate_straighten"] = m
        r = _np(runs_l, 0, 0)
        data = {k: r[k] for k in ("t", "q", "psi", "psi_d", "theta", "theta_d", "gamma", "tau")}
        cfg = cfg_common | {"dt": DT_LONG, "ramps_start_end_rate": RAMPS,
                            "theta_step_time_size": STEP, "theta0": THETA0,
                            "psi_steps": [[0.0, np.pi / 2], [22.0, 0.0]],
                            "signed_bend": ROTATE_SIGNED_BEND}
        warn = _check(r, "crouch-rotate-straighten")
        thesis = {"hand_tuned_bend_error_exponent": 2.0}
        notes = ("Step size and ramp durations are ours (the thesis gives the times of the steps "
                 "and the rates). Bend error: max |psi - pi/2| from each ramp's start to 1 s after "
                 "its end; exponent: least-squares slope of log(error) on log(rate). "
                 "The thesis states that the error grows with the square of the rate. "
                 "Bend law in the signed description (bend_swivel.terms(signed_bend)): its crouch "
                 "peak equals the planar balancer's (1.647 rad at pole 7); the plain law's is "
                 "1.75-2.88 rad depending on rounding (docs/balancer3d.md). " + warn)
        if not only or "fig5.25" in only:
            fig = _plot_series(r["t"], [r["psi"], r["psi_d"]], ["psi", "psi_d"], "bend (rad)",
                               T_LONG, "Crouch, rotate, straighten: bend angle")
            write_result(out, "fig5.25", "Crouching, rotating and straightening: bend angle",
                         fig=fig, data=data, metrics=m, config=cfg, thesis=thesis,
                         notes=notes.strip(), chapter=CHAPTER)
        if not only or "fig5.26" in only:
            fig = _plot_series(r["t"], [np.unwrap(r["theta"]), r["theta_d"]],
                               ["theta (unwrapped)", "theta_d"], "robot plane (rad)", T_LONG,
                               "Crouch, rotate, straighten: robot-plane angle")
            write_result(out, "fig5.26", "Crouching, rotating and straightening: plane angle",
                         fig=fig, data=data, metrics=m, config=cfg, thesis=thesis,
                         notes=notes.strip(), chapter=CHAPTER)

    if not only or "swivel_poles" in only:
        _swivel_poles(out, p, sets)

    if not only or "swivel_schedule" in only:
        _swivel_schedule(out, p)

    if len(names) > 1 and (not only or "swivel_compare" in only):
        flat = {f"{case}.{k}": v for case, mm in compare.items() for k, v in mm.items()}
        write_result(out, "swivel_compare", "Hand-tuned vs optimised swivel gains on every case",
                     metrics=flat, config={"swivel_gains": gains_cfg},
                     notes=("Both sets simulated in this run. The batch cost and the 1000-draw "
                            "robustness sweep come from `jaxbal tune-swivel` "
                            "(docs/balancer3d.md)."), chapter=CHAPTER)
    print(f"ch5_balancer3d: {time.perf_counter() - t_start:.1f} s")
    return 0


if __name__ == "__main__":
    sys.exit(main())
