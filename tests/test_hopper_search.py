"""The launch search's pieces: the Gauss–Newton step, the search loop, the capture residual."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from jaxbal.hopsim import landing_capture_error
from jaxbal.optimise.launch import THESIS_BOX, band_residual, gauss_newton_step, search_launch
from jaxbal.robots import balancer2d as b2d
from jaxbal.robots import hopper2d as hop

P = hop.load_params()


def test_gauss_newton_step_is_the_minimum_norm_solution():
    rng = np.random.default_rng(0)
    J = rng.normal(size=(2, 4))
    r = np.array([0.01, -0.02])
    scale = np.array([0.07, 0.1, 0.3, 0.6])
    d = gauss_newton_step(r, J, scale, max_step=10.0, damping=0.0)
    # solves the linearised equations exactly ...
    np.testing.assert_allclose(J @ d, -r, atol=1e-14)
    # ... and, in the scaled variables, has no component in the null space of J
    Js = J * scale
    null = np.linalg.svd(Js)[2][2:]
    np.testing.assert_allclose(null @ (d / scale), 0.0, atol=1e-13)
    # the trust region cuts the scaled length
    d_cut = gauss_newton_step(r, J, scale, max_step=1e-3, damping=0.0)
    assert np.linalg.norm(d_cut / scale) == pytest.approx(1e-3, rel=1e-12)
    np.testing.assert_allclose(d_cut / np.linalg.norm(d_cut), d / np.linalg.norm(d), atol=1e-12)


def _fake_hops(target):
    """A linear stand-in for the hop: hop length and capture error affine in eta."""
    c = 0.5 * (THESIS_BOX[0] + THESIS_BOX[1])
    A = np.array([[0.3, -0.2, 0.05, 0.02], [0.8, 0.4, -0.1, 0.03]])
    calls = []

    def jac_fn(etas):
        etas = np.asarray(etas)
        calls.append(len(etas))
        r = (etas - c) @ A.T + np.array([target + 0.01, 0.05])
        n = len(etas)
        # "rebalanced": the measured band of recoverable landings, [-0.06, 0.04] m
        summ = {"hop_length_m": r[:, 0], "landing_capture_error_m": r[:, 1],
                "rebalanced": (r[:, 1] > -0.06) & (r[:, 1] < 0.04), "landed": np.ones(n, bool),
                "hop_possible": np.ones(n, bool)}
        return summ, np.broadcast_to(A, (n, 2, 4))

    return jac_fn, calls


def test_search_solves_a_linear_problem_in_two_hops_and_counts_them():
    jac_fn, calls = _fake_hops(0.5)
    res = search_launch(jac_fn, 0.5, tol=1e-4, seed=0, starts=1, progress=False,
                        max_step=10.0)
    assert res.success and res.hops_simulated == 2 == sum(calls)
    assert abs(res.hop_length_m - 0.5) < 1e-4


def test_capture_residual_is_zero_inside_the_band_and_the_distance_outside():
    J = np.arange(8.0).reshape(2, 4)
    r, j = band_residual(0.004, -0.01, J, (-0.03, 0.02))
    np.testing.assert_array_equal(r, [0.004, 0.0])
    np.testing.assert_array_equal(j[0], J[0]) and np.testing.assert_array_equal(j[1], 0.0)
    for xi, dist in ((0.05, 0.03), (-0.1, -0.07)):
        r, j = band_residual(0.004, xi, J, (-0.03, 0.02))
        assert r[1] == pytest.approx(dist, abs=1e-15)
        np.testing.assert_array_equal(j, J)


def _plateau_hops(A):
    """Hop length stuck 5 mm long whatever the step (its Jacobian ``A`` says otherwise)."""

    def jac_fn(etas):
        n = len(etas)
        summ = {"hop_length_m": np.full(n, 0.505), "landing_capture_error_m": np.zeros(n),
                "rebalanced": np.ones(n, bool), "landed": np.ones(n, bool),
                "hop_possible": np.ones(n, bool)}
        return summ, np.broadcast_to(A, (n, 2, 4))

    return jac_fn


def test_a_chain_stuck_on_a_plateau_is_redrawn_after_patience_steps():
    """Without the ratio test: every chain is a start and ``patience`` = 2 steps that do not
    cut the error, then a fresh draw."""
    jac_fn = _plateau_hops(np.array([[0.3, -0.2, 0.05, 0.02], [0.0, 0.0, 0.0, 0.0]]))
    res = search_launch(jac_fn, 0.5, seed=0, starts=1, max_rounds=7, progress=False,
                        min_ratio=-np.inf)
    assert not res.success and res.hops_simulated == 7
    assert [h["stage"] for h in res.history] == ["start", "newton", "newton"] * 2 + ["start"]


def test_a_step_that_does_not_deliver_the_predicted_cut_ends_the_chain():
    """With the trust-region ratio test (default 1/4): the first step on the plateau cuts the
    merit by 0 of its predicted cut, so the chain is redrawn after one step."""
    jac_fn = _plateau_hops(np.array([[0.3, -0.2, 0.05, 0.02], [0.0, 0.0, 0.0, 0.0]]))
    res = search_launch(jac_fn, 0.5, seed=0, starts=1, max_rounds=7, progress=False)
    assert not res.success and res.hops_simulated == 7
    assert [h["stage"] for h in res.history] == ["start", "newton"] * 3 + ["start"]


def test_the_ratio_test_keeps_a_chain_whose_steps_deliver_what_they_predict():
    """On the linear stand-in the ratio is exactly 1: with a trust region too small to reach
    the target in one step, one chain walks there in several cut steps, never redrawn."""
    jac_fn, calls = _fake_hops(0.5)
    res = search_launch(jac_fn, 0.5, tol=1e-4, seed=0, starts=1, progress=False,
                        max_step=0.05, max_newton=100, max_rounds=100, patience=100)
    stages = [h["stage"] for h in res.history]
    assert res.success and stages[0] == "start" and set(stages[1:]) == {"newton"}
    assert len(stages) > 3  # the cut steps really were needed
    merits = [abs(h["error_m"]) for h in res.history]
    assert all(b < a for a, b in zip(merits[:-1], merits[1:], strict=True))


def test_trust_radius_doubles_after_steps_that_deliver_and_stays_capped():
    """Trust-region update: on the linear stand-in every step delivers its predicted cut, so
    from the edge of its radius the next radius doubles (0.05, 0.1, 0.2, then capped at
    ``max_radius``) and the target is reached in fewer hops than with a fixed radius."""
    kw = dict(tol=1e-4, seed=0, starts=1, progress=False, max_step=0.05, max_newton=100,
              max_rounds=100, patience=100)
    fixed = search_launch(_fake_hops(0.5)[0], 0.5, max_radius=0.05, **kw)
    grown = search_launch(_fake_hops(0.5)[0], 0.5, max_radius=0.2, **kw)
    assert fixed.success and grown.success
    assert grown.hops_simulated < fixed.hops_simulated
    lo, hi = THESIS_BOX
    half = 0.5 * np.abs(hi - lo) * 2.0
    etas = np.array([h["eta"] for h in grown.history])
    steps = np.linalg.norm(np.diff(etas, axis=0) / half, axis=1)
    # all but the last step end on the radius: 0.05, 0.1, 0.2, 0.2, ...
    np.testing.assert_allclose(steps[:3], [0.05, 0.1, 0.2], rtol=1e-9)
    assert np.all(steps <= 0.2 * (1 + 1e-9))
    with pytest.raises(ValueError, match="max_radius"):
        search_launch(_fake_hops(0.5)[0], 0.5, max_radius=0.01, **kw)


def test_search_that_cannot_succeed_reports_the_best_hop():
    jac_fn, _ = _fake_hops(0.5)
    res = search_launch(jac_fn, 3.0, tol=1e-3, seed=0, starts=2, max_rounds=3,
                        progress=False)
    # 3 m is 2.5 m from anything this stand-in hops near: every state is "not worth refining"
    assert not res.success and res.hops_simulated == 6
    assert res.eta is not None and res.rebalanced  # the stand-in's best draw "rebalances"
    assert res.message == (f"best rebalancing hop {res.hop_length_m:.4f} m misses 3.0 m by more "
                           "than 1 mm after 6 hops")


def test_capture_error_is_the_pendulum_capture_point():
    # a point-mass pendulum of height Y over the foot moving at v: L = -c Y v, xi = X + v/omega
    c = b2d.coefficients(P.body).c
    X, Y, v = -0.12, 0.7, 0.9
    L = -c * Y * v
    xi = landing_capture_error(P, jnp.array([X, Y, 0.0, L, 0, 0, 0, 0]))
    assert float(xi) == pytest.approx(X + v / np.sqrt(P.body.g / Y), rel=1e-12)
    # and it is differentiable in the landing state
    g = jax.grad(lambda s: landing_capture_error(P, s))(jnp.array([X, Y, 0.0, L, 0, 0, 0, 0]))
    assert float(g[0]) == pytest.approx(1.0) and np.all(np.isfinite(np.asarray(g)))


def test_hop_from_the_exact_launch_state_starts_in_flight_with_the_pinned_velocity():
    from jaxbal.control import hopping as hc
    from jaxbal.hopsim import THESIS_ETA, default_settings, hop_summary, simulate_hop

    eta = jnp.asarray(THESIS_ETA)
    run = jax.jit(lambda e: simulate_hop(P, default_settings(eta_d=e), save_every=50,
                                         checkpoint=False, launch_duration=1.6,
                                         from_launch_state=True))(eta)
    s = jax.tree_util.tree_map(np.asarray, hop_summary(P, run))
    c = run.traj.c_final
    # the flight law takes over at the first tick, from the launch state itself: the CoM's
    # vertical velocity recorded there is the pinned robot's at eta (a reference value)
    assert float(c.t_switch) == 0.0 and int(c.phase) == hc.PHASE_BALANCE
    z = jnp.zeros(2)
    v_pinned = hop.com_velocity(P.body, jnp.concatenate([z, eta[:2]]), jnp.concatenate([z, eta[2:]]))
    assert float(s["com_vy_at_liftoff_m_s"]) == pytest.approx(float(v_pinned[1]), rel=1e-12)
    # an exact launch lifts off within a few controller periods (no launch tracking at all)
    assert 0.0 <= float(s["takeoff_time_s"]) < 0.01
    assert np.isfinite(float(s["landing_capture_error_m"]))


def test_short_tangent_run_and_short_reference_give_the_full_hops_jacobian_and_summary():
    """make_hop_fn's shortcuts (tangents only up to ``jac_horizon`` after the launch, then the
    same run continued without them; the reversed balancing run only as long as the launch)
    change nothing: Jacobian and summary equal those of tangents along the whole hop with the
    default 3 s reference run, computed here independently."""
    from jaxbal.hopsim import THESIS_ETA, default_settings, hop_summary, simulate_hop
    from jaxbal.optimise.launch import make_hop_fn

    period = 2e-4  # coarser than the search's 1e-4 to keep the test short; same code path
    kw = dict(h=period, period=period, launch_duration=1.6)
    eta = jnp.asarray([THESIS_ETA, (2.03, -1.44, -4.38, 7.45)])

    def full(e):
        s = default_settings(eta_d=e, hop_length=0.5, pole_balance=5.0)
        run = simulate_hop(P, s, t_after=2.0, t_balance=3.0, save_every=250, checkpoint=False,
                           **kw)
        out = hop_summary(P, run)
        return jnp.stack([out["hop_length_m"], out["landing_capture_error_m"]]), out

    J_ref, s_ref = jax.jit(jax.vmap(jax.jacfwd(full, has_aux=True)))(eta)
    batch_fn, jac_fn = make_hop_fn(P, jac_horizon=1.0, **kw)
    s_new, J_new = jac_fn(eta)
    s_fwd = batch_fn(eta)
    assert bool(jnp.all(s_ref["landed"]))  # the states do hop, so the Jacobian is finite
    np.testing.assert_allclose(J_new, J_ref, rtol=1e-9, atol=1e-9)
    for s in (s_new, s_fwd):
        for k, v in s_ref.items():
            if v.dtype == bool:
                np.testing.assert_array_equal(s[k], v, err_msg=k)
            else:
                np.testing.assert_allclose(s[k], v, rtol=1e-9, atol=1e-12, err_msg=k)
    # a horizon that ends before touch-down gives no derivative, never a wrong one
    _, J_early = make_hop_fn(P, jac_horizon=0.1, **kw)[1](eta[:1])
    assert bool(jnp.all(jnp.isnan(J_early)))
    with pytest.raises(ValueError, match="jac_horizon"):
        make_hop_fn(P, jac_horizon=5.0, **kw)
    # a launch longer than the simulated launch window is refused, not cut silently
    with pytest.raises(ValueError, match="launch_duration"):
        simulate_hop(P, default_settings(), h=period, period=period, launch_duration=3.5)


def test_launch_pole_as_fifth_variable_has_the_right_derivative():
    """``make_hop_fn(search_pole=True)``: with the pole at the default 20 the hop and the first
    four Jacobian columns are those of the four-variable function, and the fifth column (the
    launch pole) agrees with central differences of the hop length and capture error."""
    from jaxbal.hopsim import THESIS_ETA
    from jaxbal.optimise.launch import make_hop_fn

    period = 2e-4  # coarser than the search's 1e-4 to keep the test short; same code path
    kw = dict(h=period, period=period, launch_duration=1.6)
    _, j4 = make_hop_fn(P, **kw)
    b5, j5 = make_hop_fn(P, search_pole=True, **kw)
    s4, J4 = j4(jnp.asarray([THESIS_ETA]))
    s5, J5 = j5(jnp.asarray([list(THESIS_ETA) + [20.0]]))
    assert float(s5["hop_length_m"][0]) == float(s4["hop_length_m"][0])
    # the same function; a traced pole only reorders roundings, amplified along the hop
    np.testing.assert_allclose(J5[0, :, :4], J4[0], rtol=1e-10, atol=1e-15)
    eps = 1e-4
    s = b5(jnp.asarray([list(THESIS_ETA) + [20.0 + eps], list(THESIS_ETA) + [20.0 - eps]]))
    fd = [(s[k][0] - s[k][1]) / (2 * eps) for k in ("hop_length_m", "landing_capture_error_m")]
    np.testing.assert_allclose(J5[0, :, 4], fd, rtol=0.02)
    assert abs(float(J5[0, 1, 4])) > 1e-4  # the pole moves the landing (xi), not only noise
    with pytest.raises(ValueError, match="not both"):
        make_hop_fn(P, pole_track=7.0, search_pole=True, **kw)


def test_five_variable_search_keeps_the_pole_in_its_range():
    """The stand-in extended by a pole that shifts the capture error: the search solves it,
    every iterate's pole lies in ``pole_range``, and a four-component x0 is refused."""
    rng = np.random.default_rng(3)
    A = np.column_stack([rng.normal(size=(2, 4)) * [[0.3], [0.2]], [0.0, 0.004]])
    lo, hi = THESIS_BOX
    c = np.append(0.5 * (lo + hi), 12.0)

    def jac_fn(etas):
        etas = np.asarray(etas)
        r = (etas - c) @ A.T + np.array([0.5 + 0.01, 0.05])
        n = len(etas)
        summ = {"hop_length_m": r[:, 0], "landing_capture_error_m": r[:, 1],
                "rebalanced": (r[:, 1] > -0.06) & (r[:, 1] < 0.04), "landed": np.ones(n, bool),
                "hop_possible": np.ones(n, bool)}
        return summ, np.broadcast_to(A, (n, 2, 5))

    res = search_launch(jac_fn, 0.5, tol=1e-4, seed=0, starts=2, progress=False,
                        pole_range=(5.0, 25.0))
    assert res.success and res.eta.shape == (5,)
    poles = np.array([h["eta"][4] for h in res.history])
    assert np.all((poles >= 5.0) & (poles <= 25.0))
    with pytest.raises(ValueError, match="x0 has 4 components"):
        search_launch(jac_fn, 0.5, x0=0.5 * (lo + hi), progress=False, pole_range=(5.0, 25.0))
    with pytest.raises(ValueError, match="pole_range"):
        search_launch(jac_fn, 0.5, progress=False, pole_range=(25.0, 5.0))


def test_a_hop_function_missing_a_field_the_search_reads_is_refused_by_name():
    """A mapping returned by one's own hop function must hold every field the search reads."""
    jac_fn, _ = _fake_hops(0.5)

    def partial(etas):
        summ, jac = jac_fn(etas)
        return {k: v for k, v in summ.items() if k != "rebalanced"}, jac

    with pytest.raises(ValueError, match=r"missing fields \['rebalanced'\]"):
        search_launch(partial, 0.5, seed=0, starts=1, progress=False)
    with pytest.raises(TypeError, match="HopSummary or a mapping"):
        search_launch(lambda e: (list(jac_fn(e)[0].values()), jac_fn(e)[1]), 0.5, seed=0,
                      starts=1, progress=False)
