"""``learn()``: the stages of one learning run, each resumed from the journal, under one wall-clock budget.

Stages, in order: ``examples`` (solve the examples), ``problems`` (draw and solve problems of their
kind), ``dataset`` (the Alpaca splits), ``training`` and ``evaluation`` (the held-out problems
planned with the model, and the model card). The examples may take a quarter of the budget left
when they start and the drawn problems a third of what is left then; training plans its steps
to end before the evaluation's reserve. A stage that reaches its share ends there and the run
goes on; a run whose whole budget is spent stops after the item it is working on, with the
stage still open, and a rerun with the same folder continues it (once a model is trained, its
evaluation and card are written whatever is left, planning fewer problems or none). Training's
checkpoints go once the stage is recorded as done, so the folder keeps the model and its record only.
"""

from __future__ import annotations

import hashlib
import json
import shutil
import time
from dataclasses import asdict
from pathlib import Path

from gideon_cd.data.dataset import SPLITS, record, write_dataset_info, write_json_list
from gideon_cd.data.generator import problem_key
from gideon_cd.data.storage import atomic_write_json, atomic_write_text, exclusive_lock
from gideon_cd.errors import GideonError
from gideon_cd.learning.card import write_card
from gideon_cd.learning.inputs import Example, goal_profile, read_examples
from gideon_cd.learning.journal import LearnJournal
from gideon_cd.learning.options import DATASET_DIR, IDENTITY_NAME, JOURNAL_NAME, LearnOptions, LearnReport
from gideon_cd.learning.solving import solve, usable_planners
from gideon_cd.learning.training import evaluate_model, train_within
from gideon_cd.learning.walks import draw_problem
from gideon_cd.lm.training import CHECKPOINT_DIR
from gideon_cd.pddl.task import parse_task

EXAMPLES_SHARE = 0.25  # of the budget left when the stage starts
PROBLEMS_SHARE = 1 / 3
EVALUATION_SHARE = 0.1  # kept back for the evaluation and the card
MAX_DRAWS_PER_PROBLEM = 5  # draws allowed per problem asked for (duplicates, goal-less walks, timeouts)


class BudgetSpent(Exception):
    """The run's budget ended inside ``stage``; the journal keeps what was done."""

    def __init__(self, stage: str) -> None:
        super().__init__(stage)
        self.stage = stage


def learn(options: LearnOptions) -> LearnReport:
    """Learn ``options.domain`` from its examples into the model folder ``options.out`` (see the module docstring)."""
    examples = read_examples(Path(options.domain), [Path(p) for p in options.examples])  # refused here, at once
    planners = usable_planners(tuple(options.planners))
    if not planners:
        raise GideonError(f"none of the planners {', '.join(options.planners)} can run here")
    out = Path(options.out)
    out.mkdir(parents=True, exist_ok=True)
    options.work.mkdir(exist_ok=True)
    with exclusive_lock(options.work / ".lock", f"another learn run is writing {out}"):
        run = _Run(options, examples, planners)
        try:
            return run.go()
        finally:
            run.journal.close()


def walk_length(examples: list[Example]) -> int:
    """The walks' scale: three steps per goal atom of the median example, at least five."""
    return max(5, 3 * goal_profile(examples).median_size)


class _Run:
    def __init__(self, options: LearnOptions, examples: list[Example], planners: tuple[str, ...]) -> None:
        self.options = options
        self.examples = examples
        self.planners = planners
        self.started = time.monotonic()
        self.deadline = self.started + 60.0 * options.budget_minutes
        self.worked = False  # whether this run has done one item of work (every run does at least one)
        self.domain_text = Path(options.domain).read_text(encoding="utf-8")
        self._check_identity()
        self.journal = LearnJournal(options.work / JOURNAL_NAME)

    def say(self, message: str) -> None:
        self.options.progress(message)

    def left(self) -> float:
        return self.deadline - time.monotonic()

    def check_budget(self, stage: str) -> None:
        """Stop where the budget is spent (a run that has done nothing yet does one item first)."""
        self.worked = True
        if self.left() <= 0:
            raise BudgetSpent(stage)

    def _check_identity(self) -> None:
        """Refuse a folder that learned other inputs; record this run's inputs in a new one."""
        identity = {
            "domain_sha256": hashlib.sha256(self.domain_text.encode("utf-8")).hexdigest(),
            "examples": [problem_key(e.task) for e in self.examples],
            "seed": self.options.seed,
            "problems": self.options.problems,
            "base": self.options.base,
            "walk_length": walk_length(self.examples),
        }
        path = self.options.work / IDENTITY_NAME
        if path.is_file():
            known = json.loads(path.read_text(encoding="utf-8"))
            for key, value in identity.items():
                if known.get(key) != value:
                    raise GideonError(
                        f"this model folder learned with another {key}; rerun with the inputs it had, "
                        f"or choose another --out",
                        file=str(path),
                    )
        else:
            atomic_write_json(path, identity)
        self.identity = identity

    def go(self) -> LearnReport:
        runs = len(self.journal.runs())
        self.journal.append(
            "run", run=runs + 1, command=self.options.command, budget_minutes=self.options.budget_minutes
        )
        stages = (
            ("examples", self.solve_examples),
            ("problems", self.draw_problems),
            ("dataset", self.build_dataset),
            ("training", self.train),
            ("evaluation", self.evaluate),
        )
        try:
            for name, stage in stages:
                if self.journal.stage_done(name) is None:
                    if self.worked and name != "evaluation":  # the card is written whatever is left
                        self.check_budget(name)
                    self.say(f"{name}: {self.left():.0f} s of the budget left")
                    self.journal.append("stage", stage=name, **stage())
                    if name == "training":  # recorded as done: its checkpoints will never be resumed
                        shutil.rmtree(Path(self.options.out) / CHECKPOINT_DIR, ignore_errors=True)
        except BudgetSpent as spent:
            self.journal.append("stopped", stage=spent.stage, reason="budget")
            self.say(f"the budget ended in the {spent.stage} stage; rerun the same command to continue")
            return self.report(spent.stage)
        return self.report("")

    # --- stages -----------------------------------------------------------------------------------

    def solve_examples(self) -> dict:
        stage_end = time.monotonic() + EXAMPLES_SHARE * max(0.0, self.left())
        done = self.journal.examples()
        for index, example in enumerate(self.examples):
            if index in done:
                continue
            if self.worked and time.monotonic() > stage_end:
                break
            limit = max(1.0, min(self.options.time_limit, stage_end - time.monotonic()))
            solution = solve(example.task, self.planners, limit)
            self.journal.append("example", index=index, file=str(example.path), **asdict(solution))
            self.say(f"example {index + 1}/{len(self.examples)} {example.path.name}: {solution.status}")
            self.check_budget("examples")
        tried = self.journal.examples()
        return {"tried": len(tried), "solved": sum(e["status"] == "solved" for e in tried.values())}

    def draw_problems(self) -> dict:
        stage_end = time.monotonic() + PROBLEMS_SHARE * max(0.0, self.left())
        profile = goal_profile(self.examples)
        seen = set(self.identity["examples"]) | {p["key"] for p in self.journal.problems() if p.get("key")}
        drawn = self.journal.problems()
        solved = sum(p["status"] == "solved" for p in drawn)
        index = len(drawn)
        while solved < self.options.problems and index < MAX_DRAWS_PER_PROBLEM * self.options.problems:
            if self.worked and time.monotonic() > stage_end:
                break
            entry = self._draw_one(index, profile, seen, stage_end)
            solved += entry["status"] == "solved"
            index += 1
            if index % 25 == 0 or entry["status"] == "solved" and solved % 25 == 0:
                self.say(f"problems: {solved} solved of {index} drawn")
            self.check_budget("problems")
        return {"drawn": index, "solved": solved}

    def _draw_one(self, index: int, profile, seen: set[str], stage_end: float) -> dict:
        """Draw, dedupe, solve and record problem ``index``; its journal line."""
        drawn = draw_problem(index, self.examples, profile, self.options.seed, self.identity["walk_length"])
        if drawn is None:
            return self.journal.append("problem", index=index, status="no-goal")
        task = parse_task(self.domain_text, drawn.text, problem_file=drawn.name)
        key = problem_key(task)
        if key in seen:
            return self.journal.append("problem", index=index, name=drawn.name, status="duplicate")
        seen.add(key)
        limit = max(1.0, min(self.options.problem_time_limit, stage_end - time.monotonic()))
        solution = solve(task, self.planners, limit)
        if solution.status == "solved":
            atomic_write_text(self.options.work / "problems" / f"{drawn.name}.pddl", drawn.text)
            atomic_write_text(self.options.work / "plans" / f"{drawn.name}.plan", solution.plan)
        fields = {"index": index, "name": drawn.name, "key": key, "example": drawn.example, "split": split_of(key)}
        return self.journal.append("problem", **fields, problem=drawn.text, **asdict(solution))

    def build_dataset(self) -> dict:
        """The Alpaca splits: every solved example in train, each drawn problem in the split its key gives."""
        name = self.examples[0].task.domain_name
        splits: dict[str, list[dict]] = {split: [] for split in SPLITS}
        for index, entry in sorted(self.journal.examples().items()):
            if entry["status"] == "solved":
                example = self.examples[index]
                key = self.identity["examples"][index]
                splits["train"].append(record(name, self.domain_text, example.task.problem_text, entry["plan"], key))
        for entry in self.journal.problems():
            if entry["status"] == "solved":
                item = record(name, self.domain_text, entry["problem"], entry["plan"], entry["key"])
                splits[entry["split"]].append(item)
        if not splits["train"]:
            raise GideonError(
                "no example or drawn problem was solved: there is nothing to train on", file=str(self.options.domain)
            )
        folder = self.options.work / DATASET_DIR
        sizes = {split: write_json_list(folder / f"{split}.json", items) for split, items in splits.items()}
        write_dataset_info(folder)
        self.worked = True
        self.say(f"dataset: {sizes['train']} train, {sizes['val']} val, {sizes['test']} test")
        return sizes

    def train(self) -> dict:
        reserve = EVALUATION_SHARE * max(0.0, self.left())
        records = int((self.journal.stage_done("dataset") or {}).get("train", 0))
        done = train_within(self.options, self.journal, time.monotonic() + max(0.0, self.left() - reserve), records)
        self.worked = True
        return done

    def evaluate(self) -> dict:
        test = [p for p in self.journal.problems() if p["status"] == "solved" and p["split"] == "test"]
        counts = evaluate_model(self.options, self.domain_text, test[: self.options.evaluate], self.deadline)
        write_card(self.options, self.journal, counts, self.planners)
        self.worked = True
        return counts

    def report(self, stopped_in: str) -> LearnReport:
        examples = self.journal.examples()
        dataset = self.journal.stage_done("dataset") or {}
        training = self.journal.stage_done("training") or {}
        evaluation = self.journal.stage_done("evaluation") or {}
        return LearnReport(
            out=Path(self.options.out),
            complete=not stopped_in,
            stopped_in=stopped_in,
            examples_solved=sum(e["status"] == "solved" for e in examples.values()),
            examples=len(self.examples),
            problems_solved=sum(p["status"] == "solved" for p in self.journal.problems()),
            dataset={s: dataset[s] for s in SPLITS if s in dataset},
            training_steps=int(training.get("steps", 0)),
            evaluation={k: evaluation[k] for k in ("planned", "solved", "valid") if k in evaluation},
        )


def split_of(key: str) -> str:
    """The split a drawn problem goes to, by its identity: a tenth to test, a tenth to val, the rest to train."""
    bucket = int(key[:8], 16) % 10
    return "test" if bucket == 0 else "val" if bucket == 1 else "train"
