"""The paper's model size on this CPU: LoRA training steps and state-mode planning at Qwen-2.5 1.5B's shape.

Usage (what produced bench/results/paper_size/)::

    python3 bench/paper_size.py --out runs/paper_size --results bench/results/paper_size --threads 2

No hub is reachable here, so the model is built, not downloaded: a randomly
initialised ``Qwen2ForCausalLM`` with Qwen-2.5 1.5B's exact architecture
(:data:`PAPER_SHAPE`: hidden 1536, 28 layers, 12 heads, 2 key-value heads,
intermediate 8960, vocabulary 151,936, tied embeddings) and a Qwen2-pipeline
byte-level BPE of exactly 151,936 tokens. Our planning data alone holds a few
thousand merges, so the BPE is trained (``gideon_cd.lm.tokenizer.train_tokenizer``,
PDDL names added as whole tokens) on the dataset's texts plus the Python standard
library's sources found on this machine (about 30 MB of code, which has merges to
spare); whatever the trainer still falls short of the target is filled with
special placeholder tokens (``<|reserved_N|>``, which no plan can contain, as
Qwen2.5's reserved ids), and the report says how many.

Then, each step a child process whose peak RSS is read from ``wait4``:

1. ``gideon-cd train --base <checkpoint> --lora --max-steps 3`` (stepwise prompts,
   batch 1, no validity runs, a train split of two problems and no val split, so
   the only evaluation is the Trainer's one sample): seconds per optimizer step
   from the training log's per-step times.
2. ``gideon-cd plan joint_bar <problem> --model <trained> --mode state --max-steps 5 --json``.
3. The same plan in-process, with the state constraint's time in each generation step
   (:func:`profile_plan`): planning tokens/s and the mask's share of generation time.

Weights are float32 (training loads checkpoints as float32 on CPU; bfloat16 would
halve the weights' memory but CPU bfloat16 matmuls are slower without AMX).
``--shape tiny`` runs the same steps on a small model and vocabulary, for trying
the script out.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import shutil
import subprocess
import sys
import time
from pathlib import Path

from common import ROOT, run_timed

# Qwen-2.5 1.5B's config.json, the architecture's numbers.
PAPER_SHAPE = {
    "hidden_size": 1536,
    "num_hidden_layers": 28,
    "num_attention_heads": 12,
    "num_key_value_heads": 2,
    "intermediate_size": 8960,
    "vocab_size": 151936,
    "max_position_embeddings": 32768,
    "rope_theta": 1000000.0,
    "rms_norm_eps": 1e-6,
    "tie_word_embeddings": True,
}
TINY_SHAPE = {
    **PAPER_SHAPE,
    "hidden_size": 64,
    "num_hidden_layers": 2,
    "num_attention_heads": 4,
    "intermediate_size": 128,
    "vocab_size": 8000,
}
SHAPES = {"paper": PAPER_SHAPE, "tiny": TINY_SHAPE}
RESERVED = "<|reserved_{}|>"


def _cli(*args: str) -> list[str]:
    return [sys.executable, "-m", "gideon_cd.cli", *args]


def run_child(cmd: list[str], threads: int, log: Path) -> dict:
    """Run ``cmd`` with ``threads`` torch threads; its wall and CPU time, peak RSS (GiB), exit status.

    CPU time (user + system) is given beside wall time because this machine is shared:
    with other jobs running, wall time counts the time spent waiting for a core.
    """
    env = {**os.environ, "OMP_NUM_THREADS": str(threads), "MKL_NUM_THREADS": str(threads)}
    run = run_timed(cmd, env, log)
    return {
        "command": " ".join(cmd[2:] if cmd[1] == "-m" else cmd),
        "wall_s": round(run["exit_s"], 1),
        "cpu_s": round(run["cpu_s"], 1),
        "load_average_after": os.getloadavg()[0],
        "peak_rss_gib": round(run["peak_rss_mb"] / 1024, 2),
        "exit_status": run["rc"],
        "log": str(log),
    }


# --- data and checkpoint ---------------------------------------------------------------------------


def make_data(out: Path, problems: int) -> Path:
    """Our pipeline's joint-bar dataset (reused if present), and a folder with two training problems only."""
    data = out / "data"
    if not (data / "dataset" / "train.json").is_file():
        cmd = ["pipeline", f"joint_bar={problems}", "--planner", "builtin", "--workers", "1", "--seed", "0"]
        with open(out / "pipeline.log", "w") as log:
            subprocess.run(_cli(*cmd, "--out", str(data), "--quiet"), cwd=ROOT, check=True, stdout=log)
    small = out / "data_two"
    small.mkdir(parents=True, exist_ok=True)
    records = json.loads((data / "dataset" / "train.json").read_text())
    (small / "train.json").write_text(json.dumps(records[:2], indent=1))
    return data / "dataset"


def corpus_texts(dataset: Path, corpus_mb: float) -> list[str]:
    """Texts to train the BPE on: the dataset's prompts and plans, then Python sources on this machine.

    The standard library's sources first, then installed packages' (``site-packages``),
    in path order, until ``corpus_mb`` megabytes of text.
    """
    from gideon_cd.lm.prompts import build_prompt, step_samples
    from gideon_cd.lm.training import load_dataset_dir, record_task
    from gideon_cd.pddl.plan_text import parse_plan

    texts = []
    for records in load_dataset_dir(dataset).values():
        for record in records:
            task = record_task(record)
            texts += [build_prompt(task, "gideon"), record["output"]]
            texts += [p + a for p, a in step_samples(task, parse_plan(record["output"]).actions)]
    stdlib = Path(os.__file__).parent
    paths = sorted(stdlib.rglob("*.py"), key=lambda path: ("site-packages" in path.parts, str(path)))
    budget = int(corpus_mb * 1e6) - sum(map(len, texts))
    for path in paths:
        if budget <= 0:
            break
        text = path.read_text(errors="replace")
        texts.append(text)
        budget -= len(text)
    return texts


def build_tokenizer(out: Path, dataset: Path, target: int, corpus_mb: float = 100.0) -> tuple[object, dict]:
    """A Qwen2-pipeline byte-level BPE of exactly ``target`` tokens (saved in OUT/tokenizer, reused), and its facts."""
    from tokenizers import AddedToken
    from transformers import AutoTokenizer

    from gideon_cd.lm.tokenizer import train_tokenizer, with_index_headroom
    from gideon_cd.lm.training import load_dataset_dir, pddl_names

    folder, info_path = out / "tokenizer", out / "tokenizer_info.json"
    if info_path.is_file():
        return AutoTokenizer.from_pretrained(folder), json.loads(info_path.read_text())
    began = time.perf_counter()
    names = pddl_names([r for records in load_dataset_dir(dataset).values() for r in records])
    added = 3 * len(with_index_headroom(names))  # bare, after a space, after "(": train_tokenizer's added names
    texts = corpus_texts(dataset, corpus_mb)
    tokenizer = train_tokenizer(texts, vocab_size=target - added, names=names)
    trained = len(tokenizer)
    short = target - trained
    if short > 0:
        tokenizer.add_special_tokens(
            {"additional_special_tokens": [AddedToken(RESERVED.format(i), special=True) for i in range(short)]}
        )
    tokenizer.save_pretrained(folder)
    info = {
        "tokens": len(tokenizer),
        "trained_tokens": trained,
        "reserved_fillers": max(short, 0),
        "corpus_texts": len(texts),
        "corpus_chars": sum(map(len, texts)),
        "train_s": round(time.perf_counter() - began, 1),
    }
    info_path.write_text(json.dumps(info, indent=2))
    return AutoTokenizer.from_pretrained(folder), info


def build_checkpoint(out: Path, dataset: Path, shape: dict, corpus_mb: float) -> dict:
    """The random-weight checkpoint folder (reused if present) and what went into it."""
    folder = out / "base"
    info_path = out / "base_info.json"
    if (folder / "model.safetensors").is_file() or (folder / "model.safetensors.index.json").is_file():
        return json.loads(info_path.read_text())
    import torch
    from transformers import Qwen2Config, Qwen2ForCausalLM

    tokenizer, tokenizer_info = build_tokenizer(out, dataset, shape["vocab_size"], corpus_mb)
    config = Qwen2Config(
        **shape,
        eos_token_id=tokenizer.eos_token_id,
        pad_token_id=tokenizer.pad_token_id,
        bos_token_id=None,
        use_cache=True,
    )
    torch.manual_seed(0)
    began = time.perf_counter()
    model = Qwen2ForCausalLM(config)
    init_s = time.perf_counter() - began
    began = time.perf_counter()
    model.save_pretrained(folder)
    tokenizer.save_pretrained(folder)
    info = {
        "parameters": sum(p.numel() for p in model.parameters()),
        "tokenizer": tokenizer_info,
        "init_s": round(init_s, 1),
        "save_s": round(time.perf_counter() - began, 1),
        "dtype": str(model.dtype),
    }
    info_path.write_text(json.dumps(info, indent=2))
    return info


# --- measurements -------------------------------------------------------------------------------


def step_seconds(model_dir: Path) -> list[float]:
    """Seconds between consecutive optimizer steps' log entries (the first from the training start)."""
    events = [json.loads(line) for line in (model_dir / "training_log.jsonl").read_text().splitlines()]
    start = next(e["time"] for e in events if e["event"] == "data")
    times = [e["time"] for e in events if e["event"] == "log" and "loss" in e]
    return [round(b - a, 1) for a, b in zip([start, *times], times)]


def profile_plan(model_dir: Path, problem: Path, max_steps: int, threads: int) -> dict:
    """State-mode planning in this process, with the state constraint's time in each generation step.

    A forward hook on the model marks the end of each forward pass, and a logits processor passed to
    ``plan()`` (which puts it after the state constraint) marks the constraint's end: the time between
    is the constraint's, and transformers' copy of the step's logits.
    """
    import torch
    from transformers import LogitsProcessor

    from gideon_cd.decoding.vocab import vocab_index
    from gideon_cd.lm.loading import load_model
    from gideon_cd.lm.planning import plan
    from gideon_cd.resources import domain_path

    torch.set_num_threads(threads)
    began = time.perf_counter()
    loaded = load_model(str(model_dir))
    load_s = time.perf_counter() - began
    began = time.perf_counter()
    prefixes = vocab_index(loaded.tokenizer).prefixes  # built once per tokenizer (cached), outside generation
    index_s = time.perf_counter() - began
    forward_ends: list[float] = []
    mask_times: list[float] = []

    class AfterConstraint(LogitsProcessor):
        def __call__(self, input_ids, scores):
            mask_times.append(time.perf_counter() - forward_ends[-1])
            return scores

    hook = loaded.model.register_forward_hook(lambda *_: forward_ends.append(time.perf_counter()))
    try:
        after = [AfterConstraint()]
        result = plan(domain_path("joint_bar"), problem, loaded, "state", max_steps=max_steps, logits_processor=after)
    finally:
        hook.remove()
    mask_s = sum(mask_times)
    return {
        "load_s": round(load_s, 1),
        "vocab_index_build_s": round(index_s, 2),
        "vocab_prefixes": len(prefixes),
        "status": str(result.status),
        "actions": [str(a) for a in result.actions],
        "tokens_generated": result.tokens_generated,
        "plan_s": round(result.total_time_s, 2),
        "tokens_per_s": round(result.tokens_generated / result.total_time_s, 2),
        "mask_calls": len(mask_times),
        "mask_s": round(mask_s, 3),
        "mask_ms_per_token": round(1000 * mask_s / max(len(mask_times), 1), 2),
        "mask_share": round(mask_s / result.total_time_s, 4),
    }


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--out", type=Path, default=ROOT / "runs" / "paper_size")
    parser.add_argument("--results", type=Path, help="folder for results.json and results.md")
    parser.add_argument("--shape", choices=SHAPES, default="paper")
    parser.add_argument("--problems", type=int, default=10, help="joint-bar problems for the dataset")
    parser.add_argument("--train-steps", type=int, default=3)
    parser.add_argument("--plan-steps", type=int, default=5)
    parser.add_argument("--threads", type=int, default=2)
    parser.add_argument("--corpus-mb", type=float, default=100.0, help="BPE training text, megabytes (default 100)")
    parser.add_argument("--tokenizer-only", action="store_true", help="build the dataset and tokenizer, then stop")
    parser.add_argument("--profile", nargs=3, metavar=("MODEL", "PROBLEM", "OUT"), help=argparse.SUPPRESS)
    args = parser.parse_args(argv)
    if args.profile:  # the child process of step 3
        model_dir, problem, out = args.profile
        Path(out).write_text(json.dumps(profile_plan(Path(model_dir), Path(problem), args.plan_steps, args.threads)))
        return
    out = args.out
    out.mkdir(parents=True, exist_ok=True)
    load_at_start = os.getloadavg()[0]
    dataset = make_data(out, args.problems)
    if args.tokenizer_only:
        print(json.dumps(build_tokenizer(out, dataset, SHAPES[args.shape]["vocab_size"], args.corpus_mb)[1], indent=2))
        return
    began = time.perf_counter()
    checkpoint = build_checkpoint(out, dataset, SHAPES[args.shape], args.corpus_mb)
    checkpoint["build_s_this_run"] = round(time.perf_counter() - began, 1)
    trained = out / "trained"
    shutil.rmtree(trained, ignore_errors=True)
    train_cmd = _cli(
        "train", "--data", str(out / "data_two"), "--base", str(out / "base"), "--lora", "--out", str(trained),
        "--max-steps", str(args.train_steps), "--prompt-format", "step", "--batch-size", "1", "--grad-accum", "1",
        "--validity-modes", "", "--logging-steps", "1", "--threads", str(args.threads), "--cutoff", "4096",
    )  # fmt: skip
    train = run_child(train_cmd, args.threads, out / "train.log")
    if train["exit_status"] == 0:
        train["step_s"] = step_seconds(trained)
    problem = ROOT / "domains" / "joint_bar" / "examples" / "problem_00001.pddl"
    plan_cmd = _cli(
        "plan", "joint_bar", str(problem), "--model", str(trained), "--mode", "state",
        "--max-steps", str(args.plan_steps), "--json",
    )  # fmt: skip
    planned = run_child(plan_cmd, args.threads, out / "plan.log")
    planned["result"] = _last_json(out / "plan.log")
    profile_out = out / "profile.json"
    profile_cmd = [
        sys.executable, str(Path(__file__).resolve()), "--threads", str(args.threads),
        "--plan-steps", str(args.plan_steps), "--profile", str(trained), str(problem), str(profile_out),
    ]  # fmt: skip
    profiled = run_child(profile_cmd, args.threads, out / "profile.log")
    if profiled["exit_status"] == 0:
        profiled.update(json.loads(profile_out.read_text()))
    report = {
        "shape": args.shape,
        "architecture": SHAPES[args.shape],
        "machine": {
            "cpu_threads": args.threads,
            "cores": os.cpu_count(),
            "load_average_at_start": load_at_start,
            "python": platform.python_version(),
        },
        "versions": _versions(),
        "checkpoint": checkpoint,
        "train": train,
        "plan_cli": planned,
        "plan_profiled": profiled,
    }
    print(json.dumps(report, indent=2))
    if args.results:
        args.results.mkdir(parents=True, exist_ok=True)
        (args.results / "results.json").write_text(json.dumps(report, indent=2) + "\n")


def _last_json(log: Path) -> dict | None:
    for line in reversed(log.read_text().splitlines()):
        if line.startswith("{"):
            try:
                return json.loads(line)
            except json.JSONDecodeError:
                continue
    return None


def _versions() -> dict:
    import tokenizers
    import torch
    import transformers

    try:
        import peft

        peft_version = peft.__version__
    except ImportError:
        peft_version = None
    return {
        "torch": torch.__version__,
        "transformers": transformers.__version__,
        "tokenizers": tokenizers.__version__,
        "peft": peft_version,
    }


if __name__ == "__main__":
    main()
