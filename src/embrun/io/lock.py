"""An exclusive lock on a run folder: one writer at a time.

``run``, ``resume`` and every post-process that writes into a run take it. The lock is
the file ``.embrun.lock`` in the folder, held with ``flock`` for as long as the writer
runs; it records the holder (pid, host, command, since when) for the message a second
writer gets (:class:`RunLockedError`, exit code 2). The kernel drops a dead process's
flock (kill -9 included), so a lock file left behind is stale and the next writer takes
it over. Where the file system has no flock (and on Windows) the recorded holder decides:
a lock whose pid no longer runs on this host is stale. Released, the lock file is
removed, and so are the folders the lock created, when they are still empty.

The lock is re-entrant within a process (``embrun demo`` runs, then renders, into one
folder).
"""

from __future__ import annotations

import errno
import json
import os
import socket
import time
from collections.abc import Iterator
from contextlib import contextmanager, nullcontext
from pathlib import Path

from embrun.io.atomic import os_error_reason
from embrun.io.sequence import SequenceError

try:
    import fcntl
except ImportError:  # Windows: the recorded holder decides
    fcntl = None  # type: ignore[assignment]

LOCK_FILE = ".embrun.lock"

#: folders this process holds the lock of (resolved path -> depth)
_held: dict[Path, int] = {}


class RunLockedError(SequenceError):
    """Another writer holds the run folder's lock."""


def _holder_text(info: dict) -> str:
    return (f"{info.get('command') or 'embrun'} (pid {info.get('pid', '?')} on host {info.get('host', '?')}, "
            f"since {info.get('since', '?')})")


def _read_holder(fd: int) -> dict | None:
    """The recorded holder ({} for an empty file); None when the file is no embrun lock."""
    os.lseek(fd, 0, os.SEEK_SET)
    text = os.read(fd, 4096).decode("utf-8", errors="replace")
    if not text:
        return {}
    try:
        info = json.loads(text)
    except ValueError:
        return None
    return info if isinstance(info, dict) and {"pid", "host"} <= info.keys() else None


def _alive(info: dict) -> bool:
    """Whether a recorded holder still runs (another host's holder counts as running)."""
    if info.get("host") != socket.gethostname():
        return True
    try:
        os.kill(int(info.get("pid", -1)), 0)
    except ProcessLookupError:
        return False
    except (PermissionError, ValueError, OverflowError):
        return True
    return True


def _flock(fd: int) -> bool | None:
    """Take the flock: True taken, False held by another process, None not supported."""
    if fcntl is None:
        return None
    try:
        fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
    except BlockingIOError:
        return False
    except OSError as e:
        if e.errno in (errno.ENOLCK, errno.EOPNOTSUPP, errno.ENOSYS, errno.EINVAL):
            return None
        raise
    return True


def _missing_folders(folder: Path) -> list[Path]:
    """``folder`` and its parents that do not exist, innermost first."""
    missing = []
    p = folder
    while not p.exists() and not p.is_symlink() and p != p.parent:
        missing.append(p)
        p = p.parent
    return missing


def _acquire(folder: Path, command: str) -> int:
    lock = folder / LOCK_FILE
    for _ in range(5):
        fd = os.open(lock, os.O_RDWR | os.O_CREAT, 0o644)
        try:
            if _take(fd, folder, lock, command):
                return fd
        except BaseException:
            os.close(fd)
            raise
        os.close(fd)
    raise RunLockedError(f"'{folder}': could not take its lock '{lock}' (it changes hands constantly)")


def _take(fd: int, folder: Path, lock: Path, command: str) -> bool:
    """Take the lock through the open lock file ``fd``: True taken (the holder recorded),
    False when the file was replaced meanwhile (try again); RunLockedError when held."""
    taken = _flock(fd)
    holder = _read_holder(fd)
    if holder is None:  # a file of that name that embrun did not write: keep it
        raise RunLockedError(f"'{lock}' is not an embrun lock file; move it away to write into '{folder}'")
    if taken is False or (taken is None and holder and holder.get("pid") != os.getpid() and _alive(holder)):
        raise RunLockedError(
            f"'{folder}' is in use: {_holder_text(holder)} writes into it; wait for it to finish "
            f"(a lock of a process that no longer runs is taken over; its lock file is '{lock}')"
        )
    try:
        if os.stat(lock).st_ino != os.fstat(fd).st_ino:
            return False
    except FileNotFoundError:  # the holder released (removed) it between our open and flock
        return False
    info = {"pid": os.getpid(), "host": socket.gethostname(), "command": command,
            "since": time.strftime("%Y-%m-%dT%H:%M:%S%z")}
    os.ftruncate(fd, 0)
    os.lseek(fd, 0, os.SEEK_SET)
    os.write(fd, json.dumps(info).encode())
    return True


def _remove_empty(created: list[Path]) -> None:
    for p in created:  # innermost first; a folder that got files stays
        try:
            p.rmdir()
        except OSError:
            break


def _release(folder: Path, fd: int, created: list[Path]) -> None:
    lock = folder / LOCK_FILE
    try:
        if os.stat(lock).st_ino == os.fstat(fd).st_ino:
            lock.unlink()
    except FileNotFoundError:
        pass
    os.close(fd)
    _remove_empty(created)


def _check_folder(folder: Path) -> None:
    if folder.is_symlink() and not folder.exists():
        raise SequenceError(f"output '{folder}' is a link to '{os.readlink(folder)}', which does not exist")
    if folder.exists() and not folder.is_dir():
        raise SequenceError(f"output '{folder}' is a file, not a folder")


@contextmanager
def run_lock(folder: str | Path, command: str = "embrun") -> Iterator[Path]:
    """Hold the exclusive lock of run folder ``folder`` (created if missing) inside the block.

    Raises :class:`RunLockedError` when another live process holds it, and SequenceError
    when the folder cannot hold a lock (a file, a dangling link, read-only)."""
    folder = Path(folder)
    key = folder.resolve()
    if key in _held:
        _held[key] += 1
        try:
            yield folder
        finally:
            _held[key] -= 1
        return
    created: list[Path] = []
    try:
        _check_folder(folder)
        created = _missing_folders(folder)
        folder.mkdir(parents=True, exist_ok=True)
        fd = _acquire(folder, command)
    except BaseException as e:
        _remove_empty(created)
        if isinstance(e, OSError):
            raise SequenceError(f"output '{folder}' cannot be written: {os_error_reason(e, folder / LOCK_FILE)}") \
                from None
        raise
    _held[key] = 1
    try:
        yield folder
    finally:
        del _held[key]
        _release(folder, fd, created)


def post_process_lock(run: str | Path, output: str | Path | None, command: str):
    """The lock a post-process of ``run`` takes: the run's, when it writes into the run
    (``output`` None means its default folder inside the run); none when it writes elsewhere
    or the run folder does not exist."""
    if not Path(run).is_dir():
        return nullcontext(Path(run))  # no run to write into (reading it fails with its own message)
    if output is None or Path(output).resolve().is_relative_to(Path(run).resolve()):
        return run_lock(run, command)
    return nullcontext(Path(output))
