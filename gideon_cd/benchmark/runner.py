"""The benchmark loop: every problem with every model mode and every baseline planner, resumably.

Each model is loaded once and runs all its problems and modes, then is
released before the next is loaded (a folder of checkpoints is held one at a
time); a model whose runs are all in ``results.jsonl`` already is not loaded at
all. ``run.json`` records the settings that make runs comparable (the split,
the time limit, decoding settings); resuming with different ones is refused
rather than mixing results. Summary, tables and plots are rewritten at the end
from every row of this run's problems and solvers.
"""

from __future__ import annotations

import hashlib
import json
from collections.abc import Callable, Iterable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from gideon_cd.benchmark.checkpoints import ModelSpec
from gideon_cd.benchmark.data import BenchProblem, load_split
from gideon_cd.benchmark.plots import draw_all
from gideon_cd.benchmark.results import ResultRow, ResultsLog
from gideon_cd.benchmark.solvers import (
    ModelRun,
    RunSettings,
    check_bench_mode,
    plan_options,
    run_model_many,
    run_planner,
)
from gideon_cd.benchmark.summary import summarize
from gideon_cd.benchmark.tables import render_markdown
from gideon_cd.data.progress import progress_bar
from gideon_cd.data.storage import atomic_write_json, atomic_write_text, file_sha256, update_digest
from gideon_cd.decoding.modes import MODES
from gideon_cd.errors import GideonError
from gideon_cd.lm.loading import release_model
from gideon_cd.resources import default_model_dir

BASELINES = ("fast-downward", "builtin", "probe")
# batch_size too: a batched plan's time includes the time its rows shared with the others'
COMPARABLE = ("data_sha256", "time_limit", "memory_limit_mb", "max_steps", "temperature", "batch_size", "shorten")


@dataclass
class BenchConfig:
    data: Path
    out: Path
    models: list[ModelSpec] = field(default_factory=list)
    modes: tuple[str, ...] = MODES  # decoding modes, and ANYTIME (gideon_cd.benchmark.solvers)
    baselines: tuple = ()  # planner names, or Planner instances
    settings: RunSettings = field(default_factory=RunSettings)
    limit: int | None = None
    device: str | None = None
    command: str | None = None
    batch_size: int = field(default_factory=lambda: _default_batch_size())  # model rows decoded together
    workers: int = 1  # processes the models' problems are shared among (gideon_cd.lm.workers)


@dataclass
class BenchOutcome:
    summary: dict[str, Any]
    ran: int
    skipped: int
    files: list[Path]


def model_solver_name(spec: ModelSpec, mode: str) -> str:
    return f"{spec.label}/{mode}"


def run_benchmark(
    config: BenchConfig,
    progress: bool = True,
    load: Callable[[ModelSpec, str | None], Any] | None = None,
) -> BenchOutcome:
    """Run what is missing from ``config.out/results.jsonl``, then write summary, tables and plots."""
    for mode in config.modes:
        check_bench_mode(mode)
    problems = load_split(config.data, config.limit)
    planners = [_planner(b, config.settings) for b in config.baselines]
    solvers = [model_solver_name(m, mode) for m in config.models for mode in config.modes] + [p.name for p in planners]
    if len(set(solvers)) != len(solvers):  # before anything is written: a refused run leaves nothing behind
        raise GideonError("two solvers have the same name: " + ", ".join(solvers))
    out = config.out
    out.mkdir(parents=True, exist_ok=True)
    run_info = _run_info(config, problems, planners)
    _check_resumable(out / "run.json", run_info)
    atomic_write_json(out / "run.json", run_info)
    log = ResultsLog(out / "results.jsonl")
    todo = [(p, s) for s in solvers for p in problems if (p.id, s) not in log]
    skipped = len(problems) * len(solvers) - len(todo)
    with progress_bar(progress and bool(todo)) as bar:
        bench = bar.add_task("bench", total=len(todo))

        def logged(rows: Iterable[ResultRow]) -> None:
            for row in rows:
                log.append(row)
                bar.advance(bench)

        def doing(description: str) -> None:
            bar.update(bench, description=description)

        _run_models(config, problems, log, load, logged, doing)
        _run_planners(planners, problems, config.settings, log, logged, doing)
    summary, files = _write_summary(config, run_info, problems, solvers, log)
    return BenchOutcome(summary, len(todo), skipped, files)


def _run_models(
    config: BenchConfig,
    problems: list[BenchProblem],
    log: ResultsLog,
    load: Callable[[ModelSpec, str | None], Any] | None,
    logged: Callable[[Iterable[ResultRow]], None],
    doing: Callable[[str], None],
) -> None:
    """Every model's missing rows, mode by mode; a model none of whose rows are missing is not loaded.

    Without ``load``, each mode plans on the runtime ``plan()`` picks for it (:func:`planning_model`: the lite
    runtime for greedy state and search mode on a folder it runs, transformers for the rest), so the rows
    time what a user's ``plan()`` runs, and the workers start without importing torch. ``load`` (the
    caller's own loading) is used for every mode instead.
    """
    for spec in config.models:
        if all((p.id, model_solver_name(spec, mode)) in log for mode in config.modes for p in problems):
            continue  # every run of this model is done: do not load it
        held: list[Any] = []  # every model its modes loaded: a lite one, and one transformers model at most
        for mode in config.modes:
            solver = model_solver_name(spec, mode)
            missing = [p for p in problems if (p.id, solver) not in log]
            if not missing:
                continue
            loaded = _mode_model(spec, mode, config, load, held)
            doing(f"{solver} ({config.batch_size} at a time)")
            run = ModelRun(solver=solver, model_label=spec.label, train_step=spec.train_step)
            logged(run_model_many(missing, loaded, mode, run, config.settings, config.batch_size, config.workers))
            del loaded
        while held:  # one checkpoint in memory at a time, however many the folder holds
            release_model(held.pop())


def _mode_model(
    spec: ModelSpec, mode: str, config: BenchConfig, load: Callable[[ModelSpec, str | None], Any] | None, held: list
) -> Any:
    """The model ``mode``'s rows plan with: ``load``'s where given, else as :func:`_run_models` says."""
    from gideon_cd.lm.loading import is_lite, planning_model, runs_on_lite

    if load is None:
        planner_mode, anytime = plan_options(mode)
        options = config.settings.planner_options(anytime)
        if runs_on_lite(spec.source, planner_mode, options, device=config.device):
            held.append(planning_model(spec.source, planner_mode, options, device=config.device))
            return held[-1]
    for model in held:
        if load is not None or not is_lite(model):
            return model
    held.append((load or _load_model)(spec, config.device))
    return held[-1]


def _run_planners(
    planners: list,
    problems: list[BenchProblem],
    settings: RunSettings,
    log: ResultsLog,
    logged: Callable[[Iterable[ResultRow]], None],
    doing: Callable[[str], None],
) -> None:
    """Every baseline planner's missing rows, problem by problem."""
    for planner in planners:
        for problem in problems:
            if (problem.id, planner.name) in log:
                continue
            doing(f"{planner.name} {problem.id[:12]}")
            logged([run_planner(problem, planner, settings)])


def _write_summary(
    config: BenchConfig, run_info: dict[str, Any], problems: list[BenchProblem], solvers: list[str], log: ResultsLog
) -> tuple[dict[str, Any], list[Path]]:
    """Summary, tables and plots from every row of this run's problems and solvers; the summary and the files."""
    out = config.out
    ids = {p.id for p in problems}
    rows = [r for r in log.rows.values() if r.problem_id in ids and r.solver in set(solvers)]
    summary_config = {**run_info, "domains": sorted({p.domain for p in problems}), "problems": len(problems)}
    summary = summarize(rows, solvers, summary_config)
    plots = draw_all(summary, rows, solvers, out)
    atomic_write_json(out / "summary.json", summary)
    atomic_write_text(out / "summary.md", render_markdown(summary, plots))
    return summary, [out / "results.jsonl", out / "summary.json", out / "summary.md", *(out / p for p in plots)]


def _default_batch_size() -> int:
    from gideon_cd.lm.batch import DEFAULT_BATCH_SIZE

    return DEFAULT_BATCH_SIZE


def _load_model(spec: ModelSpec, device: str | None):
    from gideon_cd.lm.loading import load_model

    return load_model(spec.source, device=device)


def _planner(baseline, settings: RunSettings):
    if not isinstance(baseline, str):
        return baseline
    from gideon_cd.planners import get_planner
    from gideon_cd.planners.random_policy import RandomPolicy

    planner = get_planner(baseline)
    if isinstance(planner, RandomPolicy):  # the no-model walks: shortened or not, as the models' plans
        planner.shorten = settings.shorten
    ok, why = planner.available()
    if not ok:
        raise GideonError(f"baseline planner {baseline!r} cannot run here: {why}")
    return planner


def _run_info(config: BenchConfig, problems: list[BenchProblem], planners: list) -> dict[str, Any]:
    s = config.settings
    return {
        "data": str(config.data),
        "data_name": config.data.name,
        "data_sha256": file_sha256(config.data),
        "limit": config.limit,
        "time_limit": s.time_limit,
        "memory_limit_mb": s.memory_limit_mb,
        "max_steps": s.max_steps,
        "temperature": s.temperature,
        "shorten": s.shorten,
        "batch_size": config.batch_size if config.models else None,
        "workers": config.workers if config.models else None,  # not compared on resume: a plan's time is its own
        "models": [{"label": m.label, "source": m.source, "train_step": m.train_step} for m in config.models],
        "model_sha256": {m.label: model_digest(m) for m in config.models},
        "modes": list(config.modes) if config.models else [],
        "baselines": [p.name for p in planners],
        "val": s.validate_exe,
        "command": config.command,
    }


def model_digest(spec: ModelSpec) -> str | None:
    """sha256 of a local model folder's config and weights; None for a hub id (nothing here to read).

    Results are resumed by model label, so a model retrained into the same folder must not inherit
    the rows of the one it replaced.
    """
    folder = default_model_dir() if spec.source is None else Path(spec.source)
    if not folder.is_dir():
        return None
    digest = hashlib.sha256()
    files = sorted(f for f in folder.iterdir() if f.name == "config.json" or f.suffix in (".safetensors", ".bin"))
    for file in files:
        digest.update(file.name.encode() + b"\0")
        update_digest(digest, file)
    return digest.hexdigest()


def _check_resumable(path: Path, info: dict[str, Any]) -> None:
    if not path.is_file():
        return
    try:
        before = json.loads(path.read_text(encoding="utf-8"))
    except ValueError:
        return
    for key in COMPARABLE:
        if key in before and before[key] != info[key]:
            raise GideonError(
                f"{path.parent} holds results made with {key}={before[key]!r}, this run has {info[key]!r}; "
                "use another --out, or the same settings to resume",
                file=str(path),
            )
    for label, digest in (before.get("model_sha256") or {}).items():
        now = info["model_sha256"].get(label)
        if digest and now and digest != now:
            raise GideonError(
                f"{path.parent} holds results of another model labelled {label!r} (its weights have changed "
                "since); use another --out, or the same model to resume",
                file=str(path),
            )
