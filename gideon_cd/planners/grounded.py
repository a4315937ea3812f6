"""The builtin search's successors from the grounding instead of the simulator's lifted queries.

:meth:`Simulator.applicable <gideon_cd.pddl.simulator.Simulator.applicable>` joins every schema's
precondition against the state each time a state is expanded; on a STRIPS task the grounding
(:mod:`gideon_cd.planners.grounding`) already holds every ground action a reachable state can fire,
so the applicable ones are those whose fluent preconditions the state holds all of, and whose negated
fluent preconditions it holds none of: two numpy counts over the state's atoms (a negated static atom is
decided once, from the initial state). Effects are the schema's, grounded once per action. The successors, their
order (schemas in domain order, then by arguments) and the states after them are the simulator's
(tests hold them to it), so the search finds the same plans either way.

Only for tasks whose every precondition is a conjunction of atoms, negated atoms and (in)equalities, whose
effects are plain (no ``forall``, no ``when``) and whose goal is a conjunction of positive atoms, and
only from a state whose fluent atoms the grounding reached; :func:`grounded_successors` returns
``None`` otherwise and the search asks the simulator.
"""

from __future__ import annotations

from collections import Counter
from collections.abc import Iterable

import numpy as np

from gideon_cd.pddl.logic import TRUE, Atom, Equals, Formula, GroundAction, GroundAtom, Not, conjuncts
from gideon_cd.pddl.simulator import Simulator
from gideon_cd.pddl.state import State
from gideon_cd.planners.array_ff import csr, gather
from gideon_cd.planners.relaxed import RelaxedTask


def _strips_precondition(formula: Formula) -> bool:
    """Whether ``formula`` is a conjunction of atoms, negated atoms and (in)equalities (the grounding decided the
    (in)equalities)."""
    if formula == TRUE:
        return True
    return all(
        isinstance(p, (Atom, Equals)) or (isinstance(p, Not) and isinstance(p.arg, (Atom, Equals)))
        for p in conjuncts(formula)
    )


def _precondition_parts(
    formula: Formula, static: frozenset[str] | set[str]
) -> tuple[list[Atom], list[Atom], list[Atom]]:
    """A STRIPS precondition's fluent atoms, and the static and the fluent atoms it requires false: read once a
    schema, not once an action (at 10x logistics, 201,782 actions)."""
    parts = conjuncts(formula)
    fluent = list(dict.fromkeys(p for p in parts if isinstance(p, Atom) and p.predicate not in static))
    negated = [p.arg for p in parts if isinstance(p, Not) and isinstance(p.arg, Atom)]
    return fluent, [a for a in negated if a.predicate in static], [a for a in negated if a.predicate not in static]


def is_strips(sim: Simulator) -> bool:
    """Whether ``sim``'s task has only STRIPS preconditions (negated atoms allowed), plain effects and a
    conjunctive positive goal."""
    task = sim.task
    for schema in task.actions:
        if not _strips_precondition(schema.precondition):
            return False
        if any(g.variables or g.condition != TRUE for g in schema.effects):
            return False
    goal = task.goal
    return goal == TRUE or all(isinstance(p, Atom) and not p.variables() for p in conjuncts(goal))


class GroundedSuccessors:
    """Applicable actions, successor states and the goal test of a STRIPS task, from its grounding."""

    def __init__(self, sim: Simulator, relaxed: RelaxedTask) -> None:
        task = sim.task
        position = {schema.name: i for i, schema in enumerate(task.actions)}
        self.actions: list[GroundAction] = sorted(relaxed.actions, key=lambda a: (position[a.name], a))
        static, aid = task.static_predicates, relaxed.atom_id
        self.atom_id = aid
        pre_of: list[list[int]] = [[] for _ in relaxed.atoms]
        negated_of: list[list[int]] = [[] for _ in relaxed.atoms]
        counts = []
        self._pre: dict[GroundAction, frozenset[GroundAtom]] = {}  # each action's fluent preconditions
        self._negated: dict[GroundAction, frozenset[GroundAtom]] = {}  # the fluent atoms it needs false
        parts = {s.name: (s.parameter_names, *_precondition_parts(s.precondition, static)) for s in task.actions}
        for index, action in enumerate(self.actions):
            names, fluent_atoms, negated_static, negated_fluent = parts[action.name]
            binding = dict(zip(names, action.args))
            fluent = {p.ground(binding) for p in fluent_atoms}
            blocked = any(p.ground(binding) in sim.initial_state for p in negated_static)  # then it never applies
            negated = {a for a in (p.ground(binding) for p in negated_fluent) if a in aid}  # one never reached: false
            counts.append(-1 if blocked else len(fluent))  # -1: no state holds that many, so it never applies
            self._pre[action], self._negated[action] = frozenset(fluent), frozenset(negated)
            for atom in fluent:
                pre_of[aid[atom]].append(index)
            for atom in negated:
                negated_of[aid[atom]].append(index)
        self.pre_count = np.asarray(counts, dtype=np.int64)
        self.pointers, self.flat = csr(pre_of)
        self.negated_pointers, self.negated_flat = csr(negated_of) if any(negated_of) else (None, None)
        # the actions a negated static precondition rules out: the relaxation has them, no state does
        self.never = frozenset(a for a, count in zip(self.actions, counts) if count < 0)
        self.sim = sim
        self._effects: dict[GroundAction, tuple[frozenset[GroundAtom], frozenset[GroundAtom]]] = {}
        self.goal = frozenset(p.ground({}) for p in conjuncts(task.goal) if isinstance(p, Atom))
        self.static = static
        self.index = {a: i for i, a in enumerate(relaxed.actions)}  # an action's index in the relaxation's list
        self._order = {a: i for i, a in enumerate(self.actions)}.__getitem__
        self._delete_ids: dict[GroundAction, tuple[int, ...]] = {}

    def searched(self, state: State) -> State:
        """``state`` as the search holds it: without its static atoms, which every state of the task shares and
        nothing here reads (applicability, effects, the goal and h_FF look at fluent atoms only), unless the goal
        names one. On floortile 56 of a state's 75 atoms are static, and the states were most of the memory."""
        if any(a[0] in self.static for a in self.goal):
            return state
        return State(a for a in state if a[0] not in self.static)

    def covers(self, state: Iterable[GroundAtom]) -> bool:
        """Whether every fluent atom of ``state`` is one the grounding reached (else some action it lacks might
        apply in the states after it)."""
        static = self.sim.task.static_predicates
        return all(a in self.atom_id for a in state if a[0] not in static)

    def applicable(self, state: State) -> list[GroundAction]:
        """The actions applicable in ``state``, in :meth:`Simulator.applicable`'s order."""
        get = self.atom_id.get
        ids = np.fromiter((i for i in map(get, state) if i is not None), dtype=np.int64)
        ready = _counts(self.pointers, self.flat, ids, len(self.actions)) == self.pre_count
        if self.negated_pointers is not None:
            ready &= _counts(self.negated_pointers, self.negated_flat, ids, len(self.actions)) == 0
        actions = self.actions
        return [actions[i] for i in np.flatnonzero(ready).tolist()]

    def apply(self, state: State, action: GroundAction) -> State:
        """The state after ``action`` (applicable in ``state``): its deletes, then its adds, as the simulator."""
        adds, deletes = self._effects_of(action)
        if not adds and not deletes:
            return state
        return State((state - deletes) | adds)

    def _effects_of(self, action: GroundAction) -> tuple[frozenset[GroundAtom], frozenset[GroundAtom]]:
        """``action``'s adds and deletes (ground atoms), kept."""
        effects = self._effects.get(action)
        if effects is None:
            schema = self.sim.task.action_by_name[action.name]
            binding = dict(zip(schema.parameter_names, action.args))
            adds = frozenset(a.ground(binding) for g in schema.effects for a in g.adds)
            deletes = frozenset(a.ground(binding) for g in schema.effects for a in g.deletes)
            effects = self._effects[action] = (adds, deletes)
        return effects

    def lookahead(self, relaxed: RelaxedTask, state: State, plan: Iterable[int]) -> list[tuple[GroundAction, State]]:
        """The relaxed plan (``plan``: its operators) carried out in the real task from ``state`` as far as it goes.

        Step by step, of its actions left that apply and add something, the first (in the grounding's order)
        that deletes nothing the goal or another of them needs (unless a third adds it back) is applied; where
        each such action breaks something, the one after which most of the others apply (the ferry sails where
        the car it holds goes). It stops when none applies. Where relaxed plans are nearly real ones (transport,
        lifts), one evaluation buys many steps, as YAHSP's lookahead states do. Returns each action with the
        state after it, without the detours that come back to a state on the way.
        """
        ops, names = relaxed.ops, relaxed.actions
        left = _PlanLeft(self, sorted({names[ops[o].action] for o in plan}, key=self._order))
        taken, current = [], state
        seen = {state: 0}  # each state on the way: how many steps lead to it
        while chosen := left.next_step(current):
            left.take(chosen)
            current = self.apply(current, chosen)
            if current in seen:  # a detour back to a state on the way (a block picked up and put down): cut
                back = seen[current]
                for _, cut in taken[back:]:
                    del seen[cut]
                del taken[back:]
            else:
                taken.append((chosen, current))
                seen[current] = len(taken)
                if self.goal <= current:
                    break
        return taken

    def goal_reached(self, state: State) -> bool:
        return self.goal <= state

    def ranks(self, relaxed: RelaxedTask, helpful: list[GroundAction], plan: Iterable[int]) -> dict[GroundAction, int]:
        """Per helpful action, how many atoms it deletes that the relaxed plan (``plan``: its operators) still
        needs (a goal, or a precondition of another of its actions) and none of its actions adds back.

        The search tries a state's helpful successors in this order (then the simulator's): one that breaks
        nothing the relaxed plan relies on usually takes a step along it, so its h_FF is one less; moving the
        gripper robot away from the balls it is about to pick does not (gripper at 5x: 2,789 -> 1,560
        evaluations to the same plan length)."""
        ops, is_goal, index = relaxed.ops, relaxed._is_goal, self.index
        if relaxed._array is not None:  # the search's h_FF is the compiled one: so is this loop
            counts = relaxed._array.broken(plan, [index[a] for a in helpful], [self._deletes(a) for a in helpful])
            return dict(zip(helpful, counts))
        made: set[int] = set()
        users: dict[int, set[int]] = {}
        for o in plan:
            made.update(ops[o].adds)
            for q in ops[o].pre:
                users.setdefault(q, set()).add(ops[o].action)
        found = {}
        for action in helpful:
            own = index[action]
            broken = 0
            for d in self._deletes(action):
                if d not in made and (is_goal[d] or len(users.get(d, ())) > (own in users.get(d, ()))):
                    broken += 1
            found[action] = broken
        return found

    def _deletes(self, action: GroundAction) -> tuple[int, ...]:
        """The atom ids ``action`` deletes (its static ones aside)."""
        found = self._delete_ids.get(action)
        if found is None:
            deletes = self._effects_of(action)[1]
            found = self._delete_ids[action] = tuple(sorted(self.atom_id[a] for a in deletes if a in self.atom_id))
        return found


class SimulatorSuccessors:
    """The same interface on the simulator's lifted queries, for the tasks :class:`GroundedSuccessors` does not
    cover; every helpful action ranks 0 (their order stays the simulator's), and there is no lookahead."""

    def __init__(self, sim: Simulator) -> None:
        self.sim = sim
        self.applicable = sim.applicable
        self.goal_reached = sim.goal_reached

    def apply(self, state: State, action: GroundAction) -> State:
        return self.sim.apply(state, action, check=False)

    def searched(self, state: State) -> State:
        """The state as it is: the simulator's queries join against its static atoms too."""
        return state

    def ranks(self, relaxed: RelaxedTask, helpful: list[GroundAction], plan: Iterable[int]) -> dict[GroundAction, int]:
        return dict.fromkeys(helpful, 0)

    def lookahead(self, relaxed: RelaxedTask, state: State, plan: Iterable[int]) -> list[tuple[GroundAction, State]]:
        """No lookahead: its steps would need the grounding's STRIPS effects, which these tasks lack."""
        return []


def _counts(pointers: np.ndarray, flat: np.ndarray, ids: np.ndarray, size: int) -> np.ndarray:
    """Per column (``size`` of them), how many of the CSR rows ``ids`` hold it."""
    return np.bincount(gather(pointers, flat, ids)[0], minlength=size)


def successors_for(sim: Simulator, relaxed: RelaxedTask, start: State) -> GroundedSuccessors | SimulatorSuccessors:
    """The search's successors from ``start``: :class:`GroundedSuccessors` where they apply, else the simulator's."""
    grounded = grounded_successors(sim, relaxed, start)
    return SimulatorSuccessors(sim) if grounded is None else grounded


def grounded_successors(sim: Simulator, relaxed: RelaxedTask, start: State) -> GroundedSuccessors | None:
    """``relaxed``'s :class:`GroundedSuccessors` for a search from ``start`` where the task and state allow it
    (module docstring), built once per relaxation; else ``None``."""
    if relaxed.task is not sim.task or not is_strips(sim):
        return None
    found = relaxed._successors
    if found is None:
        found = relaxed._successors = GroundedSuccessors(sim, relaxed)
    return found if found.covers(start) else None


class _PlanLeft:
    """The relaxed plan's actions a lookahead has not taken yet, with per atom how many of them (and the goal)
    need it, how many add it, and which of them need it (those that never apply left out)."""

    def __init__(self, moves: GroundedSuccessors, actions: list[GroundAction]) -> None:
        self.pre, self.negated, self.effects = moves._pre, moves._negated, moves._effects_of
        actions = [a for a in actions if a not in moves.never]
        self.actions, self.remaining = actions, set(actions)
        self.needed = Counter(moves.goal)
        self.made: Counter = Counter()
        self.users: dict[GroundAtom, list[GroundAction]] = {}
        for action in actions:
            self.needed.update(self.pre[action])
            self.made.update(self.effects(action)[0])
            for atom in self.pre[action]:
                self.users.setdefault(atom, []).append(action)

    def take(self, action: GroundAction) -> None:
        self.actions.remove(action)
        self.remaining.discard(action)
        self.needed.subtract(self.pre[action])
        self.made.subtract(self.effects(action)[0])

    def next_step(self, state: State) -> GroundAction | None:
        """Of the actions left that apply in ``state`` and add something, the first that deletes nothing the
        goal or another of them needs unless a third adds it back; else the one after which most others
        apply; ``None`` where none applies."""
        needed, made, breaking = self.needed, self.made, []
        for action in self.actions:
            pre = self.pre[action]
            adds, deletes = self.effects(action)
            if not pre <= state or adds <= state or not self.negated[action].isdisjoint(state):
                continue
            if all(needed[d] - (d in pre) <= 0 or made[d] - (d in adds) > 0 for d in deletes & state):
                return action
            breaking.append(action)
        if len(breaking) < 2:
            return breaking[0] if breaking else None
        return max(breaking, key=lambda a: self._enabled(a, state))

    def _enabled(self, action: GroundAction, state: State) -> int:
        """How many of the actions left apply after ``action`` that did not before it."""
        adds, deletes = self.effects(action)
        lost = deletes - adds  # the state after it, without copying the state (static atoms make it large)
        new = {b for atom in adds - state for b in self.users.get(atom, ()) if b in self.remaining and b != action}
        return sum(self._applies_after(b, state, adds, lost) for b in new)

    def _applies_after(self, action: GroundAction, state: State, adds: frozenset, lost: frozenset) -> bool:
        """Whether ``action`` applies in the state ``state`` becomes by adding ``adds`` and losing ``lost``."""
        if self.pre[action] & lost or not all(p in adds or p in state for p in self.pre[action]):
            return False
        return all(n not in adds and (n not in state or n in lost) for n in self.negated[action])
