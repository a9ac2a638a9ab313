"""The planar hopper (4.1)-(4.8): Lagrangian cross-check, stance = balancer, flight invariants,
standing balance, and the time-reversed launch reference."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from jaxbal.control import hopping as hc
from jaxbal.control import momentum as mom
from jaxbal.hopsim import launch_reference
from jaxbal.integrate import rollout, sampled_rollout
from jaxbal.robots import balancer2d as b2d
from jaxbal.robots import hopper2d as hop

P = hop.load_params()
SIM = hop.simulation_settings()
BODY = P.body


def _lagrangian_eom(body, q, dq):
    """M and h from the Lagrangian of two rigid links with a free foot (independent of 4.1-4.4)."""

    def points(q):
        x, y, q1, q2 = q
        e1 = jnp.array([jnp.cos(q1), jnp.sin(q1)])
        e12 = jnp.array([jnp.cos(q1 + q2), jnp.sin(q1 + q2)])
        foot = jnp.array([x, y])
        return foot + body.lc1 * e1, foot + body.l1 * e1 + body.lc2 * e12

    def lagrangian(q, dq):
        g1, g2 = points(q)
        v1 = jax.jvp(lambda qq: points(qq)[0], (q,), (dq,))[1]
        v2 = jax.jvp(lambda qq: points(qq)[1], (q,), (dq,))[1]
        w1, w12 = dq[2], dq[2] + dq[3]
        T = 0.5 * (body.m1 * v1 @ v1 + body.m2 * v2 @ v2 + body.I1 * w1**2 + body.I2 * w12**2)
        V = body.g * (body.m1 * g1[1] + body.m2 * g2[1])
        return T - V

    M = jax.hessian(lagrangian, argnums=1)(q, dq)
    dLdq = jax.grad(lagrangian, argnums=0)(q, dq)
    cross = jax.jacfwd(jax.grad(lagrangian, argnums=1), argnums=0)(q, dq)
    return M, cross @ dq - dLdq


@pytest.mark.parametrize("body", [BODY, BODY._replace(lc1=0.2, I1=0.03)])
def test_equations_4_1_to_4_4_match_the_lagrangian(body):
    rng = np.random.default_rng(0)
    for _ in range(4):
        q = jnp.asarray(rng.uniform(-2, 2, 4))
        dq = jnp.asarray(rng.uniform(-3, 3, 4))
        M, h = _lagrangian_eom(body, q, dq)
        np.testing.assert_allclose(hop.mass_matrix(body, q), M, rtol=1e-12, atol=1e-12)
        np.testing.assert_allclose(hop.bias_forces(body, q, dq), h, rtol=1e-11, atol=1e-11)


def _random_states(n, seed=0):
    rng = np.random.default_rng(seed)
    q = np.c_[rng.normal(0, 0.1, n), rng.uniform(-2e-3, 1e-3, n), rng.uniform(-10, 10, n),
              rng.uniform(-10, 10, n)]
    return (hop.HopperState(jnp.asarray(q), jnp.asarray(rng.normal(0, 3, (n, 4))),
                            jnp.asarray(rng.normal(0, 1e-4, n))),
            jnp.asarray(rng.normal(0, 50, n)))


def test_closed_form_dynamics_is_the_general_solve_and_calls_no_lapack():
    """The block-elimination solve of :func:`hopper2d.dynamics` equals ``jnp.linalg.solve`` of
    the matrix form (values and forward/reverse derivatives, on random states in and out of
    contact), and its compiled form contains no custom call (no LAPACK per RK4 stage)."""
    s, tau = _random_states(500)
    a = jax.vmap(hop.dynamics, (None, 0, 0))(P, s, tau)
    b = jax.vmap(hop.dynamics_matrix_form, (None, 0, 0))(P, s, tau)
    scale = 1 + np.abs(np.asarray(b.dq))
    assert np.max(np.abs(np.asarray(a.dq - b.dq)) / scale) < 1e-10
    np.testing.assert_array_equal(a.u, b.u)

    def flat(f):
        def g(x, tau):
            st = hop.HopperState(x[:4], x[4:8], x[8])
            d = f(P, st, tau)
            return jnp.concatenate([d.dq, d.u[None]])
        return g

    X = jnp.concatenate([s.q, s.dq, s.u[:, None]], 1)[:50]
    Ja = jax.vmap(jax.jacfwd(flat(hop.dynamics), argnums=(0, 1)))(X, tau[:50])
    Jb = jax.vmap(jax.jacfwd(flat(hop.dynamics_matrix_form), argnums=(0, 1)))(X, tau[:50])
    Jr = jax.vmap(jax.jacrev(flat(hop.dynamics), argnums=(0, 1)))(X, tau[:50])
    for ja, jb, jr in zip(Ja, Jb, Jr, strict=True):
        sc = 1 + np.abs(np.asarray(jb))
        assert np.max(np.abs(np.asarray(ja - jb)) / sc) < 1e-8
        assert np.max(np.abs(np.asarray(jr - ja)) / sc) < 1e-8
    txt = jax.jit(lambda st, t: hop.dynamics(P, st, t)).lower(
        jax.tree_util.tree_map(lambda x: x[0], s), tau[0]).compile().as_text()
    assert "custom-call" not in txt
    # the matrix form does call LAPACK (the check can fail)
    txt_b = jax.jit(lambda st, t: hop.dynamics_matrix_form(P, st, t)).lower(
        jax.tree_util.tree_map(lambda x: x[0], s), tau[0]).compile().as_text()
    assert "custom-call" in txt_b


def test_dynamics_derivative_is_autodiff_in_every_contact_regime_and_for_the_parameters():
    """The written-out JVP of :func:`hopper2d.dynamics` (the columns of M^-1 and the kept
    coefficients of ``r' - M' ddq``) equals automatic differentiation of the matrix form in
    flight, stick, slip and the onset band, in forward and reverse mode, with a tangent of the
    torque; and the derivative with respect to parameters (a contact constant, a body mass, the
    gravity) takes automatic differentiation's path and agrees too."""
    rng = np.random.default_rng(7)
    n = 400
    cp = P.contact
    y = -np.r_[rng.uniform(-1e-3, 0, n // 4), rng.uniform(0, cp.onset, n // 4),
               rng.uniform(cp.onset, 2e-3, n // 2)]
    q = np.c_[rng.normal(0, 0.1, n), y, rng.uniform(-4, 4, n), rng.uniform(-4, 4, n)]
    # slow and fast sliding, so that both stick and slip occur in contact
    dq = np.c_[rng.normal(0, 1, n) * 10.0 ** rng.uniform(-4, 0, n), rng.normal(0, 0.5, n),
               rng.normal(0, 3, (n, 2))]
    s = hop.HopperState(jnp.asarray(q), jnp.asarray(dq), jnp.asarray(rng.normal(0, 1e-4, n)))
    tau = jnp.asarray(rng.normal(0, 50, n))

    def flat(f, p=P):
        def g(x, t):
            d = f(p, hop.HopperState(x[:4], x[4:8], x[8]), t)
            return jnp.concatenate([d.q, d.dq, d.u[None]])
        return g

    X = jnp.concatenate([s.q, s.dq, s.u[:, None]], 1)
    Ja = jax.vmap(jax.jacfwd(flat(hop.dynamics), argnums=(0, 1)))(X, tau)
    Jb = jax.vmap(jax.jacfwd(flat(hop.dynamics_matrix_form), argnums=(0, 1)))(X, tau)
    Jr = jax.vmap(jax.jacrev(flat(hop.dynamics), argnums=(0, 1)))(X, tau)
    for ja, jb, jr in zip(Ja, Jb, Jr, strict=True):
        sc = 1 + np.abs(np.asarray(jb))
        assert np.max(np.abs(np.asarray(ja - jb)) / sc) < 1e-9
        assert np.max(np.abs(np.asarray(jr - jb)) / sc) < 1e-9
    # every regime is in the sample
    from jaxbal import contact as C
    fn, ft, _ = jax.vmap(lambda x: jnp.stack(C._planar_contact(cp, -x[1], -x[5], x[4], x[8])))(X).T
    slip = (fn > 0) & (jnp.abs(ft) >= cp.mu * fn * (1 - 1e-12))
    assert int(jnp.sum(fn == 0)) > 50 and int(jnp.sum(slip)) > 20
    assert int(jnp.sum((fn > 0) & ~slip)) > 20
    assert int(jnp.sum((-X[:, 1] > 0) & (-X[:, 1] < cp.onset) & (fn > 0))) > 20

    def with_params(dn, m2, g):
        return P._replace(contact=cp._replace(dn=dn), body=P.body._replace(m2=m2, g=g))

    theta = jnp.array([cp.dn, P.body.m2, P.body.g])
    for x, t in zip(X[:12], tau[:12], strict=True):
        ga = jax.jacfwd(lambda th, x=x, t=t: flat(hop.dynamics, with_params(*th))(x, t))(theta)
        gb = jax.jacfwd(lambda th, x=x, t=t: flat(hop.dynamics_matrix_form,
                                                   with_params(*th))(x, t))(theta)
        np.testing.assert_allclose(ga, gb, rtol=1e-9, atol=1e-9 * float(np.max(np.abs(gb))))


def test_planar_contact_derivative_is_autodiff_through_the_guards():
    """The written-out JVP of :func:`jaxbal.contact.ground_contact_planar` equals automatic
    differentiation of the guarded laws (2.22), (2.26)-(2.30) with both regularisations, in
    stick, slip, no contact and the onset band; reverse mode and the derivative with respect to a
    contact constant (D_n) agree too."""
    from jaxbal import contact as C

    cp = P.contact
    rng = np.random.default_rng(1)
    n = 2000
    X = jnp.asarray(np.c_[rng.uniform(-2e-4, 2e-3, n), rng.normal(0, 0.5, n),
                          rng.normal(0, 0.3, n), rng.normal(0, 3e-4, n)])

    def f(x):
        return jnp.stack(C.ground_contact_planar(cp, *x))

    def g(x):
        return jnp.stack(C._planar_contact(cp, *x))

    np.testing.assert_array_equal(jax.vmap(f)(X), jax.vmap(g)(X))
    Ja, Jb = jax.vmap(jax.jacfwd(f))(X), jax.vmap(jax.jacfwd(g))(X)
    sc = 1 + np.abs(np.asarray(Jb))
    assert np.max(np.abs(np.asarray(Ja - Jb)) / sc) < 1e-9
    assert np.max(np.abs(np.asarray(jax.vmap(jax.jacrev(f))(X) - Ja)) / sc) < 1e-9
    # the cases are all present in the sample
    fn, ft, _ = jax.vmap(g)(X).T
    z = X[:, 0]
    assert int(jnp.sum(fn == 0)) > 100 and int(jnp.sum((z > 0) & (z < cp.onset))) > 20
    slip = (fn > 0) & (jnp.abs(ft) >= cp.mu * fn * (1 - 1e-12))
    assert int(jnp.sum(slip)) > 50 and int(jnp.sum((fn > 0) & ~slip)) > 50
    for x in X[:20]:
        da = jax.jacfwd(lambda d, x=x: jnp.stack(C.ground_contact_planar(cp._replace(dn=d), *x)))(
            cp.dn)
        db = jax.jacfwd(lambda d, x=x: jnp.stack(C._planar_contact(cp._replace(dn=d), *x)))(cp.dn)
        np.testing.assert_allclose(da, db, rtol=1e-12, atol=1e-18)


def test_pinned_foot_rows_are_the_balancer():
    # with xdd = ydd = 0, rows 3-4 of (4.1)-(4.4) are (3.1)-(3.2) = (4.5)-(4.6)
    rng = np.random.default_rng(1)
    for _ in range(4):
        q12, dq12 = rng.uniform(-2, 2, 2), rng.uniform(-3, 3, 2)
        q = jnp.concatenate([jnp.zeros(2), q12])
        dq = jnp.concatenate([jnp.zeros(2), dq12])
        M = hop.mass_matrix(BODY, q)
        np.testing.assert_allclose(M[2:, 2:], b2d.mass_matrix(BODY, jnp.asarray(q12)), rtol=1e-13)
        np.testing.assert_allclose(hop.bias_forces(BODY, q, dq)[2:],
                                   b2d.bias_forces(BODY, jnp.asarray(q12), jnp.asarray(dq12)),
                                   rtol=1e-12, atol=1e-12)


def _flight(tau):
    s0 = hop.HopperState(q=jnp.array([0.0, 0.5, 1.9, -1.2]), dq=jnp.array([1.0, 2.0, -3.0, 5.0]),
                         u=jnp.zeros(()))
    f = lambda t, y, a: hop.dynamics(P, y, tau(t))  # noqa: E731
    return rollout(f, s0, dt=1e-3, n_steps=300)


def test_flight_conserves_momentum_about_com_and_com_is_a_parabola():
    tr = _flight(lambda t: 30.0 * jnp.sin(20 * t))  # the knee works: internal torque only
    assert float(jnp.min(tr.ys.q[:, 1])) > 0  # never touches the ground
    LG = hop.momentum_about_com(BODY, tr.ys.q, tr.ys.dq)
    np.testing.assert_allclose(LG, LG[0], atol=1e-9 * (1 + abs(float(LG[0]))))
    G = hop.com(BODY, tr.ys.q)
    vG0 = hop.com_velocity(BODY, tr.ys.q[0], tr.ys.dq[0])
    t = tr.ts
    np.testing.assert_allclose(G[:, 0], G[0, 0] + vG0[0] * t, atol=1e-10)
    np.testing.assert_allclose(G[:, 1], G[0, 1] + vG0[1] * t - 0.5 * BODY.g * t**2, atol=1e-10)


def test_flight_without_torque_conserves_energy():
    """In flight with no torque, ``energy(p, state)`` (kinetic plus gravitational) is constant
    to the RK4 error; with the knee working it is not (the knee does work)."""
    for tau, const in ((lambda t: 0.0, True), (lambda t: 30.0 * jnp.sin(20 * t), False)):
        tr = _flight(tau)
        assert float(jnp.min(tr.ys.q[:, 1])) > 0
        E = np.asarray(jax.vmap(lambda q, dq: hop.energy(P, hop.HopperState(q, dq, 0.0)))(
            tr.ys.q, tr.ys.dq))
        drift = np.max(np.abs(E - E[0])) / abs(E[0])
        assert (drift < 1e-9) if const else (drift > 1e-3), drift


def test_standing_hopper_stays_balanced_with_the_balance_controller():
    gains = mom.pole_placement(BODY, 0.0, 7.0)

    def ctrl(t, x, c, a):
        return mom.torque(BODY, gains, b2d.State(q=x.q[2:], dq=x.dq[2:])), c

    x0 = hop.stance_state(P, jnp.array([jnp.pi / 2 + 0.02, -0.03]))
    tr = sampled_rollout(lambda t, x, u, a: hop.dynamics(P, x, u), ctrl, x0, (),
                         period=SIM["period"], n_substeps=int(round(SIM["period"] / SIM["h"])),
                         n_periods=int(round(2.0 / SIM["period"])), save_every=100)
    assert not bool(tr.diverged)
    qf = np.asarray(tr.ys.q[-1])
    assert abs(qf[2] - np.pi / 2) < 1e-3 and abs(qf[3]) < 1e-3
    assert abs(qf[0]) < 1e-3  # the foot did not slide away
    fy = jax.vmap(lambda x: hop.contact_forces(P, x)[1])(tr.ys)
    assert float(jnp.min(fy[1:])) > 0  # contact never lost
    k = b2d.coefficients(BODY)
    assert float(fy[-1]) == pytest.approx(float(k.c * BODY.g), rel=1e-3)


def test_time_reversed_reference_obeys_gravity_moment():
    eta = jnp.array([2.04, -1.45, -4.4, 7.5])
    ref = launch_reference(BODY, eta, tau_max=P.tau_max)
    assert bool(ref.found_upright)
    k = b2d.coefficients(BODY)
    period = float(ref.period)
    ts = jnp.arange(int(ref.k_cut) + 1) * period
    _, _, X, dX, L, tau = jax.vmap(lambda t: hc.reference_at(BODY, ref, t))(ts)
    # dL/dt = -c g X (3.5) along the reversed reference (central differences, O(period^2))
    fd = (L[2:] - L[:-2]) / (2 * period)
    err = np.max(np.abs(np.asarray(fd + k.c * BODY.g * X[1:-1])))
    assert err < 2e-3 * float(jnp.max(jnp.abs(k.c * BODY.g * X))), err
    # it ends at the launch state and respects the torque limit
    q_end, dq_end, *_ = hc.reference_at(BODY, ref, ts[-1])
    np.testing.assert_allclose(jnp.concatenate([q_end, dq_end]), eta, atol=1e-12)
    assert float(jnp.max(jnp.abs(tau))) <= P.tau_max + 1e-9


def test_sine_tracking_of_fig_4_2_keeps_balance_with_bounded_error():
    # L^d = rho cos(wt), X^d = A sin(wt), A = rho w/(c g): consistent with dL/dt = -c g X
    k = b2d.coefficients(BODY)
    t = jnp.linspace(0, 2, 201)
    Xd, dXd, Ld = hc.sine_reference(BODY, t)
    np.testing.assert_allclose(jnp.gradient(Ld, t)[5:-5], -k.c * BODY.g * Xd[5:-5], rtol=2e-3,
                               atol=1e-3)

    def ctrl(tt, x, c, a):
        Xd, dXd, Ld = hc.sine_reference(BODY, tt)
        g = hc.tracking_gains(BODY, x.q[3], 7.0)
        tau = hc.tracking_torque(BODY, g, x, Xd, dXd, Ld)
        return jnp.clip(tau, -P.tau_max, P.tau_max), c

    x0 = hop.stance_state(P, jnp.array([jnp.pi / 2, 0.0]))
    tr = sampled_rollout(lambda tt, x, u, a: hop.dynamics(P, x, u), ctrl, x0, (), period=1e-3,
                         n_substeps=20, n_periods=4000, save_every=10)
    assert not bool(tr.diverged)
    X = hop.com_offset(BODY, tr.ys.q)[:, 0]
    Xd, _, _ = hc.sine_reference(BODY, tr.ts)
    A = float(jnp.max(jnp.abs(Xd)))
    late = tr.ts > 1.0
    # the robot follows the nearest feasible motion: same period, error below the amplitude
    assert float(jnp.max(jnp.abs(X[late] - Xd[late]))) < A
    assert float(jnp.corrcoef(X[late], Xd[late])[0, 1]) > 0.8
    # it sways a lot (rho = pi/2 is a large momentum) but does not fall: the CoM stays high
    Y = hop.com_offset(BODY, tr.ys.q)[:, 1]
    assert float(jnp.min(Y)) > 0.6 * float(Y[0])
