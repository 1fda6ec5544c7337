"""One writer per store: an OS file lock inside the store, held by ``jaxho generate`` and ``jaxho relabel``.

The lock is ``STORE/writer.lock``, locked with ``flock(2)`` for the whole run of a writer, and holding
the writer's pid, host, command and start time (JSON) while it is held. A second writer is refused
with one line naming the holder (:class:`StoreLockedError`), or waits for it (``wait=True``,
``--wait``). The operating system releases the lock of a process that dies, however it dies
(``kill -9`` included); the next writer then finds the dead writer's record in the file, takes the lock
over and says so. A writer that ends normally empties the file before it unlocks it.

Readers (:func:`jaxho.data.load`, ``jaxho train``, ``jaxho data-summary``) take no lock: a store's
counters are written after the arrays they count (:meth:`jaxho.data.store.Store.commit`), so a reader
sees the committed prefix as it was when it opened the store.

``flock`` is local to a machine: on a network file system that does not forward it, two hosts can
both take the lock (one host's writers still exclude each other).
"""

from __future__ import annotations

import fcntl
import json
import os
import socket
import sys
import time
from collections.abc import Callable
from pathlib import Path

from .store import StoreError

#: the lock's file name inside a store
LOCK_NAME = "writer.lock"


class StoreLockedError(StoreError):
    """Another process is writing the store (its pid and host in the message)."""


def _describe(holder: dict | None) -> str:
    if not holder:
        return "another process (it has not written its name yet)"
    since = time.strftime("%Y-%m-%d %H:%M:%S", time.localtime(holder.get("since", 0)))
    what = f" ({holder['command']})" if holder.get("command") else ""
    return f"pid {holder.get('pid')} on {holder.get('host')}{what}, since {since}"


def _read(fh) -> dict | None:
    fh.seek(0)
    text = fh.read()
    if not text.strip():
        return None
    try:
        out = json.loads(text)
    except json.JSONDecodeError:
        return {"pid": "?", "host": "?", "command": f"unreadable record {text[:40]!r}"}
    return out if isinstance(out, dict) else None


def _command() -> str:
    """This process's command line as a user would type it (``jaxho generate ...``; a script's own name otherwise)."""
    prog = Path(sys.argv[0]).name if sys.argv and sys.argv[0] else "python"
    if prog in ("jaxho", "cli.py", "__main__.py"):
        prog = "jaxho"
    return " ".join([prog, *sys.argv[1:]])[:200]


class WriterLock:
    """The writer lock of the store at ``path`` (the directory must exist); a context manager.

    >>> with WriterLock(store.path).acquire():   # refused at once if another writer holds it
    ...     store.commit(...)
    """

    def __init__(self, path: str | Path, command: str | None = None):
        self.path = Path(path) / LOCK_NAME
        self.command = command if command is not None else _command()
        self._fh = None
        #: the record of a writer that died holding the lock, if :meth:`acquire` took it over
        self.took_over: dict | None = None

    @property
    def held(self) -> bool:
        return self._fh is not None

    def holder(self) -> dict | None:
        """The record of whoever holds the lock now (``None``: nobody, or a writer that left none)."""
        if not self.path.is_file():
            return None
        with open(self.path) as fh:
            return _read(fh)

    def acquire(self, wait: bool = False, say: Callable[[str], None] | None = None) -> WriterLock:
        """Take the lock. Held by another writer: :class:`StoreLockedError` naming it, or with ``wait`` block until
        it is free (``say`` is told once that this process waits). A record left by a writer that died is taken
        over, and ``say`` is told so."""
        if self._fh is not None:
            return self
        try:
            fh = open(self.path, "a+")
        except OSError as e:
            raise StoreError(f"cannot open the writer lock {self.path}: {e.strerror}") from None
        try:
            try:
                fcntl.flock(fh, fcntl.LOCK_EX | fcntl.LOCK_NB)
            except BlockingIOError:
                holder = _read(fh)
                store = self.path.parent
                if not wait:
                    raise StoreLockedError(f"{store} is being written by {_describe(holder)}; only one writer at a "
                                           "time: wait for it to finish, or rerun with --wait") from None
                if say:
                    say(f"waiting for the writer of {store}: {_describe(holder)} ...")
                fcntl.flock(fh, fcntl.LOCK_EX)
            old = _read(fh)
            if old is not None:  # the OS released a lock whose holder did not: it died holding it
                self.took_over = old
                if say:
                    say(f"took over the writer lock of {self.path.parent}: its holder, {_describe(old)}, "
                        "ended without releasing it")
            fh.seek(0)
            fh.truncate()
            fh.write(json.dumps({"pid": os.getpid(), "host": socket.gethostname(), "command": self.command,
                                 "since": time.time()}))
            fh.flush()
            os.fsync(fh.fileno())
        except BaseException:
            fh.close()
            raise
        self._fh = fh
        return self

    def release(self) -> None:
        """Empty the record and unlock (the file stays, so that the lock is always the same inode)."""
        fh, self._fh = self._fh, None
        if fh is None:
            return
        try:
            fh.seek(0)
            fh.truncate()
            fh.flush()
        finally:
            fcntl.flock(fh, fcntl.LOCK_UN)
            fh.close()

    def __enter__(self) -> WriterLock:
        return self.acquire()

    def __exit__(self, *exc) -> None:
        self.release()
