"""The learned model's card, ``DK/README.md``: what the run was given, what it did and how long it took."""

from __future__ import annotations

import datetime
import json
from pathlib import Path

from gideon_cd.data.storage import atomic_write_text
from gideon_cd.learning.journal import LearnJournal
from gideon_cd.learning.options import BATCH_SIZE, CARD_NAME, LEARNING_RATE, PROMPT_FORMAT, LearnOptions
from gideon_cd.lm.training import SUMMARY_NAME


def card_text(options: LearnOptions, journal: LearnJournal, evaluation: dict, planners: tuple[str, ...]) -> str:
    """The card's Markdown (every figure from the journal and the training summary)."""
    examples = journal.examples().values()
    solved_examples = [e for e in examples if e["status"] == "solved"]
    problems = journal.problems()
    solved = [p for p in problems if p["status"] == "solved"]
    statuses: dict[str, int] = {}
    for entry in problems:
        statuses[entry["status"]] = statuses.get(entry["status"], 0) + 1
    dataset = journal.stage_done("dataset") or {}
    training = journal.stage_done("training") or {}
    summary_path = Path(options.out) / SUMMARY_NAME
    summary = json.loads(summary_path.read_text(encoding="utf-8")) if summary_path.is_file() else {}
    by_planner: dict[str, int] = {}
    for entry in [*solved_examples, *solved]:
        by_planner[entry["planner"]] = by_planner.get(entry["planner"], 0) + 1
    runs = journal.runs()
    checked, passed = evaluation.get("planned", 0), evaluation.get("solved", 0)
    held_out = f"{passed} of {checked} held-out drawn problems solved by the model alone"
    if evaluation.get("median_length_ratio") is not None:
        held_out += f" in state mode (median plan length {evaluation['median_length_ratio']:.2f}x the planners')"
    drawn = ", ".join(f"{k} {v}" for k, v in sorted(statuses.items()))
    split = f"{dataset.get('train', 0)} / {dataset.get('val', 0)} / {dataset.get('test', 0)}"
    lines = [
        f"# Learned model: {summary.get('domains', ['?'])[0] if summary.get('domains') else Path(options.domain).stem}",
        "",
        f"Learned by `gideon-cd learn` on {datetime.date.today().isoformat()} from `{options.domain}` and "
        f"{len(journal.examples())} tried of the example problems given, in {len(runs)} run(s).",
        "",
        "```sh",
        *(run.get("command") or "(library call)" for run in runs),
        "```",
        "",
        "| what | figure |",
        "| --- | ---: |",
        f"| examples solved | {len(solved_examples)} of {len(list(examples))} tried |",
        f"| problems drawn by random walks | {len(problems)} ({drawn}) |",
        f"| problems solved (planners: {', '.join(planners)}) | {len(solved)} |",
        f"| plans by planner | {', '.join(f'{k} {v}' for k, v in sorted(by_planner.items())) or '-'} |",
        f"| dataset (train / val / test records) | {split} |",
        f"| training samples (train / val) | {training.get('train_samples', 0)} / {training.get('val_samples', 0)} |",
        f"| training steps | {training.get('steps', 0)} |",
        f"| training time | {training.get('train_seconds', 0):.0f} s |",
        f"| parameters | {training.get('parameters', 0):,} |",
        f"| final val loss | {_rounded(training.get('final_val_loss'))} |",
        f"| held-out check | {held_out} |",
        "",
        f"Recipe: a `{options.base}` Qwen2 trained from scratch with its own tokenizer, `{PROMPT_FORMAT}` prompt, the "
        f"constrained loss, spread indices, lr {LEARNING_RATE:g}, batch {BATCH_SIZE}, seed {options.seed}. "
        f"The journal of every step is `learning/journal.jsonl`; the dataset `learning/dataset/`.",
        "",
        "Plan with it: `gideon-cd plan DOMAIN PROBLEM --model THIS_FOLDER` or "
        "`gideon_cd.plan(domain, problem, model=THIS_FOLDER)`.",
        "",
    ]
    return "\n".join(lines)


def write_card(options: LearnOptions, journal: LearnJournal, evaluation: dict, planners: tuple[str, ...]) -> None:
    atomic_write_text(Path(options.out) / CARD_NAME, card_text(options, journal, evaluation, planners))


def _rounded(value: float | None) -> str:
    return "-" if value is None else f"{value:.4f}"
