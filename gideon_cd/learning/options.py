"""What one ``learn`` run is asked (:class:`LearnOptions`) and what the model folder has when it ends
(:class:`LearnReport`), and where in the folder each part of the learning lives."""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path

from gideon_cd.learning.solving import DEFAULT_PLANNERS

WORK_DIR = "learning"  # DK/learning/: the journal, the drawn problems and plans, the dataset
JOURNAL_NAME = "journal.jsonl"
IDENTITY_NAME = "learn.json"
DATASET_DIR = "dataset"
CARD_NAME = "README.md"
PROMPT_FORMAT = "ranked-best"  # the bundled model's prompt, loss and learning rate
LEARNING_RATE = 5e-4
BATCH_SIZE = 32


def _quiet(message: str) -> None:
    """Progress is the caller's to show; the library says nothing by itself."""


@dataclass
class LearnOptions:
    """One learning run: the domain, its examples, the model folder and how much to spend."""

    domain: Path
    examples: list[Path]
    out: Path
    budget_minutes: float = 60.0  # wall-clock minutes of this run, every stage included
    problems: int = 400  # solved problems to draw, beside the examples
    time_limit: float = 10.0  # seconds per example and planner
    problem_time_limit: float = 5.0  # seconds per drawn problem and planner
    base: str = "small"  # a from-scratch size (gideon_cd.lm.sizes)
    max_steps: int | None = None  # a cap on the training steps the budget allows
    seed: int = 0
    planners: tuple[str, ...] = DEFAULT_PLANNERS
    threads: int = 1  # torch threads while training
    evaluate: int = 10  # held-out problems planned with the model at the end
    command: str = ""  # the command line, for the model card
    progress: Callable[[str], None] = field(default=_quiet, repr=False)

    @property
    def work(self) -> Path:
        return Path(self.out) / WORK_DIR


@dataclass
class LearnReport:
    """Where a run left the model folder: complete, or stopped with the stage it stopped in."""

    out: Path
    complete: bool
    stopped_in: str = ""
    examples_solved: int = 0
    examples: int = 0
    problems_solved: int = 0
    dataset: dict[str, int] = field(default_factory=dict)
    training_steps: int = 0
    evaluation: dict[str, int] = field(default_factory=dict)
