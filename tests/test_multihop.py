"""Hop sequences (jaxbal.multihop): chaining, the capture band, derivatives."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import jaxbal  # noqa: F401
from jaxbal import hopsim
from jaxbal import multihop as mh
from jaxbal.robots import hopper2d as hop

P, _ = hop.load_params()
S = hopsim.default_settings()
KEYS = ("hop_length_m", "final_foot_x_m", "landing_time_s", "landing_capture_error_m",
        "flight_duration_s", "total_slip_m", "max_abs_torque_nm")


@pytest.fixture(scope="module")
def three_hops():
    seq = mh.stack_settings([S, S, S])
    return jax.jit(lambda s: mh.simulate_hops(P, s))(seq)


def test_one_hop_sequence_is_simulate_hop():
    """A one-hop sequence is :func:`jaxbal.hopsim.simulate_hop` with the same step, horizon
    and start: the same summary (the band's latch only watches the run)."""
    r = jax.jit(lambda s: mh.simulate_hops(P, s))(mh.stack_settings([S]))
    run = jax.jit(lambda s: hopsim.simulate_hop(P, s, t_after=3.0, max_launch=1.6,
                                                save_every=100, checkpoint=False))(S)
    ref = hopsim.hop_summary(P, run)
    for k in KEYS:
        np.testing.assert_allclose(float(r.summary[k][0]), float(ref[k]), rtol=0, atol=1e-12,
                                   err_msg=k)
    assert bool(r.summary["rebalanced"][0]) == bool(ref["rebalanced"]) is True
    np.testing.assert_allclose(np.asarray(r.final.q), np.asarray(run.traj.ys.q[-1]), atol=1e-12)


def test_a_start_shifted_along_the_ground_gives_the_same_hop_shifted():
    x0 = hop.stance_state(P, jnp.array([jnp.pi / 2, 0.0]))
    f = jax.jit(lambda s, st: mh.simulate_hops(P, s, start=st))
    a = f(mh.stack_settings([S]), x0)
    b = f(mh.stack_settings([S]), x0._replace(q=x0.q.at[0].add(0.5)))
    np.testing.assert_allclose(float(b.summary["hop_length_m"][0]),
                               float(a.summary["hop_length_m"][0]), atol=1e-12)
    np.testing.assert_allclose(float(b.final.q[0]), float(a.final.q[0]) + 0.5, atol=1e-12)


def test_every_later_launch_starts_inside_the_capture_band(three_hops):
    """Each launch after the first starts from a state inside the band (angles, rates, foot
    rates), at least ``settle`` after the landing; the hops are then the same hop to 1 mm
    (0.3 mm measured, scripts/capture_band.py), the foot ends where the hops' displacements add
    up to, and the total time is the sum of the hops' times."""
    r, band = three_hops, mh.CaptureBand()
    assert np.all(np.asarray(r.launched)) and np.all(np.asarray(r.captured))
    q, dq = np.asarray(r.start.q), np.asarray(r.start.dq)
    for k in (1, 2):
        assert abs(q[k, 2] - np.pi / 2) <= band.angle and abs(q[k, 3]) <= band.angle
        assert np.all(np.abs(dq[k, 2:]) <= band.rate) and np.all(np.abs(dq[k, :2]) <= band.foot_rate)
    t_hop = np.asarray(r.t_hop)
    t_land = np.asarray(r.summary["landing_time_s"])
    assert np.all(t_hop >= t_land + band.settle)
    L = np.asarray(r.summary["hop_length_m"])
    assert np.max(np.abs(L - L[0])) < 1e-3
    # each start is the previous hop's band-entry state; the last hop ends at the final state
    np.testing.assert_allclose(float(r.final.q[0]), float(r.summary["final_foot_x_m"][2]),
                               atol=1e-12)
    assert float(r.total_time_s) == pytest.approx(float(np.sum(t_hop)), rel=1e-12)
    assert bool(r.summary["rebalanced"][2])


def test_a_band_never_entered_launches_nothing_after_it():
    """If the robot never enters the band within a hop's horizon, no later hop is launched:
    the later starts are the failed hop's own start, and the final state is the failed hop's."""
    tiny = mh.CaptureBand(angle=1e-9, rate=1e-9, foot_rate=1e-9, settle=0.5)
    r = jax.jit(lambda s: mh.simulate_hops(P, s, band=tiny))(mh.stack_settings([S, S, S]))
    assert np.asarray(r.launched).tolist() == [True, False, False]
    assert not np.any(np.asarray(r.captured))
    np.testing.assert_array_equal(np.asarray(r.start.q[1]), np.asarray(r.start.q[0]))
    one = jax.jit(lambda s: mh.simulate_hops(P, s, band=tiny))(mh.stack_settings([S]))
    np.testing.assert_allclose(np.asarray(r.final.q), np.asarray(one.final.q), atol=1e-12)
    assert float(r.total_time_s) == pytest.approx(float(r.t_hop[0]))


def test_final_position_derivative_matches_central_differences():
    """d(final foot x)/d(eta_k) for both hops of a two-hop sequence, forward mode through the
    whole sequence, against central differences with a step of 1e-7 (3.7e-6 relative measured).
    The touch-down and the band entry are taken at controller ticks, so the final position is
    piecewise smooth: a difference step large enough to move one of them by a tick (1e-6 moves
    one entry by 25 %) includes the jump, which the derivative (ticks held fixed) does not."""
    seq = mh.stack_settings([S, S])

    def fx(etas):
        return mh.simulate_hops(P, seq._replace(eta_d=etas)).final.q[0]

    e0 = np.asarray(seq.eta_d)
    jac = np.asarray(jax.jit(jax.jacfwd(fx))(jnp.asarray(e0)))
    f = jax.jit(fx)
    d = 1e-7
    fd = np.zeros_like(e0)
    for k in range(2):
        for i in range(4):
            e = e0.copy()
            e[k, i] += d
            up = float(f(jnp.asarray(e)))
            e[k, i] -= 2 * d
            fd[k, i] = (up - float(f(jnp.asarray(e)))) / (2 * d)
    np.testing.assert_allclose(jac, fd, rtol=1e-4, atol=1e-6)
    assert np.all(np.abs(jac) > 0.05)        # every launch state moves the final position


def test_bad_input_is_refused():
    with pytest.raises(ValueError, match="leading axis"):
        mh.simulate_hops(P, S)
    with pytest.raises(ValueError, match="capture band rate"):
        mh.simulate_hops(P, mh.stack_settings([S]), band=mh.CaptureBand(rate=-1.0))
    with pytest.raises(ValueError, match="HopperState"):
        hopsim.simulate_hop(P, S, start=np.zeros(4))
    with pytest.raises(ValueError, match="not both"):
        hopsim.simulate_hop(P, S, start=hop.stance_state(P, jnp.array([1.5, 0.0])),
                            from_launch_state=True)
    with pytest.raises(ValueError, match="outside the tabulated range"):
        mh.warm_start(0.8)


def test_warm_start_reproduces_the_table_rows():
    for L, eta, pole in mh.LAUNCH_TABLE:
        e, p = mh.warm_start(L)
        np.testing.assert_array_equal(e, np.asarray(eta))
        assert p == pole
    e, _ = mh.warm_start(0.45)
    np.testing.assert_allclose(e, 0.5 * (np.asarray(mh.LAUNCH_TABLE[1][1])
                                         + np.asarray(mh.LAUNCH_TABLE[2][1])), rtol=1e-12)
