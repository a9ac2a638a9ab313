"""Throughput of the contact robots against the 2D balancer, the code as it was, and numba.

One run of this script measures, each in a child process of its own (sequentially, so that no
two compete for the cores):

* this tree's jaxbal (``--tree`` = the checkout the script lives in);
* the code as it was (``--baseline REV``, default the commit at which the work on the contact
  robots' speed began), checked out into a temporary ``git worktree`` and timed with the same
  workloads; ``--no-baseline`` skips it;
* a peer a user would write instead: the hopper's plant (same equations, same planar contact
  law (4.7)-(4.8) with its regularisations, same RK4 and step) in numba, ``@njit(parallel=True)``
  with ``prange`` over the batch, and the same without ``parallel`` (numba is in the ``bench``
  extra: ``pip install -e '.[bench]'``).

Workloads (float64; compile and run time separately, run time the median of ``--repeats``
calls, a single call where one takes longer than 20 s):

* ``hop``: the thesis hop (eta^d = (2.04, -1.45, -4.4, 7.5), L_H = 0.5 m, the config's
  h = 5e-5 s and period = 1e-4 s, launch_duration = 1.6 s, pole_balance = 5, save_every = 100;
  5 s: 50 000 controller ticks and 100 000 RK4 steps), B = 1 and vmapped B = 64 and 256 launch
  states near the thesis's, B = 64 random draws from twice the thesis's box, ``jacfwd`` of hop
  length and landing capture error with respect to eta^d (4 tangents) and ``grad`` of the hop
  length (checkpointed), B = 1;
* ``plant``: the hopper's plant alone, zero torque, 50 000 RK4 steps of 1e-4 s from a rocking
  stance, B = 1 and 64 (the numba comparison);
* ``b3d``: the 3D balancer's 5-s closed loop (Table 5.3 case 1, hand-tuned swivel gains,
  dt = 1e-3), B = 1 and 1 000 (starts perturbed by up to 0.01 rad): ``b3d_b1000`` is ``vmap``
  of the one-trajectory loop, ``b3d_b1000_lanes`` the library's batch
  (``jaxbal.optimise.gains.simulate_batch``, the runs as one structure-of-arrays state), both
  on one device, and ``b3d_b1000_batch`` the library's batch through
  ``jaxbal.parallel.sharded`` (split over every local device: one CPU host device per core by
  default); in trees without them, the vmapped batch;
* ``wheel``: the wheel-foot balancer (R = 5 cm) straightening from the crouch, 3 s, dt = 1e-3,
  B = 1 and 1 000;
* ``b2d``: the 2D balancer's 3-s straightening (p = 7, dt = 1e-3), B = 1 and 1 000: the
  yardstick;
* ``sharded``: the B = 64 plant and hop batches and the B = 1 000 2D batch split over all cores
  as host devices
  (``--xla_force_host_platform_device_count``, ``NamedSharding`` over a 1-D mesh), the
  like-for-like comparison with numba's ``prange``.

Usage: ``python benchmarks/contact_throughput.py --json out/bench_contact.json [--quick]``
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import resource
import shutil
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np
from _timing import time_in_place

HERE = Path(__file__).resolve().parent
ROOT = HERE.parent
#: the commit at which the contact robots' speed work began (the code "as it was")
BASELINE = "5f9663a"
THESIS_ETA = (2.04, -1.45, -4.4, 7.5)
HOP_STEPS = 100_000          # RK4 steps of one hop (5 s at h = 5e-5 s)
HOP_TICKS = 50_000           # controller ticks of one hop (period 1e-4 s)
PLANT_STEPS, PLANT_DT = 50_000, 1e-4


# ============================================================== worker (one tree, one process)
def _timed(fn, args, repeats):
    import jax

    if getattr(fn, "host_level", False):
        return _timed_host(fn, args, repeats)
    t0 = time.perf_counter()
    compiled = jax.jit(fn).lower(*args).compile()
    compile_s = time.perf_counter() - t0
    temp = None
    try:
        temp = int(compiled.memory_analysis().temp_size_in_bytes)
    except Exception:  # noqa: BLE001 - not every backend reports it
        pass
    times, out = [], None
    for i in range(repeats):
        t0 = time.perf_counter()
        out = jax.block_until_ready(compiled(*args))
        times.append(time.perf_counter() - t0)
        if i == 0 and times[0] > 20.0:
            break
    return {"compile_s": compile_s, "run_s": statistics.median(times), "runs": len(times),
            "temp_bytes": temp, "_compiled": compiled}, out


def _timed_host(fn, args, repeats):
    """A batch run through ``jaxbal.parallel`` (split over the devices on concrete arrays): the
    first call compiles (once per device, in threads) and runs; its compile time is the first
    call's time less the median of the later calls."""
    import jax

    t0 = time.perf_counter()
    out = jax.block_until_ready(fn(*args))
    first = time.perf_counter() - t0
    times = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        out = jax.block_until_ready(fn(*args))
        times.append(time.perf_counter() - t0)
        if times[0] > 20.0:
            break
    run = statistics.median(times)
    return {"compile_s": max(first - run, 0.0), "run_s": run, "runs": len(times),
            "temp_bytes": None, "devices": jax.local_device_count(), "_compiled": fn}, out


#: ratios measured by alternating the two workloads (the machine's speed drifts by up to 2.5x
#: over minutes, so two workloads timed minutes apart do not give a ratio)
PAIRS = {"hop_batch_over_b2d_batch_paired": ("hop_b64", "b2d_b1000"),
         "jacfwd_over_forward_paired": ("hop_jacfwd", "hop_b1"),
         "grad_over_forward_paired": ("hop_grad", "hop_b1")}


def _paired(compiled: dict, args: dict, rounds: int) -> dict:
    import jax

    out = {}
    for key, (a, b) in PAIRS.items():
        if a not in compiled or b not in compiled:
            continue
        ratios = []
        for _ in range(rounds):
            t = []
            for name in (a, b):
                t0 = time.perf_counter()
                jax.block_until_ready(compiled[name](*args[name]))
                t.append(time.perf_counter() - t0)
            ratios.append(t[0] / t[1])
        out[key] = {"median": statistics.median(ratios), "min": min(ratios),
                    "max": max(ratios), "rounds": rounds, "of": [a, b]}
        print(f"  {key}: median {out[key]['median']:.2f} (range {min(ratios):.2f}-"
              f"{max(ratios):.2f}, {rounds} alternating rounds)", file=sys.stderr, flush=True)
    return out


def _near(n, seed=0):
    rng = np.random.default_rng(seed)
    return np.asarray(THESIS_ETA) + rng.uniform(-1, 1, (n, 4)) * np.array([0.005, 0.005, 0.02,
                                                                             0.02])


def _box(n, seed=1):
    lo, hi = np.array([2.0, -1.4, -4.25, 7.2]), np.array([2.07, -1.5, -4.55, 7.8])
    mid, half = 0.5 * (lo + hi), 0.5 * (hi - lo)
    return mid + 2.0 * half * np.random.default_rng(seed).uniform(-1, 1, (n, 4))


def _hopper_config():
    """The hopper's parameters and ``[simulation]`` settings, from this tree or from a tree
    whose ``load_params`` still returned both (the code as filed)."""
    from jaxbal.robots import hopper2d as hop

    r = hop.load_params()
    return (r, hop.simulation_settings()) if isinstance(r, hop.HopperParams) else r


def hop_functions():
    """The thesis hop as the benchmarks time it (config step, launch 1.6 s, pole 5, L_H = 0.5 m),
    of the launch state ``eta``: ``summary(eta, checkpoint=False)`` (hop_summary's dict),
    ``forward(eta)`` (hop length, capture error, rebalanced, diverged) and ``pair(eta)`` (the
    hop length and capture error stacked, the Jacobian's outputs)."""
    import jax.numpy as jnp

    from jaxbal.hopsim import default_settings, hop_summary, simulate_hop

    P, sim = _hopper_config()
    kw = dict(h=sim["h"], period=sim["period"], save_every=100, launch_duration=1.6)

    def summary(eta, checkpoint=False):
        s = default_settings(eta_d=eta, hop_length=0.5, pole_balance=5.0)
        return hop_summary(P, simulate_hop(P, s, checkpoint=checkpoint, **kw))

    def forward(eta):
        s = summary(eta)
        return s["hop_length_m"], s["landing_capture_error_m"], s["rebalanced"], s["diverged"]

    def pair(eta):
        s = summary(eta)
        return jnp.stack([s["hop_length_m"], s["landing_capture_error_m"]])

    return summary, forward, pair


def _hop_workloads(quick):
    import jax
    import jax.numpy as jnp

    summary, forward, pair = hop_functions()
    yield "hop_b1", forward, (jnp.asarray(THESIS_ETA),), 1
    for B in ((16,) if quick else (64, 256)):
        yield f"hop_b{B}", jax.vmap(forward), (jnp.asarray(_near(B)),), B
    Bb = 16 if quick else 64
    yield f"hop_box_b{Bb}", jax.vmap(forward), (jnp.asarray(_box(Bb)),), Bb
    yield "hop_jacfwd", jax.jacfwd(pair), (jnp.asarray(THESIS_ETA),), 1
    yield "hop_grad", jax.grad(lambda e: summary(e, checkpoint=True)["hop_length_m"]), \
        (jnp.asarray(THESIS_ETA),), 1


def plant_initial(B):
    """Stance at the static penetration, upright, rocking: dq1 in [0.2, 0.4] rad/s."""
    y0 = -(16.0 * 9.81 / 8.5e6) ** (2.0 / 3.0)
    q = np.tile([0.0, y0, np.pi / 2, 0.0], (B, 1))
    dq = np.zeros((B, 4))
    dq[:, 2] = np.linspace(0.2, 0.4, B) if B > 1 else 0.3
    return q, dq, np.zeros(B)


def _plant_workloads(quick):
    import jax
    import jax.numpy as jnp

    from jaxbal.integrate import rollout
    from jaxbal.robots import hopper2d as hop

    P, _ = _hopper_config()

    def plant(q, dq, u):
        tr = rollout(lambda t, x, a: hop.dynamics(P, x, 0.0), hop.HopperState(q, dq, u),
                     dt=PLANT_DT, n_steps=PLANT_STEPS, save_every=PLANT_STEPS)
        return tr.ys.q[-1], tr.ys.dq[-1], tr.ys.u[-1]

    for B in (1, 64):
        q, dq, u = plant_initial(B)
        if B == 1:
            yield "plant_b1", plant, (jnp.asarray(q[0]), jnp.asarray(dq[0]), jnp.asarray(u[0])), 1
        else:
            yield f"plant_b{B}", jax.vmap(plant), tuple(map(jnp.asarray, (q, dq, u))), B


def b3d_closed_loop():
    """The 3D workload: ``(one, y1, starts)``, where ``one(y0)`` is the 5-s closed loop of
    Table 5.3 case 1 (hand-tuned gains, 1-ms steps) returning its final state and divergence
    flag, ``y1`` that case's start and ``starts(B)`` B starts perturbed around it (seed 0).
    ``one.batch(y0s)`` is the same for a ``(B, 5)`` batch as the library runs one
    (``jaxbal.optimise.gains.simulate_batch``; ``vmap`` of ``one`` in a tree without it)."""
    import jax.numpy as jnp

    from jaxbal.control import bend_swivel as bs
    from jaxbal.optimise import gains as og
    from jaxbal.robots import balancer3d as b3

    p = b3.load_params()
    y1 = og.table53_initial()[0]

    def one(y0):
        z = jnp.zeros(())
        sc = og.Scenario(y0=y0, psi_d=z, theta_d0=z, rate=z, theta_on=z)
        s = og.simulate(p, bs.HAND_TUNED, sc, dt=1e-3, T=5.0, save_every=10)
        return s.y[-1], s.diverged

    if hasattr(og, "simulate_batch"):
        def batch(y0s):
            z = jnp.zeros(y0s.shape[:1])
            sc = og.Scenario(y0=y0s, psi_d=z, theta_d0=z, rate=z, theta_on=z)
            s = og.simulate_batch(p, bs.HAND_TUNED, sc, dt=1e-3, T=5.0, save_every=10)
            return s.y[:, -1], s.diverged
    else:
        import jax
        batch = jax.vmap(one)
    one.batch = batch

    def starts(B):
        pert = np.random.default_rng(0).uniform(-0.01, 0.01, (B, 5))
        pert[:, 0] = 0.0
        return np.asarray(y1) + pert

    return one, y1, starts


def _b3d_workloads(quick):
    import jax
    import jax.numpy as jnp

    one, y1, starts = b3d_closed_loop()
    yield "b3d_b1", one, (y1,), 1
    B = 64 if quick else 1000
    y0s = starts(B)
    yield f"b3d_b{B}", jax.vmap(one), (jnp.asarray(y0s),), B
    # the library's batch (the runs as one structure-of-arrays state) on one device
    yield f"b3d_b{B}_lanes", one.batch, (jnp.asarray(y0s),), B
    # the same batch as a user runs it through the library: split over every local device
    # (jaxbal's default: one CPU host device per core); the code as filed had one device and no
    # jaxbal.parallel, so there it is the vmapped batch above
    try:
        from jaxbal import parallel
    except ImportError:
        yield f"b3d_b{B}_batch", jax.vmap(one), (jnp.asarray(y0s),), B
        return
    run = parallel.sharded(jax.jit(one.batch), desc="3D batch")
    run.host_level = True   # timed by _timed_host: batch_map compiles per device on first call
    yield f"b3d_b{B}_batch", run, (y0s,), B


def _wheel_workloads(quick):
    import jax
    import jax.numpy as jnp

    from jaxbal.control import curved_foot as cfc
    from jaxbal.robots import curved_foot as cf

    p = cf.load_params("curved_foot", "wheelfoot")
    gains = cfc.pole_placement(p, 0.0, 7.0)
    x0 = cf.balanced_state(p, -np.pi / 2)

    def one(dq1):
        x = x0._replace(dq=x0.dq + jnp.stack([dq1, 0.0 * dq1]))
        run = cfc.simulate(p, x, gains, t_final=3.0, dt=1e-3, save_every=3000)
        return run.traj.ys.q[-1], run.traj.diverged

    yield "wheel_b1", one, (jnp.asarray(0.0),), 1
    B = 64 if quick else 1000
    yield f"wheel_b{B}", jax.vmap(one), (jnp.asarray(np.linspace(-0.02, 0.02, B)),), B


def _b2d_workloads(quick):
    import jax
    import jax.numpy as jnp

    from jaxbal.robots import balancer2d as b2d
    from jaxbal.sim import simulate_balancer2d

    P = b2d.load_params()

    def one(q, dq):
        run = simulate_balancer2d(P, b2d.State(q=q, dq=dq), pole=7.0, command=0.0, t_final=3.0,
                                  dt=1e-3, save_every=3000)
        return run.traj.ys.q[-1], run.traj.diverged

    rng = np.random.default_rng(0)
    B = 1000
    q2 = -np.pi / 2 + rng.uniform(-0.1, 0.1, B)
    q1 = np.asarray(b2d.balanced_q1(P, jnp.asarray(q2))) + rng.uniform(-0.02, 0.02, B)
    q, dq = np.stack([q1, q2], -1), np.zeros((B, 2))
    yield "b2d_b1", one, (jnp.asarray(q[0]), jnp.asarray(dq[0])), 1
    yield f"b2d_b{B}", jax.vmap(one), (jnp.asarray(q), jnp.asarray(dq)), B


def _sharded_workloads(quick):
    """The B = 64 plant and hop batches and the 2D batch split over every local device."""
    import jax
    from jax.sharding import Mesh, NamedSharding, PartitionSpec

    mesh = Mesh(np.asarray(jax.devices()), ("batch",))
    shard = NamedSharding(mesh, PartitionSpec("batch"))
    for name, fn, args, B in _plant_workloads(quick):
        if B > 1:
            yield (f"{name}_{len(jax.devices())}dev", fn,
                   tuple(jax.device_put(a, shard) for a in args), B)
    for name, fn, args, B in _hop_workloads(quick):
        if name == "hop_b64":
            yield (f"{name}_{len(jax.devices())}dev", fn,
                   tuple(jax.device_put(a, shard) for a in args), B)
    for name, fn, args, B in _b2d_workloads(quick):
        if B > 1:
            yield (f"{name}_{len(jax.devices())}dev", fn,
                   tuple(jax.device_put(a, shard) for a in args), B)


#: RK4 steps per trajectory, by the workload name's first word
STEPS = {"hop": HOP_STEPS, "plant": PLANT_STEPS, "b3d": 5000, "wheel": 3000, "b2d": 3000}


def worker(tree: str, quick: bool, repeats: int, only: list[str] | None) -> dict:
    sys.path.insert(0, tree)
    import jax

    import jaxbal

    assert Path(jaxbal.__file__).resolve().is_relative_to(Path(tree).resolve()), jaxbal.__file__
    res = {"tree": tree, "jax": jax.__version__, "x64": bool(jax.config.jax_enable_x64),
           "xla_flags": os.environ.get("XLA_FLAGS", ""), "workloads": {}}
    groups = [("hop", _hop_workloads), ("plant", _plant_workloads), ("b3d", _b3d_workloads),
              ("wheel", _wheel_workloads), ("b2d", _b2d_workloads),
              ("sharded", _sharded_workloads)]
    compiled, inputs = {}, {}
    for gname, gen in groups:
        if only and gname not in only:
            continue
        for name, fn, args, B in gen(quick):
            try:
                r, out = _timed(fn, args, repeats)
                c = r.pop("_compiled")
                if any(name in pair for pair in PAIRS.values()):
                    compiled[name], inputs[name] = c, args
            except Exception as e:  # noqa: BLE001 - a workload the tree cannot run is recorded
                res["workloads"][name] = {"error": f"{type(e).__name__}: {e}"[:300]}
                print(f"  {name}: {type(e).__name__}", file=sys.stderr, flush=True)
                continue
            n = STEPS[name.split("_")[0]]
            r.update(batch=B, steps_per_trajectory=n, per_trajectory_s=r["run_s"] / B,
                     per_step_ns=r["run_s"] / (B * n) * 1e9,
                     trajectory_steps_per_s=B * n / r["run_s"])
            if name.startswith("plant"):
                r["final_q"] = np.asarray(out[0]).reshape(-1, 4).tolist()
            if name.startswith("hop_b") or name.startswith("hop_box"):
                r["hop_length_m"] = np.asarray(out[0]).reshape(-1).tolist()
                r["rebalanced"] = int(np.sum(np.asarray(out[2])))
                r["diverged"] = int(np.sum(np.asarray(out[3])))
            res["workloads"][name] = r
            print(f"  {name}: compile {r['compile_s']:.2f} s, run {r['run_s']:.3f} s "
                  f"({r['per_step_ns']:.0f} ns per trajectory-step)", file=sys.stderr, flush=True)
    res["paired"] = _paired(compiled, inputs, rounds=max(3, repeats + 2))
    res["peak_rss_mb"] = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024
    return res


# ============================================================== numba peer
def numba_peer(repeats: int) -> dict:
    """The hopper's plant (4.1)-(4.8) in numba: RK4 over a batch, prange over trajectories."""
    try:
        import numba
    except ImportError:
        return {"error": "numba is not installed (pip install -e '.[bench]')"}
    sys.path.insert(0, str(ROOT))
    from jaxbal.robots import balancer2d as b2d

    P, _ = _hopper_config()
    k = b2d.coefficients(P.body)
    c, c1, c2, c3, c4, c5 = (float(v) for v in k)
    g = float(P.body.g)
    ct = P.contact
    kn, dn, kt, dt_, mu = float(ct.kn), float(ct.dn), float(ct.kt), float(ct.dt), float(ct.mu)
    onset, eps = float(ct.onset), float(ct.root_eps)

    def rhs(x, out):
        # x = (x, y, q1, q2, dx, dy, dq1, dq2, u)
        z, zd, v, u = -x[1], -x[5], x[4], x[8]
        sz = z / np.sqrt(z + eps) if z > 0 else 0.0
        fn = sz * (kn * max(z, 0.0) + dn * zd)
        fn = fn if fn > 0 else 0.0
        fst = -sz * (kt * u + dt_ * v)
        mag, lim = abs(fst), mu * fn
        s = (lim / mag if mag > lim else 1.0) if fn > 0 else 0.0
        ft = s * fst
        if onset > 0:
            r = min(max(z / onset, 0.0), 1.0)
            w = r * r * (3.0 - 2.0 * r)
        else:
            w = 1.0
        sw = s * w
        du = sw * v - (1.0 - sw) * (kt / dt_) * u
        q1, q2, d1, d2 = x[2], x[3], x[6], x[7]
        s1, c1q, s2, c2q = np.sin(q1), np.cos(q1), np.sin(q2), np.cos(q2)
        s12, c12 = np.sin(q1 + q2), np.cos(q1 + q2)
        d12 = d1 + d2
        a, b, e, f = -(c4 * s1 + c5 * s12), c4 * c1q + c5 * c12, -c5 * s12, c5 * c12
        m34 = c2 + c3 * c2q
        m33 = c1 + c2 + 2 * c3 * c2q
        r0 = ft + c4 * c1q * d1 * d1 + c5 * c12 * d12 * d12
        r1 = fn + c4 * s1 * d1 * d1 + c5 * s12 * d12 * d12 - c * g
        r2 = c3 * s2 * d2 * (2 * d1 + d2) - g * b
        r3 = -c3 * s2 * d1 * d1 - c5 * g * c12
        s11 = m33 - (a * a + b * b) / c
        sx = m34 - (a * e + b * f) / c
        s22 = c2 - (e * e + f * f) / c
        g1, g2 = r2 - (a * r0 + b * r1) / c, r3 - (e * r0 + f * r1) / c
        det = s11 * s22 - sx * sx
        dd1, dd2 = (s22 * g1 - sx * g2) / det, (s11 * g2 - sx * g1) / det
        out[0], out[1], out[2], out[3] = x[4], x[5], x[6], x[7]
        out[4], out[5] = (r0 - a * dd1 - e * dd2) / c, (r1 - b * dd1 - f * dd2) / c
        out[6], out[7], out[8] = dd1, dd2, du

    rhs_j = numba.njit(fastmath=False, inline="always")(rhs)

    def integrate(X, n, h):
        for i in numba.prange(X.shape[0]):
            x = X[i].copy()
            k1, k2, k3, k4, y = (np.empty(9), np.empty(9), np.empty(9), np.empty(9),
                                 np.empty(9))
            for _ in range(n):
                rhs_j(x, k1)
                for j in range(9):
                    y[j] = x[j] + 0.5 * h * k1[j]
                rhs_j(y, k2)
                for j in range(9):
                    y[j] = x[j] + 0.5 * h * k2[j]
                rhs_j(y, k3)
                for j in range(9):
                    y[j] = x[j] + h * k3[j]
                rhs_j(y, k4)
                for j in range(9):
                    x[j] += h / 6.0 * (k1[j] + 2 * k2[j] + 2 * k3[j] + k4[j])
            X[i] = x

    out = {"numba": numba.__version__, "threads": numba.config.NUMBA_NUM_THREADS}
    for label, par in (("parallel", True), ("serial", False)):
        fn = numba.njit(parallel=par)(integrate)
        for B in (1, 64):
            q, dq, u = plant_initial(B)
            X0 = np.concatenate([q, dq, u[:, None]], 1)
            comp, _, run, X = time_in_place(fn, X0, PLANT_STEPS, PLANT_DT, repeats, 2)
            out[f"plant_b{B}_{label}"] = {
                "compile_s": comp, "run_s": run, "batch": B,
                "per_step_ns": run / (B * PLANT_STEPS) * 1e9, "final_q": X[:, :4].tolist()}
    return out


# ============================================================== parent
def _child(tree: str, args, only=None, devices=None) -> dict:
    cmd = [sys.executable, str(Path(__file__).resolve()), "--worker", "--tree", tree,
           "--repeats", str(args.repeats)] + (["--quick"] if args.quick else [])
    if only:
        cmd += ["--only", ",".join(only)]
    env = dict(os.environ, PYTHONPATH=tree)
    if devices:
        env["XLA_FLAGS"] = (env.get("XLA_FLAGS", "")
                            + f" --xla_force_host_platform_device_count={devices}").strip()
    p = subprocess.run(cmd, capture_output=True, text=True, env=env, cwd=tree)
    sys.stderr.write(p.stderr)
    if p.returncode != 0:
        return {"error": f"worker exited with {p.returncode}: {p.stderr[-500:]}"}
    return json.loads(p.stdout.splitlines()[-1])


def _ratios(cur: dict, ref: dict) -> dict:
    out = {}
    for name, r in cur.get("workloads", {}).items():
        b = ref.get("workloads", {}).get(name)
        if "run_s" in r and b and "run_s" in b:
            out[name] = {"speedup_run": b["run_s"] / r["run_s"],
                         "speedup_compile": b["compile_s"] / r["compile_s"]}
    return out


def summarise(cur: dict, base: dict | None, peer: dict | None) -> dict:
    w = cur["workloads"]

    def run(name, d=w):
        return d.get(name, {}).get("run_s", float("nan"))

    hop64 = [k for k in w if k.startswith("hop_b") and k != "hop_b1"][:1]
    s = {key: v for key, v in cur.get("paired", {}).items()}
    if hop64 and "b2d_b1000" in w:
        s["hop_batch_over_b2d_batch"] = run(hop64[0]) / run("b2d_b1000")
        s["hop_batch_name"] = hop64[0]
    n_dev = [k for k in w if k.startswith("hop_b64_") and k.endswith("dev")]
    b2d_dev = [k for k in w if k.startswith("b2d_b1000_") and k.endswith("dev")]
    if n_dev and b2d_dev:
        s["hop_batch_over_b2d_batch_sharded"] = run(n_dev[0]) / run(b2d_dev[0])
    if "hop_jacfwd" in w:
        s["jacfwd_over_forward"] = run("hop_jacfwd") / run("hop_b1")
        s["grad_over_forward"] = run("hop_grad") / run("hop_b1")
    for B in (1, 64):
        key = f"plant_b{B}"
        if peer and f"{key}_parallel" in peer and key in w:
            s[f"numba_parallel_over_jaxbal_{key}"] = peer[f"{key}_parallel"]["run_s"] / run(key)
            s[f"numba_serial_over_jaxbal_{key}"] = peer[f"{key}_serial"]["run_s"] / run(key)
            a = np.asarray(w[key]["final_q"])
            b = np.asarray(peer[f"{key}_parallel"]["final_q"])
            s[f"numba_max_abs_diff_final_q_{key}"] = float(np.max(np.abs(a - b)))
    for key in [k for k in w if k.startswith("plant_b64_") and k.endswith("dev")]:
        if peer and "plant_b64_parallel" in peer:
            s[f"numba_parallel_over_jaxbal_{key}"] = peer["plant_b64_parallel"]["run_s"] / run(key)
    for n3 in [k for k in w if k.startswith("b3d_b") and k != "b3d_b1" and "b2d_b1000" in w]:
        s[f"b3d_per_step_over_b2d_per_step_{n3}"] = (w[n3]["per_step_ns"]
                                                    / w["b2d_b1000"]["per_step_ns"])
    if base and "workloads" in base:
        s["speedup_vs_baseline"] = _ratios(cur, base)
        agree = {}
        for name, r in w.items():
            b = base["workloads"].get(name, {})
            if "hop_length_m" in r and "hop_length_m" in b:
                a_, b_ = np.asarray(r["hop_length_m"]), np.asarray(b["hop_length_m"])
                ok = np.isfinite(a_) & np.isfinite(b_)
                agree[name] = {"max_abs_diff_hop_length_m": float(np.max(np.abs(a_ - b_)[ok]))
                               if ok.any() else float("nan"),
                               "rebalanced": [r["rebalanced"], b["rebalanced"]]}
        s["agreement_vs_baseline"] = agree
        bw = base["workloads"]
        if hop64 and "b2d_b1000" in bw and hop64[0] in bw:
            s["baseline_hop_batch_over_b2d_batch"] = run(hop64[0], bw) / run("b2d_b1000", bw)
    return s


def _strip_lists(result: dict) -> None:
    """Drop the per-trajectory values once the summary has compared them (keeps the file small)."""
    for part in ("current", "baseline"):
        for r in result.get(part, {}).get("workloads", {}).values():
            for key in ("hop_length_m", "final_q"):
                r.pop(key, None)
    for r in (result.get("numba") or {}).values():
        if isinstance(r, dict):
            r.pop("final_q", None)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--json", help="output file (JSON)")
    ap.add_argument("--baseline", default=BASELINE, help="git revision of the code as it was")
    ap.add_argument("--no-baseline", action="store_true", help="skip the baseline tree")
    ap.add_argument("--no-numba", action="store_true", help="skip the numba peer")
    ap.add_argument("--quick", action="store_true", help="small batches (a smoke test)")
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--only", default=None,
                    help="comma-separated workload groups: hop, plant, b3d, wheel, b2d, sharded")
    ap.add_argument("--worker", action="store_true", help=argparse.SUPPRESS)
    ap.add_argument("--tree", default=str(ROOT), help=argparse.SUPPRESS)
    args = ap.parse_args(argv)
    if args.repeats < 1:
        ap.error(f"--repeats must be at least 1, got {args.repeats}")
    only = [g.strip() for g in args.only.split(",")] if args.only else None
    known = {"hop", "plant", "b3d", "wheel", "b2d", "sharded"}
    if only and not set(only) <= known:
        ap.error(f"--only: unknown group(s) {sorted(set(only) - known)} (known: {sorted(known)})")
    if args.worker:
        print(json.dumps(worker(args.tree, args.quick, args.repeats, only)))
        return 0
    if not args.json:
        ap.error("--json FILE is required")
    os.environ.setdefault("JAX_ENABLE_X64", "1")
    result = {"platform": platform.platform(), "processor": platform.processor(),
              "cpu_count": os.cpu_count(), "python": platform.python_version(),
              "precision": "float64", "quick": args.quick, "repeats": args.repeats}
    t_all = time.perf_counter()
    print(f"this tree ({ROOT})", file=sys.stderr, flush=True)
    groups = only or ["hop", "plant", "b3d", "wheel", "b2d"]
    result["current"] = _child(str(ROOT), args, [g for g in groups if g != "sharded"])
    n_dev = os.cpu_count() or 1
    if n_dev > 1 and (not only or "sharded" in only):
        print(f"this tree, batch over {n_dev} host devices", file=sys.stderr, flush=True)
        sh = _child(str(ROOT), args, ["sharded"], devices=n_dev)
        result["current"].setdefault("workloads", {}).update(sh.get("workloads", {}))
    base = None
    if not args.no_baseline:
        tmp = Path(tempfile.mkdtemp(prefix="jaxbal-baseline-"))
        wt = tmp / "tree"
        try:
            subprocess.run(["git", "-C", str(ROOT), "worktree", "add", "--detach", str(wt),
                            args.baseline], check=True, capture_output=True, text=True)
            rev = subprocess.run(["git", "-C", str(wt), "rev-parse", "HEAD"], check=True,
                                 capture_output=True, text=True).stdout.strip()
            print(f"baseline {args.baseline} ({rev[:12]})", file=sys.stderr, flush=True)
            base = _child(str(wt), args, [g for g in groups if g != "sharded"])
            base["revision"] = rev
        except subprocess.CalledProcessError as e:
            base = {"error": f"git worktree: {e.stderr.strip()}"}
        finally:
            subprocess.run(["git", "-C", str(ROOT), "worktree", "remove", "--force", str(wt)],
                           capture_output=True)
            shutil.rmtree(tmp, ignore_errors=True)
        result["baseline"] = base
    peer = None
    if not args.no_numba and (not only or "plant" in only):
        print("numba peer", file=sys.stderr, flush=True)
        peer = numba_peer(args.repeats)
        result["numba"] = peer
    if "workloads" in result["current"]:
        result["summary"] = summarise(result["current"], base, peer)
    result["wall_s"] = time.perf_counter() - t_all
    _strip_lists(result)
    out = Path(args.json)
    out.parent.mkdir(parents=True, exist_ok=True)
    tmpf = out.with_name(out.name + ".tmp")
    sys.path.insert(0, str(ROOT))
    from jaxbal.io import to_jsonable

    tmpf.write_text(json.dumps(to_jsonable(result), indent=2, allow_nan=False))
    tmpf.replace(out)
    print(json.dumps(to_jsonable(result.get("summary", {})), indent=2))
    return 0


if __name__ == "__main__":
    sys.exit(main())
