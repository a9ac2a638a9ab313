"""Throughput of batched closed-loop simulation: jaxbal vs NumPy-vectorised RK4 vs scipy.

B closed-loop straightening trajectories of the 2D balancer (momentum controller, p = 7,
perfect model), 3 s each with 1 ms RK4 steps, float64, from random crouches around q2 = -pi/2.
Everything is measured in one process and one run of this script:

* jaxbal: ``jit(vmap(simulate_balancer2d))`` - compile time reported separately, run time the
  median of ``--repeats`` calls;
* NumPy: the same equations and the same RK4, vectorised over the batch with NumPy arrays;
* scipy: ``solve_ivp(RK45, max_step=1e-3)`` in a Python loop over a subset of the batch.

Throughput is "trajectory-steps per second" with the nominal 1 ms step (B * 3000 / time).
Also: scaling of jaxbal's throughput with B, and with the number of host devices (the batch
sharded with ``jax.sharding`` over ``--xla_force_host_platform_device_count=N`` CPU devices, run
in a child process because the flag must be set before JAX starts).

Usage: ``python benchmarks/throughput.py --json out/bench_throughput.json [--quick]``
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import resource
import statistics
import subprocess
import sys
import time
import tracemalloc

import numpy as np
from _timing import time_in_place

T_FINAL, DT, POLE = 3.0, 1e-3, 7.0
N_STEPS = int(round(T_FINAL / DT))


def initial_states(B, seed=0):
    import jax.numpy as jnp

    from jaxbal.robots import balancer2d as b2d

    P = b2d.load_params()
    rng = np.random.default_rng(seed)
    q2 = -np.pi / 2 + rng.uniform(-0.1, 0.1, B)
    q1 = np.asarray(b2d.balanced_q1(P, jnp.asarray(q2))) + rng.uniform(-0.02, 0.02, B)
    return np.stack([q1, q2], -1), np.zeros((B, 2))


# ---------------------------------------------------------------- jaxbal
def jaxbal_fn():
    import jax

    from jaxbal.robots import balancer2d as b2d
    from jaxbal.sim import simulate_balancer2d

    P = b2d.load_params()

    def one(q, dq):
        run = simulate_balancer2d(P, b2d.State(q=q, dq=dq), pole=POLE, command=0.0,
                                  t_final=T_FINAL, dt=DT, save_every=N_STEPS)
        return run.traj.ys.q[-1], run.traj.diverged

    return jax.jit(jax.vmap(one))


def time_jaxbal(q, dq, repeats):
    import jax
    import jax.numpy as jnp

    fn = jaxbal_fn()
    qj, dqj = jnp.asarray(q), jnp.asarray(dq)
    t0 = time.perf_counter()
    compiled = fn.lower(qj, dqj).compile()
    compile_s = time.perf_counter() - t0
    mem = None
    try:
        ma = compiled.memory_analysis()
        mem = {"temp_bytes": int(ma.temp_size_in_bytes),
               "argument_bytes": int(ma.argument_size_in_bytes),
               "output_bytes": int(ma.output_size_in_bytes)}
    except Exception:  # noqa: BLE001 - not every backend reports it
        pass
    times = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        out = compiled(qj, dqj)
        jax.block_until_ready(out)
        times.append(time.perf_counter() - t0)
    return compile_s, times, mem, np.asarray(out[0]), bool(np.any(np.asarray(out[1])))


# ---------------------------------------------------------------- numpy
def numpy_model():
    from jaxbal.control.momentum import pole_placement
    from jaxbal.robots import balancer2d as b2d

    P = b2d.load_params()
    k = {f: float(v) for f, v in b2d.coefficients(P)._asdict().items()}
    gn = {f: float(v) for f, v in pole_placement(P, 0.0, POLE)._asdict().items()}
    return float(P.g), k, gn


def make_rhs(g, k, gn, lib=np):
    """The closed loop's right-hand side ``(q1, q2, d1, d2) -> (d1, d2, dd1, dd2)``, shared by
    the peers: ``lib`` = ``numpy`` for batch arrays, ``math`` for one trajectory (scipy), and
    the same function compiled by numba."""
    c, c1, c2, c3, c4, c5 = k["c"], k["c1"], k["c2"], k["c3"], k["c4"], k["c5"]
    kv, kx, kp, ks, q2d = gn["kv"], gn["kx"], gn["kp"], gn["ks"], gn["q2d"]
    cos, sin = lib.cos, lib.sin

    def rhs(q1, q2, d1, d2):
        cq2, sq2 = cos(q2), sin(q2)
        c1q, s1q = cos(q1), sin(q1)
        c12, s12 = cos(q1 + q2), sin(q1 + q2)
        X = (c4 * c1q + c5 * c12) / c
        dX = -(c4 * s1q * d1 + c5 * s12 * (d1 + d2)) / c
        m11 = c1 + c2 + 2 * c3 * cq2
        m12 = c2 + c3 * cq2
        tau = -kv * dX - kx * X + kp * (m11 * d1 + m12 * d2) + ks * (q2d - q2) + c5 * g * c12
        r1 = (2 * c3 * sq2 * d1 * d2 + c3 * sq2 * d2 * d2) - c4 * g * c1q - c5 * g * c12
        r2 = tau - c3 * sq2 * d1 * d1 - c5 * g * c12
        det = m11 * c2 - m12 * m12
        return d1, d2, (c2 * r1 - m12 * r2) / det, (m11 * r2 - m12 * r1) / det

    return rhs


def run_numpy(q, dq, g, k, gn):
    y = np.concatenate([q.T, dq.T])  # (4, B)
    h = DT
    rhs = make_rhs(g, k, gn)

    def f(y):
        return np.stack(rhs(*y))

    for _ in range(N_STEPS):
        k1 = f(y)
        k2 = f(y + 0.5 * h * k1)
        k3 = f(y + 0.5 * h * k2)
        k4 = f(y + h * k3)
        y = y + (h / 6) * (k1 + 2 * k2 + 2 * k3 + k4)
    return y[:2].T


def time_numba(q, dq, repeats):
    """The same closed loop and RK4 hand-written as scalar loops in numba (a C-like peer):
    ``prange`` over the batch (``parallel``) and a plain loop (``serial``)."""
    try:
        import numba
    except ImportError:
        return None
    import math

    g, k, gn = numpy_model()
    rhs = numba.njit(inline="always")(make_rhs(g, k, gn, math))

    def integrate(Y, n, h):
        for i in numba.prange(Y.shape[0]):
            q1, q2, d1, d2 = Y[i, 0], Y[i, 1], Y[i, 2], Y[i, 3]
            for _ in range(n):
                a1, a2, a3, a4 = rhs(q1, q2, d1, d2)
                b1, b2, b3, b4 = rhs(q1 + 0.5 * h * a1, q2 + 0.5 * h * a2, d1 + 0.5 * h * a3,
                                     d2 + 0.5 * h * a4)
                e1, e2, e3, e4 = rhs(q1 + 0.5 * h * b1, q2 + 0.5 * h * b2, d1 + 0.5 * h * b3,
                                     d2 + 0.5 * h * b4)
                f1, f2, f3, f4 = rhs(q1 + h * e1, q2 + h * e2, d1 + h * e3, d2 + h * e4)
                q1 += h / 6 * (a1 + 2 * b1 + 2 * e1 + f1)
                q2 += h / 6 * (a2 + 2 * b2 + 2 * e2 + f2)
                d1 += h / 6 * (a3 + 2 * b3 + 2 * e3 + f3)
                d2 += h / 6 * (a4 + 2 * b4 + 2 * e4 + f4)
            Y[i, 0], Y[i, 1], Y[i, 2], Y[i, 3] = q1, q2, d1, d2

    out = {"numba": numba.__version__, "threads": numba.config.NUMBA_NUM_THREADS}
    Y0 = np.concatenate([q, dq], 1)
    for label, par in (("parallel", True), ("serial", False)):
        fn = numba.njit(parallel=par)(integrate)
        comp, times, med, Y = time_in_place(fn, Y0, N_STEPS, DT, repeats)
        out[label] = {"compile_s": comp, "run_s": times, "run_median_s": med,
                      "steps_per_s": Y0.shape[0] * N_STEPS / med,
                      "final_q": Y[:, :2]}
    return out


def time_numpy(q, dq, repeats):
    g, k, gn = numpy_model()
    times = []
    tracemalloc.start()
    for _ in range(repeats):
        t0 = time.perf_counter()
        out = run_numpy(q, dq, g, k, gn)
        times.append(time.perf_counter() - t0)
    peak = tracemalloc.get_traced_memory()[1]
    tracemalloc.stop()
    return times, peak, out


# ---------------------------------------------------------------- scipy
def scalar_rhs(g, k, gn):
    """The same closed loop for one trajectory with the ``math`` module (faster than NumPy on
    scalars, so scipy gets its best simple right-hand side)."""
    import math

    rhs = make_rhs(g, k, gn, math)
    return lambda t, y: rhs(*y)


def time_scipy(q, dq, n_sub):
    from scipy.integrate import solve_ivp

    g, k, gn = numpy_model()
    f = scalar_rhs(g, k, gn)
    t0 = time.perf_counter()
    finals, nsteps = [], 0
    for i in range(n_sub):
        sol = solve_ivp(f, (0.0, T_FINAL), np.concatenate([q[i], dq[i]]), method="RK45",
                        max_step=DT, rtol=1e-8, atol=1e-10)
        finals.append(sol.y[:2, -1])
        nsteps += sol.t.size - 1
    return time.perf_counter() - t0, nsteps, np.array(finals)


# ---------------------------------------------------------------- devices (child process)
def devices_child(n_dev, B, repeats):
    os.environ["XLA_FLAGS"] = f"--xla_force_host_platform_device_count={n_dev}"
    import jax
    import jax.numpy as jnp
    from jax.sharding import Mesh, NamedSharding, PartitionSpec

    import jaxbal  # noqa: F401

    q, dq = initial_states(B)
    devs = jax.devices()
    mesh = Mesh(np.array(devs), ("batch",))
    sh = NamedSharding(mesh, PartitionSpec("batch"))
    qj = jax.device_put(jnp.asarray(q), sh)
    dqj = jax.device_put(jnp.asarray(dq), sh)
    fn = jaxbal_fn()
    t0 = time.perf_counter()
    compiled = fn.lower(qj, dqj).compile()
    comp = time.perf_counter() - t0
    times = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        jax.block_until_ready(compiled(qj, dqj))
        times.append(time.perf_counter() - t0)
    print(json.dumps({"devices": len(devs), "B": B, "compile_s": comp, "run_s": times}))


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawTextHelpFormatter)
    ap.add_argument("--json", required=True, help="output file")
    ap.add_argument("--B", type=int, default=10_000)
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--scipy-subset", type=int, default=20)
    ap.add_argument("--quick", action="store_true", help="small sizes (for a smoke run)")
    ap.add_argument("--_devices_child", nargs=3, type=int, help=argparse.SUPPRESS)
    args = ap.parse_args(argv)
    if args._devices_child:
        devices_child(*args._devices_child)
        return 0
    import jax

    import jaxbal  # noqa: F401

    B = 500 if args.quick else args.B
    scales = [1, 10, 100, 1000] if args.quick else [1, 10, 100, 1_000, 10_000, 100_000]
    q, dq = initial_states(B)
    print(f"B = {B}, {N_STEPS} steps of {DT * 1e3:g} ms, float64", flush=True)

    comp, t_jax, mem, fin_jax, div = time_jaxbal(q, dq, args.repeats)
    print(f"jaxbal: compile {comp:.2f} s, run median {statistics.median(t_jax):.3f} s", flush=True)
    t_np, np_peak, fin_np = time_numpy(q, dq, args.repeats)
    print(f"numpy : run median {statistics.median(t_np):.3f} s", flush=True)
    nb = time_numba(q, dq, args.repeats)
    if nb is not None:
        print(f"numba : parallel {nb['parallel']['run_median_s']:.3f} s, serial "
              f"{nb['serial']['run_median_s']:.3f} s ({nb['threads']} threads)", flush=True)
    n_sub = min(args.scipy_subset, B)
    t_sp, sp_steps, fin_sp = time_scipy(q, dq, n_sub)
    print(f"scipy : {n_sub} trajectories in {t_sp:.2f} s", flush=True)

    steps = B * N_STEPS
    r = {
        "jaxbal": {"compile_s": comp, "run_s": t_jax, "run_median_s": statistics.median(t_jax),
                   "steps_per_s": steps / statistics.median(t_jax), "xla_memory": mem,
                   "any_diverged": div},
        "numpy": {"run_s": t_np, "run_median_s": statistics.median(t_np),
                  "steps_per_s": steps / statistics.median(t_np),
                  "tracemalloc_peak_bytes": np_peak},
        "scipy": {"trajectories": n_sub, "run_s": t_sp,
                  "steps_per_s": n_sub * N_STEPS / t_sp, "actual_rk45_steps": sp_steps},
    }
    if nb is not None:
        r["numba"] = {k: ({kk: vv for kk, vv in v.items() if kk != "final_q"}
                          if isinstance(v, dict) else v) for k, v in nb.items()}
        for label in ("parallel", "serial"):
            r[f"ratio_jaxbal_over_numba_{label}"] = (r["jaxbal"]["steps_per_s"]
                                                     / nb[label]["steps_per_s"])
        r["max_abs_q_jaxbal_vs_numba_rad"] = float(np.max(np.abs(fin_jax
                                                                 - nb["parallel"]["final_q"])))
    r["ratio_jaxbal_over_numpy"] = r["jaxbal"]["steps_per_s"] / r["numpy"]["steps_per_s"]
    r["ratio_jaxbal_over_scipy"] = r["jaxbal"]["steps_per_s"] / r["scipy"]["steps_per_s"]
    r["agreement"] = {
        "max_abs_q_jaxbal_vs_numpy_rad": float(np.max(np.abs(fin_jax - fin_np))),
        "max_abs_q_jaxbal_vs_scipy_rad": float(np.max(np.abs(fin_jax[:n_sub] - fin_sp))),
    }
    print(f"ratios: x{r['ratio_jaxbal_over_numpy']:.1f} numpy, "
          f"x{r['ratio_jaxbal_over_scipy']:.0f} scipy", flush=True)

    scaling = []
    for b in scales:
        qb, dqb = initial_states(b)
        reps = args.repeats if b <= 10_000 else max(1, args.repeats)
        c, ts, _, _, _ = time_jaxbal(qb, dqb, reps)
        med = statistics.median(ts)
        scaling.append({"B": b, "compile_s": c, "run_median_s": med,
                        "steps_per_s": b * N_STEPS / med})
        print(f"  B = {b:>6}: {b * N_STEPS / med:.3g} steps/s", flush=True)
    r["scaling_B"] = scaling

    devs = []
    for n_dev in (1, 2):
        out = subprocess.run([sys.executable, __file__, "--json", "-", "--_devices_child",
                              str(n_dev), str(B), str(args.repeats)],
                             capture_output=True, text=True, check=True)
        d = json.loads(out.stdout.strip().splitlines()[-1])
        d["run_median_s"] = statistics.median(d["run_s"])
        d["steps_per_s"] = B * N_STEPS / d["run_median_s"]
        devs.append(d)
        print(f"  {d['devices']} host device(s): {d['steps_per_s']:.3g} steps/s", flush=True)
    r["scaling_devices"] = devs
    r["machine"] = {"platform": platform.platform(), "processor": platform.processor(),
                    "cpu_count": os.cpu_count(), "python": platform.python_version(),
                    "jax": jax.__version__, "numpy": np.__version__,
                    "precision": "float64"}
    r["setup"] = {"B": B, "t_final_s": T_FINAL, "dt_s": DT, "pole": POLE,
                  "repeats": args.repeats}
    r["process_peak_rss_bytes"] = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss * 1024
    os.makedirs(os.path.dirname(os.path.abspath(args.json)), exist_ok=True)
    from jaxbal.io import write_json

    write_json(args.json, r, indent=2)  # strict JSON, via a temporary name
    print(f"wrote {args.json}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
