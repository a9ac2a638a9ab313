"""The bias-robust balance controller: designed poles, bias rejection, momentum-like transient."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import jaxbal  # noqa: F401  (float64)
from jaxbal import commands
from jaxbal import hardware as hwm
from jaxbal.control import bias_robust as br
from jaxbal.control import momentum as mc
from jaxbal.robots import balancer2d as b2d

P = b2d.load_params("balancer2d", "simulator")
HW = hwm.load_hardware()[0]
CHAIN = hwm.CHAIN_OFF.replace(bias=True)   # perfect model, 1 kHz ZOH, torque source, bias only


def _jacobian(ctrl, q2d):
    """Jacobian of the nonlinear continuous closed loop in (q, dq, xi) at the balanced rest for
    q2d (where the memory holds ki xi = (ks - kr) q2d; the calibrated bias b = 0 is a constant),
    and the vector field there."""
    g = ctrl.gains(commands.constant(q2d)(0.0))
    f = br.closed_loop(P, ctrl, commands.constant(q2d))
    xi = (g.ks - g.kr) * q2d / g.ki
    v0 = jnp.array([float(g.q1d), q2d, 0.0, 0.0, float(xi)])

    def field(v):
        y = br.IntegralState(q=v[:2], dq=v[2:4], xi=v[4], b=jnp.asarray(0.0))
        d = f(0.0, y, None)
        return jnp.concatenate([d.q, d.dq, jnp.atleast_1d(d.xi)])

    return np.asarray(jax.jacfwd(field)(v0)), np.asarray(field(v0))


@pytest.mark.parametrize("q2d", [0.0, -1.0, -np.pi / 2])
def test_linearised_closed_loop_has_the_designed_poles(q2d):
    poles = np.array([-5.0, -6.0, -7 + 2j, -7 - 2j, -9.0])
    ctrl = br.bias_robust_controller(P, gains=br.place_poles(P, q2d, poles))
    J, res = _jacobian(ctrl, q2d)
    assert np.max(np.abs(res)) < 1e-11          # the balanced rest with xi = 0 is an equilibrium
    ev = np.sort_complex(np.linalg.eigvals(J))
    np.testing.assert_allclose(ev, np.sort_complex(poles), atol=1e-8)
    # the fifth-order polynomial of the docstring, and the five-fold pole of the default design
    g = br.pole_placement(P, q2d, 7.0)
    J, res = _jacobian(br.bias_robust_controller(P, gains=g), q2d)
    assert np.max(np.abs(res)) < 1e-11
    want = np.poly(-7.0 * np.ones(5))
    np.testing.assert_allclose(np.poly(np.linalg.eigvals(J)).real, want, rtol=1e-9)
    np.testing.assert_allclose(np.asarray(br.charpoly(P, q2d, g)), want, rtol=1e-12)


def test_command_weight_is_the_momentum_spring():
    """(s + p)^4 (s + r) with kr = ki / r: kr equals the momentum controller's ks of (3.30), so the
    linearised response to the command is the momentum controller's."""
    for q2d in (0.0, -0.8):
        for r in (7.0, 2.0):
            g = br.pole_placement(P, q2d, 7.0, r)
            ks_m = float(mc.pole_placement(P, q2d, 7.0).ks)
            assert float(g.kr) == pytest.approx(ks_m, rel=1e-12)


ROBUST = br.bias_robust_controller(P, 7.0)
INTEGRAL_ONLY = br.bias_robust_controller(P, 7.0, calibrate=False)
MOMENTUM = mc.momentum_controller(P, 7.0)
_RUNNERS = {}


def _sampled(ctrl, q2_start, q2d, bias, seconds=6.0):
    """The perfect-model 1 kHz loop with a torque source from the balanced rest at q2_start."""
    key = (id(ctrl), seconds)
    if key not in _RUNNERS:
        def run(q2_start, q2d, bias):
            cmd = commands.constant(q2d)
            h = HW._replace(bias1=bias)
            x0 = hwm.rest_state(P, h, CHAIN, jnp.stack([b2d.balanced_q1(P, q2_start), q2_start]))
            c0 = hwm.controller_init(h, CHAIN, x0, ctrl, cmd)
            return hwm.hardware_rollout(P, h, CHAIN, hwm.sampled_controller(ctrl, P, h, CHAIN, cmd),
                                        x0, c0, n_substeps=1,
                                        n_periods=int(round(seconds / float(HW.period))),
                                        save_every=10)

        _RUNNERS[key] = jax.jit(run)
    run = _RUNNERS[key](jnp.asarray(q2_start), jnp.asarray(q2d), jnp.asarray(bias))
    assert not bool(run.traj.diverged)
    return run


@pytest.mark.parametrize("bias_deg", [2.0, -2.0])
def test_constant_bias_rejected_in_the_sampled_loop(bias_deg):
    b = np.radians(bias_deg)
    q2d = -0.6
    target = np.array([float(b2d.balanced_q1(P, q2d)), q2d])
    # the momentum controller in the same loop ends degrees away (the effect to remove)
    mom = _sampled(MOMENTUM, -0.2, q2d, b)
    assert np.max(np.abs(np.degrees(np.asarray(mom.traj.ys.q[-1]) - target))) > 3.0
    # the rest calibration reads the bias at the start: X = 0 at rest, b = q1_hat - q1d(q2_hat)
    q0 = np.array([float(b2d.balanced_q1(P, -0.2)), -0.2])
    _, b0 = ROBUST.memory_init(0.0, b2d.State(q=jnp.asarray(q0 + [b, 0.0]), dq=jnp.zeros(2)),
                               commands.constant(q2d)(0.0))
    assert float(b0) == pytest.approx(b, abs=1e-13)
    for ctrl in (ROBUST, INTEGRAL_ONLY):
        run = _sampled(ctrl, -0.2, q2d, b)
        err = np.degrees(np.asarray(run.traj.ys.q[-1]) - target)
        assert np.max(np.abs(err)) < 1e-3          # deg; no offset is left
    # without the calibration the integral alone holds the bias: first-order estimate within 1 %
    # (the last tau_d is computed with the final memory: ki xi = tau_d - the law without xi)
    g = br.pole_placement(P, q2d, 7.0)
    seen = b2d.State(q=run.traj.ys.q[-1] + jnp.array([b, 0.0]), dq=run.traj.ys.dq[-1])
    xi = (run.traj.us["tau_d"][-1] - br.torque(P, g, seen, 0.0)) / g.ki
    assert float(br.bias_estimate(P, g, xi)) == pytest.approx(b, rel=1e-2)


def test_zero_bias_behaves_like_the_momentum_controller():
    """Without bias the linearised responses are identical (the integral's pole is cancelled),
    so the difference of the trajectories is second order in the size of the step: halving the
    step divides it by ~4, and for a 0.2 rad step it stays below 0.1 deg."""
    diffs = []
    for step in (0.2, 0.1):
        a = _sampled(ROBUST, -step, 0.0, 0.0)
        m = _sampled(MOMENTUM, -step, 0.0, 0.0)
        diffs.append(np.max(np.abs(np.asarray(a.traj.ys.q) - np.asarray(m.traj.ys.q))))
        np.testing.assert_allclose(np.asarray(a.traj.ys.q[-1]), [np.pi / 2, 0.0], atol=1e-6)
    assert np.degrees(diffs[0]) < 0.1
    assert 3.5 < diffs[0] / diffs[1] < 4.5
    # the first torque is the momentum controller's (bumpless start of the memory)
    np.testing.assert_allclose(float(a.traj.us["tau_d"][0]), float(m.traj.us["tau_d"][0]),
                               rtol=1e-12, atol=1e-14)


def test_unstable_gains_refused_with_the_offending_pole():
    g = br.pole_placement(P, 0.0, 7.0)
    bad = g._replace(ki=-g.ki)
    roots = np.roots(np.asarray(br.charpoly(P, 0.0, bad)))
    worst = roots[np.argmax(roots.real)]
    assert worst.real > 0
    with pytest.raises(ValueError) as e:
        br.bias_robust_controller(P, gains=bad)
    msg = str(e.value)
    assert "\n" not in msg and "unstable" in msg
    assert f"{worst:.6g}" in msg
    with pytest.raises(ValueError, match=r"pole \(?2"):
        br.place_poles(P, 0.0, [-5.0, -6.0, -7.0, -8.0, 2.0])
    with pytest.raises(ValueError, match="exactly 5"):
        br.place_poles(P, 0.0, [-5.0, -6.0, -7.0, -8.0])
    with pytest.raises(ValueError, match="left half plane"):
        br.bias_robust_controller(P, pole=7.0, integral_pole=-1.0)
    with pytest.raises(ValueError, match="needs the command"):
        x0 = hwm.rest_state(P, HW, CHAIN, jnp.array([np.pi / 2, 0.0]))
        hwm.controller_init(HW, CHAIN, x0, br.bias_robust_controller(P))


def test_a_traced_pole_that_is_not_positive_gives_nan_gains():
    """Under jit the pole check cannot raise: a pole (or integral pole) that is not positive
    gives NaN gains; positive ones give the eager gains (to rounding)."""
    gains = jax.jit(lambda p, r: br.pole_placement(P, 0.0, p, r))
    for p, r in ((-3.0, 7.0), (7.0, 0.0), (0.0, 0.0)):
        assert all(np.isnan(float(v)) for v in gains(p, r)[2:]), (p, r)
    np.testing.assert_allclose(np.asarray(gains(7.0, 3.0)),
                               np.asarray(br.pole_placement(P, 0.0, 7.0, 3.0)), rtol=1e-12)
    # the placed poles of the traced gains: (s + 7)^4 (s + 3)
    roots = np.sort_complex(np.roots(np.asarray(br.charpoly(P, 0.0, gains(7.0, 3.0)))))
    np.testing.assert_allclose(roots.real, [-7.0] * 4 + [-3.0], atol=2e-3)


def test_grid_sweep_runs_the_bias_robust_controller(tmp_path):
    from jaxbal.config import ConfigError
    from jaxbal.sweep import run_grid

    cfg = {"sweep": {"kind": "grid", "t_final": 4.0, "controller": "bias_robust"},
           "grid": {"q2_0": [-1.0, -0.1], "pole": 7.0, "q2d": 0.0}}
    res = run_grid(cfg, "s.toml", out=tmp_path, progress=False)["results"]
    assert res["success"].all()
    assert np.max(np.abs(res["final_error_q2_rad"])) < 1e-6
    cfg["sweep"]["controller"] = "pid"
    with pytest.raises(ConfigError, match="unknown controller 'pid'"):
        run_grid(cfg, "s.toml", out=tmp_path, progress=False)


def _design(seed):
    return br.design_poles(P, seed=seed, n_draws=256, steps=80)


def test_pole_design_is_reproducible_and_places_its_poles():
    """Same seed, same poles (bit for bit); the controller built on them has exactly those
    poles in the linearised loop and the command weight kr = ki / r of the real last pole."""
    poles, info = _design(11)
    again, _ = _design(11)
    np.testing.assert_array_equal(poles, again)
    assert np.all(poles.real <= -info["integral_floor"])
    assert poles[-1].imag == 0 and np.all(np.isfinite(poles))
    ctrl = br.bias_robust_controller(P, poles=poles)
    J, res = _jacobian(ctrl, 0.0)
    assert np.max(np.abs(res)) < 1e-11
    np.testing.assert_allclose(np.poly(np.linalg.eigvals(J)).real, np.poly(poles).real,
                               rtol=1e-8)
    g = ctrl.gains(commands.constant(0.0)(0.0))
    assert float(g.kr) == pytest.approx(float(g.ki) / -poles[-1].real, rel=1e-12)


def test_designed_share_holds_on_plants_the_design_never_saw():
    """The design of scripts/bias_robust_design.py (seed 1, 1024 training plants): the stable
    share claimed on its training batch is reproduced on an independent batch (seed 2; exact
    binomial test, 1e-3 level), and it is more robust than (s + 7)^5 there (exact McNemar test
    on the paired outcomes). (With 256 training plants the claim does not hold: the design
    overfits its batch.)"""
    from scipy import stats

    from jaxbal import robustness as rb

    poles, info = br.design_poles(P, seed=1, n_draws=1024)
    # the stored set, to the search's own reproducibility: Adam scales each step by the inverse
    # root of the squared-gradient average, so rounding-level differences in near-zero gradient
    # components become steps of up to the learning rate. The stored set came from one x86-64
    # CPU; on another (an AMD EPYC, same JAX and optax) the end point is 1.6e-3 away, and every
    # claim below holds for it
    np.testing.assert_allclose(poles, np.asarray(br.DESIGNED_POLES), rtol=1e-2)
    fresh, _, _ = rb.draw(jax.random.PRNGKey(2), 512, P, rb.SweepConfig())
    ok = np.asarray(br.spectral_abscissa(P, fresh, jnp.asarray(poles))) < 0
    assert stats.binomtest(int(ok.sum()), ok.size, info["train_stable_share"]).pvalue > 1e-3
    base = np.asarray(br.spectral_abscissa(P, fresh, jnp.asarray(-7.0 * np.ones(5), complex))) < 0
    n10, n01 = int(np.sum(ok & ~base)), int(np.sum(~ok & base))
    assert n10 > n01 and stats.binomtest(n10, n10 + n01, 0.5).pvalue < 1e-3
    # the linearised loops agree with the Jacobian of the nominal loop when plant = model
    nom = jax.tree_util.tree_map(lambda v: jnp.atleast_1d(jnp.asarray(v)), P)
    ev = np.linalg.eigvals(np.asarray(br.linearised_loops(P, nom, jnp.asarray(poles)))[0])
    np.testing.assert_allclose(np.sort_complex(ev), np.sort_complex(poles), atol=1e-6)


def _wrong_model_knee_offset(ctrl, model):
    """|q2| (deg) after 5 s of ``ctrl`` on ``model`` (the controller row of Table 3.1) driving
    the simulator's plant in the 1 kHz loop from the balanced crouch q2 = -0.5 to upright."""
    cmd = commands.constant(0.0)
    x0 = hwm.rest_state(P, HW, CHAIN, jnp.stack([b2d.balanced_q1(P, -0.5), -0.5]))
    c0 = hwm.controller_init(HW, CHAIN, x0, ctrl, cmd)
    run = hwm.hardware_rollout(P, HW, CHAIN, hwm.sampled_controller(ctrl, model, HW, CHAIN, cmd),
                               x0, c0, n_substeps=1, n_periods=5000, save_every=10)
    return abs(np.degrees(float(run.traj.ys.q[-1, 1])))


REST = br.rest_update_controller(P, period=float(HW.period))


def test_rest_update_law_rejects_a_bias_and_is_momentum_before_its_first_update():
    """The re-commanded momentum law: with a +-2 deg bias the perfect-model loop ends within
    0.05 deg of the target (the calibration is exact; what is left comes from the knee still
    moving at the first update, 1.2 s, which the second one only partly undoes), against
    7.6 deg for the momentum controller; with a wrong model the updates remove >= 90 % of the
    momentum law's offset; before the first update it is the momentum controller."""
    q2d = -0.6
    target = np.array([float(b2d.balanced_q1(P, q2d)), q2d])
    for bias_deg in (2.0, -2.0):
        run = _sampled(REST, -0.2, q2d, np.radians(bias_deg))
        assert np.max(np.abs(np.degrees(np.asarray(run.traj.ys.q[-1]) - target))) < 0.05
    a = _sampled(REST, -0.3, 0.0, 0.0)
    m = _sampled(MOMENTUM, -0.3, 0.0, 0.0)
    before = np.asarray(a.traj.ts) < REST.times[0]
    np.testing.assert_array_equal(np.asarray(a.traj.ys.q)[before], np.asarray(m.traj.ys.q)[before])
    # wrong model (the controller row of Table 3.1 on the simulator's plant): offsets removed
    model = b2d.load_params("balancer2d", "controller")
    rest = _wrong_model_knee_offset(br.rest_update_controller(model, period=float(HW.period)),
                                    model)
    mom = _wrong_model_knee_offset(mc.momentum_controller(model, 7.0), model)
    assert mom > 0.3 and rest < 0.1 * mom
    with pytest.raises(ValueError, match="update times"):
        br.rest_update_controller(P, times=(1.0, -2.0))


DETECT = br.rest_detect_controller(P, period=float(HW.period))


def test_rest_detect_law_rejects_a_bias_and_is_momentum_until_its_first_detected_rest():
    """The rest-detector law (default thresholds): with a +-2 deg bias the perfect-model loop
    ends within 0.2 deg of the target (the momentum controller: 7.6 deg; the calibration is
    exact, what is left comes from an update taken while the knee still creeps below
    ``w_rest``, which the later ones, scaled by ``gain`` and stopped at ``deadline``, only partly
    undo); with zero bias and no model error it is the momentum controller, sample for
    sample, until the first update, which comes no earlier than ``spacing``."""
    q2d = -0.6
    target = np.array([float(b2d.balanced_q1(P, q2d)), q2d])
    for bias_deg in (2.0, -2.0):
        run = _sampled(DETECT, -0.2, q2d, np.radians(bias_deg))
        assert np.max(np.abs(np.degrees(np.asarray(run.traj.ys.q[-1]) - target))) < 0.2
        m = _sampled(MOMENTUM, -0.2, q2d, np.radians(bias_deg))
        assert np.max(np.abs(np.degrees(np.asarray(m.traj.ys.q[-1]) - target))) > 1.0
    a = _sampled(DETECT, -0.3, 0.0, 0.0)
    m = _sampled(MOMENTUM, -0.3, 0.0, 0.0)
    qa, qm = np.asarray(a.traj.ys.q), np.asarray(m.traj.ys.q)
    differs = np.flatnonzero(np.any(qa != qm, axis=1))
    first = float(np.asarray(a.traj.ts)[differs[0]]) if differs.size else np.inf
    # no update before `spacing`; identical trajectories until then
    assert first > DETECT.spacing
    np.testing.assert_array_equal(qa[np.asarray(a.traj.ts) < DETECT.spacing],
                                  qm[np.asarray(m.traj.ts) < DETECT.spacing])


def test_rest_detect_law_never_updates_while_the_readings_say_the_robot_moves():
    """``memory_rate``'s jump is zero whenever a joint rate or the command's rate is at or above
    ``w_rest``, however long the timers say it has been calm; with calm readings and expired
    timers it is ``gain`` times the knee error over one period; the timers reset at an update,
    and nothing fires at or after ``deadline``."""
    w = DETECT.w_rest
    cmd = commands.Command(jnp.asarray(0.1), jnp.asarray(0.0))
    q = jnp.array([1.4, -0.3])
    big = dict(xi=jnp.asarray(0.0), b=jnp.asarray(0.0), quiet=jnp.asarray(10.0),
               since=jnp.asarray(10.0), count=jnp.asarray(0.0))
    for dq in ([w, 0.0], [0.0, -w], [3 * w, 2 * w], [-1.01 * w, 0.0]):
        st = br.RestDetectState(q=q, dq=jnp.asarray(dq), **big)
        dxi, _, dquiet, dsince, dcount = DETECT.memory_rate(0.0, st, cmd)
        assert float(dxi) == 0.0 and float(dcount) == 0.0
        assert float(dquiet) == -10.0 / DETECT.period          # the calm timer resets
    st = br.RestDetectState(q=q, dq=jnp.asarray([0.5 * w, -0.5 * w]), **big)
    moving_cmd = commands.Command(jnp.asarray(0.1), jnp.asarray(w))
    assert float(DETECT.memory_rate(0.0, st, moving_cmd)[0]) == 0.0
    dxi, _, dquiet, dsince, dcount = DETECT.memory_rate(0.0, st, cmd)
    np.testing.assert_allclose(float(dxi) * DETECT.period, DETECT.gain * (0.1 - (-0.3)),
                               rtol=1e-12)
    assert float(DETECT.memory_rate(DETECT.deadline, st, cmd)[0]) == 0.0
    assert float(dsince) * DETECT.period == -10.0 and float(dcount) * DETECT.period == 1.0
    # calm, but not for `window` yet, or too soon after an update: no jump
    for kw in (dict(quiet=jnp.asarray(0.5 * DETECT.window)),
               dict(since=jnp.asarray(0.5 * DETECT.spacing))):
        st = br.RestDetectState(q=q, dq=jnp.zeros(2), **(big | kw))
        assert float(DETECT.memory_rate(0.0, st, cmd)[0]) == 0.0
    with pytest.raises(ValueError, match="w_rest"):
        br.rest_detect_controller(P, w_rest=-0.1)
    with pytest.raises(ValueError, match="max_updates"):
        br.rest_detect_controller(P, max_updates=0)


LATE = br.rest_integral_controller(P, period=float(HW.period))


def test_rest_integral_law_rejects_a_bias_and_is_momentum_until_it_is_calm():
    """The default bias-robust law of the sweep and the figure: with a +-2 deg bias the
    perfect-model loop ends on target (the momentum controller: degrees off); with zero bias
    and no model error it is the momentum controller sample for sample until its first calm
    sample after ``t_on``, and then stays within 1e-4 rad of it (3.2e-5 rad measured: the
    calibration reads 0, and the integral phase starts while the knee still moves slowly
    towards its command, where the two laws' responses differ a little); with a wrong model (the controller row of
    Table 3.1 on the simulator's plant) it removes >= 90 % of the momentum law's offset."""
    q2d = -0.6
    target = np.array([float(b2d.balanced_q1(P, q2d)), q2d])
    for bias_deg in (2.0, -2.0):
        run = _sampled(LATE, -0.2, q2d, np.radians(bias_deg))
        assert np.max(np.abs(np.degrees(np.asarray(run.traj.ys.q[-1]) - target))) < 1e-3
        m = _sampled(MOMENTUM, -0.2, q2d, np.radians(bias_deg))
        assert np.max(np.abs(np.degrees(np.asarray(m.traj.ys.q[-1]) - target))) > 3.0
    a = _sampled(LATE, -0.3, 0.0, 0.0)
    m = _sampled(MOMENTUM, -0.3, 0.0, 0.0)
    qa, qm, ts = np.asarray(a.traj.ys.q), np.asarray(m.traj.ys.q), np.asarray(a.traj.ts)
    np.testing.assert_allclose(qa[ts < LATE.t_on], qm[ts < LATE.t_on], rtol=0, atol=1e-12)
    assert np.max(np.abs(qa - qm)) < 1e-4
    model = b2d.load_params("balancer2d", "controller")
    late = _wrong_model_knee_offset(br.rest_integral_controller(model, period=float(HW.period)),
                                    model)
    mom = _wrong_model_knee_offset(mc.momentum_controller(model, 7.0), model)
    assert mom > 0.3 and late < 0.1 * mom


def test_rest_integral_law_switches_bumplessly_and_falls_back_on_fast_motion():
    """``memory_rate``: no start before ``t_on`` or while a rate is at least ``w_rest``; at the
    start the jump of xi makes the integral law's torque the momentum law's (to 1e-12 N m); in
    the integral phase a rate above ``w_lim`` ends it for good; the fallback phase never
    restarts. The integral phase's linearised loop has the roots (s + 7)^4 (s + 3)."""
    T = LATE.period
    cmd = commands.Command(jnp.asarray(-0.4), jnp.asarray(0.0))
    q = jnp.array([float(b2d.balanced_q1(P, -0.35)) + 0.01, -0.35])
    calm = jnp.array([0.5 * LATE.w_rest, -0.5 * LATE.w_rest])
    st = br.RestIntegralState(q=q, dq=calm, xi=jnp.asarray(0.0), b=jnp.asarray(0.0),
                              mode=jnp.asarray(0.0))
    dxi, _, dmode = LATE.memory_rate(0.5 * LATE.t_on, st, cmd)
    assert float(dxi) == 0.0 and float(dmode) == 0.0
    moving = st._replace(dq=jnp.array([LATE.w_rest, 0.0]))
    assert float(LATE.memory_rate(2 * LATE.t_on, moving, cmd)[2]) == 0.0
    dxi, _, dmode = LATE.memory_rate(2 * LATE.t_on, st, cmd)
    assert float(dmode) * T == 1.0
    after = st._replace(xi=st.xi + T * dxi, mode=jnp.asarray(1.0))
    np.testing.assert_allclose(float(LATE(0.0, after, cmd)), float(LATE(0.0, st, cmd)),
                               rtol=0, atol=1e-12)
    assert float(LATE.memory_rate(0.0, after, cmd)[0]) == pytest.approx(-0.4 + 0.35, rel=1e-12)
    fast = after._replace(dq=jnp.array([0.0, 1.01 * LATE.w_lim]))
    assert float(LATE.memory_rate(0.0, fast, cmd)[2]) * T == 1.0
    done = st._replace(mode=jnp.asarray(2.0))
    dxi, _, dmode = LATE.memory_rate(10.0, done, cmd)
    assert float(dxi) == 0.0 and float(dmode) == 0.0
    np.testing.assert_allclose(float(LATE(0.0, done, cmd)), float(LATE(0.0, st, cmd)))
    J, _ = _jacobian(LATE.integral, 0.0)
    # compare coefficients: a fourfold root splits by (rounding)^(1/4) when computed
    np.testing.assert_allclose(np.real(np.poly(np.linalg.eigvals(J))),
                               np.poly([-7.0] * 4 + [-3.0]), rtol=1e-8)
    with pytest.raises(ValueError, match="w_lim"):
        br.rest_integral_controller(P, w_rest=0.5, w_lim=0.4)
    with pytest.raises(ValueError, match="pole 2 is not in the open left half plane"):
        br.rest_integral_controller(P, integral_pole=-2.0)


def test_rest_integral_law_falls_back_where_its_integral_loop_is_unstable():
    """A draw of the sweep's distribution (training seed 1, draw 22: every parameter off by up
    to 10 %, bias and start drawn) whose integral loop diverges when the fallback is disabled
    (``w_lim`` out of reach): with the default ``w_lim`` the law falls back to the momentum law
    and ends balanced, at the calibrated momentum law's rest."""
    from jaxbal import robustness as rb

    cfg = rb.load_sweep("configs/sweep_robustness.toml")
    plants, bias, q2_0 = rb.draw(jax.random.PRNGKey(1), 23, P, cfg)
    pick = lambda a: a[22]  # noqa: E731
    plant = jax.tree_util.tree_map(pick, plants)
    hw = hwm.load_hardware(cfg.hardware)[0]
    laws = [LATE, br.rest_integral_controller(P, w_lim=1e6, period=float(HW.period)),
            br.rest_integral_controller(P, t_on=1e6, period=float(HW.period))]
    res = jax.jit(lambda p, b, q2: rb._one(p, b, q2, hw=hw, chain=rb._chain(cfg), model=P,
                                           cfg=cfg, balances=laws))(plant, bias[22], q2_0[22])
    ok = np.asarray(res["success"], bool)
    assert ok[0] and not ok[1] and ok[2]
    np.testing.assert_allclose(np.asarray(res["q2_err_deg"])[0], np.asarray(res["q2_err_deg"])[2],
                               atol=0.1)
