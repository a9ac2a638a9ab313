"""Linearisation of closed loops: characteristic polynomials as affine functions of the gains.

The stability analysis of §3.3 linearises the closed loop ``d eta/dt = h(eta)`` about a balanced
configuration, ``A = dh/d eta``, and reads the gains off the characteristic polynomial of ``A``
(3.13). For a single-input robot ``dx/dt = F(x) + G(x) tau`` under a control law that is linear in
its gains, ``tau = tau0(x) + sum_i k_i phi_i(x)`` with every ``phi_i`` zero at the equilibrium
(true of (3.12) and (3.42): ``X``, ``dX``, ``L``, ``q2d - q2`` all vanish at a balance), the
Jacobian is ``A(k) = A0 + G (sum_i k_i grad phi_i)^T``: a rank-one update that is affine in ``k``.
Its characteristic polynomial is then affine in ``k`` too
(``det(lam I - A0 - G v^T) = det(lam I - A0) - v^T adj(lam I - A0) G``), so

    charpoly(lam; k) = constant(lam) + sum_i k_i per_gain_i(lam)

exactly. :func:`affine_charpoly` computes that split for *any* robot/controller pair given as a
vector field ``f(x, k)`` (flat state, gain vector), with ``jax.jacfwd``; :func:`place_poles`
solves the resulting linear system for the gains that give chosen closed-loop poles, the
generalisation of (3.30)–(3.32). Helpers for the robots of the library:
:func:`jaxbal.control.momentum.balancer2d_charpoly` (the plain balancer under (3.12)) and
:func:`jaxbal.control.curved_foot.charpoly_terms` (curved-foot balancers under (3.42)).

Coefficients are those of the *monic* polynomial, highest power first (``lam^n … lam^0``), and
are computed with the Faddeev–LeVerrier recursion (exact arithmetic on the matrix; no
eigenvalues, which are ill-conditioned for the repeated poles of (3.31): an n-fold eigenvalue is
only determined to ~eps^(1/n), its polynomial's coefficients to ~eps).

For a linear model ``(A, B)`` given as matrices (the baselines of §3.6.2 design on one),
:func:`controllability_matrix` and :func:`ackermann` give the controllability matrix
``[B, AB, ..., A^(n-1) B]`` and Ackermann's single-input pole placement.
"""

from __future__ import annotations

from typing import Callable, NamedTuple, Sequence

import jax
import jax.numpy as jnp
import numpy as np

__all__ = [
    "AffineCharpoly",
    "ackermann",
    "charpoly_coeffs",
    "controllability_matrix",
    "poly_from_roots",
    "jacobian",
    "linearise",
    "controllability_sv",
    "affine_charpoly",
    "evaluate",
    "place_poles",
    "BALANCER_GAINS",
]

#: Names (and order) of the gains of (3.12) and (3.42) in the gain vectors used here.
BALANCER_GAINS = ("kv", "kx", "kp", "ks")


class AffineCharpoly(NamedTuple):
    """Monic characteristic polynomial ``constant + sum_i k_i per_gain[i]``.

    Attributes:
        constant: (n+1,) coefficients of ``lam^n … lam^0`` with all gains zero.
        per_gain: (m, n+1) the coefficients multiplying each gain (leading entry 0).
        x_eq: (n,) the equilibrium the loop was linearised about.
    """

    constant: jax.Array
    per_gain: jax.Array
    x_eq: jax.Array


def charpoly_coeffs(a) -> jax.Array:
    """Coefficients of ``det(lam I - a)`` (monic, ``lam^n`` first), Faddeev–LeVerrier."""
    a = jnp.asarray(a)
    n = a.shape[-1]
    eye = jnp.eye(n, dtype=a.dtype)
    coeffs = [jnp.ones(a.shape[:-2], a.dtype)]
    m = jnp.zeros_like(a)
    c = coeffs[0]
    for k in range(1, n + 1):
        m = a @ m + c[..., None, None] * eye
        c = -jnp.trace(a @ m, axis1=-2, axis2=-1) / k
        coeffs.append(c)
    return jnp.stack(coeffs, -1)


def poly_from_roots(roots) -> jax.Array:
    """Monic polynomial with the given roots (real part; complex roots in conjugate pairs)."""
    roots = jnp.asarray(roots)
    c = jnp.ones((1,), roots.dtype)
    for r in roots:
        c = jnp.concatenate([c, jnp.zeros((1,), c.dtype)]) - r * jnp.concatenate(
            [jnp.zeros((1,), c.dtype), c])
    return jnp.real(c)


def controllability_matrix(A, B) -> jax.Array:
    """``[B, A B, ..., A^(n-1) B]`` (n x n m) of the linear model ``dx/dt = A x + B u``; full
    rank n if and only if the model is controllable (Kalman)."""
    A = jnp.asarray(A)
    n = A.shape[0]
    b = jnp.asarray(B).reshape(n, -1)
    return jnp.concatenate([jnp.linalg.matrix_power(A, k) @ b for k in range(n)], axis=1)


def ackermann(A, B, poles) -> jax.Array:
    """Ackermann's formula: the gain row ``K`` (1 x n) with ``eig(A - B K) = poles`` for a
    single-input ``(A, B)``: ``K = e_n^T C^-1 phi(A)``, ``C`` the controllability matrix and
    ``phi`` the monic polynomial with roots ``poles``."""
    A = jnp.asarray(A)
    n = A.shape[0]
    ctrb = controllability_matrix(A, B)
    coeffs = jnp.real(jnp.poly(jnp.asarray(poles)))  # s^n + a1 s^(n-1) + ... + an
    phi = sum(coeffs[k] * jnp.linalg.matrix_power(A, n - k) for k in range(n + 1))
    en = jnp.zeros((1, n), A.dtype).at[0, n - 1].set(1.0)
    return en @ jnp.linalg.solve(ctrb, phi)


def jacobian(f: Callable, x_eq, k) -> jax.Array:
    """``df/dx`` at ``x_eq`` for gains ``k`` (forward mode)."""
    return jax.jacfwd(lambda x: f(x, k))(x_eq)


def linearise(plant: Callable, x_eq, u_eq):
    """``(A, B)`` of ``dx/dt = plant(x, u)`` about ``(x_eq, u_eq)``: ``A = df/dx``,
    ``B = df/du`` (forward mode; ``B`` has the shape of ``f`` for a scalar input)."""
    return jax.jacfwd(plant, 0)(x_eq, u_eq), jax.jacfwd(plant, 1)(x_eq, u_eq)


def controllability_sv(A, B) -> jax.Array:
    """Smallest singular value of the controllability matrix with unit columns: 0 where the
    linear model is uncontrollable, and a scale-free measure of how nearly so it is (the
    columns ``A^k B`` carry different units)."""
    c = controllability_matrix(A, B)
    c = c / jnp.linalg.norm(c, axis=0, keepdims=True)
    return jnp.linalg.svd(c, compute_uv=False)[-1]


def affine_charpoly(f: Callable, x_eq, n_gains: int, check: bool = True) -> AffineCharpoly:
    """Split the closed-loop characteristic polynomial at ``x_eq`` into gain-free and per-gain
    parts.

    Args:
        f: the closed loop ``f(x, k) -> dx/dt`` on flat states ``x`` (n,) and gains ``k`` (m,),
            affine in ``k`` (a control law linear in its gains acting through the input).
        x_eq: the equilibrium (an equilibrium for every ``k``).
        n_gains: m.
        check: for concrete inputs, raise ``ValueError`` if ``x_eq`` is not an equilibrium
            (then the split would depend on where the loop is linearised).

    The charpoly of ``A(k)`` is evaluated at ``k = 0`` and ``k = e_i``; it is affine in ``k``
    because the gains enter ``A`` as a rank-one update (module docstring).
    """
    x_eq = jnp.asarray(x_eq, float)

    def split(x_eq):
        basis = jnp.concatenate([jnp.zeros((1, n_gains)), jnp.eye(n_gains)], 0)
        jacs = jax.vmap(lambda k: jacobian(f, x_eq, k))(basis)
        res = jax.vmap(lambda k: f(x_eq, k))(basis)
        return jax.vmap(charpoly_coeffs)(jacs), res, jacs

    if check and not isinstance(x_eq, jax.core.Tracer):
        polys, res, jacs = jax.jit(split)(x_eq)
        scale = 1.0 + float(jnp.max(jnp.abs(jacs)))
        err = float(jnp.max(jnp.abs(res)))
        if not np.isfinite(err) or err > 1e-8 * scale:
            raise ValueError(f"x = {np.asarray(x_eq)} is not an equilibrium of the closed loop "
                             f"(|f| = {err:.3g}): linearise about a balanced configuration")
    else:
        polys = split(x_eq)[0]
    return AffineCharpoly(constant=polys[0], per_gain=polys[1:] - polys[0], x_eq=x_eq)


def evaluate(ac: AffineCharpoly, k) -> jax.Array:
    """Coefficients of the closed-loop polynomial for gains ``k``."""
    return ac.constant + jnp.asarray(k) @ ac.per_gain


def place_poles(ac: AffineCharpoly, poles: Sequence, names: Sequence[str] | None = None,
                rcond: float = 1e-10) -> jax.Array:
    """Gains ``k`` giving the closed loop the characteristic roots ``poles``.

    Solves ``per_gain[:, 1:]^T k = target[1:] - constant[1:]`` (one equation per non-leading
    coefficient). For the plain balancer this reproduces (3.30)–(3.32); for four poles at
    ``-p`` it matches the charpoly to ``(lam + p)^4`` (3.31). Raises ``ValueError`` (concrete
    inputs) if a pole is not in the open left half plane or if the system is singular: then the
    gains cannot place every pole (the robot is uncontrollable or neutrally balanced there, the
    analogue of (3.18)).
    """
    poles_np = None
    try:
        poles_np = np.asarray(poles, complex)
    except (TypeError, jax.errors.TracerArrayConversionError):
        pass
    n = ac.constant.shape[-1] - 1
    if poles_np is not None:
        if poles_np.shape != (n,):
            raise ValueError(f"need exactly {n} closed-loop poles, got {poles_np.size}: "
                             f"{poles_np}")
        if np.any(~np.isfinite(poles_np)) or np.any(poles_np.real >= 0):
            raise ValueError(f"closed-loop poles must be finite and in the open left half plane "
                             f"(Routh-Hurwitz), got {poles_np}")
    target = poly_from_roots(jnp.asarray(poles))
    mat = ac.per_gain[:, 1:].T
    rhs = target[1:] - ac.constant[1:]
    if not isinstance(mat, jax.core.Tracer):
        m = np.asarray(mat)
        norms = np.max(np.abs(m), axis=0, keepdims=True)
        if np.all(np.isfinite(m)) and np.all(norms > 0):
            sv = np.linalg.svd(m / norms, compute_uv=False)  # column scaling: gains' units
        else:
            sv = np.zeros(m.shape[-1])
        if not np.all(np.isfinite(sv)) or sv[-1] <= rcond * sv[0]:
            which = "" if names is None else f" (gains {', '.join(names)})"
            raise ValueError(
                f"the closed-loop coefficients do not depend independently on the gains"
                f"{which} at x = {np.asarray(ac.x_eq)}: singular values {sv}; the robot is "
                f"uncontrollable or neutrally balanced there (cf. (3.18)), so no gains place "
                f"every pole")
    return jnp.linalg.solve(mat, rhs)
