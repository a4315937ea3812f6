"""The one prompt template, shared by dataset building, training and planning.

Seven formats:

- ``gideon``: the paper's Alpaca layout, domain text as the instruction and
  problem text as the input; works with any model that has the context for it.
- ``compact``: the domain name, the problem's fluent facts (those of predicates
  some action changes) and the goal, for small models with small contexts. Static
  facts are left out: they only decide which actions are applicable, and the
  state constraint enforces that exactly.
- ``step``: the compact prompt of the *current* state plus a ``todo:`` line with
  the goal conjuncts still false in it, answered with the next action only.
  ``plan()`` asks again after every action, with the state the simulator
  computed, so the model never has to track the state in its head (coupled joint
  angles change without ever appearing in a plan's text). A training record with
  an n-action plan gives n samples, one per state on its path.
- ``helpful``: the ``step`` prompt plus a ``helpful:`` line, the applicable actions
  that start a relaxed plan from the state (FF's helpful actions, from
  :class:`gideon_cd.planners.relaxed.RelaxedTask`). The choice a step prompt asks
  for turns on joins a small model does not learn from a fact list (is the robot in
  the room a carried ball must go to?); the relaxed plan makes them, and the line is
  short (2.6 of gripper's 6.8 applicable actions a state). A random walk among those
  actions, under state mode's loop avoidance, solves 9 or 10 of 10 gripper, blocksworld
  and logistics problems where one among all applicable actions solves none, but 2 of
  ferry's and none of spanner's (``bench/results/greedy_ff/random``). The model still
  chooses, and may choose an action the line leaves out.
- ``ranked``: the domain and the helpful line alone, each action followed by the change in
  h_FF it makes (``(drop ball1 room2 left) -1``: its successor's relaxed plan is one action
  shorter; ``dead``: the goal is relaxed-unreachable after it), lowest first. Nothing in it
  grows with the problem but the line. A ``helpful`` gripper model trained at 1x solves no 2x
  problem: with both grippers full it drops a ball off its goal and picks another, because
  it decides by its own join of the state and the ``todo:`` line, which fails at 2x; given
  the state as well as the numbers, it still did. Given the numbers alone, the same recipe
  solved 98/100 at 1x with shorter plans, and most 2x problems
  (``bench/results/constrained_loss/notes.md``).
- ``ranked-todo``: the ``ranked`` prompt with a ``todo:`` line of the unmet goals between the
  domain and the helpful line. Among actions of equal change in h_FF (blocksworld's ``+0``
  pick-ups) the line does not say which one the goals need first; the goals do.
- ``ranked-best``: the ``ranked-todo`` prompt whose helpful line keeps only the actions of
  the lowest change (all ``-1``, say). A ``ranked-todo`` model trained at 1x reads the
  line's numbers less the longer the line gets: at 2x gripper (8 rooms where training had
  at most 4) it takes a ``+0`` move over the line's ``-1`` one in most states and wanders
  to the step limit. The same model given only the lowest-change actions solved those
  problems in about 100 steps. The line then no longer grows with the number of rooms,
  locations or cars, only with the ties.

Static facts (of predicates no action changes) decide which actions apply, which
the state constraint enforces exactly, but also which ones lead anywhere: a
logistics model must know which city a location is in, a miconic model where each
passenger goes, a spanner model how the corridor runs. A model trained with them
records, per domain, the static facts every training problem shares
(``gideon_constant_facts``, :func:`shared_static_facts`); its compact and step
prompts then carry a ``static:`` line, right after the domain (the part of the
prompt that no step changes), with the problem's other static facts
(:func:`static_facts`): those of the shared ones it lacks are written
``(not ...)``. The line stays linear in the problem's size:

- a unary fact ``(p x)`` whose object is named ``p`` and an index (``(ball
  ball3)``, as canonical names are) is what the name says, and is left out; other
  unary facts stay (``(location airport1)``: one per object at most);
- a binary relation that is a strict order in the problem (transitive and
  irreflexive, as miconic's ``above``) is given by its covering pairs, n-1 facts
  for a chain of n instead of n(n-1)/2 (the order is their transitive closure).

The line is left out where it would be empty (joint-bar, whose static facts are
the same in every problem; blocksworld, which has none), and a model that records
no constant facts (every model trained before them) gets no static line at all,
exactly the prompts it was trained on.

The model's answer is the canonical plan text (:func:`gideon_cd.pddl.plan_text.format_plan`),
or its first line in the ``step`` format. A trained model records its format in
its config (``gideon_prompt_format``).
"""

from __future__ import annotations

import contextlib
import json
import weakref
from collections.abc import Collection, Iterable, Mapping, Sequence
from typing import TYPE_CHECKING, Any

from gideon_cd.pddl.logic import GroundAtom, conjuncts, format_atom, format_formula, name_index
from gideon_cd.pddl.state import parse_atom
from gideon_cd.pddl.task import Task
from gideon_cd.planners.helpful import applicable_helpful, ranked_helpful
from gideon_cd.planners.helpful import helpful_set as pruning_set
from gideon_cd.planners.relaxed import INF

if TYPE_CHECKING:
    from gideon_cd.pddl.logic import GroundAction
    from gideon_cd.pddl.simulator import Simulator, State

PROMPT_FORMATS = ("gideon", "compact", "step", "helpful", "ranked", "ranked-todo", "ranked-best")
# formats answered one action at a time
STEPWISE_FORMATS = frozenset({"step", "helpful", "ranked", "ranked-todo", "ranked-best"})
RANKED_FORMATS = ("ranked", "ranked-todo", "ranked-best")  # the helpful line with each action's change in h_FF
LINE_FORMATS = ("helpful", *RANKED_FORMATS)  # the formats whose prompt has a helpful line
DEFAULT_FORMAT = "gideon"
RESPONSE_MARKER = "### Response:\n"


def build_prompt(
    task: Task,
    fmt: str = DEFAULT_FORMAT,
    state: Iterable[GroundAtom] | None = None,
    sim: Simulator | None = None,
    constant_facts: Collection[GroundAtom] | None = None,
) -> str:
    """The text the model sees before it writes the plan, from ``state`` (default: the problem's init).

    ``sim`` (the task's simulator) saves building one for the ``step`` format's unmet goals.
    ``constant_facts`` are the static facts the model's training problems of this domain
    all shared; given (even empty), the compact and step prompts carry the ``static:`` line.
    """
    if fmt == "gideon":
        if state is None:
            return gideon_prompt(task.domain_text, task.problem_text)
        from gideon_cd.pddl.writer import write_problem

        return gideon_prompt(task.domain_text, write_problem(task, init=state))
    facts = task.init if state is None else state
    if fmt == "compact":
        return compact_prompt(task, fluent_facts(task, facts), constant_facts=constant_facts)
    if fmt in RANKED_FORMATS:
        return ranked_prompt(task, facts, sim, todo=fmt != "ranked", lowest=fmt == "ranked-best")
    if fmt in STEPWISE_FORMATS:
        return step_prompt(task, facts, sim, constant_facts, helpful=fmt == "helpful")
    raise ValueError(f"unknown prompt format {fmt!r}; choose one of {', '.join(PROMPT_FORMATS)}")


def gideon_prompt(domain_text: str, problem_text: str) -> str:
    """The paper's Alpaca prompt: instruction = domain, input = problem."""
    return f"### Instruction:\n{domain_text.strip()}\n### Input:\n{problem_text.strip()}\n{RESPONSE_MARKER}"


def fluent_facts(task: Task, facts: Iterable[GroundAtom]) -> list[GroundAtom]:
    """The facts of ``facts`` whose predicates some action changes, sorted (the compact prompts' init)."""
    return sorted(a for a in facts if a[0] not in task.static_predicates)


def step_samples(
    task: Task,
    actions: Sequence[GroundAction],
    constant_facts: Collection[GroundAtom] | None = None,
    fmt: str = "step",
) -> list[tuple[str, str]]:
    """(prompt, answer) pairs of a stepwise format along a plan: each state on its path, then its next action.

    The plan is replayed in the simulator; it must be executable (datasets hold validated plans).
    """
    from gideon_cd.pddl.simulator import Simulator

    sim = Simulator(task)
    return [
        (build_prompt(task, fmt, state, sim, constant_facts), f"{action}\n")
        for state, action in zip(plan_path(sim, actions), actions)
    ]


def plan_path(sim: Simulator, actions: Sequence[GroundAction]) -> list[State]:
    """The state before each action of an executable plan, from ``sim``'s initial state."""
    states = [sim.initial_state]
    for action in actions:
        states.append(sim.apply(states[-1], action))  # checked: the last action too must apply
    return states[:-1]


def step_prompt(
    task: Task,
    state: Iterable[GroundAtom],
    sim: Simulator | None = None,
    constant_facts: Collection[GroundAtom] | None = None,
    helpful: bool = False,
) -> str:
    """The ``step`` prompt: the compact prompt of ``state`` and the goal conjuncts still false in it.

    The ``todo`` line is what the simulator knows and a small model finds hard to
    compute: whether each goal already holds (a joint at its goal angle stops turning).
    ``helpful`` adds the ``helpful`` format's line (:func:`helpful_actions`).
    """
    sim, facts = _simulated(task, state, sim)
    hints = helpful_actions(sim, facts) if helpful else None
    todo = sim.unmet_goals(facts)
    return compact_prompt(task, fluent_facts(task, facts), todo, constant_facts, hints)


def ranked_prompt(
    task: Task, state: Iterable[GroundAtom], sim: Simulator | None = None, todo: bool = False, lowest: bool = False
) -> str:
    """The ``ranked`` prompt: the domain and the helpful actions of ``state`` with their change in h_FF.

    With ``todo`` (the ``ranked-todo`` format) a ``todo:`` line of the unmet goals comes before them;
    with ``lowest`` too (``ranked-best``) the line keeps only the actions of the lowest change.
    """
    sim, facts = _simulated(task, state, sim)
    line = helpful_actions(sim, facts, deltas=True, lowest=lowest)
    todo_line = _line("todo", sim.unmet_goals(facts) if todo else None)
    return f"domain: {task.domain_name}\n{todo_line}{_line('helpful', line)}{RESPONSE_MARKER}"


def _simulated(task: Task, state: Iterable[GroundAtom], sim: Simulator | None) -> tuple[Simulator, State]:
    """``task``'s simulator (``sim`` when given) and ``state`` as its :class:`State` (the stepwise prompts' inputs)."""
    from gideon_cd.pddl.simulator import Simulator, State

    return sim or Simulator(task), state if isinstance(state, frozenset) else State(state)


def helpful_actions(sim: Simulator, state: State, deltas: bool = False, lowest: bool = False) -> list[str]:
    """The ``helpful:`` line's actions: FF's helpful actions in ``state`` that apply there, sorted.

    A relaxed plan ignores negative preconditions, so a helpful action may not apply;
    those are left out (:func:`gideon_cd.planners.helpful.applicable_helpful`). Empty where
    the relaxed goal is unreachable (a dead end). With ``deltas`` (the ``ranked`` format) each
    action is followed by its successor's h_FF less this state's (``-1``, ``+0``, ``+2``;
    ``dead`` where the successor's relaxed goal is unreachable), and the actions are sorted by
    it, then by name (:func:`gideon_cd.planners.helpful.ranked_helpful`).
    """
    if not deltas:
        return sorted(str(a) for a in applicable_helpful(sim, state))
    return [f"{a} {'dead' if delta == INF else f'{int(delta):+d}'}" for delta, a in ranked_helpful(sim, state, lowest)]


def helpful_set(sim: Simulator, fmt: str, state: State) -> frozenset[GroundAction] | None:
    """The actions state mode's helpful-action pruning keeps in ``state`` for a ``fmt`` model; ``None`` for a
    format without a helpful line. Every line format prunes to the same set
    (:func:`gideon_cd.planners.helpful.helpful_set`), whatever part of it its prompt shows."""
    if fmt not in LINE_FORMATS:
        return None
    return pruning_set(sim, state)


def _line(name: str, items: list[str] | None) -> str:
    """A prompt line ``name: item item ...`` (empty when there is none), as every format writes its lists."""
    return "" if items is None else f"{name}: {' '.join(items)}\n"


def compact_prompt(
    task: Task,
    fluent_facts: list[tuple[str, ...]],
    todo: list[str] | None = None,
    constant_facts: Collection[GroundAtom] | None = None,
    helpful: list[str] | None = None,
) -> str:
    """The compact prompt for ``task`` with the given fluent facts (and, for ``step``, the unmet goals;
    for ``helpful``, the helpful actions too).

    With ``constant_facts`` (see the module docstring) a ``static:`` line follows the domain.
    """
    facts = " ".join(format_atom(a) for a in fluent_facts)
    goal = " ".join(format_formula(g) for g in conjuncts(task.goal))
    todo_line, helpful_line = _line("todo", todo), _line("helpful", helpful)
    static = [] if constant_facts is None else static_line(task, constant_facts)
    static_text = f"static: {' '.join(static)}\n" if static else ""
    lines = f"init: {facts}\ngoal: {goal}\n{todo_line}{helpful_line}"
    return f"domain: {task.domain_name}\n{static_text}{lines}{RESPONSE_MARKER}"


# --- static facts -------------------------------------------------------------------------------


def static_line(task: Task, constant_facts: Collection[GroundAtom]) -> list[str]:
    """The ``static:`` line's facts: the problem's :func:`static_facts` but the shared ones, then ``(not ...)``
    for each shared fact this problem lacks (so leaving the shared facts out never says something false)."""
    facts = static_facts(task)
    present = set(facts)
    shown = [format_atom(a) for a in facts if a not in constant_facts]
    missing = sorted((a for a in constant_facts if a not in present), key=fact_order)
    return shown + [f"(not {format_atom(a)})" for a in missing]


def static_facts(task: Task) -> list[GroundAtom]:
    """The static facts of ``task``'s problem as prompts state them, in :func:`fact_order`.

    Unary facts that the object's name states are left out, and each strict order is
    reduced to its covering pairs (see the module docstring); nothing else is lost.
    """
    static = task.static_predicates
    facts = [a for a in task.init if a[0] in static and not _named_by(a)]
    by_predicate: dict[str, set[GroundAtom]] = {}
    for atom in facts:
        if len(atom) == 3:
            by_predicate.setdefault(atom[0], set()).add(atom)
    for predicate, pairs in by_predicate.items():
        covering = covering_pairs({(a[1], a[2]) for a in pairs})
        if covering is not None:
            kept = {(predicate, x, y) for x, y in covering}
            facts = [a for a in facts if a[0] != predicate or a in kept]
    return sorted(set(facts), key=fact_order)


def _named_by(atom: GroundAtom) -> bool:
    """Whether ``atom`` is ``(p x)`` with ``x`` named ``p`` and an index (``(ball ball3)``)."""
    if len(atom) != 2:
        return False
    predicate, name = atom
    return name.startswith(predicate) and len(name) > len(predicate) and name[len(predicate) :].isdigit()


def covering_pairs(pairs: set[tuple[str, str]]) -> set[tuple[str, str]] | None:
    """The covering pairs (transitive reduction) of a strict order, or ``None`` when ``pairs`` is not one.

    A strict order is irreflexive and transitive; it is the transitive closure of its
    covering pairs, so they say the same. Other relations (a one-way corridor's ``link``,
    not transitive) are returned as ``None`` and stay as they are.
    """
    above: dict[str, set[str]] = {}
    for x, y in pairs:
        if x == y:
            return None
        above.setdefault(x, set()).add(y)
    for ys in above.values():
        if any(not above.get(y, set()) <= ys for y in ys):
            return None
    return {(x, y) for x, ys in above.items() for y in ys if not any(y in above.get(z, ()) for z in ys)}


def fact_order(atom: GroundAtom) -> tuple:
    """Facts by predicate, then arguments with their indices compared as numbers (``floor2`` before ``floor10``)."""
    return (atom[0], *(_index_key(arg) for arg in atom[1:]))


def _index_key(name: str) -> tuple[str, int, str]:
    stem, index = name_index(name)
    return (stem, -1 if index is None else index, name)


def shared_static_facts(tasks: Iterable[Task]) -> frozenset[GroundAtom]:
    """The :func:`static_facts` every one of ``tasks`` has (the ones the ``static:`` line leaves out)."""
    shared: set[GroundAtom] | None = None
    for task in tasks:
        facts = set(static_facts(task))
        shared = facts if shared is None else shared & facts
    return frozenset(shared or ())


def constant_facts_to_config(table: Mapping[str, Collection[GroundAtom]]) -> dict[str, list[str]]:
    """``gideon_constant_facts`` as a model config stores it: per domain, the facts as PDDL text."""
    return {name: [format_atom(a) for a in sorted(facts, key=fact_order)] for name, facts in sorted(table.items())}


def constant_facts_from_config(value: object) -> dict[str, frozenset[GroundAtom]] | None:
    """The config's ``gideon_constant_facts`` back as atoms; ``None`` where the model has none."""
    if not isinstance(value, Mapping):
        return None
    return {str(name): frozenset(parse_atom(f) for f in facts) for name, facts in value.items()}


def prompt_ids(tokenizer, prompt: str) -> list[int]:
    """The prompt's token ids: how training, planning and search all tokenize it.

    Special tokens that open a text (a BOS) are kept; an end-of-sequence token the
    tokenizer appends (T5's ``</s>``) is not: the answer continues the prompt, and a
    model must not learn to write a plan after the end of its text.
    """
    ids = list(tokenizer(prompt)["input_ids"])
    eos = tokenizer.eos_token_id
    if ids and eos is not None and ids[-1] == eos and not prompt.endswith(str(tokenizer.eos_token)):
        ids.pop()
    return ids


def answer_ids(tokenizer, answer: str) -> list[int]:
    """An answer's token ids as the continuation of its prompt: without special tokens or a word-start mark.

    Training learns the answer's tokens from this boundary, so whatever scores an answer
    (search mode) must split prompt and answer the same way. The answer is tokenized
    apart from its prompt, but not as a text of its own: SentencePiece-style tokenizers
    mark a text's start as a word start (``(move`` becomes ``▁(move``, whose text is
    `` (move``), and a model that learned that token could not write it under the state
    constraint, which follows the answer's characters after the prompt's newline. Such a
    tokenizer's answers are tokenized with the mark left out (:func:`continuation_tokenizer`).
    """
    backend = continuation_tokenizer(tokenizer)
    if backend is None:
        return list(tokenizer(answer, add_special_tokens=False)["input_ids"])
    return list(backend.encode(answer, add_special_tokens=False).ids)


_CONTINUATION: weakref.WeakKeyDictionary[Any, Any] = weakref.WeakKeyDictionary()


def continuation_tokenizer(tokenizer):
    """``tokenizer``'s ``tokenizers`` backend with the text-start word mark turned off, or ``None`` where it has none.

    The mark comes from a ``Metaspace`` pre-tokenizer that prepends (``prepend_scheme``
    ``first`` or ``always``: newer Llama, Mistral, T5 conversions) or a ``Prepend``
    normalizer (legacy Llama conversions); byte-level BPE (GPT-2, Qwen2) has neither.
    Built once per tokenizer.
    """
    try:
        return _CONTINUATION[tokenizer]
    except (KeyError, TypeError):
        pass
    backend = getattr(tokenizer, "backend_tokenizer", None)
    result = None
    if backend is not None:
        spec = json.loads(backend.to_str())
        changed = _drop_word_start_mark(spec)
        if changed:
            from tokenizers import Tokenizer

            result = Tokenizer.from_str(json.dumps(spec))
    with contextlib.suppress(TypeError):  # an object that takes no weak reference is rebuilt each call
        _CONTINUATION[tokenizer] = result
    return result


def _drop_word_start_mark(spec: dict) -> bool:
    """Turn off, in a serialized ``tokenizers`` pipeline, what prepends ``▁`` to a text; whether anything did."""
    changed = False
    normalizer = spec.get("normalizer")
    if isinstance(normalizer, dict):
        if normalizer.get("type") == "Prepend":
            spec["normalizer"], changed = None, True
        elif normalizer.get("type") == "Sequence":
            kept = [n for n in normalizer["normalizers"] if n.get("type") != "Prepend"]
            changed = len(kept) != len(normalizer["normalizers"])
            normalizer["normalizers"] = kept
    pre = spec.get("pre_tokenizer")
    steps = pre.get("pretokenizers", [pre]) if isinstance(pre, dict) else []
    for step in steps:
        if step.get("type") == "Metaspace":
            if step.get("prepend_scheme", "never") != "never":
                step["prepend_scheme"], changed = "never", True
            if step.get("add_prefix_space"):  # the older spelling of the same switch
                step["add_prefix_space"], changed = False, True
    return changed
