"""``python -m cnpc``: the same as the ``cnpc`` command."""

from cnpc.cli import entry

entry()
