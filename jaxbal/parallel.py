"""Batched workloads split over all devices and all processes.

Every batched workload of jaxbal (grid and robustness sweeps, the launch map and multi-start
launch search, the swivel-gain sweeps) evaluates one function on many independent rows. This
module runs such a function, ``fn(batch) -> outputs`` with a leading batch axis on every leaf,
as follows (:func:`batch_map`):

1. **Processes.** With ``P = jax.process_count()`` processes (``jax.distributed``), the rows are
   split into ``P`` contiguous shares of whole blocks (below); process ``i`` computes share
   ``i`` only. Missing rows at the end are filled by repeating the last row.
2. **Devices.** Within a process the share runs in calls of ``D x chunk`` rows for ``D``
   local devices; block ``d`` of a call is placed on local device ``d``, which runs the
   one-device program on its ``chunk`` rows (the calls are made from threads, so the devices
   work at once). The last block is padded the same way, so there is one program: it is
   compiled once and its executable loaded onto every device; a device whose block of the last
   call would hold padding only is left idle.
3. **Merge.** The padding is dropped and the shares are gathered to every process
   (``multihost_utils.process_allgather``; CPU processes need a collectives implementation,
   gloo by default), in row order. Output writers run on process 0 only (:func:`is_writer`).

Rows never interact, and a row sits at the same place of a block of the same size whatever
the numbers of devices and processes, so with a given ``chunk`` the result is bitwise the
one-device result on CPU host devices (each device runs the same compiled program). A program
partitioned over the mesh (``jit`` of the sharded batch) is compiled differently and agrees
only to rounding, which is why it is not used.

Multi-process runs are set up by :func:`initialize` from ``--coordinator``, ``--num-processes``
and ``--process-id`` (or ``JAX_COORDINATOR_ADDRESS``, ``JAX_NUM_PROCESSES``, ``JAX_PROCESS_ID``,
or a SLURM allocation, which JAX detects itself).
"""

from __future__ import annotations

import math
import os
import time
from typing import Any, Callable

import jax
import numpy as np

from jaxbal import logs

__all__ = ["ParallelError", "initialize", "is_writer", "local_mesh", "layout", "batch_map",
           "sharded"]

log = logs.get(__name__)


class ParallelError(ValueError):
    """A multi-device or multi-process set-up that cannot work (names the problem)."""


def _env_int(name: str) -> int | None:
    val = os.environ.get(name)
    if val is None or not val.strip():
        return None
    try:
        return int(val)
    except ValueError:
        raise ParallelError(f"{name}={val!r} is not an integer") from None


def initialize(coordinator: str | None = None, num_processes: int | None = None,
               process_id: int | None = None, timeout_s: float = 60.0) -> bool:
    """Join a multi-process JAX program if one is asked for; ``True`` if joined.

    Arguments fall back to ``JAX_COORDINATOR_ADDRESS``, ``JAX_NUM_PROCESSES`` and
    ``JAX_PROCESS_ID``. Without a coordinator (and outside SLURM) this is a one-process run and
    nothing happens. The coordinator is ``HOST:PORT`` of process 0, which serves it. A
    coordinator that cannot be reached within ``timeout_s`` seconds, a process id outside
    ``[0, num_processes)`` or a non-positive process count raise :class:`ParallelError`. If the
    processes do not all join within ``timeout_s``, the process ends (exit code 2) after one
    line on standard error, before JAX would abort it with a stack trace.
    """
    coordinator = coordinator or os.environ.get("JAX_COORDINATOR_ADDRESS") or None
    if num_processes is None:
        num_processes = _env_int("JAX_NUM_PROCESSES")
    if process_id is None:
        process_id = _env_int("JAX_PROCESS_ID")
    # a SLURM job step with several tasks: JAX finds coordinator, count and id itself
    in_slurm = "SLURM_JOB_ID" in os.environ and (_env_int("SLURM_NTASKS") or 1) > 1
    if coordinator is None and num_processes is None and process_id is None and not in_slurm:
        return False
    if num_processes is not None and num_processes < 1:
        raise ParallelError(f"--num-processes must be at least 1, got {num_processes}")
    if process_id is not None and process_id < 0:
        raise ParallelError(f"--process-id must be non-negative, got {process_id}")
    if num_processes is not None and process_id is not None and process_id >= num_processes:
        raise ParallelError(f"--process-id {process_id} is out of range for "
                            f"{num_processes} processes (0 to {num_processes - 1})")
    if num_processes == 1 and coordinator is None:
        return False
    if coordinator is None and not in_slurm:
        raise ParallelError("a multi-process run needs --coordinator HOST:PORT "
                            "(or JAX_COORDINATOR_ADDRESS)")
    if coordinator is not None:
        host, sep, port = coordinator.rpartition(":")
        if not sep or not host or not port.isdigit():
            raise ParallelError(f"--coordinator {coordinator!r} is not HOST:PORT")
    if coordinator is not None and process_id not in (None, 0):
        _wait_for(coordinator, timeout_s)
    # CPU processes exchange the shares through gloo (JAX's default; set so that it is explicit)
    jax.config.update("jax_cpu_collectives_implementation", "gloo")
    # JAX aborts the process (a C++ fatal error and a stack trace) when the processes do not
    # all join in time; this watchdog ends it first, with one line and exit code 2
    import sys
    import threading

    def give_up():
        sys.stderr.write(f"jaxbal: error: the {num_processes or 'expected'} processes did not all "
                         f"join coordinator {coordinator} within {timeout_s:g} s (this is "
                         f"process {process_id}); start every process, or raise "
                         "--coordinator-timeout\n")
        sys.stderr.flush()
        os._exit(2)

    watchdog = threading.Timer(timeout_s, give_up)
    watchdog.daemon = True
    watchdog.start()
    try:
        jax.distributed.initialize(coordinator_address=coordinator,
                                   num_processes=num_processes, process_id=process_id,
                                   initialization_timeout=int(math.ceil(timeout_s)) + 30)
    except Exception as exc:  # noqa: BLE001  (JAX raises XlaRuntimeError/RuntimeError/ValueError)
        first = str(exc).strip().splitlines()[0] if str(exc).strip() else type(exc).__name__
        raise ParallelError(f"could not join the multi-process run at coordinator "
                            f"{coordinator} as process {process_id} of {num_processes}: "
                            f"{first[:200]}") from None
    finally:
        watchdog.cancel()
    log.info(f"process {jax.process_index()} of {jax.process_count()}, "
             f"{jax.local_device_count()} local device(s)")
    return True


def _wait_for(coordinator: str, timeout_s: float) -> None:
    """Wait until the coordinator accepts TCP connections (JAX itself would abort the process
    with a stack trace when it cannot reach it)."""
    import socket

    host, _, port = coordinator.rpartition(":")
    host = host.strip("[]")
    deadline = time.monotonic() + timeout_s
    while True:
        try:
            with socket.create_connection((host, int(port)), timeout=1.0):
                return
        except OSError as exc:
            if time.monotonic() >= deadline:
                raise ParallelError(f"coordinator {coordinator} not reachable within "
                                    f"{timeout_s:g} s ({exc.strerror or exc}); start process 0 "
                                    "first, or check --coordinator") from None
            time.sleep(0.2)


def is_writer() -> bool:
    """``True`` on the process that writes the merged outputs (process 0)."""
    return jax.process_index() == 0


def local_mesh() -> jax.sharding.Mesh:
    """The 1-D mesh (axis ``"batch"``) of this process's devices."""
    return jax.sharding.Mesh(np.array(jax.local_devices()), ("batch",))


def layout(n: int, chunk: int | None = None, n_proc: int | None = None,
           n_dev: int | None = None) -> tuple[int, int]:
    """``(block, blocks_per_process)`` of :func:`batch_map` for ``n`` rows.

    A *block* is the rows one device simulates in one call: ``min(chunk, n)``, or without
    ``chunk`` an even split over all devices of all processes. Each process takes a contiguous
    run of blocks, a multiple of its device count.
    """
    n_proc = jax.process_count() if n_proc is None else n_proc
    n_dev = jax.local_device_count() if n_dev is None else n_dev
    block = math.ceil(n / (n_proc * n_dev)) if chunk is None else min(int(chunk), n)
    per_proc = math.ceil(math.ceil(n / block) / n_proc)
    return block, n_dev * math.ceil(per_proc / n_dev)


def batch_map(fn: Callable, args: Any, *, chunk: int | None = None, progress: bool = False,
              desc: str = "batch", jit: bool = True, times: list | None = None) -> Any:
    """``fn(args)`` for a batch ``args`` (a pytree whose leaves share leading axis ``n``), split
    over processes and local devices; returns the outputs as NumPy arrays on every process.

    The rows are cut into blocks of ``chunk`` rows (the last one padded by repeating the last
    row); each call gives one block to each local device (devices whose block would be padding
    only stay idle), and each process takes a contiguous run of blocks (:func:`layout`). A row
    therefore sits at the same place of a block of the same size whatever the numbers of
    devices and processes, and each device runs the same compiled program on its block: with a
    given ``chunk`` the results are bitwise those of one device.

    Args:
        fn: maps a batch (the same pytree with leading axis ``k``) to outputs with leading axis
            ``k``, row by row (typically ``jax.vmap`` of a one-row function).
        chunk: rows per device and call. Default: the batch split evenly over all devices
            (balanced, but the block size then depends on the device count, so the results
            agree with one device's to rounding rather than bitwise).
        progress: a progress bar over the calls (process 0 only; none with ``--quiet``).
        jit: wrap ``fn`` in :func:`jax.jit` (``False``: it is jitted already).
        times: if a list, ``time.perf_counter()`` after each call is appended to it.

    Raises:
        ParallelError: an empty batch, leaves of different lengths, or a ``chunk`` below 1.
    """
    leaves, treedef = jax.tree_util.tree_flatten(args)
    if not leaves:
        raise ParallelError(f"{desc}: the batch has no arrays")
    leaves = [np.asarray(x) for x in leaves]
    lens = sorted({x.shape[0] if x.ndim else 0 for x in leaves})
    if len(lens) != 1 or any(x.ndim == 0 for x in leaves):
        raise ParallelError(f"{desc}: every batched input needs the same leading length, got "
                            f"{', '.join(map(str, lens))}")
    (n,) = lens
    if n == 0:
        raise ParallelError(f"{desc}: the batch is empty (nothing to split over the devices)")
    if chunk is not None and (int(chunk) != chunk or chunk < 1):
        raise ParallelError(f"{desc}: chunk must be a positive integer, got {chunk}")
    n_proc, pid, n_dev = jax.process_count(), jax.process_index(), jax.local_device_count()
    block, per_proc = layout(n, chunk, n_proc, n_dev)
    rows = per_proc * block  # this process's rows, padding included
    lo = pid * rows
    idx = np.minimum(np.arange(lo, lo + rows), n - 1)  # padding repeats the last row
    mine = [x[idx] for x in leaves]
    devices = jax.local_devices()
    # blocks of this process holding at least one real row; in the last call the devices whose
    # block would be padding only are left idle (their rows are cut off below) instead of
    # compiling and running a copy of the last row
    real_blocks = max(1, math.ceil((n - lo) / block))
    f = jax.jit(fn) if jit else fn
    step = n_dev * block
    outs = []
    for c in logs.progress(range(rows // step), enabled=progress and rows > step and pid == 0,
                           desc=desc, unit="call"):
        use = max(1, min(n_dev, real_blocks - c * n_dev))
        # each device runs the one-device program on its block (dispatched from threads, so the
        # devices work at once); a program partitioned over the mesh would be compiled
        # differently and agree only to rounding
        args_d = []
        for d in range(use):
            lo_d = c * step + d * block
            args_d.append(jax.tree_util.tree_unflatten(
                treedef, [jax.device_put(x[lo_d:lo_d + block], devices[d]) for x in mine]))
        if c == 0:
            runners = _per_device_programs(f, args_d, devices)
        per_dev = _on_each_device(runners[:use], args_d)
        per_dev += [per_dev[-1]] * (n_dev - use)   # stand-ins for padding-only blocks
        res = jax.tree_util.tree_map(lambda *xs: np.concatenate([np.asarray(x) for x in xs]),
                                     *per_dev)
        outs.append(res)
        if times is not None:
            times.append(time.perf_counter())
    local = jax.tree_util.tree_map(lambda *xs: np.concatenate(xs), *outs)
    if n_proc > 1:
        from jax.experimental import multihost_utils

        local = jax.tree_util.tree_map(
            lambda x: np.asarray(multihost_utils.process_allgather(x, tiled=True)), local)
    return jax.tree_util.tree_map(lambda x: x[:n], local)


def _on_each_device(fs: list, args: list) -> list:
    """``[f(a) for f, a in zip(fs, args)]``, each ``a`` on its own device; with several devices
    the calls are made from threads, so that the devices work at once."""
    if len(args) == 1:
        return [fs[0](args[0])]
    from concurrent.futures import ThreadPoolExecutor

    with ThreadPoolExecutor(len(args)) as pool:
        return list(pool.map(lambda fa: fa[0](fa[1]), zip(fs, args, strict=True)))


def _per_device_programs(f: Callable, args: list, devices: list) -> list:
    """One callable per device of ``args`` (block ``d`` lies on ``devices[d]``).

    A one-device program is compiled for a fixed device, so calling ``f`` on each device would
    compile the same program once per device. Instead it is compiled once, for device 0, and its
    executable is loaded onto the other devices with their own device assignment (the machine
    code does not depend on the device; the copies give the bits of the original). Where that
    is not possible (``f`` is not a ``jax.jit`` function, or the runtime refuses), each device
    compiles its own copy (from threads, so the compiles run at once)."""
    if len(args) == 1 or not hasattr(f, "lower"):
        return [f] * len(args)
    try:
        from jax.experimental import serialize_executable

        c0 = f.lower(args[0]).compile()
        payload = serialize_executable.serialize(c0)
        return [c0] + [_load_on(payload, dev) for dev in devices[1:len(args)]]
    except Exception as exc:  # noqa: BLE001  (private runtime API: fall back, never fail)
        log.debug(f"compiling per device ({type(exc).__name__}: {exc})")
        return [f] * len(args)


def _load_on(payload, device):
    """The serialised one-device executable ``payload`` loaded to run on ``device``."""
    import io

    from jax._src.lib import xla_client as xc
    from jax.experimental import serialize_executable as se

    data, in_tree, out_tree = payload

    class _OnDevice(se._JaxPjrtUnpickler):  # noqa: SLF001
        def __init__(self, file):
            super().__init__(file, device.client, [device])
            self.devices_by_id = {d.id: device for d in device.client.devices()}

        def persistent_load(self, pid):
            if pid[0] == "exec":
                opts = xc.CompileOptions()
                opts.device_assignment = xc.DeviceAssignment.create(np.array([[device.id]]))
                return self.backend.deserialize_executable(pid[1], self.execution_devices,
                                                           opts)
            return super().persistent_load(pid)

    unloaded, args_info, no_kwargs = _OnDevice(io.BytesIO(data)).load()
    return jax.stages.Compiled(unloaded.load(), [], in_tree.unflatten(args_info), out_tree,
                               no_kwargs=no_kwargs)


def sharded(f: Callable, *, chunk: int | None = None, desc: str = "batch") -> Callable:
    """``f`` (jitted, batched over the leading axis) as a callable that runs through
    :func:`batch_map` on concrete arrays and returns NumPy arrays; under a JAX transformation
    (traced arguments) it is ``f`` itself."""

    def run(args):
        if any(isinstance(x, jax.core.Tracer) for x in jax.tree_util.tree_leaves(args)):
            return f(args)
        return batch_map(f, args, chunk=chunk, desc=desc, jit=False)

    run.__doc__ = f.__doc__
    run.__wrapped__ = f
    return run
