"""The ``jaxbal`` command line. Each area registers its verbs from its own module.

``jaxbal --help`` lists the verbs. A verb's module defines ``register(subparsers)`` which adds
a sub-parser whose ``func`` attribute is called with the parsed arguments and returns an exit
code.
"""

from __future__ import annotations

import argparse
import importlib
import os
import signal
import sys
import threading

from jaxbal._entry import install_start_handler, interrupted_at_start
from jaxbal.config import ConfigError

#: Verbs that run long enough to show progress bars and messages; each takes ``--quiet``.
LONG_VERBS = ("sweep", "tune-swivel", "optimise-launch", "fit-restitution", "hop-to")

#: Verbs whose batches split over the processes of a multi-process run (jaxbal.parallel).
DISTRIBUTED_VERBS = ("sweep", "tune-swivel", "optimise-launch")

#: Modules that register verbs (explicit, so that a broken module fails loudly).
VERB_MODULES = [
    "jaxbal.cli.balancer3d",
    "jaxbal.cli.core",
    "jaxbal.cli.contact",
    "jaxbal.cli.curved_foot",
    "jaxbal.cli.hopper",
]


class _Parser(argparse.ArgumentParser):
    """An argument parser whose usage errors are one line on stderr (exit 2), like every other
    refusal of the command line; ``--help`` still prints the usage."""

    def error(self, message: str):
        self.exit(2, f"{self.prog}: error: {message}\n")


def _os_message(exc: OSError) -> str:
    """``PATH: reason`` of an operating-system error (the file it concerns named)."""
    name = exc.filename if exc.filename is not None else ""
    reason = exc.strerror or str(exc)
    return f"{name}: {reason}" if name else reason


def _interrupted(verb: str):
    """SIGINT handler of a verb's run: discard the unpublished outputs, say so in one line and
    exit 130 at once. Exiting from the handler (rather than raising KeyboardInterrupt) means the
    interrupt is never swallowed by a callback that happens to be running (JAX's garbage
    collection hook prints such an exception and carries on), and the interpreter does not
    tear down XLA's threads mid-computation."""

    def handler(signum, frame):
        # no import here: the signal may arrive in the middle of an import (NumPy's, say), and
        # importing from the handler would then run into the half-initialised module; before
        # jaxbal.io is loaded (and has defined discard_staged) nothing can have been staged
        io = sys.modules.get("jaxbal.io")
        discard = getattr(io, "discard_staged", None)
        if discard is not None:
            discard()
        try:
            sys.stdout.flush()
        except (OSError, ValueError):
            pass
        lead = "\n" if sys.stderr.isatty() else ""  # past a progress bar's unfinished line
        os.write(2, f"{lead}jaxbal {verb}: interrupted\n".encode())
        os._exit(130)

    return handler


def build_parser() -> argparse.ArgumentParser:
    parser = _Parser(
        prog="jaxbal",
        description="Differentiable simulation and control of the robots of Azad (2014).",
    )
    from jaxbal import __version__

    parser.add_argument("--version", action="version", version=f"jaxbal {__version__}")
    sub = parser.add_subparsers(dest="verb", metavar="VERB")
    sub.required = True
    for name in VERB_MODULES:
        importlib.import_module(name).register(sub)
    for verb in LONG_VERBS:
        sub.choices[verb].add_argument("--quiet", action="store_true",
                                       help="no progress bars and no progress messages")
    for verb in DISTRIBUTED_VERBS:
        _add_distributed_flags(sub.choices[verb])
    return parser


def _add_distributed_flags(p: argparse.ArgumentParser) -> None:
    g = p.add_argument_group("multi-process run (one command per process; see docs/scaling.md)")
    g.add_argument("--coordinator", default=None, metavar="HOST:PORT",
                   help="address of process 0 (default: $JAX_COORDINATOR_ADDRESS)")
    g.add_argument("--num-processes", type=int, default=None, metavar="N",
                   help="number of processes (default: $JAX_NUM_PROCESSES, or SLURM's)")
    g.add_argument("--process-id", type=int, default=None, metavar="I",
                   help="this process, 0 to N-1 (default: $JAX_PROCESS_ID, or SLURM's)")
    g.add_argument("--coordinator-timeout", type=float, default=60.0, metavar="S",
                   help="seconds to wait for all processes to join (default 60)")


def _join(args) -> None:
    """Join the multi-process run the flags ask for; other processes than 0 write nothing."""
    if not hasattr(args, "coordinator"):
        return
    from jaxbal import logs, parallel

    if args.coordinator_timeout is None or not args.coordinator_timeout > 0:
        raise parallel.ParallelError(f"--coordinator-timeout must be positive, got "
                                     f"{args.coordinator_timeout}")
    if not parallel.initialize(args.coordinator, args.num_processes, args.process_id,
                               timeout_s=args.coordinator_timeout):
        return
    if not parallel.is_writer():
        import tempfile

        logs.setup_cli(quiet=True)
        # process 0 reports the merged result; the others' result lines would repeat it (or
        # name their throw-away folders)
        sys.stdout = open(os.devnull, "w")  # noqa: SIM115 (for the rest of the process)
        if hasattr(args, "out"):
            args.out = tempfile.mkdtemp(prefix=f"jaxbal-process{parallel.jax.process_index()}-")


def main(argv: list[str] | None = None, *, hard_interrupt: bool = False) -> int:
    """Run one verb; returns the exit code. Errors are one line on stderr (exit 2), Ctrl-C one
    line (exit 130). ``hard_interrupt`` (the program entry, :func:`run`): SIGINT exits at once
    from its handler (see :func:`_interrupted`) instead of raising KeyboardInterrupt."""
    parser = build_parser()
    try:
        args = parser.parse_args(argv)
    except SystemExit as exc:  # a usage error (one line, _Parser.error) or --help
        return exc.code if isinstance(exc.code, int) else 2
    own_handler = (hard_interrupt and threading.current_thread() is threading.main_thread()
                   and signal.getsignal(signal.SIGINT) in (signal.default_int_handler,
                                                           interrupted_at_start))
    if own_handler:
        signal.signal(signal.SIGINT, _interrupted(args.verb))
    from jaxbal import logs, warn_if_float32

    logs.setup_cli(quiet=getattr(args, "quiet", False))
    warn_if_float32()
    try:
        _join(args)
        return int(args.func(args) or 0)
    except (ConfigError, ValueError) as exc:
        # (UnicodeDecodeError is a ValueError; the readers name the file in theirs)
        print(f"jaxbal {args.verb}: error: {' '.join(str(exc).split())}", file=sys.stderr)
        return 2
    except OSError as exc:
        print(f"jaxbal {args.verb}: error: {_os_message(exc)}", file=sys.stderr)
        return 2
    except MemoryError:
        print(f"jaxbal {args.verb}: error: out of memory", file=sys.stderr)
        return 2
    except RuntimeError as exc:  # XLA's allocation failure; anything else is a bug: re-raised
        if "RESOURCE_EXHAUSTED" not in str(exc):
            raise
        first = str(exc).strip().splitlines()[0]
        print(f"jaxbal {args.verb}: error: out of memory ({first})", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        # outputs are published together (jaxbal.io.staged_dir): the previous run's or this one's
        print(f"jaxbal {args.verb}: interrupted", file=sys.stderr)
        return 130
    finally:
        if own_handler:  # the run is over and the process about to exit: Ctrl-C now is moot
            signal.signal(signal.SIGINT, signal.SIG_IGN)


def run() -> None:
    """Program entry: :func:`main`, then exit with its code. A Ctrl-C during start-up (JAX's
    import takes a second or two) ends with one line; one after the run has finished (while the
    interpreter shuts down) is ignored, its outputs being complete."""
    install_start_handler()
    sys.exit(main(hard_interrupt=True))


if __name__ == "__main__":  # pragma: no cover
    run()
