"""The pipeline's record of what happened: journal lines, batches, and what they say about each domain.

``logs/journal.jsonl`` holds one :class:`JournalEntry` per finished problem and ``manifest.json`` the
:class:`Batch` list; :class:`DomainState` is one domain's view of the journal plus its live problem
stream, and :func:`assign_splits` decides from them alone which solved problem goes to which split
(see :mod:`gideon_cd.data.pipeline` for the resume design).
"""

from __future__ import annotations

import random
from collections.abc import Iterator
from dataclasses import dataclass, fields
from typing import TYPE_CHECKING, Any

from gideon_cd.data.dataset import SPLITS
from gideon_cd.data.specs import DomainSpec
from gideon_cd.errors import GideonError

if TYPE_CHECKING:
    from gideon_cd.data.generator import GeneratedProblem

_UNBOUNDED = 10**12


@dataclass(frozen=True)
class JournalEntry:
    """One finished problem, as one line of ``logs/journal.jsonl``."""

    domain: str
    index: int  # the generator index of the problem in its domain's stream
    name: str
    key: str  # :func:`gideon_cd.data.generator.problem_key`
    status: str  # "solved", a planner failure status, or "duplicate"
    length: int = 0
    time_s: float = 0.0
    message: str = ""

    @classmethod
    def from_dict(cls, data: dict[str, Any]) -> JournalEntry:
        names = {f.name for f in fields(cls)}
        return cls(**{k: v for k, v in data.items() if k in names})

    @property
    def solved(self) -> bool:
        return self.status == "solved"

    def failure(self) -> dict[str, str]:
        """What the manifest keeps of a failure."""
        return {"domain": self.domain, "name": self.name, "status": self.status, "message": self.message}


@dataclass
class Batch:
    """One ``--total`` or ``--add`` run's share of the dataset: its quotas and exact split sizes."""

    kind: str  # "total" | "add"
    n: int
    quotas: dict[str, int]
    sizes: dict[str, list[int]]  # per domain: [train, val, test]
    complete: bool = False

    @classmethod
    def from_dict(cls, data: dict[str, Any]) -> Batch:
        return cls(data["kind"], data["n"], data["quotas"], data["sizes"], bool(data.get("complete")))


class DomainState:
    """What the journal says about one domain, plus its live candidate stream."""

    def __init__(self, spec: DomainSpec, seed: int) -> None:
        self.spec = spec
        self.seed = seed
        self.finished: dict[int, str] = {}  # index -> status
        self.solved: dict[int, JournalEntry] = {}  # index -> its entry
        self.inflight = 0
        self.max_index = 0
        self.need = 0
        self._stream: Iterator[GeneratedProblem] | None = None
        self._next_index = 1
        self._ahead: tuple[int, GeneratedProblem] | None = None  # the next candidate, drawn but not taken

    @property
    def name(self) -> str:
        return self.spec.name

    @property
    def failed(self) -> int:
        return len(self.finished) - len(self.solved)

    def record(self, entry: JournalEntry) -> None:
        self.finished[entry.index] = entry.status
        self.max_index = max(self.max_index, entry.index)
        if entry.solved:
            self.solved[entry.index] = entry

    def next_candidate(self) -> tuple[int, GeneratedProblem] | None:
        """The next generator index this run has not finished, and its problem (taken: it is not given again)."""
        candidate, self._ahead = self._peek(), None
        return candidate

    def wants_more(self) -> bool:
        """Whether the quota lacks solved problems (counting those in flight), or a kill left a gap below the
        highest finished index. A finished domain wants nothing, so rerunning a finished dataset does no work."""
        if len(self.solved) + self.inflight < self.need:
            return True
        ahead = self._peek()
        return ahead is not None and ahead[0] <= self.max_index

    def _peek(self) -> tuple[int, GeneratedProblem] | None:
        if self._ahead is None:
            from gideon_cd.data.generator import generate_problems

            if self._stream is None:
                spec = self.spec
                self._stream = generate_problems(spec.domain_file, spec.config_file, _UNBOUNDED, seed=self.seed)
            for problem in self._stream:
                index = self._next_index
                self._next_index += 1
                if index not in self.finished:
                    self._ahead = index, problem
                    break
        return self._ahead

    def counts(self) -> dict[str, Any]:
        failures: dict[str, int] = {}
        for status in self.finished.values():
            if status != "solved":
                failures[status] = failures.get(status, 0) + 1
        used = min(len(self.solved), self.need)
        return {
            "attempted": len(self.finished),
            "solved": len(self.solved),
            "used": used,
            "unused_solved": len(self.solved) - used,
            "failures": dict(sorted(failures.items())),
        }


def slot_labels(sizes: list[int], seed: int, domain: str, batch: int) -> list[str]:
    """Batch ``batch``'s split labels for ``domain``'s slots: its train/val/test counts in a seeded shuffle."""
    labels = [split for split, n in zip(SPLITS, sizes) for _ in range(n)]
    random.Random(f"{seed}/{domain}/{batch}").shuffle(labels)
    return labels


def assign_splits(states: dict[str, DomainState], batches: list[Batch], seed: int) -> dict[str, list[JournalEntry]]:
    """Per split: the solved entries that take its slots, in domain order then index order.

    A pure function of the journal (``states``) and the manifest's batches: the solved problems of a
    domain in index order take the slots of the batches in order.
    """
    out: dict[str, list[JournalEntry]] = {s: [] for s in SPLITS}
    seen: dict[str, str] = {}
    for name, st in states.items():
        labels = [label for b, batch in enumerate(batches) for label in slot_labels(batch.sizes[name], seed, name, b)]
        solved = [st.solved[i] for i in sorted(st.solved)][: len(labels)]
        for label, entry in zip(labels, solved):
            if entry.key in seen:
                raise GideonError(f"internal error: problem {entry.key[:12]} would be in {seen[entry.key]} and {label}")
            seen[entry.key] = label
            out[label].append(entry)
    return out
