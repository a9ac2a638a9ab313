"""Chapter 2: compliant contact, coefficient of restitution, fitting D_n, the rolling sphere.

Figure ids: fig2.4, fig2.5 (e(v) of the three laws), cor_convergence (step-size study of the
impact simulation), cor_references (Ramírez series, Hunt–Crossley limit, linear closed form),
fig2.6 / fig2.7 (fits to the SYNTHETIC data sets in data/cor — not the thesis's measurements),
cor_measured (both laws fitted to every MEASURED data set in data/cor, i.e. every file without
``# synthetic: true``; the rms residual of each law),
fig2.9–fig2.14 (rolling sphere) and sphere_convergence.

Usage: ``python -m experiments.ch2_contact --out DIR [--only fig2.4,fig2.9,...]``
"""

from __future__ import annotations

import argparse
import math
import os
import sys
import time
from pathlib import Path

import jax
import jax.numpy as jnp
import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import matplotlib.ticker  # noqa: E402
import numpy as np  # noqa: E402

import jaxbal  # noqa: E402,F401

if not __package__:  # run by path (python experiments/X.py): the repository root on the path
    sys.path.insert(0, os.path.dirname(os.path.dirname(os.path.abspath(__file__))))
from jaxbal import restitution as cor  # noqa: E402
from jaxbal.integrate import rollout  # noqa: E402
from jaxbal.io import write_result  # noqa: E402
from jaxbal.robots import sphere as sp  # noqa: E402

CHAPTER = "Chapter 2: contact"
DATA_DIR = Path(__file__).resolve().parent.parent / "data" / "cor"
KN, DN, MASS = 8.5e6, 3.1e3, 0.154  # §2.3 values, used for the e(v) curves as well
SPHERE_DT = 1e-5  # chosen by sphere_convergence
SPHERE_T = 0.8
_MAIN_RUN: dict = {}

ALL_IDS = ["fig2.4", "fig2.5", "cor_convergence", "cor_references", "fig2.6", "fig2.7",
           "cor_measured", "fig2.9", "fig2.10", "fig2.11", "fig2.12", "fig2.13", "fig2.14",
           "sphere_convergence"]


_BATCH = 64
_E_FNS: dict = {}


def _e(law, v, k, d, m, clamp=True, steps=cor.STEPS_PER_CONTACT):
    """e(v) through one jitted function per (law, clamp, steps), on a fixed padded batch, so
    that each is compiled once for the whole experiment."""
    key = (law, clamp, steps)
    if key not in _E_FNS:
        _E_FNS[key] = jax.jit(lambda vv, kk, dd, mm: cor.restitution(
            vv, kk, dd, mm, law=law, clamp=clamp, steps_per_contact=steps))
    v = np.atleast_1d(np.asarray(v, float))
    n = v.size
    out = []
    for i in range(0, n, _BATCH):
        sl = slice(i, min(i + _BATCH, n))
        cols = [np.broadcast_to(np.asarray(a, float), v.shape)[sl] for a in (v, k, d, m)]
        pad = _BATCH - cols[0].size
        cols = [np.concatenate([c, np.full(pad, c[-1])]) for c in cols]
        out.append(np.asarray(_E_FNS[key](*map(jnp.asarray, cols)))[: _BATCH - pad])
    return np.concatenate(out)


def matched_parameters():
    """HC lambda and linear (K, D) giving the same e as the new law at 1 m/s (for Fig. 2.4).

    lambda from Hunt–Crossley's relation lambda = 3 (1 - e) K / (2 v); the linear K gives the
    Hertz contact time at 1 m/s, and D gives e through the closed form.
    """
    e1 = float(_e("new", np.array([1.0]), KN, DN, MASS)[0])
    lam = 1.5 * KN * (1.0 - e1) / 1.0
    tc = float(cor.elastic_contact_time(KN, MASS, 1.0, 1.5))
    k_lin = MASS * (math.pi / tc) ** 2
    zeta = -math.log(e1) / math.sqrt(math.pi**2 + math.log(e1) ** 2)
    d_lin = 2.0 * zeta * math.sqrt(k_lin * MASS)
    return e1, lam, k_lin, d_lin


def fig_2_4(out):
    v = np.linspace(0.02, 3.0, 60)
    e1, lam, k_lin, d_lin = matched_parameters()
    e_new = _e("new", v, KN, DN, MASS)
    e_hc = _e("hunt-crossley", v, KN, lam, MASS)
    e_lin = _e("linear", v, k_lin, d_lin, MASS, clamp=False)
    fig, ax = plt.subplots(figsize=(6, 4))
    ax.plot(v, e_new, label=f"new law (2.16), $D_n$={DN:g}")
    ax.plot(v, e_hc, label=f"Hunt–Crossley (2.2), $\\lambda$={lam:.3g}")
    ax.plot(v, e_lin, label=f"linear, K={k_lin:.3g}, D={d_lin:.3g}")
    ax.set_xlabel("impact velocity (m/s)")
    ax.set_ylabel("coefficient of restitution e")
    ax.legend()
    ax.grid(alpha=0.3)
    write_result(out, "fig2.4", "Coefficient of restitution vs impact velocity, three laws",
                 fig=fig, data={"v": v, "e_new": e_new, "e_hc": e_hc, "e_linear": e_lin},
                 metrics={"e_at_1ms": e1, "linear_e_spread": float(np.ptp(e_lin)),
                          "new_e_range": [float(e_new.min()), float(e_new.max())],
                          "hc_e_range": [float(e_hc.min()), float(e_hc.max())]},
                 config={"K_n": KN, "D_n": DN, "m": MASS, "lambda_hc": lam, "K_linear": k_lin,
                         "D_linear": d_lin, "gravity": 0.0,
                         "matching": "lambda and (K, D) give the new law's e at 1 m/s"},
                 notes="Zero gravity. The linear law (sticky Kelvin–Voigt, contact ends at z = 0) "
                       "gives a constant e; both nonlinear laws give e falling with v. The thesis "
                       "does not state the parameters of its Fig. 2.4; these are matched at 1 m/s.",
                 chapter=CHAPTER)


def _loglin(v, e):
    x = np.log10(v)
    a, b = np.polyfit(x, e, 1)
    pred = a * x + b
    r2 = 1.0 - np.sum((e - pred) ** 2) / np.sum((e - e.mean()) ** 2)
    return float(a), float(r2), float(np.max(np.abs(e - pred)))


def fig_2_5(out):
    v = np.geomspace(0.01, 10.0, 61)
    dns = [1e3, 3.1e3, 1e4]
    lams = [0.03, 0.1, 0.3]  # lambda / K_n, s/m
    fig, ax = plt.subplots(figsize=(6, 4))
    metrics, data = {}, {"v": v}
    for dn in dns:
        e = _e("new", v, KN, dn, MASS)
        slope, r2, dev = _loglin(v, e)
        metrics[f"new_Dn={dn:g}"] = {"slope_per_decade": slope, "R2": r2, "max_dev": dev}
        data[f"new_{dn:g}"] = e
        ax.semilogx(v, e, "-", label=f"new, $D_n$={dn:g}")
    for lam in lams:
        e = _e("hunt-crossley", v, KN, lam * KN, MASS)
        ok = np.isfinite(e)
        slope, r2, dev = _loglin(v[ok], e[ok])
        key = f"hc_lambda={lam * KN:.3g}"
        metrics[key] = {"slope_per_decade": slope, "R2": r2, "max_dev": dev,
                        "no_rebound_points": int(np.sum(~ok))}
        data[key] = e
        ax.semilogx(v, e, "--", label=f"HC, $\\lambda$={lam * KN:.3g}")
    ax.set_xlabel("impact velocity (m/s), log scale")
    ax.set_ylabel("e")
    ax.legend(fontsize=8)
    ax.grid(alpha=0.3, which="both")
    write_result(out, "fig2.5", "e vs log impact velocity: new law vs Hunt–Crossley",
                 fig=fig, data=data, metrics=metrics,
                 config={"K_n": KN, "m": MASS, "v_range": [0.01, 10.0], "D_n": dns,
                         "lambda": [lam * KN for lam in lams]},
                 notes="slope_per_decade and R2 are those of a straight-line fit of e against "
                       "log10(v) over 0.01-10 m/s: the new law is close to linear in log v "
                       "(R2 near 1), Hunt–Crossley is not. Hunt–Crossley with the no-sticky rule gives "
                       "no rebound once lambda v > K (no_rebound_points; left out of its fit).",
                 chapter=CHAPTER)


def cor_convergence(out):
    v = np.array([0.01, 0.1, 1.0, 3.0])
    e1, lam, k_lin, d_lin = matched_parameters()
    cases = {"new": (KN, DN, True), "hunt-crossley": (KN, lam, True),
             "linear": (k_lin, d_lin, False)}
    ns_by_law = {"new": [32, 64, 128, 256], "hunt-crossley": [64, 128],
                 "linear": [64, 128]}
    metrics, data = {}, {}
    fig, ax = plt.subplots(figsize=(6, 4))
    for law, (k, d, clamp) in cases.items():
        ns = ns_by_law[law]
        ref = _e(law, v, k, d, MASS, clamp, steps=1024)
        errs = [float(np.max(np.abs(_e(law, v, k, d, MASS, clamp, steps=n) - ref))) for n in ns]
        orders = [math.log2(a / b) if b > 0 else float("nan")
                  for a, b in zip(errs, errs[1:], strict=False)]
        metrics[law] = {"max_err_vs_N1024": dict(zip(map(str, ns), errs, strict=True)),
                        "N": ns,
                        "observed_orders": orders,
                        "err_at_default": errs[ns.index(cor.STEPS_PER_CONTACT)]}
        if law == "new":
            metrics[law]["err_at_fit_steps"] = errs[ns.index(cor.FIT_STEPS_PER_CONTACT)]
        data[law] = np.array(errs)
        data[f"N_{law}"] = np.array(ns)
        ax.loglog(ns, errs, "o-", label=law)
    ax.set_xlabel("RK4 steps per elastic contact time")
    ax.set_ylabel("max |e - e(N=1024)| over v")
    ax.legend()
    ax.grid(alpha=0.3, which="both")
    write_result(out, "cor_convergence", "Step-size study of the impact simulation",
                 fig=fig, data=data,
                 metrics={**metrics, "default_steps_per_contact": cor.STEPS_PER_CONTACT,
                          "fit_steps_per_contact": cor.FIT_STEPS_PER_CONTACT},
                 config={"v": v, "K_n": KN, "D_n": DN, "lambda": lam, "K_lin": k_lin,
                         "D_lin": d_lin, "m": MASS},
                 notes="The step is the Hertz (or linear) contact time over N; errors against "
                       "N = 1024. The default N and the fit's N are chosen from this table.",
                 chapter=CHAPTER)


def cor_references(out):
    x = np.array([0.005, 0.01, 0.02, 0.03, 0.05])
    dn = x * KN / (KN / MASS) ** 0.4
    ones = np.ones_like(x)
    e_sticky = _e("new", ones, KN, dn, MASS, clamp=False)
    e_clamped = _e("new", ones, KN, dn, MASS, clamp=True)
    series = np.asarray(cor.ramirez_series(1.0, KN, dn, MASS))
    lam = KN * np.array([1e-4, 1e-3, 1e-2])  # lambda v / K at v = 1 m/s
    e_hc = _e("hunt-crossley", ones[:3], KN, lam, MASS)
    hc_ref = np.asarray(cor.hunt_crossley_small_limit(1.0, KN, lam))
    ks, ds = 1e5, np.array([10.0, 50.0, 100.0])
    v3 = np.array([0.1, 1.0, 3.0])
    lin = np.array([_e("linear", v3, ks, d, MASS, clamp=False) for d in ds])
    lin_ref = np.asarray(cor.linear_restitution(ks, ds, MASS))[:, None]
    linc = np.array([_e("linear", v3, ks, d, MASS, clamp=True) for d in ds])
    linc_ref = np.asarray(cor.linear_restitution_clamped(ks, ds, MASS))[:, None]
    metrics = {
        "ramirez_x": x,
        "ramirez_sticky_minus_series": e_sticky - series,
        "ramirez_max_abs_dev": float(np.max(np.abs(e_sticky - series))),
        "ramirez_dev_over_x3": (e_sticky - series) / x**3,
        "clamped_minus_series": e_clamped - series,
        "hc_lambda_v_over_K": lam / KN,
        "hc_rel_dev_of_1_minus_e": (1 - e_hc) / (1 - hc_ref) - 1,
        "linear_sticky_max_abs_dev": float(np.max(np.abs(lin - lin_ref))),
        "linear_sticky_e": lin_ref[:, 0],
        "linear_clamped_max_abs_dev": float(np.max(np.abs(linc - linc_ref))),
    }
    write_result(out, "cor_references", "Impact simulation against published formulas",
                 metrics=metrics,
                 config={"K_n": KN, "m": MASS, "linear_K": ks, "linear_D": ds},
                 notes="Ramírez et al. (PRE 60, 4465, 1999): 1 - e = 1.15344 x - 0.79826 x^2 + "
                       "O(x^3) for the law with sticky force allowed (contact ends at z = 0); the "
                       "deviation is O(x^3). With the no-sticky rule (2.22) contact ends earlier "
                       "and e differs at higher order (clamped_minus_series). Hunt–Crossley: "
                       "1 - e -> (2/3)(lambda/K) v. Linear: exp(-zeta pi/sqrt(1-zeta^2)) (sticky) "
                       "and the clamped closed form (Schwager & Pöschel 2007).", chapter=CHAPTER)


def is_synthetic(ds) -> bool:
    """A data set generated from a law (``# synthetic: true``), not measured."""
    return str(ds.meta.get("synthetic", "")).strip().lower() in ("true", "yes", "1")


def _fit_figs(out, only):
    all_paths = sorted(DATA_DIR.glob("*.csv"))
    all_sets = [cor.read_cor_csv(p) for p in all_paths]
    if "cor_measured" in only:
        cor_measured(out, [ds for ds in all_sets if not is_synthetic(ds)])
    pairs = [(p, ds) for p, ds in zip(all_paths, all_sets, strict=True) if is_synthetic(ds)]
    if not pairs or not ("fig2.6" in only or "fig2.7" in only):
        return
    paths, sets = [p for p, _ in pairs], [ds for _, ds in pairs]
    fits_new = cor.fit_damping(sets, "new")
    fits_hc = cor.fit_damping(sets, "hunt-crossley") if "fig2.7" in only else None
    vv = np.geomspace(0.04, 6.0, 50)
    n = len(sets)
    cols = 3
    rows = math.ceil(n / cols)
    for fig_id in ("fig2.6", "fig2.7"):
        if fig_id not in only:
            continue
        fig, axes = plt.subplots(rows, cols, figsize=(11, 3.2 * rows), squeeze=False)
        metrics = {}
        for i, (ds, fn) in enumerate(zip(sets, fits_new, strict=True)):
            ax = axes[i // cols, i % cols]
            ax.semilogx(ds.v, ds.e, "k.", ms=3, label="synthetic data")
            ax.semilogx(vv, _e("new", vv, ds.kn, fn.d, ds.mass), "b-", label="new law fit")
            true = float(ds.meta.get("dn_true", "nan"))
            m = {"D_n_fit": fn.d, "D_n_sigma": fn.d_sigma, "D_n_true": true,
                 "rel_error": fn.d / true - 1.0, "z_score": (fn.d - true) / fn.d_sigma,
                 "rms_new": fn.rms, "converged_new": fn.converged, "K_n": ds.kn,
                 "mass": ds.mass, "n": fn.n}
            if fig_id == "fig2.7" and fits_hc is not None:
                fh = fits_hc[i]
                ax.semilogx(vv, _e("hunt-crossley", vv, ds.kn, fh.d, ds.mass),
                            "r--", label="Hunt–Crossley fit")
                m.update({"lambda_fit": fh.d, "lambda_sigma": fh.d_sigma, "rms_hc": fh.rms,
                          "converged_hc": fh.converged})
            metrics[ds.name] = m
            ax.set_title(ds.name, fontsize=8)
            ax.set_ylim(0, 1.05)
            ax.grid(alpha=0.3, which="both")
            if i == 0:
                ax.legend(fontsize=7)
        for j in range(n, rows * cols):
            axes[j // cols, j % cols].axis("off")
        fig.supxlabel("impact velocity (m/s), log scale")
        fig.supylabel("e")
        errs = [abs(m["rel_error"]) for m in metrics.values()]
        summary = {"max_abs_rel_error_Dn": max(errs), "all_within_1pct": bool(max(errs) < 0.01)}
        if fig_id == "fig2.7":
            summary["rms_new_mean"] = float(np.mean([m["rms_new"] for m in metrics.values()]))
            summary["rms_hc_mean"] = float(np.mean([m["rms_hc"] for m in metrics.values()]))
        title = ("Fits of the new law to SYNTHETIC COR data (geometries of Fig. 2.6)"
                 if fig_id == "fig2.6" else
                 "New law vs Hunt–Crossley fits to SYNTHETIC COR data (cf. Fig. 2.7)")
        write_result(out, fig_id, title, fig=fig, metrics={**summary, **metrics},
                     config={"files": [str(p.name) for p in paths],
                             "fit_steps_per_contact": cor.FIT_STEPS_PER_CONTACT},
                     notes="The data are synthetic (generated by scripts/make_synthetic_cor.py "
                           "from the new law with a known D_n and noise sd 0.005 in e), not the "
                           "measurements of Goldsmith (1960) and Kuwabara & Kono (1987) shown in "
                           "the thesis. They test that the fit recovers D_n; K_n is fixed from "
                           "jaxbal/configs/materials.toml. Gaps in a Hunt–Crossley curve are speeds at which "
                           "the impact had not ended within 1.5 elastic contact times (strong "
                           "damping); the simulation flags them (NaN) and the fit counts them "
                           "as e = 0, so such a fit is marked converged_hc = false when it "
                           "does not settle.", chapter=CHAPTER)


def rms_residual(ds, law, d, steps=cor.FIT_STEPS_PER_CONTACT):
    """RMS of e_model(v) - e over a data set, with the fit's rule that an impact without a
    rebound counts as e = 0 (the quantity fit_damping minimises)."""
    e = _e(law, ds.v, ds.kn, d, ds.mass, steps=steps)
    e = np.where(np.isfinite(e), e, 0.0)
    return float(np.sqrt(np.mean((e - ds.e) ** 2)))


def cor_measured(out, sets):
    """cor_measured: the new law (2.16) and Hunt–Crossley (2.2) fitted to each measured set, one
    damping parameter each with K_n fixed from the file's metadata (as §2.1.2 does)."""
    notes = ("Measured (v, e) data sets of data/cor (files without '# synthetic: true'); "
             "K_n and the mass from each file's metadata, only D_n (new law) or lambda "
             "(Hunt–Crossley) fitted, by least squares in e; rms_* is the RMS residual in e. "
             "§2.1.2 claims the new law fits measured data better than Hunt–Crossley.")
    if not sets:
        write_result(out, "cor_measured", "Both laws fitted to MEASURED restitution data",
                     metrics={"measured_datasets": 0}, chapter=CHAPTER,
                     notes="No measured (v, e) data set is shipped in data/cor (its README "
                           "says what was looked for). " + notes)
        return
    fits_new = cor.fit_damping(sets, "new")
    fits_hc = cor.fit_damping(sets, "hunt-crossley")
    vv_all = np.concatenate([ds.v for ds in sets])
    vv = np.geomspace(0.7 * vv_all.min(), 1.4 * vv_all.max(), 50)
    n = len(sets)
    cols = min(n, 3)
    rows = math.ceil(n / cols)
    fig, axes = plt.subplots(rows, cols, figsize=(3.7 * cols, 3.2 * rows), squeeze=False)
    metrics = {"measured_datasets": n}
    for i, (ds, fn, fh) in enumerate(zip(sets, fits_new, fits_hc, strict=True)):
        ax = axes[i // cols, i % cols]
        ax.semilogx(ds.v, ds.e, "k.", ms=4, label="measured")
        ax.semilogx(vv, _e("new", vv, ds.kn, fn.d, ds.mass), "b-", label="new law fit")
        ax.semilogx(vv, _e("hunt-crossley", vv, ds.kn, fh.d, ds.mass), "r--",
                    label="Hunt–Crossley fit")
        ax.set_title(ds.name, fontsize=8)
        ax.grid(alpha=0.3, which="both")
        # a range under a decade would label every minor tick, one on top of the other
        ax.xaxis.set_minor_formatter(matplotlib.ticker.NullFormatter())
        ax.xaxis.set_major_formatter(matplotlib.ticker.ScalarFormatter())
        ax.xaxis.set_major_locator(matplotlib.ticker.LogLocator(subs=(1.0, 2.0, 5.0)))
        if i == 0:
            ax.legend(fontsize=7)
        metrics[ds.name] = {
            "n": fn.n, "v_min_m_s": float(ds.v.min()), "v_max_m_s": float(ds.v.max()),
            "K_n": ds.kn, "mass_kg": ds.mass,
            "D_n_fit": fn.d, "D_n_sigma": fn.d_sigma, "rms_new": fn.rms,
            "converged_new": fn.converged,
            "lambda_fit": fh.d, "lambda_sigma": fh.d_sigma, "rms_hc": fh.rms,
            "converged_hc": fh.converged,
            "rms_new_over_rms_hc": fn.rms / fh.rms if fh.rms > 0 else float("nan"),
            "source": ds.meta.get("source", "")}
    for j in range(n, rows * cols):
        axes[j // cols, j % cols].axis("off")
    fig.supxlabel("impact velocity (m/s), log scale")
    fig.supylabel("e")
    metrics["new_law_lower_rms_count"] = sum(
        1 for fn, fh in zip(fits_new, fits_hc, strict=True) if fn.rms < fh.rms)
    write_result(out, "cor_measured", "Both laws fitted to MEASURED restitution data", fig=fig,
                 metrics=metrics, notes=notes, chapter=CHAPTER,
                 config={"files": [Path(ds.path).name for ds in sets],
                         "fit_steps_per_contact": cor.FIT_STEPS_PER_CONTACT})


def simulate_sphere(dt=SPHERE_DT, T=SPHERE_T, save_dt=2e-5):
    p = sp.thesis_params()
    s0 = sp.initial_state()
    save = max(int(round(save_dt / dt)), 1)
    n = int(round(T / dt))
    n -= n % save

    def f(t, y, a):
        return sp.dynamics(a, y)

    tr = jax.jit(lambda pp: rollout(f, s0, dt=dt, n_steps=n, args=pp, save_every=save))(p)
    return p, tr


def _intervals(mask, ts):
    """Start/end times of the runs of True in ``mask``."""
    m = np.concatenate([[False], mask, [False]]).astype(int)
    d = np.diff(m)
    starts, ends = np.where(d == 1)[0], np.where(d == -1)[0] - 1
    return [(float(ts[a]), float(ts[b])) for a, b in zip(starts, ends, strict=True)]


def sphere_analysis(p, tr):
    ts = np.asarray(tr.ts)
    ys = tr.ys
    fn, ft, _ = sp.contact_forces(p, ys)
    fn, ft = np.asarray(fn), np.asarray(ft)
    h = np.asarray(sp.lowest_point_height(p, ys))
    vp = np.asarray(sp.contact_point_velocity(p, ys))
    cx = np.asarray(ys.c[:, 0])
    # stick: the friction force is the stick force (inside the cone) while in contact
    stick = np.asarray(sp.sticking(p, ys))
    contact = fn > 0
    ivs = _intervals(contact, ts)
    last_end = ts[-1]
    continuous = [iv for iv in ivs if iv[1] >= last_end - 1e-12]
    t_cont = continuous[0][0] if continuous else float("nan")
    bounces = len(ivs) - (1 if continuous else 0)
    first = ivs[0] if ivs else (float("nan"), float("nan"))
    in_first = (ts >= first[0]) & (ts <= first[1])
    stick_first = _intervals(stick & in_first, ts)
    q_drift = float(np.max(np.abs(np.linalg.norm(np.asarray(ys.q), axis=1) - 1.0)))
    v_final = np.asarray(ys.v[-1])
    metrics = {
        "diverged": bool(tr.diverged),
        "bounce_count": bounces,
        "time_to_continuous_contact_s": t_cont,
        "contact_intervals": len(ivs),
        "first_bounce_s": list(first),
        "force_min_N": float(fn.min()),
        "force_max_N": float(fn.max()),
        "stick_intervals_first_bounce_s": stick_first,
        "stick_total_first_bounce_ms": 1e3 * sum(b - a for a, b in stick_first),
        "final_contact_point_speed": float(np.linalg.norm(vp[-1, :2])),
        "final_com_speed_x": float(v_final[0]),
        "rolling_prediction_5_7_v0": 5.0 / 7.0 * 0.5,
        "final_com_x": float(cx[-1]),
        "quaternion_norm_drift": q_drift,
    }
    return dict(ts=ts, fn=fn, ft=ft, h=h, vp=vp, cx=cx, stick=stick, first=first,
                metrics=metrics)


def sphere_figs(out, only, a, p):
    ts, m = a["ts"], a["metrics"]
    cfg = {"R": p.R, "m": p.m, "mu": p.contact.mu, "K_n": p.contact.kn, "K_t": p.contact.kt,
           "D_n": p.contact.dn, "D_t": p.contact.dt, "dt": SPHERE_DT, "T": SPHERE_T,
           "initial": "CoM at 0.10 m, velocity (0.5, 0.5, 0) m/s, no spin"}
    f0, f1 = a["first"]
    pad = 0.5e-3
    win = (ts >= f0 - pad) & (ts <= f1 + pad)

    def save(fig_id, title, fig, data, notes=""):
        if fig_id in only:
            write_result(out, fig_id, title, fig=fig, data=data, metrics=m, config=cfg,
                         notes=notes, chapter=CHAPTER)
        plt.close(fig)

    fig, ax = plt.subplots(figsize=(6, 3.5))
    ax.plot(ts, 1e3 * a["h"])
    ax.set_xlabel("t (s)")
    ax.set_ylabel("height of lowest point (mm)")
    ax.grid(alpha=0.3)
    save("fig2.9", "Height of the sphere's lowest point", fig, {"t": ts, "h": a["h"]})
    fig, ax = plt.subplots(figsize=(6, 3.5))
    ax.plot(ts, a["fn"])
    ax.set_xlabel("t (s)")
    ax.set_ylabel("normal force (N)")
    ax.grid(alpha=0.3)
    save("fig2.10", "Contact normal force", fig, {"t": ts, "fn": a["fn"]})
    fig, ax = plt.subplots(figsize=(6, 3.5))
    ax.plot(1e3 * ts[win], a["fn"][win], ".-", ms=2)
    ax.set_xlabel("t (ms)")
    ax.set_ylabel("normal force (N)")
    ax.grid(alpha=0.3)
    save("fig2.11", "Normal force, first bounce enlarged", fig,
         {"t": ts[win], "fn": a["fn"][win]},
         "Continuous, starts and ends at zero, never negative (force_min_N).")
    fig, ax = plt.subplots(figsize=(6, 3.5))
    ax.plot(ts, a["ft"][:, 0])
    ax.set_xlabel("t (s)")
    ax.set_ylabel("friction force x (N)")
    ax.grid(alpha=0.3)
    save("fig2.12", "Friction force in x", fig, {"t": ts, "fx": a["ft"][:, 0]})
    fig, ax = plt.subplots(figsize=(6, 3.5))
    ax.plot(1e3 * ts[win], a["ft"][win, 0], ".-", ms=2, label="friction x")
    st = a["stick"] & win
    ax.plot(1e3 * ts[st], a["ft"][st, 0], "r.", ms=4, label="stick")
    ax.set_xlabel("t (ms)")
    ax.set_ylabel("friction force x (N)")
    ax.legend()
    ax.grid(alpha=0.3)
    save("fig2.13", "Friction force in x, first bounce enlarged (stick marked)", fig,
         {"t": ts[win], "fx": a["ft"][win, 0], "stick": a["stick"][win]})
    fig, ax1 = plt.subplots(figsize=(6, 3.5))
    ax1.plot(ts, a["cx"], "b-", label="CoM x (m)")
    ax1.set_xlabel("t (s)")
    ax1.set_ylabel("CoM x (m)", color="b")
    ax2 = ax1.twinx()
    ax2.plot(ts, a["vp"][:, 0], "r-", lw=0.8, label="contact-point velocity x (m/s)")
    ax2.set_ylabel("contact-point velocity x (m/s)", color="r")
    ax1.grid(alpha=0.3)
    save("fig2.14", "CoM position and contact-point velocity in x", fig,
         {"t": ts, "cx": a["cx"], "vpx": a["vp"][:, 0]},
         "The contact-point velocity goes to ~0 while the CoM keeps moving: the sphere rolls. "
         "Friction is horizontal and acts at CP = (0, 0, -R), so I w_y + m R v_x is conserved "
         "and rolling without slip gives v_x = (5/7) v0.")


def sphere_convergence(out):
    rows = {}
    for dt in (2e-5, 1e-5, 5e-6):
        if dt == SPHERE_DT and _MAIN_RUN:
            m = _MAIN_RUN["metrics"]
        else:
            p, tr = simulate_sphere(dt=dt)
            m = sphere_analysis(p, tr)["metrics"]
        rows[f"{dt:g}"] = {k: m[k] for k in ("diverged", "bounce_count",
                                              "time_to_continuous_contact_s", "force_max_N",
                                              "stick_total_first_bounce_ms", "final_com_x",
                                              "final_contact_point_speed")}
    write_result(out, "sphere_convergence", "Step-size study of the rolling sphere",
                 metrics=rows, config={"T": SPHERE_T, "chosen_dt": SPHERE_DT},
                 notes="Metrics of the rolling-sphere run for three RK4 step sizes; the "
                       "chosen step is the one whose metrics agree with the next halving.",
                 chapter=CHAPTER)


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--out", required=True)
    ap.add_argument("--only", default=None, help="comma-separated figure ids")
    args = ap.parse_args(argv)
    from experiments._common import check_out_arg

    check_out_arg(ap, args.out)
    only = ALL_IDS if not args.only else args.only.split(",")
    unknown = [i for i in only if i not in ALL_IDS]
    if unknown:
        ap.error(f"unknown figure id(s) {unknown}; known: {ALL_IDS}")
    out = Path(args.out)
    t0 = time.perf_counter()
    steps = [("fig2.4", fig_2_4), ("fig2.5", fig_2_5), ("cor_convergence", cor_convergence),
             ("cor_references", cor_references)]
    for fid, fn in steps:
        if fid in only:
            fn(out)
            print(f"  {fid}: {time.perf_counter() - t0:.1f} s", flush=True)
    if "fig2.6" in only or "fig2.7" in only or "cor_measured" in only:
        _fit_figs(out, only)
        print(f"  fits: {time.perf_counter() - t0:.1f} s", flush=True)
    sphere_ids = [i for i in only if i in ("fig2.9", "fig2.10", "fig2.11", "fig2.12",
                                           "fig2.13", "fig2.14")]
    if sphere_ids:
        p, tr = simulate_sphere()
        if bool(tr.diverged):
            print("  sphere simulation DIVERGED", file=sys.stderr)
        analysis = sphere_analysis(p, tr)
        _MAIN_RUN["metrics"] = analysis["metrics"]
        sphere_figs(out, sphere_ids, analysis, p)
        print(f"  sphere: {time.perf_counter() - t0:.1f} s", flush=True)
    if "sphere_convergence" in only:
        sphere_convergence(out)
        print(f"  sphere_convergence: {time.perf_counter() - t0:.1f} s", flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
