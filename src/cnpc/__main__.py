"""``python -m cnpc``: the same as the ``cnpc`` command."""

import os
import signal

try:
    from cnpc.cli import entry
except KeyboardInterrupt:  # Ctrl-C before cnpc's handlers are installed: leave as they would, silently
    os._exit(128 + signal.SIGINT)

entry()
