"""One writer per results folder: an OS file lock that every verb that writes takes, released by the
kernel when its process ends, so a kill -9 leaves nothing stale. Readers (`report`, `ui`) do not take it."""

from __future__ import annotations

import contextlib
import fcntl
import os
from collections.abc import Iterator
from pathlib import Path

LOCK_NAME = ".writer.lock"


class FolderBusyError(RuntimeError):
    """Another process holds the results folder's lock, or the folder cannot be written."""


@contextlib.contextmanager
def writer_lock(root: Path) -> Iterator[None]:
    """Hold `<root>/.writer.lock` (created, with the folder, if needed) for the duration; the file holds
    the holder's pid so that a refused writer can name it. A folder this made and left holding only the
    lock file (the work failed before writing anything) is removed again."""
    made = not root.exists()
    try:
        root.mkdir(parents=True, exist_ok=True)
        fd = os.open(root / LOCK_NAME, os.O_RDWR | os.O_CREAT, 0o644)
    except OSError as error:
        raise FolderBusyError(f"{root}: cannot write the results folder ({error.strerror}); choose another "
                         "with --results") from None
    try:
        fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
    except BlockingIOError:
        holder = os.pread(fd, 32, 0).decode(errors="replace").strip() or "unknown"
        os.close(fd)
        raise FolderBusyError(f"{root}: in use by another apdt process (pid {holder}); wait for it to end or "
                         "use another --results") from None
    try:
        os.ftruncate(fd, 0)
        os.pwrite(fd, f"{os.getpid()}\n".encode(), 0)
        yield
    finally:
        if made and [p.name for p in root.iterdir()] == [LOCK_NAME]:
            with contextlib.suppress(OSError):  # another process may be opening it right now
                (root / LOCK_NAME).unlink()
                root.rmdir()
        os.close(fd)  # releases the lock
