"""A damaged store, named: a chunk file of the committed attempts that is missing or cannot be decoded.

Zarr reads a missing chunk as its fill value (zeros) without a word, and a truncated one fails inside
its codec. A store made by this version writes every chunk, zeros included (``every_chunk_written`` in
its attributes, :meth:`~jaxho.data.store.Store.commit`), so any missing chunk of its committed attempts
is damage; in an older store only the ``task`` array's chunks are certain to exist (a task is never all
zeros). :func:`read_checked` reads an array and names the chunk file that fails to decode.
"""

from __future__ import annotations

from typing import TYPE_CHECKING

import numpy as np

from ..errors import StoreError

if TYPE_CHECKING:
    from .store import Store


def _chunk_file(store: Store, name: str, arr, i: int):
    """The file of chunk ``i`` (along the attempts) of array ``name`` (``arr``, opened)."""
    return store.path / name / arr.metadata.encode_chunk_key((i,) + (0,) * (arr.ndim - 1))


def _chunks(arr, n: int) -> range:
    """The chunks along the attempts that hold the first ``n`` attempts (none for an array of empty rows)."""
    if n == 0 or 0 in arr.shape[1:]:
        return range(0)
    return range(-(-n // arr.chunks[0]))


def _attempts(arr, i: int, n: int) -> str:
    c = arr.chunks[0]
    return f"attempts {i * c}-{min((i + 1) * c, n) - 1}"


def missing_chunk(store: Store) -> str | None:
    """A sentence naming the first missing chunk file of the committed attempts, or ``None``."""
    n = store.committed
    names = list(store.spec) if store.group.attrs.get("every_chunk_written") else ["task"]
    for name in names:
        arr = store.group[name]
        for i in _chunks(arr, n):
            f = _chunk_file(store, name, arr, i)
            if not f.is_file():
                return f"array {name!r} has no chunk file {f.relative_to(store.path)} ({_attempts(arr, i, n)})"
    return None


def read_checked(store: Store, name: str) -> np.ndarray:
    """The committed attempts of array ``name``; a :class:`StoreError` naming the store, the array and the chunk
    file when one cannot be read."""
    n = store.committed
    try:
        arr = store.group[name]
    except KeyError:
        raise StoreError(f"expert store {store.path} has no array {name!r}") from None
    try:
        return np.asarray(arr[:n])
    except Exception as e:  # a codec's error on a truncated or overwritten chunk: find the chunk, name it
        c = arr.chunks[0]
        for i in _chunks(arr, n):
            try:
                arr[i * c:min((i + 1) * c, n)]
            except Exception as e2:  # noqa: BLE001
                f = _chunk_file(store, name, arr, i)
                raise StoreError(f"{store.path}: chunk file {f.relative_to(store.path)} of array {name!r} "
                                 f"({_attempts(arr, i, n)}) cannot be read ({type(e2).__name__}: {e2}); the "
                                 "store is damaged (restore it from a copy, or generate a new one)") from None
        raise StoreError(f"{store.path}: array {name!r} cannot be read ({type(e).__name__}: {e})") from None
