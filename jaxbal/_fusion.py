"""A hint to XLA's CPU fusion: keep a set of shared intermediate values in one buffer.

XLA compiles a loop body into a sequence of fused kernels. A *cheap* intermediate value (a
product, a sum, a select) that several kernels read is recomputed inside each of them, together
with every cheap value it depends on, back to the last *expensive* operation (a division, a
square root, a sine), whose result is kept in a buffer. In the hopper's dynamics the contact
forces and the joint-angle sines feed a dozen such kernels per RK4 stage, and the recomputation
made the plant's loop body about three times longer than its arithmetic.

:func:`keep` packs values into one array and divides it by a runtime 1 (computed from an array
of the state, so the compiler cannot fold it): a division is an expensive operation, so the
packed values are computed once and read from the buffer. ``x / 1`` is exact in IEEE arithmetic,
so the values are unchanged, bit for bit, wherever ``anchor`` is finite (a non-finite anchor
makes them NaN: the state has diverged then, and the rollouts flag it). Its derivative is the
tangent packed the same way. Where it helps is measured, not assumed
(``benchmarks/contact_throughput.py``; docs/performance.md): applied elsewhere it can as well
make a loop slower.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
from jax.custom_derivatives import SymbolicZero

__all__ = ["keep"]


def _pack(values, anchor):
    anchor = jnp.asarray(anchor)
    one = 1.0 + 0.0 * anchor
    v = jnp.stack(jnp.broadcast_arrays(*values), -1) / one[..., None]
    return tuple(v[..., i] for i in range(len(values)))


@jax.custom_jvp
def keep(values: tuple, anchor) -> tuple:
    """``values`` unchanged, computed once and kept in one buffer (see the module docstring).

    ``values``: a tuple of arrays of one shape (or broadcastable to it); ``anchor``: an array
    of that shape that the compiler cannot treat as a constant (e.g. a state component).
    """
    return _pack(values, anchor)


@keep.defjvp
def _keep_jvp(primals, tangents):
    values, anchor = primals
    t_values, _ = tangents
    out = keep(values, anchor)
    t = tuple(jnp.zeros_like(out[i]) if type(tv) is SymbolicZero else tv
              for i, tv in enumerate(t_values))
    return out, keep(t, anchor)
