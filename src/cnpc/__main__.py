"""``python -m cnpc``: the same as the ``cnpc`` command.

Until cnpc's own handlers are installed (`cnpc.cli.Interrupts`), a SIGINT leaves at once with 130: nothing
is written yet.  Twice, in two runs of the suite on two workers, a run interrupted 0.02 s in ran on past
its test's 60 s; the cause was not caught.  Python's default handler raises ``KeyboardInterrupt`` where
the signal lands, and one raised inside a finaliser or a callback is printed and ignored there; this
handler leaves wherever the signal lands.
"""

import os
import signal


def _leave(signum: int, frame: object) -> None:
    os._exit(128 + signum)


signal.signal(signal.SIGINT, _leave)

from cnpc.cli import entry  # noqa: E402  (after the handler: the imports are what it guards)

entry()
