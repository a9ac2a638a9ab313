"""The whole hop: landing near the target and rebalancing, exact gradients, clear failures."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from jaxbal.hopsim import default_settings, hop_summary, simulate_hop
from jaxbal.robots import hopper2d as hop

P = hop.load_params()
SIM = hop.simulation_settings()
# a launch state found by the 0.5 m launch search (benchmarks/launch_search.py, seed 24, inside
# the thesis's range; an input, not a tolerance)
ETA = jnp.array([2.01503881, -1.4686716, -4.36683942, 7.4897698])


def _summary(eta, h=1e-4):
    s = default_settings(eta_d=eta, hop_length=0.5, pole_balance=5.0)
    return hop_summary(P, simulate_hop(P, s, h=h, save_every=50, checkpoint=False,
                                       launch_duration=1.6))


_summary_jit = jax.jit(_summary)


@pytest.fixture(scope="module")
def good():
    return jax.tree_util.tree_map(np.asarray, _summary_jit(ETA))


def test_hop_lands_near_target_and_rebalances(good):
    assert bool(good["landed"]) and bool(good["rebalanced"]) and not bool(good["diverged"])
    assert bool(good["hop_possible"]) and float(good["com_vy_at_liftoff_m_s"]) > 0.5
    assert abs(float(good["hop_length_m"]) - 0.5) < 2e-3
    assert 0.15 < float(good["flight_duration_s"]) < 0.4
    assert float(good["max_abs_torque_nm"]) <= P.tau_max + 1e-9
    qf = good["final_q"]
    assert abs(qf[2] - np.pi / 2) < np.deg2rad(1) and abs(qf[3]) < np.deg2rad(1)
    # slip is small compared with the hop (the thesis: a little slipping at launch and landing)
    assert abs(float(good["total_slip_m"])) < 0.05


def test_recorded_launch_state_is_the_one_with_the_recorded_tep(good):
    """The launch's closest approach: ``tep_min`` is the TEP (section 4.2.2) of the recorded
    ``eta_actual`` against ``eta_d`` (the controller writes the TEP's four terms out); this
    launch tracks its target to a TEP of 0.16 (below 0.2)."""
    from jaxbal.control.hopping import tep

    assert float(good["tep_min"]) == pytest.approx(float(tep(good["eta_actual"], ETA)),
                                                   rel=1e-14)
    assert 0.0 <= float(good["tep_min"]) < 0.2


def test_thesis_launch_state_hops_half_a_metre_and_rebalances():
    """The thesis's hop (§4.2, eta^d = (2.04, -1.45, -4.4, 7.5), L_H = 0.5 m) lands near 0.5 m and
    rebalances with the default launch tracking (pole 20); with the softer pole 7 the launch ends
    further from eta^d (larger TEP, §4.2.2) and the robot lands with its capture point further
    behind the foot."""
    from jaxbal.hopsim import THESIS_ETA

    f = jax.jit(lambda e, p: hop_summary(P, simulate_hop(
        P, default_settings(eta_d=e, hop_length=0.5, pole_balance=5.0, pole_track=p), h=1e-4,
        save_every=50, checkpoint=False, launch_duration=1.6)))
    s = jax.tree_util.tree_map(np.asarray, f(jnp.asarray(THESIS_ETA), 20.0))
    assert bool(s["rebalanced"]) and not bool(s["diverged"])
    assert abs(float(s["hop_length_m"]) - 0.5) < 5e-3
    assert -0.06 < float(s["landing_capture_error_m"]) < 0.04
    soft = jax.tree_util.tree_map(np.asarray, f(jnp.asarray(THESIS_ETA), 7.0))
    assert float(soft["tep_min"]) > float(s["tep_min"]) + 0.05
    assert float(soft["landing_capture_error_m"]) < float(s["landing_capture_error_m"]) - 0.02


def test_max_torque_is_over_every_tick_not_the_saved_samples(good):
    """hop.json's max |torque| is the running maximum over every controller tick: equal to the
    maximum over a run that saves every tick, and not below the sparse run's samples."""
    s = default_settings(eta_d=ETA, hop_length=0.5, pole_balance=5.0)
    run = jax.jit(lambda: simulate_hop(P, s, h=1e-4, save_every=1, checkpoint=False,
                                       launch_duration=1.6))()
    dense = float(hop_summary(P, run)["max_abs_torque_nm"])
    assert dense == pytest.approx(float(np.max(np.abs(np.asarray(run.traj.us)))), abs=1e-12)
    assert dense == pytest.approx(float(good["max_abs_torque_nm"]), abs=1e-9)


def test_step_size_is_converged_for_the_hop(good):
    fine = _summary(ETA, h=5e-5)
    assert abs(float(fine["hop_length_m"]) - float(good["hop_length_m"])) < 1e-4


def test_defaults_are_the_converged_reported_hop():
    """``simulate_hop(P, default_settings())`` with no step arguments is the hop of the report
    (config step h = 5e-5 s, period 1e-4 s, launch 1.6 s, balance pole 5): the same numbers as
    the call with every argument spelled out, and a robot that rebalances upright. At h/2 and
    h/4 the hop length moves by less than 0.1 mm and rebalanced stays (RK4 at the config step
    is converged); the differences shrink with h."""
    from jaxbal.hopsim import THESIS_ETA

    assert hop.simulation_settings() == {"h": 5e-5, "period": 1e-4, "launch_duration": 1.6}
    dflt = jax.tree_util.tree_map(np.asarray, hop_summary(
        P, jax.jit(lambda: simulate_hop(P, default_settings(), save_every=100))()))

    def explicit(h):
        s = default_settings(eta_d=jnp.asarray(THESIS_ETA), hop_length=0.5, pole_balance=5.0,
                             pole_track=20.0)
        return jax.tree_util.tree_map(np.asarray, hop_summary(P, jax.jit(lambda: simulate_hop(
            P, s, h=h, period=1e-4, save_every=100, checkpoint=False,
            launch_duration=1.6))()))

    ref = explicit(5e-5)
    for k in ("hop_length_m", "final_foot_x_m", "total_slip_m", "flight_duration_s"):
        assert float(dflt[k]) == pytest.approx(float(ref[k]), abs=1e-12), k
    assert bool(dflt["rebalanced"]) and abs(float(dflt["final_q"][2]) - np.pi / 2) < 0.02
    lengths = [float(ref["hop_length_m"])]
    for h in (2.5e-5, 1.25e-5):
        s = explicit(h)
        assert bool(s["rebalanced"])
        lengths.append(float(s["hop_length_m"]))
    d1, d2 = abs(lengths[1] - lengths[0]), abs(lengths[2] - lengths[1])
    assert d1 < 1e-4 and d2 < 1e-4 and d2 < d1


def test_step_arguments_are_checked():
    s = default_settings()
    for kw, msg in (({"h": 0.0}, "h = 0.0"), ({"period": float("nan")}, "period = nan"),
                    ({"h": 3e-5}, "whole number of substeps"),
                    ({"launch_duration": "half"}, "launch_duration")):
        with pytest.raises(ValueError, match=msg):
            simulate_hop(P, s, **kw)


def test_hop_length_gradient_matches_central_differences():
    """Exactness: inside one smooth piece (eps = 1e-7 rad) the forward-mode derivative is the
    difference quotient to 2 %."""
    f = lambda e: _summary(e)["hop_length_m"]  # noqa: E731
    g = np.asarray(jax.jit(jax.jacfwd(f))(ETA))
    fj = jax.jit(f)
    eps = 1e-7
    for i in range(4):
        e = jnp.zeros(4).at[i].set(eps)
        fd = (float(fj(ETA + e)) - float(fj(ETA - e))) / (2 * eps)
        assert g[i] == pytest.approx(fd, rel=0.02, abs=1e-3), (i, g[i], fd)


HALF = np.array([0.07, 0.1, 0.3, 0.6])  # half-widths of twice the thesis's box (the search's units)


def _jac_and_differences(params, delta, eta=ETA):
    """d(hop, xi)/d eta (per half-width) by jacfwd and by central differences of ``delta``."""

    def r(e):
        s = default_settings(eta_d=e, hop_length=0.5, pole_balance=5.0)
        out = hop_summary(params, simulate_hop(params, s, h=1e-4, save_every=500,
                                               checkpoint=False, launch_duration=1.6))
        return jnp.stack([out["hop_length_m"], out["landing_capture_error_m"]])

    eta = jnp.asarray(eta)
    jac = np.asarray(jax.jit(jax.jacfwd(r))(eta)) * HALF
    E = np.tile(np.asarray(eta), (8, 1))
    for k in range(4):
        E[2 * k, k] += delta * HALF[k]
        E[2 * k + 1, k] -= delta * HALF[k]
    v = np.asarray(jax.jit(jax.vmap(r))(jnp.asarray(E)))
    return jac, ((v[0::2] - v[1::2]) / (2 * delta)).T


def _agreement(a, b):
    cos = float(a @ b / (np.linalg.norm(a) * np.linalg.norm(b)))
    return cos, float(np.linalg.norm(a) / np.linalg.norm(b))


COS_MIN, RATIO = 0.99, (0.85, 1.2)  # agreement: direction cosine, |jacfwd| / |differences|
# another launch state of the 0.5 m race (seed 39), where the exact contact laws' derivative
# points the wrong way at the search's scale (an input, not a tolerance)
ETA_39 = np.array([2.0435826, -1.40538662, -4.35517516, 7.26018667])


def test_gradient_is_the_slope_at_the_search_scale_only_with_the_onset_regularisation():
    """At the scale the search steps on (1e-2 of the box half-widths) the derivative of (hop
    length, xi) agrees with central differences in direction and size with the configured
    touch-down regularisation (``onset`` = 0.1 mm, ``root_eps`` = 0.01 mm), at two launch
    states; with the thesis's laws exactly (both 0) the fine staircase and square-root cusps that
    the fixed-step integrator leaves at every impact make the exact derivative miss the slope
    (at ETA_39; at some states, ETA among them, the exact laws happen to agree too)."""
    for eta in (ETA, ETA_39):
        jac, fd = _jac_and_differences(P, 1e-2, eta)
        for row in range(2):
            cos, ratio = _agreement(jac[row], fd[row])
            assert cos > COS_MIN and RATIO[0] < ratio < RATIO[1], (eta, row, cos, ratio)
    assert float(P.contact.onset) > 0 and float(P.contact.root_eps) > 0
    P0 = P._replace(contact=P.contact._replace(onset=0.0, root_eps=0.0))
    jac0, fd0 = _jac_and_differences(P0, 1e-2, ETA_39)
    bad = [_agreement(jac0[row], fd0[row]) for row in range(2)]
    assert any(c < COS_MIN or not RATIO[0] < q < RATIO[1] for c, q in bad), (bad, jac0, fd0)


def test_no_hop_from_rest_is_reported_not_raised():
    s = jax.tree_util.tree_map(np.asarray, _summary_jit(jnp.array([np.pi / 2, 0.0, 0.0, 0.0])))
    # at rest there is no upward CoM velocity at the planned lift-off: no hop is possible, and
    # whatever the foot does afterwards is not counted as a hop that rebalanced
    assert not bool(s["hop_possible"]) and abs(float(s["com_vy_at_liftoff_m_s"])) < 1e-6
    assert not bool(s["rebalanced"])
    assert np.all(np.isfinite(s["eta_actual"]))


def test_cli_rejects_unreachable_hop_length(capsys, tmp_path):
    from jaxbal.cli import main

    assert main(["optimise-launch", "--hop-length", "5", "--out", str(tmp_path)]) == 2
    assert "outside the range this robot can hop" in capsys.readouterr().err
    assert main(["optimise-launch", "--hop-length", "0.5", "--launch-pole", "-3", "--out",
                 str(tmp_path)]) == 2
    assert "--launch-pole: must be a positive number, got '-3'" in capsys.readouterr().err
    assert main(["optimise-launch", "--hop-length", "0.5", "--search-launch-pole", "20", "5",
                 "--out", str(tmp_path)]) == 2
    assert "--search-launch-pole LO HI needs 0 < LO < HI" in capsys.readouterr().err
    assert main(["optimise-launch", "--hop-length", "0.5", "--search-launch-pole", "5", "25",
                 "--launch-pole", "7", "--out", str(tmp_path)]) == 2
    assert "exclude each other" in capsys.readouterr().err


def test_hop_in_two_stages_equals_one_scan():
    """With a fixed launch duration simulate_hop runs the launch and the rest as two scans with
    stage controllers; a save interval that does not divide the launch takes the one-scan path
    with the whole controller. Both give the same hop (to rounding)."""
    s = default_settings(eta_d=ETA, hop_length=0.5, pole_balance=5.0)
    two = hop_summary(P, simulate_hop(P, s, h=1e-4, save_every=100, checkpoint=False))
    one = hop_summary(P, simulate_hop(P, s, h=1e-4, save_every=96, checkpoint=False))
    for key in ("hop_length_m", "final_foot_x_m", "takeoff_time_s", "landing_time_s",
                "tep_min", "landing_capture_error_m", "max_abs_torque_nm",
                "contact_lost_in_launch_s"):
        np.testing.assert_allclose(two[key], one[key], rtol=0, atol=1e-12, err_msg=key)
    assert bool(two["rebalanced"]) == bool(one["rebalanced"])
    np.testing.assert_allclose(two["eta_actual"], one["eta_actual"], atol=1e-12)


def test_the_hop_summary_is_a_typed_record_that_keeps_the_hop_json_keys():
    """``hop_summary`` returns a :class:`HopSummary`: its fields read by attribute and, as the
    record of hop.json, by key in the same order; JSON and ``dict`` see the same mapping; a
    pytree map keeps the type."""
    import json

    from jaxbal.hopsim import HopSummary
    from jaxbal.io import dumps

    s = jax.tree_util.tree_map(np.asarray, jax.jit(lambda: hop_summary(P, simulate_hop(
        P, default_settings(), save_every=100, checkpoint=False)))())
    assert isinstance(s, HopSummary)
    assert float(s.hop_length_m) == float(s["hop_length_m"])
    assert list(dict(s)) == list(HopSummary._fields) == list(json.loads(dumps(s)))
    assert "rebalanced" in s and "hop" not in s and s.get("hop", 7) == 7
    with pytest.raises(KeyError):
        s["hop"]
