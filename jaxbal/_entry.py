"""Program entry of the ``jaxbal`` command (``python -m jaxbal`` and the console script).

Importing the verbs (and JAX) takes a second or more; a Ctrl-C meanwhile must end with one line
and exit 130, not a traceback from inside an import. This module therefore imports only the
standard library's ``os``, ``signal`` and ``threading``, installs the start-up handler, and only
then imports :mod:`jaxbal.cli`.
"""

import os
import signal
import threading


def interrupted_at_start(signum, frame):
    """SIGINT while the verbs (and JAX) are still being imported: nothing has been written."""
    os.write(2, b"jaxbal: interrupted\n")
    os._exit(130)


def install_start_handler() -> None:
    """Install :func:`interrupted_at_start` for SIGINT, unless this is not the main thread or
    the caller has installed a handler of its own (Python's default is replaced only)."""
    if (threading.current_thread() is threading.main_thread()
            and signal.getsignal(signal.SIGINT) is signal.default_int_handler):
        signal.signal(signal.SIGINT, interrupted_at_start)


def main() -> None:
    """Install the start-up handler, then run the command line (:func:`jaxbal.cli.run`)."""
    install_start_handler()
    from jaxbal.cli import run

    run()
