"""Problems of our own making for the six IPC 2023 learning-track domains that have no DPGC config here, at multiples
of the largest training problem's size, for issue #38's medium sizes (the track's own test problems are held out).

    python3 bench/ipc_problems.py --out runs/ipc_medium --sizes 1 2 5 --problems 2 [--seed 0]

writes ``OUT/<domain>/<size>x_<n>.pddl`` for childsnack, satellite, transport, floortile, rovers and sokoban.
Each generator is written here from the domain's own predicates, and draws the kind of problem its training
problems show. Their ``1x`` is the largest training problem's parameters, read from those files: 10 children,
10 satellites, 17 locations, a 5x6 floor, 4 rovers at 10 waypoints, 4 boxes in a 13x13 grid. The four bundled
ones (blocksworld, ferry, miconic, spanner) grow with their DPGC configs in ``bench/scale.py``. The problems are
the IPC domain files' as they are (``../shared/ipc23/<domain>/domain.pddl``); run them with
``bench/learn_heldout.py``.
"""

from __future__ import annotations

import argparse
import math
import random
import sys
from collections.abc import Callable
from pathlib import Path

ONE_X = {  # the largest training problem's parameters, per domain (its header's comment and objects)
    "childsnack": {"children": 10, "trays": 3, "tables": 3},
    "satellite": {"satellites": 10, "instruments": 20, "modes": 3, "directions": 10},
    "transport": {"locations": 17, "vehicles": 7, "packages": 17},
    "floortile": {"rows": 5, "columns": 6, "robots": 3},
    "rovers": {"rovers": 4, "waypoints": 10, "cameras": 4, "objectives": 10},
    "sokoban": {"grid": 13, "boxes": 4},
}
STEPS = {"up": (-1, 0), "down": (1, 0), "left": (0, -1), "right": (0, 1)}  # sokoban's directions, as (row, column)


def _problem(domain: str, name: str, objects: dict[str, list[str]], init: list[str], goal: list[str]) -> str:
    """A PDDL problem text: ``objects`` by type, ``init`` and ``goal`` atoms as text."""
    typed = "\n".join(f"    {' '.join(names)} - {kind}" for kind, names in objects.items() if names)
    atoms = "\n".join(f"    {atom}" for atom in init)
    goals = "\n".join(f"    {atom}" for atom in goal)
    return (
        f"(define (problem {name}) (:domain {domain})\n  (:objects\n{typed})\n  (:init\n{atoms})\n"
        f"  (:goal (and\n{goals})))\n"
    )


def _names(prefix: str, n: int) -> list[str]:
    return [f"{prefix}{i}" for i in range(1, n + 1)]


def childsnack(factor: float, rng: random.Random, name: str) -> str:
    """Children waiting at tables, about 60 % allergic to gluten; a gluten-free bread and content portion for each
    allergic child, one bread and content portion a child, 1.5 sandwiches a child; trays in the kitchen."""
    base = ONE_X["childsnack"]
    n = max(2, round(base["children"] * factor))
    children, trays = _names("child", n), _names("tray", max(2, round(base["trays"] * factor**0.5)))
    tables = _names("table", base["tables"])
    bread, content, sandwiches = _names("bread", n), _names("content", n), _names("sandw", math.ceil(1.5 * n))
    allergic = set(rng.sample(children, round(0.6 * n)))
    init = [f"(at {t} kitchen)" for t in trays]
    init += [f"(at_kitchen_bread {b})" for b in bread] + [f"(at_kitchen_content {c})" for c in content]
    init += [f"(no_gluten_bread {b})" for b in rng.sample(bread, len(allergic))]
    init += [f"(no_gluten_content {c})" for c in rng.sample(content, len(allergic))]
    init += [f"({'allergic_gluten' if c in allergic else 'not_allergic_gluten'} {c})" for c in children]
    init += [f"(waiting {c} {rng.choice(tables)})" for c in children] + [f"(notexist {s})" for s in sandwiches]
    objects = {"child": children, "tray": trays, "sandwich": sandwiches, "bread-portion": bread}
    objects |= {"content-portion": content, "place": tables}
    return _problem("childsnack", name, objects, init, [f"(served {c})" for c in children])


def satellite(factor: float, rng: random.Random, name: str) -> str:
    """Satellites pointing at random directions with power, two instruments a satellite on board, each supporting
    one to three of three modes and calibrated at a random direction; goals: an image of about every direction in a
    mode some instrument supports, and where about 70 % of the satellites end up pointing."""
    base = ONE_X["satellite"]
    n = max(1, round(base["satellites"] * factor))
    sats, instruments = _names("sat", n), _names("ins", 2 * n)
    modes, directions = _names("mod", base["modes"]), _names("dir", max(2, round(base["directions"] * factor)))
    init = [f"(pointing {s} {rng.choice(directions)})" for s in sats] + [f"(power_avail {s})" for s in sats]
    supported: set[str] = set()
    for i, instrument in enumerate(instruments):
        init.append(f"(on_board {instrument} {sats[i % n]})")  # two a satellite
        init.append(f"(calibration_target {instrument} {rng.choice(directions)})")
        for mode in rng.sample(modes, rng.randint(1, len(modes))):
            init.append(f"(supports {instrument} {mode})")
            supported.add(mode)
    images = {(d, rng.choice(sorted(supported))) for d in directions}
    goal = [f"(have_image {d} {m})" for d, m in sorted(images)]
    goal += [f"(pointing {s} {rng.choice(directions)})" for s in rng.sample(sats, round(0.7 * n))]
    objects = {"satellite": sats, "instrument": instruments, "mode": modes, "direction": directions}
    return _problem("satellite", name, objects, init, goal)


def transport(factor: float, rng: random.Random, name: str) -> str:
    """Locations at random points of the unit square, a two-way road to each one's four nearest and more where the
    map would fall apart; vehicles of capacity 1-3 and packages at random locations, each package bound elsewhere."""
    base = ONE_X["transport"]
    n = max(2, round(base["locations"] * factor))
    locations, packages = _names("l", n), _names("p", max(1, round(base["packages"] * factor)))
    vehicles = _names("v", max(1, round(base["vehicles"] * factor)))
    points = {loc: (rng.random(), rng.random()) for loc in locations}
    roads = _roads(locations, points, nearest=4)
    sizes = [f"c{i}" for i in range(4)]
    init = [f"(road {a} {b})" for a, b in sorted(roads)]
    init += [f"(capacity-predecessor {a} {b})" for a, b in zip(sizes, sizes[1:])]
    init += [f"(at {v} {rng.choice(locations)})" for v in vehicles]
    init += [f"(capacity {v} c{rng.randint(1, 3)})" for v in vehicles]
    starts = {p: rng.choice(locations) for p in packages}
    init += [f"(at {p} {loc})" for p, loc in starts.items()]
    goal = [f"(at {p} {rng.choice([loc for loc in locations if loc != starts[p]])})" for p in packages]
    objects = {"vehicle": vehicles, "package": packages, "location": locations, "size": sizes}
    return _problem("transport", name, objects, init, goal)


def _roads(locations: list[str], points: dict[str, tuple[float, float]], nearest: int) -> set[tuple[str, str]]:
    """Two-way roads from each location to its ``nearest`` neighbours, then between the closest pair of the first
    component and the rest until every location is reached."""

    def far(a: str, b: str) -> float:
        return math.dist(points[a], points[b])

    roads: set[tuple[str, str]] = set()
    for a in locations:
        for b in sorted((b for b in locations if b != a), key=lambda b: far(a, b))[:nearest]:
            roads |= {(a, b), (b, a)}
    while True:
        reached = _reached(locations[0], roads)
        rest = [loc for loc in locations if loc not in reached]
        if not rest:
            return roads
        a, b = min(((a, b) for a in sorted(reached) for b in rest), key=lambda pair: far(*pair))
        roads |= {(a, b), (b, a)}


def _reached(start: str, edges: set[tuple[str, str]]) -> set[str]:
    """The nodes reachable from ``start`` along the directed ``edges``."""
    reached, frontier = {start}, [start]
    while frontier:
        here = frontier.pop()
        for a, b in edges:
            if a == here and b not in reached:
                reached.add(b)
                frontier.append(b)
    return reached


def floortile(factor: float, rng: random.Random, name: str) -> str:
    """A floor of rows 0..R and C columns; the robots stand on random tiles, each with a random one of two colours;
    the goal paints rows 1..R in a chessboard of white and black (row 0 stays unpainted)."""
    base = ONE_X["floortile"]
    rows, columns = max(2, round(base["rows"] * factor**0.5)), max(2, round(base["columns"] * factor**0.5))
    robots = _names("robot", max(1, round(base["robots"] * factor**0.5)))
    tiles = [[f"tile_{r}_{c}" for c in range(1, columns + 1)] for r in range(rows + 1)]
    every = [t for row in tiles for t in row]
    placed = dict(zip(robots, rng.sample(every, len(robots))))
    colours = ["white", "black"]
    init = [f"(robot-at {r} {t})" for r, t in placed.items()]
    init += [f"(robot-has {r} {rng.choice(colours)})" for r in robots] + [f"(available-color {c})" for c in colours]
    init += [f"(clear {t})" for t in every if t not in placed.values()]
    for r in range(rows + 1):
        for c in range(columns):
            if r < rows:
                init += [f"(up {tiles[r + 1][c]} {tiles[r][c]})", f"(down {tiles[r][c]} {tiles[r + 1][c]})"]
            if c + 1 < columns:
                init += [f"(right {tiles[r][c + 1]} {tiles[r][c]})", f"(left {tiles[r][c]} {tiles[r][c + 1]})"]
    goal = [f"(painted {tiles[r][c]} {colours[(r + c) % 2]})" for r in range(1, rows + 1) for c in range(columns)]
    return _problem("floortile", name, {"robot": robots, "tile": every, "color": colours}, init, goal)


def rovers(factor: float, rng: random.Random, name: str) -> str:
    """Waypoints seen from one another at random (each pair with even odds, joined into one map), each rover able to
    drive a connected half or more of those sightlines; a lander at a waypoint; soil at about half the waypoints and
    rock at a third; each rover equipped for each of soil, rock and imaging with even odds (each by one at least);
    cameras on imaging rovers, each supporting some of three modes and calibrated on a random objective; objectives
    seen from about 40 % of the waypoints. Goals: half the soil and rock samples and an image of half the objectives
    in a mode some camera has, communicated."""
    base = ONE_X["rovers"]
    rovers_ = _names("rover", max(1, round(base["rovers"] * factor)))
    waypoints = _names("waypoint", max(2, round(base["waypoints"] * factor)))
    objectives = _names("objective", max(1, round(base["objectives"] * factor)))
    cameras, modes = _names("camera", max(1, round(base["cameras"] * factor))), ["colour", "high_res", "low_res"]
    seen = _connected_pairs(
        waypoints, {(a, b) for a in waypoints for b in waypoints if a < b and rng.random() < 0.5}, rng
    )
    skills = {skill: {r for r in rovers_ if rng.random() < 0.5} for skill in ("soil", "rock", "imaging")}
    for who in skills.values():
        if not who:
            who.add(rng.choice(rovers_))
    init = [f"(at_lander general {rng.choice(waypoints)})"]
    for rover in rovers_:
        drives = _connected_pairs(waypoints, {pair for pair in sorted(seen) if rng.random() < 0.5}, rng, within=seen)
        init += [f"(at {rover} {rng.choice(waypoints)})", f"(empty {rover}store)", f"(store_of {rover}store {rover})"]
        init += [f"(can_traverse {rover} {a} {b})" for a, b in sorted(drives)]
        init += [f"(can_traverse {rover} {b} {a})" for a, b in sorted(drives)]
    for skill, who in skills.items():
        kind = {"soil": "soil_analysis", "rock": "rock_analysis", "imaging": "imaging"}[skill]
        init += [f"(equipped_for_{kind} {r})" for r in sorted(who)]
    soil = [w for w in waypoints if rng.random() < 0.5]
    rock = [w for w in waypoints if rng.random() < 0.33]
    init += [f"(at_soil_sample {w})" for w in soil] + [f"(at_rock_sample {w})" for w in rock]
    init += [f"(visible {a} {b})" for a, b in sorted(seen)] + [f"(visible {b} {a})" for a, b in sorted(seen)]
    imaging, supported = sorted(skills["imaging"]), set()
    for camera in cameras:
        init += [
            f"(on_board {camera} {rng.choice(imaging)})",
            f"(calibration_target {camera} {rng.choice(objectives)})",
        ]
        for mode in rng.sample(modes, rng.randint(1, len(modes))):
            init.append(f"(supports {camera} {mode})")
            supported.add(mode)
    for objective in objectives:
        init += [f"(visible_from {objective} {w})" for w in rng.sample(waypoints, max(1, round(0.4 * len(waypoints))))]
    goal = [f"(communicated_soil_data {w})" for w in rng.sample(soil, len(soil) // 2)]
    goal += [f"(communicated_rock_data {w})" for w in rng.sample(rock, len(rock) // 2)]
    goal += [
        f"(communicated_image_data {o} {rng.choice(sorted(supported))})"
        for o in rng.sample(objectives, len(objectives) // 2)
    ]
    objects = {"lander": ["general"], "mode": modes, "rover": rovers_, "store": [f"{r}store" for r in rovers_]}
    objects |= {"waypoint": waypoints, "camera": cameras, "objective": objectives}
    return _problem("rover", name, objects, init, goal)


def sokoban(factor: float, rng: random.Random, name: str) -> str:
    """A room carved by a random walk in a square grid (about 45 % of its inside), the boxes on random goal cells,
    then scattered by random pulls (a push backwards) and robot moves: the problem is solvable by construction, the
    pulls reversed being pushes."""
    base = ONE_X["sokoban"]
    side, boxes = max(5, round(base["grid"] * factor**0.5)), _names("box", max(1, round(base["boxes"] * factor)))
    floor = {(side // 2, side // 2)}
    here = next(iter(floor))
    while len(floor) < 0.45 * (side - 2) ** 2:
        dr, dc = rng.choice(list(STEPS.values()))
        here = (min(side - 2, max(1, here[0] + dr)), min(side - 2, max(1, here[1] + dc)))
        floor.add(here)
    cells = sorted(floor)
    goals = dict(zip(boxes, rng.sample(cells, len(boxes))))
    at, robot = dict(goals), rng.choice([c for c in cells if c not in goals.values()])
    for _ in range(150 * len(boxes)):
        dr, dc = rng.choice(list(STEPS.values()))
        ahead, behind = (robot[0] + dr, robot[1] + dc), (robot[0] - dr, robot[1] - dc)
        taken = set(at.values())
        if ahead not in floor or ahead in taken:
            continue
        pulled = next((b for b, cell in at.items() if cell == behind), None)
        if pulled is not None and rng.random() < 0.8:
            at[pulled] = robot  # the box behind follows the robot: a push from ahead, reversed
        robot = ahead
    loc = {c: f"loc_{c[0]}_{c[1]}" for c in cells}
    init = [f"(at-robot {loc[robot]})"] + [f"(at {b} {loc[c]})" for b, c in at.items()]
    init += [f"(clear {loc[c]})" for c in cells if c not in at.values()]  # no box there (the robot's cell too)
    for c in cells:
        for direction, (dr, dc) in STEPS.items():
            if (c[0] + dr, c[1] + dc) in floor:
                init.append(f"(adjacent {loc[c]} {loc[(c[0] + dr, c[1] + dc)]} {direction})")
    goal = [f"(at {b} {loc[c]})" for b, c in goals.items()]
    return _problem("sokoban", name, {"location": [loc[c] for c in cells], "box": boxes}, init, goal)


def _connected_pairs(
    nodes: list[str], pairs: set[tuple[str, str]], rng: random.Random, within: set[tuple[str, str]] | None = None
) -> set[tuple[str, str]]:
    """``pairs`` (undirected, ``a < b``) with pairs added, drawn from ``within`` (default: any), until they join
    every node: each node outside the part reached so far is linked to a random node inside it."""
    pairs = set(pairs)
    while True:
        reached = _reached(nodes[0], pairs | {(b, a) for a, b in pairs})
        rest = [n for n in nodes if n not in reached]
        if not rest:
            return pairs
        links = [
            (min(a, b), max(a, b))
            for a in rest
            for b in sorted(reached)
            if within is None or (min(a, b), max(a, b)) in within
        ]
        pairs.add(rng.choice(links))


GENERATORS: dict[str, Callable[[float, random.Random, str], str]] = {
    "childsnack": childsnack,
    "satellite": satellite,
    "transport": transport,
    "floortile": floortile,
    "rovers": rovers,
    "sokoban": sokoban,
}


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("--out", type=Path, required=True, help="folder for <domain>/<size>x_<n>.pddl")
    p.add_argument("--domains", nargs="+", choices=sorted(GENERATORS), default=sorted(GENERATORS))
    p.add_argument("--sizes", nargs="+", type=float, default=[1.0, 2.0, 5.0], help="multiples of the 1x parameters")
    p.add_argument("--problems", type=int, default=2, help="problems a domain and size")
    p.add_argument("--seed", type=int, default=0, help="base seed; each problem draws at its own offset")
    args = p.parse_args(argv)
    if args.problems < 1 or min(args.sizes) <= 0:
        p.error("--problems must be at least 1 and --sizes above 0")
    for domain in args.domains:
        folder = args.out / domain
        folder.mkdir(parents=True, exist_ok=True)
        for size in args.sizes:
            for i in range(1, args.problems + 1):
                label = f"{size:g}x_{i}"
                rng = random.Random(f"{args.seed}-{domain}-{label}")
                name = f"{domain}-{label}".replace(".", "p")  # a PDDL name has no dot (1.5x: 1p5x)
                (folder / f"{label}.pddl").write_text(GENERATORS[domain](size, rng, name))
        print(f"{folder}: {len(args.sizes) * args.problems} problems")
    return 0


if __name__ == "__main__":
    sys.exit(main())
