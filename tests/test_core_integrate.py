"""The RK4 engine: convergence order, pytrees, saving, sampled-data loop, divergence, jit/vmap/grad."""

import chex
import jax
import jax.numpy as jnp
import numpy as np
import pytest

from jaxbal.integrate import rk4_step, rollout, sampled_rollout


def oscillator(t, y, args):
    # pytree state: dict of position and velocity, forced so the solution is not trivial
    w = args
    return {"x": y["v"], "v": -(w**2) * y["x"] + jnp.cos(t)}


def exact(t, w):
    # x'' + w^2 x = cos t, x(0)=1, v(0)=0  ->  x = A cos wt + cos t/(w^2-1), A = 1 - 1/(w^2-1)
    a = 1.0 - 1.0 / (w**2 - 1.0)
    return a * np.cos(w * t) + np.cos(t) / (w**2 - 1.0)


def test_rk4_order_is_four():
    w, T = 3.0, 2.0
    errs, dts = [], [0.02, 0.01, 0.005, 0.0025]
    for dt in dts:
        n = int(round(T / dt))
        tr = rollout(oscillator, {"x": jnp.array(1.0), "v": jnp.array(0.0)}, dt=dt, n_steps=n,
                     args=w, save_every=n)
        errs.append(abs(float(tr.y_final["x"]) - exact(T, w)))
    orders = np.log2(np.array(errs[:-1]) / np.array(errs[1:]))
    assert np.all(np.abs(orders - 4.0) < 0.2), orders


def test_save_every_keeps_every_kth_state():
    y0 = {"x": jnp.array(1.0), "v": jnp.array(0.0)}
    full = rollout(oscillator, y0, dt=0.01, n_steps=100, args=3.0)
    sub = rollout(oscillator, y0, dt=0.01, n_steps=100, args=3.0, save_every=10)
    assert full.ts.shape == (101,) and sub.ts.shape == (11,)
    np.testing.assert_allclose(sub.ys["x"], full.ys["x"][::10], rtol=0, atol=0)
    np.testing.assert_allclose(sub.ts, full.ts[::10], atol=1e-15)
    # a horizon that save_every does not divide is simulated in full, the final state saved last
    full = rollout(oscillator, y0, dt=0.01, n_steps=105, args=3.0)
    odd = rollout(oscillator, y0, dt=0.01, n_steps=105, args=3.0, save_every=10)
    assert odd.ts.shape == (12,)
    np.testing.assert_allclose(odd.ts[-2:], [1.0, 1.05], atol=1e-15)
    np.testing.assert_allclose(odd.ys["x"][:-1], full.ys["x"][:101:10], rtol=0, atol=0)
    np.testing.assert_allclose(odd.ys["x"][-1], full.ys["x"][-1], rtol=0, atol=0)


def test_divergence_flag_is_per_trajectory():
    # dy/dt = y^2 blows up at t = 1/y0: y0 = 2 -> t = 0.5 (inside the horizon), y0 = 0.5 -> t = 2
    f = lambda t, y, a: y**2  # noqa: E731
    run = jax.vmap(lambda y0: rollout(f, y0, dt=1e-3, n_steps=1000))
    tr = run(jnp.array([2.0, 0.5]))
    assert bool(tr.diverged[0]) and not bool(tr.diverged[1])
    assert 0.45 < float(tr.t_diverged[0]) < 0.55
    assert np.isinf(float(tr.t_diverged[1]))
    # a bound turns "very large" into divergence too
    # y0 = 0.5: y = 1/(2 - t) passes 0.9 at t = 2 - 1/0.9 = 0.889 s
    tr = rollout(f, jnp.array(0.5), dt=1e-3, n_steps=1000, bound=0.9)
    assert bool(tr.diverged) and abs(float(tr.t_diverged) - (2 - 1 / 0.9)) < 2e-3


def test_vmap_equals_loop_and_no_retrace():
    @jax.jit
    @chex.assert_max_traces(n=1)
    def run(w):
        return rollout(oscillator, {"x": jnp.array(1.0), "v": jnp.array(0.0)}, dt=0.01,
                       n_steps=50, args=w).y_final["x"]

    chex.clear_trace_counter()
    ws = jnp.array([1.5, 2.0, 3.0])
    loop = np.array([float(run(w)) for w in ws])
    run(np.float64(4.0))  # a second call with a new value must not retrace
    batched = jax.vmap(lambda w: rollout(oscillator, {"x": jnp.array(1.0), "v": jnp.array(0.0)},
                                         dt=0.01, n_steps=50, args=w).y_final["x"])(ws)
    np.testing.assert_allclose(batched, loop, rtol=1e-13)


@pytest.mark.parametrize("checkpoint", [False, True])
def test_gradients_reverse_forward_and_fd_agree(checkpoint):
    def loss(w):
        tr = rollout(oscillator, {"x": jnp.array(1.0), "v": jnp.array(0.0)}, dt=0.01,
                     n_steps=200, args=w, save_every=20, checkpoint=checkpoint)
        return jnp.sum(tr.ys["x"] ** 2)

    w = 2.3
    g_rev = float(jax.grad(loss)(w))
    g_fwd = float(jax.jacfwd(loss)(w))
    h = 1e-5
    g_fd = (float(loss(w + h)) - float(loss(w - h))) / (2 * h)
    assert abs(g_rev - g_fwd) <= 1e-12 * abs(g_fwd)
    assert abs(g_rev - g_fd) <= 1e-6 * abs(g_fd)


def test_sampled_rollout_zero_order_hold():
    # plant dx/dt = u, controller u = -x sampled every T: exact discrete map x+ = (1 - T) x
    plant = lambda t, x, u, a: u  # noqa: E731

    def ctrl(t, x, c, a):
        return -x, c + 1

    T = 0.1
    tr = sampled_rollout(plant, ctrl, jnp.array(1.0), jnp.array(0), period=T, n_substeps=3,
                         n_periods=10)
    np.testing.assert_allclose(tr.ys, (1 - T) ** np.arange(11), rtol=1e-13)
    np.testing.assert_allclose(tr.us, -((1 - T) ** np.arange(11)), rtol=1e-13)
    np.testing.assert_allclose(tr.ts, T * np.arange(11), atol=1e-14)


def test_sampled_rollout_converges_to_continuous_as_period_shrinks():
    plant = lambda t, x, u, a: -x + u  # noqa: E731
    ctrl = lambda t, x, c, a: (-2.0 * x, c)  # noqa: E731
    errs = []
    for T in [0.02, 0.01, 0.005]:
        n = int(round(1.0 / T))
        tr = sampled_rollout(plant, ctrl, jnp.array(1.0), (), period=T, n_substeps=2,
                             n_periods=n)
        errs.append(abs(float(tr.ys[-1]) - np.exp(-3.0)))
    ratios = np.array(errs[:-1]) / np.array(errs[1:])
    np.testing.assert_allclose(ratios, 2.0, rtol=0.05)  # zero-order hold: first order in T


def test_rk4_step_on_linear_system_matches_taylor_polynomial():
    a = -1.7
    dt = 0.3
    y1 = float(rk4_step(lambda t, y, _: a * y, 0.0, jnp.array(1.0), dt))
    z = a * dt
    assert y1 == pytest.approx(1 + z + z**2 / 2 + z**3 / 6 + z**4 / 24, rel=1e-15)


def test_commands_rates_and_bad_input():
    from jaxbal import commands

    ramp = commands.from_function(commands.piecewise_linear([0.0, 2.0], [0.0, -1.0]))
    c = ramp(1.0)
    assert float(c.q2d) == pytest.approx(-0.5) and float(c.dq2d) == pytest.approx(-0.5)
    step = commands.from_function(commands.steps([1.0], [-0.5], initial=0.0))
    assert float(step(0.5).q2d) == 0.0 and float(step(1.5).q2d) == -0.5
    assert float(step(1.5).dq2d) == 0.0  # a step has zero rate almost everywhere
    with pytest.raises(ValueError, match="1 times but 2 values"):
        commands.steps([1.0], [0.1, 0.2], initial=0.0)
    with pytest.raises(ValueError, match="times must increase"):
        commands.piecewise_linear([0.0, 0.0], [1.0, 2.0])


def test_sampled_rollout_split_at_an_instant_equals_one_run():
    # a time-varying plant and a controller that reads t: the second part, started at
    # first_period = K from the first part's final states, evaluates the same instants
    plant = lambda t, x, u, a: -x + u + jnp.sin(3.0 * t)  # noqa: E731

    def ctrl(t, x, c, a):
        return -2.0 * x + 0.1 * t, c + t

    kw = dict(period=0.01, n_substeps=3, save_every=5)
    one = sampled_rollout(plant, ctrl, jnp.array(1.0), jnp.array(0.0), n_periods=60, **kw)
    a = sampled_rollout(plant, ctrl, jnp.array(1.0), jnp.array(0.0), n_periods=25, **kw)
    b = sampled_rollout(plant, ctrl, a.ys[-1], a.c_final, n_periods=35, first_period=25, **kw)
    np.testing.assert_array_equal(jnp.concatenate([a.ys, b.ys[1:]]), one.ys)
    np.testing.assert_array_equal(jnp.concatenate([a.us[:-1], b.us]), one.us)
    np.testing.assert_allclose(jnp.concatenate([a.ts, b.ts[1:]]), one.ts, rtol=1e-15)
    assert float(b.c_final) == float(one.c_final)
    with pytest.raises(ValueError, match="first_period"):
        sampled_rollout(plant, ctrl, jnp.array(1.0), 0.0, n_periods=3, first_period=-1, **kw)


def test_keep_leaves_values_and_derivatives_unchanged():
    from jaxbal._fusion import keep

    x = jnp.linspace(-3.0, 3.0, 7)
    vals = (jnp.sin(x), x * x, jnp.exp(x))
    kept = jax.jit(lambda x: keep((jnp.sin(x), x * x, jnp.exp(x)), x))(x)
    for v, w in zip(vals, kept, strict=True):
        np.testing.assert_array_equal(v, w)           # x / 1 is exact
    f = lambda x: sum(jnp.sum(v) for v in keep((jnp.sin(x), x * x), x))  # noqa: E731
    np.testing.assert_allclose(jax.grad(f)(x), jnp.cos(x) + 2 * x, rtol=1e-15)
    np.testing.assert_allclose(jax.jacfwd(f)(x), jnp.cos(x) + 2 * x, rtol=1e-15)
    bad = keep((x,), x.at[0].set(jnp.inf))[0]
    assert bool(jnp.isnan(bad[0])) and bool(jnp.all(bad[1:] == x[1:]))  # a diverged state shows


def test_kept_values_are_computed_once_in_the_compiled_code():
    """Ten sines read by twenty products: XLA recomputes a cheap consumer's inputs back to the
    last expensive op, so without ``keep`` the sines stand in several fusions; kept, the
    compiled loop body has a single sine (the packed buffer). (Under ``vmap`` XLA splits the
    kept sine into a fusion per column, each computing its own column, so the count of sine
    instructions does not measure recomputation there.)"""
    import re

    from jaxbal._fusion import keep

    def body(y, kept):
        s = jnp.sin(jnp.concatenate([y, y + 1.0]))
        s = keep(tuple(s[i] for i in range(10)), y[0]) if kept else tuple(s)
        out = [s[i] * s[j] + s[j] / (1.0 + y[i % 5] ** 2) for i in range(10) for j in (i, 9 - i)]
        return y + 1e-3 * jnp.stack([sum(out[k::5]) for k in range(5)])

    def n_sines(kept):
        f = lambda y: jax.lax.fori_loop(0, 10, lambda i, y: body(y, kept), y)  # noqa: E731
        text = jax.jit(f).lower(jnp.ones(5)).compile().as_text()
        return len(re.findall(r" sine\(", text))

    assert n_sines(True) == 1
    assert n_sines(False) > 1


def test_sincos_is_sin_and_cos_to_two_units_in_the_last_place():
    """The polynomial sincos against NumPy's sin and cos (correctly rounded to within an ulp)
    on a dense grid of joint-angle magnitudes and random draws: within 2 ulps, sin^2 + cos^2 = 1
    to 3 ulps, exact at 0, and its derivatives are (cos, -sin) of the same values."""
    from jaxbal._fusion import sincos

    rng = np.random.default_rng(0)
    x = np.concatenate([np.linspace(-60.0, 60.0, 1_200_001), rng.normal(0.0, 3.0, 200_000),
                        rng.uniform(-1e6, 1e6, 10_000), [np.pi / 4, -np.pi / 4, 1e-300]])
    s, c = (np.asarray(v) for v in jax.jit(sincos)(x))
    for got, ref in ((s, np.sin(x)), (c, np.cos(x))):
        assert np.max(np.abs(got - ref) / np.spacing(np.abs(ref))) <= 2.0
    assert np.max(np.abs(s * s + c * c - 1.0)) <= 3 * np.spacing(1.0)
    assert tuple(float(v) for v in sincos(0.0)) == (0.0, 1.0)
    t = jnp.linspace(-7.0, 7.0, 29)
    (s0, c0), (ds, dc) = jax.jvp(sincos, (t,), (jnp.ones_like(t),))
    np.testing.assert_array_equal(ds, c0)
    np.testing.assert_array_equal(dc, -s0)
    np.testing.assert_array_equal(jax.grad(lambda u: jnp.sum(sincos(u)[0]))(t), c0)


def test_atan2_is_numpys_to_two_units_in_the_last_place():
    """The rational atan2 against NumPy's on random points of every quadrant, near the axes and
    the diagonals, and on the axes: within 2 ulps, the signs of zeros kept, 0 at the origin;
    its derivative is ``(x dy - y dx) / (x^2 + y^2)``."""
    from jaxbal._fusion import atan2

    rng = np.random.default_rng(1)
    n = 400_000
    y = np.concatenate([rng.normal(size=n), 1e-9 * rng.normal(size=n), rng.normal(size=n),
                        [0.0, -0.0, 0.0, -0.0, 1.0, -1.0, 2.0, -2.0]])
    x = np.concatenate([rng.normal(size=n), rng.normal(size=n), 1e-9 * rng.normal(size=n),
                        [1.0, 1.0, -1.0, -1.0, 0.0, 0.0, 2.0, -2.0]])
    y[:1000] = x[:1000] * (1 + 1e-12 * rng.normal(size=1000))   # near the diagonal
    got, ref = np.asarray(jax.jit(atan2)(y, x)), np.arctan2(y, x)
    assert np.max(np.abs(got - ref) / np.spacing(np.abs(ref))) <= 2.0
    np.testing.assert_array_equal(np.signbit(got), np.signbit(ref))
    assert float(atan2(0.0, 0.0)) == 0.0
    yy, xx = jnp.array([0.3, -2.0, 5.0]), jnp.array([-0.7, -1.0, 0.1])
    gy, gx = jax.grad(lambda a, b: jnp.sum(atan2(a, b)), argnums=(0, 1))(yy, xx)
    r2 = xx * xx + yy * yy
    np.testing.assert_allclose(gy, xx / r2, rtol=1e-15)
    np.testing.assert_allclose(gx, -yy / r2, rtol=1e-15)


def test_sampled_rollout_hooks_default_to_rk4_and_record_what_is_asked():
    """``substep`` given as the RK4 step is the default loop bit for bit; ``observe`` records
    a function of the state and control at the saved instants; ``accumulate`` runs once per
    substep (a count) and can carry a running maximum that bounds every saved sample."""
    from jaxbal.integrate import rk4_step, sampled_rollout

    def plant(t, x, u, a):
        return jnp.stack([x[1], -x[0] - 0.1 * x[1] + u])

    def ctrl(t, x, c, a):
        return -2.0 * x[0], c + 1

    kw = dict(period=1e-2, n_substeps=4, n_periods=103, save_every=10)
    x0 = jnp.array([1.0, 0.0])
    base = sampled_rollout(plant, ctrl, x0, 0, **kw)
    same = sampled_rollout(None, ctrl, x0, 0, **kw, substep=lambda t, x, u, h, a: rk4_step(
        lambda tt, xx, _: plant(tt, xx, u, a), t, x, h))
    np.testing.assert_array_equal(np.asarray(same.ys), np.asarray(base.ys))
    np.testing.assert_array_equal(np.asarray(same.us), np.asarray(base.us))
    obs = sampled_rollout(plant, ctrl, x0, 0, **kw, observe=lambda t, x, u, a: (t, x[0] * u),
                          accumulate=((jnp.zeros(()), jnp.zeros(())), lambda acc, t, x, u, a: (
                              acc[0] + 1, jnp.maximum(acc[1], jnp.abs(x[0])))))
    np.testing.assert_allclose(np.asarray(obs.us[0]), np.asarray(base.ts), atol=1e-12)
    np.testing.assert_allclose(np.asarray(obs.us[1]), np.asarray(base.ys[:, 0] * base.us),
                               rtol=1e-12)
    assert float(obs.acc[0]) == 103 * 4
    assert float(obs.acc[1]) >= float(np.max(np.abs(np.asarray(base.ys[:-1, 0]))))


def test_rollout_steps_is_rollout_on_equal_steps_and_fourth_order_on_a_graded_grid():
    from jaxbal.integrate import rollout, rollout_steps

    f = lambda t, y, a: -y * (1 + t)  # noqa: E731  (y = exp(-t - t^2/2))
    y0 = jnp.array([1.0])
    ts, ys = rollout_steps(f, y0, jnp.full(50, 0.02))
    ref = rollout(f, y0, dt=0.02, n_steps=50)
    np.testing.assert_allclose(np.asarray(ys), np.asarray(ref.ys), rtol=1e-14)
    np.testing.assert_allclose(np.asarray(ts), np.asarray(ref.ts), atol=1e-14)
    errs = []
    for n in (8, 16, 32):
        grid = np.geomspace(1, 8, n)
        hs = jnp.asarray(grid / grid.sum())               # graded steps that add up to 1
        ts, ys = rollout_steps(f, y0, hs)
        assert float(ts[-1]) == pytest.approx(1.0, abs=1e-14)
        errs.append(abs(float(ys[-1, 0]) - np.exp(-1.5)))
    orders = np.log2(np.array(errs[:-1]) / np.array(errs[1:]))
    assert np.all(orders > 3.7), orders


def test_lanes_flag_each_run_and_match_vmap():
    """``lanes``: the last axis indexes independent runs. dy/dt = y^2 from y0 blows up at
    t = 1/y0: over 1.5 s only the run from y0 = 1 does (at 1 s), and the flags, times and
    states equal those of the vmapped single-run rollouts."""
    def f(t, y, args):
        return {"y": y["y"] * y["y"], "z": -y["z"]}

    y0 = jnp.array([0.2, 0.5, 1.0, 1e-3])
    z0 = jnp.ones((2, 4))  # a leaf with another axis before the lanes
    kw = dict(dt=1e-3, n_steps=1500, save_every=100)
    lanes = rollout(f, {"y": y0, "z": z0}, lanes=True, **kw)
    one = jax.vmap(lambda a, b: rollout(f, {"y": a, "z": b}, **kw), in_axes=(0, 1))(y0, z0)
    np.testing.assert_array_equal(np.asarray(lanes.diverged), [False, False, True, False])
    np.testing.assert_array_equal(np.asarray(lanes.diverged), np.asarray(one.diverged))
    np.testing.assert_array_equal(np.asarray(lanes.t_diverged), np.asarray(one.t_diverged))
    assert abs(float(lanes.t_diverged[2]) - 1.0) < 0.01  # the blow-up time 1/y0, to RK4's step
    ok = ~np.asarray(lanes.diverged)
    np.testing.assert_array_equal(np.asarray(lanes.ys["y"])[:, ok],
                                  np.asarray(one.ys["y"]).T[:, ok])
    np.testing.assert_array_equal(np.moveaxis(np.asarray(lanes.ys["z"]), -1, 0),
                                  np.asarray(one.ys["z"]))
    with pytest.raises(ValueError, match="trailing lane axis"):
        rollout(f, {"y": jnp.array(0.2), "z": z0}, lanes=True, **kw)
