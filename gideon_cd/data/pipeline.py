"""``gideon-cd pipeline``: domains + DPGC configs -> unique, validated, leak-free train/val/test datasets.

Stages: draw problems by index from the generator, solve them in parallel
(process pool or Ray), keep the validated plans, then write the Alpaca splits.

Resume design. Everything that happened is in ``DIR/logs/journal.jsonl``: one
fsynced line per finished problem (domain, generator index, name, key, status).
A solved problem's ``.pddl`` and ``.plan`` are written atomically *before* its
journal line, so a journal line always points at complete files; files without a
line are simply rewritten. A rerun replays the journal, regenerates the same
problem stream (the generator is deterministic per index), skips the indices it
already has, first re-solves any gap a kill left below the highest finished
index, then goes on until every domain has its quota of solved problems. Which
solved problem goes to which split is a pure function of the journal and of the
batches recorded in ``DIR/manifest.json``: the solved problems of a domain in
index order take the slots of the batches in order, each batch's slot labels
being a seeded shuffle of its train/val/test counts. The split files are
rewritten (streamed, atomically) at the end of every complete run.

``--add N`` appends a batch: its N items get their own exact split sizes and
take the next solved problems; items of earlier batches keep their split, so a
val or test item never moves into train. A rerun of an interrupted ``--add N``
(same N) resumes that batch instead of adding another.

Identity is :func:`gideon_cd.data.generator.problem_key` (objects, init, goal): the
generator never repeats a key within a domain, and a problem whose key another
domain of the same dataset already drew is journaled as a ``duplicate`` and
replaced, so no problem appears twice or in two splits.

The parts live beside this module: :mod:`~gideon_cd.data.specs` (domain specs and quotas),
:mod:`~gideon_cd.data.journal` (journal lines, batches, the split assignment),
:mod:`~gideon_cd.data.executors` (where the planners run) and :mod:`~gideon_cd.data.storage`
(atomic files, the journal file, the dataset's lock).
"""

from __future__ import annotations

import json
import os
import time
from collections.abc import Iterator
from dataclasses import asdict, dataclass, field
from datetime import UTC, datetime
from pathlib import Path
from typing import TYPE_CHECKING, Any

from gideon_cd.data.dataset import DEFAULT_SPLIT, SPLITS, allocate, record, write_dataset_info, write_json_list
from gideon_cd.data.executors import SolveJob, SolveResult, make_executor
from gideon_cd.data.journal import Batch, DomainState, JournalEntry, assign_splits
from gideon_cd.data.specs import DomainSpec, domain_quotas, parse_spec, quota_text
from gideon_cd.data.storage import (
    JsonLines,
    atomic_write_json,
    atomic_write_text,
    exclusive_lock,
    file_sha256,
    remove_temporaries,
)
from gideon_cd.errors import ConfigError, GideonError
from gideon_cd.planners.base import DEFAULT_MEMORY_LIMIT_MB
from gideon_cd.planners.registry import DEFAULT_PLANNER, get_planner, resolve_name

if TYPE_CHECKING:
    from gideon_cd.data.generator import GeneratedProblem

__all__ = ["DomainSpec", "PipelineOptions", "Pipeline", "domain_quotas", "parse_spec", "run_pipeline"]

MANIFEST_VERSION = 1
_FAILURE_SAMPLES = 50


@dataclass
class PipelineOptions:
    """What ``gideon-cd pipeline`` was asked for: the domains, the output folder, the counts, the planner
    and its limits, and where the planners run (``executor`` ``"process"`` or ``"ray"``)."""

    specs: list[DomainSpec]
    out: Path
    total: int | None = None
    add: int | None = None
    split: tuple[float, float, float] = DEFAULT_SPLIT
    planner: str = DEFAULT_PLANNER
    planner_options: dict = field(default_factory=dict)
    workers: int = 0
    seed: int = 0
    time_limit: float = 60.0
    memory_limit_mb: int = DEFAULT_MEMORY_LIMIT_MB
    executor: str = "process"
    ray_address: str | None = None
    progress: bool = True


def _now() -> str:
    return datetime.now(UTC).isoformat(timespec="seconds")


@dataclass(frozen=True)
class _Attempt:
    """A problem handed to a planner and not finished yet."""

    state: DomainState
    index: int
    problem: GeneratedProblem


@dataclass
class _RunStats:
    """What this run did, for the manifest's ``runs`` entry."""

    solved: int = 0
    attempted: int = 0
    planner_s: float = 0.0

    def add(self, entry: JournalEntry) -> None:
        self.attempted += 1
        self.planner_s += entry.time_s
        self.solved += entry.solved


class Pipeline:
    """One run of the pipeline over an output folder (create, resume or ``--add``)."""

    def __init__(self, options: PipelineOptions) -> None:
        self.o = options
        if not options.specs:
            raise ConfigError("give at least one domain SPEC")
        names = [s.name for s in options.specs]
        if len(set(names)) != len(names):
            raise ConfigError(f"a domain appears twice among the specs: {', '.join(names)}")
        get_planner(options.planner, **options.planner_options)  # unknown names fail before any work
        self.out = Path(options.out)
        self.manifest_path = self.out / "manifest.json"
        self.journal = JsonLines(self.out / "logs" / "journal.jsonl", sort_keys=True)
        self.log_path = self.out / "logs" / "pipeline.log"
        self.identity = self._identity()
        self.states: dict[str, DomainState] = {}
        self.claimed: dict[str, str] = {}  # problem key -> the domain that drew it first
        self.failures: list[dict[str, str]] = []

    # --- manifest and batches -------------------------------------------------------------------

    def _identity(self) -> dict:
        from gideon_cd.data.dpgc import load_dpgc

        domains = []
        for i, spec in enumerate(self.o.specs):
            load_dpgc(spec.config_file, spec.domain_file)  # a bad config fails here, with its JSON path
            domains.append(
                {
                    "name": spec.name,
                    "domain_file": str(spec.domain_file),
                    "config_file": str(spec.config_file),
                    "domain_sha256": file_sha256(spec.domain_file),
                    "config_sha256": file_sha256(spec.config_file),
                    "seed": self.o.seed + i,
                }
            )
        return {
            "domains": domains,
            "seed": self.o.seed,
            "split": list(self.o.split),
            "planner": resolve_name(self.o.planner),
            "planner_options": self.o.planner_options,
        }

    def _load_manifest(self) -> dict | None:
        if not self.manifest_path.is_file():
            return None
        try:
            manifest = json.loads(self.manifest_path.read_text())
        except json.JSONDecodeError as exc:
            raise GideonError(f"manifest is not valid JSON: {exc}", file=str(self.manifest_path)) from None
        return manifest

    def _check_same(self, manifest: dict) -> None:
        def strip(ident: dict) -> dict:
            return {
                **ident,
                "domains": [
                    {k: v for k, v in d.items() if k != "domain_file" and k != "config_file"} for d in ident["domains"]
                ],
            }

        old = {k: manifest.get(k) for k in self.identity}
        if strip(old) != strip(self.identity):
            changed = [k for k in self.identity if strip(old).get(k) != strip(self.identity).get(k)]
            raise ConfigError(
                f"{self.out} holds a dataset built with other settings ({', '.join(changed)} differ); "
                "rerun it with its own settings or choose another --out",
                file=str(self.manifest_path),
            )

    def _batch(self, kind: str, n: int) -> Batch:
        quotas = domain_quotas(self.o.specs, n, f"--{kind}")  # a batch's kind is the option that asked for it
        return Batch(kind, n, quotas, allocate(quotas, self.o.split))

    def _plan_batches(self) -> tuple[dict, list[Batch]]:
        manifest = self._load_manifest()
        if manifest is None:
            if self.o.add is not None:
                raise ConfigError(f"--add grows an existing dataset, but {self.out} has none; use --total")
            total = self.o.total if self.o.total is not None else sum(domain_quotas(self.o.specs, None).values())
            return {}, [self._batch("total", total)]
        self._check_same(manifest)
        batches = [Batch.from_dict(b) for b in manifest.get("batches", [])]
        if self.o.add is None:
            first = batches[0]
            # the quotas this command asks for (--total, NAME=COUNT or both) must be those it was built with
            counted = all(spec.count is not None for spec in self.o.specs)
            asked = domain_quotas(self.o.specs, self.o.total if self.o.total is not None or counted else first.n)
            if asked != first.quotas:
                raise ConfigError(
                    f"{self.out} was built with {quota_text(first.quotas)}, not {quota_text(asked)} "
                    f"(--total {first.n}, not {sum(asked.values())}); rerun it with those counts, "
                    "or use --add N to grow it",
                    file=str(self.manifest_path),
                )
            return manifest, batches
        last = batches[-1]
        if not last.complete:
            if last.kind == "add" and last.n == self.o.add:
                return manifest, batches  # resume the interrupted --add
            raise ConfigError(
                "the last run on this dataset did not finish; rerun that command first", file=str(self.manifest_path)
            )
        return manifest, [*batches, self._batch("add", self.o.add)]

    def _write_manifest(self, batches: list[Batch], runs: list[dict], splits: dict[str, int] | None = None) -> None:
        manifest = {
            "version": MANIFEST_VERSION,
            **self.identity,
            "time_limit_s": self.o.time_limit,
            "memory_limit_mb": self.o.memory_limit_mb,
            "batches": [asdict(b) for b in batches],
            "counts": {name: st.counts() for name, st in self.states.items()},
            "splits": splits,
            "failures": self.failures[-_FAILURE_SAMPLES:],
            "runs": runs,
        }
        atomic_write_json(self.manifest_path, manifest)

    def _log(self, line: str) -> None:
        self.log_path.parent.mkdir(parents=True, exist_ok=True)
        with self.log_path.open("a", encoding="utf-8") as handle:
            handle.write(f"{_now()} {line}\n")

    # --- the run --------------------------------------------------------------------------------

    def run(self) -> dict:
        manifest, batches = self._plan_batches()
        self.out.mkdir(parents=True, exist_ok=True)
        # the lock dies with this process, and the worker pool it forks neither inherits it nor outlives it
        with exclusive_lock(self.out / "logs" / "lock", "another pipeline run is writing this dataset", names=self.out):
            self._remove_stale_temporaries()
            return self._run(manifest, batches)

    def _remove_stale_temporaries(self) -> None:
        """Temporary files a kill left mid-write (never renamed, so never part of the dataset)."""
        folders = [self.out, self.out / "dataset", self.out / "logs"]
        folders += [self.out / s.name / sub for s in self.o.specs for sub in ("problems", "plans")]
        for folder in folders:
            remove_temporaries(folder)

    def _replay_journal(self, batches: list[Batch]) -> None:
        """The domains' states as the journal left them, and which domain drew each problem."""
        self.states = {
            d["name"]: DomainState(spec, d["seed"]) for spec, d in zip(self.o.specs, self.identity["domains"])
        }
        for st in self.states.values():
            st.need = sum(b.quotas[st.name] for b in batches)
        for data in self.journal.entries():
            st = self.states.get(data.get("domain"))
            if st is not None:
                entry = JournalEntry.from_dict(data)
                st.record(entry)
                self.claimed.setdefault(entry.key, entry.domain)

    def _run(self, manifest: dict, batches: list[Batch]) -> dict:
        self._replay_journal(batches)
        runs = list(manifest.get("runs", []))
        self.failures = list(manifest.get("failures", []))
        run_info = {"started": _now(), "planner": self.identity["planner"], "workers": self._workers()}
        runs.append(run_info)
        self._write_manifest(batches, runs)
        self._log(
            f"run started: {json.dumps({k: b.n for k, b in enumerate(batches)})} batches, "
            f"planner {self.identity['planner']}"
        )
        start = time.perf_counter()
        stats = self._solve_all()
        run_info.update(
            solve_wall_s=round(time.perf_counter() - start, 3),
            attempted=stats.attempted,
            solved=stats.solved,
            mean_planner_s=round(stats.planner_s / stats.attempted, 4) if stats.attempted else None,
        )
        for st in self.states.values():
            if len(st.solved) < st.need:
                self._write_manifest(batches, runs)
                raise GideonError(f"domain {st.name}: the generator ran out of problems before the quota")
        t = time.perf_counter()
        splits = self._assemble(batches)
        run_info["write_wall_s"] = round(time.perf_counter() - t, 3)
        run_info["finished"] = _now()
        for b in batches:
            b.complete = True
        self._write_manifest(batches, runs, splits)
        self._log(f"run finished: splits {splits}, solved {stats.solved} of {stats.attempted} attempted this run")
        self.journal.close()
        return json.loads(self.manifest_path.read_text())

    def _workers(self) -> int:
        return self.o.workers if self.o.workers and self.o.workers > 0 else (os.cpu_count() or 1)

    def _job(self, st: DomainState, text: str) -> SolveJob:
        return SolveJob(
            planner=self.o.planner,
            domain=st.spec.domain_file.read_text(),
            problem=text,
            time_limit=self.o.time_limit,
            memory_limit_mb=self.o.memory_limit_mb,
            options=self.o.planner_options,
        )

    def _solve_all(self) -> _RunStats:
        """Solve until every domain has its quota (and any gap below its highest index is filled)."""
        from gideon_cd.data.progress import progress_bar

        stats = _RunStats()
        if all(not st.wants_more() for st in self.states.values()):
            return stats
        workers = self._workers()
        executor = make_executor(self.o.executor, workers, self.o.ray_address)
        inflight: dict[Any, _Attempt] = {}
        try:
            with progress_bar(self.o.progress) as progress:
                bars = {
                    st.name: progress.add_task(
                        f"solve {st.name}", total=st.need, completed=min(len(st.solved), st.need)
                    )
                    for st in self.states.values()
                }
                while self._fill(executor, inflight, workers * 2):
                    for handle, result in executor.wait(inflight):
                        attempt = inflight.pop(handle)
                        st = attempt.state
                        st.inflight -= 1
                        stats.add(self._finish(attempt, result))
                        progress.update(
                            bars[st.name],
                            completed=min(len(st.solved), st.need),
                            description=f"solve {st.name} ({st.failed} failed)",
                        )
        except BaseException:
            executor.close(cancel=True)
            raise
        executor.close()
        return stats

    def _fill(self, executor, inflight: dict[Any, _Attempt], capacity: int) -> bool:
        """Submit candidates, domain by domain in turn, up to ``capacity`` in flight; whether any is in flight."""
        progress_made = True
        while len(inflight) < capacity and progress_made:
            progress_made = False
            for st in self.states.values():
                if len(inflight) >= capacity or not st.wants_more():
                    continue
                candidate = st.next_candidate()
                if candidate is None:
                    continue
                progress_made = True
                attempt = _Attempt(st, *candidate)
                owner = self.claimed.setdefault(attempt.problem.key, st.name)
                if owner != st.name:
                    self._finish(attempt, SolveResult("duplicate", message=f"same problem as in {owner}"))
                    continue
                inflight[executor.submit(self._job(st, attempt.problem.text))] = attempt
                st.inflight += 1
        return bool(inflight)

    def _finish(self, attempt: _Attempt, result: SolveResult) -> JournalEntry:
        """Keep a solved problem's files, then journal the outcome (files first: a line means complete files)."""
        st, problem = attempt.state, attempt.problem
        entry = JournalEntry(
            st.name,
            attempt.index,
            problem.name,
            problem.key,
            result.status,
            result.length,
            result.time_s,
            result.message,
        )
        if entry.solved:
            folder = self.out / st.name
            atomic_write_text(folder / "problems" / f"{problem.name}.pddl", problem.text)
            atomic_write_text(folder / "plans" / f"{problem.name}.plan", result.plan)
        else:
            self._log(f"{st.name} {problem.name}: {entry.status}: {entry.message}")
            if entry.status != "duplicate":
                self.failures.append(entry.failure())
        self.journal.append(asdict(entry))
        st.record(entry)
        return entry

    # --- assembly -------------------------------------------------------------------------------

    def _assemble(self, batches: list[Batch]) -> dict[str, int]:
        from gideon_cd.data.progress import progress_bar

        assignments = assign_splits(self.states, batches, self.o.seed)
        folder = self.out / "dataset"
        texts = {name: st.spec.domain_file.read_text() for name, st in self.states.items()}
        sizes = {}
        with progress_bar(self.o.progress) as progress:
            bar = progress.add_task("write dataset", total=sum(len(v) for v in assignments.values()))

            def records(entries: list[JournalEntry]) -> Iterator[dict]:
                for entry in entries:
                    base = self.out / entry.domain
                    problem = (base / "problems" / f"{entry.name}.pddl").read_text()
                    plan = (base / "plans" / f"{entry.name}.plan").read_text()
                    progress.advance(bar)
                    yield record(entry.domain, texts[entry.domain], problem, plan, entry.key)

            for split in SPLITS:
                sizes[split] = write_json_list(folder / f"{split}.json", records(assignments[split]))
        write_dataset_info(folder)
        return sizes


def run_pipeline(options: PipelineOptions) -> dict:
    """Build (or resume, or grow) the dataset in ``options.out``; returns the final manifest."""
    return Pipeline(options).run()
