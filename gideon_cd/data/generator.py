"""Draw random, unique PDDL problems for a domain from a DPGC file.

Reproducibility: problem ``i`` (its name is ``<problem_prefix>_<i>``) is drawn
from its own random stream, seeded by the text ``"<seed>/<i>"`` (string seeds
hash with SHA-512, so the stream is independent of ``PYTHONHASHSEED``). A draw
that repeats a known problem (its :func:`problem_key` is among the keys seen so
far or in ``exclude_keys``), has a goal that holds initially (unless the config
sets ``constraints.allow_trivial``), or cannot satisfy its mutex pools, is
discarded and the same stream drawn again. So ``generate_problems(..., n=k,
start_index=i, exclude_keys=E)`` yields exactly the problems a full run yields at
indices ``i .. i+k-1`` when ``E`` holds the keys that run had seen before index
``i``: a resumed or parallel pipeline can ask for problems by index.
"""

from __future__ import annotations

import hashlib
import json
import os
import random
from collections.abc import Iterable, Iterator
from dataclasses import dataclass, replace
from pathlib import Path

from gideon_cd.data.dpgc import DPGC, ObjectPool, PredicatePool, StateSpec, load_dpgc, tag_offsets
from gideon_cd.data.samplers import SamplerRefusal, StructureDraw
from gideon_cd.errors import ConfigError
from gideon_cd.pddl.logic import (
    And,
    Atom,
    Equals,
    Formula,
    GroundAtom,
    Not,
    Or,
    Quantified,
    format_atom,
    format_formula,
)
from gideon_cd.pddl.simulator import Simulator, State
from gideon_cd.pddl.task import Task, load_task, parse_task
from gideon_cd.pddl.writer import ProblemWriter

MAX_ATTEMPTS = 1000
"""Draws allowed for one problem index before the config is declared unable to give more problems."""


@dataclass(frozen=True)
class GeneratedProblem:
    """One generated problem: its name (``<prefix>_<i>``), PDDL text and identity key."""

    name: str
    text: str
    key: str


# --- identity -------------------------------------------------------------------------------


def canonical_formula(formula: Formula) -> str:
    """Text of ``formula`` that ignores the order and repetition of ``and``/``or`` parts."""
    if isinstance(formula, (And, Or)):
        cls = type(formula)
        flat: list[Formula] = []
        stack = list(reversed(formula.parts))
        while stack:
            part = stack.pop()
            if isinstance(part, cls):
                stack.extend(reversed(part.parts))
            else:
                flat.append(part)
        parts = sorted({canonical_formula(p) for p in flat})
        if len(parts) == 1:
            return parts[0]
        return "(" + ("and" if cls is And else "or") + "".join(" " + p for p in parts) + ")"
    if isinstance(formula, Not):
        return f"(not {canonical_formula(formula.arg)})"
    if isinstance(formula, Quantified):
        variables = " ".join(f"{name} - {typ}" for name, typ in formula.variables)
        return f"({formula.kind} ({variables}) {canonical_formula(formula.body)})"
    assert isinstance(formula, (Atom, Equals))
    return format_formula(formula)


def _key(objects: Iterable[tuple[str, str]], init: Iterable[GroundAtom], goal: Formula) -> str:
    payload = {
        "objects": sorted(f"{name} - {typ}" for name, typ in objects),
        "init": sorted({format_atom(a) for a in init}),
        "goal": canonical_formula(goal),
    }
    return hashlib.sha256(json.dumps(payload, separators=(",", ":")).encode("utf-8")).hexdigest()


def problem_key(task: Task) -> str:
    """Identity of a problem: sha256 of its typed objects, initial facts and canonical goal.

    File names, the problem name, fact order and layout do not change it; the
    domain's constants are left out (they belong to the domain).
    """
    objects = ((o, t) for o, t in task.objects.items() if o not in task.domain_constants)
    return _key(objects, task.init, task.goal)


def problem_key_from_text(domain: str, problem: str) -> str:
    """:func:`problem_key` of a problem given as PDDL text, over a domain given as text."""
    return problem_key(parse_task(domain, problem))


def problem_key_from_file(domain: str | os.PathLike, problem: str | os.PathLike) -> str:
    """:func:`problem_key` of the problem file ``problem`` over the domain file ``domain``."""
    return problem_key(load_task(domain, problem))


# --- drawing --------------------------------------------------------------------------------


class _Redraw(Exception):
    """This draw cannot satisfy a mutex or ring constraint; draw again."""


class _Draw:
    """The random choices of one attempt at one problem."""

    def __init__(self, config: DPGC, rng: random.Random) -> None:
        self.config = config
        self.rng = rng
        self.sizes: dict[str, int] = {}
        for name, pool in config.objects_pools.items():
            lo, hi = pool.count if pool.count_of is None else pool.count_add
            size = lo if lo == hi else rng.randint(lo, hi)
            self.sizes[name] = size if pool.count_of is None else self.sizes[pool.count_of] + size
        self.used: dict[str, dict[int, object]] = {name: {} for name in config.objects_pools}
        self.instance = 0
        self.structure_facts = self._structures() if config.structures else {}

    def _structures(self) -> dict[str, tuple[GroundAtom, ...]]:
        """Every structure of the config, drawn in order; a sampler that cannot be satisfied redraws."""
        pools = self.config.objects_pools
        draw = StructureDraw({name: pool.names[: self.sizes[name]] for name, pool in pools.items()})
        try:
            return {s.name: draw.run(s, self.rng) for s in self.config.structures}
        except SamplerRefusal:
            raise _Redraw from None

    def objects(self) -> dict[str, str]:
        types = self.config.object_types
        result: dict[str, str] = {}
        for name, pool in self.config.objects_pools.items():
            for obj in pool.names[: self.sizes[name]]:
                result.setdefault(obj, types[obj])
        return result

    def state(self, spec: StateSpec) -> list[GroundAtom]:
        pools = list(spec.pools)
        for group, weights in spec.mutex_groups:
            pools.append(self._choose_pool(group, weights))
        facts: list[GroundAtom] = []
        for name in pools:
            facts.extend(self.instantiate(self.config.predicates_pools[name]))
        for name in spec.structures:
            facts.extend(self.structure_facts[name])
        return facts

    def _choose_pool(self, group: tuple[str, ...], weights: tuple[float, ...]) -> str:
        if len(group) == 1:
            return group[0]
        x = self.rng.random()
        for name, w in zip(group, weights):
            x -= w
            if x < 0:
                return name
        return next(n for n, w in zip(reversed(group), reversed(weights)) if w > 0)

    def instantiate(self, pool: PredicatePool) -> list[GroundAtom]:
        """The facts of one instantiation of a predicate pool (sync tags are local to it)."""
        self.instance += 1
        rng = self.rng
        counts = {}
        for spec in pool.predicates:
            lo, hi = spec.count
            counts[spec.path] = lo if lo == hi else rng.randint(lo, hi)
        offsets = (
            tag_offsets(pool, self.config.objects_pools, counts)
            if any(ref.tag for spec in pool.predicates for ref in spec.args)
            else {}
        )
        bases: dict[str, int] = {}
        facts: list[GroundAtom] = []
        for spec in pool.predicates:
            cursors: dict[str, int] = {}
            for j in range(counts[spec.path]):
                keep = spec.probability >= 1.0 or rng.random() < spec.probability
                args = []
                for ref in spec.args:
                    pool_ = self.config.objects_pools[ref.pool]
                    if ref.tag is None:
                        index = self._plain(pool_, cursors, keep)
                    else:
                        if ref.tag not in bases:
                            bases[ref.tag] = self._base(ref.tag, ref.pool, offsets[ref.tag])
                        index = self._tagged(pool_, bases[ref.tag], ref.offset + (j if pool_.sequential else 0))
                        if keep and pool_.mutex:
                            self._mark(pool_, index, ("tag", self.instance, ref.tag))
                    args.append(pool_.names[index])
                if keep:
                    facts.append((spec.predicate, *args))
        return facts

    def _plain(self, pool: ObjectPool, cursors: dict[str, int], keep: bool) -> int:
        n = self.sizes[pool.name]
        used = self.used[pool.name] if pool.mutex else {}
        if pool.sequential:
            start = cursors.get(pool.name, 0)
            index = next(((start + s) % n for s in range(n) if (start + s) % n not in used), None)
            if index is None:
                raise _Redraw
            cursors[pool.name] = index + 1
        else:
            choices = [i for i in range(n) if i not in used] if used else range(n)
            if not choices:
                raise _Redraw
            index = choices[self.rng.randrange(len(choices))]
        if keep and pool.mutex:
            self.used[pool.name][index] = object()
        return index

    def _base(self, tag: str, first_pool: str, per_pool: dict[str, tuple[set[int], str]]) -> int:
        """Draw a base index for ``tag`` that keeps every shifted index legal (ring, mutex)."""
        pools = self.config.objects_pools
        candidates = []
        for b in range(self.sizes[first_pool]):
            ok = True
            for name, (offs, _) in per_pool.items():
                pool, n = pools[name], self.sizes[name]
                for off in offs:
                    i = b + off
                    if not pool.ring and not 0 <= i < n:
                        ok = False
                        break
                    if pool.mutex and i % n in self.used[name]:
                        ok = False
                        break
                if not ok:
                    break
            if ok:
                candidates.append(b)
        if not candidates:
            raise _Redraw
        return candidates[self.rng.randrange(len(candidates))]

    def _tagged(self, pool: ObjectPool, base: int, offset: int) -> int:
        n = self.sizes[pool.name]
        index = base + offset
        if not pool.ring and not 0 <= index < n:
            raise _Redraw
        return index % n

    def _mark(self, pool: ObjectPool, index: int, owner: tuple) -> None:
        used = self.used[pool.name]
        if used.get(index, owner) != owner:
            raise _Redraw
        used[index] = owner


class ProblemGenerator:
    """Draws problem ``i`` of a config deterministically; keeps counts of discarded draws."""

    def __init__(self, domain: Task | str | os.PathLike, config: DPGC | str | Path | dict, seed: int = 0) -> None:
        self.config = config if isinstance(config, DPGC) else load_dpgc(config, domain)
        self.seed = seed
        self.duplicates = 0
        self.trivial = 0
        self.unsatisfiable = 0
        self._simulators: dict[tuple, Simulator] = {}
        self._const_init = frozenset(self.config.constant_init)
        self._writer = ProblemWriter(self.config.domain_name, self.config.constant_init)  # constant facts first

    def problem(self, index: int, seen: set[str] | frozenset[str] = frozenset()) -> GeneratedProblem:
        """Problem ``index``: the first draw of its stream that is new (not in ``seen``) and not trivial."""
        rng = random.Random(f"{self.seed}/{index}")
        name = f"{self.config.problem_prefix}_{index}"
        for _ in range(MAX_ATTEMPTS):
            try:
                draw = _Draw(self.config, rng)
                objects = draw.objects()
                init = _unique(draw.state(self.config.init_state), self._const_init)
                goal_atoms = _unique(draw.state(self.config.goal_state), ())
            except _Redraw:
                self.unsatisfiable += 1
                continue
            goal = And(tuple(self.config.constant_goal) + tuple(Atom(a[0], a[1:]) for a in goal_atoms))
            all_init = self._const_init.union(init)
            key = _key(objects.items(), all_init, goal)
            if key in seen:
                self.duplicates += 1
                continue
            if not self.config.allow_trivial and self._holds(goal, objects, all_init):
                self.trivial += 1
                continue
            return GeneratedProblem(name, self._writer(name, objects.items(), init, goal), key)
        raise ConfigError(
            f"the config cannot produce another distinct problem: {MAX_ATTEMPTS} draws for {name} were all "
            f"duplicates ({self.duplicates} so far), trivial ({self.trivial}) or could not satisfy the mutex "
            f"pools ({self.unsatisfiable}); widen the pools or ask for fewer problems",
            file=self.config.file,
        )

    def _holds(self, goal: And, objects: dict[str, str], init: frozenset[GroundAtom]) -> bool:
        if all(isinstance(p, Atom) for p in goal.parts):
            return all((p.predicate, *p.args) in init for p in goal.parts)
        signature = tuple(objects.items())
        sim = self._simulators.get(signature)
        if sim is None:
            domain = self.config.domain
            all_objects = {**{c: domain.objects[c] for c in domain.domain_constants}, **objects}
            sim = self._simulators[signature] = Simulator(replace(domain, objects=all_objects))
        return sim.holds(goal, State(init), {})


def _unique(facts: list[GroundAtom], known: Iterable[GroundAtom]) -> list[GroundAtom]:
    """``facts`` without repeats and without those already in ``known``, first occurrences kept."""
    seen = set(known)
    result = []
    for fact in facts:
        if fact not in seen:
            seen.add(fact)
            result.append(fact)
    return result


def generate_problems(
    domain_path: Task | str | os.PathLike,
    config_path: DPGC | str | Path | dict,
    n: int,
    seed: int = 0,
    exclude_keys: Iterable[str] = (),
    start_index: int = 1,
) -> Iterator[GeneratedProblem]:
    """Yield ``n`` distinct problems named ``<prefix>_<start_index>`` onwards (see the module docstring).

    A problem equal to one in ``exclude_keys`` or to one yielded before is never
    yielded; a config that cannot give ``n`` distinct problems raises
    :class:`ConfigError` once it has tried :data:`MAX_ATTEMPTS` draws for one index.
    """
    if n < 0:
        raise ConfigError(f"the number of problems must be >= 0, not {n}")
    generator = ProblemGenerator(domain_path, config_path, seed)
    seen = set(exclude_keys)
    for index in range(start_index, start_index + n):
        problem = generator.problem(index, seen)
        seen.add(problem.key)
        yield problem
