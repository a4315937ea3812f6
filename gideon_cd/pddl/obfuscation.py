"""Random copies of a domain and problem: every name, the case and every order changed.

Other people's copies of a domain differ from ours in names, argument order, case and typing;
a planner that knows a domain by its structure must treat them all alike. :func:`random_copy`
makes such a copy, with the maps back to the original, for the property tests of
:mod:`gideon_cd.pddl.matching` and for the name-invariance benchmark (``bench/eval_domains.py``).
"""

from __future__ import annotations

import random
import string
from dataclasses import dataclass

from gideon_cd.pddl.logic import And, Atom, EffectGroup, Equals, Formula, GroundAction, Not, Or, Quantified
from gideon_cd.pddl.matching import signature_types
from gideon_cd.pddl.task import ActionSchema, Domain, Task
from gideon_cd.pddl.writer import write_domain, write_problem

_RESERVED = {"and", "or", "not", "when", "forall", "exists", "either", "object", "imply", "define", "domain"}
_RESERVED |= {"problem", "number", "increase", "decrease", "assign", "minimize", "maximize", "total-cost"}


class _Names:
    """Fresh random words (distinct from one another and from PDDL's keywords)."""

    def __init__(self, rnd: random.Random) -> None:
        self.rnd = rnd
        self.used = set(_RESERVED)

    def fresh(self) -> str:
        alphabet = string.ascii_lowercase + string.digits + "-_"
        while True:
            tail = "".join(self.rnd.choice(alphabet) for _ in range(self.rnd.randint(4, 8)))
            name = self.rnd.choice(string.ascii_lowercase) + tail
            if name not in self.used and name[-1] not in "-_":
                self.used.add(name)
                return name

    def permutation(self, n: int) -> tuple[int, ...]:
        order = list(range(n))
        self.rnd.shuffle(order)
        return tuple(order)


@dataclass
class RandomCopy:
    """A domain and problem with every name, the case and every order changed, and the way back.

    ``predicates``/``actions`` map an original symbol to (new name, order): the copy's
    arguments are ``tuple(original_args[i] for i in order)``.
    """

    domain: str
    problem: str
    predicates: dict[str, tuple[str, tuple[int, ...]]]
    actions: dict[str, tuple[str, tuple[int, ...]]]
    objects: dict[str, str]

    def action(self, action: GroundAction) -> GroundAction:
        name, order = self.actions[action.name]
        return GroundAction(name, tuple(self.objects[action.args[i]] for i in order))


class _Renamer:
    """Draws the new names of one copy and writes the copy."""

    def __init__(self, task: Task, rnd: random.Random) -> None:
        self.task, self.rnd, self.names = task, rnd, _Names(rnd)
        used = signature_types(task)
        if len(used) <= 1:  # untyped, `- object`, or one user type everywhere: any of the three
            one = rnd.choice(["object", self.names.fresh()])
            self.types = {t: one for t in task.type_parents}
            self.type_parents = {"object": None, **({one: "object"} if one != "object" else {})}
        else:
            self.types = {t: "object" if t == "object" else self.names.fresh() for t in task.type_parents}
            self.type_parents = {self.types[t]: p and self.types[p] for t, p in task.type_parents.items()}
        self.objects = {o: self.names.fresh() for o in task.objects}
        self.predicates = {p: (self.names.fresh(), self.names.permutation(len(a))) for p, a in task.predicates.items()}
        self.actions = {a.name: (self.names.fresh(), self.names.permutation(len(a.parameters))) for a in task.actions}

    def shuffled(self, items) -> list:
        items = list(items)
        self.rnd.shuffle(items)
        return items

    def formula(self, f: Formula, scope: dict[str, str]) -> Formula:
        if isinstance(f, Atom):
            name, order = self.predicates[f.predicate]
            return Atom(name, tuple(scope.get(f.args[i]) or self.objects[f.args[i]] for i in order))
        if isinstance(f, Equals):
            left, right = (scope.get(t) or self.objects[t] for t in self.shuffled([f.left, f.right]))
            return Equals(left, right)
        if isinstance(f, Not):
            return Not(self.formula(f.arg, scope))
        if isinstance(f, (And, Or)):
            return type(f)(tuple(self.shuffled(self.formula(p, scope) for p in f.parts)))
        inner, variables = self.bind(f.variables, scope)
        return Quantified(f.kind, tuple(self.shuffled(variables)), self.formula(f.body, inner))

    def bind(self, variables, scope) -> tuple[dict[str, str], list[tuple[str, str]]]:
        inner = {**scope, **{v: "?" + self.names.fresh() for v, _ in variables}}
        return inner, [(inner[v], self.types[t]) for v, t in variables]

    def action(self, schema: ActionSchema) -> ActionSchema:
        name, order = self.actions[schema.name]
        scope, parameters = self.bind(schema.parameters, {})
        effects = []
        for group in schema.effects:
            inner, variables = self.bind(group.variables, scope)
            adds = tuple(self.shuffled(self.formula(a, inner) for a in group.adds))
            deletes = tuple(self.shuffled(self.formula(a, inner) for a in group.deletes))
            effects.append(EffectGroup(tuple(variables), self.formula(group.condition, inner), adds, deletes))
        return ActionSchema(
            name, tuple(parameters[i] for i in order), self.formula(schema.precondition, scope), tuple(effects)
        )

    def copy(self) -> RandomCopy:
        task = self.task
        domain = Domain(
            name=self.names.fresh(),
            type_parents=self.type_parents,
            constants={self.objects[c]: self.types[task.objects[c]] for c in task.domain_constants},
            predicates={
                self.predicates[p][0]: tuple(self.types[args[i]] for i in self.predicates[p][1])
                for p, args in self.shuffled(task.predicates.items())
            },
            actions=tuple(self.shuffled(self.action(a) for a in task.actions)),
        )
        renamed = Task(
            domain=domain,
            problem_name=self.names.fresh(),
            objects={self.objects[o]: self.types[t] for o, t in self.shuffled(task.objects.items())},
            init=frozenset(
                (self.predicates[a[0]][0], *(self.objects[a[1:][i]] for i in self.predicates[a[0]][1]))
                for a in task.init
            ),
            goal=self.formula(task.goal, {}),
            problem_text="",
        )
        return RandomCopy(
            self.random_case(write_domain(renamed)),
            self.random_case(write_problem(renamed)),
            self.predicates,
            self.actions,
            self.objects,
        )

    def random_case(self, text: str) -> str:
        upper = self.rnd.random() < 0.5
        return "".join(c.upper() if upper and self.rnd.random() < 0.5 else c for c in text)


def random_copy(task: Task, rnd: random.Random) -> RandomCopy:
    """A copy of ``task`` with fresh random names for everything, shuffled orders and random upper case.

    Untyped domains, ``- object`` typing and one user type everywhere are interchangeable, so a
    copy of a single-typed domain takes any of the three.
    """
    return _Renamer(task, rnd).copy()
