"""A least-recently-used cache bounded by the estimated bytes of what it holds, not by its number of entries.

The server answers request after request in one process, and a cache counted in
entries grows with the size of what it keeps: eight groundings of 1,000-block problems
are gigabytes. Each entry here comes with an estimate of its size in bytes (the caller
knows its structure: so many atoms, operators, states), and the least recently used
entries go once the total passes the cache's budget; an entry larger than the whole
budget is never kept. Safe to use from several threads.

gideon-cd's caches that outlive a request, and their budgets (240 MiB in all):

- groundings, :data:`gideon_cd.planners.relaxed.GROUNDING_CACHE_BYTES`: 192 MiB;
- parsed domains (:mod:`gideon_cd.pddl.task`), domain graphs (:mod:`gideon_cd.pddl.domain_graph`) and
  the bundled domains loaded for matching (:mod:`gideon_cd.pddl.matching`): :data:`DOMAIN_CACHE_BYTES` each.

Those of one request die with it: a simulator's successors (:data:`gideon_cd.pddl.simulator.SUCCESSORS_BYTES`,
16 MiB) and a plan's h_FF values (:data:`gideon_cd.planners.helpful.EVALUATIONS_KEPT` states).
"""

from __future__ import annotations

import threading
from collections import OrderedDict
from collections.abc import Callable, Hashable
from typing import Generic, TypeVar

K = TypeVar("K", bound=Hashable)
V = TypeVar("V")

MIB = 1024 * 1024
DOMAIN_CACHE_BYTES = 16 * MIB  # each cache keyed by a domain's text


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

    def get_or_make(self, key: K, make: Callable[[], V], size: Callable[[V], int]) -> V:
        """The value kept for ``key``, else ``make()`` (called outside the lock, so two threads may both make
        it; the first kept wins) kept as ``size(value)`` bytes."""
        found = self.get(key)
        if found is not None:
            return found
        value = make()
        with self._lock:
            kept = self._entries.get(key)
            if kept is not None:
                self._entries.move_to_end(key)
                return kept[0]
        self.put(key, value, size(value))
        return value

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
