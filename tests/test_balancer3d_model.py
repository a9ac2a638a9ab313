"""3D balancer model (thesis ch. 5): kinematics, dynamics, invariants and the Appendix."""

from __future__ import annotations

import json

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import jaxbal  # noqa: F401
from jaxbal.cli import main as cli_main
from jaxbal.config import ConfigError
from jaxbal.integrate import rollout
from jaxbal.optimise.gains import TABLE_5_3, table53_initial
from jaxbal.robots import balancer2d as b2d
from jaxbal.robots import balancer3d as b3

P = b3.load_params()
P0 = P._replace(g=0.0)


def _random_configs(n, seed, psi_range=(0.2, 2.8)):
    """Random y with the knee given by a random bend and swivel angle (|q4| < pi/2)."""
    rng = np.random.default_rng(seed)
    out = []
    for _ in range(n):
        psi = rng.uniform(*psi_range)
        sigma = rng.uniform(-np.pi, np.pi)
        q4, q5 = b3.knee_from_bend_swivel(psi, sigma)
        out.append([*rng.uniform(-1.0, 1.0, 3), float(q4), float(q5)])
    return jnp.array(out)


# ------------------------------------------------------------------ kinematics


def test_closed_forms_of_the_thesis():
    """(5.4), (5.9), (5.11), (5.13), (5.15), (5.19)-(5.20) against the composed rotations."""
    for y in _random_configs(5, 0):
        q1, q2, q3, q4, q5 = (float(v) for v in y)
        s, c = np.sin, np.cos
        C1 = P.lc1 * np.array([s(q1) * s(q3) + c(q1) * s(q2) * c(q3),
                               -c(q1) * s(q3) + s(q1) * s(q2) * c(q3), c(q2) * c(q3)])
        R06 = np.array([
            [c(q5), s(q4) * s(q5), c(q4) * s(q5)],
            [s(q4) * s(q5), c(q4) ** 2 - s(q4) ** 2 * c(q5), -s(q4) * c(q4) * (1 + c(q5))],
            [-c(q4) * s(q5), s(q4) * c(q4) * (1 + c(q5)), -s(q4) ** 2 + c(q4) ** 2 * c(q5)]])
        c1, _ = b3.com_positions(P, b3.expand(y))
        np.testing.assert_allclose(c1, C1, atol=1e-14)
        np.testing.assert_allclose(b3.knee_rotation(q4, q5), R06, atol=1e-14)
        psi = float(b3.bend_angle(y))
        assert np.isclose(np.cos(psi), -s(q4) ** 2 + c(q4) ** 2 * c(q5))
        assert np.isclose(np.sin(psi), np.sqrt(s(q4) ** 2 * c(q4) ** 2 * (1 + c(q5)) ** 2
                                               + c(q4) ** 2 * s(q5) ** 2))
        sig = float(b3.swivel_angle(y))
        assert np.isclose(np.cos(sig) * np.sin(psi), c(q4) * s(q5))
        assert np.isclose(np.sin(sig) * np.sin(psi), -s(q4) * c(q4) * (1 + c(q5)))
        # (q4, q5) back from (psi, sigma)
        np.testing.assert_allclose(b3.knee_from_bend_swivel(psi, sig), (q4, q5), atol=1e-12)


def test_double_cardan_is_a_rotation_about_the_bend_axis():
    """0R6 = Rot(B, psi): no twist about the lower body's axis (the basis of the decoupling)."""
    for y in _random_configs(5, 1):
        R = np.asarray(b3.knee_rotation(y[3], y[4]))
        B, _ = b3.bend_swivel_axes(y, local=True)
        psi = float(b3.bend_angle(y))
        K = np.array([[0, -B[2], B[1]], [B[2], 0, -B[0]], [-B[1], B[0], 0]])
        rod = np.eye(3) + np.sin(psi) * K + (1 - np.cos(psi)) * K @ K
        np.testing.assert_allclose(R, rod, atol=1e-12)
        assert abs(float(B[2])) < 1e-15  # (5.14): B lies in the x0y0 plane


def _knee_shaft_speeds(y, universal: bool):
    """Lower body spinning about its own axis at unit rate, knee rates chosen so that the upper
    body spins about its own axis (the robot-plane geometry fixed): returns |w_in|, |w_out| and
    the residual of that condition."""
    k = b3.kinematics(P, y)
    J4, J5, J6 = b3.joint_axes(y)
    R3 = k.R3
    if universal:  # q6 locked at 0: knee = Rx(q4) Ry(q5)
        Jk = jnp.stack([J4, J5], 1)
        u = R3 @ b3.rot_x(y[3]) @ b3.rot_y(y[4]) @ jnp.array([0.0, 0.0, 1.0])
    else:
        Jk = jnp.stack([J4 + J6, J5], 1)
        u = k.R6[:, 2]
    l = R3[:, 2]
    a = jnp.linalg.solve(k.Jw1[:, :3], l)  # w1 = l
    w1 = k.Jw1[:, :3] @ a
    cross = jax.vmap(lambda v: jnp.cross(v, u), in_axes=1, out_axes=1)
    A = cross(Jk)
    b, *_ = jnp.linalg.lstsq(A, -jnp.cross(w1, u))
    w2 = w1 + Jk @ b
    return float(jnp.linalg.norm(w1)), float(jnp.linalg.norm(w2)), float(
        jnp.linalg.norm(jnp.cross(w2, u)))


def test_constant_velocity_property_of_the_knee():
    """Double Cardan: the two shafts turn at the same speed at any bend (5.5); a plain universal
    joint does not (its output speed fluctuates with the shaft angle)."""
    worst_dc, worst_u = 0.0, 0.0
    for y in _random_configs(20, 2):
        w_in, w_out, res = _knee_shaft_speeds(y, universal=False)
        assert res < 1e-12
        worst_dc = max(worst_dc, abs(w_out - w_in))
        w_in_u, w_out_u, res_u = _knee_shaft_speeds(y, universal=True)
        assert res_u < 1e-12
        worst_u = max(worst_u, abs(w_out_u - w_in_u))
    assert worst_dc < 1e-12
    assert worst_u > 1e-2


def test_table_5_3_from_its_q_columns_and_back():
    """The (psi, gamma, X_err) of Table 5.3 from its q columns, and q from them (inverse)."""
    for row, y in zip(TABLE_5_3, table53_initial(), strict=True):
        pl = b3.plane(P, y)
        assert abs(np.degrees(float(pl.psi)) - row["psi_deg"]) < 0.02
        assert abs(np.degrees(float(pl.gamma)) - row["gamma_deg"]) < 0.02
        assert abs(float(pl.x_err) - row["x_err"]) < 2e-4
        y_back = b3.q_from_plane(P, np.radians(row["psi_deg"]), np.radians(row["gamma_deg"]),
                                 row["x_err"], pl.theta)
        np.testing.assert_allclose(y_back, y, atol=2e-4)


@pytest.mark.parametrize("i", [0, 1, 2])
def test_cli_inspect_reproduces_table_5_3(i, capsys):
    row = TABLE_5_3[i]
    q = ",".join(str(v) for v in (0.0,) + row["q"])
    assert cli_main(["inspect", "balancer3d", "--q", q]) == 0
    out = json.loads(capsys.readouterr().out)
    assert set(out) == {"psi", "gamma", "theta", "phi", "x_err", "com"}
    assert abs(np.degrees(out["psi"]) - row["psi_deg"]) < 0.02
    assert abs(np.degrees(out["gamma"]) - row["gamma_deg"]) < 0.02
    assert abs(out["x_err"] - row["x_err"]) < 2e-4
    # (5.42) from phi and psi
    c4, c5, c = P.m1 * P.lc1 + P.m2 * P.l1, P.m2 * P.lc2, P.m1 + P.m2
    assert np.isclose(out["x_err"], (c4 * np.cos(out["phi"]) + c5 * np.cos(out["phi"] + out["psi"])) / c)


def test_cli_inspect_bad_input(capsys):
    assert cli_main(["inspect", "balancer3d", "--q", "1,2,3"]) == 2
    assert "needs 5 comma-separated numbers" in capsys.readouterr().err
    assert cli_main(["inspect", "balancer3d", "--q", "0,0,0,x,0"]) == 2
    assert cli_main(["inspect", "hopper", "--q", "0,0,0,0,0"]) == 2
    assert "unknown robot 'hopper'" in capsys.readouterr().err


def test_config_errors_name_the_field(tmp_path):
    src = open(jaxbal.config.config_path("balancer3d")).read()
    bad = tmp_path / "bad.toml"
    bad.write_text(src.replace("I2z = 0.002", "I2z = -0.002"))
    with pytest.raises(ConfigError, match=r"bad.toml \[robot\]: field 'I2z' must be non-negative"):
        b3.load_params(bad)
    bad.write_text(src.replace("m1 = 0.49", "m1 = 0.49\nmass = 3"))
    with pytest.raises(ConfigError, match="unknown field 'mass'"):
        b3.load_params(bad)


# ------------------------------------------------------------------ dynamics


def test_two_derivations_of_M_and_N_agree():
    """Lagrangian by autodiff (six coordinates, then G^T . G) vs Newton-Euler projection."""
    rng = np.random.default_rng(3)
    for _ in range(5):
        y, dy = jnp.array(rng.normal(size=5)), jnp.array(rng.normal(size=5) * 2)
        M6 = b3.mass_matrix6(P, b3.expand(y))
        np.testing.assert_allclose(b3.G.T @ M6 @ b3.G, b3.mass_matrix(P, y), atol=1e-14)
        np.testing.assert_allclose(b3.G.T @ b3.bias6(P, b3.expand(y), b3.G @ dy),
                                   b3.bias(P, y, dy), atol=1e-13)
        assert np.all(np.linalg.eigvalsh(np.asarray(b3.mass_matrix(P, y))) > 0)
        # M is the Hessian of T in dy
        H = jax.hessian(lambda v, y=y: b3.kinetic_energy(P, y, v))(dy)
        np.testing.assert_allclose(H, b3.mass_matrix(P, y), atol=1e-14)


def _random_states(n, seed, psi_max=2.8):
    """Random (y, dy, tau) away from the gimbal lock of the passive joint (|cos q2| > 0.1), the
    knee from a random bend angle in (0.05, psi_max) and swivel angle."""
    rng = np.random.default_rng(seed)
    q = rng.uniform(-np.pi, np.pi, size=(4 * n, 3))
    q = q[np.abs(np.cos(q[:, 1])) > 0.1][:n]
    psi, sig = rng.uniform(0.05, psi_max, n), rng.uniform(-np.pi, np.pi, n)
    q4, q5 = b3.knee_from_bend_swivel(jnp.asarray(psi), jnp.asarray(sig))
    y = jnp.concatenate([jnp.asarray(q), jnp.stack([q4, q5], 1)], 1)
    return y, jnp.asarray(rng.normal(size=(n, 5)) * 2.0), jnp.asarray(rng.normal(size=(n, 2)))


def test_closed_form_dynamics_matches_the_matrix_form():
    """dynamics (closed forms in the lower body's frame, unrolled L D L^T) = the assembled
    G^T M G and G^T N with a general solve, on a batch of random states, to rounding."""
    y, dy, tau = _random_states(200, 11)
    f = jax.jit(jax.vmap(lambda a, b, c: b3.dynamics(P, b3.State(a, b), c).dq))
    g = jax.jit(jax.vmap(lambda a, b, c: b3.dynamics_matrix_form(P, b3.State(a, b), c).dq))
    a, b = np.asarray(f(y, dy, tau)), np.asarray(g(y, dy, tau))
    rel = np.linalg.norm(a - b, axis=1) / np.linalg.norm(b, axis=1)
    assert rel.max() < 1e-12
    # anywhere (knee folded to ~180 deg included, where G^T M G becomes singular) the two
    # differ by rounding amplified by the condition number
    rng = np.random.default_rng(14)
    y2 = jnp.asarray(rng.uniform(-np.pi, np.pi, size=(200, 5)))
    a2, b2 = np.asarray(f(y2, dy, tau)), np.asarray(g(y2, dy, tau))
    cond = np.linalg.cond(np.asarray(jax.vmap(lambda q: b3.mass_matrix(P, q))(y2)))
    rel2 = np.linalg.norm(a2 - b2, axis=1) / np.linalg.norm(b2, axis=1)
    assert np.all(rel2 < 1e-14 * cond)
    # q1 does not enter (yaw invariance), and the passthrough is dy
    st = b3.State(y[0].at[0].add(1.3), dy[0])
    np.testing.assert_allclose(b3.dynamics(P, st, tau[0]).dq, a[0], rtol=1e-12, atol=1e-12)
    np.testing.assert_array_equal(b3.dynamics(P, st, tau[0]).q, dy[0])
    # the parameters may be traced (arrays), e.g. under jax.grad with respect to them
    P_arr = b3.Params(*(jnp.asarray(v) for v in P))
    np.testing.assert_allclose(b3.dynamics(P_arr, b3.State(y[1], dy[1]), tau[1]).dq, a[1],
                               rtol=1e-12, atol=1e-12)
    # forward-mode derivatives agree too
    jf = jax.jacfwd(lambda a: b3.dynamics(P, b3.State(a, dy[2]), tau[2]).dq)(y[2])
    jg = jax.jacfwd(lambda a: b3.dynamics_matrix_form(P, b3.State(a, dy[2]), tau[2]).dq)(y[2])
    np.testing.assert_allclose(jf, jg, rtol=1e-10, atol=1e-10 * float(jnp.abs(jg).max()))


def test_closed_form_dynamics_has_no_library_calls():
    """No LAPACK (or other) custom call in the compiled dynamics, alone or batched."""
    y, dy, tau = _random_states(4, 12)
    one = jax.jit(lambda a, b, c: b3.dynamics(P, b3.State(a, b), c))
    batch = jax.jit(jax.vmap(lambda a, b, c: b3.dynamics(P, b3.State(a, b), c)))
    for fn, args in ((one, (y[0], dy[0], tau[0])), (batch, (y, dy, tau))):
        assert "custom-call" not in fn.lower(*args).compile().as_text()
    # the reference does call LAPACK (so the check can see one)
    ref = jax.jit(lambda a, b, c: b3.dynamics_matrix_form(P, b3.State(a, b), c))
    assert "custom-call" in ref.lower(y[0], dy[0], tau[0]).compile().as_text()


def test_closed_form_plane_and_momentum_match_the_fixed_frame_functions():
    """bend_swivel_frame (lower-body frame, one sin call) = plane_reference, angular_momentum,
    angular_momentum_rates and joint_axes; also inside and at the edge of the guarded band."""
    y, dy, _ = _random_states(40, 13)
    near = jnp.array([[0.1, 0.02, -0.03, s4, 0.5 * s4] for s4 in (0.0, 1e-9, 4e-7, 2e-6, 1e-3)])
    for yy, vv in zip(jnp.concatenate([y, near]), jnp.concatenate([dy, dy[:5]]), strict=True):
        fr = b3.bend_swivel_frame(P, yy, vv)
        ref = b3.plane_reference(P, yy)
        for name, a, b in zip(b3.Plane._fields, fr.plane, ref, strict=True):
            np.testing.assert_allclose(a, b, rtol=1e-12, atol=1e-12, err_msg=name)
        np.testing.assert_allclose(b3.plane(P, yy).psi, ref.psi, rtol=1e-12, atol=1e-14)
        R3 = b3.body_frames(b3.expand(yy))[0]
        L = b3.angular_momentum(P, yy, vv)
        dL, ddL = b3.angular_momentum_rates(P, yy, vv)
        for a, b in ((fr.L, L), (fr.dL, dL), (fr.ddL, ddL)):
            np.testing.assert_allclose(R3 @ jnp.stack(a), b, rtol=1e-12,
                                       atol=1e-12 * (1.0 + float(jnp.abs(b).max())))
        J4, J5, J6 = b3.joint_axes(yy)
        np.testing.assert_allclose(R3 @ jnp.stack(fr.J46), J4 + J6, atol=1e-14)
        np.testing.assert_allclose(R3 @ jnp.stack(fr.J5), J5, atol=1e-14)
        B, S = b3.bend_swivel_axes(yy, local=True)
        np.testing.assert_allclose(jnp.stack([fr.B[0], fr.B[1], 0.0 * fr.B[0]]), B, atol=1e-12)
        np.testing.assert_allclose(jnp.stack(fr.S), S, atol=1e-12)


def test_planar_motion_is_the_2d_balancer():
    """With q1 = q3 = q4 = 0 the robot moves in the xz plane: the (q2, q5) block of M and of the
    velocity terms of N are those of the 2D balancer (3.1)-(3.2) with its Table 3.1 model."""
    p2 = b2d.load_params("balancer2d", "simulator")
    for q2, q5, d2, d5 in [(0.3, -0.7, 1.1, -0.4), (-1.0, 1.2, -0.3, 2.0)]:
        y = jnp.array([0.0, q2, 0.0, 0.0, q5])
        dy = jnp.array([0.0, d2, 0.0, 0.0, d5])
        M = np.asarray(b3.mass_matrix(P, y))[np.ix_([1, 4], [1, 4])]
        np.testing.assert_allclose(M, b2d.mass_matrix(p2, jnp.array([0.0, q5])), atol=1e-14)
        N = np.asarray(b3.bias(P0, y, dy))
        h = b2d.bias_forces(p2._replace(g=0.0), jnp.array([0.0, q5]), jnp.array([d2, d5]))
        np.testing.assert_allclose(N[[1, 4]], h, atol=1e-13)
        np.testing.assert_allclose(N[[0, 2, 3]], 0.0, atol=1e-13)


def _bs_jacobian(y, universal=False):
    """d y / d q_BS with q_BS = (q1, q2, q3, psi, sigma) (Appendix (5.45))."""
    if universal:
        def bs_of_knee(k):
            u = b3.rot_x(k[0]) @ b3.rot_y(k[1]) @ jnp.array([0.0, 0.0, 1.0])
            return jnp.stack([jnp.arccos(u[2]), jnp.arctan2(u[1], u[0])])
        Jk = jnp.linalg.inv(jax.jacfwd(bs_of_knee)(y[3:]))
    else:
        psi, sig = b3.bend_angle(y), b3.swivel_angle(y)
        Jk = jax.jacfwd(lambda a: jnp.stack(b3.knee_from_bend_swivel(a[0], a[1])))(
            jnp.stack([psi, sig]))
    J = jnp.eye(5).at[3:, 3:].set(Jk)
    return J


def test_appendix_decoupling_double_cardan_not_universal():
    """M_BS^-1(4,5) = 0 at random configurations (Appendix (5.44)); not for a universal joint."""
    worst, univ = 0.0, []
    for y in _random_configs(10, 4):
        J = _bs_jacobian(y)
        Minv = np.linalg.inv(np.asarray(J.T @ b3.mass_matrix(P0, y) @ J))
        worst = max(worst, abs(Minv[3, 4]) / np.sqrt(Minv[3, 3] * Minv[4, 4]))
        # plain universal joint: q6 locked at 0 (coordinates q1..q5 of the six-coordinate model)
        q6 = jnp.concatenate([y, jnp.zeros(1)])
        Mu = b3.mass_matrix6(P0, q6)[:5, :5]
        Ju = _bs_jacobian(y, universal=True)
        Mui = np.linalg.inv(np.asarray(Ju.T @ Mu @ Ju))
        univ.append(abs(Mui[3, 4]) / np.sqrt(Mui[3, 3] * Mui[4, 4]))
    assert worst < 1e-12
    assert np.median(univ) > 1e-3


def test_bend_torque_at_rest_without_gravity_gives_no_swivel_acceleration():
    """Physical form of (5.44): knee torques (5.39) for a pure couple about B~ accelerate psi
    only; a couple about S~ accelerates sigma only."""
    from jaxbal.control.bend_swivel import knee_torques

    for y in _random_configs(5, 5):
        B, S = b3.bend_swivel_axes(y)
        J = _bs_jacobian(y)
        for tb, ts in [(1.0, 0.0), (0.0, 1.0)]:
            tau = jnp.stack(knee_torques(y, tb, ts, B, S))
            acc = b3.dynamics(P0, b3.State(y, jnp.zeros(5)), tau).dq
            dd = np.linalg.solve(np.asarray(J), np.asarray(acc))  # (q1'', q2'', q3'', psi'', sigma'')
            if tb:
                assert abs(dd[4]) < 1e-10 * abs(dd[3]) and abs(dd[3]) > 1e-3
            else:
                assert abs(dd[3]) < 1e-10 * abs(dd[4]) and abs(dd[4]) > 1e-3


def test_torque_composition_reproduces_tau_b_and_tau_s():
    """(5.36)-(5.39): the knee forces do work tau_b on a unit-rate rotation about B~ and tau_s on
    one about S~ (both motions exist for the double Cardan knee)."""
    from jaxbal.control.bend_swivel import knee_torques

    rng = np.random.default_rng(6)
    for y in _random_configs(8, 6):
        tb, ts = rng.normal(size=2)
        B, S = b3.bend_swivel_axes(y)
        Q = jnp.stack(knee_torques(y, tb, ts, B, S))
        Jrel = b3.relative_omega_jacobian(y)
        for axis, expect in [(B, tb), (S, ts)]:
            rate, *_ = jnp.linalg.lstsq(Jrel, axis)
            assert float(jnp.linalg.norm(Jrel @ rate - axis)) < 1e-12  # the motion exists
            assert np.isclose(float(Q @ rate), expect, atol=1e-12)


def _passive(dt, n):
    """An unactuated rollout from a moving, bent, tilted balanced state (1 s)."""
    y0 = b3.q_from_plane(P, 0.8, 0.2, 0.0, 0.4)
    dy0 = jnp.array([0.3, -0.2, 0.1, 0.5, -0.6])

    def f(t, s, args):
        return b3.dynamics(P, s, jnp.zeros(2))

    tr = jax.jit(lambda s: rollout(f, s, dt=dt, n_steps=n, save_every=n // 200))(
        b3.State(y0, dy0))
    assert not bool(tr.diverged)
    return tr


@pytest.fixture(scope="module")
def passive_run():
    return _passive(1e-3, 1000)


def test_energy_conserved_unactuated(passive_run):
    """T + V is constant up to the RK4 error, which falls as dt^4 (so it is not a model error)."""
    def drift(tr):
        E = jax.vmap(lambda q, dq: b3.energy(P, b3.State(q, dq)))(tr.ys.q, tr.ys.dq)
        return float(jnp.max(jnp.abs(E - E[0]))) / float(jnp.abs(E[0]))

    d1 = drift(passive_run)
    d2 = drift(_passive(5e-4, 2000))
    assert d1 < 2e-5
    assert d1 / d2 > 10.0  # ~16 for a fourth-order method
    # a genuinely dynamic run: the robot falls, energy moves between T and V
    T = jax.vmap(lambda q, dq: b3.kinetic_energy(P, q, dq))(passive_run.ys.q, passive_run.ys.dq)
    assert float(T.max() - T.min()) > 1.0


def test_Ldot_is_the_gravity_moment_and_Lz_is_conserved(passive_run):
    """(5.28) along the simulation (central differences of L) and exactly (forward mode)."""
    ts, q, dq = passive_run.ts, passive_run.ys.q, passive_run.ys.dq
    L = jax.vmap(lambda a, b: b3.angular_momentum(P, a, b))(q, dq)
    dL = jax.vmap(lambda a, b: b3.angular_momentum_rates(P, a, b)[0])(q, dq)
    h = float(ts[1] - ts[0])
    fd = (L[2:] - L[:-2]) / (2 * h)
    err = float(jnp.max(jnp.abs(fd - dL[1:-1])))
    assert err < 1e-3 * float(jnp.max(jnp.abs(dL)))
    # L_z is conserved (up to the integrator's error; exactly in (5.28), checked below)
    assert abs(float(L[0, 2])) > 1e-2  # a non-trivial L_z
    assert float(jnp.max(jnp.abs(L[:, 2] - L[0, 2]))) < 1e-4 * abs(float(L[0, 2]))
    # exact time derivative at random states under random knee torques (internal forces)
    rng = np.random.default_rng(7)
    for _ in range(3):
        y, v = jnp.array(rng.normal(size=5)), jnp.array(rng.normal(size=5))
        tau = jnp.array(rng.normal(size=2))
        acc = b3.dynamics(P, b3.State(y, v), tau).dq
        _, Ldot = jax.jvp(lambda a, b: b3.angular_momentum(P, a, b), (y, v), (v, acc))
        np.testing.assert_allclose(Ldot, b3.angular_momentum_rates(P, y, v)[0], atol=1e-12)
