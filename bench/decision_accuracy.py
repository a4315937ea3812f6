"""How well models choose the teacher's next action where state mode lets them choose.

    python3 bench/decision_accuracy.py --data runs/jb/dataset --records 40 runs/jb/plain600 runs/jb/cl600 \
        --out bench/results/constrained_loss/joint_bar_600.json

For the first ``--records`` val problems of a dataset (in canonical names, as training saw
them), every state on the teacher's plan is a decision. Under the state constraint's mask
(the same allowed sets ``--constrained-loss`` trains on, loop avoidance off) it reports per
model the cross-entropy per answer token and how often the argmax at every answer position is
the teacher's token, i.e. greedy state mode would take the teacher's action there (in all and
by the teacher's action name, to tell which choices a model has not learned), and the mean
probability it gives the teacher's first answer token by that name: a model that answers
with the names' base rates whatever the state gives each name about the same probability
wherever it is allowed. This is the finer measure for models too young to finish plans;
validity is measured by planning.
A model's prompt format (``step``, ``helpful``, ...) comes from its config. (At commit a30bbaa,
2026-12-24, and before, ``DIR:objects``, ``DIR:arity`` and ``DIR:can`` named models trained on
``bench/blocksworld_teacher.py``'s experimental prompts, which are retired.)
"""

from __future__ import annotations

import argparse
from pathlib import Path

from common import markdown_table


def measure(model_dir: str, records: list[dict], batch_size: int = 32) -> dict:
    import torch
    from transformers import AutoModelForCausalLM, AutoTokenizer

    from gideon_cd.lm.loading import describe_gideon_config
    from gideon_cd.lm.training import (
        PadCollator,
        allowed_answer_scores,
        attach_allowed,
        encode_split,
        record_roots,
        record_samples,
    )
    from gideon_cd.pddl.plan_text import parse_plan

    tokenizer = AutoTokenizer.from_pretrained(model_dir)
    model = AutoModelForCausalLM.from_pretrained(model_dir).eval()
    fmt = describe_gideon_config(model, tokenizer, model_dir, "cpu").prompt_format  # stepwise: step or helpful
    prompts, answers, _ = record_samples(records, fmt)
    split = encode_split(tokenizer, prompts, answers, 10**6)
    attach_allowed(tokenizer, split, record_roots(records, fmt))
    collate = PadCollator(tokenizer.pad_token_id, model.config.vocab_size)
    loss, tokens, right = 0.0, 0, 0
    by_action: dict[str, list[int]] = {}  # the teacher's action name -> [taken, decisions]
    first_p: dict[str, float] = {}  # the teacher's action name -> summed probability of its first answer token
    for start in range(0, len(split.samples), batch_size):
        samples = split.samples[start : start + batch_size]
        batch = collate(samples)
        with torch.inference_mode():
            logits = model(input_ids=batch["input_ids"], attention_mask=batch["attention_mask"]).logits
        scores, targets = allowed_answer_scores(
            logits, batch["input_ids"], batch["answer_positions"], batch["answer_allowed"]
        )
        loss += torch.nn.functional.cross_entropy(scores, targets, reduction="sum").item()
        tokens += len(targets)
        hits = (scores.argmax(-1) == targets).tolist()
        chances = torch.softmax(scores, -1).gather(1, targets[:, None])[:, 0].tolist()
        offset = 0
        for index, sample in enumerate(samples, start):
            width = len(sample["allowed"])
            taken = all(hits[offset : offset + width])
            right += taken
            name = parse_plan(answers[index]).actions[0].name
            counts = by_action.setdefault(name, [0, 0])
            counts[0] += taken
            counts[1] += 1
            first_p[name] = first_p.get(name, 0.0) + chances[offset]
            offset += width
    decisions = len(split.samples)
    return {
        "model": model_dir,
        "decisions": decisions,
        "teacher_action": right,
        "allowed_ce": loss / tokens,
        "by_action": dict(sorted(by_action.items())),
        "first_token_p": {name: first_p[name] / by_action[name][1] for name in sorted(first_p)},
    }


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("models", nargs="+")
    parser.add_argument("--data", type=Path, required=True, help="a dataset folder with val.json")
    parser.add_argument("--records", type=int, default=40)
    parser.add_argument("--out", type=Path, help="write the rows as JSON here")
    args = parser.parse_args()
    import torch

    from gideon_cd.data.dataset import read_split
    from gideon_cd.data.storage import atomic_write_json
    from gideon_cd.lm.training import canonical_record, own_domains

    torch.set_num_threads(1)
    records = read_split(args.data / "val.json")[: args.records]
    own = own_domains(records)
    records = [canonical_record(r, own) for r in records]
    rows = [measure(m, records) for m in args.models]
    head = ["model", "decisions", "teacher's action", "allowed-only CE / token"]
    cells = [
        (r["model"], r["decisions"], f"{r['teacher_action']} ({r['teacher_action'] / r['decisions']:.1%})")
        for r in rows
    ]
    print(markdown_table(head, [(*c, f"{r['allowed_ce']:.4f}") for c, r in zip(cells, rows)]))
    names = sorted({name for r in rows for name in r["by_action"]})
    print("teacher's action taken, by its name:")
    taken = [[r["model"], *(f"{t}/{n}" for t, n in (r["by_action"].get(k, [0, 0]) for k in names))] for r in rows]
    print(markdown_table(["model", *names], taken))
    print("mean probability (allowed tokens only) of the teacher's first answer token, by its action's name:")
    chances = [[r["model"], *(f"{r['first_token_p'].get(k, 0):.3f}" for k in names)] for r in rows]
    print(markdown_table(["model", *names], chances))
    if args.out:
        atomic_write_json(args.out, {"data": str(args.data), "records": args.records, "rows": rows})


if __name__ == "__main__":
    main()
