"""What ``learn`` reads: a domain and its example problems, refused at once when learning cannot handle them.

The domain's requirements are checked before any problem is read (numeric fluents, durative
actions and everything else the package's parser refuses, with file, line and column); then
every example is parsed over it. The goals must be conjunctions of atoms: generated problems
draw their goals as such atoms (:mod:`gideon_cd.learning.walks`).
"""

from __future__ import annotations

import statistics
from dataclasses import dataclass
from pathlib import Path

from gideon_cd.errors import GideonError, UnsupportedRequirementError
from gideon_cd.pddl.logic import Atom, Formula, GroundAtom, conjuncts
from gideon_cd.pddl.source import Source, check_requirements
from gideon_cd.pddl.task import Task, load_task


@dataclass(frozen=True)
class Example:
    """One example problem: its file and its parsed task."""

    path: Path
    task: Task

    @property
    def goal_atoms(self) -> tuple[GroundAtom, ...]:
        return goal_atoms(self.task.goal)


@dataclass(frozen=True)
class GoalProfile:
    """How the examples' goals look, for drawing goals of the same kind."""

    predicates: frozenset[str]  # the predicates the examples' goals use
    sizes: tuple[int, ...]  # goal atoms per example
    already_true: float  # the share of goal atoms that hold initially

    @property
    def median_size(self) -> int:
        return max(1, round(statistics.median(self.sizes)))


def goal_atoms(goal: Formula) -> tuple[GroundAtom, ...]:
    """The atoms of a conjunctive goal; ``ValueError`` for any other goal."""
    atoms = []
    for part in conjuncts(goal):
        if not isinstance(part, Atom):
            raise ValueError(type(part).__name__)
        atoms.append((part.predicate, *part.args))
    return tuple(atoms)


def example_files(paths: list[Path], domain: Path | None = None) -> list[Path]:
    """The problem files named: files as given, folders by their ``*.pddl`` files in name order (the domain
    file left out, where it is in the folder)."""
    files: list[Path] = []
    skip = domain.resolve() if domain is not None else None
    for path in paths:
        if path.is_dir():
            found = sorted(p for p in path.glob("*.pddl") if p.is_file() and p.resolve() != skip)
            if not found:
                raise GideonError("the folder holds no .pddl problem files", file=str(path))
            files.extend(found)
        elif path.is_file():
            files.append(path)
        else:
            raise GideonError("example problem not found", file=str(path))
    unique = list(dict.fromkeys(p.resolve() for p in files))
    if not unique:
        raise GideonError("learn needs at least one example problem")
    return unique


def check_domain(domain: Path) -> None:
    """Refuse a domain learning cannot handle, naming the construct, before any example is read."""
    if not domain.is_file():
        raise GideonError("domain file not found", file=str(domain))
    try:
        check_requirements(Source.from_file(domain, "domain"))
    except UnsupportedRequirementError as exc:
        raise UnsupportedRequirementError(
            f"learn cannot handle this domain: {exc.message}",
            file=exc.file,
            line=exc.line,
            column=exc.column,
        ) from None


def read_examples(domain: Path, paths: list[Path]) -> list[Example]:
    """The domain checked and every example parsed over it (the first error names its file)."""
    check_domain(domain)
    examples = []
    for path in example_files(paths, domain):
        task = load_task(domain, path)
        try:
            goal_atoms(task.goal)
        except ValueError as exc:
            raise GideonError(
                f"learn handles goals that are conjunctions of atoms; this goal has a {exc} part", file=str(path)
            ) from None
        examples.append(Example(path, task))
    return examples


def goal_profile(examples: list[Example]) -> GoalProfile:
    """The goal predicates, goal sizes and share of initially true goal atoms of ``examples``."""
    predicates: set[str] = set()
    sizes = []
    true = total = 0
    for example in examples:
        atoms = example.goal_atoms
        predicates.update(atom[0] for atom in atoms)
        sizes.append(len(atoms))
        true += sum(atom in example.task.init for atom in atoms)
        total += len(atoms)
    return GoalProfile(frozenset(predicates), tuple(sizes), true / total if total else 0.0)
