"""The rolling sphere on compliant ground (thesis §2.3, Figs 2.9–2.14)."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from jaxbal.integrate import rollout
from jaxbal.robots import sphere as sp

DT, T = 2e-5, 0.8  # the step-size study (experiment sphere_convergence) gives the same metrics


@pytest.fixture(scope="module")
def run():
    p = sp.thesis_params()
    s0 = sp.initial_state()
    n = int(round(T / DT))
    tr = jax.jit(lambda pp: rollout(lambda t, y, a: sp.dynamics(a, y), s0, dt=DT, n_steps=n,
                                    args=pp))(p)
    assert not bool(tr.diverged)
    fn, ft, _ = sp.contact_forces(p, tr.ys)
    return p, tr, np.asarray(fn), np.asarray(ft)


def test_normal_force_never_negative_and_continuous(run):
    p, tr, fn, _ = run
    assert fn.min() >= 0.0
    assert fn.max() > 100.0  # the first impact (thesis Fig. 2.11 peaks near 240 N)
    # a 2e-5 s step is ~1/110 of the first contact; the steepest step-to-step change is ~5 % of
    # the peak (measured 13 N of 240 N), and none at touch-down or lift-off (below)
    jumps = np.abs(np.diff(fn))
    assert jumps.max() < 0.08 * fn.max()
    # at every touch-down and lift-off the force is near zero on the adjacent sample
    on = fn > 0
    edges = np.where(np.diff(on.astype(int)) != 0)[0]
    assert len(edges) > 4
    for i in edges:
        assert min(fn[i], fn[i + 1]) == 0.0
        assert max(fn[i], fn[i + 1]) < 0.05 * fn.max()


def test_friction_inside_cone(run):
    p, tr, fn, ft = run
    assert np.all(np.linalg.norm(ft, axis=1) <= p.contact.mu * fn * (1 + 1e-12) + 1e-15)
    # same initial velocity in x and y: the friction is the same in both directions
    np.testing.assert_allclose(ft[:, 0], ft[:, 1], atol=1e-9 * np.abs(ft).max())


def test_sphere_ends_up_rolling(run):
    p, tr, fn, _ = run
    ys = tr.ys
    vp = np.asarray(sp.contact_point_velocity(p, ys))
    vx = np.asarray(ys.v[:, 0])
    cx = np.asarray(ys.c[:, 0])
    ts = np.asarray(tr.ts)
    # contact-point velocity -> 0 while the CoM keeps moving (Fig. 2.14)
    assert np.linalg.norm(vp[-1, :2]) < 1e-6
    late = ts > T - 0.1
    assert np.all(fn[late] > 0)  # continuous contact
    assert cx[-1] - cx[late][0] == pytest.approx(5 / 7 * 0.5 * (ts[-1] - ts[late][0]), rel=1e-4)
    # friction is horizontal and acts at CP = (0, 0, -R): I w_y + m R v_x is conserved, so
    # rolling without slip gives v_x = 5/7 of the initial 0.5 m/s
    L = p.I * np.asarray(ys.w[:, 1]) + p.m * p.R * vx
    np.testing.assert_allclose(L, p.m * p.R * 0.5, rtol=1e-10)
    assert vx[-1] == pytest.approx(5 / 7 * 0.5, rel=1e-8)


def test_first_bounce_slips_then_sticks_briefly(run):
    p, tr, fn, _ = run
    ts = np.asarray(tr.ts)
    on = np.where(fn > 0)[0]
    start = on[0]
    end = start + np.argmax(fn[start:] == 0)
    assert 0.129 < ts[start] < 0.132  # free fall of the lowest point from 8.35 cm
    ys = jax.tree_util.tree_map(lambda a: a[start:end], tr.ys)
    z = -np.asarray(sp.lowest_point_height(p, ys))
    vp = np.asarray(sp.contact_point_velocity(p, ys))[:, :2]
    c = p.contact
    fstick = -np.sqrt(z)[:, None] * (c.kt * np.asarray(ys.u) + c.dt * vp)
    stick = np.linalg.norm(fstick, axis=1) <= c.mu * fn[start:end]
    assert not stick[0]  # starts slipping
    assert stick.any()
    dur = stick.sum() * DT
    assert 0 < dur < 1e-3  # "sticks on the ground for less than 1 ms"


def test_sticking_is_the_stick_force_inside_the_cone(run):
    p, tr, fn, ft = run
    stick = np.asarray(sp.sticking(p, tr.ys))
    z = -np.asarray(sp.lowest_point_height(p, tr.ys))
    vp = np.asarray(sp.contact_point_velocity(p, tr.ys))[:, :2]
    c = p.contact
    fstick = -np.sqrt(np.clip(z, 0, None))[:, None] * (c.kt * np.asarray(tr.ys.u) + c.dt * vp)
    np.testing.assert_array_equal(stick, (fn > 0) & (np.linalg.norm(fstick, axis=1)
                                                     <= c.mu * fn))
    assert 0 < stick.sum() < (fn > 0).sum()  # both regimes occur
    # (2.30): the friction is the stick force while sticking, on the cone while slipping
    np.testing.assert_allclose(ft[stick], fstick[stick], rtol=1e-12, atol=1e-12)
    slip = (fn > 0) & ~stick
    np.testing.assert_allclose(np.linalg.norm(ft[slip], axis=1), c.mu * fn[slip], rtol=1e-12)


def test_quaternion_stays_unit(run):
    _, tr, _, _ = run
    q = np.asarray(tr.ys.q)
    assert np.max(np.abs(np.linalg.norm(q, axis=1) - 1)) < 1e-9


def test_free_flight_is_ballistic():
    p = sp.thesis_params()
    s0 = sp.initial_state(height=0.5, vx=0.3, vy=-0.2)
    tr = rollout(lambda t, y, a: sp.dynamics(a, y), s0, dt=1e-3, n_steps=100, args=p,
                 save_every=100)
    c = np.asarray(tr.y_final.c)
    np.testing.assert_allclose(c, [0.03, -0.02, 0.5 - 0.5 * 9.81 * 0.01], rtol=1e-12)
    assert bool(jnp.all(tr.y_final.u == 0))


def test_dynamics_has_the_shared_face_and_refuses_an_input():
    """``dynamics(p, state, u)`` like every robot: ``u=None`` is the unactuated sphere, any
    other input is refused by name instead of being dropped."""
    p = sp.thesis_params()
    s0 = sp.initial_state(height=0.5, vx=0.3, vy=-0.2)
    a, b = sp.dynamics(p, s0), sp.dynamics(p, s0, None)
    for x, y in zip(jax.tree_util.tree_leaves(a), jax.tree_util.tree_leaves(b), strict=True):
        np.testing.assert_array_equal(x, y)
    np.testing.assert_allclose(np.asarray(a.v), [0.0, 0.0, -p.g])   # in flight: gravity alone
    with pytest.raises(ValueError, match="u must be None"):
        sp.dynamics(p, s0, jnp.zeros(3))


def test_energy_is_constant_in_flight_and_lost_in_the_bounces(run):
    """In free flight RK4 keeps T + V to rounding (it is exact for the ballistic arc); the
    compliant contact dissipates (2.22), so the energy after the bounces is lower."""
    p = sp.thesis_params()
    s0 = sp.initial_state(height=0.5, vx=0.3, vy=-0.2)._replace(w=jnp.array([1.0, -2.0, 3.0]))
    tr = rollout(lambda t, y, a: sp.dynamics(a, y), s0, dt=1e-3, n_steps=100, args=p)
    e = np.asarray(sp.energy(p, tr.ys))
    assert np.max(np.abs(e - e[0])) < 1e-14 * abs(e[0])
    _, bounce, _, _ = run
    eb = np.asarray(sp.energy(p, bounce.ys))
    assert eb[-1] < 0.5 * eb[0]
