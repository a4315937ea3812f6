"""Does a greedy model learn blocksworld better from a teacher whose choice depends on the state alone?

Usage (the experiment in the README's "One model for every bundled domain")::

    gideon-cd pipeline blocksworld=3000 --planner builtin --workers 2 --seed 11 --time-limit 10 \\
        --out runs/all_model/bw3000
    python3 bench/blocksworld_teacher.py relabel --source runs/all_model/bw3000/dataset --out runs/teacher
    for v in builtin policy; do gideon-cd train --data runs/teacher/$v/dataset --base medium \\
        --out runs/teacher/${v}_model --prompt-format step --epochs 3 --batch-size 32 --lr 1.5e-3 --seed 0 \\
        --threads 1 --validity-sample 16 --validity-modes state --validity-max-steps 40 --group-by-length; done
    python3 bench/blocksworld_teacher.py evaluate --out runs/teacher

and the same with each object's facts together in the prompt (``--prompt objects``, below),
and longer, to tell the prompt from the training budget::

    python3 bench/blocksworld_teacher.py train --prompt objects -- --data runs/teacher/policy/dataset \
        --base medium --out runs/teacher/objects8_model --prompt-format step --epochs 8 --batch-size 32 \
        --lr 1.5e-3 --seed 0 --threads 1 --validity-sample 16 --validity-modes state --validity-max-steps 40 \
        --group-by-length --eval-steps 100000
    python3 bench/blocksworld_teacher.py train --prompt facts -- ... --out runs/teacher/policy8_model ...
    python3 bench/blocksworld_teacher.py evaluate --out runs/teacher \
        --models builtin_model,policy_model,objects_model:objects,policy8_model,objects8_model:objects

``relabel`` keeps the source dataset's problems of at most ``--max-objects`` blocks,
split as they were, twice: ``builtin/`` with the plans as the pipeline's planner
wrote them, and ``policy/`` with the plan that, from every state on its path, takes
the first action by name among those that start a shortest plan (distances from a
breadth-first search of the whole reachable state space, so only small problems).
``evaluate`` plans the test split in state mode (greedy, lite runtime, 60 steps) with
each model (``NAME:objects`` for one trained on the objects prompt) and the no-model
baseline (``random``), and prints solved counts and plan lengths against the shortest
(``--test SPLIT``: another dataset's split, e.g. gripper's, whose own plans then stand for
"the shortest").

``--prompt objects`` is an experiment, not a product format: it replaces the step
prompt's sorted fact and goal lines, in this process only, by one line per object with
the fluent facts whose first argument it is and its unmet goal atoms (``b1: (clear b1)
(ontable b1) todo: (on b1 b3)``), so that what decides a block's move sits together.
``--prompt arity`` keeps the product's lines but orders the state's facts by their number
of arguments first (then as the product does), so that facts of one object, as gripper's
``(at-robby room3)``, come before the relations that must be read against them: a causal
model reading ``(at ball2 room3)`` has then already seen where the robot is.
``--prompt can`` is the product's step prompt with one more line, ``can:``, listing every
action applicable in the state (loop avoidance aside), so that whether a needed ball can be
picked up here is one look-up in the prompt rather than a join of the ball's place, the goal
and the robot's room.
The product's ``helpful`` prompt format (``--prompt-format helpful`` after ``--``, see
:mod:`gideon_cd.lm.prompts`) began here as ``--prompt helpful``; a model's config names
its format, so ``evaluate`` and ``bench/decision_accuracy.py`` need no kind for it.
"""

from __future__ import annotations

import argparse
import json
import sys
from collections import deque
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from gideon_cd.data.dataset import SPLITS, read_split, write_dataset_info, write_json_list  # noqa: E402
from gideon_cd.data.generator import problem_key  # noqa: E402
from gideon_cd.lm import prompts  # noqa: E402
from gideon_cd.lm.training import record_task  # noqa: E402
from gideon_cd.pddl.logic import GroundAction, format_atom  # noqa: E402
from gideon_cd.pddl.plan_text import format_plan  # noqa: E402
from gideon_cd.pddl.simulator import Simulator  # noqa: E402
from gideon_cd.pddl.state import State  # noqa: E402
from gideon_cd.pddl.task import Task  # noqa: E402

MAX_STEPS = 60
PRODUCT_STEP_PROMPT = prompts.step_prompt
PRODUCT_FLUENT_FACTS = prompts.fluent_facts


def policy_plan(task: Task) -> list[GroundAction]:
    """From each state, the first action by name whose successor is one step nearer the goal."""
    sim = Simulator(task)
    moves: dict = {}
    queue, seen = deque([sim.initial_state]), {sim.initial_state}
    while queue:
        state = queue.popleft()
        moves[state] = sorted(sim.successors(state), key=lambda move: str(move[0]))
        for _, after in moves[state]:
            if after not in seen:
                seen.add(after)
                queue.append(after)
    before: dict = {state: [] for state in moves}
    for state, edges in moves.items():
        for _, after in edges:
            before[after].append(state)
    distance = {state: 0 for state in moves if sim.goal_reached(state)}
    queue = deque(distance)
    while queue:
        state = queue.popleft()
        for earlier in before[state]:
            if earlier not in distance:
                distance[earlier] = distance[state] + 1
                queue.append(earlier)
    plan, state = [], sim.initial_state
    while distance[state] > 0:
        action, state = next((a, s) for a, s in moves[state] if distance.get(s) == distance[state] - 1)
        plan.append(action)
    return plan


def tower_plan(task: Task) -> list[GroundAction]:
    """The plan of a simple state-only policy that builds the goal towers from the table up.

    A block is *placed* when it sits where the goal wants it (a block the goal says
    nothing of: on the table, or on a placed block that no goal wants another block on),
    on a placed block or the table. With a free hand: take a clear unplaced block whose
    goal place is ready (the table, or a clear placed block), else unstack a clear
    unplaced block onto the table; holding a block: stack it on its goal block when that
    one is ready, else put it down. Ties go to the first block by name. It never
    dead-ends, and its plans are at most about twice the shortest.
    """
    sim = Simulator(task)
    goals = [tuple(text.strip("()").split()) for text in sim.unmet_goals(State(frozenset()))]  # all, as atoms
    wanted = {a[1]: a[2] for a in goals if a[0] == "on"} | {a[1]: "table" for a in goals if a[0] == "ontable"}
    plan, state = [], sim.initial_state
    for _ in range(4 * len(task.objects) + 4):
        if sim.goal_reached(state):
            return plan
        step = GroundAction(*_tower_move(set(state), wanted))
        plan.append(step)
        state = sim.apply(state, step)
    raise RuntimeError(f"the tower policy did not reach the goal of {task.problem_name}")


def _tower_move(facts: set, wanted: dict[str, str]) -> tuple[str, tuple[str, ...]]:
    """:func:`tower_plan`'s choice in the state ``facts``: an action's name and arguments."""
    below = {a[1]: a[2] for a in facts if a[0] == "on"} | {a[1]: "table" for a in facts if a[0] == "ontable"}
    claimed = {goal for goal in wanted.values() if goal != "table"}  # blocks some goal puts another block on

    def placed(block: str) -> bool:
        if block not in below:
            return False
        support = below[block]
        if block in wanted:
            fits = wanted[block] == support
        else:
            fits = support == "table" or support not in claimed
        return fits and (support == "table" or placed(support))

    def ready(block: str) -> bool:  # the goal place of ``block`` can take it now
        goal = wanted.get(block)
        return goal == "table" or (goal is not None and ("clear", goal) in facts and placed(goal))

    held = next((a[1] for a in facts if a[0] == "holding"), None)
    if held is not None:
        if wanted.get(held) not in (None, "table") and ready(held):
            return "stack", (held, wanted[held])
        return "put-down", (held,)
    clear = sorted(a[1] for a in facts if a[0] == "clear" and not placed(a[1]))
    block = next((b for b in clear if ready(b)), None) or next(b for b in clear if below[b] != "table")
    return ("pick-up", (block,)) if below[block] == "table" else ("unstack", (block, below[block]))


TEACHERS = ("builtin", "policy", "tower")


def relabel(source: Path, out: Path, max_objects: int, teachers=TEACHERS, exclude: Path | None = None) -> None:
    """``out/TEACHER/dataset`` for each of ``teachers``; problems also in the split ``exclude`` are left out."""
    label = {"builtin": lambda task, record: record["output"], "policy": lambda task, _: format_plan(policy_plan(task))}
    label["tower"] = lambda task, _: format_plan(tower_plan(task))
    excluded = set() if exclude is None else {problem_key(record_task(r)) for r in read_split(exclude)}
    for split in SPLITS:
        rows: dict[str, list] = {name: [] for name in teachers}
        for record in read_split(source / f"{split}.json"):
            task = record_task(record)
            if len(task.objects) <= max_objects and not (excluded and problem_key(task) in excluded):
                for name in teachers:
                    rows[name].append({**record, "output": label[name](task, record)})
        for name, records in rows.items():
            folder = out / name / "dataset"
            folder.mkdir(parents=True, exist_ok=True)
            write_json_list(folder / f"{split}.json", records)
            write_dataset_info(folder)
        steps = ", ".join(f"{sum(r['output'].count(chr(10)) for r in rows[n])} steps by {n}" for n in teachers)
        print(f"{split}: {len(next(iter(rows.values())))} problems, {steps}")


def objects_prompt(task: Task, state, sim: Simulator | None = None, constant_facts=None) -> str:
    """The ``--prompt objects`` step prompt: nullary facts, then per object its fluent facts and unmet goals."""
    sim = sim or Simulator(task)
    state = state if isinstance(state, frozenset) else State(state)
    facts, todo = prompts.fluent_facts(task, state), sim.unmet_goals(state)
    lines = [f"domain: {task.domain_name}", " ".join(format_atom(a) for a in facts if len(a) == 1)]
    for name in sorted(task.objects):
        mine = " ".join(format_atom(a) for a in facts if a[1:2] == (name,))
        wanted = " ".join(t for t in sorted(todo) if t[1:].split(" ")[1].rstrip(")") == name)
        lines.append(f"{name}: {mine}" + (f" todo: {wanted}" if wanted else ""))
    return "\n".join(line for line in lines if line) + "\n" + prompts.RESPONSE_MARKER


def can_prompt(task: Task, state, sim: Simulator | None = None, constant_facts=None) -> str:
    """The ``--prompt can`` step prompt: the product's, then a ``can:`` line of the applicable actions."""
    sim = sim or Simulator(task)
    state = state if isinstance(state, frozenset) else State(state)
    product = PRODUCT_STEP_PROMPT(task, state, sim, constant_facts).removesuffix(prompts.RESPONSE_MARKER)
    can = " ".join(sorted(str(a) for a in sim.applicable(state)))
    return f"{product}can: {can}\n{prompts.RESPONSE_MARKER}"


def arity_first_facts(task: Task, facts) -> list:
    """The ``--prompt arity`` order of the fluent facts: by number of arguments, then as the product sorts them."""
    return sorted(PRODUCT_FLUENT_FACTS(task, facts), key=len)  # a stable sort keeps the product's order within


PROMPTS = {  # --prompt KIND -> the step prompt and the fluent facts' order this process then uses
    "facts": (PRODUCT_STEP_PROMPT, PRODUCT_FLUENT_FACTS),  # the product's
    "objects": (objects_prompt, PRODUCT_FLUENT_FACTS),
    "arity": (PRODUCT_STEP_PROMPT, arity_first_facts),
    "can": (can_prompt, PRODUCT_FLUENT_FACTS),
}


def use_prompt(kind: str) -> None:
    """Make this process's step prompt the one ``kind`` names in :data:`PROMPTS`."""
    prompts.step_prompt, prompts.fluent_facts = PROMPTS[kind]


def evaluate(out: Path, models: list[str], result: str = "evaluation.json", test: Path | None = None) -> None:
    from gideon_cd.lm.batch import plan_many
    from gideon_cd.lm.lite import load_lite_model
    from gideon_cd.planners.random_policy import RandomPolicy

    records = read_split(test or out / "policy" / "dataset" / "test.json")
    tasks = [record_task(r) for r in records]
    shortest = [r["output"].count("\n") for r in records]
    rows = {}
    for spec in models:
        name, _, kind = spec.partition(":")
        use_prompt(kind or "facts")
        results = plan_many(tasks, load_lite_model(out / name), "state", batch_size=64, max_steps=MAX_STEPS)
        rows[spec] = [len(r.actions) if r.solved else None for r in results]
    use_prompt("facts")
    baseline = RandomPolicy(max_steps=MAX_STEPS)
    walks = [baseline.solve(task) for task in tasks]
    rows["random (no model)"] = [len(w.plan) if w.solved else None for w in walks]
    summary = {}
    for name, found in rows.items():
        solved = [(n, best) for n, best in zip(found, shortest) if n is not None]
        ratio = sum(n for n, _ in solved) / max(1, sum(best for _, best in solved))
        summary[name] = {"solved": len(solved), "problems": len(tasks), "length_vs_shortest": round(ratio, 3)}
        print(f"{name}: solved {len(solved)}/{len(tasks)} within {MAX_STEPS} steps, length {ratio:.2f}x the shortest")
    (out / result).write_text(json.dumps(summary, indent=2) + "\n")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    sub = parser.add_subparsers(dest="command", required=True)
    make = sub.add_parser("relabel")
    make.add_argument("--source", type=Path, required=True)
    make.add_argument("--out", type=Path, required=True)
    make.add_argument("--max-objects", type=int, default=6)
    make.add_argument("--teachers", default=",".join(TEACHERS), help="which labellings to write")
    make.add_argument("--exclude", type=Path, help="a split whose problems are left out (no leak into its tests)")
    train = sub.add_parser("train", help="gideon-cd train with this process's step prompt (args after --)")
    train.add_argument("--prompt", choices=tuple(PROMPTS), default="facts")
    train.add_argument("train_args", nargs=argparse.REMAINDER)
    check = sub.add_parser("evaluate")
    check.add_argument("--out", type=Path, required=True)
    check.add_argument("--models", default="builtin_model,policy_model", help="model folders under --out")
    check.add_argument("--result", default="evaluation.json", help="the summary's file name under --out")
    check.add_argument("--test", type=Path, help="the split to plan (default: OUT/policy/dataset/test.json)")
    args = parser.parse_args()
    if args.command == "relabel":
        relabel(args.source, args.out, args.max_objects, args.teachers.split(","), args.exclude)
    elif args.command == "train":
        from gideon_cd.cli import main as cli

        use_prompt(args.prompt)
        sys.exit(cli(["train", *[a for a in args.train_args if a != "--"]]))
    else:
        evaluate(args.out, args.models.split(","), args.result, args.test)


if __name__ == "__main__":
    main()
