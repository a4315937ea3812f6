"""Merge pipeline datasets into one, with a cap per domain and split, for a model of several domains.

    python3 bench/merge_datasets.py --out runs/default_model/dataset \
        runs/default_model/rest/dataset runs/default_model/gripper/dataset:gripper=800 \
        runs/default_model/blocksworld/dataset

A source is a dataset folder (``train.json``, ``val.json``, ``test.json``), optionally with
``:domain=N,...``: at most N training records of that domain (the first N, in file order), and
the same fraction of its val and test records. Records of the merged splits alternate between
domains (round robin in source order), so the first few val records, which training plans at
each evaluation, span every domain. A problem key seen in two splits is an error: merging keeps
the splits leak-free. Writes the three splits and ``dataset_info.json``.
"""

from __future__ import annotations

import argparse
import itertools
from collections import defaultdict
from pathlib import Path

from gideon_cd.data.dataset import SPLITS, read_split, write_dataset_info, write_json_list


def parse_source(text: str) -> tuple[Path, dict[str, int]]:
    folder, _, caps = text.partition(":")
    limits = {}
    for part in filter(None, caps.split(",")):
        name, _, count = part.partition("=")
        limits[name] = int(count)
    return Path(folder), limits


def merged_splits(sources: list[tuple[Path, dict[str, int]]]) -> dict[str, list[dict]]:
    by_domain: dict[str, dict[str, list[dict]]] = {split: defaultdict(list) for split in SPLITS}
    for folder, limits in sources:
        splits = {split: read_split(folder / f"{split}.json") for split in SPLITS}
        train_counts = defaultdict(int)
        for record in splits["train"]:
            train_counts[record["domain"]] += 1
        for split, records in splits.items():
            for domain in dict.fromkeys(r["domain"] for r in records):
                mine = [r for r in records if r["domain"] == domain]
                cap = limits.get(domain)
                if cap is not None:
                    mine = mine[: round(len(mine) * min(1.0, cap / train_counts[domain]))]
                by_domain[split][domain].extend(mine)
    merged = {}
    for split, domains in by_domain.items():
        rows = itertools.zip_longest(*domains.values())
        merged[split] = [r for row in rows for r in row if r is not None]
    seen: dict[str, str] = {}
    for split, records in merged.items():
        for record in records:
            if seen.setdefault(record["id"], split) != split:
                raise SystemExit(f"problem {record['id']} is in both {seen[record['id']]} and {split}")
    return merged


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("sources", nargs="+", help="FOLDER or FOLDER:domain=N,...")
    parser.add_argument("--out", type=Path, required=True)
    args = parser.parse_args()
    merged = merged_splits([parse_source(s) for s in args.sources])
    args.out.mkdir(parents=True, exist_ok=True)
    for split, records in merged.items():
        count = write_json_list(args.out / f"{split}.json", records)
        domains = defaultdict(int)
        for record in records:
            domains[record["domain"]] += 1
        print(f"{split}: {count} records ({', '.join(f'{d} {n}' for d, n in domains.items())})")
    write_dataset_info(args.out)


if __name__ == "__main__":
    main()
