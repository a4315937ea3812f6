"""Where may state mode prune a model to its prompt's helpful line? Random walks with and without it, per domain.

Usage (what gave the bundled model its ``gideon_pruning_check``; ``--check length`` its ``gideon_length_check``,
on ``runs/ipcmix/dataset``)::

    python3 bench/pruning_check.py --data runs/default_model/dataset --model gideon_cd/lm/default_model --write

Reads the validation split (then the training split, for a domain the first lacks) as ``gideon-cd
train`` reads it for that model (canonical names if the model was trained on them) and runs
:func:`gideon_cd.lm.training.pruning_check` in the model's prompt format: per domain, of the first
40 problems, how many a random walk with loop avoidance solves within 300 steps, pruned to the
helpful line and not. State mode prunes a domain only where the pruned walk solved at least as
many. ``gideon-cd train`` records the same check in every model it trains; ``--write`` adds it
to the config of a model trained before it did (the config is replaced whole, atomically).

``--check length`` runs the other check ``gideon-cd train`` records instead,
:func:`gideon_cd.lm.training.length_check`: per domain, a training plan's length over h_FF of its problem's
initial state (the 90th percentile), from which state mode decides when a walk's detours hand it to the search.
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("--data", type=Path, required=True, help="the model's dataset folder (its val and train splits)")
    p.add_argument("--model", type=Path, required=True, help="the model folder (its config.json)")
    p.add_argument("--write", action="store_true", help="record the check in the model's config.json")
    p.add_argument("--check", choices=("pruning", "length"), default="pruning", help="which check (default pruning)")
    args = p.parse_args(argv)
    from gideon_cd.data.storage import atomic_write_text
    from gideon_cd.lm.recognition import check_allows_pruning
    from gideon_cd.lm.training import canonical_record, load_dataset_dir, own_domains, pruning_check

    config_path = args.model / "config.json"
    config = json.loads(config_path.read_text())
    splits = load_dataset_dir(args.data)
    records = [*splits.get("val", []), *splits["train"]]
    if config.get("gideon_canonical_names"):
        own = own_domains(splits["train"])
        records = [canonical_record(r, own) for r in records]
    started = time.perf_counter()
    if args.check == "length":
        return _length_check(records, config, config_path, args.write, started)
    check = pruning_check(records, config.get("gideon_prompt_format", "gideon"))
    if check is None:
        print(f"{config_path}: the prompt format has no helpful line; nothing to check", file=sys.stderr)
        return 2
    print("| domain | problems | random walk solves, pruned | not pruned | state mode prunes |")
    print("| --- | ---: | ---: | ---: | --- |")
    for domain, c in check.items():
        prunes = "yes" if check_allows_pruning(c) else "no"
        print(f"| {domain} | {c['problems']} | {c['pruned']} | {c['unpruned']} | {prunes} |")
    print(f"\n{time.perf_counter() - started:.0f} s", file=sys.stderr)
    if args.write:
        config["gideon_pruning_check"] = check
        atomic_write_text(config_path, json.dumps(config, indent=2, sort_keys=True) + "\n")
    return 0


def _length_check(records: list[dict], config: dict, config_path: Path, write: bool, started: float) -> int:
    """Print (and with ``write`` record) :func:`gideon_cd.lm.training.length_check` of ``records``."""
    from gideon_cd.data.storage import atomic_write_text
    from gideon_cd.lm.fallback import detour_factor
    from gideon_cd.lm.training import length_check

    check = length_check(records)
    print("| domain | problems | plan length / h_FF, 90th percentile | hands over past x first h_FF |")
    print("| --- | ---: | ---: | ---: |")
    for domain, c in check.items():
        print(f"| {domain} | {c['problems']} | {c['ratio']:.2f} | {detour_factor(c):.2f} |")
    print(f"\n{time.perf_counter() - started:.0f} s", file=sys.stderr)
    if write:
        config["gideon_length_check"] = check
        atomic_write_text(config_path, json.dumps(config, indent=2, sort_keys=True) + "\n")
    return 0


if __name__ == "__main__":
    sys.exit(main())
