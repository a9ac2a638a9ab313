"""The bend–swivel controller of the 3D balancer (thesis §5.5).

Bend law (5.33), the 2D balancer's law (3.11) in the robot plane::

    tau_b = kdd ddL_b + kd dL_b + kp (L_b - L_d) + ks (psi_d - psi) + c5 g cos(phi + psi)

with ``L_b = L . B~`` (5.29), ``dL`` and ``ddL`` from the gravity moment (5.28), and the gains of
§3.4 computed for the in-plane 2D model (:func:`jaxbal.robots.balancer3d.planar_params`) by
:func:`jaxbal.control.momentum.pole_placement` at ``q2d = psi_d`` (all four poles at ``-pole``).
``L_d`` is the trajectory term (3.33) of :func:`jaxbal.control.momentum.desired_momentum`; it
vanishes for set-points.

Swivel law (5.34)/(5.35), ``L_s = L . S~`` (5.30)::

    tau_s = k1 ddL_s + k2 dL_s + k3 L_s + k4 wrap(theta_d - theta)

(the extracted thesis text prints ``k1 dL_s`` for the first term; the law is (3.7), which has
``ddL`` there). ``wrap`` maps the angle difference to (-pi, pi].

Composition (5.36)–(5.39): ``tau = tau_b B~ + tau_s S~`` and the knee forces
``tau4 + tau6 = tau . (J4 + J6)``, ``tau5 = tau . J5``.

Where the robot plane is undefined (``psi -> 0``). ``B~`` and ``S~`` come from
:func:`jaxbal.robots.balancer3d.bend_swivel_axes`, whose guarded normalisation makes them shrink
linearly to zero inside ``sin psi < eps`` (``eps`` = :data:`PLANE_EPS` by default) instead of
dividing by zero; ``theta`` and ``phi`` use a guarded ``atan2``. So at and near the upright
configuration the torque is finite, bounded by the same terms as elsewhere (the unit vectors
have norm <= 1), continuous in the state, and its gradients are finite (tested).
"""

from __future__ import annotations

from typing import Callable, NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from jaxbal._fusion import atan2, sincos
from jaxbal.config import ConfigError, Field, read_toml, validate_table
from jaxbal.control import momentum
from jaxbal.robots import balancer3d as b3

__all__ = [
    "Command3D",
    "SwivelGains",
    "PLANE_EPS",
    "HAND_TUNED",
    "load_swivel_gains",
    "constant",
    "from_functions",
    "wrap",
    "terms",
    "terms_reference",
    "knee_torques",
    "bend_swivel_controller",
    "ScheduledSwivel",
    "scheduled",
    "blend_gains",
    "without_plane_term",
    "SwivelModel",
    "load_swivel_schedule",
    "swivel_table_toml",
    "swivel_model",
    "swivel_pole_placement",
    "swivel_poles",
]

#: Tolerance on ``sin psi`` below which the robot plane counts as undefined.
PLANE_EPS = 1e-6


class Command3D(NamedTuple):
    """Desired bend angle and robot-plane angle, with their rates, at one instant."""

    psi_d: jax.Array
    dpsi_d: jax.Array
    theta_d: jax.Array
    dtheta_d: jax.Array


class SwivelGains(NamedTuple):
    """Gains k1…k4 of the swivel law (5.35) (k4 = 0 gives (5.34))."""

    k1: jax.Array
    k2: jax.Array
    k3: jax.Array
    k4: jax.Array


#: The hand-tuned swivel gains. Found by hand (see docs/balancer3d.md): k1, k2, k3 are the bend
#: law's upright gains kdd, kd, kp of (3.30)-(3.32) at p = 7 (0.49, 8.39, 24.2), rounded; they
#: straighten all three Table 5.3 cases, whereas the same set scaled by 0.1-0.3 or with the
#: opposite sign does not. k4 = -3 after trying -0.5 ... -16 on rotating ramps from a crouched
#: balance (a positive k4 turns the plane away from theta_d; -8 and beyond lose balance).
HAND_TUNED = SwivelGains(k1=jnp.asarray(0.5), k2=jnp.asarray(8.0), k3=jnp.asarray(24.0),
                         k4=jnp.asarray(-3.0))


class ScheduledSwivel(NamedTuple):
    """Swivel gains scheduled on the tilt: ``near`` for ``|gamma| <= gamma_lo``, ``far`` for
    ``|gamma| >= gamma_hi`` (rad), blended smoothly in between (:func:`blend_gains`).

    An extension of (5.35), not in the thesis: each gain is ``k = k_near + w (k_far - k_near)``
    with ``w`` the smoothstep ``3x^2 - 2x^3`` of ``x = (|gamma| - gamma_lo) / (gamma_hi -
    gamma_lo)`` clipped to [0, 1]. Near upright the law is the ``near`` set's, so a set that
    settles fast can be kept there while another set, better at recovering large tilts, acts
    far from it (docs/balancer3d.md). Build it with :func:`scheduled` (validated)."""

    near: SwivelGains
    far: SwivelGains
    gamma_lo: jax.Array
    gamma_hi: jax.Array


def scheduled(near: SwivelGains, far: SwivelGains, gamma_lo_deg: float,
              gamma_hi_deg: float) -> ScheduledSwivel:
    """A :class:`ScheduledSwivel` from the blend's edges in degrees (``0 <= lo < hi <= 90``)."""
    lo, hi = float(gamma_lo_deg), float(gamma_hi_deg)
    if not 0.0 <= lo < hi <= 90.0:
        raise ValueError(f"gamma_lo_deg = {lo}, gamma_hi_deg = {hi}: need 0 <= gamma_lo_deg < "
                         "gamma_hi_deg <= 90")
    return ScheduledSwivel(near, far, jnp.asarray(np.radians(lo)), jnp.asarray(np.radians(hi)))


def blend_gains(swivel, gamma) -> SwivelGains:
    """The gains acting at tilt ``gamma``: ``swivel`` itself if it is a :class:`SwivelGains`."""
    if not isinstance(swivel, ScheduledSwivel):
        return swivel
    x = jnp.clip((jnp.abs(gamma) - swivel.gamma_lo) / (swivel.gamma_hi - swivel.gamma_lo),
                 0.0, 1.0)
    w = x * x * (3.0 - 2.0 * x)
    return SwivelGains(*(a + w * (b - a) for a, b in zip(swivel.near, swivel.far, strict=True)))


def without_plane_term(swivel, on):
    """``swivel`` with k4 multiplied by ``on`` (0 switches the plane term of (5.35) off)."""
    if isinstance(swivel, ScheduledSwivel):
        return swivel._replace(near=swivel.near._replace(k4=swivel.near.k4 * on),
                               far=swivel.far._replace(k4=swivel.far.k4 * on))
    return swivel._replace(k4=swivel.k4 * on)


def load_swivel_gains(path="balancer3d", table: str = "swivel_optimised") -> SwivelGains:
    """Read k1…k4 from a TOML table (e.g. the ``[swivel_optimised]`` set that
    ``jaxbal tune-swivel`` found, committed in ``jaxbal/configs/balancer3d.toml``).

    Raises:
        ConfigError: naming the file, table and field of a missing, unknown or bad entry.
    """
    data = read_toml(path)
    if table not in data or not isinstance(data[table], dict):
        raise ConfigError(f"{path}: no table [{table}]")
    schema = {k: Field("any", f"swivel gain {k} of (5.35)") for k in SwivelGains._fields}
    vals = validate_table(data[table], schema, f"{path} [{table}]")
    return SwivelGains(**{k: jnp.asarray(v) for k, v in vals.items()})


def load_swivel_schedule(path="balancer3d", table: str = "swivel_scheduled") -> ScheduledSwivel:
    """Read a :class:`ScheduledSwivel` from a TOML table with fields ``near_k1`` … ``near_k4``,
    ``far_k1`` … ``far_k4``, ``gamma_lo_deg`` and ``gamma_hi_deg`` (e.g. the
    ``[swivel_scheduled]`` set that ``jaxbal tune-swivel --schedule`` found, committed in
    ``jaxbal/configs/balancer3d.toml``).

    Raises:
        ConfigError: naming the file, table and field of a missing, unknown or bad entry,
            or edges outside ``0 <= gamma_lo_deg < gamma_hi_deg <= 90``.
    """
    data = read_toml(path)
    if table not in data or not isinstance(data[table], dict):
        raise ConfigError(f"{path}: no table [{table}]")
    schema = {f"{s}_{k}": Field("any", f"swivel gain {k} of the {s} set")
              for s in ("near", "far") for k in SwivelGains._fields}
    schema["gamma_lo_deg"] = Field("nonnegative", "tilt up to which the near set acts, deg")
    schema["gamma_hi_deg"] = Field("positive", "tilt from which the far set acts, deg")
    vals = validate_table(data[table], schema, f"{path} [{table}]")
    near, far = (SwivelGains(*(jnp.asarray(vals[f"{s}_{k}"]) for k in SwivelGains._fields))
                 for s in ("near", "far"))
    try:
        return scheduled(near, far, vals["gamma_lo_deg"], vals["gamma_hi_deg"])
    except ValueError as exc:
        raise ConfigError(f"{path} [{table}]: {exc}") from None


def swivel_table_toml(gains, table: str) -> str:
    """The TOML table ``[table]`` that :func:`load_swivel_gains` (for :class:`SwivelGains`) or
    :func:`load_swivel_schedule` (for :class:`ScheduledSwivel`) reads back as ``gains``."""
    if isinstance(gains, ScheduledSwivel):
        vals = {f"{s}_{k}": float(v) for s, g in (("near", gains.near), ("far", gains.far))
                for k, v in zip(SwivelGains._fields, g, strict=True)}
        vals["gamma_lo_deg"] = float(np.degrees(float(gains.gamma_lo)))
        vals["gamma_hi_deg"] = float(np.degrees(float(gains.gamma_hi)))
    else:
        vals = {k: float(v) for k, v in zip(SwivelGains._fields, gains, strict=True)}
    return f"[{table}]\n" + "".join(f"{k} = {v!r}\n" for k, v in vals.items())


def constant(psi_d, theta_d=0.0) -> Callable:
    """A set-point command ``t -> Command3D``."""
    psi_d = jnp.asarray(psi_d, dtype=float)
    theta_d = jnp.asarray(theta_d, dtype=float)
    z = jnp.zeros_like(psi_d)
    return lambda t: Command3D(psi_d, z, theta_d, jnp.zeros_like(theta_d))


def from_functions(psi_fn: Callable, theta_fn: Callable) -> Callable:
    """Command from scalar functions of time; the rates come from ``jax.jvp``."""

    def command(t):
        t = jnp.asarray(t, dtype=float)
        one = jnp.ones_like(t)
        psi, dpsi = jax.jvp(psi_fn, (t,), (one,))
        th, dth = jax.jvp(theta_fn, (t,), (one,))
        return Command3D(psi, dpsi, th, dth)

    return command


def wrap(a) -> jax.Array:
    """Angle ``a`` mapped into (-pi, pi]."""
    return jnp.arctan2(jnp.sin(a), jnp.cos(a))


class Terms(NamedTuple):
    """Everything the controller computes, for inspection and tests."""

    tau_b: jax.Array
    tau_s: jax.Array
    tau46: jax.Array
    tau5: jax.Array
    plane: b3.Plane


def terms(p: b3.Params, state: b3.State, command: Command3D, swivel: SwivelGains,
          pole=7.0, tracking: bool = True, eps: float = PLANE_EPS,
          signed_bend: bool = False) -> Terms:
    """Evaluate (5.33), (5.35), (5.36)–(5.39) at ``state``.

    Args:
        p: the controller's model of the robot.
        swivel: k1…k4, or a :class:`ScheduledSwivel` (blended at the current tilt).
        pole: the bend law's four closed-loop poles are placed at ``-pole`` (§3.4).
        tracking: include ``L_d`` (3.33) for a moving ``psi_d``.
        eps: tolerance on ``sin psi`` of the guarded bend/swivel axes.
        signed_bend: describe the commanded bend in whichever of the two equivalent
            descriptions of the configuration, ``(psi, theta)`` or ``(-psi, theta + pi)``,
            has its plane nearer ``theta_d``. With it, the bend target is ``-psi_d`` and the
            plane error is ``wrap(theta_d - theta - pi)`` when ``cos(theta_d - theta) < 0``.
            Because ``psi >= 0``, a bend that passes through the straight configuration turns the
            plane by pi. Without this option the law then reads a plane error of about pi, which
            the swivel term fights. With it the torque is continuous across ``psi = 0``: by the
            planar law's mirror symmetry the two descriptions give the same torque vector.

    The state-dependent terms come in closed form from
    :func:`jaxbal.robots.balancer3d.bend_swivel_frame` (vectors in the lower body's frame, where
    ``J4 + J6`` and ``J5`` are short). The plane term uses
    ``wrap(theta_d - theta) = atan2(sin(theta_d - theta), cos(theta_d - theta))`` with
    ``(cos theta, sin theta) ~ (-B_y, B_x)`` expanded, one ``atan2`` (``theta = 0`` where
    ``B~ = 0``, as in :func:`jaxbal.robots.balancer3d.plane`). Equal to :func:`terms_reference`
    to rounding.
    """
    y, dy = state.q, state.dq
    fr = b3.bend_swivel_frame(p, y, dy, eps)
    pl = fr.plane
    swivel = blend_gains(swivel, pl.gamma)
    sd, cd = sincos(command.theta_d)
    bx, by = fr.Bw_x, fr.Bw_y
    ok = (bx * bx + by * by) > 0
    # wrap(theta_d - theta): sin and cos of the difference, (cos theta, sin theta) ~ (-B_y, B_x)
    s_err = jnp.where(ok, -sd * by - cd * bx, sd)
    c_err = jnp.where(ok, sd * bx - cd * by, cd)
    if signed_bend:
        flip = c_err < 0
        command = command._replace(psi_d=jnp.where(flip, -command.psi_d, command.psi_d),
                                   dpsi_d=jnp.where(flip, -command.dpsi_d, command.dpsi_d))
        s_err, c_err = jnp.where(flip, -s_err, s_err), jnp.where(flip, -c_err, c_err)
    gains, L_d, c5 = _bend_law(p, command, pole, tracking)
    dot = b3._dot
    tau_b = (gains.kdd * dot(fr.ddL, fr.B) + gains.kd * dot(fr.dL, fr.B)
             + gains.kp * (dot(fr.L, fr.B) - L_d) + gains.ks * (command.psi_d - pl.psi)
             + c5 * p.g * fr.cos_upper)
    err_th = atan2(s_err, c_err)
    tau_s = (swivel.k1 * dot(fr.ddL, fr.S) + swivel.k2 * dot(fr.dL, fr.S)
             + swivel.k3 * dot(fr.L, fr.S) + swivel.k4 * err_th)
    tau46 = tau_b * dot(fr.B, fr.J46) + tau_s * dot(fr.S, fr.J46)
    tau5 = tau_b * dot(fr.B, fr.J5) + tau_s * dot(fr.S, fr.J5)
    return Terms(tau_b, tau_s, tau46, tau5, pl)


def _bend_law(p: b3.Params, command: Command3D, pole, tracking: bool):
    """Gains of the bend law (5.33) (the planar law (3.11) at ``psi_d``, poles at ``-pole``),
    ``L_d`` (3.33) and ``c5`` of the planar model."""
    p2 = b3.planar_params(p)
    gains = momentum.pole_placement(p2, command.psi_d, pole)
    L_d = momentum.desired_momentum(p2, command.psi_d, command.dpsi_d) if tracking else 0.0
    return gains, L_d, p.m2 * p.lc2


def terms_reference(p: b3.Params, state: b3.State, command: Command3D, swivel: SwivelGains,
                    pole=7.0, tracking: bool = True, eps: float = PLANE_EPS) -> Terms:
    """:func:`terms` (same arguments) from the fixed-frame functions of
    :mod:`jaxbal.robots.balancer3d` (:func:`~jaxbal.robots.balancer3d.plane_reference`,
    ``angular_momentum``, ``angular_momentum_rates``, ``joint_axes``): the reference the tests
    compare with."""
    y, dy = state.q, state.dq
    pl = b3.plane_reference(p, y, eps)
    swivel = blend_gains(swivel, pl.gamma)
    L = b3.angular_momentum(p, y, dy)
    dL, ddL = b3.angular_momentum_rates(p, y, dy)
    gains, L_d, c5 = _bend_law(p, command, pole, tracking)
    tau_b = (gains.kdd * (ddL @ pl.B) + gains.kd * (dL @ pl.B) + gains.kp * (L @ pl.B - L_d)
             + gains.ks * (command.psi_d - pl.psi) + c5 * p.g * jnp.cos(pl.phi + pl.psi))
    tau_s = (swivel.k1 * (ddL @ pl.S) + swivel.k2 * (dL @ pl.S) + swivel.k3 * (L @ pl.S)
             + swivel.k4 * wrap(command.theta_d - pl.theta))
    tau46, tau5 = knee_torques(y, tau_b, tau_s, pl.B, pl.S)
    return Terms(tau_b, tau_s, tau46, tau5, pl)


def knee_torques(y, tau_b, tau_s, B, S) -> tuple[jax.Array, jax.Array]:
    """(5.36)–(5.39): ``tau = tau_b B~ + tau_s S~``; ``(tau . (J4 + J6), tau . J5)``."""
    tau = tau_b * B + tau_s * S
    J4, J5, J6 = b3.joint_axes(y)
    return tau @ (J4 + J6), tau @ J5


def bend_swivel_controller(p: b3.Params, swivel: SwivelGains, pole=7.0, tracking: bool = True,
                           eps: float = PLANE_EPS, signed_bend: bool = False) -> Callable:
    """The controller ``(t, state, command) -> (tau4 + tau6, tau5)`` of §5.5 with model ``p``
    (``signed_bend``: :func:`terms`)."""

    def controller(t, state, command: Command3D):
        tm = terms(p, state, command, swivel, pole, tracking, eps, signed_bend)
        return jnp.stack([tm.tau46, tm.tau5])

    return controller


class SwivelModel(NamedTuple):
    """The swivel direction of the balanced robot, linearised: ``dddL_s = a dL_s + b tau_s``."""

    psi: float
    a: float  # s^-2: the gravity term (the open loop has poles 0, +-sqrt(a))
    b: float  # s^-3 per (N m s): the input gain dddL_s / dtau_s at rest (negative)


def _closed_loop_jacobian(p: b3.Params, psi: float, swivel: SwivelGains, pole: float,
                          theta: float = 0.3) -> np.ndarray:
    """Jacobian of the closed loop (crouched balance at ``psi``, set point ``psi_d = psi``)."""
    return np.asarray(_closed_loop_jacobian_jnp(p, psi, swivel, pole, theta))


def _closed_loop_jacobian_jnp(p: b3.Params, psi, swivel: SwivelGains, pole: float,
                              theta: float = 0.3):
    """:func:`_closed_loop_jacobian` as a JAX array (traceable in ``psi`` and ``swivel``)."""
    ctrl = bend_swivel_controller(p, swivel, pole)
    y0 = b3.q_from_plane(p, psi, 0.0, 0.0, theta)
    cmd = constant(psi, theta)(0.0)

    def f(x):
        st = b3.State(x[:5], x[5:])
        d = b3.dynamics(p, st, ctrl(0.0, st, cmd))
        return jnp.concatenate([d.q, d.dq])

    return jax.jacfwd(f)(jnp.concatenate([y0, jnp.zeros_like(y0)]))


def swivel_model(p: b3.Params, psi, pole: float = 7.0) -> SwivelModel:
    """Linear model of the swivel direction at the balanced pose bent by ``psi`` (rad).

    At rest, ``dL/dt = c g (-Y, X, 0)`` (5.28) makes ``d^3 L_s/dt^3`` linear in the accelerations,
    so its response to ``tau_s`` (composed by (5.36)–(5.39)) is ``b = d dddL_s / d tau_s``
    (forward-mode derivative through the dynamics). Out of the robot plane the robot is then a
    chain of three integrators with a gravity term, ``dddL_s = a dL_s + b tau_s``, decoupled from
    the bend direction (the Appendix's decoupling); ``a`` is read from the closed loop with the
    bend law (poles ``-pole``) on and the swivel law off: its one unstable pole is ``+sqrt(a)``.
    (Checked in tests: the gains of :func:`swivel_pole_placement` put the linearised closed
    loop's swivel poles where they are asked to be.)
    """
    psi = float(psi)
    if not 0.0 < psi < np.pi:
        raise ValueError(f"psi = {psi} rad: the swivel model needs a bent robot, 0 < psi < pi")
    b, jac = _swivel_linearisation(p, jnp.asarray(psi), float(pole))
    lam = np.linalg.eigvals(np.asarray(jac))
    return SwivelModel(psi, float(np.max(lam.real)) ** 2, float(b))


def _swivel_linearisation_impl(p: b3.Params, psi, pole: float):
    """``b`` of :func:`swivel_model` and the closed loop's Jacobian with the swivel law off."""
    y = b3.q_from_plane(p, psi, 0.0, 0.0, 0.3)
    pl = b3.plane(p, y)
    J = jax.jacfwd(lambda dy: b3.angular_momentum_rates(p, y, dy)[1])(jnp.zeros(5))

    def dddL_s(tau_s):
        t46, t5 = knee_torques(y, 0.0, tau_s, pl.B, pl.S)
        ddy = b3.dynamics(p, b3.State(y, jnp.zeros(5)), jnp.stack([t46, t5])).dq
        return (J @ ddy) @ pl.S

    b = jax.jacfwd(dddL_s)(jnp.asarray(0.0))
    zero = SwivelGains(*(jnp.asarray(0.0),) * 4)
    return b, _closed_loop_jacobian_jnp(p, psi, zero, pole)


# the robot (a pytree of floats or arrays) and psi traced, the bend pole static: one
# compilation serves every robot and psi (eagerly, the first call took ~20 s of op dispatch)
_swivel_linearisation = jax.jit(_swivel_linearisation_impl, static_argnums=(2,))


def swivel_pole_placement(p: b3.Params, psi, poles, k4: float = 0.0,
                          pole: float = 7.0) -> SwivelGains:
    """k1, k2, k3 of (5.34) placing the three swivel poles of the linearised robot at ``poles``.

    The thesis tuned the swivel gains by hand and names computing them from the dynamics in the
    swivel direction as the better way (§5.5). With :func:`swivel_model`'s ``(a, b)``, the swivel
    law closes ``dddL_s = a dL_s + b (k1 ddL_s + k2 dL_s + k3 L_s)``; matching
    ``s^3 + c2 s^2 + c1 s + c0 = prod(s - p_i)``: ``k1 = -c2 / b``, ``k2 = -(c1 + a) / b``,
    ``k3 = -c0 / b``. ``poles``: three values with negative real parts (complex ones in conjugate
    pairs), or one number ``p > 0`` for a triple pole at ``-p``.
    """
    P = np.atleast_1d(np.asarray(poles, dtype=complex))
    if P.size == 1:
        if not (P[0].imag == 0 and P[0].real > 0):
            raise ValueError(f"poles = {poles}: a single number must be a positive pole p "
                             "(triple pole at -p)")
        P = -np.full(3, P[0].real)
    if P.size != 3 or not np.all(P.real < 0):
        raise ValueError(f"poles = {poles}: need three poles with negative real parts")
    c = np.poly(P)
    if np.max(np.abs(c.imag)) > 1e-9 * np.max(np.abs(c)):
        raise ValueError(f"poles = {poles}: complex poles must come in conjugate pairs")
    c = c.real
    m = swivel_model(p, psi, pole)
    return SwivelGains(k1=jnp.asarray(-c[1] / m.b), k2=jnp.asarray(-(c[2] + m.a) / m.b),
                       k3=jnp.asarray(-c[3] / m.b), k4=jnp.asarray(float(k4)))


def swivel_poles(p: b3.Params, psi, swivel: SwivelGains,
                 model: SwivelModel | None = None) -> np.ndarray:
    """The three swivel poles of the linearised robot under ``swivel`` (roots of the cubic);
    ``model``: a :func:`swivel_model` already computed at ``psi`` (else computed here)."""
    m = swivel_model(p, psi) if model is None else model
    k1, k2, k3 = (float(swivel.k1), float(swivel.k2), float(swivel.k3))
    return np.sort_complex(np.roots([1.0, -m.b * k1, -(m.a + m.b * k2), -m.b * k3]))
