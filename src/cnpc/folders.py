"""Folders cnpc writes: whole or not at all, never over a user's file, never leaving debris.

Every folder cnpc writes carries a manifest, ``.cnpc.json``: the kind of
folder, the run's identity (its name and the digest of its resolved
scenario) and the SHA-256 of every file cnpc wrote there.  A folder is
replaced only when its manifest says cnpc wrote it and every file in it is
still the one cnpc wrote; a folder or file of anyone else's, or one a user
has added to or edited, is refused with a line that says so, before any work
starts, and nothing is written.

A folder is written into a temporary folder beside the target,
``.NAME.tmp-PID-XXXX``, and moved into place only when complete; on a failure
or an interrupt (SIGINT or SIGTERM, through `cnpc.pending`) it is removed,
and the next write sweeps away any temporary folder left by a process that
no longer exists (a SIGKILL, a power cut).
"""

from __future__ import annotations

import errno
import hashlib
import json
import os
import re
import shutil
import tempfile
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import Any

from cnpc.errors import OutputError
from cnpc.pending import pending

MANIFEST = ".cnpc.json"
FOLDER_KINDS = ("run", "identify", "plan", "compare", "sweep")  # the folders `write_atomically` may replace
MAX_READ_BYTES = 64 * 2**20  # a file larger than this is not one cnpc wrote
NAME_MAX = 255  # bytes of one path component on every common file system

_TEMP = re.compile(r"^\..+\.(?:tmp|old)-(\d+)-[A-Za-z0-9_]+$")


def _digest(path: Path) -> str:
    h = hashlib.sha256()
    with path.open("rb") as fh:
        for chunk in iter(lambda: fh.read(1 << 20), b""):
            h.update(chunk)
    return h.hexdigest()


def _entries(folder: Path) -> Iterator[tuple[str, Path]]:
    """Every entry under ``folder`` but the manifest, as (relative path, path); folders are walked."""
    for dirpath, dirnames, filenames in os.walk(folder, followlinks=False):
        base = Path(dirpath)
        for name in dirnames:
            if (base / name).is_symlink():
                yield str((base / name).relative_to(folder)), base / name
        for name in filenames:
            rel = str((base / name).relative_to(folder))
            if rel != MANIFEST:
                yield rel, base / name


def read_manifest(folder: Path) -> dict[str, Any] | None:
    """The manifest of ``folder``, or None when it has none (or a damaged one)."""
    path = folder / MANIFEST
    try:
        if path.is_symlink() or not path.is_file() or path.stat().st_size > MAX_READ_BYTES:
            return None
        data = json.loads(path.read_text())
    except (OSError, UnicodeDecodeError, ValueError, RecursionError):
        return None
    ok = isinstance(data, dict) and data.get("tool") == "cnpc" and isinstance(data.get("files"), dict)
    return data if ok else None


def _unchanged(path: Path, recorded: str | None) -> bool:
    """True when ``path`` is a plain file whose SHA-256 is ``recorded`` (the manifest's entry for it)."""
    try:
        return recorded is not None and not path.is_symlink() and path.is_file() and _digest(path) == recorded
    except OSError:
        return False


def owns(path: Path) -> bool:
    """True when ``path`` is a file that cnpc wrote and nobody has changed since."""
    manifest = read_manifest(path.parent)
    return manifest is not None and _unchanged(path, manifest["files"].get(path.name))


def _foreign(folder: Path, manifest: dict[str, Any]) -> list[str]:
    files = manifest["files"]
    return sorted(rel for rel, path in _entries(folder) if not _unchanged(path, files.get(rel)))


def _write_manifest(folder: Path, kind: str, identity: dict[str, Any], files: dict[str, str]) -> None:
    manifest = {"tool": "cnpc", "kind": kind, **identity, "files": dict(sorted(files.items()))}
    fd, tmp = tempfile.mkstemp(prefix=f"{MANIFEST}.", dir=folder)
    with pending(Path(tmp).unlink):
        try:
            with os.fdopen(fd, "w") as fh:
                fh.write(json.dumps(manifest, indent=2) + "\n")
            os.chmod(tmp, 0o644)
            os.replace(tmp, folder / MANIFEST)
        except BaseException:
            Path(tmp).unlink(missing_ok=True)
            raise


def claim(paths: list[Path], kind: str = "export") -> None:
    """Record files cnpc has just written in their folder's manifest (created if the folder has none)."""
    by_folder: dict[Path, list[Path]] = {}
    for path in paths:
        by_folder.setdefault(path.parent, []).append(path)
    for folder, written in by_folder.items():
        manifest = read_manifest(folder) or {"kind": kind, "files": {}}
        files = dict(manifest["files"])
        files.update({p.name: _digest(p) for p in written})
        identity = {k: v for k, v in manifest.items() if k not in ("tool", "kind", "files")}
        _write_manifest(folder, manifest["kind"], identity, files)


# ---------------------------------------------------------------- targets and temporary folders


def check_path(target: Path, what: str = "--out") -> None:
    """Refuse a path that no file system can hold (NUL bytes, over-long names) or whose folder is unusable."""
    text = str(target)
    if "\x00" in text:
        raise OutputError(f"{what}: a path must not contain a NUL byte")
    for part in target.parts:
        if len(part.encode("utf-8", "surrogateescape")) > NAME_MAX:
            raise OutputError(f"{what}: the name {part[:40]!r}... is longer than {NAME_MAX} bytes")
    ancestor = target.parent
    while not os.path.lexists(ancestor) and ancestor != ancestor.parent:
        ancestor = ancestor.parent
    if not ancestor.is_dir():
        raise OutputError(f"{target}: cannot be created ({ancestor} is not a folder)")
    try:  # access() says yes to root everywhere, and /proc says no to everyone: try it
        os.rmdir(tempfile.mkdtemp(prefix=f".cnpc-probe-{os.getpid()}-", dir=ancestor))
    except OSError as exc:
        raise OutputError(f"{target}: cannot be created in {ancestor} ({exc.strerror or type(exc).__name__})") from None


def check_target(target: Path) -> None:
    """Refuse, before any work, a target that cnpc may not replace (see the module docstring).

    Raises
    ------
    OutputError
        The path cannot be written, is a symbolic link, a file, a folder cnpc
        did not write, or a folder of cnpc's holding files cnpc did not write.
    """
    check_path(target)
    if target.is_symlink():
        raise OutputError(f"{target}: is a symbolic link; choose another --out")
    if not target.exists():
        return
    if not target.is_dir():
        raise OutputError(f"{target}: exists and is not a cnpc results folder; choose another --out")
    manifest = read_manifest(target)
    if manifest is None or manifest.get("kind") not in FOLDER_KINDS:
        raise OutputError(f"{target}: exists and is not a cnpc results folder; choose another --out")
    foreign = _foreign(target, manifest)
    if foreign:
        more = f" and {len(foreign) - 1} more" if len(foreign) > 1 else ""
        raise OutputError(
            f"{target}: holds {foreign[0]!r}{more} that cnpc did not write (or that changed since); "
            "move it out or choose another --out"
        )
    if not os.access(target, os.W_OK | os.X_OK) or not os.access(target.parent, os.W_OK | os.X_OK):
        raise OutputError(f"{target}: cannot be replaced (not writable)")


def _alive(pid: int) -> bool:
    if pid == os.getpid():
        return True
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except (PermissionError, OverflowError, OSError):
        return True
    return True


def sweep_stale(parent: Path) -> list[Path]:
    """Remove the temporary folders that cnpc processes no longer running left in ``parent``."""
    removed = []
    try:
        entries = list(parent.iterdir())
    except OSError:
        return removed
    for entry in entries:
        match = _TEMP.match(entry.name)
        if match and not entry.is_symlink() and entry.is_dir() and not _alive(int(match.group(1))):
            shutil.rmtree(entry, ignore_errors=True)
            removed.append(entry)
    return removed


def _oserror(target: Path, exc: OSError) -> OutputError:
    reason = "the disk is full" if exc.errno == errno.ENOSPC else (exc.strerror or type(exc).__name__)
    return OutputError(f"{target}: cannot write the results ({reason}); nothing was written")


def write_atomically(
    directory: str | Path, fill: Callable[[Path], None], kind: str = "run", identity: dict[str, Any] | None = None
) -> Path:
    """Create ``directory`` by calling ``fill(tmp)`` on a temporary folder, then moving it into place.

    ``fill`` writes the folder's files; a manifest of them is added (``kind``
    and ``identity`` are recorded in it).  An existing ``directory`` is
    replaced only if `check_target` allows it.  On any failure or interrupt
    the temporary folder is removed and nothing else has changed.

    Raises
    ------
    OutputError
        The target may not be replaced or cannot be written.
    """
    target = Path(directory)
    check_target(target)
    try:
        target.parent.mkdir(parents=True, exist_ok=True)
        sweep_stale(target.parent)
        tmp = Path(tempfile.mkdtemp(prefix=f".{target.name}.tmp-{os.getpid()}-", dir=target.parent))
        tmp.chmod(0o755)  # mkdtemp makes it private; a results folder is an ordinary folder
    except OSError as exc:
        raise OutputError(f"{target}: cannot create the results folder ({exc.strerror or exc})") from None
    old: Path | None = None

    def undo() -> None:
        shutil.rmtree(tmp, ignore_errors=True)
        if old is not None:
            if not os.path.lexists(target) and (old / target.name).exists():
                (old / target.name).rename(target)  # stopped between the two renames: the old folder back
            shutil.rmtree(old, ignore_errors=True)

    with pending(undo):
        try:
            try:
                fill(tmp)
                _write_manifest(tmp, kind, identity or {}, {rel: _digest(p) for rel, p in _entries(tmp)})
                if target.exists():
                    check_target(target)  # again: the user may have added a file while the run ran
                    old = Path(tempfile.mkdtemp(prefix=f".{target.name}.old-{os.getpid()}-", dir=target.parent))
                    target.rename(old / target.name)
                    tmp.rename(target)
                    shutil.rmtree(old, ignore_errors=True)
                else:
                    tmp.rename(target)
            except OSError as exc:
                raise _oserror(target, exc) from None
        except BaseException:
            undo()
            raise
    return target


def identity(name: str, scenario_text: str | None) -> dict[str, Any]:
    """A folder's identity for its manifest: the run's name and the SHA-256 of its resolved scenario."""
    digest = hashlib.sha256(scenario_text.encode()).hexdigest() if scenario_text is not None else None
    return {"name": name, "scenario_sha256": digest}
