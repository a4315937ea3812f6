"""Does a gripper teacher's choice of when to move follow from the state alone?

    python3 bench/gripper_labels.py runs/single/gripper/dataset/train.json

Walks every record's plan in the simulator and counts, for each step: picks of a ball
the goal no longer needs moved, and moves made while a ball the goal needs moved lies in
the robot's room with a gripper free (the rule "pick such a ball, else move" would pick
there), and moves made while only placed balls could be picked (where a model that picks
"whatever can be picked" goes wrong).
"""

from __future__ import annotations

import argparse
import json
from collections import Counter
from pathlib import Path

from gideon_cd.data.dataset import read_split
from gideon_cd.lm.training import record_task
from gideon_cd.pddl.plan_text import parse_plan
from gideon_cd.pddl.simulator import Simulator

CHOICES = (
    "pick of a placed ball",
    "move, a needed ball here, a gripper free",
    "move, only placed balls here, a gripper free",
)


def count_choices(records: list[dict]) -> Counter:
    """The counts the module docstring names, over all steps of all records' plans."""
    counts: Counter = Counter(dict.fromkeys(CHOICES, 0))
    for record in records:
        task = record_task(record)
        sim = Simulator(task)
        state = sim.initial_state
        for action in parse_plan(record["output"]).actions:
            unmet = sim.unmet_goals(state)
            needed = {goal.split()[1] for goal in unmet}  # (at BALL ROOM)
            robot = next(f[1] for f in state if f[0] == "at-robby")
            here = {f[1] for f in state if f[0] == "at" and f[2] == robot}
            free = any(f[0] == "free" for f in state)
            counts[action.name] += 1
            if action.name == "pick" and action.args[0] not in needed:
                counts[CHOICES[0]] += 1
            if action.name == "move" and free:
                counts[CHOICES[1]] += bool(here & needed)
                counts[CHOICES[2]] += bool(here) and not here & needed
            state = sim.apply(state, action)
    return counts


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("split", type=Path, help="a gripper dataset split (train.json)")
    counts = count_choices(read_split(parser.parse_args().split))
    print(json.dumps(dict(counts), indent=2))


if __name__ == "__main__":
    main()
