"""The training log, and the planning validity measured after each evaluation.

After each evaluation (each epoch by default) a callback plans a fixed sample of validation
problems with :func:`gideon_cd.lm.batch.plan_many` in the configured modes and appends the
validity to ``MODEL_DIR/training_log.jsonl`` beside the losses, so validity can be drawn
against training steps.
"""

from __future__ import annotations

import time
from collections.abc import Iterable, Sequence
from pathlib import Path
from typing import Any

from gideon_cd.data.storage import JsonLines
from gideon_cd.decoding.modes import Mode
from gideon_cd.lm.training.config import TrainConfig
from gideon_cd.lm.training.metadata import ModelMetadata
from gideon_cd.lm.training.records import record_task


class JsonlLog:
    """Append-only JSON-lines log (one object per event); survives interruption and resume."""

    def __init__(self, path: Path):
        self.path = Path(path)
        self._lines = JsonLines(self.path, default=_json_default)

    def write(self, event: str, **fields: Any) -> None:
        self._lines.append({"event": event, "time": round(time.time(), 3), **fields})

    def read(self) -> list[dict[str, Any]]:
        return list(self._lines.entries())


def _json_default(value: Any) -> Any:
    if isinstance(value, Path):
        return str(value)
    if hasattr(value, "item"):
        return value.item()
    return str(value)


def measure_validity(
    model,
    tokenizer,
    records: Sequence[dict[str, Any]],
    metadata: ModelMetadata,
    modes: Iterable[Mode] = (Mode.FREE, Mode.STATE),
    *,
    max_steps: int = 200,
    free_max_new_tokens: int | None = None,
    batch_size: int | None = None,
) -> dict[str, Any]:
    """Plan each record's problem in each mode with :func:`gideon_cd.lm.batch.plan_many`; the fraction of valid
    plans per mode.

    ``free_max_new_tokens`` bounds free-mode generation (an early model may never
    emit EOS; the constrained modes are bounded by ``max_steps`` already).
    ``batch_size`` problems are decoded together (default: the batch module's);
    greedy plans are those ``plan()`` gives one by one.
    """
    from gideon_cd.lm.batch import DEFAULT_BATCH_SIZE, plan_many

    loaded = metadata.loaded(model, tokenizer)
    result: dict[str, Any] = {"n": len(records)}
    was_training = model.training
    model.eval()
    try:
        tasks = [record_task(record) for record in records]
        for mode in modes:
            extra = {"max_new_tokens": free_max_new_tokens} if mode == Mode.FREE and free_max_new_tokens else {}
            outcomes = plan_many(
                tasks,
                loaded,
                mode,
                batch_size=batch_size or DEFAULT_BATCH_SIZE,
                max_steps=max_steps,
                fallback=None,  # the model's own plans: no search finishes them
                **extra,
            )
            statuses: dict[str, int] = {}
            for outcome in outcomes:
                statuses[outcome.status] = statuses.get(outcome.status, 0) + 1
            valid = sum(bool(outcome.report.valid) for outcome in outcomes)
            result[f"{mode}_valid"] = valid / len(records) if records else 0.0
            result[f"{mode}_statuses"] = statuses
    finally:
        model.train(was_training)
    return result


def training_callbacks(
    log: JsonlLog, validity_records, tokenizer, cfg: TrainConfig, metadata: ModelMetadata, free_max_new_tokens: int
) -> list:
    """The Trainer callbacks of a run: every log entry into ``log``, validity after each evaluation
    (``free_max_new_tokens`` bounds free mode, whose early models may never end a plan), and the end at
    ``cfg.stop_at``."""
    from transformers import TrainerCallback

    class LogCallback(TrainerCallback):
        """Every Trainer log entry (loss, learning rate, eval loss) into the JSON-lines log."""

        def on_log(self, args, state, control, logs=None, **kwargs):
            if state.is_world_process_zero and logs:
                log.write("log", **{"step": state.global_step, "epoch": state.epoch, **logs})

    class ValidityCallback(TrainerCallback):
        """After each evaluation: planning validity on a fixed validation sample, free and state modes."""

        last_step = -1

        def on_evaluate(self, args, state, control, metrics=None, model=None, **kwargs):
            if not state.is_world_process_zero or model is None or state.global_step == self.last_step:
                return
            self.last_step = state.global_step
            entry: dict[str, Any] = {"step": state.global_step, "epoch": state.epoch}
            if metrics and "eval_loss" in metrics:
                entry["val_loss"] = metrics["eval_loss"]
            if validity_records and cfg.validity_modes:
                started = time.perf_counter()
                entry.update(
                    measure_validity(
                        model,
                        tokenizer,
                        validity_records,
                        metadata,
                        cfg.validity_modes,
                        max_steps=cfg.validity_max_steps,
                        free_max_new_tokens=free_max_new_tokens,
                    )
                )
                entry["seconds"] = round(time.perf_counter() - started, 2)
            log.write("validity", **entry)
            summary = ", ".join(f"{m} {entry[f'{m}_valid']:.0%}" for m in cfg.validity_modes if f"{m}_valid" in entry)
            loss = f"val loss {entry['val_loss']:.4f}" if "val_loss" in entry else "no val loss"
            print(f"[validity] step {state.global_step}: {loss}; valid plans: {summary or 'not measured'}", flush=True)

    class StopAtCallback(TrainerCallback):
        """End training after the step during which ``cfg.stop_at`` passed (a budget's end): the model is saved
        as at the end of its steps, so a run under a deadline (``gideon-cd learn``) keeps it."""

        def on_step_end(self, args, state, control, **kwargs):
            if cfg.stop_at is not None and time.time() >= cfg.stop_at:
                control.should_training_stop = True

    return [LogCallback(), ValidityCallback(), StopAtCallback()]
