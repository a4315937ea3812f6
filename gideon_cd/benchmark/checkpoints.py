"""Which models a benchmark runs: ``--model`` values, checkpoint folders, training steps.

A ``--model`` value is a model folder, a hub id, or a folder of Trainer
checkpoints (``checkpoint-N`` subfolders), which stands for all of them in step
order. The step of a checkpoint is ``N`` from its folder name, else
``global_step`` from its ``trainer_state.json``; with several steps the
benchmark can plot validity against training.
"""

from __future__ import annotations

import json
import re
from dataclasses import dataclass
from pathlib import Path

from gideon_cd.errors import GideonError

_CHECKPOINT = re.compile(r"^checkpoint-(\d+)$")
DEFAULT_LABEL = "default"


@dataclass(frozen=True)
class ModelSpec:
    """One model to benchmark: what to load, the short name results use, its training step."""

    source: str | None  # path or hub id; None for the bundled default model
    label: str
    train_step: int | None = None


def training_step(folder: Path) -> int | None:
    """The training step a checkpoint folder was saved at, when it says."""
    match = _CHECKPOINT.match(folder.name)
    if match:
        return int(match.group(1))
    state = folder / "trainer_state.json"
    if state.is_file():
        try:
            step = json.loads(state.read_text(encoding="utf-8")).get("global_step")
        except (ValueError, OSError, AttributeError):
            return None
        return step if isinstance(step, int) else None
    return None


def _checkpoints_in(folder: Path) -> list[Path]:
    found = [p for p in folder.iterdir() if p.is_dir() and _CHECKPOINT.match(p.name)]
    return sorted(found, key=lambda p: int(_CHECKPOINT.match(p.name).group(1)))


def expand_models(values: list[str] | None) -> list[ModelSpec]:
    """Turn ``--model`` values into specs; no value means the bundled default model."""
    if not values:
        return [ModelSpec(None, DEFAULT_LABEL)]
    sources: list[Path | str] = []
    for value in values:
        path = Path(value)
        if path.is_dir() and not (path / "config.json").is_file():
            checkpoints = _checkpoints_in(path)
            if not checkpoints:
                raise GideonError("neither a model folder (no config.json) nor a folder of checkpoint-N", file=value)
            sources.extend(checkpoints)
        else:
            sources.append(path if path.exists() else value)
    specs = [
        ModelSpec(str(s), label, training_step(s) if isinstance(s, Path) else None)
        for s, label in zip(sources, _labels(sources))
    ]
    return specs


def _labels(sources: list[Path | str]) -> list[str]:
    """Short unique names: the folder name, with parent folders added until names differ."""
    depth = 1
    while True:
        labels = [("/".join(s.absolute().parts[-depth:]) if isinstance(s, Path) else s) for s in sources]
        if len(set(labels)) == len(labels):
            return labels
        if depth > 16:
            raise GideonError("the same model is given twice: " + ", ".join(str(s) for s in sources))
        depth += 1
