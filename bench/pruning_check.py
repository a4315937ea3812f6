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
    from gideon_cd.lm.training import canonical_record, load_dataset_dir, own_domains

    config_path = args.model / "config.json"
    config = json.loads(config_path.read_text())
    splits = load_dataset_dir(args.data)
    records = [*splits.get("val", []), *splits["train"]]
    if config.get("gideon_canonical_names"):
        own = own_domains(splits["train"])
        records = [canonical_record(r, own) for r in records]
    started = time.perf_counter()
    if args.check == "length":
        key, check = "gideon_length_check", _length_check(records)
    else:
        key, check = "gideon_pruning_check", _pruning_check(records, config)
    if check is None:
        print(f"{config_path}: the prompt format has no helpful line; nothing to check", file=sys.stderr)
        return 2
    print(f"\n{time.perf_counter() - started:.0f} s", file=sys.stderr)
    if args.write:
        config[key] = check
        atomic_write_text(config_path, json.dumps(config, indent=2, sort_keys=True) + "\n")
    return 0


def _pruning_check(records: list[dict], config: dict) -> dict | None:
    """Print :func:`gideon_cd.lm.training.pruning_check` of ``records`` in the model's prompt format; ``None`` for a
    format without a helpful line."""
    from gideon_cd.lm.recognition import check_allows_pruning
    from gideon_cd.lm.training import pruning_check

    check = pruning_check(records, config.get("gideon_prompt_format", "gideon"))
    if check is not None:
        print("| domain | problems | random walk solves, pruned | not pruned | state mode prunes |")
        print("| --- | ---: | ---: | ---: | --- |")
        for domain, c in check.items():
            prunes = "yes" if check_allows_pruning(c) else "no"
            print(f"| {domain} | {c['problems']} | {c['pruned']} | {c['unpruned']} | {prunes} |")
    return check


def _length_check(records: list[dict]) -> dict:
    """Print :func:`gideon_cd.lm.training.length_check` of ``records``, with the detour factor each ratio gives."""
    from gideon_cd.lm.fallback import detour_factor
    from gideon_cd.lm.training import length_check

    check = length_check(records)
    print("| domain | problems | plan length / h_FF, 90th percentile | hands over past x first h_FF |")
    print("| --- | ---: | ---: | ---: |")
    for domain, c in check.items():
        print(f"| {domain} | {c['problems']} | {c['ratio']:.2f} | {detour_factor(c):.2f} |")
    return check


if __name__ == "__main__":
    sys.exit(main())
