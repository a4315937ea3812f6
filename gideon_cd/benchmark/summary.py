"""Aggregate results rows into the paper's numbers: validity, plan lengths, times, per solver and domain.

Denominators are the number of problems: every run counts, whatever its
outcome. Plan lengths are those of valid plans (an invalid plan's length means
nothing), also as a ratio to the split's own plan for the problem; times are over
all runs, failures included (a timeout costs its time).
"""

from __future__ import annotations

import statistics
from collections import Counter
from collections.abc import Iterable
from typing import Any

from gideon_cd.benchmark.results import ResultRow


def describe(values: Iterable[float | int | None]) -> dict[str, float | int | None]:
    """n, avg, min, max, median and (population) std of the non-missing values."""
    data = [v for v in values if v is not None]
    if not data:
        return {"n": 0, "avg": None, "min": None, "max": None, "median": None, "std": None}
    return {
        "n": len(data),
        "avg": statistics.fmean(data),
        "min": min(data),
        "max": max(data),
        "median": float(statistics.median(data)),
        "std": statistics.pstdev(data),
    }


def solver_summary(solver: str, rows: list[ResultRow]) -> dict[str, Any]:
    """All numbers for one solver over ``rows`` (its runs on the problems in scope)."""
    valid = [r for r in rows if r.valid]
    first = rows[0] if rows else None
    compared = [r for r in rows if r.val_valid is not None]
    return {
        "solver": solver,
        "kind": first.kind if first else None,
        "model": first.model if first else None,
        "mode": first.mode if first else None,
        "train_step": first.train_step if first else None,
        "problems": len(rows),
        "valid": len(valid),
        "validity_pct": 100.0 * len(valid) / len(rows) if rows else 0.0,
        "claimed_but_invalid": sum(1 for r in rows if r.status == "solved" and not r.valid),
        "statuses": dict(sorted(Counter(r.status for r in rows).items())),
        "steps": describe(r.steps for r in valid),
        "steps_vs_reference": describe(r.steps / r.reference_steps for r in valid if r.reference_steps),
        "written_steps_vs_reference": describe(
            (r.written_steps or r.steps) / r.reference_steps for r in valid if r.reference_steps
        ),
        "time_s": describe(r.time_s for r in rows),
        "time_s_valid": describe(r.time_s for r in valid),
        "first_action_s": describe(r.first_action_s for r in rows),
        "tokens": describe(r.tokens for r in rows),
        "nodes": describe(r.nodes for r in valid),
        "val": {
            "compared": len(compared),
            "agree": sum(1 for r in compared if r.val_valid == r.valid),
        },
    }


SIZE_BUCKETS = (1, 6, 11, 21, 41, 81, 161)
"""Lower bounds of the size buckets (objects per problem): 1-5, 6-10, 11-20, 21-40, 41-80, 81-160, 161+.

Fixed rather than per split, so runs on different splits (training sizes, 3x larger) line up."""


def size_bucket(size: int | None) -> str:
    """The bucket label of a problem size, e.g. ``"11-20"``; ``"?"`` for rows written before sizes were kept."""
    if size is None:
        return "?"
    lows = [b for b in SIZE_BUCKETS if b <= size] or [SIZE_BUCKETS[0]]
    low = lows[-1]
    later = [b for b in SIZE_BUCKETS if b > low]
    return f"{low}-{later[0] - 1}" if later else f"{low}+"


def by_size(rows: list[ResultRow], solvers: list[str]) -> dict[str, dict[str, list[dict[str, Any]]]]:
    """Per domain, per size bucket (in size order), every solver's summary on the problems of that bucket."""
    result: dict[str, dict[str, list[dict[str, Any]]]] = {}
    for domain in sorted({r.domain for r in rows}):
        mine = [r for r in rows if r.domain == domain]
        sizes = sorted({r.size for r in mine}, key=lambda s: -1 if s is None else s)
        buckets = list(dict.fromkeys(size_bucket(s) for s in sizes))
        result[domain] = {
            b: [solver_summary(s, [r for r in mine if r.solver == s and size_bucket(r.size) == b]) for s in solvers]
            for b in buckets
        }
    return result


def summarize(rows: list[ResultRow], solvers: list[str], config: dict[str, Any]) -> dict[str, Any]:
    """The content of ``summary.json`` for ``rows`` (already restricted to this run's problems)."""
    by_solver = {s: [r for r in rows if r.solver == s] for s in solvers}
    domains = sorted({r.domain for r in rows})
    per_domain = {d: [solver_summary(s, [r for r in by_solver[s] if r.domain == d]) for s in solvers] for d in domains}
    disagreements = [
        {
            "problem_id": r.problem_id,
            "solver": r.solver,
            "ours": r.valid,
            "val": r.val_valid,
            "val_message": r.val_message,
        }
        for r in rows
        if r.val_valid is not None and r.val_valid != r.valid
    ]
    compared = sum(1 for r in rows if r.val_valid is not None)
    return {
        "config": config,
        "solvers": [solver_summary(s, by_solver[s]) for s in solvers],
        "domains": per_domain,
        "sizes": by_size(rows, solvers),
        "val": {
            "used": bool(config.get("val")),
            "compared": compared,
            "agree": compared - len(disagreements),
            "disagreements": disagreements,
        },
        "checkpoints": checkpoint_curve(rows, config),
    }


def checkpoint_curve(rows: list[ResultRow], config: dict[str, Any]) -> list[dict[str, Any]]:
    """Validity per training step and mode, when several models with known steps were run."""
    models = [m for m in config.get("models", []) if m.get("train_step") is not None]
    if len(models) < 2:
        return []
    curve = []
    for model in sorted(models, key=lambda m: m["train_step"]):
        for mode in config.get("modes", []):
            mine = [r for r in rows if r.model == model["label"] and r.mode == mode]
            if mine:
                curve.append(
                    {
                        "model": model["label"],
                        "train_step": model["train_step"],
                        "mode": mode,
                        "validity_pct": 100.0 * sum(r.valid for r in mine) / len(mine),
                    }
                )
    return curve
