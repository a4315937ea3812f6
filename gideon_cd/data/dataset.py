"""The dataset format: exact split sizes, Alpaca records, streamed JSON lists, LLaMA-Factory metadata.

Split sizes (the rounding rule). ``split_sizes(n, fractions)`` uses the
largest-remainder method: every split gets ``floor(n * f)``, and the items left
over go one each to the splits with the largest fractional parts, ties to the
earlier split. So 40 at 0.8/0.1/0.1 is 32/4/4 and 10 at 0.8/0.1/0.1 is 8/1/1,
and the sizes always sum to ``n``. With several domains, ``allocate`` first sizes
the splits of the whole total that way, then shares each held-out split (val,
test) among the domains in proportion to their quotas by the same rule (ties
rotate over the domains from one split to the next, so leftovers do not all land
on the first domain); each domain's train share is the rest of its quota. Val and
test are therefore balanced per domain and every split size is exact.

A record is ``{"instruction": domain text, "input": problem text, "output":
canonical plan, "domain": name, "id": problem key}``; the first three are what
Alpaca-style trainers (LLaMA-Factory, our own ``train``) read.
"""

from __future__ import annotations

import json
import math
from collections.abc import Iterable, Sequence
from pathlib import Path

from gideon_cd.data.storage import atomic_write_json, atomic_writer
from gideon_cd.errors import ConfigError, GideonError

SPLITS = ("train", "val", "test")
DEFAULT_SPLIT = (0.8, 0.1, 0.1)
RECORD_KEYS = ("instruction", "input", "output")
OPTIONAL_KEYS = ("domain", "id")


def read_split(path: str | Path, what: str = "dataset split") -> list[dict]:
    """Read and check one Alpaca split (a JSON list of records), for every reader of the format.

    Errors name the file and the line and column (bad JSON) or the JSON path
    (a bad record). The domain and problem must be PDDL text, never a file name
    that a loader would then open.
    """
    path = Path(path)
    name = str(path)
    if not path.is_file():
        raise GideonError(f"{what} not found" if not path.exists() else f"{what} is not a file", file=name)
    try:
        records = json.loads(path.read_text(encoding="utf-8"))
    except UnicodeDecodeError:
        raise GideonError(f"{what} is not UTF-8 text", file=name) from None
    except json.JSONDecodeError as exc:
        raise GideonError(f"not JSON: {exc.msg}", file=name, line=exc.lineno, column=exc.colno) from None
    if not isinstance(records, list):
        raise GideonError("a split is a JSON array of Alpaca records", file=name, json_path="$")
    for index, record in enumerate(records):
        _check_record(record, name, f"$[{index}]")
    return records


def _check_record(record: object, name: str, where: str) -> None:
    """One Alpaca record: an object with string fields, whose domain and problem are PDDL text."""
    if not isinstance(record, dict):
        raise GideonError("a record must be a JSON object", file=name, json_path=where)
    for key in RECORD_KEYS:
        if key not in record:
            raise GideonError(f"record lacks {key!r}", file=name, json_path=f"{where}.{key}")
    for key in (*RECORD_KEYS, *OPTIONAL_KEYS):
        if key in record and not isinstance(record[key], str):
            raise GideonError("must be a string", file=name, json_path=f"{where}.{key}")
    for key in ("instruction", "input"):
        if "(" not in record[key]:
            raise GideonError("not PDDL text", file=name, json_path=f"{where}.{key}")


def parse_split(text: str) -> tuple[float, float, float]:
    """``"0.8,0.1,0.1"`` -> fractions (they must be three non-negative numbers summing to 1)."""
    try:
        parts = tuple(float(p) for p in text.split(","))
    except ValueError:
        raise ConfigError(f"--split must be three numbers like 0.8,0.1,0.1, not {text!r}") from None
    if len(parts) != 3 or any(p < 0 for p in parts) or not math.isclose(sum(parts), 1.0, abs_tol=1e-6):
        raise ConfigError(f"--split needs three non-negative fractions summing to 1 (train,val,test), not {text!r}")
    return parts  # type: ignore[return-value]


def largest_remainder(n: int, weights: Sequence[float], start: int = 0) -> list[int]:
    """``n`` shared in proportion to ``weights`` (Hamilton): floors, then leftovers by largest remainder.

    Ties between equal remainders go to the lowest position counted from ``start`` (cyclically).
    """
    total = float(sum(weights))
    if n == 0 or total == 0:
        return [0] * len(weights)
    exact = [n * w / total for w in weights]
    sizes = [math.floor(x + 1e-9) for x in exact]
    k = len(weights)
    order = sorted(range(k), key=lambda i: (-(exact[i] - sizes[i]), (i - start) % k))
    for i in order[: n - sum(sizes)]:
        sizes[i] += 1
    return sizes


def split_sizes(n: int, fractions: Sequence[float] = DEFAULT_SPLIT) -> list[int]:
    """Exact train/val/test sizes for ``n`` items (see the module docstring for the rule)."""
    return largest_remainder(n, fractions)


def allocate(quotas: dict[str, int], fractions: Sequence[float] = DEFAULT_SPLIT) -> dict[str, list[int]]:
    """Per-domain ``[train, val, test]`` sizes: exact overall sizes, val and test balanced per domain."""
    names = list(quotas)
    total = sum(quotas.values())
    overall = split_sizes(total, fractions)
    table = {name: [0, 0, 0] for name in names}
    for s in (1, 2):
        shares = largest_remainder(overall[s], [quotas[n] for n in names], start=s - 1)
        for name, share in zip(names, shares):
            table[name][s] = share
    for name in names:
        train = quotas[name] - table[name][1] - table[name][2]
        if train < 0:
            raise ConfigError(f"domain {name!r} has too small a quota ({quotas[name]}) for the split {fractions}")
        table[name][0] = train
    return table


def record(domain_name: str, domain_text: str, problem_text: str, plan_text: str, key: str) -> dict:
    """One Alpaca record (the single definition every writer uses)."""
    return {
        "instruction": domain_text,
        "input": problem_text,
        "output": plan_text,
        "domain": domain_name,
        "id": key,
    }


def write_json_list(path: Path, records: Iterable[dict]) -> int:
    """Stream ``records`` into ``path`` as one JSON list, atomically; returns how many were written."""
    count = 0
    with atomic_writer(path) as handle:
        handle.write("[")
        for rec in records:
            handle.write(",\n" if count else "\n")
            handle.write(json.dumps(rec, ensure_ascii=False))
            count += 1
        handle.write("\n]\n" if count else "]\n")
    return count


def dataset_info(prefix: str = "gideon") -> dict:
    """LLaMA-Factory's ``dataset_info.json``: one Alpaca entry per split file."""
    columns = {"prompt": "instruction", "query": "input", "response": "output"}
    return {
        f"{prefix}_{split}": {"file_name": f"{split}.json", "formatting": "alpaca", "columns": dict(columns)}
        for split in SPLITS
    }


def write_dataset_info(folder: Path, prefix: str = "gideon") -> None:
    atomic_write_json(Path(folder) / "dataset_info.json", dataset_info(prefix))
