"""Two helpers for XLA's CPU code: a set of shared values kept in one buffer, and a sine and
cosine the compiler can vectorise.

XLA compiles a loop body into a sequence of fused kernels. A *cheap* intermediate value (a
product, a sum, a select) that several kernels read is recomputed inside each of them, together
with every cheap value it depends on, back to the last *expensive* operation (a division, a
square root), whose result is kept in a buffer. A float64 sine counts as cheap there: it is
evaluated again (a call to the math library each time) in every kernel that reads it. In the hopper's dynamics the contact
forces and the joint-angle sines feed a dozen such kernels per RK4 stage, and the recomputation
made the plant's loop body about three times longer than its arithmetic.

:func:`keep` packs values into one array and divides it elementwise by a runtime 1,
``v / (1 + 0 v + 0 anchor)``, which the compiler cannot fold (``0 v`` is not 0 for a non-finite
``v``): a division is an expensive operation, so the packed values are computed once and read
from the buffer. The divisor must depend on the values elementwise: ``v / broadcast(1 + 0
anchor)`` is rewritten as ``v * broadcast(1 / (1 + 0 anchor))``, a cheap product, and then every
consumer recomputed the values again (in the 3D balancer's dynamics, the ten sines about twenty
times per RK4 stage). ``x / 1`` is exact in IEEE arithmetic, so finite values are unchanged, bit
for bit, wherever ``anchor`` is finite (a non-finite value or anchor gives NaN: the state has
diverged then, and the rollouts flag it). Its derivative is the
tangent packed the same way. A buffer of up to eight values is built by one kernel; XLA splits
the concatenation of more than eight scalars into a kernel per value, each recomputing its
inputs, so loops of scalar code keep at most eight values per call. Where it helps is measured,
not assumed
(``benchmarks/contact_throughput.py``; docs/performance.md): applied elsewhere it can as well
make a loop slower.

:func:`sincos` is ``(sin x, cos x)`` from elementwise arithmetic alone. XLA's CPU backend
evaluates a float64 ``sin`` by a call to the math library for each element, which a batch
dimension cannot vectorise; the arithmetic here is vectorised like any other product: one
reduction by pi/2 (Cody and Waite's split of the constant into three parts, exact products for
arguments up to about 1e8 in magnitude) and the minimax polynomials of sin and cos on
[-pi/4, pi/4] of the Cephes library (S. L. Moshier, *Methods and Programs for Mathematical
Functions*, 1989; coefficients of its ``sin.c``), whose maximal error there is about 1e-16;
the quadrant picks, by sign and swap, which polynomial is which. :func:`atan2` is the same
for the arctangent: Cephes' rational approximation of ``atan`` on ``[0, 0.66]`` (its
``atan.c``) applied to ``min(|x|, |y|) / max(|x|, |y|)``, folded back to the quadrant by
selects.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
from jax.custom_derivatives import SymbolicZero

__all__ = ["atan2", "keep", "sincos"]


def _divisor(values, anchor):
    """The stacked values and the runtime 1 that divides them."""
    *vals, anchor = jnp.broadcast_arrays(*values, jnp.asarray(anchor))
    # packed along a new leading axis: each value is one contiguous row when the values carry
    # a trailing batch axis (jaxbal.integrate, "lanes"); under vmap the layout is the same as
    # packing along the last axis
    v = jnp.stack(vals, 0)
    # an elementwise function of the values themselves: a divisor that is one number
    # broadcast over the buffer is rewritten by XLA as a multiplication by its reciprocal,
    # which is cheap, and the values were recomputed in every consumer again
    return v, 1.0 + 0.0 * v + 0.0 * anchor[None]


def _split(v):
    return tuple(v[i] for i in range(v.shape[0]))


@jax.custom_jvp
def keep(values: tuple, anchor) -> tuple:
    """``values`` unchanged, computed once and kept in one buffer (see the module docstring).

    ``values``: a tuple of arrays of one shape (or broadcastable to it); ``anchor``: an array
    of that shape that the compiler cannot treat as a constant (e.g. a state component).
    """
    v, one = _divisor(values, anchor)
    return _split(v / one)


@keep.defjvp
def _keep_jvp(primals, tangents):
    values, anchor = primals
    t_values, _ = tangents
    v, one = _divisor(values, anchor)
    t = tuple(jnp.zeros_like(values[i] + 0.0 * anchor) if type(tv) is SymbolicZero else tv
              for i, tv in enumerate(t_values))
    # the tangents divided by the primal's runtime 1: linear in them, so reverse mode works
    dt, _ = _divisor(t, anchor)
    return _split(v / one), _split(dt / one)


#: minimax coefficients on [-pi/4, pi/4] (Cephes ``sin.c``), highest power first:
#: sin z = z + z^3 P(z^2), cos z = 1 - z^2/2 + z^4 Q(z^2)
_SIN_P = (1.58962301576546568060e-10, -2.50507477628578072866e-8, 2.75573136213857245213e-6,
          -1.98412698295895385996e-4, 8.33333333332211858878e-3, -1.66666666666666307295e-1)
_COS_Q = (-1.13585365213876817300e-11, 2.08757008419747316778e-9, -2.75573141792967388112e-7,
          2.48015872888517045348e-5, -1.38888888888730564116e-3, 4.16666666666665929218e-2)
#: pi/2 in three parts (twice Cephes' DP1, DP2, DP3 of pi/4): the first two have few enough
#: bits that n * part is exact for the quadrant numbers n of moderate arguments
_HALF_PI = (1.57079625129699707031, 7.54978941586159635335e-8, 5.39030285815811905290e-15)


def _horner(coefs, z):
    r = coefs[0]
    for k in coefs[1:]:
        r = r * z + k
    return r


@jax.custom_jvp
def sincos(x):
    """``(sin x, cos x)`` elementwise, to within 2 units in the last place (module docstring).

    ``x = n pi/2 + z`` with ``n`` the nearest integer and ``|z| <= pi/4``; then ``(sin x, cos
    x)`` is ``(S, C)``, ``(C, -S)``, ``(-S, -C)`` or ``(-C, S)`` for ``n mod 4 = 0, 1, 2, 3``,
    where ``S = sin z`` and ``C = cos z`` are the polynomials. Meant for moderate arguments
    (joint angles): beyond about 1e8 the reduction loses accuracy.
    """
    x = jnp.asarray(x)
    n = jnp.round(x * (2.0 / jnp.pi))
    z = ((x - n * _HALF_PI[0]) - n * _HALF_PI[1]) - n * _HALF_PI[2]
    zz = z * z
    s = z + z * zz * _horner(_SIN_P, zz)
    c = 1.0 - 0.5 * zz + zz * zz * _horner(_COS_Q, zz)
    q = n - 4.0 * jnp.floor(0.25 * n)          # n mod 4, as 0, 1, 2 or 3
    swap = (q == 1.0) | (q == 3.0)
    s, c = jnp.where(swap, c, s), jnp.where(swap, s, c)
    return jnp.where(q >= 2.0, -s, s), jnp.where((q == 1.0) | (q == 2.0), -c, c)


@sincos.defjvp
def _sincos_jvp(primals, tangents):
    (x,), (tx,) = primals, tangents
    s, c = sincos(x)
    return (s, c), (c * tx, -s * tx)


#: atan t = t + t^3 P(t^2) / Q(t^2) on [0, 0.66] (Cephes ``atan.c``); Q's leading 1 is implied
_ATAN_P = (-8.750608600031904122785e-1, -1.615753718733365076637e1, -7.500855792314704667340e1,
           -1.228866684490136173410e2, -6.485021904942025371773e1)
_ATAN_Q = (1.0, 2.485846490142306297962e1, 1.650270098316988542046e2, 4.328810604912902668951e2,
           4.853903996359136964868e2, 1.945506571482613964425e2)
_PI_2_LO = 6.123233995736765886130e-17   # pi/2 - fl(pi/2)


@jax.custom_jvp
def atan2(y, x):
    """``atan2(y, x)`` in [-pi, pi] elementwise, to within 2 units in the last place of
    ``numpy.arctan2`` (module docstring), with the sign of ``y`` (a zero's too); at
    ``x = y = 0`` it is 0 (with the sign of ``y``).

    With ``t = min(|x|, |y|) / max(|x|, |y|)`` in [0, 1]: ``a = atan t``, from the rational
    approximation at ``t`` for ``t <= 0.66`` and at ``(t - 1) / (t + 1)`` plus pi/4 above;
    then ``pi/2 - a`` where ``|y| > |x|``, ``pi - a`` where ``x < 0``, and the sign of ``y``.
    """
    y, x = jnp.broadcast_arrays(jnp.asarray(y), jnp.asarray(x))
    ay, ax = jnp.abs(y), jnp.abs(x)
    hi, lo = jnp.maximum(ax, ay), jnp.minimum(ax, ay)
    t = lo / jnp.where(hi > 0, hi, 1.0)
    big = t > 0.66
    u = jnp.where(big, (t - 1.0) / (t + 1.0), t)
    z = u * u
    a = u + u * z * (_horner(_ATAN_P, z) / _horner(_ATAN_Q, z))
    a = jnp.where(big, a + 0.5 * _PI_2_LO + 0.5 * (jnp.pi / 2), a)
    a = jnp.where(ay > ax, (jnp.pi / 2 - a) + _PI_2_LO, a)
    a = jnp.where(x < 0, (jnp.pi - a) + 2 * _PI_2_LO, a)
    return jnp.where(jnp.signbit(y), -a, a)


@atan2.defjvp
def _atan2_jvp(primals, tangents):
    (y, x), (ty, tx) = primals, tangents
    r2 = x * x + y * y
    return atan2(y, x), (x * ty - y * tx) / jnp.where(r2 > 0, r2, 1.0)
