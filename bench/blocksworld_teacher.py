"""Does a greedy model learn blocksworld better from a teacher whose choice depends on the state alone?

Usage (the experiment in docs/experiments.md, "Blocksworld: data, teachers, prompts")::

    gideon-cd pipeline blocksworld=3000 --planner builtin --workers 2 --seed 11 --time-limit 10 \\
        --out runs/all_model/bw3000
    python3 bench/blocksworld_teacher.py relabel --source runs/all_model/bw3000/dataset --out runs/teacher
    for v in builtin policy; do gideon-cd train --data runs/teacher/$v/dataset --base medium \\
        --out runs/teacher/${v}_model --prompt-format step --epochs 3 --batch-size 32 --lr 1.5e-3 --seed 0 \\
        --threads 1 --validity-sample 16 --validity-modes state --validity-max-steps 40 --group-by-length; done
    python3 bench/blocksworld_teacher.py evaluate --out runs/teacher

``relabel`` keeps the source dataset's problems of at most ``--max-objects`` blocks,
split as they were, twice: ``builtin/`` with the plans as the pipeline's planner
wrote them, and ``policy/`` with the plan that, from every state on its path, takes
the first action by name among those that start a shortest plan (distances from a
breadth-first search of the whole reachable state space, so only small problems).
``evaluate`` plans the test split in state mode (greedy, lite runtime, 60 steps) with
each model and the no-model baseline (``random``), and prints solved counts and plan lengths
against the shortest (``--test SPLIT``: another dataset's split, e.g. gripper's, whose own plans then stand for
"the shortest").

At commit a30bbaa (2026-12-24) and before, the script also had experimental step prompts (``train --prompt
objects|arity|can``; ``--prompt helpful`` became the product's ``helpful`` format), which it swapped
into :mod:`gideon_cd.lm.prompts` at run time; they are retired, with their results in
``bench/results/blocksworld_teacher/notes.md`` and ``bench/results/constrained_loss/notes.md``.
``train --prompt facts -- ARGS`` there is ``gideon-cd train ARGS``.
"""

from __future__ import annotations

import argparse
import json
from collections import deque
from pathlib import Path

from gideon_cd.data.dataset import SPLITS, read_split, write_dataset_info, write_json_list
from gideon_cd.data.generator import problem_key
from gideon_cd.lm.training import record_task
from gideon_cd.pddl.logic import GroundAction
from gideon_cd.pddl.plan_text import format_plan
from gideon_cd.pddl.simulator import Simulator
from gideon_cd.pddl.state import State
from gideon_cd.pddl.task import Task

MAX_STEPS = 60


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


def evaluate(out: Path, models: list[str], result: str = "evaluation.json", test: Path | None = None) -> None:
    from gideon_cd.lm.batch import plan_many
    from gideon_cd.lm.lite import load_lite_model
    from gideon_cd.planners.random_policy import RandomPolicy

    records = read_split(test or out / "policy" / "dataset" / "test.json")
    tasks = [record_task(r) for r in records]
    shortest = [r["output"].count("\n") for r in records]
    rows = {}
    for name in models:
        results = plan_many(tasks, load_lite_model(out / name), "state", batch_size=64, max_steps=MAX_STEPS)
        rows[name] = [len(r.actions) if r.solved else None for r in results]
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
    check = sub.add_parser("evaluate")
    check.add_argument("--out", type=Path, required=True)
    check.add_argument("--models", default="builtin_model,policy_model", help="model folders under --out")
    check.add_argument("--result", default="evaluation.json", help="the summary's file name under --out")
    check.add_argument("--test", type=Path, help="the split to plan (default: OUT/policy/dataset/test.json)")
    args = parser.parse_args()
    if args.command == "relabel":
        relabel(args.source, args.out, args.max_objects, args.teachers.split(","), args.exclude)
    else:
        evaluate(args.out, args.models.split(","), args.result, args.test)


if __name__ == "__main__":
    main()
