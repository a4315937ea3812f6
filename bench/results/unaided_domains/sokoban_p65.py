"""Where sokoban p65's walk runs into its dead end: the default plan stopped where its walk hands over to the
search, then the builtin search from the state after k of the walk's actions, 15 s each.

    python3 bench/results/unaided_domains/sokoban_p65.py [IPC23_FOLDER]
"""

import sys
import time

import gideon_cd
import gideon_cd.lm.fallback as fallback
from gideon_cd.pddl.simulator import Simulator
from gideon_cd.planners.base import PlanFailure
from gideon_cd.planners.builtin import search_from

CUTS = (0, 3, 5, 7, 10, 15, 20, 32)


class HandedOver(Exception):
    """Raised where the walk would go to the search, carrying the walk's result."""

    def __init__(self, sim, walk):
        super().__init__()
        self.sim, self.walk = sim, walk


def stop_at_handover(sim, walk, initial, start, *, restart):
    raise HandedOver(sim, walk)


def main() -> None:
    base = sys.argv[1] if len(sys.argv) > 1 else "../shared/ipc23"
    fallback.planned_on = stop_at_handover  # this script only: where the default hands its walk over
    try:
        gideon_cd.plan(f"{base}/sokoban/domain.pddl", f"{base}/sokoban/training/p65.pddl", time_limit=60)
        print("the walk did not hand over")
        return
    except HandedOver as handed:
        walk, sim = handed.walk, Simulator(handed.sim.task)
    print("walk:", walk.status, len(walk.actions), "actions")
    states = [sim.initial_state]
    for action in walk.actions:
        states.append(sim.apply(states[-1], action))
    for k in CUTS:
        began = time.monotonic()
        try:
            found = f"a plan of {len(search_from(sim, states[k], deadline=began + 15))}"
        except PlanFailure as failure:
            found = failure.status
        print(f"after {k} actions: {found}, {time.monotonic() - began:.1f} s", flush=True)


if __name__ == "__main__":
    main()
