"""Training within a deadline with the package's ``train()``, and the held-out check of the model it saved.

``train()`` runs a fixed number of steps, so the steps are planned from this machine's speed: a
throwaway run of a few steps on a few records measures the seconds a step and the seconds
around the steps (scaled to the whole dataset), and the real run is given as many steps as end
before the deadline (or the cap asked for), with its full cosine schedule. The plan is journaled
first, so a rerun after an interruption resumes the same run, to the same step count, from its
last checkpoint (one every tenth of the run).
"""

from __future__ import annotations

import dataclasses
import random
import shutil
import time
from dataclasses import replace
from pathlib import Path

from gideon_cd.data.dataset import read_split, write_json_list
from gideon_cd.decoding.modes import Mode
from gideon_cd.errors import GideonError
from gideon_cd.learning.journal import LearnJournal
from gideon_cd.learning.options import BATCH_SIZE, DATASET_DIR, LEARNING_RATE, PROMPT_FORMAT, LearnOptions
from gideon_cd.lm.training import CHECKPOINT_DIR, LOG_NAME, TOKENIZER_DIR, JsonlLog, TrainConfig, TrainSummary, train
from gideon_cd.pddl.plan_text import parse_plan
from gideon_cd.pddl.task import parse_task

CALIBRATION_STEPS = 30  # timed between its losses at steps 10 and 30 (the ferry smoke's first runs timed its
# 10 steps whole, start-up and checkpoint included: 0.67 s a step where its real run took 0.16)
CALIBRATION_RECORDS = 64
AROUND_GROWTH = 1.25  # the real run's time around its steps against the calibration's (see calibrate)
CHECKPOINTS_PER_RUN = 10  # checkpoints a training run saves, so an interruption loses a tenth at most
EVALUATIONS_PER_RUN = 2  # validation losses and validity checks a training run measures
EVALUATION_SHARE = 0.15  # of the training window, for those evaluations and the final one


def train_config(options: LearnOptions, steps: int) -> TrainConfig:
    """The bundled model's recipe (:data:`PROMPT_FORMAT`, the constrained loss, spread indices) for ``steps``."""
    out = Path(options.out)
    checkpoints = out / CHECKPOINT_DIR
    remove_torn_checkpoints(checkpoints)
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


def remove_torn_checkpoints(folder: Path) -> list[Path]:
    """Remove the checkpoints an interruption left half-written; the ones removed.

    The ``Trainer`` writes a checkpoint's files in place and its ``trainer_state.json`` last, and
    resumes from the highest-numbered folder, whole or not: a run interrupted while saving left
    ``checkpoint-6`` without its state, and the rerun failed with "Can't find a valid checkpoint".
    """
    torn = [p for p in sorted(folder.glob("checkpoint-*")) if p.is_dir() and not (p / "trainer_state.json").is_file()]
    for path in torn:
        shutil.rmtree(path)
    return torn


def _train(config: TrainConfig) -> TrainSummary:
    """``train(config)``; an interruption says how to go on with ``learn``, not ``train``."""
    try:
        return train(config)
    except GideonError:
        events = list(JsonlLog(config.out / LOG_NAME).read())
        if events and events[-1].get("event") == "interrupted":
            raise GideonError(
                f"learning interrupted while training, at step {events[-1].get('step')}; rerun the same command "
                "to continue from the last checkpoint"
            ) from None
        raise


def calibrate(options: LearnOptions, records: int) -> tuple[float, float]:
    """Seconds a step, and the seconds a run of ``records`` training records spends around its steps.

    Measured by a throwaway run of :data:`CALIBRATION_STEPS` steps, without evaluations, in
    ``DK/learning/calibration``, on :data:`CALIBRATION_RECORDS` training records drawn at random
    (the first ones are the examples, the largest problems: on ferry they timed 0.30 s a step where
    the whole dataset's run took 0.17), batched by length as the real run is. Its time around the
    steps (imports, the pruning check, tokenizer, samples, saving) hardly grows with the records
    (ferry, 2026-12-24: 18.4 s for 64 records, imports included, 20.4 s for 303 without them), so a
    larger dataset only adds :data:`AROUND_GROWTH`.
    """
    folder = options.work / "calibration"
    shutil.rmtree(folder, ignore_errors=True)
    train_records = read_split(options.work / DATASET_DIR / "train.json")
    sample = random.Random(options.seed).sample(train_records, min(CALIBRATION_RECORDS, len(train_records)))
    write_json_list(folder / DATASET_DIR / "train.json", sample)
    config = replace(
        train_config(options, CALIBRATION_STEPS),
        data=folder / DATASET_DIR,
        out=folder,
        resume=False,
        eval_steps=None,
        save_steps=CALIBRATION_STEPS,
        validity_sample=0,
    )
    started = time.monotonic()
    summary = _train(config)
    wall = time.monotonic() - started
    per_step = step_seconds(folder / LOG_NAME) or summary.train_seconds / max(1, summary.steps)
    shutil.rmtree(folder, ignore_errors=True)
    around = max(0.0, wall - summary.train_seconds) * (AROUND_GROWTH if records > CALIBRATION_RECORDS else 1.0)
    return per_step, around


def step_seconds(log: Path) -> float | None:
    """Seconds a step between the first and the last loss a training log records (a run's start-up and
    checkpoints are outside them), or ``None`` with fewer than two."""
    losses = [e for e in JsonlLog(log).read() if e.get("event") == "log" and "loss" in e]
    if len(losses) < 2 or losses[-1]["step"] <= losses[0]["step"]:
        return None
    return (losses[-1]["time"] - losses[0]["time"]) / (losses[-1]["step"] - losses[0]["step"])


def train_within(options: LearnOptions, journal: LearnJournal, deadline: float, records: int) -> dict:
    """Train ``records`` records until ``deadline`` (see the module docstring); the stage's journal fields."""
    plan = journal.train_plan()
    cap = options.max_steps
    if plan is None and cap is not None and cap <= 2 * CALIBRATION_STEPS:
        plan = journal.append("train-plan", steps=cap, reason="the cap asked for")
    if plan is None:
        per_step, around = calibrate(options, records)
        window = deadline - time.monotonic()
        affordable = int(((1.0 - EVALUATION_SHARE) * window - around) / max(per_step, 1e-6))
        steps = max(CALIBRATION_STEPS, min(cap or affordable, affordable))
        plan = journal.append(
            "train-plan", steps=steps, seconds_per_step=round(per_step, 4), seconds_around=round(around, 1)
        )
        options.progress(f"training: {per_step:.3f} s a step, {around:.0f} s around them, {steps} steps planned")
    stop_at = time.time() + (deadline - time.monotonic())  # the steps were planned; the deadline still holds
    summary = _train(dataclasses.replace(train_config(options, int(plan["steps"])), stop_at=stop_at))
    options.progress(f"training: {summary.steps} steps in {summary.train_seconds:.0f} s")
    return {
        "steps": summary.steps,
        "train_samples": summary.train_samples,
        "val_samples": summary.val_samples,
        "train_seconds": summary.train_seconds,
        "final_val_loss": summary.final_val_loss,
        "parameters": summary.parameters,
    }


def evaluate_model(options: LearnOptions, domain_text: str, problems: list[dict], deadline: float) -> dict:
    """Plan the held-out ``problems`` (journal lines) with the model in state mode, sharing the time left
    until ``deadline`` (5 to 30 s each, none once it has passed); how many it planned and solved."""
    from gideon_cd.lm.planning import plan

    solved = valid = 0
    lengths = []
    for number, entry in enumerate(problems):
        if time.monotonic() >= deadline:
            problems = problems[:number]
            break
        task = parse_task(domain_text, entry["problem"], problem_file=entry["name"])
        reference = len(parse_plan(entry["plan"]).actions)
        limit = min(30.0, max(5.0, (deadline - time.monotonic()) / (len(problems) - number)))
        result = plan(  # the model alone (fallback=None): the card says what the model learned, not the search
            task,
            None,
            model=str(options.out),
            mode="state",
            max_steps=max(50, 4 * reference),
            time_limit=limit,
            fallback=None,
        )
        valid += bool(result.report.valid)
        if result.solved:
            solved += 1
            lengths.append(len(result.actions) / max(1, reference))
        options.progress(f"evaluation: {entry['name']} {result.status}")
    ratio = sorted(lengths)[len(lengths) // 2] if lengths else None
    return {"planned": len(problems), "solved": solved, "valid": valid, "median_length_ratio": ratio}
