"""The one prompt template, shared by dataset building, training and planning.

Two formats:

- ``gideon``: the paper's Alpaca layout, domain text as the instruction and
  problem text as the input; works with any model that has the context for it.
- ``compact``: the domain name, the problem's fluent facts (those of predicates
  some action changes) and the goal, for small models with small contexts. Static
  facts are left out: they only decide which actions are applicable, and the
  state constraint enforces that exactly.

The model's answer is the canonical plan text (:func:`gideon_cd.plans.format_plan`).
A trained model records its format in its config (``gideon_prompt_format``).
"""

from __future__ import annotations

from .logic import conjuncts, format_atom, format_formula
from .task import Task

PROMPT_FORMATS = ("gideon", "compact")
DEFAULT_FORMAT = "gideon"
RESPONSE_MARKER = "### Response:\n"


def build_prompt(task: Task, fmt: str = DEFAULT_FORMAT) -> str:
    """The text the model sees before it writes the plan."""
    if fmt == "gideon":
        return (
            f"### Instruction:\n{task.domain_text.strip()}\n### Input:\n{task.problem_text.strip()}\n{RESPONSE_MARKER}"
        )
    if fmt == "compact":
        return compact_prompt(task, sorted(a for a in task.init if a[0] not in task.static_predicates))
    raise ValueError(f"unknown prompt format {fmt!r}; choose one of {', '.join(PROMPT_FORMATS)}")


def gideon_prompt(domain_text: str, problem_text: str) -> str:
    """The paper's Alpaca prompt: instruction = domain, input = problem."""
    return f"### Instruction:\n{domain_text.strip()}\n### Input:\n{problem_text.strip()}\n{RESPONSE_MARKER}"


def compact_prompt(task: Task, fluent_facts: list[tuple[str, ...]]) -> str:
    """The compact prompt for ``task`` with the given fluent facts (used for replanning too)."""
    facts = " ".join(format_atom(a) for a in fluent_facts)
    goal = " ".join(format_formula(g) for g in conjuncts(task.goal))
    return f"domain: {task.domain_name}\ninit: {facts}\ngoal: {goal}\n{RESPONSE_MARKER}"


def training_text(prompt: str, plan_text: str, eos_token: str) -> str:
    """Prompt plus answer as one training sample (the loss covers the answer and EOS only)."""
    return prompt + plan_text + eos_token
