r"""A balance controller that a constant sensor bias cannot push off balance (thesis §6.2, item 1).

Why the controllers of §3.2–3.7 end off target
    With a constant bias ``b`` on the passive joint's reading, ``q_hat = (q1 + b, q2)``. At rest
    the passive joint carries no torque, so the *true* CoM is over it, ``X(q*) = 0`` (3.3), and
    the knee torque that holds the robot still is the *true* gravity torque
    ``tau_g(q*) = c5 g cos(q1* + q2*)`` (3.2 at rest). The momentum law (3.12) at rest reads
    ``tau = -kx X(q_hat) + ks (q2d - q2) + tau_g(q_hat)``, so the rest point obeys
    ``ks (q2d - q2*) = tau_g(q*) - tau_g(q_hat*) + kx X(q_hat*)``: the right-hand side is of
    order ``b`` and the knee ends ``O(b / ks)`` off its command (5.0° / -18.5° in fig3.10).
    A wrong model (other c5, g, ...) adds a constant term to the same balance.

Where the correction comes from
    The same rest conditions make the error observable: the torque holding the robot still is
    the true gravity torque, so the difference ``tau_g(q*) - tau_law(q_hat*)`` is a *constant*
    torque that the law gets wrong, whatever its cause (a bias, a wrong c5 or g). A constant
    unknown torque at the input of a loop is removed by integral action on the regulated
    output. The knee angle is read without bias (its encoder is on the actuated joint), so the
    law integrates the knee error::

        xi' = q2d - q2_hat                                                      (memory)
        tau = -kv dX - kx X + kp (L - L_d) + kr q2d - ks q2 + ki xi + tau_g     (3.12) + ki xi

    with ``X, dX, L`` from the readings as in :func:`jaxbal.control.momentum.torque`. At any rest
    point ``xi' = 0``, so ``q2* = q2d`` exactly, and ``X(q*) = 0`` then fixes ``q1* = q1d(q2d)``
    of (3.10) for the *true* plant (which differs from the model's only through ``c4/c5``).
    The integral holds the missing torque, ``ki xi* = tau_g(q*) - tau_law(q_hat*)``; to first
    order in the bias (perfect model, ``q2* = q2d``) this is
    ``ki xi* + (kr - ks) q2d = b (c5 g sin(q1d + q2d) + kx gamma2 / (g c))``, read back by
    :func:`bias_estimate`. With the DC motor and velocity servo of Fig. 3.6 the servo's own
    integral supplies the torque and rest needs zero desired acceleration from the estimated
    model; ``xi' = 0`` still forces ``q2* = q2d``.

Calibration at rest
    The same rest condition reads the bias off the encoders directly when the robot starts at
    rest: ``X(q) = 0`` puts the true q1 at the balanced angle ``q1d(q2)`` (3.10) of the knee
    reading, so ``b = q1_hat - q1d(q2_hat)``. With ``calibrate`` (the default) the law uses the
    corrected reading ``q1_hat - b`` from the first sample on, and the integral only has to
    remove what is left: the model's error in ``q1d(q2)`` at the starting crouch (``c4/c5``
    wrong), which vanishes at the upright, and the model's error in ``tau_g``. The calibration
    is a constant of the memory; it does not change the linearised closed loop below.

Stability (linearised closed loop, as §3.4)
    The knee error enters (3.12) only through ``ks (q2d - q2)``; the integral adds
    ``ki (q2d - q2) / s`` on the same signal, so the linearised closed loop is (3.13) with
    ``ks -> ks + ki / s``. Multiplied by ``s``::

        a s^5 + g K kdd s^4 + (g K kd + beta + gamma1 ks) s^3 + (g K kp + gamma1 ki) s^2
            + gamma2 ks s + gamma2 ki                                           (fifth order)

    with a, K, beta, gamma1, gamma2 of (3.14). Matching it, divided by ``a``, to the monic
    ``s^5 + s4 s^4 + s3 s^3 + s2 s^2 + s1 s + s0`` with the requested roots gives

        ki = a s0 / gamma2,       ks = a s1 / gamma2,      kp = (a s2 - gamma1 ki) / (g K),
        kd = (a s3 - beta - gamma1 ks) / (g K),            kdd = a s4 / (g K),

    and ``kv = c g kdd``, ``kx = c g kd`` as in (3.12). The five coefficients are set by five
    gains, so any five poles can be placed exactly when ``gamma2 != 0`` and ``K != 0`` — the
    conditions (3.18) of the momentum controller, checked by
    :func:`jaxbal.control.momentum.check_request`. Five poles at ``-p`` are
    ``(s + p)^5``: ``s4 = 5p, s3 = 10p^2, s2 = 10p^3, s1 = 5p^4, s0 = p^5``. The default keeps the
    momentum controller's four poles at ``-7`` and adds the integral's pole at ``-7`` too
    (:func:`pole_placement`). Gains given directly (:func:`check_gains`) are refused when a root
    of the fifth-order polynomial has a non-negative real part; the message names that pole.

Command weighting
    The command enters through ``kr q2d + ki int q2d``, so the linearised transfer function from
    ``q2d`` to ``q2`` has the numerator ``(gamma1 s^2 + gamma2)(kr s + ki)`` over the
    fifth-order polynomial: a zero at ``-ki/kr``. With the poles ``(s + p)^4 (s + r)`` and
    ``kr = ki / r`` that zero cancels the integral's pole, and then ``kr = a p^4 / gamma2`` is
    the momentum controller's ks (3.30): the linearised response to a command is exactly the
    momentum controller's, and the integral acts only on what the law gets wrong. (``kr = ks``
    instead leaves a zero at ``-r p / (p + 4 r)`` and a large overshoot.) The poles do not
    depend on ``kr``; at rest the memory then holds ``ki xi* = (ks - kr) q2d`` plus the missing
    torque.

The memory ``(xi, b)`` makes this the one controller with state. It keeps the common interface
``controller(t, state, command) -> tau`` on an extended state :class:`IntegralState`
``(q, dq, xi, b)``, and says how its memory evolves through ``controller.memory_rate(t, state,
command) = (q2d - q2, 0)`` and starts through ``controller.memory_init(t, reading at rest,
command)`` (the calibration, and ``xi(0)`` making the first torque the momentum controller's).
The continuous closed loop
is :func:`closed_loop`; the sampled loop of :mod:`jaxbal.hardware` integrates the memory with the
same forward-Euler rule as its desired-velocity integrator, ``xi(n+1) = xi(n) + T_s xi'(n)``.
The integral narrows the set of model errors that the loop tolerates (``docs/hardware.md``:
robustness sweep); the integral pole sets that trade against the speed of the correction.

Robust poles
    :func:`linearised_loops` builds, for a batch of perturbed plants, the loop of each true
    plant with the law placed on the nominal model, linearised at the upright;
    :func:`design_poles` chooses the five poles by a gradient search (optax) that minimises a
    smooth count of the loops whose spectral abscissa exceeds ``-margin`` on a training batch.
    :data:`DESIGNED_POLES` is its result.

Re-commanding at rest
    :class:`RestUpdateController` keeps the momentum loop between a few instants and steps the
    knee command there by the knee error (a discrete integrator on the rest condition); its
    linearised loop is (3.13)'s between updates. :class:`RestDetectController` fires each
    such step when a rest detector on the readings (observer rates and the command's rate below
    a threshold for a window) says the robot is still, with a gain ``k <= 1`` on the step, a
    least spacing between steps and a deadline after the start.

Momentum through the transient, the integral at rest
    :class:`RestIntegralController` runs the calibrated momentum law until the readings are
    calm, then the integral law (bumpless), and the momentum law for good if that integral
    loop then moves faster than a threshold. It is the law of the robustness sweep's
    ``bias_robust`` column and of ``experiments.ch3_hardware``'s ``bias_robust`` figure.
"""

from __future__ import annotations

from typing import Callable, NamedTuple, Sequence

import jax
import jax.numpy as jnp
import numpy as np

from jaxbal.commands import Command, constant
from jaxbal.config import is_concrete
from jaxbal.control import momentum as mc
from jaxbal.integrate import horizon_steps, rollout
from jaxbal.robots import balancer2d as b2d

__all__ = [
    "DESIGNED_POLES",
    "IntegralState",
    "Gains",
    "place_poles",
    "pole_placement",
    "charpoly",
    "closed_loop_poles",
    "check_request",
    "check_gains",
    "torque",
    "bias_estimate",
    "BiasRobustController",
    "bias_robust_controller",
    "closed_loop",
    "simulate",
    "linearised_loops",
    "design_poles",
    "RestUpdateController",
    "rest_update_controller",
    "RestDetectState",
    "RestDetectController",
    "rest_detect_controller",
    "RestIntegralState",
    "RestIntegralController",
    "rest_integral_controller",
]


#: The robust poles: :func:`design_poles` with its defaults (training seed 1, 1024 plants),
#: regenerated by ``python scripts/bias_robust_design.py`` and checked by the tests. The last
#: (real) one is the integral's, where the command's zero is put. Not the default: in the
#: hardware chain its q1 settles 1.6x slower than the momentum controller's (docs/hardware.md).
DESIGNED_POLES = (-4.21036134175827 + 0j, -28.57751580629703 + 0j,
                  -3.5253081677367004 + 1.2928928369683315j,
                  -3.5253081677367004 - 1.2928928369683315j, -2.8690622004116713 + 0j)


class IntegralState(NamedTuple):
    """The robot's state extended by the controller's memory: the integral ``xi`` (rad s) and
    the passive-joint bias ``b`` (rad) calibrated at rest."""

    q: jax.Array
    dq: jax.Array
    xi: jax.Array
    b: jax.Array = 0.0


class Gains(NamedTuple):
    """Gains of the law (module docstring) at the balanced configuration (q1d, q2d)."""

    q1d: jax.Array
    q2d: jax.Array
    kdd: jax.Array
    kd: jax.Array
    kp: jax.Array
    ks: jax.Array
    ki: jax.Array
    kr: jax.Array
    kv: jax.Array
    kx: jax.Array


def check_request(p: b2d.Params, q2d, poles) -> None:
    """Raise ``ValueError`` (one line) unless five stable poles can be placed at ``q2d``.

    The poles must be five, finite, in the open left half plane and in conjugate pairs; the
    configuration must satisfy (3.18) (``gamma2 != 0``, ``K != 0``), as for the momentum law.
    """
    poles = np.atleast_1d(np.asarray(poles))
    if poles.shape != (5,):
        raise ValueError(f"need exactly 5 closed-loop poles (4 of (3.13) and the integral's), "
                         f"got {poles.shape[0]}: {poles}")
    if np.any(~np.isfinite(poles)):
        raise ValueError(f"closed-loop poles must be finite, got {poles}")
    if np.any(poles.real >= 0):
        bad = poles[poles.real >= 0][0]
        raise ValueError(f"pole {bad} is not in the open left half plane: the closed loop "
                         f"would not be asymptotically stable")
    coeffs = np.poly(poles)
    if np.max(np.abs(coeffs.imag)) > 1e-9 * np.max(np.abs(coeffs)):
        raise ValueError(f"complex poles must come in conjugate pairs, got {poles}")
    with jax.ensure_compile_time_eval():
        mc._check_configuration(p, q2d)


def _gains(p: b2d.Params, q2d, s4, s3, s2, s1, s0, zero=None) -> Gains:
    k = b2d.coefficients(p)
    t = mc.config_terms(p, q2d)
    gK = p.g * t.K
    ki = t.a * s0 / t.gamma2
    ks = t.a * s1 / t.gamma2
    kp = (t.a * s2 - t.gamma1 * ki) / gK
    kd = (t.a * s3 - t.beta - t.gamma1 * ks) / gK
    kdd = t.a * s4 / gK
    kr = ks if zero is None else ki / zero
    q1d = b2d.balanced_q1(p, q2d)
    return Gains(q1d=q1d, q2d=jnp.asarray(q2d, dtype=q1d.dtype), kdd=kdd, kd=kd, kp=kp, ks=ks,
                 ki=ki, kr=kr, kv=k.c * p.g * kdd, kx=k.c * p.g * kd)


def place_poles(p: b2d.Params, q2d, poles: Sequence, zero=None) -> Gains:
    """Gains giving the fifth-order linearised closed loop the roots ``poles`` (5 of them).

    ``zero``: the command weight ``kr = ki / zero`` puts the zero of the command's transfer
    function at ``-zero`` (default ``kr = ks``, no weighting). Traceable in ``q2d`` and ``p``;
    validated by :func:`check_request` when concrete.
    """
    if is_concrete(q2d, p, poles):
        check_request(p, q2d, np.asarray(poles))
    poles = jnp.asarray(poles)
    c = jnp.array([1.0 + 0j])
    for r in poles:                      # coefficients of prod (s - r), highest power first
        c = jnp.concatenate([c, jnp.zeros(1)]) - r * jnp.concatenate([jnp.zeros(1), c])
    s4, s3, s2, s1, s0 = (jnp.real(c[i]) for i in range(1, 6))
    return _gains(p, q2d, s4, s3, s2, s1, s0, zero)


def pole_placement(p: b2d.Params, q2d, pole=7.0, integral_pole=None) -> Gains:
    """Four poles at ``-pole`` (the momentum controller's) and the fifth at ``-integral_pole``.

    ``integral_pole`` defaults to ``pole``: ``(s + p)^5``. Traceable in every argument. Poles
    that are not positive raise ``ValueError`` for concrete inputs; traced (under ``jit`` or
    ``vmap``), they give NaN gains, so that a rollout using them is flagged as diverged at its
    first step instead of running an unstable loop (as :func:`jaxbal.control.momentum.
    pole_placement`).
    """
    ip = pole if integral_pole is None else integral_pole
    if is_concrete(q2d, p, pole, ip):
        check_request(p, q2d, np.r_[-float(pole) * np.ones(4), -float(ip)])
    pl = jnp.asarray(pole, dtype=jnp.result_type(float))
    ip = jnp.asarray(ip, dtype=pl.dtype)
    ok = (pl > 0) & (ip > 0)
    pl, ip = jnp.where(ok, pl, jnp.nan), jnp.where(ok, ip, jnp.nan)
    # (s + p)^4 (s + r)
    e = (1.0, 4 * pl, 6 * pl**2, 4 * pl**3, pl**4)
    s4 = e[1] + ip
    s3 = e[2] + ip * e[1]
    s2 = e[3] + ip * e[2]
    s1 = e[4] + ip * e[3]
    s0 = ip * e[4]
    return _gains(p, q2d, s4, s3, s2, s1, s0, ip)


def charpoly(p: b2d.Params, q2d, gains: Gains) -> jax.Array:
    """Monic fifth-order closed-loop characteristic polynomial: coefficients of s^5 … s^0."""
    t = mc.config_terms(p, q2d)
    gK = p.g * t.K
    return jnp.stack([jnp.ones_like(t.a), gK * gains.kdd / t.a,
                      (gK * gains.kd + t.beta + t.gamma1 * gains.ks) / t.a,
                      (gK * gains.kp + t.gamma1 * gains.ki) / t.a,
                      t.gamma2 * gains.ks / t.a, t.gamma2 * gains.ki / t.a])


def closed_loop_poles(p: b2d.Params, q2d, gains: Gains) -> np.ndarray:
    """Roots of :func:`charpoly` (NumPy; concrete inputs), sorted by real part, largest first."""
    r = np.roots(np.asarray(charpoly(p, q2d, gains), dtype=float))
    return r[np.argsort(-r.real)]


def check_gains(p: b2d.Params, gains: Gains) -> None:
    """Raise a one-line ``ValueError`` naming a closed-loop pole with non-negative real part."""
    with jax.ensure_compile_time_eval():
        mc._check_configuration(p, gains.q2d)
        r = closed_loop_poles(p, gains.q2d, gains)
    if not np.all(np.isfinite(r)):
        raise ValueError(f"gains give a non-finite characteristic polynomial (poles {r})")
    if r[0].real >= 0:
        raise ValueError(f"gains make the closed loop unstable: pole {r[0]:.6g} has real part "
                         f"{r[0].real:.3g} >= 0 (all poles: "
                         f"{', '.join(f'{x:.4g}' for x in r)})")


def torque(p: b2d.Params, gains: Gains, state, xi, L_d=0.0) -> jax.Array:
    """The law: (3.12) with ``ks (q2d - q2)`` replaced by ``kr q2d - ks q2 + ki xi``."""
    mg = mc.Gains(q1d=gains.q1d, q2d=gains.q2d, kdd=gains.kdd, kd=gains.kd, kp=gains.kp,
                  ks=gains.ks, kv=gains.kv, kx=gains.kx)
    return (mc.torque(p, mg, b2d.State(q=state.q, dq=state.dq), L_d)
            + (gains.kr - gains.ks) * gains.q2d + gains.ki * xi)


def bias_estimate(p: b2d.Params, gains: Gains, xi) -> jax.Array:
    """The passive-joint bias read from the memory at rest, to first order (module docstring):

    ``b = (ki xi + (kr - ks) q2d) / (c5 g sin(q1d + q2d) + kx gamma2 / (g c))`` (perfect
    model; ``ki xi + (kr - ks) q2d`` is the torque the memory adds to (3.12)).
    """
    k = b2d.coefficients(p)
    t = mc.config_terms(p, gains.q2d)
    den = k.c5 * p.g * jnp.sin(gains.q1d + gains.q2d) + gains.kx * t.gamma2 / (p.g * k.c)
    return (gains.ki * xi + (gains.kr - gains.ks) * gains.q2d) / den


class BiasRobustController:
    """``controller(t, IntegralState, command) -> tau`` with ``memory_init`` and ``memory_rate``.

    Gains are recomputed from ``command.q2d`` at each call (as the momentum controller does):
    ``(s + pole)^4 (s + integral_pole)`` by default, or the five ``poles`` (any stable
    conjugate-closed set whose *last* entry is real: the command's zero is put there,
    ``kr = ki / r``, as in :func:`pole_placement`; :func:`design_poles` chooses such a set); or
    they are fixed when ``gains`` is given (the command's ``q2d`` is then still the set-point of the
    knee terms and of the integral); fixed gains are checked by :func:`check_gains`.
    """

    def __init__(self, p: b2d.Params, pole=None, integral_pole=None, tracking: bool = True,
                 gains: Gains | None = None, calibrate: bool = True, poles=None):
        if pole is None:
            pole = 7.0      # with poles or gains: the momentum reference of the bumpless start
        if gains is not None and is_concrete(gains, p):
            check_gains(p, gains)
        elif gains is None and poles is None and is_concrete(pole, integral_pole, p):
            ip = pole if integral_pole is None else integral_pole
            if not (float(pole) > 0 and float(ip) > 0):
                bad = float(pole) if not float(pole) > 0 else float(ip)
                raise ValueError(f"pole {-bad:g} is not in the open left half plane "
                                 f"(pole and integral_pole must be positive: poles at -p)")
        if poles is not None:
            poles = np.asarray(poles, dtype=complex)
            check_request(p, 0.0, poles)
            if abs(poles[-1].imag) > 0:
                raise ValueError(f"the last pole (the command's zero) must be real, got {poles[-1]}")
        self.poles = poles
        self.p, self.pole, self.integral_pole = p, pole, integral_pole
        self.tracking, self.fixed, self.calibrate = tracking, gains, calibrate
        self.reference = mc.momentum_controller(p, pole, tracking)

    def gains(self, command: Command) -> Gains:
        if self.fixed is not None:
            return self.fixed._replace(q2d=jnp.asarray(command.q2d, dtype=self.fixed.q1d.dtype))
        if self.poles is not None:
            return place_poles(self.p, command.q2d, self.poles, zero=-float(self.poles[-1].real))
        return pole_placement(self.p, command.q2d, self.pole, self.integral_pole)

    def _L_d(self, command):
        return (mc.desired_momentum(self.p, command.q2d, command.dq2d) if self.tracking
                else 0.0)

    @staticmethod
    def _corrected(state, b) -> b2d.State:
        return b2d.State(q=state.q - jnp.stack([b, jnp.zeros_like(b)], -1), dq=state.dq)

    def __call__(self, t, state: IntegralState, command: Command):
        b = jnp.asarray(getattr(state, "b", 0.0), dtype=state.q.dtype)
        return torque(self.p, self.gains(command), self._corrected(state, b), state.xi,
                      self._L_d(command))

    def memory_rate(self, t, state, command: Command):
        """``(xi', b') = (q2d - q2, 0)`` (the knee reading; the calibration is held)."""
        b = jnp.asarray(getattr(state, "b", 0.0), dtype=state.q.dtype)
        return command.q2d - state.q[..., 1], jnp.zeros_like(b)

    def memory_init(self, t, state, command: Command):
        """``(xi(0), b)`` from the first reading, taken at rest.

        ``b = q1_hat - q1d(q2_hat)`` (3.10) with ``calibrate`` (else 0): at rest the true CoM is
        over the passive joint, so the reading's distance from the model's balanced q1 is the
        bias. ``xi(0)`` makes the first torque the momentum controller's at the corrected
        reading (bumpless).
        """
        b = _calibration(self.p, state.q, self.calibrate)
        st = self._corrected(state, b)
        g = self.gains(command)
        tau0 = torque(self.p, g, st, 0.0, self._L_d(command))
        return (self.reference(t, st, command) - tau0) / g.ki, b

    @staticmethod
    def extend(state, mem) -> IntegralState:
        return IntegralState(q=state.q, dq=state.dq, xi=mem[0], b=mem[1])


def bias_robust_controller(p: b2d.Params, pole=None, integral_pole=None, tracking: bool = True,
                           gains: Gains | None = None,
                           calibrate: bool = True, poles=None) -> BiasRobustController:
    """The controller of this module with model ``p`` (factory, like ``momentum_controller``).

    By default ``(s + 7)^5``; ``poles=DESIGNED_POLES`` gives the robust design
    (:func:`design_poles`; ``docs/hardware.md`` compares the two).
    """
    return BiasRobustController(p, pole, integral_pole, tracking, gains, calibrate, poles)


def closed_loop(plant: b2d.Params, ctrl: BiasRobustController, command: Callable,
                bias=0.0) -> Callable:
    """Continuous loop ``f(t, y, args)`` on :class:`IntegralState` for ``integrate.rollout``.

    ``bias`` is added to the passive joint's reading (the controller sees ``q1 + bias``).
    """

    def f(t, y, args):
        cmd = command(t)
        seen = y._replace(q=y.q + jnp.stack([bias, 0.0 * bias]))
        tau = ctrl(t, seen, cmd)
        d = b2d.dynamics(plant, b2d.State(q=y.q, dq=y.dq), tau)
        dxi, db = ctrl.memory_rate(t, seen, cmd)
        return IntegralState(q=d.q, dq=d.dq, xi=dxi, b=db)

    return f


def simulate(plant: b2d.Params, x0: b2d.State, *, pole, command=0.0, model=None,
             integral_pole=None, t_final: float = 3.0, dt: float = 1e-3, save_every: int = 1,
             bound: float = 1e3, bias=0.0):
    """Continuous closed loop of this controller (model ``model``) on ``plant``, RK4.

    The counterpart of :func:`jaxbal.sim.simulate_balancer2d`; returns a
    :class:`jaxbal.sim.BalancerRun` whose ``traj.ys`` are :class:`IntegralState`.
    """
    from jaxbal.sim import BalancerRun

    model = plant if model is None else model
    cmd = command if callable(command) else constant(command)
    ctrl = bias_robust_controller(model, pole, integral_pole)
    f = closed_loop(plant, ctrl, cmd, bias)
    seen0 = b2d.State(q=x0.q + jnp.stack([bias, 0.0 * bias]), dq=x0.dq)
    xi0, b0 = ctrl.memory_init(0.0, seen0, cmd(0.0))
    y0 = IntegralState(q=x0.q, dq=x0.dq, xi=xi0, b=b0)
    n = horizon_steps(t_final, dt)  # in full; the final state is saved when save_every does not divide
    traj = rollout(f, y0, dt=dt, n_steps=n, save_every=save_every, bound=bound)
    cmds = jax.vmap(cmd)(traj.ts)
    seen = traj.ys._replace(q=traj.ys.q + jnp.stack([bias, 0.0 * bias]))
    tau = jax.vmap(ctrl)(traj.ts, seen, cmds)
    return BalancerRun(traj=traj, tau=tau, q2d=cmds.q2d)


UPRIGHT = (np.pi / 2, 0.0, 0.0, 0.0)


def _calibration(p: b2d.Params, q, calibrate: bool):
    """The passive joint's bias read at rest, ``q1_hat - q1d(q2_hat)`` (3.10), or 0."""
    return (q[..., 0] - b2d.balanced_q1(p, q[..., 1]) if calibrate
            else jnp.zeros_like(q[..., 0]))


def _vector_field(p, x, tau):
    r = b2d.dynamics(p, b2d.State(q=x[:2], dq=x[2:]), tau)
    return jnp.concatenate([r.q, r.dq])


def linearised_loops(model: b2d.Params, plants: b2d.Params, poles, zero=None) -> jax.Array:
    """Closed-loop matrices (batch, 5, 5) in ``(q, dq, xi)`` at the upright of each plant.

    The plants (a Params of arrays) are the true ones; the law is placed on ``model`` with the
    five ``poles`` (:func:`place_poles`). ``x' = A x + B tau`` is the plant linearised at the
    upright, ``tau = K x + ki xi`` the law's linearisation and ``xi' = -q2``. Traceable in
    ``poles`` (used by :func:`design_poles`).
    """
    up = jnp.asarray(UPRIGHT)
    A = jax.vmap(lambda p: jax.jacfwd(lambda x: _vector_field(p, x, 0.0))(up))(plants)
    B = jax.vmap(lambda p: jax.jacfwd(lambda t: _vector_field(p, up, t))(0.0))(plants)
    g = place_poles(model, 0.0, poles, zero)
    K = jax.grad(lambda x: torque(model, g, b2d.State(q=x[:2], dq=x[2:]), 0.0))(up)
    n = A.shape[0]
    M = jnp.zeros((n, 5, 5), dtype=A.dtype)
    M = M.at[:, :4, :4].set(A + B[:, :, None] * K[None, None, :])
    M = M.at[:, :4, 4].set(B * g.ki)
    return M.at[:, 4, 1].set(-1.0)


def spectral_abscissa(model, plants, poles) -> jax.Array:
    """``max Re eig`` of each of :func:`linearised_loops` (negative: asymptotically stable)."""
    return jnp.max(jnp.real(jnp.linalg.eigvals(linearised_loops(model, plants, poles))), axis=1)


def _pair(b, c):
    """Roots of ``s^2 + b s + c``: a conjugate pair or two real roots (stable for b, c > 0)."""
    d = jnp.sqrt((b * b / 4 - c) + 0j)
    return -b / 2 + d, -b / 2 - d


def _designed(theta, integral_floor):
    sp = jax.nn.softplus
    p1, p2 = _pair(sp(theta[0]), sp(theta[1]))
    p3, p4 = _pair(sp(theta[2]), sp(theta[3]))
    return jnp.stack([p1, p2, p3, p4, -(integral_floor + sp(theta[4])) + 0j])


def design_poles(model: b2d.Params, *, seed: int = 1, n_draws: int = 1024, param_rel=0.10,
                 integral_floor=0.75, margin=0.6, sharpness=4.0, steps=400,
                 learning_rate=0.03, sweep_cfg=None):
    """Robust pole set over a training batch of perturbed plants (gradient search, optax Adam).

    The batch: ``n_draws`` plants drawn as in :func:`jaxbal.robustness.draw` (each of the eight
    parameters of Table 3.1 scaled by ``U(1 +- param_rel)``) from ``PRNGKey(seed)``. The poles
    are the roots of two quadratics ``s^2 + b_k s + c_k`` (``b_k, c_k > 0``: a conjugate pair or
    two real roots) and a real integral pole ``-r``, ``r >= integral_floor``; the nominal loop
    has exactly these poles (:func:`place_poles`, ``kr = ki / r``). The loss is the mean over the
    batch of ``sigmoid(sharpness (alpha + margin))``, ``alpha`` the spectral abscissa of
    :func:`linearised_loops`: a smooth count of the loops whose slowest mode decays slower than
    ``exp(-margin t)`` (those do not settle within the sweep's 5 s). The start is
    ``(s + 11.4)^2 (s + 3.4)^2 (s + 1.9)``. Deterministic for a given seed. Returns
    ``(poles, info)``; ``info`` holds the training batch's shares and the settings.
    """
    import optax

    from jaxbal import robustness as rb

    cfg = (rb.SweepConfig() if sweep_cfg is None else sweep_cfg)._replace(param_rel=param_rel)
    plants, _, _ = rb.draw(jax.random.PRNGKey(seed), n_draws, model, cfg)
    sp_inv = lambda y: float(np.log(np.expm1(y)))  # noqa: E731
    theta = jnp.array([sp_inv(22.8), sp_inv(130.0), sp_inv(6.8), sp_inv(11.6),
                       sp_inv(max(1.9 - integral_floor, 0.1))])

    def loss(th):
        a = spectral_abscissa(model, plants, _designed(th, integral_floor))
        return jnp.mean(jax.nn.sigmoid(sharpness * (a + margin)))

    opt = optax.adam(learning_rate)
    state = opt.init(theta)
    step = jax.jit(jax.value_and_grad(loss))
    for _ in range(steps):
        _, grad = step(theta)
        upd, state = opt.update(grad, state)
        theta = optax.apply_updates(theta, upd)
    poles = np.asarray(_designed(theta, integral_floor))
    poles = np.where(np.abs(poles.imag) < 1e-12, poles.real + 0j, poles)
    a = np.asarray(spectral_abscissa(model, plants, jnp.asarray(poles)))
    info = {"seed": seed, "n_draws": n_draws, "param_rel": param_rel,
            "integral_floor": integral_floor, "margin": margin, "sharpness": sharpness,
            "steps": steps, "learning_rate": learning_rate,
            "train_stable": int(np.sum(a < 0)), "train_stable_share": float(np.mean(a < 0)),
            "train_margin_share": float(np.mean(a < -margin))}
    return poles, info


class RestUpdateController:
    r"""The calibrated momentum law (3.12) re-commanded from the rest condition at a few instants.

    A sampled law, for the hardware loop of :mod:`jaxbal.hardware`. Its memory is
    :class:`IntegralState`'s ``(xi, b)``, here ``xi`` an offset of the knee command (rad):

        tau = (3.12) at the reading (q1_hat - b, q2_hat) commanded to q2d + xi,
        xi(t_k+) = xi(t_k) + (q2d - q2_hat(t_k))     at the instants t_k of ``times``,

    and ``b = q1_hat - q1d(q2_hat)`` calibrated at the first (rest) sample, as in
    :class:`BiasRobustController`. Between the instants the loop is the momentum controller's,
    so its linearised closed loop has the poles ``(s + pole)^4`` of (3.13) for the model and
    the momentum controller's robustness to the plant's errors. If the robot is at rest at
    ``t_k``, the rest conditions (X = 0, the holding torque is the true gravity torque) put the
    knee at ``q2d + xi + e`` with ``e`` the constant error that (3.12) makes for the wrong
    model; the step of the command by ``q2d - q2`` cancels it to first order, up to the change
    of ``e`` between the two postures. The update is a discrete integrator of the knee error,
    ``xi(k+1) = xi(k) + (q2d - q2(t_k))``: with ``G`` the loop's response at ``t_{k+1}`` to a
    unit command step at ``t_k`` it converges when ``|1 - G| < 1`` (deadbeat for ``G = 1``,
    a settled loop with unit static gain). The instants are times since the start of the run
    (the first reading, taken at rest); ``period`` is the sampling period: the update is
    applied at the one sample in ``[t_k - period/2, t_k + period/2)``.
    """

    def __init__(self, p: b2d.Params, times=(1.2, 2.0), pole=7.0, tracking: bool = True,
                 calibrate: bool = True, period: float = 1e-3):
        times = tuple(float(t) for t in np.atleast_1d(times))
        if not all(np.isfinite(times)) or any(t <= 0 for t in times):
            raise ValueError(f"update times must be positive and finite, got {times}")
        if not float(period) > 0:
            raise ValueError(f"period must be positive, got {period}")
        self.p, self.times, self.period, self.calibrate = p, times, float(period), calibrate
        self.momentum = mc.momentum_controller(p, pole, tracking)

    def __call__(self, t, state: IntegralState, command: Command):
        b = jnp.asarray(getattr(state, "b", 0.0), dtype=state.q.dtype)
        cmd = command._replace(q2d=command.q2d + state.xi)
        return self.momentum(t, BiasRobustController._corrected(state, b), cmd)

    def memory_rate(self, t, state, command: Command):
        """``(xi', b')``: ``(q2d - q2) / period`` at the update samples, else 0 (forward Euler
        over one period makes that the jump of the docstring)."""
        b = jnp.asarray(getattr(state, "b", 0.0), dtype=state.q.dtype)
        h = self.period / 2
        at = sum(((t >= tk - h) & (t < tk + h)).astype(state.q.dtype) for tk in self.times)
        return at * (command.q2d - state.q[..., 1]) / self.period, jnp.zeros_like(b)

    def memory_init(self, t, state, command: Command):
        """``(xi(0), b) = (0, q1_hat - q1d(q2_hat))`` (calibration at rest, (3.10))."""
        b = _calibration(self.p, state.q, self.calibrate)
        return jnp.zeros_like(b), b

    extend = staticmethod(BiasRobustController.extend)


def rest_update_controller(p: b2d.Params, times=(1.2, 2.0), pole=7.0, tracking: bool = True,
                           calibrate: bool = True, period: float = 1e-3) -> RestUpdateController:
    """:class:`RestUpdateController` with model ``p`` (factory)."""
    return RestUpdateController(p, times, pole, tracking, calibrate, period)


class RestDetectState(NamedTuple):
    """The readings extended by :class:`RestDetectController`'s memory: the knee-command offset
    ``xi`` (rad), the calibrated bias ``b`` (rad), the time the readings have been calm
    ``quiet`` (s), the time since the start or the last update ``since`` (s) and the number of
    updates made ``count``."""

    q: jax.Array
    dq: jax.Array
    xi: jax.Array
    b: jax.Array
    quiet: jax.Array
    since: jax.Array
    count: jax.Array = 0.0


class RestDetectController:
    r"""The rest-update law of :class:`RestUpdateController` with each update triggered by a
    rest detector on the controller's own readings instead of at fixed instants.

    A sampled law, for the hardware loop of :mod:`jaxbal.hardware`. With the observer's joint
    rates ``w = (w1, w2)`` (the readings' ``dq``) and the command's knee rate ``dq2d``:

        calm(t)  = |w1| < w_rest  and  |w2| < w_rest  and  |dq2d| < w_rest,
        quiet'   = 1 while calm, reset to 0 when not calm or at an update,
        since'   = 1, reset to 0 at an update (0 at the start),
        update   = calm and quiet >= window and since >= spacing and count < max_updates
                   and t < deadline,
        xi(+)    = xi + k (q2d - q2_hat)                             at an update,

    and ``tau`` = (3.12) at ``(q1_hat - b, q2_hat)`` commanded to ``q2d + xi``, ``b`` calibrated
    at the first (rest) sample (3.10). The rest conditions of :class:`RestUpdateController`
    (X = 0, the holding torque is the true gravity torque) hold when the robot is still, so an
    update taken at a detected rest cancels the constant knee error to first order; one taken
    while it moves would not, hence the detector. ``spacing`` is both the earliest first
    update after the start (when the readings are calm because the robot has not yet moved
    off its rest) and the least time between updates. Updates repeat at each detected rest
    until ``max_updates`` (``None``: no limit) or ``deadline`` (s after the start; ``None``:
    none), so that the last transient they cause is over within a bounded time.

    The updates are a discrete integrator ``xi(j+1) = xi(j) + k (q2d - q2(t_j))``. It converges
    when the loop's static gain ``G`` (the change of the knee's rest angle per unit change of
    its command) obeys ``|1 - k G| < 1``. With a wrong model ``G`` is not 1 (the offset of
    (3.12) changes with the posture); ``gain = k < 1`` widens the range of ``G`` that
    converges to ``(0, 2/k)``. Between updates the loop is the momentum controller's, poles
    ``(s + pole)^4`` (3.13) for the model. The defaults were chosen on training draws of the
    robustness sweep's distribution (docs/hardware.md). The timers and the jump advance by
    forward Euler over one ``period`` (:func:`jaxbal.hardware.sampled_controller`): a reset
    is the rate ``-x / period``, the jump the rate ``k (q2d - q2_hat) / period``.
    """

    def __init__(self, p: b2d.Params, w_rest=0.1, window=0.1, spacing=0.4, max_updates=None,
                 gain=0.8, deadline=2.2, pole=7.0, tracking: bool = True,
                 calibrate: bool = True, period: float = 1e-3):
        for name, v in (("w_rest", w_rest), ("window", window), ("spacing", spacing),
                        ("period", period), ("gain", gain)):
            if not (np.isfinite(float(v)) and float(v) > 0):
                raise ValueError(f"{name} must be positive and finite, got {v}")
        if float(window) < float(period):
            raise ValueError(f"window must be at least one period ({period:g} s), got {window}")
        self.p, self.calibrate, self.period = p, calibrate, float(period)
        self.w_rest, self.window, self.spacing = float(w_rest), float(window), float(spacing)
        if max_updates is not None and not (int(max_updates) == max_updates >= 1):
            raise ValueError(f"max_updates must be a positive integer or None, got {max_updates}")
        self.gain = float(gain)
        if deadline is not None and not float(deadline) > 0:
            raise ValueError(f"deadline must be positive or None, got {deadline}")
        self.deadline = np.inf if deadline is None else float(deadline)
        self.max_updates = np.inf if max_updates is None else int(max_updates)
        self.momentum = mc.momentum_controller(p, pole, tracking)

    def __call__(self, t, state, command: Command):
        b = jnp.asarray(state.b, dtype=state.q.dtype)
        cmd = command._replace(q2d=command.q2d + state.xi)
        return self.momentum(t, BiasRobustController._corrected(state, b), cmd)

    def calm(self, state, command: Command) -> jax.Array:
        """``|w1|, |w2|, |dq2d| < w_rest`` (the readings say the robot and command are still)."""
        w = jnp.abs(state.dq)
        return ((w[..., 0] < self.w_rest) & (w[..., 1] < self.w_rest)
                & (jnp.abs(command.dq2d) < self.w_rest))

    def fires(self, state, command: Command, t=0.0) -> jax.Array:
        """Whether this sample is an update: calm, calm for ``window``, ``spacing`` since the
        last update (half a period of slack for the Euler-integrated timers)."""
        h = self.period / 2
        return (self.calm(state, command) & (state.quiet >= self.window - h)
                & (state.since >= self.spacing - h) & (state.count < self.max_updates - 0.5)
                & (t < self.deadline))

    def memory_rate(self, t, state, command: Command):
        """``(xi', b', quiet', since', count')`` of the class docstring."""
        dt = state.q.dtype
        calm = self.calm(state, command)
        fire = self.fires(state, command, t)
        T = self.period
        dxi = jnp.where(fire, self.gain * (command.q2d - state.q[..., 1]) / T, 0.0).astype(dt)
        dquiet = jnp.where(calm & ~fire, 1.0, -state.quiet / T).astype(dt)
        dsince = jnp.where(fire, -state.since / T, 1.0).astype(dt)
        dcount = jnp.where(fire, 1.0 / T, 0.0).astype(dt)
        return dxi, jnp.zeros_like(state.b), dquiet, dsince, dcount

    def memory_init(self, t, state, command: Command):
        """``(0, q1_hat - q1d(q2_hat), 0, 0, 0)`` (calibration at rest (3.10), timers and count
        at zero)."""
        b = _calibration(self.p, state.q, self.calibrate)
        z = jnp.zeros_like(b)
        return z, b, z, z, z

    @staticmethod
    def extend(state, mem) -> RestDetectState:
        return RestDetectState(q=state.q, dq=state.dq, xi=mem[0], b=mem[1], quiet=mem[2],
                               since=mem[3], count=mem[4])


def rest_detect_controller(p: b2d.Params, w_rest=0.1, window=0.1, spacing=0.4,
                           max_updates=None, gain=0.8, deadline=2.2, pole=7.0,
                           tracking: bool = True,
                           calibrate: bool = True, period: float = 1e-3) -> RestDetectController:
    """:class:`RestDetectController` with model ``p`` (factory)."""
    return RestDetectController(p, w_rest, window, spacing, max_updates, gain, deadline, pole,
                                tracking,
                                calibrate, period)


class RestIntegralState(NamedTuple):
    """The readings extended by :class:`RestIntegralController`'s memory: the integral ``xi``
    (rad s), the calibrated bias ``b`` (rad) and the phase ``mode`` (0 momentum, 1 integral,
    2 momentum for good)."""

    q: jax.Array
    dq: jax.Array
    xi: jax.Array
    b: jax.Array
    mode: jax.Array = 0.0


class RestIntegralController:
    r"""The calibrated momentum law through the transient, the integral law from the first
    calm instant on, and the momentum law for good if that integral loop moves too fast.

    A sampled law, for the hardware loop of :mod:`jaxbal.hardware`. With the observer's joint
    rates ``w = (w1, w2)`` and ``|w| = max(|w1|, |w2|)``:

        mode 0 (start):    tau = (3.12) at (q1_hat - b, q2_hat), b calibrated at rest (3.10);
        0 -> 1 at the first sample with t >= t_on and |w| < w_rest,
                           xi set there so that the torque does not jump (bumpless);
        mode 1:            tau = the integral law of :class:`BiasRobustController`,
                           (s + pole)^4 (s + integral_pole), xi' = q2d - q2_hat;
        1 -> 2 at the first sample with |w| > w_lim;
        mode 2:            tau = (3.12) at the calibrated reading, as in mode 0.

    Why the phases. The integral law removes the offset that a bias or a model error leaves
    (module docstring: at rest ``xi' = 0`` forces ``q2 = q2d`` and ``X = 0`` puts q1 on the
    plant's balanced angle). Its gains, though, are those of a fifth-order pole placement, and
    with the plant's parameters off by 10 % its linearised loop at the upright is unstable
    more often than the momentum controller's (``docs/hardware.md``: 72 % against 95 % stable
    for (s + 7)^5). Most of those failures start in the large transient from a crouch. Here
    the momentum controller carries the robot through the transient. The integral loop starts
    near rest, where the offset to remove is what the calibration left. If it is unstable for
    this plant, an oscillation grows from that rest and the joint rates pass ``w_lim``, which
    the correction of the offset alone does not reach. The law then falls back to the momentum
    controller, stable for the plant, and ends with the calibrated momentum law's offset.

    Stability. Each phase is a loop analysed in this module: mode 0 and mode 2 are (3.13) with
    the poles ``(s + pole)^4`` for the model, mode 1 the fifth-order loop with the roots
    ``(s + pole)^4 (s + integral_pole)`` (:func:`pole_placement`; the command's zero at
    ``-integral_pole``). There are at most two switches, so the switched loop ends as the loop of
    its last phase, and its asymptotic behaviour is that loop's. At the 0 -> 1 switch
    ``xi = (tau_momentum - tau_integral(xi = 0)) / ki``. The defaults (``t_on = 0.6 s``,
    ``w_rest = 0.3 rad/s``, ``w_lim = 0.5 rad/s``, integral pole ``3``) were chosen on training
    draws of the robustness sweep's distribution (``docs/hardware.md``). The mode jumps advance
    by forward Euler over one ``period`` (:func:`jaxbal.hardware.sampled_controller`), as the
    jumps of :class:`RestDetectController` do.
    """

    def __init__(self, p: b2d.Params, t_on=0.6, w_rest=0.3, w_lim=0.5, pole=7.0,
                 integral_pole=3.0, tracking: bool = True, calibrate: bool = True,
                 period: float = 1e-3):
        for name, v in (("t_on", t_on), ("w_rest", w_rest), ("w_lim", w_lim),
                        ("period", period)):
            if not (np.isfinite(float(v)) and float(v) > 0):
                raise ValueError(f"{name} must be positive and finite, got {v}")
        if not float(w_lim) > float(w_rest):
            raise ValueError(f"w_lim ({w_lim}) must exceed w_rest ({w_rest}): otherwise the "
                             "integral phase would end at the sample it starts")
        self.p, self.calibrate, self.period = p, calibrate, float(period)
        self.t_on, self.w_rest, self.w_lim = float(t_on), float(w_rest), float(w_lim)
        # validates pole and integral_pole (the offending pole is named)
        self.integral = BiasRobustController(p, pole, integral_pole, tracking, calibrate=False)
        self.momentum = mc.momentum_controller(p, pole, tracking)

    @staticmethod
    def _reading(state) -> b2d.State:
        return BiasRobustController._corrected(state, jnp.asarray(state.b, dtype=state.q.dtype))

    def __call__(self, t, state, command: Command):
        st = self._reading(state)
        tm = self.momentum(t, st, command)
        ti = self.integral(t, IntegralState(q=st.q, dq=st.dq, xi=state.xi), command)
        return jnp.where(state.mode == 1.0, ti, tm)

    def memory_rate(self, t, state, command: Command):
        """``(xi', b', mode')`` of the class docstring (jumps as rates over one period)."""
        dt, T = state.q.dtype, self.period
        st = self._reading(state)
        tm = self.momentum(t, st, command)
        w = jnp.abs(state.dq)
        wmax = jnp.maximum(w[..., 0], w[..., 1])
        start = (state.mode == 0.0) & (jnp.asarray(t) >= self.t_on) & (wmax < self.w_rest)
        stop = (state.mode == 1.0) & (wmax > self.w_lim)
        g = self.integral.gains(command)
        t0 = torque(self.p, g, st, 0.0, self.integral._L_d(command))
        xi_bumpless = (tm - t0) / g.ki
        dxi = jnp.where(start, (xi_bumpless - state.xi) / T,
                        jnp.where(state.mode == 1.0, command.q2d - state.q[..., 1], 0.0))
        dmode = jnp.where(start | stop, 1.0 / T, 0.0)
        return dxi.astype(dt), jnp.zeros_like(state.b), dmode.astype(dt)

    def memory_init(self, t, state, command: Command):
        """``(0, q1_hat - q1d(q2_hat), 0)``: calibration at rest (3.10), momentum phase."""
        b = _calibration(self.p, state.q, self.calibrate)
        z = jnp.zeros_like(b)
        return z, b, z

    @staticmethod
    def extend(state, mem) -> RestIntegralState:
        return RestIntegralState(q=state.q, dq=state.dq, xi=mem[0], b=mem[1], mode=mem[2])


def rest_integral_controller(p: b2d.Params, t_on=0.6, w_rest=0.3, w_lim=0.5, pole=7.0,
                             integral_pole=3.0, tracking: bool = True, calibrate: bool = True,
                             period: float = 1e-3) -> RestIntegralController:
    """:class:`RestIntegralController` with model ``p`` (factory): the law of the robustness
    sweep's ``bias_robust`` column and of ``experiments.ch3_hardware``'s ``bias_robust``."""
    return RestIntegralController(p, t_on, w_rest, w_lim, pole, integral_pole, tracking,
                                  calibrate, period)
