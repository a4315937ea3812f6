"""What a trained model records in its config for planning, and the checks on its training problems that decide
two parts of it: where state mode prunes (:func:`pruning_check`) and when a walk hands over to the search
(:func:`length_check`)."""

from __future__ import annotations

from collections.abc import Iterable, Mapping
from dataclasses import dataclass, field
from typing import Any

from gideon_cd.lm.loading import LoadedModel
from gideon_cd.lm.prompts import LINE_FORMATS, constant_facts_to_config
from gideon_cd.lm.training.records import ConstantFacts, record_domain, record_task

PRUNING_CHECK_PROBLEMS = 40  # problems a domain that pruning_check walks
PRUNING_CHECK_STEPS = 300  # the walks' step limit
LENGTH_CHECK_QUANTILE = 0.9  # of a domain's plan-length-over-h_FF ratios, the one length_check records


def pruning_check(
    records: Iterable[dict[str, Any]], fmt: str, per_domain: int = PRUNING_CHECK_PROBLEMS
) -> dict[str, dict[str, int]] | None:
    """Per domain, of its first ``per_domain`` problems: how many a random walk solves with and without pruning.

    The walk is the no-model baseline (:class:`gideon_cd.planners.random_policy.RandomPolicy`,
    loop avoidance, ``PRUNING_CHECK_STEPS`` steps), once free among the applicable actions
    (``unpruned``) and once pruned to the helpful actions as state mode prunes a ``fmt`` model
    (``pruned``, :func:`gideon_cd.planners.helpful.helpful_set`). State mode prunes a domain only
    where the pruned walk solved at least as many (:func:`gideon_cd.lm.recognition.model_prunes_line`):
    pruning that loses what a blind walk finds leads into dead ends, as in spanner, whose
    relaxed plan needs one spanner for all the nuts, so that the helpful actions never hold
    the pick-ups of the others. ``None`` for a format without a line.
    """
    from gideon_cd.planners.random_policy import RandomPolicy

    if fmt not in LINE_FORMATS:
        return None
    table: dict[str, dict[str, int]] = {}
    for record in records:
        counts = table.setdefault(record_domain(record), {"problems": 0, "pruned": 0, "unpruned": 0})
        if counts["problems"] >= per_domain:
            continue
        counts["problems"] += 1
        task = record_task(record)
        for key, helpful in (("pruned", True), ("unpruned", False)):
            walk = RandomPolicy(max_steps=PRUNING_CHECK_STEPS, helpful=helpful, shorten=False)  # solved or not
            counts[key] += walk.solve(task, time_limit=60.0).solved
    return dict(sorted(table.items()))


def length_check(
    records: Iterable[dict[str, Any]], per_domain: int = PRUNING_CHECK_PROBLEMS
) -> dict[str, dict[str, float]]:
    """Per domain, of its first ``per_domain`` problems: how long a plan of the training data is against h_FF of the
    problem's initial state, the ratio at :data:`LENGTH_CHECK_QUANTILE` (``ratio``).

    h_FF is a relaxed plan's length, a good estimate of the plan left on miconic (ratio 1.17 on the bundled
    model's data) and half of it on blocksworld (2.0), whose relaxed hand never has to put a block down. A walk
    a search may follow hands over once its steps and h_FF left pass a multiple of its first h_FF
    (:func:`gideon_cd.lm.fallback.detour_factor` turns the ratio into it), so the multiple that marks a detour
    is the domain's own. Problems whose initial state is the goal, or has no relaxed plan, are left out.
    """
    from gideon_cd.pddl.plan_text import parse_plan
    from gideon_cd.pddl.simulator import Simulator
    from gideon_cd.planners.helpful import evaluation

    ratios: dict[str, list[float]] = {}
    for record in records:
        found = ratios.setdefault(record_domain(record), [])
        if len(found) >= per_domain:
            continue
        sim = Simulator(record_task(record))
        h, _ = evaluation(sim, sim.initial_state)
        if 0 < h < float("inf"):
            found.append(len(parse_plan(record["output"]).actions) / h)
    return {
        domain: {"problems": len(found), "ratio": _quantile(found, LENGTH_CHECK_QUANTILE)}
        for domain, found in sorted(ratios.items())
        if found
    }


def _quantile(values: list[float], q: float) -> float:
    """The value at quantile ``q`` of ``values`` (the nearest rank at or below it), rounded to three places."""
    ordered = sorted(values)
    return round(ordered[max(0, min(len(ordered) - 1, int(q * len(ordered)) - 1))], 3)


@dataclass(frozen=True)
class ModelMetadata:
    """What a trained model records in its config for planning (the ``gideon_*`` keys), read back by
    :func:`gideon_cd.lm.loading.load_model`."""

    prompt_format: str
    domains: tuple[str, ...]
    canonical_names: bool = False
    constant_facts: ConstantFacts | None = None  # None: prompts without a static line
    domain_texts: Mapping[str, str] = field(default_factory=dict)  # its domains that are not bundled
    pruning_check: Mapping[str, Mapping[str, int]] | None = None  # per domain, random walks with and without pruning
    length_check: Mapping[str, Mapping[str, float]] | None = None  # per domain, plan length against h_FF

    def write(self, config) -> None:
        config.gideon_prompt_format = self.prompt_format
        config.gideon_domains = list(self.domains)
        config.gideon_canonical_names = self.canonical_names
        if self.constant_facts is not None:
            config.gideon_constant_facts = constant_facts_to_config(self.constant_facts)
        if self.domain_texts:
            config.gideon_domain_texts = dict(self.domain_texts)
        if self.pruning_check is not None:
            config.gideon_pruning_check = {name: dict(counts) for name, counts in self.pruning_check.items()}
        if self.length_check is not None:
            config.gideon_length_check = {name: dict(found) for name, found in self.length_check.items()}

    def loaded(self, model, tokenizer) -> LoadedModel:
        """The in-training ``model`` as ``plan()`` takes it, planning exactly as it will once saved."""
        device = str(next(model.parameters()).device)
        extra = {
            "canonical_names": self.canonical_names,
            "constant_facts": self.constant_facts,
            "domain_texts": dict(self.domain_texts),
            "pruning_check": None if self.pruning_check is None else dict(self.pruning_check),
            "length_check": None if self.length_check is None else dict(self.length_check),
        }
        return LoadedModel(
            model,
            tokenizer,
            self.prompt_format,
            name="training",
            domains=self.domains,
            device=device,
            extra=extra,
        )
