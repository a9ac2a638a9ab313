"""The 2D balancer (3.1)–(3.10) and its momentum controller (3.11)–(3.33)."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from scipy.integrate import solve_ivp
from scipy.optimize import brentq

from jaxbal.control import momentum as mom
from jaxbal.integrate import rollout
from jaxbal.metrics import step_metrics
from jaxbal.robots import balancer2d as b2d
from jaxbal.sim import balanced_state, simulate_balancer2d

P = b2d.load_params("balancer2d", "simulator")
G = P.g


def _numpy_closed_loop(par, q2d, pole):
    """The same equations written independently in numpy: (3.1)-(3.2), (3.10), (3.12), (3.32)."""
    m1, l1, lc1, I1, m2, l2, lc2, I2, g = par
    c = m1 + m2
    c1 = m1 * lc1**2 + m2 * l1**2 + I1
    c2 = m2 * lc2**2 + I2
    c3 = m2 * l1 * lc2
    c4 = m1 * lc1 + m2 * l1
    c5 = m2 * lc2
    q1d = np.arctan2(c4 + c5 * np.cos(q2d), c5 * np.sin(q2d))
    a = c1 * c2 - (c3 * np.cos(q2d)) ** 2
    K = c4 * np.sin(q1d) * (c2 + c3 * np.cos(q2d)) - c5 * np.sin(q1d + q2d) * (
        c1 + c3 * np.cos(q2d))
    beta = g * (c3 * c5 * np.cos(q2d) * np.sin(q1d + q2d) - c2 * c4 * np.sin(q1d))
    gamma1 = c1 + c2 + 2 * c3 * np.cos(q2d)
    gamma2 = -g * (c4 * np.sin(q1d) + c5 * np.sin(q1d + q2d))
    ks = a * pole**4 / gamma2
    kp = 4 * pole**3 * a / (g * K)
    kd = (6 * pole**2 * a - beta - gamma1 * ks) / (g * K)
    kdd = 4 * pole * a / (g * K)

    def rhs(t, y):
        q1, q2, d1, d2 = y
        X = (c4 * np.cos(q1) + c5 * np.cos(q1 + q2)) / c
        dX = -(c4 * np.sin(q1) * d1 + c5 * np.sin(q1 + q2) * (d1 + d2)) / c
        L = (c1 + c2 + 2 * c3 * np.cos(q2)) * d1 + (c2 + c3 * np.cos(q2)) * d2
        tau = (-c * g * kdd * dX - c * g * kd * X + kp * L + ks * (q2d - q2)
               + c5 * g * np.cos(q1 + q2))
        M = np.array([[c1 + c2 + 2 * c3 * np.cos(q2), c2 + c3 * np.cos(q2)],
                      [c2 + c3 * np.cos(q2), c2]])
        h = np.array([
            -(2 * c3 * np.sin(q2) * d1 * d2 + c3 * np.sin(q2) * d2**2)
            + c4 * g * np.cos(q1) + c5 * g * np.cos(q1 + q2),
            c3 * np.sin(q2) * d1**2 + c5 * g * np.cos(q1 + q2)])
        dd = np.linalg.solve(M, np.array([0.0, tau]) - h)
        return [d1, d2, dd[0], dd[1]]

    return rhs


@pytest.fixture(scope="module")
def straighten():
    x0 = balanced_state(P, -np.pi / 2)
    run = jax.jit(lambda x0: simulate_balancer2d(P, x0, pole=7.0, command=0.0, t_final=3.0,
                                                 dt=1e-3))(x0)
    return x0, run


def test_closed_loop_matches_dop853(straighten):
    x0, run = straighten
    rhs = _numpy_closed_loop(tuple(float(v) for v in P), 0.0, 7.0)
    t = np.asarray(run.traj.ts)
    y0 = np.concatenate([np.asarray(x0.q), np.asarray(x0.dq)])
    ref = solve_ivp(rhs, (0.0, 3.0), y0, method="DOP853", rtol=1e-10, atol=1e-12, t_eval=t)
    err = np.max(np.abs(ref.y[:2].T - np.asarray(run.traj.ys.q)))
    assert err < 1e-6, err


def test_step_size_converged(straighten):
    x0, run = straighten
    half = simulate_balancer2d(P, x0, pole=7.0, command=0.0, t_final=3.0, dt=5e-4, save_every=2)
    assert np.max(np.abs(np.asarray(half.traj.ys.q) - np.asarray(run.traj.ys.q))) < 1e-9


def test_fig3_2_settles_in_about_one_second(straighten):
    x0, run = straighten
    t, q = np.asarray(run.traj.ts), np.asarray(run.traj.ys.q)
    m2 = step_metrics(t, q[:, 1], -np.pi / 2, 0.0)
    m1 = step_metrics(t, q[:, 0], float(x0.q[0]), np.pi / 2, band=0.05)
    assert m2["settling_time_s"] < 1.0 and m1["settling_time_s"] < 1.0
    # the initial motion is opposite to the command (negative velocity gain, §3.6.1)
    assert m2["opposite_motion_rad"] > 0.1
    assert abs(q[-1, 0] - np.pi / 2) < 1e-4 and abs(q[-1, 1]) < 1e-4


def test_angular_momentum_rate_is_gravity_moment(straighten):
    # dL/dt = -c g X (3.5), along a controlled (tau != 0) trajectory, evaluated exactly with jvp
    _, run = straighten
    k = b2d.coefficients(P)
    ys, tau = run.traj.ys, run.tau

    def ldot(y, u):
        dy = b2d.dynamics(P, y, u)
        _, lt = jax.jvp(lambda q, dq: b2d.angular_momentum(P, q, dq), (y.q, y.dq), (dy.q, dy.dq))
        return lt

    lhs = jax.vmap(ldot)(ys, tau)
    rhs = -k.c * G * b2d.com_offset(P, ys.q)
    assert float(jnp.max(jnp.abs(tau))) > 0.5
    np.testing.assert_allclose(lhs, rhs, atol=1e-12 * float(jnp.max(jnp.abs(rhs))) + 1e-13)
    # and by finite differences of the simulated L (second order in the sample spacing)
    L = np.asarray(b2d.angular_momentum(P, ys.q, ys.dq))
    dt = float(run.traj.ts[1] - run.traj.ts[0])
    fd = (L[2:] - L[:-2]) / (2 * dt)
    assert np.max(np.abs(fd - np.asarray(rhs)[1:-1])) < 1e-4 * np.max(np.abs(rhs))


def test_energy_conserved_unactuated_and_converges_at_fourth_order():
    x0 = b2d.State(q=jnp.array([np.pi / 2 + 0.1, 0.2]), dq=jnp.zeros(2))
    f = lambda t, y, a: b2d.dynamics(P, y, 0.0)  # noqa: E731
    drift = []
    for dt in (1e-3, 5e-4):
        n = int(round(2.0 / dt))
        tr = rollout(f, x0, dt=dt, n_steps=n, save_every=n // 200)
        e = b2d.energy(P, tr.ys)
        drift.append(float(jnp.max(jnp.abs(e - e[0])) / jnp.abs(e[0])))
    assert float(jnp.max(jnp.abs(tr.ys.dq))) > 10.0  # it really fell
    assert drift[0] < 1e-6, drift
    assert 12.0 < drift[0] / drift[1] < 20.0, drift  # ~16x for a fourth-order method


@pytest.mark.parametrize("q2d", [0.0, -np.pi / 2, -1.0])
def test_linearised_closed_loop_has_all_poles_at_minus_p(q2d):
    pole = 7.0
    q1d = float(b2d.balanced_q1(P, q2d))
    ctrl = mom.momentum_controller(P, pole)
    from jaxbal.commands import constant

    cmd = constant(q2d)

    def h(eta):
        s = b2d.State(q=eta[:2] + jnp.array([q1d, q2d]), dq=eta[2:])
        ds = b2d.dynamics(P, s, ctrl(0.0, s, cmd(0.0)))
        return jnp.concatenate([ds.q, ds.dq])

    assert np.max(np.abs(np.asarray(h(jnp.zeros(4))))) < 1e-12  # an equilibrium
    A = np.asarray(jax.jacfwd(h)(jnp.zeros(4)))
    # a 4-fold eigenvalue is ill-conditioned (eig error ~ eps^(1/4)); the characteristic
    # polynomial is not: compare it with (s + p)^4 coefficient by coefficient ...
    want = np.array([1.0, 4 * pole, 6 * pole**2, 4 * pole**3, pole**4])
    np.testing.assert_allclose(np.poly(A), want, rtol=1e-9)
    # ... and check (A + pI)^4 = 0 (all eigenvalues are -p, in one Jordan block)
    N = A + pole * np.eye(4)
    assert np.max(np.abs(np.linalg.matrix_power(N, 4))) < 1e-9 * pole**4
    ev = np.linalg.eigvals(A)
    assert abs(np.mean(ev).real + pole) < 1e-9 and np.max(np.abs(ev + pole)) < 1e-2
    # with distinct poles the eigenvalues themselves are well conditioned: within 1e-6
    poles = np.array([-5.0, -6.0, -7.0, -8.5])
    gains = mom.place_poles(P, q2d, poles)

    def h2(eta):
        s = b2d.State(q=eta[:2] + jnp.array([q1d, q2d]), dq=eta[2:])
        ds = b2d.dynamics(P, s, mom.torque(P, gains, s))
        return jnp.concatenate([ds.q, ds.dq])

    ev2 = np.sort(np.linalg.eigvals(np.asarray(jax.jacfwd(h2)(jnp.zeros(4)))).real)
    np.testing.assert_allclose(ev2, np.sort(poles), atol=1e-6)


def test_charpoly_of_pole_placement_gains_is_binomial():
    for q2d in (0.0, -0.7, -np.pi / 2):
        g = mom.pole_placement(P, q2d, 5.0)
        np.testing.assert_allclose(mom.charpoly(P, q2d, g), [1, 20, 150, 500, 625], rtol=1e-12)


def test_laws_3_11_and_3_12_are_equal():
    g = mom.pole_placement(P, -0.5, 7.0)
    s = b2d.State(q=jnp.array([1.7, -0.3]), dq=jnp.array([0.4, -1.1]))
    assert float(mom.torque(P, g, s, 0.2)) == pytest.approx(float(mom.torque_311(P, g, s, 0.2)),
                                                            rel=1e-13)


def test_balanced_q1_zeroes_com_offset_with_com_above():
    q2 = jnp.linspace(-2.8, 2.8, 29)
    q1 = b2d.balanced_q1(P, q2)
    q = jnp.stack([q1, q2], -1)
    np.testing.assert_allclose(b2d.com_offset(P, q), 0.0, atol=1e-15)
    assert bool(jnp.all(b2d.com(P, q)[:, 1] > 0))


def test_velocity_gain_formulas_agree_and_vanish_with_K():
    q2 = jnp.linspace(-3.0, 3.0, 61)
    np.testing.assert_allclose(b2d.velocity_gain(P, q2), b2d.velocity_gain_general(P, q2),
                               rtol=1e-12, atol=1e-14)
    # the good balancer has G_V < 0 everywhere; a top-heavy one (m2 = 3 kg) has configurations
    # with G_V = 0 (uncontrollable); K must vanish there too (proof after (3.22))
    assert float(jnp.max(b2d.velocity_gain(P, q2))) < 0
    heavy = P._replace(m2=3.0)
    gv = lambda x: float(b2d.velocity_gain(heavy, x))  # noqa: E731
    xs = np.linspace(-3.1, 3.1, 621)
    vals = np.array([gv(x) for x in xs])
    idx = np.nonzero(np.sign(vals[:-1]) != np.sign(vals[1:]))[0]
    assert idx.size > 0
    root = brentq(gv, xs[idx[0]], xs[idx[0] + 1], xtol=1e-15)
    K = float(mom.config_terms(heavy, root).K)
    assert abs(K) < 1e-12
    assert abs(float(mom.config_terms(heavy, root + 0.05).K)) > 1e-3  # and only there
    with pytest.raises(ValueError, match=r"K = .* = 0 violates \(3.18\).*uncontrollable.*G_V"):
        mom.pole_placement(heavy, root, 7.0)


def test_neutral_balance_is_rejected():
    # c4 = c5 needs m1 lc1 + m2 l1 = m2 lc2; then q2d = pi is a neutral balance (gamma2 = 0)
    p = P._replace(lc1=(P.m2 * P.lc2 - P.m2 * P.l1) / P.m1)
    k = b2d.coefficients(p)
    assert abs(float(k.c4 - k.c5)) < 1e-15
    with pytest.raises(ValueError, match=r"gamma2 = .* = 0 violates \(3.18\).*neutrally balanced"):
        mom.pole_placement(p, np.pi, 7.0)


@pytest.mark.parametrize("pole", [0.0, -3.0])
def test_wrong_sign_pole_is_rejected(pole):
    with pytest.raises(ValueError, match="p must be positive"):
        mom.pole_placement(P, 0.0, pole)
    with pytest.raises(ValueError, match="not in the left half plane"):
        mom.place_poles(P, 0.0, [-1.0, -2.0, -3.0, -pole])


def test_a_traced_wrong_sign_pole_gives_nan_gains_and_a_flagged_rollout():
    """Under jit the pole check cannot raise: a pole that is not positive gives NaN gains,
    and the rollout using them is flagged as diverged; a positive pole gives the eager gains
    (to rounding: jit compiles the arithmetic differently)."""
    gains = jax.jit(lambda p: mom.pole_placement(P, 0.0, p))
    assert all(np.isnan(float(v)) for v in gains(-3.0)[2:])
    np.testing.assert_allclose(np.asarray(gains(7.0)), np.asarray(mom.pole_placement(P, 0.0, 7.0)),
                               rtol=1e-13)
    run = jax.jit(jax.vmap(lambda p: simulate_balancer2d(
        P, balanced_state(P, 0.0), pole=p, t_final=0.5).traj.diverged))
    np.testing.assert_array_equal(run(jnp.array([7.0, 0.0, -3.0])), [False, True, True])


def test_trajectory_following_desired_momentum_is_balanced_motion():
    # L_d of (3.33) is the momentum of the balanced manifold moving with dX = 0
    q2, dq2 = jnp.array(-0.8), jnp.array(0.6)
    dq1 = b2d.balanced_dq1(P, q2, dq2)
    q = jnp.stack([b2d.balanced_q1(P, q2), q2])
    assert abs(float(b2d.com_velocity(P, q, jnp.stack([dq1, dq2])))) < 1e-14
    _, dq1_ad = jax.jvp(lambda x: b2d.balanced_q1(P, x), (q2,), (dq2,))
    assert float(dq1) == pytest.approx(float(dq1_ad), rel=1e-12)
    assert float(mom.desired_momentum(P, q2, dq2)) == pytest.approx(
        float(b2d.angular_momentum(P, q, jnp.stack([dq1, dq2]))), rel=1e-13)


def test_vmap_over_initial_states_equals_loop():
    x0s = jax.vmap(lambda q2: balanced_state(P, q2))(jnp.array([-1.2, -0.6, 0.3]))
    run = jax.jit(lambda x0: simulate_balancer2d(P, x0, pole=7.0, t_final=0.5).traj.y_final.q)
    batched = jax.vmap(run)(x0s)
    members = [b2d.State(q=x0s.q[i], dq=x0s.dq[i]) for i in range(3)]
    loop = np.stack([np.asarray(run(m)) for m in members])
    np.testing.assert_allclose(batched, loop, rtol=1e-12, atol=1e-14)


def _metric(pole, q0):
    x0 = b2d.State(q=q0, dq=jnp.zeros(2))
    run = simulate_balancer2d(P, x0, pole=pole, t_final=1.0, dt=2e-3, save_every=5,
                              checkpoint=True)
    e = run.traj.ys.q - jnp.array([jnp.pi / 2, 0.0])
    return jnp.mean(jnp.sum(e**2, -1))


def test_gradients_wrt_pole_and_initial_state_match_central_differences():
    pole = 7.0
    q0 = jnp.array([float(b2d.balanced_q1(P, -0.5)), -0.5])
    g_pole, g_q0 = jax.jit(jax.grad(_metric, argnums=(0, 1)))(pole, q0)
    fwd = jax.jacfwd(_metric, argnums=1)(pole, q0)
    np.testing.assert_allclose(fwd, g_q0, rtol=1e-10)
    h = 1e-5
    fd_pole = (_metric(pole + h, q0) - _metric(pole - h, q0)) / (2 * h)
    assert float(g_pole) == pytest.approx(float(fd_pole), rel=1e-5)
    for i in range(2):
        e = jnp.zeros(2).at[i].set(h)
        fd = (_metric(pole, q0 + e) - _metric(pole, q0 - e)) / (2 * h)
        assert float(g_q0[i]) == pytest.approx(float(fd), rel=1e-5)


def test_componentwise_dynamics_match_matrix_form():
    rng = np.random.default_rng(3)
    for _ in range(5):
        s = b2d.State(q=jnp.asarray(rng.uniform(-3, 3, 2)), dq=jnp.asarray(rng.uniform(-5, 5, 2)))
        tau = float(rng.uniform(-2, 2))
        dd = b2d.dynamics(P, s, tau).dq
        lhs = b2d.mass_matrix(P, s.q) @ dd + b2d.bias_forces(P, s.q, s.dq)
        np.testing.assert_allclose(lhs, [0.0, tau], atol=1e-12)


def test_simulation_is_not_retraced_for_new_values():
    import chex

    @jax.jit
    @chex.assert_max_traces(n=1)
    def run(pole, q0):
        x0 = b2d.State(q=q0, dq=jnp.zeros(2))
        return simulate_balancer2d(P, x0, pole=pole, t_final=0.2).traj.y_final.q

    chex.clear_trace_counter()
    q0 = np.array([float(b2d.balanced_q1(P, -0.5)), -0.5])
    a = run(np.float64(7.0), q0)
    b = run(np.float64(6.0), q0 + 0.01)
    assert not np.allclose(a, b)
