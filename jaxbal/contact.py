"""Compliant contact: normal-force laws, the pre-sliding friction law, and stiffness from materials.

Everything in this module is a pure, traceable function of arrays (chapter 2 of the thesis).

Normal force (``z`` is the penetration of the undeformed bodies, ``zdot`` its rate; ``z <= 0``
means no contact):

* :func:`normal_force_general` — the general form (2.1) ``F = kappa z^n + lambda z^p zdot^q``;
* :func:`normal_force_new` — the new law (2.16) ``F = K_n z^{3/2} + D_n z^{1/2} zdot``, evaluated
  with the implementation rule (2.22) ``F = max(0, sqrt(z) (K_n z + D_n zdot))`` (no sticky force);
* :func:`normal_force_hunt_crossley` — Hunt–Crossley (2.2) ``F = K z^{3/2} + lambda z^{3/2} zdot``;
* :func:`normal_force_linear` — the linear spring–damper ((2.1) with n = q = 1, p = 0).

``clamp=True`` applies the rule of (2.22) (the force is never negative) to every law;
``clamp=False`` lets the damping term pull (the classical "sticky" Kelvin–Voigt model), but the
force is still zero for ``z <= 0``. Fractional powers use the *double-where* guard
(:func:`safe_pow`), so that the force **and its gradients** are finite at ``z <= 0`` and at
``z == 0`` exactly.

Tangential force with pre-sliding (2.23)–(2.30), after Featherstone's RBDA §11.8 ground model.
The ground's tangential deformation ``u`` at the contact point is a state variable. With
``F_n`` the normal force, ``V`` the tangential velocity of the body's contact point,
``k = K_t sqrt(z)`` and ``b = D_t sqrt(z)``:

* stick force (2.26): ``f_stick = -k u - b V``;
* stick (``|f_stick| <= mu F_n``): ``F_f = f_stick`` and the ground moves with the body,
  ``du/dt = V``;
* slip (``|f_stick| > mu F_n``): ``F_f = s f_stick`` with ``s = mu F_n / |f_stick|`` (2.29), and
  ``u`` moves at the rate that keeps the spring–damper force on the cone,
  ``-k u - b du/dt = F_f``, i.e. ``du/dt = s V - (1 - s) (K_t / D_t) u`` (no division by ``z``);
* no contact (``F_n = 0``): ``F_f = 0`` and the ground recovers exponentially,
  ``du/dt = -(K_t / D_t) u`` (the ``s = 0`` limit of the slip rate, as in RBDA's model).

So with ``s = 1`` (stick), ``0 < s < 1`` (slip) and ``s = 0`` (no contact) one formula covers
every case: ``F_f = s f_stick``, ``du/dt = s V - (1 - s)(K_t/D_t) u``; force and rate are
continuous across stick/slip. ``D_t > 0`` is required. The norm ``|f_stick|`` is guarded the same
way as the powers, so ``f_stick = 0`` gives no NaN (values or gradients).

:func:`friction_2d` takes tangent-plane 2-vectors (3D contact, e.g. the rolling sphere);
:func:`friction_1d` takes scalars (planar contact, e.g. the hopper's foot, (4.7)–(4.8));
:func:`ground_contact_3d` / :func:`ground_contact_planar` combine the normal law (2.22) with them.

Stiffness from materials: :func:`effective_modulus` (2.18), :func:`equivalent_radius` (2.21),
:func:`hertz_stiffness` (2.17), :func:`tangential_stiffness` (2.27); ``D_t = D_n`` (2.28).
Material constants come from ``jaxbal/configs/materials.toml`` via :func:`load_materials`.
"""

from __future__ import annotations

import math
from pathlib import Path
from typing import Mapping, NamedTuple

import jax
import jax.numpy as jnp
from jax.custom_derivatives import SymbolicZero

from jaxbal._fusion import keep
from jaxbal.config import ConfigError, Field, read_toml, validate_table

__all__ = [
    "LAWS",
    "safe_pow",
    "safe_norm",
    "soft_root",
    "onset_weight",
    "normal_force_general",
    "normal_force_new",
    "normal_force_hunt_crossley",
    "normal_force_linear",
    "normal_force",
    "elastic_exponent",
    "ContactParams",
    "contact_params",
    "friction_2d",
    "sticking",
    "friction_1d",
    "ground_contact_3d",
    "ground_contact_planar",
    "PlanarPartials",
    "planar_partials",
    "constants_tangent",
    "zero_if_symbolic",
    "Material",
    "MATERIAL_SCHEMA",
    "load_materials",
    "get_material",
    "effective_modulus",
    "equivalent_radius",
    "hertz_stiffness",
    "tangential_stiffness",
    "pair_stiffness",
    "sphere_mass",
    "effective_mass",
]

#: Names of the normal-force laws accepted by :func:`normal_force` (static choices).
LAWS = ("new", "hunt-crossley", "linear")


# --------------------------------------------------------------------------------------------
# guarded elementary functions
# --------------------------------------------------------------------------------------------


def safe_pow(z, p):
    """``z**p`` for ``z > 0`` and ``0`` for ``z <= 0``, with finite gradients everywhere.

    The double-where trick: the power is evaluated on ``where(z > 0, z, 1)`` so that neither the
    value nor the derivative of the untaken branch can be ``inf``/``NaN`` (a single ``where``
    would still propagate ``0 * inf = NaN`` into the gradient at ``z = 0``). ``p = 0`` gives the
    indicator of ``z > 0``.
    """
    z = jnp.asarray(z)
    pos = z > 0
    zs = jnp.where(pos, z, jnp.ones_like(z))
    return jnp.where(pos, zs**p, jnp.zeros_like(zs))


def soft_root(z, eps=0.0):
    """``z^(1/2)`` of the contact laws, optionally regularised at touch-down.

    ``eps = 0``: :func:`safe_pow` ``(z, 1/2)``. ``eps > 0``: ``z / sqrt(z + eps)`` for ``z > 0``
    (0 otherwise), which equals ``sqrt(z) (1 - eps / (2 z) + ...)`` in the bulk of a contact but
    has the finite slope ``1 / sqrt(eps)`` at ``z = 0`` instead of the infinite one of
    ``sqrt(z)``: a fixed-step integrator then no longer leaves a square-root cusp in the result
    each time an impact moves past a stage of the step (the cusps make the result's exact
    derivative miss its slope; docs/hopper.md).
    """
    z, eps = jnp.asarray(z), jnp.asarray(eps)
    pos = z > 0
    zs = jnp.where(pos, z, jnp.ones_like(z))
    # one formula for both cases (z / sqrt(z) is sqrt(z) to rounding): a single square root,
    # and no branch on eps, which is a traced leaf when the contact constants are swept
    return jnp.where(pos, zs / jnp.sqrt(zs + eps), jnp.zeros_like(zs))


def safe_norm(x, axis=-1):
    """Euclidean norm over ``axis`` whose gradient is finite (zero) at ``x = 0``."""
    x = jnp.asarray(x)
    sq = jnp.sum(x * x, axis=axis)
    pos = sq > 0
    sq_s = jnp.where(pos, sq, jnp.ones_like(sq))
    return jnp.where(pos, jnp.sqrt(sq_s), jnp.zeros_like(sq))


def _clamp(f, clamp: bool):
    return jnp.maximum(f, 0.0) if clamp else f


# --------------------------------------------------------------------------------------------
# normal-force laws
# --------------------------------------------------------------------------------------------


def normal_force_general(z, zdot, kappa, lam, n: float, p: float, q: int = 1, clamp: bool = True):
    """General compliant law (2.1): ``F = kappa z^n + lambda z^p zdot^q`` for ``z > 0``, else 0.

    ``n``, ``p`` and ``q`` are static (``q`` a non-negative integer, so that ``zdot^q`` is defined
    for ``zdot < 0``). With ``clamp`` the result is ``max(0, F)`` as in (2.22).
    """
    if not (isinstance(q, int) and q >= 0):
        raise ValueError(f"q must be a non-negative integer, got {q!r}")
    zdot = jnp.asarray(zdot)
    f = kappa * safe_pow(z, n) + lam * safe_pow(z, p) * zdot**q
    # for p = 0 safe_pow is the contact indicator, so the damping also vanishes at z <= 0
    return _clamp(f, clamp)


def normal_force_new(z, zdot, kn, dn, clamp: bool = True, root_eps=0.0):
    """The new law (2.16) with the implementation rule (2.22).

    ``F_n = max(0, sqrt(z) (K_n z + D_n zdot))`` for ``z > 0`` and ``0`` for ``z <= 0``;
    with ``root_eps > 0`` the factor ``sqrt(z)`` is :func:`soft_root` ``(z, root_eps)``.
    """
    return _clamp(soft_root(z, root_eps) * (kn * jnp.maximum(z, 0.0) + dn * zdot), clamp)


def normal_force_hunt_crossley(z, zdot, k, lam, clamp: bool = True):
    """Hunt–Crossley (2.2): ``F = K z^{3/2} + lambda z^{3/2} zdot`` (clamped at 0 if ``clamp``)."""
    return _clamp(safe_pow(z, 1.5) * (k + lam * zdot), clamp)


def normal_force_linear(z, zdot, k, d, clamp: bool = True):
    """Linear spring–damper ((2.1) with n = q = 1, p = 0): ``F = K z + D zdot`` for ``z > 0``.

    With ``clamp=False`` this is the Kelvin–Voigt model whose coefficient of restitution has the
    closed form ``exp(-zeta pi / sqrt(1 - zeta^2))``. The force jumps to ``D zdot`` at touch
    down; ``z == 0`` with ``zdot > 0`` counts as contact.
    """
    z, zdot = jnp.asarray(z), jnp.asarray(zdot)
    # z = 0 moving inwards counts as contact (the right limit), so that an impact that starts
    # at z = 0 feels D zdot at once
    ind = jnp.where((z > 0) | ((z == 0) & (zdot > 0)), 1.0, 0.0)
    return _clamp(ind * (k * jnp.maximum(z, 0.0) + d * zdot), clamp)


def normal_force(law: str, z, zdot, k, d, clamp: bool = True):
    """Dispatch on the static law name (one of :data:`LAWS`); ``d`` is D_n, lambda or D."""
    if law == "new":
        return normal_force_new(z, zdot, k, d, clamp)
    if law == "hunt-crossley":
        return normal_force_hunt_crossley(z, zdot, k, d, clamp)
    if law == "linear":
        return normal_force_linear(z, zdot, k, d, clamp)
    raise ValueError(f"unknown contact law {law!r} (known: {', '.join(LAWS)})")


def elastic_exponent(law: str) -> float:
    """Exponent ``n`` of the elastic term ``K z^n`` of a law (3/2 for Hertzian laws, 1 linear)."""
    if law not in LAWS:
        raise ValueError(f"unknown contact law {law!r} (known: {', '.join(LAWS)})")
    return 1.0 if law == "linear" else 1.5


# --------------------------------------------------------------------------------------------
# tangential law with pre-sliding
# --------------------------------------------------------------------------------------------


class ContactParams(NamedTuple):
    """Constants of the 3D/planar ground contact (every field an array leaf).

    Attributes:
        kn: normal stiffness K_n (N/m^{3/2}), (2.17).
        dn: normal damping D_n (N s/m^{3/2}).
        kt: tangential stiffness K_t (N/m^{3/2}), 1.5 K_n by (2.27).
        dt: tangential damping D_t (N s/m^{3/2}), D_n by (2.28); must be > 0.
        mu: coefficient of friction.
        onset: penetration (m) over which the ground's deformation rate blends in at touch-down
            (see :func:`friction_2d`); 0 (the default) is the law (2.30) exactly.
        root_eps: regularisation length (m) of the factor ``z^(1/2)`` of (2.16) and (2.26)
            (:func:`soft_root`); 0 (the default) is the exact square root.
    """

    kn: float
    dn: float
    kt: float
    dt: float
    mu: float
    onset: float = 0.0
    root_eps: float = 0.0


def contact_params(kn, dn, mu, kt=None, dt=None) -> ContactParams:
    """:class:`ContactParams` with ``K_t = 1.5 K_n`` (2.27) and ``D_t = D_n`` (2.28) by default.

    E.g. the hopper of chapter 4: ``contact_params(8.5e6, 3.1e5, 0.4)`` gives
    ``K_t = 12.75e6`` and ``D_t = 3.1e5``.
    """
    return ContactParams(kn=kn, dn=dn, kt=tangential_stiffness(kn) if kt is None else kt,
                         dt=dn if dt is None else dt, mu=mu)


def onset_weight(z, onset):
    """C^1 ramp ``w = 3r^2 - 2r^3``, ``r = clip(z / onset, 0, 1)``; ``w = 1`` for ``onset = 0``."""
    z, onset = jnp.asarray(z), jnp.asarray(onset)
    on = onset > 0
    r = jnp.clip(z / jnp.where(on, onset, 1.0), 0.0, 1.0)
    return jnp.where(on, r * r * (3.0 - 2.0 * r), 1.0)


def _stick_force(z, v, u, kt, dt, vector: bool, root_eps=0.0):
    """The stick force (2.26) ``-sqrt(z) (K_t u + D_t V)`` and its magnitude."""
    sz = soft_root(z, root_eps)
    ex = (lambda a: jnp.asarray(a)[..., None]) if vector else (lambda a: a)
    f_stick = -ex(sz) * (ex(kt) * u + ex(dt) * v)
    return f_stick, (safe_norm(f_stick) if vector else jnp.abs(f_stick))


def sticking(z, v_t, u, f_n, kt, dt, mu, root_eps=0.0):
    """Where a 3D contact sticks: in contact (``f_n > 0``) with the stick force (2.26) inside
    the friction cone, ``|f_stick| <= mu f_n``, so that (2.30) gives ``F_f = f_stick``.

    Arguments as for :func:`friction_2d` (tangent 2-vectors ``v_t``, ``u`` on the last axis).
    """
    _, mag = _stick_force(z, jnp.asarray(v_t), jnp.asarray(u), kt, dt, True, root_eps)
    return (f_n > 0) & (mag <= mu * f_n)


def _friction(z, v, u, f_n, kt, dt, mu, vector: bool, onset=0.0, root_eps=0.0):
    ex = (lambda a: jnp.asarray(a)[..., None]) if vector else (lambda a: a)
    f_stick, mag = _stick_force(z, v, u, kt, dt, vector, root_eps)  # (2.26)
    limit = mu * f_n
    in_contact = f_n > 0
    slipping = mag > limit  # only evaluated as a ratio when this holds: no division by zero
    mag_s = jnp.where(slipping, mag, jnp.ones_like(mag))
    ratio = jnp.where(slipping, limit / mag_s, jnp.ones_like(mag))  # (2.29)
    s = jnp.where(in_contact, ratio, jnp.zeros_like(ratio))  # (2.30) and loss of contact
    f_t = ex(s) * f_stick
    # the deformation rate switches from recovery to (2.30) over the first ``onset`` of
    # penetration (f_t itself is continuous at z = 0 already: both f_stick and mu f_n ~ sqrt(z))
    sw = s * onset_weight(z, onset)
    du = ex(sw) * v - (1.0 - ex(sw)) * ex(kt / dt) * u
    return f_t, du


def friction_2d(z, v_t, u, f_n, kt, dt, mu, onset=0.0, root_eps=0.0):
    """Tangential force on the body and ``du/dt`` for a 3D contact (tangent-plane 2-vectors).

    Args:
        z: penetration (m); ``z <= 0`` means no contact.
        v_t: tangential velocity of the body's contact point, shape ``(..., 2)`` (m/s).
        u: tangential deformation of the ground at the contact point, shape ``(..., 2)`` (m).
        f_n: normal force (N), e.g. from :func:`normal_force_new`.
        kt, dt: K_t and D_t (2.26)–(2.28); ``dt > 0``.
        mu: coefficient of friction.
        onset: penetration (m) over which ``du/dt`` blends from ground recovery to (2.30) at
            touch-down (0: a switch, the thesis's law).
        root_eps: regularisation of the ``sqrt(z)`` of (2.26) (:func:`soft_root`; 0: exact).

    Returns:
        ``(f_t, du_dt)``: the friction force on the body (2.30), and the rate of ``u``
        (``V`` in stick, the on-cone rate in slip, ground recovery out of contact).

    Why ``onset``: at touch-down ``f_stick`` and ``mu f_n`` both grow like ``sqrt(z)``, so
    the slip ratio (2.29) and with it ``du/dt`` jump from the recovery rate to ``s V`` with
    ``s`` of order ``mu zdot / |V|``. A fixed-step integrator turns that jump into a tiny
    step in the result each time an impact moves past a stage of the step, so the result is
    a fine staircase in the initial state: its exact derivative (the one autodiff computes)
    sees the flat treads, not the slope. Blending the rate in over a penetration the step
    resolves (``onset >~ zdot h``) makes the right-hand side continuous and the derivative
    agree with finite differences (``tests/test_hopper_hop.py``); ``f_t`` is unchanged.
    """
    return _friction(z, jnp.asarray(v_t), jnp.asarray(u), f_n, kt, dt, mu, True, onset,
                     root_eps)


def friction_1d(z, v_t, u, f_n, kt, dt, mu, onset=0.0, root_eps=0.0):
    """Planar (1D) version of :func:`friction_2d`: scalars ``v_t`` and ``u``, as in (4.8)."""
    return _friction(z, jnp.asarray(v_t), jnp.asarray(u), f_n, kt, dt, mu, False, onset,
                     root_eps)


def ground_contact_3d(p: ContactParams, z, zdot, v_t, u):
    """Normal (2.22) and friction (2.30) forces of a 3D point contact, and ``du/dt``.

    Returns:
        ``(f_n, f_t, du_dt)`` with ``f_n`` a scalar, ``f_t`` and ``du_dt`` tangent 2-vectors.
    """
    f_n = normal_force_new(z, zdot, p.kn, p.dn, root_eps=p.root_eps)
    f_t, du = friction_2d(z, v_t, u, f_n, p.kt, p.dt, p.mu, p.onset, p.root_eps)
    return f_n, f_t, du


def _planar_contact(p: ContactParams, z, zdot, v_t, u):
    f_n = normal_force_new(z, zdot, p.kn, p.dn, root_eps=p.root_eps)
    f_t, du = friction_1d(z, v_t, u, f_n, p.kt, p.dt, p.mu, p.onset, p.root_eps)
    return f_n, f_t, du


@jax.custom_jvp
def ground_contact_planar(p: ContactParams, z, zdot, v_t, u):
    """Planar contact (4.7)–(4.8): scalar tangential velocity, deformation and force.

    ``z`` is the penetration (``-y`` of the hopper's foot in (4.7)), ``zdot`` its rate.
    Returns ``(f_n, f_t, du_dt)``: (2.22) with (2.16), and (2.26)–(2.30) as in
    :func:`friction_1d`.

    Its derivative with respect to ``(z, zdot, v_t, u)`` is written out (a custom JVP): the
    same derivative that automatic differentiation gives through the guards of the laws, but
    as a few products of shared terms, so that forward-mode tangents (e.g. ``jax.jacfwd`` over a
    hop) cost little more than the force itself. Derivatives with respect to the contact
    constants ``p`` are left to automatic differentiation.
    """
    return _planar_contact(p, z, zdot, v_t, u)


class PlanarPartials(NamedTuple):
    """Partial derivatives of the planar contact law (4.7)-(4.8) with respect to the state
    ``(z, zdot, v_t, u)`` at one point, named ``<output>_<input>``: the normal force
    ``fn_z``, ``fn_zd`` (it depends on neither ``v_t`` nor ``u``), the friction force ``ft_*``
    and the deformation rate ``du_*``."""

    fn_z: jax.Array
    fn_zd: jax.Array
    ft_z: jax.Array
    ft_zd: jax.Array
    ft_v: jax.Array
    ft_u: jax.Array
    du_z: jax.Array
    du_zd: jax.Array
    du_v: jax.Array
    du_u: jax.Array


def planar_partials(p: ContactParams, z, zd, v, u, anchor=None):
    """``(f_n, f_t, du_dt)`` of :func:`ground_contact_planar` and their partial derivatives
    (:class:`PlanarPartials`) with respect to ``(z, zdot, v_t, u)``.

    The derivatives are those of the laws as implemented, guards included: (2.16)'s soft root
    ``s(z) = z / sqrt(z + eps)`` and its derivative ``(z + 2 eps) / (2 (z + eps)^(3/2))``,
    the clamp (2.22) (no force, no derivative, while the law pulls), the slip ratio (2.29)
    ``s = mu f_n / |f_stick|`` on the cone (``s = 1`` in stick, 0 out of contact) and the
    onset blend ``w(z)`` of the deformation rate.

    With an ``anchor`` (:func:`jaxbal._fusion.keep`) the law's shared terms (the normal force,
    the soft root and its derivative, the slip ratio, its ``1 / |f_stick|`` and the onset
    weight) are kept in one buffer, from which every output is a few products: XLA's CPU code
    otherwise evaluates the law again for every kernel that reads one of the outputs.
    """
    z, zd, v, u = (jnp.asarray(a) for a in (z, zd, v, u))
    kn, dn, kt, dt, mu, eps = p.kn, p.dn, p.kt, p.dt, p.mu, p.root_eps
    pos = z > 0
    zs = jnp.where(pos, z, jnp.ones_like(z))
    den = zs + eps
    rt = jnp.sqrt(den)
    sz = jnp.where(pos, zs / rt, 0.0)                                  # soft_root (2.16)
    dsz = jnp.where(pos, (zs + 2.0 * eps) / (2.0 * den * rt), 0.0)    # its d/dz
    zp = jnp.maximum(z, 0.0)
    stiff = kn * zp + dn * zd
    raw = sz * stiff
    pressing = raw > 0
    f_n = jnp.where(pressing, raw, 0.0)                                # (2.22)
    spring = kt * u + dt * v
    f_stick = -sz * spring                                             # (2.26)
    mag = jnp.abs(f_stick)
    limit = mu * f_n
    in_contact = f_n > 0
    slipping = in_contact & (mag > limit)
    mag_s = jnp.where(slipping, mag, 1.0)
    s = jnp.where(slipping, limit / mag_s, jnp.where(in_contact, 1.0, 0.0))  # (2.29)-(2.30)
    on = jnp.asarray(p.onset) > 0
    onset_s = jnp.where(on, p.onset, 1.0)
    r_raw = z / onset_s
    r = jnp.clip(r_raw, 0.0, 1.0)
    w = jnp.where(on, r * r * (3.0 - 2.0 * r), 1.0)
    dw = jnp.where(on & (r_raw > 0) & (r_raw < 1), 6.0 * r * (1.0 - r) / onset_s, 0.0)
    sig = jnp.where(slipping, 1.0 / mag_s, 0.0)
    if anchor is not None:
        f_n, sz, dsz, s, sig, w, dw = keep((f_n, sz, dsz, s, sig, w, dw), anchor)
        pressing = f_n > 0
        f_stick = -sz * spring
    sw = s * w
    ratio_kd = kt / dt
    f_t = s * f_stick
    du = sw * v - (1.0 - sw) * ratio_kd * u
    # partials: f_n; the stick force f_s = -s(z) (K_t u + D_t v); the slip ratio s (on the
    # cone s = mu f_n / |f_s|, ds = (mu df_n - s sign(f_s) df_s) / |f_s|); f_t = s f_s;
    # du = s w v - (1 - s w) (K_t / D_t) u
    fn_z = jnp.where(pressing, dsz * stiff + sz * kn * pos, 0.0)
    fn_zd = jnp.where(pressing, sz * dn, 0.0)
    fs_z, fs_v, fs_u = -dsz * spring, -sz * dt, -sz * kt
    ss = s * jnp.sign(f_stick)
    s_z = sig * (mu * fn_z - ss * fs_z)
    s_zd = sig * (mu * fn_zd)
    s_v = -sig * ss * fs_v
    s_u = -sig * ss * fs_u
    a = v + ratio_kd * u
    sw_z = s_z * w + s * dw
    parts = PlanarPartials(
        fn_z=fn_z, fn_zd=fn_zd,
        ft_z=s_z * f_stick + s * fs_z, ft_zd=s_zd * f_stick,
        ft_v=s_v * f_stick + s * fs_v, ft_u=s_u * f_stick + s * fs_u,
        du_z=sw_z * a, du_zd=s_zd * w * a, du_v=s_v * w * a + sw,
        du_u=s_u * w * a - (1.0 - sw) * ratio_kd)
    return (f_n, f_t, du), parts


def _ground_contact_planar_jvp(primals, tangents):
    p, z, zd, v, u = primals
    tp, tz, tzd, tv, tu = tangents
    z, zd, v, u = (jnp.asarray(a) for a in (z, zd, v, u))
    out, d = planar_partials(p, z, zd, v, u)

    # --- tangents (directional derivatives) with respect to the state
    tz, tzd, tv, tu = (zero_if_symbolic(t, z) for t in (tz, tzd, tv, tu))
    t_out = (d.fn_z * tz + d.fn_zd * tzd,
             d.ft_z * tz + d.ft_zd * tzd + d.ft_v * tv + d.ft_u * tu,
             d.du_z * tz + d.du_zd * tzd + d.du_v * tv + d.du_u * tu)
    t_p = constants_tangent(lambda q: _planar_contact(q, z, zd, v, u), p, tp)
    if t_p is not None:
        t_out = tuple(a + b for a, b in zip(t_out, t_p, strict=True))
    return out, t_out


def zero_if_symbolic(t, like):
    """A custom JVP rule's tangent ``t``, or zeros like ``like`` where it is a symbolic zero."""
    return jnp.zeros_like(like) if type(t) is SymbolicZero else t


def constants_tangent(f, p, tp):
    """For a custom JVP's rule: ``jax.jvp(f, (p,), (tp,))[1]``, the tangent of ``f(p)`` along
    the tangent ``tp`` of the constants ``p`` (automatic differentiation), or ``None`` when
    every leaf of ``tp`` is a symbolic zero (the constants are not differentiated); the
    symbolic zeros among the others become zeros of their leaves' shapes."""
    def is_zero(t):
        return type(t) is SymbolicZero

    if all(is_zero(t) for t in jax.tree_util.tree_leaves(tp, is_leaf=is_zero)):
        return None
    tp = jax.tree_util.tree_map(
        lambda t, x: zero_if_symbolic(t, jnp.asarray(x, dtype=jnp.result_type(float))), tp, p,
        is_leaf=is_zero)
    return jax.jvp(f, (p,), (tp,))[1]


ground_contact_planar.defjvp(_ground_contact_planar_jvp, symbolic_zeros=True)


# --------------------------------------------------------------------------------------------
# materials and stiffness
# --------------------------------------------------------------------------------------------


class Material(NamedTuple):
    """Elastic constants of one material (from ``jaxbal/configs/materials.toml``)."""

    name: str
    E: float  # Young's modulus, Pa
    nu: float  # Poisson's ratio
    rho: float  # density, kg/m^3
    source: str


#: Fields of a ``[contact]`` table of a robot's parameter file (:class:`ContactParams`);
#: ``onset`` and ``root_eps`` are optional (default 0).
CONTACT_SCHEMA = {
    "kn": Field("positive", "normal stiffness K_n, N/m^1.5"),
    "kt": Field("positive", "tangential stiffness K_t, N/m^1.5"),
    "dn": Field("positive", "normal damping D_n, N s/m^1.5"),
    "dt": Field("positive", "tangential damping D_t, N s/m^1.5"),
    "mu": Field("positive", "coefficient of friction"),
    "onset": Field("nonnegative", "penetration over which the ground deformation rate blends "
                   "in at touch-down, m (0: the switch of (2.30))"),
    "root_eps": Field("nonnegative", "regularisation of the sqrt(z) of (2.16) and (2.26), "
                      "(4.7)-(4.8) in the plane, m (0: exact)"),
}
CONTACT_OPTIONAL = {"onset": 0.0, "root_eps": 0.0}

MATERIAL_SCHEMA = {
    "E": Field("positive", "Young's modulus, Pa"),
    "nu": Field("nonnegative", "Poisson's ratio"),
    "rho": Field("positive", "density, kg/m^3"),
}


def load_materials(path: str | Path = "materials") -> dict[str, Material]:
    """Read every ``[name]`` table of a materials file (default ``jaxbal/configs/materials.toml``).

    Each table needs ``E``, ``nu`` (< 0.5), ``rho`` and a non-empty ``source`` string.

    Raises:
        ConfigError: naming the file, the table, the field and its value.
    """
    data = read_toml(path)
    out: dict[str, Material] = {}
    for name, table in data.items():
        where = f"{path} [{name}]"
        if not isinstance(table, Mapping):
            raise ConfigError(f"{path}: top-level field '{name}' = {table!r} is not a table")
        source = table.get("source")
        if not isinstance(source, str) or not source.strip():
            raise ConfigError(f"{where}: field 'source' must be a non-empty string citing the "
                              f"values, got {source!r}")
        vals = validate_table({k: v for k, v in table.items() if k != "source"},
                              MATERIAL_SCHEMA, where)
        if not vals["nu"] < 0.5:
            raise ConfigError(f"{where}: field 'nu' must be below 0.5, got {table['nu']!r}")
        out[name] = Material(name=name, E=vals["E"], nu=vals["nu"], rho=vals["rho"],
                             source=source.strip())
    if not out:
        raise ConfigError(f"{path}: no material tables")
    return out


def get_material(name: str, materials: Mapping[str, Material] | None = None) -> Material:
    """Look a material up by name; an unknown name raises an error listing the known ones."""
    mats = load_materials() if materials is None else materials
    key = name.strip().lower()
    if key not in mats:
        raise ConfigError(f"unknown material {name!r} (known materials: {', '.join(mats)})")
    return mats[key]


def effective_modulus(E1, nu1, E2, nu2):
    """E* of (2.18): ``1/E* = (1 - nu1^2)/E1 + (1 - nu2^2)/E2``."""
    return 1.0 / ((1.0 - nu1**2) / E1 + (1.0 - nu2**2) / E2)


def equivalent_radius(R1, R2=math.inf):
    """Equivalent radius (2.21): ``1/R = 1/R1 + 1/R2`` (``R2 = inf`` for a flat plate)."""
    return 1.0 / (1.0 / R1 + 1.0 / R2)


def hertz_stiffness(E_star, R):
    """K_n of (2.17): ``K_n = (4/3) E* sqrt(R)``."""
    return (4.0 / 3.0) * E_star * jnp.sqrt(R)


def tangential_stiffness(kn):
    """K_t of (2.27): ``K_t = (3/2) K_n``."""
    return 1.5 * kn


def pair_stiffness(m1: Material, m2: Material, R1: float, R2: float = math.inf) -> float:
    """K_n of a sphere of ``m1`` (radius ``R1``) on a sphere of ``m2`` (``R2``; inf: a plate)."""
    e_star = effective_modulus(m1.E, m1.nu, m2.E, m2.nu)
    return float((4.0 / 3.0) * e_star * math.sqrt(equivalent_radius(R1, R2)))


def sphere_mass(mat: Material, R: float) -> float:
    """Mass of a solid sphere of radius ``R`` made of ``mat``."""
    return mat.rho * 4.0 / 3.0 * math.pi * R**3


def effective_mass(m1: float, m2: float = math.inf) -> float:
    """Reduced mass ``m1 m2 / (m1 + m2)`` of a two-body impact (``m2 = inf``: a fixed plate)."""
    if math.isinf(m2):
        return m1
    return m1 * m2 / (m1 + m2)
