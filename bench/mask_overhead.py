"""Cost of the decoding constraints: throughput against free mode, per-token mask time, state update, trie build.

Usage (what produced bench/results/mask_overhead/)::

    python3 bench/mask_overhead.py --out bench/results/mask_overhead --repeat 3

One random-weight Qwen2 model per vocabulary, the same problems (the bundled
examples and generated ones, both domains) and the same sampling settings for
every mode, interleaved per problem (the order rotated) so machine load hits all
modes alike. Two vocabularies: the small byte-level BPE the tests use, and the
same tokenizer extended with added tokens to >= 150,000 entries (Qwen2.5 has
151,646), whose index build time and memory are measured too.

Throughput is generated tokens over ``generate`` wall time, for each of
``--repeat`` passes over all problems and modes; the table gives the median
pass and its ratio to free mode's median pass from the same run (free mode is
made to run the full token budget: it could stop at an EOS, and tokens late in a
sequence cost more than early ones). Target (issue 12): state mode >= 95 % of
free mode at both vocabularies, median of 3. Per-token mask time is the wall time
of the mode's logits processors in each ``generate`` step; the state update is
the time to expand one plan node (successor generation, successor states, loop
check, continuation trie). Mode ``floor`` is not a decoding mode: the state
processor's mask writer with a fixed set of allowed ids and no plan tracking, so
its mask time is what writing the mask alone costs inside ``generate`` (caches
cold after each forward pass), and state minus floor is the cost of following
the plan.
"""

from __future__ import annotations

import argparse
import random
import statistics
import sys
import time
import tracemalloc
from pathlib import Path

from common import RESULTS, percentile, tiny_models, write_results

MODES = ("free", "grammar", "state", "floor")  # floor: state mode's mask writer alone (fixed ids, no tracking)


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


class FloorMask:
    """The state processor's mask writer with a fixed allowed set: no row tracking, no trie walk.

    Its time is the floor of writing the mask inside ``generate`` on this machine, where
    every step starts with caches cold from the forward pass; state mode minus floor is
    what following the plan costs.
    """

    def __init__(self, tokenizer) -> None:
        import numpy as np

        from gideon_cd.decoding.vocab import vocab_index

        chars = set("abcdefghijklmnopqrstuvwxyz0123456789_-() \n")
        texts = vocab_index(tokenizer).texts
        self.fixed = np.array([i for i, t in enumerate(texts) if t is not None and len(t) == 1 and t in chars])

    def __call__(self, input_ids, scores):
        from gideon_cd.decoding.state import masked_scores

        return masked_scores(scores, [self.fixed] * scores.shape[0])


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
    """The vocabulary index as the state processor needs it: token texts, sorted array and prefix table."""
    from gideon_cd.decoding.vocab import VocabIndex

    def build():
        index = VocabIndex.build(tokenizer)
        _ = index.prefixes
        return index

    index, seconds, held, peak = _timed_build(build)
    return {
        "vocab": len(tokenizer),
        "distinct_texts": len(index.strings),
        "prefixes": len(index.prefixes),
        "build_s": seconds,
        "held_mb": held,
        "peak_mb": peak,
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


def processors_for(mode: str, loaded, sim, prompt_length: int) -> list:
    from gideon_cd.decoding.modes import make_processors

    if mode == "floor":
        return [FloorMask(loaded.tokenizer)]
    return make_processors(mode, loaded, sim, prompt_length=prompt_length, max_steps=10**6)


def generate_once(model, tokenizer, enc, timed: Timed, mode: str, tokens: int, seed: int) -> tuple[int, float, float]:
    """Tokens generated, wall seconds and CPU seconds (the process, all threads) of one sampled ``generate`` call."""
    import torch

    torch.manual_seed(seed)
    start, cpu_start = time.perf_counter(), time.process_time()
    with torch.inference_mode():
        out = model.generate(
            **enc,
            logits_processor=[timed],
            do_sample=True,
            temperature=1.0,
            top_k=0,
            max_new_tokens=tokens,
            # free mode may stop at EOS, and shorter sequences make cheaper tokens; it runs
            # the same number of tokens as state mode (which never stops early here)
            min_new_tokens=tokens if mode == "free" else 0,
            pad_token_id=tokenizer.pad_token_id,
            eos_token_id=tokenizer.eos_token_id,
        )
    return out.shape[1] - enc["input_ids"].shape[1], time.perf_counter() - start, time.process_time() - cpu_start


def one_pass(loaded, tasks, new_tokens: int, seed: int, stats: dict, expand: dict | None) -> None:
    """Every problem in every mode once; adds each mode's tokens, seconds and mask times to ``stats``."""
    from gideon_cd.lm.planning import prompt_for
    from gideon_cd.pddl.simulator import Simulator

    model, tokenizer = loaded.model, loaded.tokenizer
    for index, (domain, task) in enumerate(tasks):
        sim = Simulator(task)
        enc = tokenizer(prompt_for(task, loaded.prompt_format), return_tensors="pt")
        order = MODES[index % len(MODES) :] + MODES[: index % len(MODES)]  # rotate: no mode always runs first
        for mode in order:
            processors = processors_for(mode, loaded, sim, enc["input_ids"].shape[1])
            if mode == "state" and expand is not None:
                processors[0].trees[0].expand_times = expand.setdefault(domain, [])
            timed = Timed(processors)
            tokens, seconds, cpu_seconds = generate_once(model, tokenizer, enc, timed, mode, new_tokens, seed + index)
            stats[mode]["tokens"] += tokens
            stats[mode]["seconds"] += seconds
            stats[mode]["cpu_seconds"] += cpu_seconds
            stats[mode]["mask"] += timed.times[1:]  # the first call also builds per-generation state


def run_vocab(label: str, model, tokenizer, tasks, new_tokens: int, seed: int, repeat: int) -> dict:
    from gideon_cd.lm.loading import load_model

    loaded = load_model((model, tokenizer))
    passes, masks = [], {m: [] for m in MODES}
    expand: dict[str, list[float]] = {}
    for k in range(repeat):
        stats = {m: {"mask": [], "tokens": 0, "seconds": 0.0, "cpu_seconds": 0.0} for m in MODES}
        one_pass(loaded, tasks, new_tokens, seed, stats, expand if k == 0 else None)
        passes.append({m: _rates(v) for m, v in stats.items()})
        for m in MODES:
            masks[m] += stats[m]["mask"]
    result: dict = {"vocab": len(tokenizer), "label": label, "passes": passes, "modes": {}}
    free_rate = statistics.median(p["free"]["tokens_per_s"] for p in passes)
    free_cpu_rate = statistics.median(p["free"]["tokens_per_cpu_s"] for p in passes)
    for mode in MODES:
        rates = [p[mode]["tokens_per_s"] for p in passes]
        cpu_rates = [p[mode]["tokens_per_cpu_s"] for p in passes]
        result["modes"][mode] = {
            "tokens": passes[0][mode]["tokens"],
            "tokens_per_s": statistics.median(rates),
            "tokens_per_s_passes": rates,
            "ratio_to_free": statistics.median(rates) / free_rate,
            "ratio_to_free_passes": [p[mode]["tokens_per_s"] / p["free"]["tokens_per_s"] for p in passes],
            "tokens_per_cpu_s": statistics.median(cpu_rates),
            "ratio_to_free_cpu": statistics.median(cpu_rates) / free_cpu_rate,
            "mask_median_us": statistics.median(masks[mode]) * 1e6 if masks[mode] else 0.0,
            "mask_p99_us": percentile(masks[mode], 99) * 1e6 if masks[mode] else 0.0,
        }
    result["fill_floor_median_us"] = fill_floor_us(len(tokenizer))
    result["state_update_ms"] = {
        d: {"median": statistics.median(v) * 1e3, "p99": percentile(v, 99) * 1e3, "nodes": len(v)}
        for d, v in expand.items()
        if v
    }
    return result


def _rates(stats: dict) -> dict:
    return {
        "tokens": stats["tokens"],
        "tokens_per_s": stats["tokens"] / stats["seconds"],
        "tokens_per_cpu_s": stats["tokens"] / stats["cpu_seconds"],
    }


def fill_floor_us(width: int) -> float:
    """The O(vocab) floor every mask pays: writing -inf over one row of logits, in a hot loop (median µs)."""
    import torch

    scores = torch.zeros(1, width)
    fills = []
    for _ in range(200):
        start = time.perf_counter()
        scores.fill_(float("-inf"))
        fills.append(time.perf_counter() - start)
    return statistics.median(fills) * 1e6


def render(results: dict) -> str:
    """The markdown tables of ``results``."""
    lines = [
        f"{results['settings']['repeat']} passes over {results['problems']} problems, "
        f"{results['settings']['new_tokens']} tokens each; tokens/s is the median pass, "
        "vs free its ratio to free mode's median pass (per-pass ratios in brackets); vs free, CPU: the same "
        "ratio in tokens per CPU-second of the process, which other processes on the machine do not slow",
        "",
        "| vocab | mode | tokens a pass | tokens/s | vs free | vs free, CPU | mask median µs | mask p99 µs |",
        "|---|---|---|---|---|---|---|---|",
    ]
    for run in results["runs"]:
        for mode, m in run["modes"].items():
            per_pass = ", ".join(f"{r:.2f}" for r in m["ratio_to_free_passes"])
            lines.append(
                f"| {run['vocab']} | {mode} | {m['tokens']} | {m['tokens_per_s']:.1f} | {m['ratio_to_free']:.2f} "
                f"({per_pass}) | {m['ratio_to_free_cpu']:.2f} | {m['mask_median_us']:.1f} | {m['mask_p99_us']:.1f} |"
            )
    lines += [""] + [
        f"vocab {run['vocab']}: filling one row of logits with -inf takes {run['fill_floor_median_us']:.1f} µs "
        f"(median) in a hot loop; the mask writer alone (mode floor) takes "
        f"{run['modes']['floor']['mask_median_us']:.1f} µs a token inside generate; state mode's median is "
        f"{run['modes']['state']['mask_median_us'] - run['modes']['floor']['mask_median_us']:.1f} µs above it"
        for run in results["runs"]
    ]
    lines += ["", "| vocab | domain | state update median ms | p99 ms | nodes |", "|---|---|---|---|---|"]
    for run in results["runs"]:
        for domain, s in run["state_update_ms"].items():
            lines.append(f"| {run['vocab']} | {domain} | {s['median']:.3f} | {s['p99']:.3f} | {s['nodes']} |")
    t = results["trie"]
    lines += [
        "",
        f"vocabulary index of {t['vocab']} tokens ({t['distinct_texts']} distinct texts, {t['prefixes']} prefixes; "
        f"token texts, sorted array and prefix table): built in {t['build_s']:.2f} s, {t['held_mb']:.1f} MB held, "
        f"{t['peak_mb']:.1f} MB peak while building",
    ]
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--out", type=Path, default=RESULTS / "mask_overhead")
    parser.add_argument("--problems", type=int, default=5, help="problems per domain (default 5)")
    parser.add_argument("--new-tokens", type=int, default=200, help="tokens generated per problem and mode")
    parser.add_argument("--large-vocab", type=int, default=150_000)
    parser.add_argument("--hidden", type=int, default=64, help="hidden size of the random model")
    parser.add_argument("--threads", type=int, default=1)
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--repeat", type=int, default=3, help="passes over all problems and modes (default 3)")
    args = parser.parse_args(argv)

    import torch

    models = tiny_models()
    build_model, build_tokenizer = models.build_model, models.build_tokenizer
    torch.set_num_threads(args.threads)
    tasks = problems(args.problems, args.seed)
    results: dict = {"settings": vars(args) | {"out": str(args.out)}, "problems": len(tasks), "runs": []}
    small = build_tokenizer("byte_bpe", extra_tokens=(")\n(",))
    large = extend_vocab(build_tokenizer("byte_bpe", extra_tokens=(")\n(",)), args.large_vocab, args.seed)
    results["trie"] = trie_build(large)
    for label, tok in (("small", small), ("large", large)):
        model = build_model(tok, seed=args.seed, hidden=args.hidden)
        results["runs"].append(run_vocab(label, model, tok, tasks, args.new_tokens, args.seed, args.repeat))
    table = render(results)
    print(table)
    write_results(args.out, {"results.json": results, "table.md": table + "\n"})
    return 0


if __name__ == "__main__":
    sys.exit(main())
