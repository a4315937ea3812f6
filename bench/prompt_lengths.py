"""Step-prompt lengths with and without the static line, at the largest training size and at 3x.

Usage (what produced bench/results/prompt_lengths.json)::

    python3 bench/prompt_lengths.py --out bench/results/prompt_lengths.json

For each domain the constant facts are those of ``--train`` problems drawn from its bundled
config (as ``gideon-cd train`` records them, after canonicalisation); the measured problems
are ``--problems`` drawn (another seed) with every ranged pool fixed at its largest count,
then at 3x it. Tokens are counted as a from-scratch tokenizer splits canonical prompts
(every name one token, each parenthesis one), not with a trained tokenizer. ``helpful``: the
same prompt in the ``helpful`` format (one more line, the state's helpful actions).
"""

from __future__ import annotations

import argparse
import re
import statistics
from pathlib import Path

from common import drawn_problems

from gideon_cd.data.storage import atomic_write_json
from gideon_cd.lm.prompts import build_prompt, shared_static_facts, static_facts
from gideon_cd.pddl.matching import canonical_task, match_domain
from gideon_cd.pddl.task import Task, parse_task
from gideon_cd.resources import domain_path

DOMAINS = ("logistics", "miconic", "spanner", "blocksworld", "gripper", "ferry", "joint_bar")


def canonical_problems(name: str, factor: int | None, n: int, seed: int) -> list[Task]:
    """``n`` problems drawn from ``name``'s config (:func:`common.drawn_problems`), in canonical names."""
    text = domain_path(name).read_text()
    tasks = (parse_task(text, g.text) for g in drawn_problems(name, factor, n, seed))
    return [canonical_task(task, match_domain(task))[0] for task in tasks]


def tokens(text: str) -> int:
    return len(re.findall(r"[()]|[^\s()]+", text))


def measure(name: str, train: int, problems: int) -> dict:
    shared = shared_static_facts(canonical_problems(name, None, train, seed=1))
    row: dict = {"domain": name, "constant_facts": len(shared)}
    for factor in (1, 3):
        tasks = canonical_problems(name, factor, problems, seed=7)
        with_static = [build_prompt(t, "step", constant_facts=shared) for t in tasks]
        without = [build_prompt(t, "step") for t in tasks]
        helpful = [build_prompt(t, "helpful", constant_facts=shared) for t in tasks]
        row[f"x{factor}"] = {
            "objects": statistics.mean(len(t.objects) for t in tasks),
            "static_facts": statistics.mean(sum(a[0] in t.static_predicates for a in t.init) for t in tasks),
            "static_facts_reduced": statistics.mean(len(static_facts(t)) for t in tasks),
            "chars": statistics.mean(map(len, with_static)),
            "tokens": statistics.mean(map(tokens, with_static)),
            "chars_without_static": statistics.mean(map(len, without)),
            "tokens_without_static": statistics.mean(map(tokens, without)),
            "tokens_helpful": statistics.mean(map(tokens, helpful)),
        }
    return row


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--domains", nargs="*", default=list(DOMAINS))
    parser.add_argument("--train", type=int, default=200, help="problems the constant facts are computed from")
    parser.add_argument("--problems", type=int, default=5, help="problems measured per size")
    parser.add_argument("--out", type=Path)
    args = parser.parse_args()
    rows = [measure(name, args.train, args.problems) for name in args.domains]
    print(
        "domain       size  objects  static facts (reduced)  step prompt chars / tokens  (without static line)"
        "  helpful tokens"
    )
    for row in rows:
        for factor in ("x1", "x3"):
            r = row[factor]
            print(
                f"{row['domain']:<12} {factor:<5} {r['objects']:>7.0f}  {r['static_facts']:>6.0f} "
                f"({r['static_facts_reduced']:>4.0f})            {r['chars']:>6.0f} / {r['tokens']:>4.0f}            "
                f"({r['chars_without_static']:.0f} / {r['tokens_without_static']:.0f})  {r['tokens_helpful']:>6.0f}"
            )
    if args.out:
        atomic_write_json(args.out, {"command": "python3 bench/prompt_lengths.py", "rows": rows})


if __name__ == "__main__":
    main()
