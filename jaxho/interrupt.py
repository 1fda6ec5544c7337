"""Ctrl-C and SIGTERM: a long job stops where it stands, keeps what it committed, and says so in one line.

The command line runs every subcommand inside :func:`signals_raise`: SIGINT and SIGTERM then raise
:class:`Interrupted` in the main thread, which ``jaxho.cli.main`` turns into one line on stderr (what was
kept, how to resume) and the exit status ``128 + signal`` (130 for Ctrl-C, 143 for SIGTERM). A commit (a
store's block, a training checkpoint) runs inside :func:`deferred`: a signal that arrives meanwhile is
raised once the commit is complete. Worker processes ignore both signals (:func:`worker_ignores_signals`,
their pool's initializer: Ctrl-C in a terminal reaches the whole process group), and the process that
owns them ends them when it stops (:func:`end_pool`): nothing is left running.

This module imports only the standard library.
"""

from __future__ import annotations

import contextlib
import signal
import threading
from collections.abc import Iterator

#: the signals a job stops on
SIGNALS = (signal.SIGINT, signal.SIGTERM)

_pending: list[int] = []  # signals held back by :func:`deferred`, raised when it ends
_depth = [0]
_received: list[int] = []  # every signal seen inside :func:`signals_raise`


class Interrupted(BaseException):
    """A job stopped by SIGINT or SIGTERM. A ``BaseException`` (as ``KeyboardInterrupt`` is), so that the
    ``except Exception`` of a solve or a worker does not swallow it."""

    def __init__(self, signum: int):
        super().__init__(signum)
        self.signum = int(signum)

    @property
    def name(self) -> str:
        return "Ctrl-C (SIGINT)" if self.signum == signal.SIGINT else signal.Signals(self.signum).name

    @property
    def exit_status(self) -> int:
        """``128 + signal``: 130 for SIGINT, 143 for SIGTERM (the shell's convention)."""
        return 128 + self.signum


def _handler(signum, frame) -> None:
    _received.append(signum)
    if _depth[0] > 0:
        _pending.append(signum)
        return
    raise Interrupted(signum)


@contextlib.contextmanager
def signals_raise() -> Iterator[None]:
    """SIGINT and SIGTERM raise :class:`Interrupted` inside the block (main thread only; elsewhere a no-op)."""
    if threading.current_thread() is not threading.main_thread():
        yield
        return
    _received.clear()
    old = {s: signal.signal(s, _handler) for s in SIGNALS}
    try:
        yield
    finally:
        for s, h in old.items():
            signal.signal(s, h)


def received() -> int | None:
    """The first signal seen by the innermost :func:`signals_raise` so far (``None``: none). An error that follows
    one (a worker pool broken by SIGTERM sent to the whole process group) is part of that interruption."""
    return _received[0] if _received else None


@contextlib.contextmanager
def deferred() -> Iterator[None]:
    """A signal that arrives inside the block is raised when the block has ended, so that what the block writes is
    written whole. Nests. Under :func:`signals_raise` it is raised as :class:`Interrupted`; elsewhere (``generate``
    called from Python, a notebook) SIGINT is held back the same way and then handed to the handler that was in
    place (``KeyboardInterrupt`` by default)."""
    own = threading.current_thread() is threading.main_thread() and signal.getsignal(signal.SIGINT) is not _handler
    old = signal.signal(signal.SIGINT, _handler) if own else None
    _depth[0] += 1
    try:
        yield
    finally:
        _depth[0] -= 1
        if own:
            signal.signal(signal.SIGINT, old)
        if _depth[0] == 0 and _pending:
            signum = _pending[0]
            _pending.clear()
            if not own:
                raise Interrupted(signum)
            if callable(old):
                old(signum, None)  # Python's default: KeyboardInterrupt
            elif old == signal.SIG_DFL:
                signal.raise_signal(signum)


def worker_ignores_signals() -> None:
    """A worker process's part: Ctrl-C (SIGINT, sent by a terminal to the whole process group) is ignored, so
    that only the owner stops, and SIGTERM keeps its default action: the owner's :func:`end_pool` ends the
    worker at once, without a traceback."""
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    signal.signal(signal.SIGTERM, signal.SIG_DFL)


def end_pool(pool) -> None:
    """Shut a ``concurrent.futures.ProcessPoolExecutor`` down without waiting for the work it still holds:
    queued calls cancelled, running workers terminated (their results are not wanted), and joined."""
    procs = list((getattr(pool, "_processes", None) or {}).values())
    pool.shutdown(wait=False, cancel_futures=True)
    for p in procs:
        if p.is_alive():
            p.terminate()
    for p in procs:
        p.join(timeout=10)
        if p.is_alive():
            p.kill()
            p.join(timeout=5)


@contextlib.contextmanager
def ignored() -> Iterator[None]:
    """SIGINT and SIGTERM ignored inside the block (main thread only): for the last words of a stopped job."""
    if threading.current_thread() is not threading.main_thread():
        yield
        return
    old = {s: signal.signal(s, signal.SIG_IGN) for s in SIGNALS}
    try:
        yield
    finally:
        for s, h in old.items():
            signal.signal(s, h)


@contextlib.contextmanager
def spawning_ignores_ctrl_c() -> Iterator[None]:
    """SIGINT ignored while the block starts processes (main thread only): a child inherits an ignored SIGINT
    and Python keeps it so, so a worker is immune to Ctrl-C from its first instruction on."""
    if threading.current_thread() is not threading.main_thread():
        yield
        return
    old = signal.signal(signal.SIGINT, signal.SIG_IGN)
    try:
        yield
    finally:
        signal.signal(signal.SIGINT, old)
