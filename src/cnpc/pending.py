"""What a process must undo if it is stopped now: the temporary files and folders it is writing.

Every writer of cnpc writes whole files beside their targets and moves them
into place (`cnpc.folders.write_atomically`, `cnpc.identify.model.save_npz`,
the Boe-Bot export).  While it does, it registers how to undo that with
`pending`; the ``cnpc`` command's signal handler calls `abandon` and leaves
at once (`cnpc.cli.Interrupts`).  Raising an exception from the handler
instead unwound the stack through whatever native code was running, and an
exception raised inside an extension's initialisation (a signal during
JAX's imports) aborted the interpreter (status −6) instead of cleaning up.
"""

from __future__ import annotations

import itertools
from collections.abc import Callable, Iterator
from contextlib import contextmanager, suppress

_UNDO: dict[int, Callable[[], None]] = {}
_KEYS = itertools.count()


@contextmanager
def pending(undo: Callable[[], None]) -> Iterator[None]:
    """Register ``undo`` for `abandon` while the block runs (it is not called when the block ends)."""
    key = next(_KEYS)
    _UNDO[key] = undo
    try:
        yield
    finally:
        _UNDO.pop(key, None)


def abandon() -> None:
    """Run every registered undo, the latest first; an undo that fails is passed over."""
    for key in sorted(_UNDO, reverse=True):
        undo = _UNDO.pop(key, None)
        if undo is None:
            continue
        with suppress(Exception):  # the process is leaving: undo what can be undone
            undo()
