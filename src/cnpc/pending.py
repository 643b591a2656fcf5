"""What a process must undo if it is stopped now: the temporary files and folders it is writing.

Every writer of cnpc writes whole files beside their targets and moves them
into place (`cnpc.folders.write_atomically` for folders, `write_whole` for
single files: `cnpc.identify.model.save_npz`, `cnpc.programs`; the Boe-Bot
export).  While it does, it registers how to undo that with
`pending`; the ``cnpc`` command's signal handler calls `abandon` and leaves
at once (`cnpc.cli.Interrupts`).  Raising an exception from the handler
instead unwound the stack through whatever native code was running, and an
exception raised inside an extension's initialisation (a signal during
JAX's imports) aborted the interpreter (status −6) instead of cleaning up.
"""

from __future__ import annotations

import hashlib
import itertools
import os
import tempfile
from collections.abc import Callable, Iterator
from contextlib import contextmanager, suppress
from pathlib import Path
from typing import BinaryIO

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


def write_whole(path: str | Path, write: Callable[[BinaryIO], None]) -> Path:
    """``write(file)`` into a file beside ``path``, then moved into place: never half a file there.

    The temporary file, ``.NAME.tmp-PID``, is registered with `pending` while it exists and removed on
    any failure; the parent folder is made if needed.  Errors (`OSError`) reach the caller.
    """
    target = Path(path)
    target.parent.mkdir(parents=True, exist_ok=True)
    tmp = target.with_name(f".{target.name}.tmp-{os.getpid()}")
    with pending(lambda: tmp.unlink(missing_ok=True)):
        try:
            with tmp.open("wb") as fh:
                write(fh)
            tmp.replace(target)
        finally:
            tmp.unlink(missing_ok=True)
    return target


@contextmanager
def made_once(path: str | Path) -> Iterator[None]:
    """Hold ``path``'s lock while the block looks for the file and makes it.

    Derived files (a trained identifier, a feedforward network, an exported program) are made on a miss
    and cached; two processes that miss at once (a sweep's workers, a test run's workers) would make the
    same file twice.  With the lock, the second waits for the first and then finds the file.  The lock is
    the operating system's (``flock``) on a file of the user's temporary folder named by the target's
    absolute path (`lock_path`), so the cache folders hold only their entries, and a process that dies
    holding it releases it.  Where no lock can be made the block runs unlocked.
    """
    from filelock import FileLock

    lock = FileLock(lock_path(path))
    try:
        Path(lock.lock_file).parent.mkdir(mode=0o700, exist_ok=True)
        lock.acquire()
        locked = True
    except OSError:
        locked = False
    try:
        yield
    finally:
        if locked:
            lock.release()


def lock_path(path: str | Path) -> Path:
    """The lock file of `made_once` for ``path``: ``TMP/cnpc-locks-UID/DIGEST.lock``."""
    digest = hashlib.sha256(str(Path(path).absolute()).encode()).hexdigest()[:32]
    user = os.getuid() if hasattr(os, "getuid") else "user"
    return Path(tempfile.gettempdir()) / f"cnpc-locks-{user}" / f"{digest}.lock"


def abandon() -> None:
    """Run every registered undo, the latest first; an undo that fails is passed over."""
    for key in sorted(_UNDO, reverse=True):
        undo = _UNDO.pop(key, None)
        if undo is None:
            continue
        with suppress(Exception):  # the process is leaving: undo what can be undone
            undo()
