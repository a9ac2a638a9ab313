"""jaxbal: differentiable, batched simulation and control of the robots of Azad (2014).

Precision. Importing jaxbal turns on 64-bit floats in JAX (``jax_enable_x64``): stiff contact,
long horizons and the bitwise comparisons of the tests need them. Either environment variable
keeps JAX's float32 default instead, when set to a false value (``0``, ``false``, ``no``, ``off``)
before the import:

* ``JAXBAL_X64=0``: jaxbal only (it wins over ``JAX_ENABLE_X64`` when both are set);
* ``JAX_ENABLE_X64=0``: JAX's own switch, honoured rather than overridden.

The entry points (the ``jaxbal`` command line, the experiment scripts) warn once when float64 is
off (:func:`warn_if_float32`); :func:`float64_enabled` says which precision is in force.
"""

import os as _os
import sys as _sys

__version__ = "0.1.0"

__all__ = ["__version__", "float64_enabled", "warn_if_float32"]

_FALSE = {"0", "false", "f", "no", "n", "off"}
_TRUE = {"1", "true", "t", "yes", "y", "on"}


def _x64_requested() -> bool:
    """float64 unless ``JAXBAL_X64`` (first) or ``JAX_ENABLE_X64`` says otherwise."""
    for var in ("JAXBAL_X64", "JAX_ENABLE_X64"):
        val = _os.environ.get(var)
        if val is None or not val.strip():
            continue
        v = val.strip().lower()
        if v in _FALSE:
            return False
        if v in _TRUE:
            return True
        raise ValueError(f"{var}={val!r}: expected 0 or 1 (or false/true)")
    return True


def _apply_precision() -> None:
    """Set JAX's precision before any jaxbal computation. JAX itself is not imported here when
    it has not been yet (its start-up takes a second or two; the command line installs its
    Ctrl-C handler first): its switch ``JAX_ENABLE_X64`` is then set for its import."""
    x64 = _x64_requested()
    if "jax" in _sys.modules:
        _sys.modules["jax"].config.update("jax_enable_x64", x64)
    else:
        _os.environ["JAX_ENABLE_X64"] = "1" if x64 else "0"


_apply_precision()
_warned = [False]


def float64_enabled() -> bool:
    """``True`` when JAX computes in float64 (jaxbal's default)."""
    import jax

    return bool(jax.config.jax_enable_x64)


def warn_if_float32() -> None:
    """Warn (once per process, through the ``jaxbal`` logger) that float64 is off, naming the
    variable that turned it off."""
    if float64_enabled() or _warned[0]:
        return
    _warned[0] = True
    var = next((v for v in ("JAXBAL_X64", "JAX_ENABLE_X64")
                if _os.environ.get(v, "").strip().lower() in _FALSE), "jax_enable_x64")
    import logging

    logging.getLogger("jaxbal").warning(
        f"warning: jaxbal runs in float32 ({var} is off); results differ from the float64 "
        "reference values, and stiff contact may diverge")
