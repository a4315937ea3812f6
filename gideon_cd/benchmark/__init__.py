"""The benchmark: constrained against unconstrained decoding and classical planners on a test split.

``run_benchmark(BenchConfig(...))`` runs every problem of an Alpaca split with
each model in each decoding mode and with each baseline planner, under one time
limit, scores every plan with our validator (and VAL when it is installed), and
writes ``results.jsonl``, ``summary.json``, ``summary.md`` and PNG figures.
"""

from __future__ import annotations

from gideon_cd.benchmark.checkpoints import ModelSpec, expand_models
from gideon_cd.benchmark.data import BenchProblem, load_split
from gideon_cd.benchmark.results import ResultRow, ResultsLog
from gideon_cd.benchmark.runner import BASELINES, MODES, BenchConfig, BenchOutcome, run_benchmark
from gideon_cd.benchmark.solvers import RunSettings, score_plan

__all__ = [
    "BASELINES",
    "MODES",
    "BenchConfig",
    "BenchOutcome",
    "BenchProblem",
    "ModelSpec",
    "ResultRow",
    "ResultsLog",
    "RunSettings",
    "expand_models",
    "load_split",
    "run_benchmark",
    "score_plan",
]
