"""Hop sequences (jaxbal.multihop): chaining, the capture band, derivatives."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import jaxbal  # noqa: F401
from jaxbal import hopsim
from jaxbal import multihop as mh
from jaxbal.robots import hopper2d as hop

P = hop.load_params()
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


def test_targets_that_cannot_be_planned_are_refused_with_why():
    for x, why in ((-0.5, "behind the robot"), (0.0, "behind the robot"), ("two", "not a number"),
                   (float("nan"), "not a finite number"), (20.5, "beyond 20 m")):
        with pytest.raises(ValueError, match=why):
            mh.check_target(x)
    assert mh.check_target("2.5") == 2.5
    d = [(1, 0.43), (4, 0.74)]
    with pytest.raises(ValueError, match="within 5 cm"):
        mh.choose_hops(d, 0.2)
    with pytest.raises(ValueError, match="no launch state"):
        mh.choose_hops([], 1.0)


def test_choose_hops_takes_the_fewest_hops_then_the_smallest_error():
    """Fewest hops whose displacements come within the slack, then the smallest error among
    them, longest first; checked against a brute-force enumeration (and a target no
    combination reaches is refused)."""
    import itertools

    d = [(0, 0.3438), (1, 0.4323), (2, 0.5250), (4, 0.7386)]
    disp = dict(d)
    for x in np.linspace(0.35, 4.0, 40):
        try:
            rows = mh.choose_hops(d, float(x))
        except ValueError:        # a gap of the table (0.58-0.69 m): nothing within the slack
            assert all(abs(sum(disp[r] for r in c) - x) > 0.05 for n in range(1, 7)
                       for c in itertools.combinations_with_replacement(disp, n))
            continue
        for n in range(1, len(rows)):
            assert all(abs(sum(disp[r] for r in c) - x) > 0.05
                       for c in itertools.combinations_with_replacement(disp, n))
        err = abs(sum(disp[r] for r in rows) - x)
        assert err <= 0.05
        best = min(abs(sum(disp[r] for r in c) - x)
                   for c in itertools.combinations_with_replacement(disp, len(rows)))
        assert err == pytest.approx(best, abs=1e-12)
        assert [disp[r] for r in rows] == sorted((disp[r] for r in rows), reverse=True)


def test_held_start_states_leave_the_values_and_give_the_diagonal_blocks():
    """``couple_starts=False`` changes no value; the planner's 5-tangent Jacobian
    (:func:`jaxbal.multihop.make_batch_fn`) is then the diagonal blocks of the full one
    (10 tangents, start states held), and those are within 15 % of the coupled sequence's
    (the start state passes on about a tenth)."""
    seq = mh.sequence_settings([np.asarray(mh.LAUNCH_TABLE[4][1])] * 2, [0.7, 0.7], [20.0] * 2)

    def per_hop(z, couple):
        r = mh.simulate_hops(P, seq._replace(eta_d=z[:, :4], hop_length=z[:, 4]),
                             couple_starts=couple, t_after=mh.T_AFTER)
        ends = r.end.q[:, 0].at[-1].set(r.final.q[0])
        return jnp.stack([ends - r.start.q[:, 0], r.summary["landing_capture_error_m"]])

    z0 = jnp.concatenate([seq.eta_d, seq.hop_length[:, None]], 1)
    held = jax.jit(jax.jacfwd(lambda z: per_hop(z, False)))(z0)      # (2, 2 hops, 2 hops, 5)
    coupled = jax.jit(jax.jacfwd(lambda z: per_hop(z, True)))(z0)
    o, jac = mh.make_batch_fn(P)(jax.tree_util.tree_map(lambda a: a[None], seq))
    jac = np.asarray(jac[0])
    # the two routes are the same derivative compiled differently (a batch of one sequence
    # against one unbatched run), so they differ by rounding, amplified along two hops (1.2e-9
    # relative has been seen); a structural error would show at the coupling's 10 %
    for k in range(2):
        np.testing.assert_allclose(jac[:, k], np.asarray(held[:, k, k]), rtol=1e-8, atol=1e-12)
    np.testing.assert_array_equal(np.asarray(held[:, 0, 1]), 0.0)   # causality
    np.testing.assert_array_equal(np.asarray(held[:, 1, 0]), 0.0)   # the start held
    c = np.asarray(coupled)
    assert np.abs(c[0, 1, 0]).max() > 1e-3                           # what is neglected
    d0 = np.asarray(held[0, 1, 1]) + np.asarray(held[0, 0, 0])
    full = c[0, 1, 1] + c[0, 0, 0] + c[0, 1, 0]                      # d(x_final)/dz, both hops
    assert np.linalg.norm(d0 - full) <= 0.15 * np.linalg.norm(full)
    np.testing.assert_array_equal(np.asarray(per_hop(z0, False)), np.asarray(per_hop(z0, True)))
    assert float(o["final_x"][0]) == pytest.approx(float(per_hop(z0, True)[0].sum()), abs=1e-12)


def test_the_last_hop_is_timed_until_the_robot_is_at_rest():
    """With ``final_band`` the last hop's time ends at the entry into it: there the robot is
    inside the band, later than the entry into the looser capture band."""
    seq = mh.stack_settings([S])
    def f(band):
        return jax.jit(lambda s: mh.simulate_hops(P, s, final_band=band, t_after=mh.T_AFTER))(seq)

    a, b = f(mh.CaptureBand()), f(mh.REST_BAND)
    assert bool(a.captured[0]) and bool(b.captured[0])
    assert float(b.t_hop[0]) > float(a.t_hop[0]) + 0.2
    e, band = b.end, mh.REST_BAND
    assert abs(float(e.q[0, 2]) - np.pi / 2) <= band.angle and abs(float(e.q[0, 3])) <= band.angle
    assert np.all(np.abs(np.asarray(e.dq[0, 2:])) <= band.rate)
    assert np.all(np.abs(np.asarray(e.dq[0, :2])) <= band.foot_rate)
    np.testing.assert_array_equal(np.asarray(a.final.q), np.asarray(b.final.q))  # same motion


def test_naive_hops_are_the_fewest_equal_table_hops():
    """``naive_hops``: N = ceil(X / 0.7) equal hops, each the table row nearest X / N."""
    L = np.array([r[0] for r in mh.LAUNCH_TABLE])
    for x in np.linspace(0.3, 6.0, 58):
        n, row = mh.naive_hops(float(x))
        assert x / n <= mh.HOP_RANGE[1] + 1e-9 and (n == 1 or x / (n - 1) > mh.HOP_RANGE[1])
        assert abs(L[row] - x / n) == pytest.approx(np.min(np.abs(L - x / n)), abs=1e-12)
    assert mh.naive_hops(1.0) == (2, 2) and mh.naive_hops(2.1) == (3, 4)
    with pytest.raises(ValueError, match="shortest row"):
        mh.naive_hops(0.2)


def _fake_plan(x, err, t, met=True, at_rest=True):
    return mh.Plan(target_m=x, rows=(0.7, 0.5), hop_lengths=np.zeros(2), etas=np.zeros((2, 4)),
                   poles=np.zeros(2), final_x_m=x + err, error_m=err, rebalanced=at_rest,
                   captured=np.array([True, True]), t_hop=np.array([t / 2, t / 2]),
                   total_time_s=t, achieved_lengths=np.zeros(2), xi=np.zeros(2),
                   contact_lost_s=np.zeros(2), iterations=1, met=met, history=[],
                   message="reached" if met else "best plan ends far", launch_duration_s=1.0)


def test_compare_plans_counts_and_pairs_the_times():
    """Counts, medians and the paired time ratio (only where both sequences end at rest), its
    interval the distribution-free one of jaxbal.stats.median_interval."""
    from jaxbal import stats

    rng = np.random.default_rng(3)
    xs = np.linspace(1, 3, 12)
    t_p, t_n = rng.uniform(7, 15, 12), rng.uniform(9, 18, 12)
    plans = [_fake_plan(x, 1e-4 * (i - 5), t, met=i != 3) for i, (x, t) in
             enumerate(zip(xs, t_p, strict=True))]
    naive = [_fake_plan(x, 0.05, t, met=False, at_rest=i % 4 != 0) for i, (x, t) in
             enumerate(zip(xs, t_n, strict=True))]
    s = mh.compare_plans(plans, naive)
    both = np.array([i != 3 and i % 4 != 0 for i in range(12)])
    assert s["reached"] == 11 and s["naive_at_rest"] == 9 and s["both_at_rest"] == both.sum()
    ratio = t_p[both] / t_n[both]
    assert s["time_ratio_median"] == pytest.approx(np.median(ratio))
    assert s["time_ratio_median_interval"] == stats.median_interval(ratio)
    assert s["naive_within_1cm"] == 0 and s["naive_fell"] == [xs[0], xs[4], xs[8]]
    assert [d["target_m"] for d in s["not_reached"]] == [xs[3]]
    assert s["median_abs_error_m"] == pytest.approx(np.median(np.abs(1e-4 * (np.arange(12) - 5))))
    with pytest.raises(ValueError, match="same targets"):
        mh.compare_plans(plans, naive[::-1])


@pytest.mark.slow
def test_every_row_of_the_one_second_table_chains_three_times():
    """LAUNCH_TABLE_1S with a 1.0-s launch: every row's robot enters the band after its first
    and second hops and rebalances after the third, each hop 0.6 s shorter in its launch; the
    rows' displacements follow their commanded lengths (within 6 cm)."""
    rows = mh.chaining_rows(P, launch_duration=1.0, table=mh.LAUNCH_TABLE_1S)
    assert [r for r, _ in rows] == [0, 1, 2, 3, 4]
    for r, d in rows:
        assert abs(d - mh.LAUNCH_TABLE_1S[r][0]) < 0.06
    with pytest.raises(ValueError, match="no launch-state table"):
        mh.launch_table(1.2)


@pytest.mark.slow
def test_a_batch_of_targets_is_reached_and_beats_the_naive_plan(tmp_path):
    """``jaxbal hop-to --x-range 1 3 8``: every target at rest within 1 mm in at most 5 hops,
    hop_to_batch.json and .png written; the naive plan ends farther off wherever it ends at
    rest, and never sooner."""
    import json

    from jaxbal.cli import main

    main(["hop-to", "--x-range", "1", "3", "8", "--out", str(tmp_path), "--quiet"])
    rec = json.loads((tmp_path / "hop_to_batch.json").read_text())
    s = rec["summary"]
    assert s["reached"] == 8 and s["median_abs_error_m"] <= 1e-3
    for p, q in zip(rec["plans"], rec["naive"], strict=True):
        assert p["met"] and p["rebalanced"] and p["hops"] <= 5
        assert abs(p["final_x_m"] - p["target_x_m"]) <= 1e-3
        if q["rebalanced"] and all(h["captured"] for h in q["per_hop"][:-1]):
            assert abs(q["error_m"]) > abs(p["error_m"])
            assert q["total_time_s"] > p["total_time_s"]
    assert (tmp_path / "hop_to_batch.png").stat().st_size > 0


@pytest.mark.slow
def test_hop_to_two_metres_ends_at_rest_within_a_centimetre(tmp_path):
    """``jaxbal hop-to --x 2.0 --out DIR``: at rest (rebalanced) within 1 cm of 2 m in at most
    5 hops, every hop captured (0.35 mm in 3 hops measured), with the 1.0-s launch and every
    landing's xi steered into QUICK_XI (to within the margin that holds it at the edge)."""
    import json

    from jaxbal.cli import main

    assert main(["hop-to", "--x", "2.0", "--out", str(tmp_path), "--quiet"]) == 0
    rec = json.loads((tmp_path / "hop_to.json").read_text())
    assert rec["rebalanced"] and rec["hops"] <= 5
    assert abs(rec["final_x_m"] - 2.0) <= 0.01
    assert all(h["captured"] for h in rec["per_hop"][:-1])
    assert rec["launch_duration_s"] == 1.0
    lo, hi = mh.QUICK_XI
    assert all(lo - 0.003 <= h["landing_capture_error_m"] <= hi + 0.003 for h in rec["per_hop"])
    assert (tmp_path / "hop_to.png").stat().st_size > 0
    assert (tmp_path / "hop_to.gif").stat().st_size > 0


def test_plan_batch_falls_back_to_the_next_launch_for_targets_not_reached(monkeypatch):
    """``launch_duration="auto"`` plans every target with the first launch of PLAN_LAUNCHES and
    only the targets it did not reach with the next; the better plan of the two is kept (met
    first, then the smaller error), and a target no table can plan is refused with why."""
    calls = []

    def fake(params, xs, *, launch_duration, **kw):
        calls.append((launch_duration, list(xs)))
        out = []
        for x in xs:
            if x == 9.0:
                out.append(ValueError(f"target x = {x:g} m: no sequence"))
            elif launch_duration == 1.0:
                out.append(_fake_plan(x, 0.0 if x < 2 else 0.004, 8.0, met=x < 2))
            else:
                out.append(_fake_plan(x, 0.0005 if x < 2.7 else 0.006, 10.0, met=x < 2.7))
        return out

    monkeypatch.setattr(mh, "_plan_with", fake)
    plans = mh.plan_batch(P, [1.5, 2.5, 2.9])
    assert calls == [(1.0, [1.5, 2.5, 2.9]), (1.6, [2.5, 2.9])]
    assert [p.met for p in plans] == [True, True, False]
    assert [p.total_time_s for p in plans] == [8.0, 10.0, 8.0]   # 2.9: 4 mm beats 6 mm
    calls.clear()
    mh.plan_batch(P, [1.5], launch_duration=1.6)
    assert calls == [(1.6, [1.5])]
    with pytest.raises(ValueError, match="1 of 2 targets cannot be planned.*x = 9 m"):
        mh.plan_batch(P, [1.5, 9.0])
    with pytest.raises(ValueError, match="one launch duration"):
        mh.plan_batch(P, [1.5], table=mh.LAUNCH_TABLE)
    with pytest.raises(ValueError, match="time_band .* inside capture_band"):
        mh.plan_batch(P, [1.5], time_band=(-0.05, 0.0))
    with pytest.raises(ValueError, match="time_weight"):
        mh.plan_batch(P, [1.5], time_weight=-1.0)


def test_a_search_that_requires_the_band_only_succeeds_inside_it():
    """``search_launch(require_band=True)``'s success test: a hop within tol that rebalances
    but lands outside the band is not a success; inside it is."""
    from jaxbal.hopsim import HopSummary
    from jaxbal.optimise import launch as ol

    s = HopSummary(**dict.fromkeys(HopSummary._fields))._replace(
        rebalanced=np.array([True, True]), hop_length_m=np.array([0.5004, 0.5004]),
        landing_capture_error_m=np.array([0.012, -0.002]))
    assert ol._ok(s, 0, 0.5, 1e-3) and ol._ok(s, 1, 0.5, 1e-3)
    assert not ol._ok(s, 0, 0.5, 1e-3, mh.QUICK_XI) and ol._ok(s, 1, 0.5, 1e-3, mh.QUICK_XI)


@pytest.mark.slow
def test_landing_inside_the_quick_band_settles_sooner():
    """Each row of the 1.0-s table lands inside QUICK_XI (the search required it); the same
    launch states with a 3 % shorter commanded hop land with a larger xi and reach rest later,
    on average over the rows by more than 0.1 s (0.22 s measured; per row on four of five, the
    0.4 m row's in-band hop is 0.05 s slower; scripts/landing_time.py sweeps this)."""
    seqs = [mh.sequence_settings([np.asarray(e)], [L * f], [p])
            for L, e, p in mh.LAUNCH_TABLE_1S for f in (1.0, 0.97)]
    batch = jax.tree_util.tree_map(lambda *a: jnp.stack(a), *seqs)
    r = jax.jit(jax.vmap(lambda s: mh.simulate_hops(P, s, band=mh.REST_BAND,
                                                    t_after=mh.T_AFTER,
                                                    launch_duration=1.0)))(batch)
    xi = np.asarray(r.summary["landing_capture_error_m"][:, 0]).reshape(-1, 2)
    t = np.asarray(r.t_hop[:, 0]).reshape(-1, 2)
    assert np.all(np.asarray(r.captured)) and np.all(np.asarray(r.summary["rebalanced"]))
    assert np.all((xi[:, 0] >= mh.QUICK_XI[0]) & (xi[:, 0] <= mh.QUICK_XI[1])), xi
    assert np.all(xi[:, 1] > mh.QUICK_XI[1] + 0.005), xi
    assert np.mean(t[:, 0]) < np.mean(t[:, 1]) - 0.1, t


def test_the_planners_take_the_step_they_are_given():
    """``h``/``period`` reach every simulated hop (hop-to passes its --config's step): the naive
    plan to 1 m at h = period = 1e-4 s ends within 0.1 mm of the one at the config's
    h = 5e-5 s (the hop's step study: converged), but not at the same place."""
    a = mh.naive_plan(P, [1.0])[0]
    b = mh.naive_plan(P, [1.0], h=1e-4, period=1e-4)[0]
    assert a.rebalanced and b.rebalanced
    assert 0 < abs(a.final_x_m - b.final_x_m) < 1e-4
