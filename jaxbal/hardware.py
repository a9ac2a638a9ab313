"""The hardware chain of the 2D balancer: sampling, encoders, observer, DC motor, velocity servo.

Thesis §3.6.2–3.6.3 and Fig. 3.6. Every part is a small pure function with its own state, and
:class:`Chain` (static Python booleans) says which parts are switched on, so that a figure can be
made with any subset::

    plant (continuous)                          controller (sampled, period T_s = 1 ms, ZOH)
    ------------------                          ----------------------------------------------
    mechanism (3.1)-(3.2) + N^2 J_r on M22  --q-->  encoders: q1 + bias, quantised to 2 pi/8192;
        ^ tau = eta N K_t i                         q2 quantised to 2 pi/(512 N)   (:func:`measure`)
    motor current (3.36)-(3.37), |V| <= 48 V        |  q_hat
        ^ V                                         v
    PI velocity servo (kp, ki) on q2'  <--- v_d --- observer (3.34)-(3.35) -> dq_hat
                                                    balance law tau_d = controller(t, q_hat, dq_hat)
                                                    forward dynamics of the estimated model:
                                                    a = ddq2(q_hat, dq_hat, tau_d)
                                                    v_d <- v_d + T_s a   (first-order integrator)

With ``motor`` off the plant is driven by the held torque ``tau_d`` directly (ideal torque
source); with every part off, :func:`hardware_rollout` is the plain sampled-data loop of
:func:`jaxbal.integrate.sampled_rollout` (the tests check both agree).

Which side of the gearbox the servo gains act on. The servo's input is the desired *knee*
velocity q2'_d; by default (``side = "joint"``) ``V = kp (q2'_d - q2') + ki int(q2'_d - q2')``.
With the knee's effective inertia (lower link free, rotor included, ~0.0073 kg m^2) this inner
loop has its poles near -290 and -18000 rad/s: about 40 times faster than the balance poles (-7),
the usual inner-loop design. On the rotor side (``side = "motor"``) the same gains act on
``N (q2'_d - q2')``: 66 times the loop gain, a loop crossing over at the electrical pole R/L
(poles near -9000 +- 14700i rad/s) that saturates the 48 V supply for a knee velocity error of
0.05 rad/s. Both are available; the figures use the joint side.

Stiffness. The motor current decays with L/R = 56 us, 18 times faster than the 1 ms period.
The plant substep is the exponential integrator ETDRK4 of Cox & Matthews (2002)
(:func:`etdrk4_step`): the linear decay ``-(R/L) i`` is integrated exactly (with the rest of the
current's right-hand side frozen over a stage, it is exact for a blocked rotor under a constant
voltage), and for every other state component the step *is* classical RK4. Its treatment of
the decay is stable at any substep (plain RK4 needs a substep below 2.79 L/R = 155 us). The coupling of the current with
the knee and the servo is treated explicitly; the convergence study in ``docs/hardware.md`` sets
``n_substeps = 8`` (q within 5e-6 rad of a 32-substep reference, a hundredth of an encoder count).

Simplifications (stated, not hidden): the gearbox efficiency scales the motor torque in both
directions of power flow; only ``N^2 J_r`` is added to the knee inertia (the rotor's coupling
``N J_r`` to the lower link's rate is 66 times smaller and neglected, as in the thesis); the PI
servo has no anti-windup (the thesis does not mention one); the encoders round to the nearest
count (zero-mean quantisation error).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Callable, NamedTuple

import jax
import jax.numpy as jnp
from jax import lax

from jaxbal.config import ConfigError, Field, read_toml, validate_switches, validate_table
from jaxbal.integrate import Trajectory, sampled_rollout
from jaxbal.robots import balancer2d as b2d

__all__ = [
    "HardwareParams",
    "Chain",
    "PlantState",
    "ObserverState",
    "ControllerState",
    "RunStats",
    "HardwareRun",
    "HardwareConfig",
    "load_hardware",
    "quantise",
    "measure",
    "observer_init",
    "observer_step",
    "observer_transfer",
    "motor_current_rhs",
    "blocked_current",
    "servo_voltage",
    "plant_rhs",
    "plant_step",
    "etdrk4_step",
    "rest_state",
    "sampled_controller",
    "controller_init",
    "hardware_rollout",
    "static_balance",
    "CHAIN_OFF",
]


class HardwareParams(NamedTuple):
    """Constants of the chain; every field is a scalar array leaf (may be vmapped).

    Attributes:
        R, L: motor resistance (ohm) and inductance (H), Table 3.2.
        Kt: torque constant (N m/A), (3.36). Ke: back-EMF constant (V s/rad), (3.37).
        Jr: rotor inertia (kg m^2). V_max: supply limit (V).
        N: gear ratio. eta: gearbox efficiency.
        res1: passive-joint encoder resolution (rad). res2: knee resolution 2 pi/(512 N) (rad).
        rho: observer gain of (3.34)–(3.35) (1/s). period: sampling period T_s (s).
        kp, ki: PI gains of the velocity servo. bias1: passive-joint encoder bias (rad).
    """

    R: Any
    L: Any
    Kt: Any
    Ke: Any
    Jr: Any
    V_max: Any
    N: Any
    eta: Any
    res1: Any
    res2: Any
    rho: Any
    period: Any
    kp: Any
    ki: Any
    bias1: Any


@dataclass(frozen=True)
class Chain:
    """Which parts of the hardware chain are on (static: changes the traced program)."""

    quantise: bool = False
    observer: bool = False
    motor: bool = False
    bias: bool = False
    model_error: bool = False
    servo_side: str = "joint"

    def __post_init__(self):
        if self.servo_side not in ("joint", "motor"):
            raise ValueError(f"servo_side must be 'joint' or 'motor', got {self.servo_side!r}")

    def replace(self, **kw) -> "Chain":
        d = dict(self.__dict__)
        d.update(kw)
        return Chain(**d)


#: Every imperfection off: the ideal sampled-data loop (with a torque source).
CHAIN_OFF = Chain()


class PlantState(NamedTuple):
    """Continuous plant: joint angles/rates, motor current (A), servo integrator (rad)."""

    q: jax.Array
    dq: jax.Array
    i: jax.Array
    z: jax.Array


class ObserverState(NamedTuple):
    """State of the observer (3.34)–(3.35), one entry per joint: angle and velocity estimates."""

    theta: jax.Array
    omega: jax.Array


class ControllerState(NamedTuple):
    """Sampled controller memory: the observer, the desired knee velocity integrator, and the
    balance law's own memory ``mem`` (``()`` for the memoryless laws; see
    :func:`sampled_controller`)."""

    obs: ObserverState
    vd: jax.Array
    mem: Any = ()


class RunStats(NamedTuple):
    """Whole-run actuator statistics (over every substep, not only the saved samples)."""

    v_max: jax.Array        # max |V| applied to the motor (V)
    v_cmd_max: jax.Array    # max |V| the servo asked for before the supply's clipping (V)
    sat_fraction: jax.Array  # fraction of substeps with the voltage clipped
    tau_max: jax.Array      # max |joint torque| applied to the knee (N m)


class HardwareRun(NamedTuple):
    """Result of :func:`hardware_rollout`.

    ``traj.ys`` is a :class:`PlantState` at the sampling instants, ``traj.us`` a dict with the
    balance law's torque ``tau_d``, the held plant input ``u`` (torque or desired velocity), and
    the motor voltage ``V`` and joint torque ``tau`` at that instant.
    """

    traj: Trajectory
    stats: RunStats


_SCHEMA = {
    "sampling": {"period": Field("positive", "controller period, s"),
                 "n_substeps": Field("positive", "plant substeps per period")},
    "motor": {"resistance": Field("positive", "R, ohm"),
              "inductance": Field("positive", "L, H"),
              "torque_constant": Field("positive", "K_t, N m/A"),
              "speed_constant_rpm_per_V": Field("positive", "speed constant, rpm/V"),
              "rotor_inertia": Field("nonnegative", "kg m^2"),
              "voltage_limit": Field("positive", "supply limit, V")},
    "gearbox": {"ratio": Field("positive", "reduction ratio"),
                "efficiency": Field("positive", "efficiency in (0, 1]")},
    "encoders": {"passive_counts_per_rev": Field("positive", "counts/rev"),
                 "motor_counts_per_rev": Field("positive", "counts/rev")},
    "observer": {"rho": Field("positive", "observer gain, 1/s")},
    "servo": {"kp": Field("nonnegative", "V/(rad/s)"), "ki": Field("nonnegative", "V/rad")},
    "bias": {"passive_joint_deg": Field("any", "deg")},
}
_CHAIN_KEYS = ("model_error", "quantise", "observer", "motor", "bias")


class HardwareConfig(NamedTuple):
    """What ``hardware.toml`` holds; unpacks as ``hw, chain, n_substeps = load_hardware()``."""

    params: HardwareParams
    chain: Chain
    n_substeps: int  # plant RK4 substeps per controller period


def load_hardware(path: str | Path = "hardware") -> HardwareConfig:
    """Read ``jaxbal/configs/hardware.toml`` (or ``path``): parameters, switches, plant substeps
    (a :class:`HardwareConfig`, read by field or unpacked as a triple).

    Raises:
        ConfigError: naming the file, table, field and value of any bad entry.
    """
    data = read_toml(path)
    where = str(path)
    unknown = sorted(set(data) - set(_SCHEMA) - {"chain"})
    if unknown:
        raise ConfigError(f"{where}: unknown table [{unknown[0]}]")
    servo = dict(data.get("servo") or {})
    side = servo.pop("side", "joint")
    if side not in ("joint", "motor"):
        raise ConfigError(f"{where} [servo]: field 'side' must be 'joint' or 'motor', got {side!r}")
    v = {name: validate_table(servo if name == "servo" else data.get(name), schema,
                              f"{where} [{name}]")
         for name, schema in _SCHEMA.items()}
    n_sub = v["sampling"]["n_substeps"]
    if n_sub != int(n_sub):
        raise ConfigError(f"{where} [sampling]: field 'n_substeps' must be an integer, got {n_sub}")
    eff = v["gearbox"]["efficiency"]
    if eff > 1:
        raise ConfigError(f"{where} [gearbox]: field 'efficiency' must be <= 1, got {eff}")
    chain_t = validate_switches(data.get("chain"), _CHAIN_KEYS, f"{where} [chain]")
    chain = Chain(**{k: chain_t.get(k, False) for k in _CHAIN_KEYS}, servo_side=side)
    m, gb, enc = v["motor"], v["gearbox"], v["encoders"]
    N = gb["ratio"]
    f = lambda x: jnp.asarray(x, dtype=jnp.result_type(float))  # noqa: E731
    hw = HardwareParams(
        R=f(m["resistance"]), L=f(m["inductance"]), Kt=f(m["torque_constant"]),
        Ke=f(60.0 / (2 * math.pi * m["speed_constant_rpm_per_V"])),
        Jr=f(m["rotor_inertia"]), V_max=f(m["voltage_limit"]), N=f(N), eta=f(eff),
        res1=f(2 * math.pi / enc["passive_counts_per_rev"]),
        res2=f(2 * math.pi / (enc["motor_counts_per_rev"] * N)),
        rho=f(v["observer"]["rho"]), period=f(v["sampling"]["period"]),
        kp=f(v["servo"]["kp"]), ki=f(v["servo"]["ki"]),
        bias1=f(math.radians(v["bias"]["passive_joint_deg"])),
    )
    return HardwareConfig(hw, chain, int(n_sub))


# --------------------------------------------------------------------------- sensing


def quantise(theta, resolution):
    """Encoder quantisation: the nearest multiple ``k * resolution`` (k an integer)."""
    return jnp.round(theta / resolution) * resolution


def measure(hw: HardwareParams, chain: Chain, q):
    """Encoder readings of ``q = (q1, q2)``: passive-joint bias, then quantisation.

    The knee's encoder sits on the motor shaft (512 counts/rev) behind the N:1 gearbox, so its
    resolution at the joint is ``2 pi / (512 N)`` (§3.6.2 item 3).
    """
    q1, q2 = q[..., 0], q[..., 1]
    if chain.bias:
        q1 = q1 + hw.bias1
    if chain.quantise:
        q1 = quantise(q1, hw.res1)
        q2 = quantise(q2, hw.res2)
    return jnp.stack([q1, q2], -1)


def observer_init(theta0) -> ObserverState:
    """Observer started at the first measurement, at rest."""
    theta0 = jnp.asarray(theta0, dtype=jnp.result_type(float))
    return ObserverState(theta=theta0, omega=jnp.zeros_like(theta0))


def observer_step(rho, Ts, s: ObserverState, theta) -> tuple[ObserverState, jax.Array]:
    """One step of the linear observer (3.34)–(3.35) (Harnefors & Nee 2000).

    ``omega(n+1) = omega(n) + T_s rho^2 (theta(n) - theta_hat(n))``                 (3.34)
    ``theta_hat(n+1) = theta_hat(n) + T_s (omega(n) + 2 rho (theta(n) - theta_hat(n)))``  (3.35)

    Returns the next state and the velocity estimate ``omega(n+1)`` used by the controller at
    step n (the output is updated as soon as the input is sampled, §3.6.2 item 1). From theta to
    ``omega(n)`` the transfer function is :func:`observer_transfer`; it has a double pole at
    ``z = 1 - rho T_s`` and passes a ramp's slope with zero steady-state error.
    """
    e = theta - s.theta
    omega = s.omega + Ts * rho**2 * e
    th = s.theta + Ts * (s.omega + 2 * rho * e)
    return ObserverState(theta=th, omega=omega), omega


def observer_transfer(z, rho, Ts):
    """``Omega(z)/Theta(z) = T_s rho^2 (z - 1) / (z - 1 + rho T_s)^2`` from (3.34)–(3.35).

    (State-space form ``x(n+1) = A x(n) + B theta(n)`` with ``x = (theta_hat, omega)``,
    ``A = [[1 - 2 rho T_s, T_s], [-T_s rho^2, 1]]``, ``B = (2 rho T_s, T_s rho^2)``:
    ``det(zI - A) = (z - 1 + rho T_s)^2`` and ``C adj(zI - A) B = T_s rho^2 (z - 1)``.)
    The estimate used at step n, ``omega(n+1)``, is ``z`` times this.
    """
    return Ts * rho**2 * (z - 1) / (z - 1 + rho * Ts) ** 2


# --------------------------------------------------------------------------- actuation


def motor_current_rhs(hw: HardwareParams, i, V, omega_rotor):
    """di/dt from (3.37): ``V - K_e phi' = L di/dt + R i`` with rotor speed ``phi' = N q2'``."""
    return (V - hw.Ke * omega_rotor - hw.R * i) / hw.L


def blocked_current(hw: HardwareParams, t, V, i0=0.0):
    """Closed form of (3.37) with the rotor blocked: ``V/R + (i0 - V/R) exp(-t R/L)``."""
    return V / hw.R + (i0 - V / hw.R) * jnp.exp(-t * hw.R / hw.L)


def servo_voltage(hw: HardwareParams, chain: Chain, vd, dq2, z):
    """PI velocity servo: (applied voltage, requested voltage, d(integrator)/dt).

    ``e = s (vd - dq2)`` with ``s = 1`` (joint side) or ``s = N`` (motor side);
    ``V_cmd = kp e + ki z``, ``z' = e``; the supply clips ``V = clip(V_cmd, -V_max, V_max)``.
    """
    s = hw.N if chain.servo_side == "motor" else 1.0
    e = s * (vd - dq2)
    v_cmd = hw.kp * e + hw.ki * z
    return jnp.clip(v_cmd, -hw.V_max, hw.V_max), v_cmd, e


def _mechanism_acc(p: b2d.Params, q, dq, tau, extra_m22):
    m = b2d.mass_matrix(p, q)
    h = b2d.bias_forces(p, q, dq)
    m11, m12, m22 = m[..., 0, 0], m[..., 0, 1], m[..., 1, 1] + extra_m22
    r1, r2 = -h[..., 0], tau - h[..., 1]
    det = m11 * m22 - m12**2
    return jnp.stack([(m22 * r1 - m12 * r2) / det, (m11 * r2 - m12 * r1) / det], -1)


def plant_rhs(p: b2d.Params, hw: HardwareParams, chain: Chain, x: PlantState, u,
              blocked: bool = False) -> tuple[PlantState, dict]:
    """Continuous plant of Fig. 3.6: mechanism, and (if ``chain.motor``) motor and servo.

    ``u`` is the held controller output: the knee torque (motor off) or the desired knee
    velocity ``v_d`` (motor on). With the motor, the knee inertia gets ``N^2 J_r`` and the knee
    torque is ``eta N K_t i`` (3.36). ``blocked`` locks both joints (the stalled-rotor test).
    Returns the derivative and a dict with the voltages and the knee torque.
    """
    zero = jnp.zeros_like(x.i)
    if chain.motor:
        V, v_cmd, e = servo_voltage(hw, chain, u, x.dq[..., 1], x.z)
        tau = hw.eta * hw.N * hw.Kt * x.i
        di = motor_current_rhs(hw, x.i, V, hw.N * x.dq[..., 1])
        extra = hw.N**2 * hw.Jr
    else:
        V, v_cmd, e, di = zero, zero, zero, zero
        tau = jnp.asarray(u) + zero
        extra = 0.0
    if blocked:
        dq, ddq = jnp.zeros_like(x.dq), jnp.zeros_like(x.dq)
    else:
        dq, ddq = x.dq, _mechanism_acc(p, x.q, x.dq, tau, extra)
    return PlantState(q=dq, dq=ddq, i=di, z=e), {"V": V, "V_cmd": v_cmd, "tau": tau}


def _phis(z):
    """phi_1, phi_2, phi_3 of the exponential integrators, stable at and near z = 0."""
    small = jnp.abs(z) < 0.5
    zs = jnp.where(small, 1.0, z)
    e = jnp.exp(zs)
    f1 = (e - 1) / zs
    f2 = (e - 1 - zs) / zs**2
    f3 = (e - 1 - zs - zs**2 / 2) / zs**3
    zt = jnp.where(small, z, 0.0)
    t1 = t2 = t3 = 0.0
    fact = [math.factorial(k) for k in range(20)]
    for j in range(15, -1, -1):
        t1 = t1 * zt + 1.0 / fact[j + 1]
        t2 = t2 * zt + 1.0 / fact[j + 2]
        t3 = t3 * zt + 1.0 / fact[j + 3]
    return (jnp.where(small, t1, f1), jnp.where(small, t2, f2), jnp.where(small, t3, f3))


def etdrk4_step(f: Callable, lam, t, y, h):
    """One ETDRK4 step (Cox & Matthews 2002) of ``y' = lam * y + n(t, y)``, ``n = f - lam y``.

    ``lam`` is a pytree like ``y`` of (diagonal) linear coefficients. Components with
    ``lam = 0`` take exactly a classical RK4 step; a component with ``lam < 0`` has its linear
    part integrated exactly, and is exact whenever ``n`` is constant over the step.
    """
    tm = jax.tree_util.tree_map

    def n(tt, yy):
        return tm(lambda fy, ly, yi: fy - ly * yi, f(tt, yy), lam, yy)

    def coefs(l):
        zz = h * jnp.asarray(l, dtype=jnp.result_type(float))
        p1h, _, _ = _phis(zz / 2)
        p1, p2, p3 = _phis(zz)
        return [jnp.exp(zz), jnp.exp(zz / 2), 0.5 * h * p1h,
                h * (p1 - 3 * p2 + 4 * p3), 2 * h * (p2 - 2 * p3), h * (-p2 + 4 * p3)]

    E, E2, H2, W1, W2, W3 = (tm(lambda l, k=k: coefs(l)[k], lam) for k in range(6))
    nu = n(t, y)
    a = tm(lambda e2, yi, w, ni: e2 * yi + w * ni, E2, y, H2, nu)
    na = n(t + h / 2, a)
    b = tm(lambda e2, yi, w, ni: e2 * yi + w * ni, E2, y, H2, na)
    nb = n(t + h / 2, b)
    c = tm(lambda e2, ai, w, nbi, nui: e2 * ai + w * (2 * nbi - nui), E2, a, H2, nb, nu)
    nc = n(t + h, c)
    return tm(lambda e, yi, w1, w2, w3, n0, n1, n2, n3: e * yi + w1 * n0 + w2 * (n1 + n2)
              + w3 * n3, E, y, W1, W2, W3, nu, na, nb, nc)


def _lam(hw: HardwareParams, chain: Chain, x: PlantState) -> PlantState:
    li = -hw.R / hw.L if chain.motor else 0.0
    return PlantState(q=jnp.zeros_like(x.q), dq=jnp.zeros_like(x.dq),
                      i=jnp.zeros_like(x.i) + li, z=jnp.zeros_like(x.z))


def plant_step(p: b2d.Params, hw: HardwareParams, chain: Chain, t, x: PlantState, u, h,
               blocked: bool = False) -> PlantState:
    """One plant substep of size ``h`` with ``u`` held: ETDRK4 (exact current decay)."""
    f = lambda tt, xx: plant_rhs(p, hw, chain, xx, u, blocked)[0]  # noqa: E731
    return etdrk4_step(f, _lam(hw, chain, x), t, x, h)


def rest_state(p: b2d.Params, hw: HardwareParams, chain: Chain, q) -> PlantState:
    """The plant at rest at ``q`` with the motor holding the knee against gravity.

    The knee needs ``c5 g cos(q1 + q2)`` (3.2 at rest); with the motor on, the current is that
    torque over ``eta N K_t`` and the servo's integrator holds the voltage ``R i`` that drives it.
    """
    q = jnp.asarray(q, dtype=jnp.result_type(float))
    if chain.motor:
        k = b2d.coefficients(p)
        tau = k.c5 * p.g * jnp.cos(q[..., 0] + q[..., 1])
        i0 = tau / (hw.eta * hw.N * hw.Kt)
        z0 = jnp.where(hw.ki > 0, hw.R * i0 / jnp.where(hw.ki > 0, hw.ki, 1.0), 0.0)
    else:
        i0 = z0 = jnp.zeros(q.shape[:-1])
    return PlantState(q=q, dq=jnp.zeros_like(q), i=i0, z=z0)


# --------------------------------------------------------------------------- the controller


def controller_init(hw: HardwareParams, chain: Chain, x0: PlantState, balance=None,
                    command: Callable | None = None, t0=0.0) -> ControllerState:
    """Observer started at the first reading, desired velocity at the initial knee rate.

    A balance law with memory (one that has ``memory_init``, such as
    :class:`jaxbal.control.bias_robust.BiasRobustController`) needs ``balance`` and ``command``:
    its memory starts at ``balance.memory_init(t0, reading at rest, command(t0))``.
    """
    qm = measure(hw, chain, x0.q)
    mem = ()
    if hasattr(balance, "memory_init"):
        if command is None:
            raise ValueError("controller_init: a balance law with memory needs the command")
        est = b2d.State(q=qm, dq=jnp.zeros_like(qm))
        mem = balance.memory_init(t0, est, command(t0))
    return ControllerState(obs=observer_init(qm), vd=x0.dq[..., 1], mem=mem)


def sampled_controller(balance: Callable, model: b2d.Params, hw: HardwareParams, chain: Chain,
                       command: Callable) -> Callable:
    """The sampled part of Fig. 3.6 as ``ctrl(t, x, c) -> (u, c_next, tau_d)``.

    Args:
        balance: a balance law ``balance(t, state, command) -> tau`` (momentum controller or a
            baseline) built on the controller's (estimated) model.
        model: the estimated model, used by the forward-dynamics block.
        command: ``t -> Command``.

    Per period: encoders (:func:`measure`); velocities from the observer (or the true ones);
    ``tau_d = balance(...)``; with the motor, the desired knee acceleration from the estimated
    model's forward dynamics (3.1)–(3.2) and the first-order integrator
    ``v_d(n+1) = v_d(n) + T_s ddq2_d`` whose new value is sent to the servo.

    A law with memory (``balance.memory_rate`` and ``balance.extend``) sees the readings extended
    by its memory ``c.mem``, which advances by forward Euler like ``v_d``:
    ``mem(n+1) = mem(n) + T_s memory_rate(...)``. Start it with :func:`controller_init`.
    """
    stateful = hasattr(balance, "memory_rate")

    def ctrl(t, x: PlantState, c: ControllerState):
        qm = measure(hw, chain, x.q)
        if chain.observer:
            obs, w = observer_step(hw.rho, hw.period, c.obs, qm)
        else:
            obs, w = c.obs, x.dq
        est = b2d.State(q=qm, dq=w)
        cmd = command(t)
        mem = c.mem
        if stateful:
            ext = balance.extend(est, c.mem)
            tau_d = balance(t, ext, cmd)
            mem = jax.tree_util.tree_map(lambda m, r: m + hw.period * r, c.mem,
                                         balance.memory_rate(t, ext, cmd))
        else:
            tau_d = balance(t, est, cmd)
        if chain.motor:
            acc = b2d.dynamics(model, est, tau_d).dq[..., 1]
            vd = c.vd + hw.period * acc
            u = vd
        else:
            vd, u = c.vd, tau_d
        return u, ControllerState(obs=obs, vd=vd, mem=mem), tau_d

    return ctrl


def hardware_rollout(
    plant: b2d.Params,
    hw: HardwareParams,
    chain: Chain,
    ctrl: Callable,
    x0: PlantState,
    c0: ControllerState,
    *,
    n_substeps: int,
    n_periods: int,
    save_every: int = 1,
    t0: float = 0.0,
    bound: float = 1e3,
) -> HardwareRun:
    """The sampled-data loop of Fig. 3.6: ``ctrl`` every ``hw.period``, held, plant substeps.

    :func:`jaxbal.integrate.sampled_rollout` (its zero-order hold and divergence flag) with
    the plant substep :func:`plant_step` (ETDRK4, exact current decay), the inputs recorded with
    the motor's voltage and torque, and actuator statistics accumulated over every substep. Saved samples are the states at the
    sampling instants ``0, save_every, ...`` and the end, with the inputs computed there (a
    horizon that ``save_every`` does not divide is simulated in full, its end saved).
    """
    if not isinstance(n_periods, int) or n_periods < 1:
        raise ValueError(f"n_periods must be a positive integer, got {n_periods!r}")
    if not isinstance(save_every, int) or save_every < 1:
        raise ValueError(f"save_every must be a positive integer, got {save_every!r}")
    if not isinstance(n_substeps, int) or n_substeps < 1:
        raise ValueError(f"n_substeps must be a positive integer, got {n_substeps!r}")
    t0 = jnp.asarray(t0, dtype=jnp.result_type(float))

    def controller(t, x, c, args):
        u, c, tau_d = ctrl(t, x, c)
        return (u, tau_d), c            # held: the servo input, and the law's torque recorded

    def substep(t, x, held, h, args):
        return plant_step(plant, hw, chain, t, x, held[0], h)

    def observe(t, x, held, args):
        _, aux = plant_rhs(plant, hw, chain, x, held[0])
        return {"tau_d": held[1], "u": held[0], "V": aux["V"], "tau": aux["tau"]}

    def stats(st, t, x, held, args):
        _, aux = plant_rhs(plant, hw, chain, x, held[0])
        return RunStats(v_max=jnp.maximum(st.v_max, jnp.abs(aux["V"])),
                        v_cmd_max=jnp.maximum(st.v_cmd_max, jnp.abs(aux["V_cmd"])),
                        sat_fraction=st.sat_fraction
                        + (jnp.abs(aux["V_cmd"]) > hw.V_max).astype(st.sat_fraction.dtype),
                        tau_max=jnp.maximum(st.tau_max, jnp.abs(aux["tau"])))

    z = jnp.zeros((), t0.dtype)
    st0 = RunStats(v_max=z, v_cmd_max=z, sat_fraction=z, tau_max=z)
    traj = sampled_rollout(None, controller, x0, c0, period=hw.period, n_substeps=n_substeps,
                           n_periods=n_periods, t0=t0, save_every=save_every, bound=bound,
                           substep=substep, observe=observe, accumulate=(st0, stats))
    st = traj.acc._replace(sat_fraction=traj.acc.sat_fraction / (n_periods * n_substeps))
    return HardwareRun(traj=Trajectory(ts=traj.ts, ys=traj.ys, us=traj.us,
                                       diverged=traj.diverged, t_diverged=traj.t_diverged),
                       stats=st)


# --------------------------------------------------------------------------- steady state


_STATIC_CACHE: dict = {}


def static_balance(plant: b2d.Params, hw: HardwareParams, chain: Chain, balance: Callable,
                   model: b2d.Params, command, q_guess, iters: int = 30) -> jax.Array:
    """The rest configuration q* that the closed loop can hold, from the static balance.

    At rest the passive joint carries no torque, so the *true* CoM must be above it:
    ``X(q*) = 0`` (3.3). The second condition depends on the actuator. With a torque source
    the knee torque the controller computes from its readings ``q_hat = measure(q*)`` (velocities
    zero) must hold the true gravity load: ``tau(q_hat, 0) = c5 g cos(q1* + q2*)`` (3.2). With
    the motor and velocity servo the servo's integral supplies any torque, and rest instead
    needs ``v_d`` constant, i.e. zero desired acceleration from the estimated model:
    ``ddq2_model(q_hat, 0, tau(q_hat, 0)) = 0``. Solved by ``iters`` Newton steps (quantisation
    is left out: it only adds a limit cycle of a count or so around q*). The jitted solver is
    cached per (balance law, model, chain), so repeated calls with other plants, biases or
    commands do not recompile.
    """
    cmd = command(0.0) if callable(command) else command
    key = (id(balance), id(model), chain, iters)
    if key not in _STATIC_CACHE:
        no_q = chain.replace(quantise=False)

        def solve(plant, hw, cmd, q):
            def resid(q):
                qm = measure(hw, no_q, q)
                st = b2d.State(q=qm, dq=jnp.zeros(2, q.dtype))
                tau = balance(0.0, st, cmd)
                x = b2d.com_offset(plant, q)
                if chain.motor:
                    r2 = b2d.dynamics(model, st, tau).dq[1]
                else:
                    k = b2d.coefficients(plant)
                    r2 = tau - k.c5 * plant.g * jnp.cos(q[0] + q[1])
                return jnp.stack([x, r2])

            def newton(_, q):
                return q - jnp.linalg.solve(jax.jacfwd(resid)(q), resid(q))

            return lax.fori_loop(0, iters, newton, q)

        _STATIC_CACHE[key] = (balance, model, jax.jit(solve))
    fn = _STATIC_CACHE[key][2]
    q = jnp.asarray(q_guess, dtype=jnp.result_type(float))
    f = lambda x: jnp.asarray(x, dtype=q.dtype)  # noqa: E731
    return fn(jax.tree_util.tree_map(f, plant), hw, jax.tree_util.tree_map(f, cmd), q)
