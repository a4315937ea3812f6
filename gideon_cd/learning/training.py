"""Training within a deadline with the package's ``train()``, and the held-out check of the model it saved.

``train()`` runs a fixed number of steps, so the steps are planned from the run's own speed:
a first call of :data:`CALIBRATION_STEPS` steps measures the seconds a step and the seconds
around the steps (data, tokenizer, evaluation, saving), and the second call resumes it to as many
steps as end before the deadline (or the cap asked for). The plan is journaled first, so a rerun
after an interruption resumes the same run to the same step count from its last checkpoint.
"""

from __future__ import annotations

import time
from pathlib import Path

from gideon_cd.decoding.modes import Mode
from gideon_cd.errors import GideonError
from gideon_cd.learning.journal import LearnJournal
from gideon_cd.learning.options import BATCH_SIZE, DATASET_DIR, LEARNING_RATE, PROMPT_FORMAT, LearnOptions
from gideon_cd.lm.training import CHECKPOINT_DIR, LOG_NAME, TOKENIZER_DIR, JsonlLog, TrainConfig, TrainSummary, train
from gideon_cd.pddl.plan_text import parse_plan
from gideon_cd.pddl.task import parse_task

CALIBRATION_STEPS = 10
CHECKPOINTS_PER_RUN = 10  # checkpoints a training run saves, so an interruption loses a tenth at most
EVALUATIONS_PER_RUN = 3  # validation losses and validity checks a training run measures


def train_config(options: LearnOptions, steps: int) -> TrainConfig:
    """The bundled model's recipe (:data:`PROMPT_FORMAT`, the constrained loss, spread indices) for ``steps``."""
    out = Path(options.out)
    checkpoints = out / CHECKPOINT_DIR
    resume = (out / TOKENIZER_DIR).is_dir() and checkpoints.is_dir() and any(checkpoints.glob("checkpoint-*"))
    return TrainConfig(
        data=options.work / DATASET_DIR,
        base=options.base,
        out=out,
        max_steps=steps,
        prompt_format=PROMPT_FORMAT,
        learning_rate=LEARNING_RATE,
        batch_size=BATCH_SIZE,
        constrained_loss=True,
        spread_indices=True,
        group_by_length=True,
        threads=options.threads,
        seed=options.seed,
        resume=resume,
        save_steps=max(1, steps // CHECKPOINTS_PER_RUN),
        eval_steps=max(1, steps // EVALUATIONS_PER_RUN),
        validity_sample=4,
        validity_modes=(Mode.STATE,),
        validity_max_steps=100,
    )


def _train(options: LearnOptions, steps: int) -> TrainSummary:
    """``train()`` to ``steps`` steps; an interruption says how to go on with ``learn``, not ``train``."""
    try:
        return train(train_config(options, steps))
    except GideonError:
        events = list(JsonlLog(Path(options.out) / LOG_NAME).read())
        if events and events[-1].get("event") == "interrupted":
            raise GideonError(
                f"learning interrupted while training, at step {events[-1].get('step')}; rerun the same command "
                "to continue from the last checkpoint"
            ) from None
        raise


def train_within(options: LearnOptions, journal: LearnJournal, deadline: float) -> dict:
    """Train until ``deadline`` (see the module docstring); the stage's journal fields."""
    plan = journal.train_plan()
    cap = options.max_steps
    if plan is None and cap is not None and cap <= 5 * CALIBRATION_STEPS:
        plan = journal.append("train-plan", steps=cap, reason="the cap asked for")
    if plan is None:
        started = time.monotonic()
        first = _train(options, CALIBRATION_STEPS)
        wall = time.monotonic() - started
        per_step = first.train_seconds / max(1, first.steps)
        around = max(0.0, wall - first.train_seconds)
        affordable = int((deadline - time.monotonic() - around) / max(per_step, 1e-6))
        steps = max(CALIBRATION_STEPS, min(cap or affordable, affordable))
        plan = journal.append(
            "train-plan", steps=steps, seconds_per_step=round(per_step, 4), seconds_around=round(around, 1)
        )
        options.progress(f"training: {per_step:.3f} s a step, {steps} steps planned")
    summary = _train(options, int(plan["steps"]))
    options.progress(f"training: {summary.steps} steps in {summary.train_seconds:.0f} s")
    return {
        "steps": summary.steps,
        "train_samples": summary.train_samples,
        "val_samples": summary.val_samples,
        "train_seconds": summary.train_seconds,
        "final_val_loss": summary.final_val_loss,
        "parameters": summary.parameters,
    }


def evaluate_model(options: LearnOptions, domain_text: str, problems: list[dict]) -> dict:
    """Plan the held-out ``problems`` (journal lines) with the model in state mode; how many it solved."""
    from gideon_cd.lm.planning import plan

    solved = valid = 0
    lengths = []
    for entry in problems:
        task = parse_task(domain_text, entry["problem"], problem_file=entry["name"])
        reference = len(parse_plan(entry["plan"]).actions)
        result = plan(
            task, None, model=str(options.out), mode="state", max_steps=max(50, 4 * reference), time_limit=30.0
        )
        valid += bool(result.report.valid)
        if result.solved:
            solved += 1
            lengths.append(len(result.actions) / max(1, reference))
        options.progress(f"evaluation: {entry['name']} {result.status}")
    ratio = sorted(lengths)[len(lengths) // 2] if lengths else None
    return {"planned": len(problems), "solved": solved, "valid": valid, "median_length_ratio": ratio}
