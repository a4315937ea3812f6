"""A least-recently-used cache bounded by the estimated bytes of what it holds, not by its number of entries.

The server answers request after request in one process, and a cache counted in
entries grows with the size of what it keeps: eight groundings of 1,000-block problems
are gigabytes. Each entry here comes with an estimate of its size in bytes (the caller
knows its structure: so many atoms, operators, states), and the least recently used
entries go once the total passes the cache's budget; an entry larger than the whole
budget is never kept. Safe to use from several threads.
"""

from __future__ import annotations

import threading
from collections import OrderedDict
from collections.abc import Hashable
from typing import Generic, TypeVar

K = TypeVar("K", bound=Hashable)
V = TypeVar("V")

MIB = 1024 * 1024


class SizedCache(Generic[K, V]):
    """At most ``max_bytes`` of entries (by the sizes given to :meth:`put`), least recently used first out."""

    def __init__(self, max_bytes: int) -> None:
        self.max_bytes = max_bytes
        self._entries: OrderedDict[K, tuple[V, int]] = OrderedDict()
        self._bytes = 0
        self._lock = threading.Lock()

    def get(self, key: K) -> V | None:
        """The value kept for ``key`` (now the most recently used), or ``None``."""
        with self._lock:
            found = self._entries.get(key)
            if found is None:
                return None
            self._entries.move_to_end(key)
            return found[0]

    def put(self, key: K, value: V, size: int) -> bool:
        """Keep ``value`` for ``key`` as ``size`` bytes, dropping the least recently used entries to stay within
        the budget; whether it was kept (a value larger than the whole budget is not)."""
        with self._lock:
            old = self._entries.pop(key, None)
            if old is not None:
                self._bytes -= old[1]
            if size > self.max_bytes:
                return False
            self._entries[key] = (value, size)
            self._bytes += size
            while self._bytes > self.max_bytes:
                _, (_, dropped) = self._entries.popitem(last=False)
                self._bytes -= dropped
            return True

    def clear(self) -> None:
        with self._lock:
            self._entries.clear()
            self._bytes = 0

    @property
    def bytes(self) -> int:
        """The estimated bytes of the entries kept now."""
        return self._bytes

    def __len__(self) -> int:
        return len(self._entries)
