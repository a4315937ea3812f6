"""Learn a domain from its example problems: ``gideon-cd learn DOMAIN TASK... --out DK`` (issue #38).

It sits above :mod:`gideon_cd.lm`, as :mod:`gideon_cd.benchmark` does, and uses the package's own
parts for each concept: the parser, the planners, the problem writer, the dataset format and
``train()``. The design:

1. **Refuse at once** a domain it cannot handle, with the reason and its place: whatever the
   package's parser refuses (numeric fluents, ``:functions``, action costs, durative actions,
   derived predicates), checked on the domain alone before any example is read, and goals that
   are not conjunctions of atoms (:mod:`.inputs`).
2. **Solve the examples** it can, a per-problem time limit each, with the builtin h_FF search
   and then Fast Downward lama-first where ``up-fast-downward`` is installed; every plan is
   replayed by the simulator's validator before it is kept (:mod:`.solving`).
3. **Grow a training set** of the same kind: random walks from the examples' initial states reach
   new initial states and goal states; goals are that state's atoms of the predicates the
   examples' goals use, as many as the example's goal has (:mod:`.walks`). Each is written with
   the package's problem writer, deduplicated by problem identity, solved and validated; a tenth
   go to val and a tenth to test, by identity. Seeded: the same inputs give the same problems.
4. **Train** the bundled model's recipe (``ranked-best`` prompt, constrained loss, spread
   indices) from scratch with ``train()`` on the Alpaca splits of the package's dataset code,
   planning its steps to fit the budget (:mod:`.training`); then plan the held-out problems and
   write the model card (:mod:`.card`). ``--budget`` is this run's wall clock, every stage
   included; every step is journaled (:mod:`.journal`), so a rerun with the same folder goes on
   where a run stopped, killed or out of budget, and redoes nothing (:mod:`.run`).
5. The folder is a model like any other: it records its domain (as a bundled one where it is a
   copy of one, else with its text), so ``gideon-cd plan ... --model DK`` and
   ``gideon_cd.plan(..., model=DK)`` plan the learned domain rather than refusing it as unknown.
"""

from __future__ import annotations

from gideon_cd.learning.inputs import Example, GoalProfile, check_domain, goal_profile, read_examples
from gideon_cd.learning.options import LearnOptions, LearnReport
from gideon_cd.learning.run import learn
from gideon_cd.learning.solving import DEFAULT_PLANNERS, Solution, solve
from gideon_cd.learning.walks import DrawnProblem, draw_problem

__all__ = [
    "DEFAULT_PLANNERS",
    "DrawnProblem",
    "Example",
    "GoalProfile",
    "LearnOptions",
    "LearnReport",
    "Solution",
    "check_domain",
    "draw_problem",
    "goal_profile",
    "learn",
    "read_examples",
    "solve",
]
