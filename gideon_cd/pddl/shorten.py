"""Shorten a valid plan: leave out the actions it does not need, and take one action where it takes a detour.

A step-by-step planner commits to actions before it knows the rest of the plan, so
its plans carry detours: a block put on the table and picked up again, a ferry
sailing to a port where it does nothing on its way to the next. Two rewrites,
repeated until neither shortens the plan:

- **Action elimination** (Nakhost and Müller, 2010): each action in turn is left
  out, the rest replayed from the state before it, skipping every later action
  that no longer applies; the shorter plan is kept when the goal still holds at
  its end.
- **Shortcuts**: from each state on the plan, where one applicable action leads
  to a state the plan reaches later, that action replaces the actions between
  (and a stretch that comes back to a state it left is cut out); this is their
  plan neighbourhood search at depth one, without its graph.

Every step of the result applies in turn and the goal holds at its end, so it
keeps every guarantee the plan had; it is never longer, and the same plan always
gives the same result. It is not optimal: a detour no single action bypasses stays.

It honours the request's time limit and cancellation (``sim.budget``, a
:class:`~gideon_cd.pddl.budget.Budget`): once they run out, or once less time is left
than one replay of the plan took (the caller's check of the result is such a replay),
it returns the plan as shortened so far, which is as valid as every plan it had.
"""

from __future__ import annotations

import time
from collections.abc import Iterator, Sequence
from dataclasses import dataclass

from gideon_cd.pddl.budget import Budget
from gideon_cd.pddl.logic import TRUE, Atom, GroundAction, GroundAtom, Quantified, subformulas
from gideon_cd.pddl.simulator import Simulator, State

REPLAY_CHECK_EVERY = 32  # replayed steps between two looks at the budget

Step = tuple[GroundAction, int]  # an action, and the position of the written action it stands for


@dataclass(frozen=True)
class _Clock:
    """When shortening stops: ``budget`` runs out, or less than ``reserve_s`` is left before its deadline (one
    replay of the plan: the check of the result that comes after, so the answer is not late; at 20x spanner
    shortening to the deadline made three answers of six 0.1-0.3 s late)."""

    budget: Budget
    reserve_s: float

    def out(self) -> bool:
        if self.budget.exhausted() is not None:
            return True
        return self.budget.deadline is not None and time.monotonic() > self.budget.deadline - self.reserve_s


def shorten_plan(
    sim: Simulator, actions: Sequence[GroundAction], initial_state: State | None = None
) -> list[GroundAction]:
    """``actions`` made shorter where they need not be so long, or as given if they are not a valid plan.

    ``initial_state`` defaults to the problem's. Each round costs one replay of the rest of the plan
    per action tried (less where leaving one out only delays the plan's path) and one successor
    generation per state on the plan. Once ``sim.budget`` runs out (its deadline, its stop event) the
    plan comes as shortened so far.
    """
    return [action for action, _ in shortened_steps(sim, actions, initial_state)]


def shortened_steps(
    sim: Simulator, actions: Sequence[GroundAction], initial_state: State | None = None, settled: int | None = None
) -> list[Step]:
    """:func:`shorten_plan`'s actions, each with the position in ``actions`` (0-based) of the action it
    stands for: itself, or the last of those a shortcut replaces (so a planner can give each its time).

    ``settled``: the actions from that position on are already this shortening's result from the state
    before them (the default plan's search steps, shortened before they streamed). Every end of such a
    plan is that too, from its own first state, so wherever the plan still ends in them (the same actions
    from the same states) no try on them can succeed and none is made: the same result, in the time the
    actions before them take."""
    return shortened_to_the_end(sim, actions, initial_state, settled)[0]


def shortened_to_the_end(
    sim: Simulator, actions: Sequence[GroundAction], initial_state: State | None = None, settled: int | None = None
) -> tuple[list[Step], bool]:
    """:func:`shortened_steps`, and whether it ran to its end (a round that left nothing out) before its time
    did: only then can no try on its result succeed."""
    start = sim.initial_state if initial_state is None else initial_state
    steps = [(action, i) for i, action in enumerate(actions)]
    if sim.budget.exhausted() is not None:  # no time to shorten: not even to replay it (at 20x miconic, 0.5 s)
        return steps, False
    replayed = time.monotonic()
    states = _trajectory(sim, start, actions)  # states[i]: the state before steps[i]
    if states is None or not sim.goal_reached(states[-1]):
        return steps, False
    clock = _Clock(sim.budget, time.monotonic() - replayed)
    tail = [] if settled is None else list(zip(actions[settled:], states[settled:], strict=False))
    effects, reach = _StepEffects.of(sim), _changes_per_action(sim.task)  # one per call: ground actions kept
    while not clock.out():
        length = len(steps)
        # each step's changed atoms, for both passes: elimination keeps them up with the steps it leaves out
        changed = None if effects is None and reach is None else _changed_atoms(states)
        _eliminate(sim, steps, states, tail, clock, effects, changed)
        steps, states = _shortcut(sim, steps, states, tail, clock, effects, changed, reach)
        if len(steps) == length:
            return steps, not clock.out()  # a round cut short by the clock leaves nothing out either
    return steps, False


def _trajectory(sim: Simulator, state: State, plan: Sequence[GroundAction]) -> list[State] | None:
    """Every state along ``plan`` from ``state`` (its length plus one), or ``None`` where a step does not apply."""
    states = [state]
    for action in plan:
        if not sim.is_applicable(state, action):
            return None
        state = sim.apply(state, action, check=False)
        states.append(state)
    return states


def _settled_at(steps: list[Step], states: list[State], tail: list[tuple[GroundAction, State]]) -> int:
    """The first position from which ``steps`` end in the last of ``tail``'s steps (an action and the state
    before it: a plan already shortened from its first state), the same actions from the same states."""
    n, m = len(steps), 0
    while m < min(n, len(tail)) and steps[n - 1 - m][0] == tail[-1 - m][0] and states[n - 1 - m] == tail[-1 - m][1]:
        m += 1
    return n - m


def _eliminate(
    sim: Simulator,
    steps: list[Step],
    states: list[State],
    tail: list[tuple[GroundAction, State]],
    clock: _Clock,
    effects: _StepEffects | None,
    changed: list[frozenset] | None,
) -> None:
    """Greedy action elimination from the first step on, in place, up to the steps ``tail`` settles (until
    ``clock`` runs out); ``changed`` (each step's changed atoms, where given) is kept up with the steps."""
    i, end = 0, _settled_at(steps, states, tail)
    while i < end and not clock.out():
        if effects is None or changed is None:
            rest = _replay_skipping(sim, steps, states, i, clock)
        else:
            rest = _replay_skipping_by_difference(sim, effects, steps, states, changed, i, clock)
        if rest is not None:
            steps[i:] = rest[0]
            states[i + 1 :] = rest[1]
            if changed is not None:
                changed[i:] = _changed_atoms(states[i:])
            end = _settled_at(steps, states, tail)
        else:
            i += 1


def _changed_atoms(states: list[State]) -> list[frozenset]:
    """The atoms each step changes (``states[j] ^ states[j + 1]``, built from the two differences: a symmetric
    difference of two large sets is as large a table, which every later use of it walks, 40 us for two atoms)."""
    return [(before - after) | (after - before) for before, after in zip(states, states[1:], strict=False)]


def _replay_skipping(
    sim: Simulator, steps: list[Step], states: list[State], left_out: int, clock: _Clock
) -> tuple[list[Step], list[State]] | None:
    """The steps after ``steps[left_out]`` from the state before it, without those that no longer apply,
    with the state after each one kept, if the goal holds at its end; else ``None``.

    Once the replay is back on the plan's own path (the state after a step is the one the plan had
    there), the rest is the plan's own and reaches the goal: it is taken as it is, not replayed. Once
    ``clock`` runs out it gives ``None`` (checked every :data:`REPLAY_CHECK_EVERY` steps: a replay of a
    long plan over large states takes a second).
    """
    state = states[left_out]
    rest: list[Step] = []
    after: list[State] = []
    for j in range(left_out + 1, len(steps)):
        if not (j - left_out) % REPLAY_CHECK_EVERY and clock.out():
            return None  # out of time: the plan stays as it is
        action = steps[j][0]
        if sim.is_applicable(state, action):
            state = sim.apply(state, action, check=False)
            rest.append(steps[j])
            after.append(state)
            if state == states[j + 1]:
                return rest + steps[j + 1 :], after + states[j + 2 :]
    return (rest, after) if sim.goal_reached(state) else None


class _StepEffects:
    """Each ground action's precondition atoms, adds and deletes, for a task whose effects do not depend on the
    state (no ``when``, no ``forall``) and whose preconditions quantify over nothing: there, a state that differs
    from the plan's own state at a step only in some atoms is followed by those atoms alone, not copied whole."""

    def __init__(self, sim: Simulator) -> None:
        self.sim = sim
        self._known: dict[GroundAction, tuple[frozenset, frozenset, frozenset]] = {}

    @classmethod
    def of(cls, sim: Simulator) -> _StepEffects | None:
        for schema in sim.task.actions:
            if any(isinstance(f, Quantified) for f in subformulas(schema.precondition)) or any(
                group.variables or group.condition != TRUE for group in schema.effects
            ):
                return None
        return cls(sim)

    def holds(self, action: GroundAction, state: State, differ: set) -> bool:
        """Whether ``action``'s precondition holds in the state that differs from ``state`` in ``differ``."""
        return self.sim.holds(self.sim.schema(action).precondition, _Apart(state, differ), self.sim.binding(action))

    def __call__(self, action: GroundAction) -> tuple[frozenset, frozenset, frozenset]:
        """``action``'s precondition atoms, adds and deletes."""
        found = self._known.get(action)
        if found is None:
            schema, binding = self.sim.schema(action), self.sim.binding(action)
            adds = frozenset(atom.ground(binding) for group in schema.effects for atom in group.adds)
            deletes = frozenset(atom.ground(binding) for group in schema.effects for atom in group.deletes)
            needs = frozenset(f.ground(binding) for f in subformulas(schema.precondition) if isinstance(f, Atom))
            found = self._known[action] = (needs, adds, deletes)
        return found


class _Apart:
    """The state that differs from ``state`` in the atoms ``differ``, as :meth:`Simulator.holds` reads a state
    (``in``) for a formula without quantifiers."""

    __slots__ = ("state", "differ")

    def __init__(self, state: State, differ: set) -> None:
        self.state, self.differ = state, differ

    def __contains__(self, atom: GroundAtom) -> bool:
        return (atom in self.state) != (atom in self.differ)


def _replay_skipping_by_difference(
    sim: Simulator,
    effects: _StepEffects,
    steps: list[Step],
    states: list[State],
    changed: list[frozenset],
    left_out: int,
    clock: _Clock,
) -> tuple[list[Step], list[State]] | None:
    """:func:`_replay_skipping`, the same result, with the replayed state kept as the atoms in which it differs
    from the plan's state at the same position (``differ``): a step of the plan applied there where its
    precondition mentions none of them (it held in the plan's state), tested on the two together where it
    does; an applied step's own atoms then agree, a skipped one's change differs by what it would have done.
    At 20x miconic a state copy is 12,800 atoms, and shortening a 500-step search plan ran out its 50 s."""
    differ = set(changed[left_out])  # the state before the left-out step, against the plan's state after it
    kept: list[tuple[int, frozenset]] = []  # each step applied, and ``differ`` after it
    for j in range(left_out + 1, len(steps)):
        if not (j - left_out) % REPLAY_CHECK_EVERY and clock.out():
            return None  # out of time: the plan stays as it is
        action = steps[j][0]
        needs, adds, deletes = effects(action)
        if needs.isdisjoint(differ) or effects.holds(action, states[j], differ):
            differ.difference_update(adds)
            differ.difference_update(deletes)
            kept.append((j, frozenset(differ)))
            if not differ:  # back on the plan's own path
                rest, after = _materialised(steps, states, kept)
                return rest + steps[j + 1 :], after + states[j + 2 :]
        else:
            differ.symmetric_difference_update(changed[j])
    end = State(states[-1].symmetric_difference(differ))
    return _materialised(steps, states, kept) if sim.goal_reached(end) else None


def _materialised(
    steps: list[Step], states: list[State], kept: list[tuple[int, frozenset]]
) -> tuple[list[Step], list[State]]:
    """The replay's steps, and the state after each, from the differences kept at each."""
    return [steps[j] for j, _ in kept], [State(states[j + 1].symmetric_difference(d)) for j, d in kept]


def _shortcut(
    sim: Simulator,
    steps: list[Step],
    states: list[State],
    tail: list[tuple[GroundAction, State]],
    clock: _Clock,
    effects: _StepEffects | None,
    changed: list[frozenset] | None,
    reach: int | None,
) -> tuple[list[Step], list[State]]:
    """The plan with each stretch that one action bypasses replaced by it, and each loop cut, from the start on
    (the plan as it was, should ``clock`` run out meanwhile); the steps ``tail`` settles as they are."""
    last = {state: i for i, state in enumerate(states)}  # the last position of each state on the plan
    out, out_states = [], [states[0]]
    i, end = 0, _settled_at(steps, states, tail)
    while i < len(steps):
        if clock.out():
            return steps, states
        if i >= end:
            return out + steps[i:], out_states + states[i + 1 :]
        if last[states[i]] > i:  # the plan comes back here later: what it does in between is a loop
            i = last[states[i]]
            continue
        best, step = i + 1, steps[i]
        for action, state in _bypasses(sim, effects, states, changed, i, reach):
            later = last.get(state, -1)
            if later > best:
                best, step = later, (action, steps[later - 1][1])
        out.append(step)
        out_states.append(states[best])
        i = best
    return out, out_states


def _bypasses(
    sim: Simulator,
    effects: _StepEffects | None,
    states: list[State],
    changed: list[frozenset] | None,
    i: int,
    reach: int | None,
) -> Iterator[tuple[GroundAction, State]]:
    """Actions applicable in ``states[i]`` (in the simulator's order), each with the state it leads to, among
    them every one that leads to a state on the plan after the next.

    Only a state that differs from ``states[i]`` in at most ``reach`` atoms (the most one action changes) can be
    one: where the plan has none after the next, nothing is generated (at 20x spanner a state's successors took
    0.1-0.2 s, most of the pass's time). Where effects do not depend on the state, an action's change is matched
    against those differences without building the state it leads to (a copy of 12,800 atoms at 20x miconic)."""
    near = None if reach is None or changed is None else _near_later_states(changed, i, reach)
    if near is not None and not near:
        return
    if near is None or effects is None:
        yield from sim.successors(states[i])  # kept by the simulator: its decoding expanded most of them
        return
    state = states[i]
    for action in sim.applicable(state):
        _, adds, deletes = effects(action)
        change = frozenset(atom for atom in adds if atom not in state) | frozenset(
            atom for atom in deletes if atom in state and atom not in adds
        )
        if change in near:
            yield action, states[near[change]]


def _changes_per_action(task) -> int | None:
    """The most atoms one action of ``task`` can change (its effect literals, conditional ones included), or
    ``None`` where an effect quantifies over objects (``forall``), which bounds nothing."""
    most = 0
    for schema in task.actions:
        if any(group.variables for group in schema.effects):
            return None
        most = max(most, sum(len(group.adds) + len(group.deletes) for group in schema.effects))
    return most


def _near_later_states(changed: list[frozenset], i: int, reach: int) -> dict[frozenset, int]:
    """The plan's states after the next that differ from the ``i``-th in at most ``reach`` atoms: those atoms,
    and a position of the state (``changed[j]``: the atoms step ``j`` changed). The difference is kept as the
    plan goes, so a step costs the atoms it changed, not the state's size."""
    near: dict[frozenset, int] = {}
    differ: set = set(changed[i])
    for j in range(i + 1, len(changed)):
        differ.symmetric_difference_update(changed[j])
        if len(differ) <= reach:
            near.setdefault(frozenset(differ), j + 1)
    return near
