"""Where jaxho writes: an output directory checked before any work is done.

A command given a file where its results need a directory (``--out`` of ``generate``, ``relabel``,
``train``, ``benchmark``) is told so in one line (exit status 2), before it solves or trains anything,
rather than with a traceback from the first write minutes later.
"""

from __future__ import annotations

from pathlib import Path

from .errors import JaxhoError, OutputError


def out_directory(path: str | Path, what: str, error: type[JaxhoError] = OutputError) -> Path:
    """``path`` resolved, where a directory (``what``: e.g. ``"store directory"``, for the message) is or can be
    made: neither ``path`` nor the nearest of its parents that exists is a file. Else ``error`` naming the file."""
    p = Path(path).resolve()
    if p.exists() and not p.is_dir():
        raise error(f"{p} is a file, not a {what}")
    for parent in p.parents:
        if parent.exists():
            if not parent.is_dir():
                raise error(f"{p} cannot be made: {parent} is a file, not a directory")
            break
    return p
