"""Locks on the folders followme writes (training runs, imports, window cache entries).

The lock is ``fcntl.flock`` on a file ``.NAME.lock`` beside the folder ``NAME`` (beside, so a
folder that must be empty stays empty). The kernel releases a flock when its process ends,
however it ends, so a killed run never leaves its folder locked; its lock file (holding its
process id) stays until the next holder lets go. A holder removes the file before it unlocks,
and a taker checks that the file it locked is still the one at the path (else takes the new
one), so removing never lets two processes hold the lock. Where ``fcntl`` is missing (Windows)
nothing is locked.
"""

from __future__ import annotations

import os
import sys
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path

from followme_core.errors import OptionError


def lock_path(folder: Path) -> Path:
    return folder.parent / f".{folder.name}.lock"


@contextmanager
def folder_lock(folder: str | Path, what: str, wait: bool = False) -> Iterator[None]:
    """Hold the lock on ``folder`` while the block runs.

    Another process holding it: with ``wait``, block until it is released (saying so on stderr);
    else refuse (OptionError naming the holder's process id and ``what`` it is doing).
    """
    try:
        import fcntl
    except ImportError:  # no flock on this platform
        yield
        return
    folder = Path(folder)
    folder.parent.mkdir(parents=True, exist_ok=True)
    path = lock_path(folder)
    while True:
        handle = open(path, "a+")
        try:
            try:
                fcntl.flock(handle, fcntl.LOCK_EX | fcntl.LOCK_NB)
            except BlockingIOError:
                handle.seek(0)
                holder = handle.read().strip() or "unknown"
                if not wait:
                    raise OptionError(
                        f"{folder}: in use by another followme process (pid {holder}, {what}); "
                        "wait for it to finish or choose another folder"
                    ) from None
                print(f"followme: waiting for process {holder} to finish with {folder}", file=sys.stderr)
                fcntl.flock(handle, fcntl.LOCK_EX)
            if _same_file(handle, path):
                break
        except BaseException:
            handle.close()
            raise
        handle.close()  # the holder removed the file as it let go: lock the one there now
    try:
        handle.seek(0)
        handle.truncate()
        handle.write(f"{os.getpid()}\n")
        handle.flush()
        yield
    finally:
        path.unlink(missing_ok=True)
        fcntl.flock(handle, fcntl.LOCK_UN)
        handle.close()


def _same_file(handle, path: Path) -> bool:
    try:
        return os.stat(path).st_ino == os.fstat(handle.fileno()).st_ino
    except FileNotFoundError:
        return False
