"""The one prompt template, shared by dataset building, training and planning.

Three formats:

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

The model's answer is the canonical plan text (:func:`gideon_cd.pddl.plan_text.format_plan`),
or its first line in the ``step`` format. A trained model records its format in
its config (``gideon_prompt_format``).
"""

from __future__ import annotations

from collections.abc import Iterable, Sequence
from typing import TYPE_CHECKING

from gideon_cd.pddl.logic import GroundAtom, conjuncts, format_atom, format_formula
from gideon_cd.pddl.task import Task

if TYPE_CHECKING:
    from gideon_cd.pddl.logic import GroundAction
    from gideon_cd.pddl.simulator import Simulator

PROMPT_FORMATS = ("gideon", "compact", "step")
STEPWISE_FORMATS = frozenset({"step"})  # formats answered one action at a time
DEFAULT_FORMAT = "gideon"
RESPONSE_MARKER = "### Response:\n"


def build_prompt(
    task: Task, fmt: str = DEFAULT_FORMAT, state: Iterable[GroundAtom] | None = None, sim: Simulator | None = None
) -> str:
    """The text the model sees before it writes the plan, from ``state`` (default: the problem's init).

    ``sim`` (the task's simulator) saves building one for the ``step`` format's unmet goals.
    """
    if fmt == "gideon":
        if state is None:
            return gideon_prompt(task.domain_text, task.problem_text)
        from gideon_cd.pddl.writer import write_problem

        return gideon_prompt(task.domain_text, write_problem(task, init=state))
    facts = task.init if state is None else state
    if fmt == "compact":
        return compact_prompt(task, fluent_facts(task, facts))
    if fmt == "step":
        return step_prompt(task, facts, sim)
    raise ValueError(f"unknown prompt format {fmt!r}; choose one of {', '.join(PROMPT_FORMATS)}")


def gideon_prompt(domain_text: str, problem_text: str) -> str:
    """The paper's Alpaca prompt: instruction = domain, input = problem."""
    return f"### Instruction:\n{domain_text.strip()}\n### Input:\n{problem_text.strip()}\n{RESPONSE_MARKER}"


def fluent_facts(task: Task, facts: Iterable[GroundAtom]) -> list[GroundAtom]:
    """The facts of ``facts`` whose predicates some action changes, sorted (the compact prompts' init)."""
    return sorted(a for a in facts if a[0] not in task.static_predicates)


def step_samples(task: Task, actions: Sequence[GroundAction]) -> list[tuple[str, str]]:
    """(prompt, answer) pairs of the ``step`` format along a plan: each state on its path, then its next action.

    The plan is replayed in the simulator; it must be executable (datasets hold validated plans).
    """
    from gideon_cd.pddl.simulator import Simulator

    sim = Simulator(task)
    state = sim.initial_state
    pairs = []
    for action in actions:
        pairs.append((step_prompt(task, state, sim), f"{action}\n"))
        state = sim.apply(state, action)
    return pairs


def step_prompt(task: Task, state: Iterable[GroundAtom], sim: Simulator | None = None) -> str:
    """The ``step`` prompt: the compact prompt of ``state`` and the goal conjuncts still false in it.

    The ``todo`` line is what the simulator knows and a small model finds hard to
    compute: whether each goal already holds (a joint at its goal angle stops turning).
    """
    from gideon_cd.pddl.simulator import Simulator, State

    sim = sim or Simulator(task)
    facts = state if isinstance(state, frozenset) else State(state)
    return compact_prompt(task, fluent_facts(task, facts), todo=sim.unmet_goals(facts))


def compact_prompt(task: Task, fluent_facts: list[tuple[str, ...]], todo: list[str] | None = None) -> str:
    """The compact prompt for ``task`` with the given fluent facts (and, for ``step``, the unmet goals)."""
    facts = " ".join(format_atom(a) for a in fluent_facts)
    goal = " ".join(format_formula(g) for g in conjuncts(task.goal))
    todo_line = "" if todo is None else f"todo: {' '.join(todo)}\n"
    return f"domain: {task.domain_name}\ninit: {facts}\ngoal: {goal}\n{todo_line}{RESPONSE_MARKER}"


def training_text(prompt: str, plan_text: str, eos_token: str) -> str:
    """Prompt plus answer as one training sample (the loss covers the answer and EOS only)."""
    return prompt + plan_text + eos_token
