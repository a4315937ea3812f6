"""Training data: dataset records as the prompts and answers a model learns, in the names it plans in.

A record is one Alpaca JSON object of a dataset split (``instruction`` = domain text,
``input`` = problem text, ``output`` = plan). Its samples are built with
:mod:`gideon_cd.lm.prompts`, the one prompt definition that ``plan()`` uses too; with
canonical names a record is first rewritten as ``plan()`` rewrites a problem for such a model.
"""

from __future__ import annotations

import random
from collections.abc import Iterable, Mapping, Sequence
from pathlib import Path
from typing import Any

from gideon_cd.data.dataset import SPLITS, read_split
from gideon_cd.errors import GideonError
from gideon_cd.lm.prompts import STEPWISE_FORMATS, build_prompt, gideon_prompt, shared_static_facts, step_samples
from gideon_cd.pddl.logic import GroundAtom


def load_split(path: Path) -> list[dict[str, Any]]:
    """Read one Alpaca JSON split (checked by :func:`gideon_cd.data.dataset.read_split`)."""
    return read_split(path)


def load_dataset_dir(data: Path) -> dict[str, list[dict[str, Any]]]:
    """The splits of ``DIR/dataset`` (train required, val and test optional)."""
    data = Path(data)
    if not data.is_dir():
        raise GideonError("dataset folder not found (expected DIR/dataset with train.json)", file=str(data))
    splits = {name: load_split(data / f"{name}.json") for name in SPLITS if (data / f"{name}.json").exists()}
    if not splits.get("train"):
        raise GideonError("the dataset has no training records", file=str(data / "train.json"))
    return splits


def record_task(record: dict[str, Any]):
    """The parsed task of a record (its domain and problem text)."""
    from gideon_cd.pddl.task import parse_task

    return parse_task(record["instruction"], record["input"])


def record_prompt(record: dict[str, Any], fmt: str, constant_facts: frozenset[GroundAtom] | None = None) -> str:
    """The prompt for a record, exactly as ``plan()`` builds it for that problem (``constant_facts``: its
    domain's, for a model that records them)."""
    if fmt == "gideon":
        return gideon_prompt(record["instruction"], record["input"])
    return build_prompt(record_task(record), fmt, constant_facts=constant_facts)


ConstantFacts = dict[str, frozenset[GroundAtom]]  # per domain (as record_domain names it), the shared static facts


def record_samples(
    records: Sequence[dict[str, Any]], fmt: str, constant_facts: ConstantFacts | None = None
) -> tuple[list[str], list[str], list[int]]:
    """Prompts, answers and the index of each sample's record.

    One sample a record (prompt, whole plan), except in a stepwise format, where a record
    gives one sample per state on its plan's path (:func:`gideon_cd.lm.prompts.step_samples`).
    ``constant_facts`` (see :func:`domain_constant_facts`) gives the prompts their ``static:`` line.
    """
    from gideon_cd.pddl.plan_text import parse_plan

    prompts: list[str] = []
    answers: list[str] = []
    owners: list[int] = []
    for i, record in enumerate(records):
        shared = None if constant_facts is None else constant_facts.get(record_domain(record), frozenset())
        if fmt in STEPWISE_FORMATS:
            pairs = step_samples(record_task(record), parse_plan(record["output"]).actions, shared, fmt)
        else:
            pairs = [(record_prompt(record, fmt, shared), record["output"])]
        for prompt, answer in pairs:
            prompts.append(prompt)
            answers.append(answer)
            owners.append(i)
    return prompts, answers, owners


def record_domain(record: dict[str, Any]) -> str:
    """The record's domain name (its ``domain`` key, else parsed from the domain text)."""
    name = record.get("domain")
    return name if isinstance(name, str) and name else record_task(record).domain_name


def own_domains(records: Iterable[dict[str, Any]]) -> dict[str, str]:
    """The domains of ``records`` that are no bundled domain under any names: declared name -> domain text.

    A model trained on canonical names records them (``gideon_domain_texts``), so that ``plan()``
    recognises other copies of them by structure too, as it does the bundled domains'.
    """
    from gideon_cd.pddl.matching import match_domain

    own: dict[str, str] = {}
    seen: set[str] = set()
    for record in records:
        if record["instruction"] in seen:
            continue
        seen.add(record["instruction"])
        task = record_task(record)
        if task.domain_name not in own and match_domain(task) is None:
            own[task.domain_name] = record["instruction"]
    return own


def canonical_record(record: dict[str, Any], own: Mapping[str, str] | None = None) -> dict[str, Any]:
    """``record`` as a model trained on canonical names sees it, the way ``plan()`` shows such a model a problem.

    A copy of a bundled domain, or of one of ``own`` (see :func:`own_domains`), becomes that
    domain's text, the problem its canonical problem (:func:`gideon_cd.pddl.matching.canonical_task`)
    and the plan the same plan in those names; ``domain`` is the known domain's name. A record
    of another domain keeps its names, and its ``domain`` is the name its domain file declares
    (what ``plan()`` looks it up by).
    """
    from gideon_cd.pddl.matching import canonical_task, known_domains, match_domain
    from gideon_cd.pddl.plan_text import format_plan, parse_plan

    task = record_task(record)
    match = match_domain(task, known_domains(own))
    if match is None:
        return {**record, "domain": task.domain_name}
    canonical, renaming = canonical_task(task, match)
    actions = [renaming.action_to_canonical(a) for a in parse_plan(record["output"]).actions]
    return {
        **record,
        "instruction": canonical.domain_text,
        "input": canonical.problem_text,
        "output": format_plan(actions),
        "domain": match.domain,
    }


def spread_indices(records: Sequence[dict[str, Any]], rng: random.Random) -> list[dict[str, Any]]:
    """A copy of each record whose indexed objects (``ball3``) have new indices, drawn in order.

    Each stem's indices in a copy are a random increasing sample of 1 to
    :data:`~gideon_cd.lm.tokenizer.INDEX_HEADROOM` times that stem's largest index in
    ``records``, so the objects keep their order and the plan is the same plan. Problems
    larger than training have indices no training problem had: the scratch tokenizer gives
    them whole tokens (the same headroom), and without these copies their embeddings stay
    untrained. Shifting every index of 1x test problems by 20 took the ``ranked-todo`` model
    from 10/10 to 5/10 gripper and from 9/10 to 2/10 blocksworld problems. The copy's problem
    is written as ``canonical_task`` writes one, so its prompts are the ones ``plan()`` builds
    for a problem of those names.
    """
    from gideon_cd.lm.tokenizer import INDEX_HEADROOM, largest_indices
    from gideon_cd.pddl.logic import GroundAction, name_index
    from gideon_cd.pddl.matching import renamed_problem
    from gideon_cd.pddl.plan_text import format_plan, parse_plan

    tasks = [record_task(r) for r in records]
    largest = largest_indices(name for task in tasks for name in task.objects)
    copies = []
    for record, task in zip(records, tasks):
        reserved = {*task.predicates, *task.domain_constants, *(a.name for a in task.actions)}
        groups: dict[str, list[tuple[int, str]]] = {}
        for name in task.objects:
            stem, index = name_index(name)
            if stem in largest and index is not None and name not in task.domain_constants:
                groups.setdefault(stem, []).append((index, name))
        renaming: dict[str, str] = {}
        for stem, members in groups.items():
            free = [i for i in range(1, INDEX_HEADROOM * largest[stem] + 1) if f"{stem}{i}" not in reserved]
            drawn = sorted(rng.sample(free, len(members)))
            renaming.update((name, f"{stem}{i}") for (_, name), i in zip(sorted(members), drawn))
        steps = parse_plan(record["output"]).actions
        plan = [GroundAction(a.name, tuple(renaming.get(x, x) for x in a.args)) for a in steps]
        copy = {"input": renamed_problem(task, renaming), "output": format_plan(plan)}
        copies.append({**record, **copy, "id": f"{record.get('id')}~spread"})
    return copies


def domain_constant_facts(records: Iterable[dict[str, Any]]) -> ConstantFacts:
    """Per domain of ``records``, the static facts all its problems share (:func:`.prompts.shared_static_facts`)."""
    tasks: dict[str, list] = {}
    for record in records:
        tasks.setdefault(record_domain(record), []).append(record_task(record))
    return {name: shared_static_facts(group) for name, group in tasks.items()}


def pddl_names(records: Iterable[dict[str, Any]]) -> set[str]:
    """Domain, action, predicate and object names of the records' tasks (whole tokens for a scratch tokenizer)."""
    names: set[str] = set()
    seen_domains: set[str] = set()
    for record in records:
        task = record_task(record)
        names.update(task.objects)
        if record["instruction"] not in seen_domains:
            seen_domains.add(record["instruction"])
            names.add(task.domain_name)
            names.update(a.name for a in task.actions)
            names.update(task.predicates)
            names.update(task.domain_constants)
    return names
