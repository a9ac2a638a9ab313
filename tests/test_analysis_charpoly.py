"""Linearisation tool: affine characteristic polynomials, pole placement, `jaxbal charpoly`."""

import json
import math

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from jaxbal import analysis
from jaxbal.cli import main as cli_main
from jaxbal.control import curved_foot as cfc
from jaxbal.control import momentum
from jaxbal.robots import balancer2d as b2d
from jaxbal.robots import curved_foot as cf

PI2 = math.pi / 2
charpoly_cf = jax.jit(cfc.charpoly_terms)
charpoly_b2d = jax.jit(momentum.balancer2d_charpoly)


@pytest.fixture(scope="module")
def body():
    return b2d.load_params()


def test_faddeev_leverrier_matches_numpy():
    a = np.random.default_rng(0).normal(size=(5, 5))
    np.testing.assert_allclose(analysis.charpoly_coeffs(jnp.asarray(a)), np.poly(a), rtol=1e-12,
                               atol=1e-12)
    np.testing.assert_allclose(analysis.poly_from_roots(jnp.array([-1.0, -2.0, -3.0])),
                               [1, 6, 11, 6])


def test_controllability_rank_and_ackermann_place_the_poles():
    """A random single-input model is controllable (Kalman rank n) and Ackermann's gain gives
    A - B K the requested characteristic polynomial; a model with a mode the input cannot reach
    (a decoupled block) has a rank-deficient controllability matrix."""
    rng = np.random.default_rng(1)
    A, B = rng.normal(size=(4, 4)), rng.normal(size=(4, 1))
    C = np.asarray(analysis.controllability_matrix(A, B))
    assert C.shape == (4, 4) and np.linalg.matrix_rank(C) == 4
    np.testing.assert_allclose(C[:, 2], A @ A @ B[:, 0], rtol=1e-12)
    poles = np.array([-1.0, -2.0, -3.0 + 1.0j, -3.0 - 1.0j])
    K = np.asarray(analysis.ackermann(A, B, poles))
    np.testing.assert_allclose(analysis.charpoly_coeffs(jnp.asarray(A - B @ K)),
                               np.real(np.poly(poles)), rtol=1e-9, atol=1e-9)
    A_dec = A.copy()
    A_dec[3, :3] = 0.0
    A_dec[:3, 3] = 0.0
    B_dec = B.copy()
    B_dec[3] = 0.0
    assert np.linalg.matrix_rank(np.asarray(analysis.controllability_matrix(A_dec, B_dec))) == 3


def test_linearise_and_the_scale_free_controllability_measure():
    """The pendulum ``(x1, -sin x0 + u)`` linearises at rest to ``A = [[0, 1], [-1, 0]]``,
    ``B = (0, 1)``; its controllability measure is the smallest singular value of
    ``[B, A B]`` with unit columns (here orthonormal: 1), unchanged by rescaling a column,
    and 0 for the decoupled model above."""
    A, B = analysis.linearise(lambda x, u: jnp.stack([x[1], -jnp.sin(x[0]) + u]),
                              jnp.zeros(2), jnp.asarray(0.0))
    np.testing.assert_allclose(A, [[0.0, 1.0], [-1.0, 0.0]], atol=1e-15)
    np.testing.assert_allclose(B, [0.0, 1.0], atol=1e-15)
    assert float(analysis.controllability_sv(A, B)) == pytest.approx(1.0, abs=1e-12)
    assert float(analysis.controllability_sv(A, 1e3 * B)) == pytest.approx(1.0, abs=1e-12)
    rng = np.random.default_rng(1)
    A4, B4 = rng.normal(size=(4, 4)), rng.normal(size=(4, 1))
    c = np.asarray(analysis.controllability_matrix(A4, B4))
    c = c / np.linalg.norm(c, axis=0)
    assert float(analysis.controllability_sv(A4, B4)) == pytest.approx(
        np.linalg.svd(c, compute_uv=False)[-1], rel=1e-10)
    A4[3, :3] = A4[:3, 3] = 0.0
    B4[3] = 0.0
    assert float(analysis.controllability_sv(A4, B4)) < 1e-12


@pytest.mark.parametrize("q2d", [0.0, -PI2, -0.6])
def test_balancer2d_split_reproduces_313(body, q2d):
    """The numerical split equals the closed form (3.13)-(3.14) for any gains."""
    ac = charpoly_b2d(body, q2d)
    rng = np.random.default_rng(3)
    for _ in range(3):
        kdd, kd, kp, ks = rng.normal(size=4)
        k = b2d.coefficients(body)
        g = momentum.Gains(q1d=b2d.balanced_q1(body, q2d), q2d=q2d, kdd=kdd, kd=kd, kp=kp, ks=ks,
                           kv=k.c * body.g * kdd, kx=k.c * body.g * kd)
        got = analysis.evaluate(ac, jnp.array([g.kv, g.kx, g.kp, g.ks]))
        np.testing.assert_allclose(got, momentum.charpoly(body, q2d, g), rtol=1e-9, atol=1e-9)
    gains = analysis.place_poles(ac, -7.0 * np.ones(4))
    ref = momentum.pole_placement(body, q2d, 7.0)               # (3.30)-(3.32)
    np.testing.assert_allclose(gains, [ref.kv, ref.kx, ref.kp, ref.ks], rtol=1e-9)


def test_charpoly_is_affine_in_the_gains(body):
    # (for the cam foot the same fact is checked through the numerical Jacobians below)
    p = cf.Params(body, cf.wheel_foot(0.05))
    ac = charpoly_cf(p, -PI2)
    f = cfc.closed_loop_field(p, -PI2)
    k = jnp.array([3.0, 40.0, 20.0, -1.5])
    direct = analysis.charpoly_coeffs(jax.jit(analysis.jacobian, static_argnums=0)(f, ac.x_eq, k))
    np.testing.assert_allclose(analysis.evaluate(ac, k), direct, rtol=1e-9)


@pytest.mark.parametrize("q2d", [0.0, -PI2])
def test_wheel_charpoly_tends_to_plain_balancer(body, q2d):
    ref = charpoly_b2d(body, q2d)
    scale = float(jnp.max(jnp.abs(ref.per_gain)))
    errs = []
    for R in (1e-3, 1e-5):
        ac = charpoly_cf(cf.Params(body, cf.wheel_foot(R)), q2d)
        errs.append(max(float(jnp.max(jnp.abs(ac.per_gain - ref.per_gain))),
                        float(jnp.max(jnp.abs(ac.constant - ref.constant)))))
    assert errs[1] < 1e-4 * scale
    assert 30 < errs[0] / errs[1] < 300          # O(R) approach
    # the point foot is exactly the plain balancer
    pt = charpoly_cf(cf.Params(body, cf.PointFoot()), q2d)
    np.testing.assert_allclose(pt.per_gain, ref.per_gain, rtol=1e-10, atol=1e-9 * scale)
    # and so is the cam foot when the balance is on its sharp point (upright, §3.8.2)
    if q2d == 0.0:
        cam = charpoly_cf(cf.Params(body, cf.cam_foot()), q2d)
        np.testing.assert_allclose(cam.per_gain, ref.per_gain, rtol=1e-10, atol=1e-9 * scale)


def _fd_jacobian(f, x0, k, h=1e-6):
    """Central-difference Jacobian of the nonlinear closed loop (numpy; independent of jacfwd)."""
    x0 = np.asarray(x0)
    fj = jax.jit(f)
    cols = []
    for i in range(x0.size):
        e = np.zeros_like(x0)
        e[i] = h
        cols.append((np.asarray(fj(jnp.asarray(x0 + e), k)) - np.asarray(fj(jnp.asarray(x0 - e),
                                                                              k))) / (2 * h))
    return np.stack(cols, -1)


CASES = [("wheel", 0.0), ("wheel", -PI2), ("cam", 0.0), ("cam", -PI2), ("point", -PI2),
         ("cam-fixed", -PI2)]


def _robot(body, which):
    foot = {"wheel": cf.wheel_foot(0.05), "cam": cf.cam_foot(), "point": cf.PointFoot(),
            "cam-fixed": cf.cam_foot()}[which]
    return cf.Params(body, foot)


@pytest.mark.parametrize("which,q2d", CASES)
def test_poles_at_minus_p_and_distinct_poles_match_numerical_jacobian(body, which, q2d):
    p = _robot(body, which)
    mom = "fixed" if which.endswith("fixed") else "moving"
    ac = (charpoly_cf(p, q2d) if mom == "moving"
          else jax.jit(cfc.charpoly_terms, static_argnums=2)(p, q2d, mom))
    f = cfc.closed_loop_field(p, q2d, mom)
    # four poles at -7: compare polynomial coefficients (a repeated root is ill-conditioned)
    k7 = analysis.place_poles(ac, -7.0 * np.ones(4))
    coeffs = np.poly(_fd_jacobian(f, ac.x_eq, k7))
    target = np.poly(-7.0 * np.ones(4))
    np.testing.assert_allclose(coeffs, target, rtol=2e-6)
    # and the eigenvalues are within the eps^(1/4)-type spread of -7
    ev = np.linalg.eigvals(_fd_jacobian(f, ac.x_eq, k7))
    assert np.max(np.abs(ev + 7.0)) < 0.1
    # distinct poles: eigenvalues of the numerical Jacobian sit where they were placed
    poles = np.array([-3.0, -5.0, -7.0, -9.0])
    kd = analysis.place_poles(ac, poles)
    ev = np.sort(np.linalg.eigvals(_fd_jacobian(f, ac.x_eq, kd)).real)
    np.testing.assert_allclose(ev, np.sort(poles), atol=1e-5)
    # and of the forward-mode (jacfwd) Jacobian of the same nonlinear closed loop
    jf = np.asarray(jax.jit(jax.jacfwd(f))(ac.x_eq, kd))
    ev = np.linalg.eigvals(jf)
    assert np.max(np.abs(ev.imag)) < 1e-6
    np.testing.assert_allclose(np.sort(ev.real), np.sort(poles), atol=1e-8)
    # the gains of the Gains helper are the same
    if mom == "moving":
        g = jax.jit(cfc.pole_placement)(p, q2d, 7.0)
        np.testing.assert_allclose([g.kv, g.kx, g.kp, g.ks], k7, rtol=1e-10)
    else:  # the two L_c differ while rolling, so do their gains
        ref = analysis.place_poles(charpoly_cf(p, q2d), -7.0 * np.ones(4))
        assert abs(float(k7[0] - ref[0])) > 1.0


def test_place_poles_rejects_bad_requests(body):
    ac = charpoly_b2d(body, 0.0)
    with pytest.raises(ValueError, match="left half plane"):
        analysis.place_poles(ac, [-1.0, -2.0, 0.5, -3.0])
    with pytest.raises(ValueError, match="exactly 4"):
        analysis.place_poles(ac, [-1.0, -2.0])
    # a gain that does not affect the polynomial makes the system singular
    dead = ac._replace(per_gain=ac.per_gain.at[2].set(0.0))
    with pytest.raises(ValueError, match="uncontrollable or neutrally balanced"):
        analysis.place_poles(dead, -7.0 * np.ones(4), analysis.BALANCER_GAINS)
    with pytest.raises(ValueError, match="not an equilibrium"):
        analysis.affine_charpoly(momentum.balancer2d_field(body, 0.0),
                                 jnp.array([1.4, 0.0, 0.0, 0.0]), 4)


# ------------------------------------------------------------------ CLI

@pytest.mark.parametrize("args", [
    ["--robot", "wheelfoot", "--radius", "0.05", "--q2d", "0"],
    ["--robot", "wheelfoot", "--radius", "0.05", "--q2d=-pi/2"],
    ["--robot", "camfoot", "--q2d", "0"],
    ["--robot", "camfoot", "--q2d=-pi/2"],
    ["--robot", "balancer2d", "--q2d", "0"],
    ["--robot", "balancer2d", "--q2d", "-1.5707963267948966"],
])
def test_cli_charpoly(args, capsys, body):
    assert cli_main(["charpoly", *args, "--pole", "7"]) == 0
    out = json.loads(capsys.readouterr().out)
    assert out["powers"] == [4, 3, 2, 1, 0]
    assert set(out) == {"q1d", "powers", "constant", "kv", "kx", "kp", "ks", "pole", "gains"}
    c = np.array(out["constant"]) + sum(out["gains"][n] * np.array(out[n])
                                        for n in ("kv", "kx", "kp", "ks"))
    np.testing.assert_allclose(c, np.poly(-7.0 * np.ones(4)), rtol=1e-9)
    if args[1] == "balancer2d":
        q2d = float(args[-1])
        ref = momentum.pole_placement(body, q2d, 7.0)
        assert out["gains"]["ks"] == pytest.approx(float(ref.ks), rel=1e-9)
        assert out["q1d"] == pytest.approx(float(b2d.balanced_q1(body, q2d)))


@pytest.mark.parametrize("args,msg", [
    (["--robot", "wheelfoot", "--radius", "0", "--q2d", "0"], "--radius: must be a positive"),
    (["--robot", "wheelfoot", "--radius", "-0.05", "--q2d", "0"], "--radius: must be a positive"),
    (["--robot", "wheelfoot", "--radius", "0.15", "--q2d", "-2.5"], "falls outside the foot"),
    (["--robot", "wheelfoot", "--q2d", "0"], "needs --radius"),
    (["--robot", "camfoot", "--radius", "0.05", "--q2d", "0"], "wheelfoot only"),
    (["--robot", "balancer2d", "--q2d", "0", "--pole", "-7"], "--pole: must be a positive"),
])
def test_cli_bad_input(args, msg, capsys):
    assert cli_main(["charpoly", *args]) == 2
    assert msg in capsys.readouterr().err
