"""Which of its domains a model is asked to plan in, under which names, and the way back to the user's.

A model knows the domains it was trained on (``gideon_domains`` in its config).
A user's domain is recognised by structure (:func:`gideon_cd.pddl.matching.match_domain`),
so another copy of a bundled domain (other names, case, order, ``- object``
typing) is planned in the bundled names and the plan is mapped back. A domain the
model does not know is refused with an error that says what the model knows and
how to train one that knows this domain, unless the caller asks to try anyway:
a model prompted with a domain it never saw writes executable but aimless plans
(the state constraint keeps every step legal, not purposeful).

A model trained on a domain that is not bundled records its text
(``gideon_domain_texts``), and other copies of it are recognised the same way.

Models trained on canonical object names (``gideon_canonical_names`` in the
config) always get the canonical task; older ones get the user's task unchanged
when its domain is a bundled domain under its own names. The view also carries
the static facts the model's training problems of the domain all shared
(``gideon_constant_facts``), which its prompts leave out
(:mod:`gideon_cd.lm.prompts`); ``None`` for a model that records none.
"""

from __future__ import annotations

from collections.abc import Iterable
from dataclasses import dataclass, replace

from gideon_cd.errors import GideonError
from gideon_cd.lm.fallback import DETOUR_FACTOR, detour_factor
from gideon_cd.lm.loading import LoadedModel
from gideon_cd.pddl.budget import Budget
from gideon_cd.pddl.logic import GroundAction, GroundAtom
from gideon_cd.pddl.matching import Renaming, canonical_task, known_domains, match_domain
from gideon_cd.pddl.state import State
from gideon_cd.pddl.task import Task


class UnknownDomainError(GideonError):
    """The model was not trained on this domain (not even under other names)."""


@dataclass(frozen=True)
class ModelView:
    """A user's task as the model sees it: the task to prompt and decode, the renaming back, and the
    static facts its prompts leave out (``None``: a model without a ``static:`` line)."""

    task: Task
    renaming: Renaming | None = None
    constant_facts: frozenset[GroundAtom] | None = None
    prune_line: bool = False  # state mode may prune to the helpful actions (model_prunes_line)
    detour_factor: float = DETOUR_FACTOR  # where a walk a search follows hands over (model_detour_factor)

    def action_to_user(self, action: GroundAction) -> GroundAction:
        return action if self.renaming is None else self.renaming.action_to_user(action)

    def state_to_model(self, state: Iterable[GroundAtom]) -> State:
        """A state in the user's names as the model's task names it (facts of dropped objects go)."""
        if self.renaming is None:
            return State(state)
        predicates, objects = self.renaming.match.predicates, self.renaming.objects
        facts = []
        for atom in state:
            symbol = predicates[atom[0]]
            if all(arg in objects for arg in atom[1:]):
                facts.append((symbol.name, *(objects[a] for a in symbol.to_canonical(atom[1:]))))
        return State(facts)


def model_view(task: Task, loaded: LoadedModel, *, any_domain: bool = False, budget: Budget | None = None) -> ModelView:
    """The view of ``task`` that ``loaded`` plans in; raises :class:`UnknownDomainError` for a domain it does not know.

    A model that records no domains (a checkpoint not trained by gideon-cd) is given
    the task as it is. ``any_domain`` plans an unknown domain anyway, in the user's names.
    ``budget`` (the request's) bounds the canonical naming of the problem's objects, seconds for a
    thousand objects: :class:`~gideon_cd.errors.TimeLimitReached` or :class:`~gideon_cd.errors.WorkCancelled`
    once it has run out, which the planning layer turns into a ``timeout`` or ``cancelled`` result.
    """
    known = loaded.domains
    if not known:
        return ModelView(task)
    match = match_domain(task, known_domains(loaded.extra.get("domain_texts")))  # bundled, then the model's own
    if match is not None and match.domain in known:
        view = ModelView(task) if match.is_identity and not loaded.extra.get("canonical_names") else None
        if view is None:
            canonical, renaming = canonical_task(task, match, budget)
            view = ModelView(canonical, renaming)
        domain = match.domain
        return replace(view, **_recorded(loaded, domain))
    if (task.domain_name in known and match is None) or any_domain:  # the user's own domain, or try anyway
        return ModelView(task, **_recorded(loaded, task.domain_name))
    raise UnknownDomainError(unknown_domain_message(task, loaded, match.domain if match else None))


def model_constant_facts(loaded: LoadedModel, domain: str) -> frozenset[GroundAtom] | None:
    """The static facts ``loaded``'s training problems of ``domain`` all shared (none for a domain it has none
    of), or ``None`` for a model that records no constant facts (its prompts have no ``static:`` line)."""
    table = loaded.extra.get("constant_facts")
    return None if table is None else table.get(domain, frozenset())


def _recorded(loaded: LoadedModel, domain: str) -> dict[str, object]:
    """What ``loaded`` records for planning ``domain``, as :class:`ModelView`'s fields."""
    return {
        "constant_facts": model_constant_facts(loaded, domain),
        "prune_line": model_prunes_line(loaded, domain),
        "detour_factor": model_detour_factor(loaded, domain),
    }


def model_detour_factor(loaded: LoadedModel, domain: str) -> float:
    """The multiple of a walk's first h_FF past which state mode hands it to the search in ``domain``: from the
    model's recorded length check (``gideon_length_check``, :func:`gideon_cd.lm.training.length_check`;
    :func:`gideon_cd.lm.fallback.detour_factor`), the most allowed for a model that records none."""
    check = loaded.extra.get("length_check")
    return detour_factor(check.get(domain) if isinstance(check, dict) else None)


def model_prunes_line(loaded: LoadedModel, domain: str) -> bool:
    """Whether state mode prunes ``loaded``'s choices in ``domain`` to the helpful actions.

    Only where the model records that a random walk pruned to them solved at least as many
    of the domain's validation problems as one without pruning (``gideon_pruning_check``, see
    :func:`gideon_cd.lm.training.pruning_check`). A model that records no check is never pruned.
    """
    check = loaded.extra.get("pruning_check")
    return isinstance(check, dict) and check_allows_pruning(check.get(domain))


def check_allows_pruning(counts: object) -> bool:
    """Whether one domain's recorded walks (``{"pruned": n, "unpruned": m, ...}``) allow pruning: ``n >= m``."""
    return isinstance(counts, dict) and int(counts.get("pruned", 0)) >= int(counts.get("unpruned", 0))


def unknown_domain_message(task: Task, loaded: LoadedModel, recognised: str | None) -> str:
    """What the model knows, and the two commands that train one for this domain."""
    where = task.domain_file or "<domain>"
    if recognised:
        what, spec = f"is the bundled domain '{recognised}', which the model was not trained on", recognised
    else:
        what, spec = "is not one of them (not even under other names)", "DOMAIN.pddl:CONFIG.json"
    return (
        f"{where}: the model {loaded.name} knows the domains {', '.join(loaded.domains)}; this domain {what}. "
        f"Train a model for it: gideon-cd pipeline {spec} --total 2000 --out data/mine && gideon-cd train "
        f"--data data/mine/dataset --base small --prompt-format ranked-todo --constrained-loss --lr 5e-4 "
        f"--batch-size 32 --max-steps 1500 --out runs/mine (README, 'Your own domain'), "
        f"or pass --any-domain (any_domain=True) to plan with this model anyway"
    )
