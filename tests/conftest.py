import signal

import jaxbal  # noqa: F401  (turns on float64 before any test builds arrays)

# A suite started in the background by a non-interactive shell (`cmd &`) inherits SIGINT
# ignored, and so would every command line the Ctrl-C tests start: give it the default back.
if signal.getsignal(signal.SIGINT) == signal.SIG_IGN:
    signal.signal(signal.SIGINT, signal.default_int_handler)
