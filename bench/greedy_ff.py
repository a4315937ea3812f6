"""What the delete-relaxation heuristic does alone, followed greedily: a no-model policy per bundled domain.

Usage (what produced bench/results/greedy_ff/)::

    python3 bench/greedy_ff.py --problems 10 --factors 1,3

Why: before giving a small model heuristic hints in its prompt (say, h_FF's helpful
actions), see how far the hints go without any model. Each policy walks from the
initial state as state mode does: one applicable action a step, never back into a
state the plan already visited (state mode's loop avoidance), until the goal, a dead
end (every successor visited) or ``--max-steps``. ``helpful``: the first of h_FF's
helpful actions that is still allowed (else the first allowed action); ``successor``:
the allowed action whose successor has the lowest h_FF (ties: the first by name);
``random-helpful``: one of the allowed helpful actions at random (else one allowed
action), what a model gets that learned only to keep to a ``helpful:`` line of its
prompt; ``random``: one allowed action at random, state mode without a model; ``helpful-h``: the
first allowed action of the ``ranked`` prompt's line (helpful actions by their change in
h_FF, lowest first; :func:`gideon_cd.lm.prompts.helpful_actions`), else the first allowed.
``--policies`` picks some (``successor`` takes minutes a problem on 3x logistics).
Problems come from each domain's ``dpgc/`` config at ``--seed`` (never a training
seed here), its counts scaled by each of ``--factors``
(:func:`gideon_cd.data.dpgc.scaled_sizes`). Prints a table; writes ``results.json``
and ``table.md`` to ``--out``.
"""

from __future__ import annotations

import argparse
import json
import random
import time
from pathlib import Path

from common import RESULTS, command_line, drawn_problems, markdown_table, write_results

from gideon_cd.lm.prompts import helpful_actions
from gideon_cd.pddl.simulator import Simulator
from gideon_cd.pddl.task import Task, parse_task
from gideon_cd.planners.relaxed import RelaxedTask
from gideon_cd.resources import bundled_domains, domain_path

POLICIES = ("helpful", "successor", "random-helpful", "random", "helpful-h")


def walk(task: Task, policy: str, max_steps: int, seed: int = 0) -> tuple[str, int]:
    """How the policy's walk ends (``solved``, ``dead-end``, ``step-limit``) and its steps (``seed``: random's)."""
    rng = random.Random(seed)
    sim = Simulator(task)
    relaxed = RelaxedTask(sim)
    state, seen = sim.initial_state, {sim.initial_state}
    for steps in range(max_steps + 1):
        if sim.goal_reached(state):
            return "solved", steps
        if steps == max_steps:
            break
        allowed = [a for a in sorted(sim.applicable(state), key=str) if sim.apply(state, a) not in seen]
        if not allowed:
            return "dead-end", steps
        if policy == "helpful":
            helpful = relaxed.evaluate(state)[1]
            action = next((a for a in helpful if a in allowed), allowed[0])
        elif policy == "random-helpful":
            helpful = [a for a in sorted(relaxed.evaluate(state)[1], key=str) if a in allowed]
            action = rng.choice(helpful or allowed)
        elif policy == "random":
            action = rng.choice(allowed)
        elif policy == "helpful-h":
            by_text = {str(a): a for a in allowed}
            line = [entry.rsplit(" ", 1)[0] for entry in helpful_actions(sim, state, deltas=True)]
            action = next((by_text[text] for text in line if text in by_text), allowed[0])
        else:
            action = min(allowed, key=lambda a: relaxed.evaluate(sim.apply(state, a))[0])
        state = sim.apply(state, action)
        seen.add(state)
    return "step-limit", max_steps


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--problems", type=int, default=10, help="problems per domain and size")
    parser.add_argument("--factors", default="1,3", help="size factors (1: the config's own sizes)")
    parser.add_argument("--seed", type=int, default=97531)
    parser.add_argument("--max-steps", type=int, default=200)
    parser.add_argument("--policies", default=",".join(POLICIES), help="comma-separated, of " + ", ".join(POLICIES))
    parser.add_argument("--out", type=Path, default=RESULTS / "greedy_ff")
    args = parser.parse_args()
    rows = []
    for name in bundled_domains():
        text = domain_path(name).read_text()
        for factor in (float(f) for f in args.factors.split(",")):
            drawn = drawn_problems(name, factor, args.problems, args.seed)
            tasks = [parse_task(text, g.text) for g in drawn]
            for policy in args.policies.split(","):
                start = time.perf_counter()
                ends = [walk(task, policy, args.max_steps, seed)[0] for seed, task in enumerate(tasks)]
                row = {
                    "domain": name,
                    "size": f"{factor:g}x",
                    "policy": policy,
                    "solved": ends.count("solved"),
                    "dead_ends": ends.count("dead-end"),
                    "step_limits": ends.count("step-limit"),
                    "problems": len(tasks),
                    "seconds": round(time.perf_counter() - start, 2),
                }
                rows.append(row)
                print(json.dumps(row), flush=True)
    head = ["domain", "size", "policy", "solved", "dead ends", "step limit", "s"]
    keys = ("domain", "size", "policy", "solved", "dead_ends", "step_limits", "seconds")
    cells = [[f"{r[k]}/{r['problems']}" if k == "solved" else r[k] for k in keys] for r in rows]
    table = markdown_table(head, cells)
    summary = {"command": command_line(), "seed": args.seed, "max_steps": args.max_steps, "rows": rows}
    write_results(args.out, {"results.json": summary, "table.md": table})
    print(table)


if __name__ == "__main__":
    main()
