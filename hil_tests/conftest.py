"""Setup for the whole suite."""

import signal

# A suite started in the background by a non-interactive shell (`pytest &` in a script, nohup)
# inherits SIGINT ignored, and so would every process it starts: python-can's logger, which the
# serve tests stop with SIGINT as a user's Ctrl-C would, would then never stop. Take SIGINT back
# here: a handler is not inherited across exec, so the tests' children start with the default.
if signal.getsignal(signal.SIGINT) is signal.SIG_IGN:
    signal.signal(signal.SIGINT, signal.default_int_handler)
