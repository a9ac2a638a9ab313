"""jaxbal: differentiable, batched simulation and control of the robots of Azad (2014).

Precision. Importing jaxbal turns on 64-bit floats in JAX (``jax_enable_x64``): stiff contact,
long horizons and the bitwise comparisons of the tests need them. Either environment variable
keeps JAX's float32 default instead, when set to a false value (``0``, ``false``, ``no``, ``off``)
before the import:

* ``JAXBAL_X64=0``: jaxbal only (it wins over ``JAX_ENABLE_X64`` when both are set);
* ``JAX_ENABLE_X64=0``: JAX's own switch, honoured rather than overridden.

The entry points (the ``jaxbal`` command line, the experiment scripts) warn once when float64 is
off (:func:`warn_if_float32`); :func:`float64_enabled` says which precision is in force.

Compiled loops. XLA's CPU backend runs a loop body as a sequence of kernels, each dispatched on
its own (tens of nanoseconds each), unless one iteration of the loop touches fewer bytes than a
threshold (1 KiB by default), in which case the whole loop is compiled as one function. A single
trajectory's RK4 loop touches a few kilobytes per step, so it paid the dispatch cost of every
kernel at every step. Importing jaxbal raises that threshold to :data:`SMALL_LOOP_BYTES` (the
backend option ``xla_cpu_small_while_loop_byte_threshold``, added to ``XLA_FLAGS``), so that
single trajectories and small batches run as one function per loop; large batches (where one
iteration touches megabytes) keep the kernel-by-kernel form. Results change by rounding only.
The option takes effect only when it is set before JAX starts its CPU backend (the first
computation), so import jaxbal first. ``JAXBAL_SMALL_LOOP_BYTES=N`` sets another threshold
(``1024`` restores XLA's default); a threshold already named in ``XLA_FLAGS`` is left alone.

CPU cores as devices. XLA shows one CPU device by default and spreads each kernel of a large
batch over the cores itself, which on small per-row kernels costs about as much as it gains.
Importing jaxbal asks for one host device per core this process may use (at most
:data:`MAX_HOST_DEVICES`; ``--xla_force_host_platform_device_count`` in ``XLA_FLAGS``), so
that :func:`jaxbal.parallel.batch_map` (every sweep, search and batch of the library) gives each
core a block of rows and the one-device program; a batch split this way gives bitwise the
one-device result for a given block size. ``JAXBAL_HOST_DEVICES=N`` sets another count
(``1`` keeps XLA's single device); a count already named in ``XLA_FLAGS`` is left alone. Like
the loop threshold, it applies only when set before JAX starts its CPU backend.
"""

import os as _os
import sys as _sys

__version__ = "0.1.0"

__all__ = ["MAX_HOST_DEVICES", "SMALL_LOOP_BYTES", "__version__", "float64_enabled",
           "host_devices", "small_loop_bytes", "warn_if_float32"]

#: bytes one loop iteration may touch for XLA's CPU backend to compile the loop as one function
#: (XLA's default: 1024); see the module docstring
SMALL_LOOP_BYTES = 1_000_000
_SMALL_LOOP_OPTION = "xla_cpu_small_while_loop_byte_threshold"
#: the most CPU host devices jaxbal asks for by default (each holds a loaded copy of a program)
MAX_HOST_DEVICES = 8
_HOST_DEVICES_FLAG = "--xla_force_host_platform_device_count"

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


def _positive_env(name: str, default: int, meaning: str) -> int:
    """The positive integer in environment variable ``name``, ``default`` when it is unset or
    empty; anything else is refused with ``meaning`` in the message."""
    val = _os.environ.get(name, "").strip()
    if not val:
        return default
    try:
        n = int(val)
    except ValueError:
        n = 0
    if n <= 0:
        raise ValueError(f"{name}={val!r}: expected a positive integer ({meaning})")
    return n


def small_loop_bytes() -> int:
    """The loop-size threshold jaxbal asks XLA's CPU backend for: ``JAXBAL_SMALL_LOOP_BYTES``
    when set (a positive integer), else :data:`SMALL_LOOP_BYTES`."""
    return _positive_env("JAXBAL_SMALL_LOOP_BYTES", SMALL_LOOP_BYTES,
                         "bytes; 1024 is XLA's default")


def _with_backend_option(flags: str, key: str, value: int) -> str:
    """``XLA_FLAGS`` with ``key=value`` added to its ``--xla_backend_extra_options`` (a
    comma-separated list, created when absent; the flag's other options are kept)."""
    prefix = "--xla_backend_extra_options="
    parts = flags.split()
    for i, part in enumerate(parts):
        if part.startswith(prefix):
            parts[i] = f"{part}{',' if part != prefix else ''}{key}={value}"
            return " ".join(parts)
    return " ".join(parts + [f"{prefix}{key}={value}"])


def _apply_loop_threshold() -> None:
    """Add jaxbal's small-loop threshold to ``XLA_FLAGS`` unless the flags name one already."""
    flags = _os.environ.get("XLA_FLAGS", "")
    if _SMALL_LOOP_OPTION not in flags:
        _os.environ["XLA_FLAGS"] = _with_backend_option(flags, _SMALL_LOOP_OPTION,
                                                        small_loop_bytes())


def _usable_cores() -> int:
    try:
        return len(_os.sched_getaffinity(0))
    except (AttributeError, OSError):
        return _os.cpu_count() or 1


def host_devices() -> int:
    """The number of CPU host devices jaxbal asks XLA for: ``JAXBAL_HOST_DEVICES`` when set (a
    positive integer), else the cores this process may use, at most :data:`MAX_HOST_DEVICES`."""
    return _positive_env("JAXBAL_HOST_DEVICES", max(1, min(_usable_cores(), MAX_HOST_DEVICES)),
                         "CPU host devices; 1 keeps XLA's single device")


def _apply_host_devices() -> None:
    """Add jaxbal's host-device count to ``XLA_FLAGS`` unless the flags name one already."""
    flags = _os.environ.get("XLA_FLAGS", "")
    n = host_devices()
    if _HOST_DEVICES_FLAG not in flags and n > 1:
        _os.environ["XLA_FLAGS"] = f"{flags} {_HOST_DEVICES_FLAG}={n}".strip()


_apply_precision()
_apply_loop_threshold()
_apply_host_devices()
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
