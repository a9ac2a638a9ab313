"""A hint to XLA's CPU fusion: keep a set of shared intermediate values in one buffer.

XLA compiles a loop body into a sequence of fused kernels. A *cheap* intermediate value (a
product, a sum, a select) that several kernels read is recomputed inside each of them, together
with every cheap value it depends on, back to the last *expensive* operation (a division, a
square root, a sine), whose result is kept in a buffer. In the hopper's dynamics the contact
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
tangent packed the same way. Where it helps is measured, not assumed
(``benchmarks/contact_throughput.py``; docs/performance.md): applied elsewhere it can as well
make a loop slower.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
from jax.custom_derivatives import SymbolicZero

__all__ = ["keep"]


def _divisor(values, anchor):
    """The stacked values and the runtime 1 that divides them."""
    *vals, anchor = jnp.broadcast_arrays(*values, jnp.asarray(anchor))
    v = jnp.stack(vals, -1)
    # an elementwise function of the values themselves: a divisor that is one number
    # broadcast over the buffer is rewritten by XLA as a multiplication by its reciprocal,
    # which is cheap, and the values were recomputed in every consumer again
    return v, 1.0 + 0.0 * v + 0.0 * anchor[..., None]


def _split(v):
    return tuple(v[..., i] for i in range(v.shape[-1]))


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
