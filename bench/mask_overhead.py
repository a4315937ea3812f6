"""Cost of the decoding constraints: per-token mask time, state update per action, throughput, trie build.

Usage (what produced bench/results/mask_overhead/)::

    python3 bench/mask_overhead.py --out bench/results/mask_overhead

One run, one random-weight Qwen2 model per vocabulary, the same problems (the
bundled examples and generated ones, both domains) and the same sampling
settings for the three modes, interleaved per problem so machine load hits all
modes alike. Two vocabularies: the small byte-level BPE the tests use, and the
same tokenizer extended with added tokens to >= 150,000 entries (Qwen2.5 has
151,646), whose trie build time and memory are measured too. Per-token mask
time is the wall time of the mode's logits processors in each ``generate``
step; the state update is the time to expand one plan node (successor
generation, successor states, loop check, continuation trie). Throughput is
generated tokens over ``generate`` wall time; state mode is reported as a ratio
of free mode from the same run, free mode made to run the full token budget (it
could stop at an EOS, and tokens late in a sequence cost more than early ones).
Targets (issue 4): median mask <= 50 us/token, state update <= 1 ms/action on
joint_bar, state throughput >= 90% of free, trie of a 150k vocabulary built in
< 2 s and held in < 200 MB. Mode ``state-python`` is state mode with the
compiled inner loops switched off (``use_native=False``): the baseline for what
the compiled module buys, measured in the same run. Mode ``floor`` is not a
decoding mode: the state processor's own masking code with a fixed set of
allowed ids and no plan tracking or trie walk, so its mask time is what masking
alone costs inside ``generate`` on this machine (caches cold after each forward
pass), and state minus floor is the cost of following the plan.
"""

from __future__ import annotations

import argparse
import json
import random
import statistics
import sys
import time
import tracemalloc
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

# floor: state mode's masking alone (fixed ids, no tracking); state-python: state mode without the compiled module
MODES = ("free", "grammar", "state", "state-python", "floor")


def _pct(values: list[float], q: float) -> float:
    if not values:
        return float("nan")
    ordered = sorted(values)
    return ordered[min(len(ordered) - 1, int(q * len(ordered)))]


class Timed:
    """Wraps logits processors and records the wall time of each call."""

    def __init__(self, processors: list) -> None:
        self.processors = processors
        self.times: list[float] = []

    def __call__(self, input_ids, scores):
        start = time.perf_counter()
        for proc in self.processors:
            scores = proc(input_ids, scores)
        self.times.append(time.perf_counter() - start)
        return scores


def floor_mask(tokenizer, sim):
    """The state processor with its row tracking and trie walk replaced by a fixed allowed set.

    It masks with exactly the processor's own code (in place below 32,768 tokens, into
    its kept buffer above), so its time is the floor of that masking inside ``generate``
    on this machine, where every step starts with caches cold from the forward pass;
    state mode minus floor is what tracking the plan and walking the trie cost.
    """
    from gideon_cd.decoding.state import AllowedIds, Cursor, StateConstraintProcessor

    class FloorMask(StateConstraintProcessor):
        def __init__(self) -> None:
            super().__init__(tokenizer, sim)
            texts = self.vocab.texts
            chars = set("abcdefghijklmnopqrstuvwxyz0123456789_-() \n")
            fixed = [i for i, t in enumerate(texts) if t is not None and len(t) == 1 and t in chars]
            self.fixed = AllowedIds.of(fixed)
            root = self.trees[0].root
            self.cursor = Cursor(root, root.trie)

        def _cursors(self, input_ids):
            return [self.cursor] * input_ids.shape[0]

        def _allowed_ids(self, cursor):
            return self.fixed

        def _compiled_step(self, input_ids, scores, buffer):
            return False  # the one-call step follows the plan; floor masks its fixed ids only

    return FloorMask()


def extend_vocab(tokenizer, size: int, seed: int = 0):
    """Add ordinary tokens until ``len(tokenizer) >= size``: BPE-like ASCII pieces, many in plan characters."""
    rng = random.Random(seed)
    alphabet = "abcdefghijklmnopqrstuvwxyz0123456789_-() \n"
    existing = set(tokenizer.get_vocab())
    extra: set[str] = set()
    while len(existing) + len(extra) < size:
        length = rng.randint(2, 10)
        piece = "".join(rng.choice(alphabet) for _ in range(length))
        if rng.random() < 0.3:
            piece = " " + piece.strip()
        if piece.strip() and piece not in existing:
            extra.add(piece)
    tokenizer.add_tokens(sorted(extra))
    return tokenizer


def _timed_build(build) -> tuple[object, float, float, float]:
    """``build()``'s result, seconds (timed alone: tracemalloc slows every allocation), held and peak MB."""
    start = time.perf_counter()
    result = build()
    seconds = time.perf_counter() - start
    del result
    tracemalloc.start()
    result = build()
    current, peak = tracemalloc.get_traced_memory()
    tracemalloc.stop()
    return result, seconds, current / 2**20, peak / 2**20


def trie_build(tokenizer) -> dict:
    """The vocabulary index as the processor builds it (compiled trie), and the pure-Python prefix table.

    The compiled trie's arrays come from Python's raw allocator, so tracemalloc counts them.
    """
    from gideon_cd.decoding.vocab import VocabIndex, _prefix_table

    index, seconds, held, peak = _timed_build(lambda: VocabIndex.build(tokenizer))
    _, table_s, table_held, table_peak = _timed_build(lambda: _prefix_table(index.strings, index.ids))
    return {
        "vocab": len(tokenizer),
        "distinct_texts": len(index.strings),
        "compiled": index.compiled_trie() is not None,
        "build_s": seconds,
        "held_mb": held,
        "peak_mb": peak,
        "python_table_build_s": table_s,
        "python_table_held_mb": table_held,
        "python_table_peak_mb": table_peak,
    }


def problems(per_domain: int, seed: int):
    from gideon_cd.data.generator import generate_problems
    from gideon_cd.pddl.task import parse_task
    from gideon_cd.resources import bundled_domains, domain_path, domains_dir, dpgc_dir

    out = []
    for name in bundled_domains():
        domain = domain_path(name)
        texts = [p.read_text() for p in sorted((domains_dir() / name / "examples").glob("*.pddl"))]
        config = dpgc_dir() / f"{name}.json"
        if config.is_file():
            texts += [g.text for g in generate_problems(domain, config, max(0, per_domain - len(texts)), seed=seed)]
        out += [(name, parse_task(domain.read_text(), t)) for t in texts[:per_domain]]
    return out


def run_vocab(label: str, model, tokenizer, tasks, new_tokens: int, seed: int) -> dict:
    import torch

    from gideon_cd.decoding.modes import make_processors
    from gideon_cd.decoding.state import StateConstraintProcessor
    from gideon_cd.decoding.vocab import vocab_index
    from gideon_cd.lm.loading import load_model
    from gideon_cd.lm.planning import prompt_for
    from gideon_cd.pddl.simulator import Simulator

    loaded = load_model((model, tokenizer))
    _ = vocab_index(tokenizer).prefixes  # the pure-Python table, built now rather than inside a timed generate
    stats = {m: {"mask": [], "tokens": 0, "seconds": 0.0} for m in MODES}
    expand: dict[str, list[float]] = {}
    for index, (domain, task) in enumerate(tasks):
        sim = Simulator(task)
        enc = tokenizer(prompt_for(task, loaded.prompt_format), return_tensors="pt")
        order = MODES[index % len(MODES) :] + MODES[: index % len(MODES)]  # rotate: no mode always runs first
        for mode in order:
            prompt_length = enc["input_ids"].shape[1]
            if mode == "floor":
                processors = [floor_mask(tokenizer, sim)]
            elif mode == "state-python":
                processors = [
                    StateConstraintProcessor(
                        tokenizer, sim, prompt_length=prompt_length, max_steps=10**6, use_native=False
                    )
                ]
            else:
                processors = make_processors(mode, loaded, sim, prompt_length=prompt_length, max_steps=10**6)
            if mode == "state":
                processors[0].trees[0].expand_times = expand.setdefault(domain, [])
            timed = Timed(processors)
            torch.manual_seed(seed + index)
            start = time.perf_counter()
            with torch.inference_mode():
                out = model.generate(
                    **enc,
                    logits_processor=[timed],
                    do_sample=True,
                    temperature=1.0,
                    top_k=0,
                    max_new_tokens=new_tokens,
                    # free mode may stop at EOS, and shorter sequences make cheaper tokens; it runs
                    # the same number of tokens as state mode (which never stops early here)
                    min_new_tokens=new_tokens if mode == "free" else 0,
                    pad_token_id=tokenizer.pad_token_id,
                    eos_token_id=tokenizer.eos_token_id,
                )
            stats[mode]["seconds"] += time.perf_counter() - start
            stats[mode]["tokens"] += out.shape[1] - enc["input_ids"].shape[1]
            stats[mode]["mask"] += timed.times[1:]  # the first call also builds per-generation state
    result: dict = {"vocab": len(tokenizer), "label": label, "modes": {}}
    free_rate = stats["free"]["tokens"] / stats["free"]["seconds"]
    for mode in MODES:
        s = stats[mode]
        rate = s["tokens"] / s["seconds"]
        result["modes"][mode] = {
            "tokens": s["tokens"],
            "tokens_per_s": rate,
            "ratio_to_free": rate / free_rate,
            "mask_median_us": statistics.median(s["mask"]) * 1e6 if s["mask"] else 0.0,
            "mask_p99_us": _pct(s["mask"], 0.99) * 1e6 if s["mask"] else 0.0,
        }
    scores = torch.zeros(1, len(tokenizer))
    fills = []
    for _ in range(200):  # the O(vocab) floor every mask pays: writing -inf over one row of logits
        start = time.perf_counter()
        scores.fill_(float("-inf"))
        fills.append(time.perf_counter() - start)
    result["fill_floor_median_us"] = statistics.median(fills) * 1e6
    result["state_update_ms"] = {
        d: {"median": statistics.median(v) * 1e3, "p99": _pct(v, 0.99) * 1e3, "nodes": len(v)}
        for d, v in expand.items()
        if v
    }
    return result


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--out", type=Path, default=ROOT / "bench" / "results" / "mask_overhead")
    parser.add_argument("--problems", type=int, default=5, help="problems per domain (default 5)")
    parser.add_argument("--new-tokens", type=int, default=200, help="tokens generated per problem and mode")
    parser.add_argument("--large-vocab", type=int, default=150_000)
    parser.add_argument("--hidden", type=int, default=64, help="hidden size of the random model")
    parser.add_argument("--threads", type=int, default=1)
    parser.add_argument("--seed", type=int, default=0)
    args = parser.parse_args(argv)

    import torch

    from tests.helpers.tiny_models import build_model, build_tokenizer

    torch.set_num_threads(args.threads)
    tasks = problems(args.problems, args.seed)
    results: dict = {"settings": vars(args) | {"out": str(args.out)}, "runs": []}
    small = build_tokenizer("byte_bpe", extra_tokens=(")\n(",))
    large = extend_vocab(build_tokenizer("byte_bpe", extra_tokens=(")\n(",)), args.large_vocab, args.seed)
    results["trie"] = trie_build(large)
    for label, tok in (("small", small), ("large", large)):
        model = build_model(tok, seed=args.seed, hidden=args.hidden)
        results["runs"].append(run_vocab(label, model, tok, tasks, args.new_tokens, args.seed))

    lines = [
        "| vocab | mode | tokens | tokens/s | vs free | mask median µs | mask p99 µs |",
        "|---|---|---|---|---|---|---|",
    ]
    for run in results["runs"]:
        for mode, m in run["modes"].items():
            lines.append(
                f"| {run['vocab']} | {mode} | {m['tokens']} | {m['tokens_per_s']:.1f} | {m['ratio_to_free']:.2f} "
                f"| {m['mask_median_us']:.1f} | {m['mask_p99_us']:.1f} |"
            )
    lines += [""] + [
        f"vocab {run['vocab']}: filling one row of logits with -inf takes {run['fill_floor_median_us']:.1f} µs "
        f"(median) in a hot loop; state mode's masking alone (mode floor) takes "
        f"{run['modes']['floor']['mask_median_us']:.1f} µs inside generate; state mode's median is "
        f"{run['modes']['state']['mask_median_us'] - run['modes']['floor']['mask_median_us']:.1f} µs above it"
        for run in results["runs"]
    ]
    lines += ["", "| vocab | domain | state update median ms | p99 ms | nodes |", "|---|---|---|---|---|"]
    for run in results["runs"]:
        for domain, s in run["state_update_ms"].items():
            lines.append(f"| {run['vocab']} | {domain} | {s['median']:.3f} | {s['p99']:.3f} | {s['nodes']} |")
    t = results["trie"]
    kind = "compiled trie" if t["compiled"] else "prefix table (no compiled module)"
    lines += [
        "",
        f"vocabulary index of {t['vocab']} tokens ({t['distinct_texts']} distinct texts, {kind}): built in "
        f"{t['build_s']:.2f} s, {t['held_mb']:.1f} MB held, {t['peak_mb']:.1f} MB peak while building; "
        f"the pure-Python prefix table (built only for state-python): {t['python_table_build_s']:.2f} s, "
        f"{t['python_table_held_mb']:.1f} MB held, {t['python_table_peak_mb']:.1f} MB peak",
    ]
    table = "\n".join(lines)
    print(table)
    args.out.mkdir(parents=True, exist_ok=True)
    tmp = args.out / "results.json.tmp"
    tmp.write_text(json.dumps(results, indent=2) + "\n")
    tmp.replace(args.out / "results.json")
    (args.out / "table.md").write_text(table + "\n")
    return 0


if __name__ == "__main__":
    sys.exit(main())
