"""Teacher-forced step validity of a ranked-best model on a dataset's val split, per domain.

For every val sample (one state of a plan's path), the answer tokens are fed as written and at each
answer position the model's greedy token is checked: ``unaided`` counts the samples whose greedy token
over the whole vocabulary is one the state constraint allows at every position (free mode would write
an applicable action there), ``state`` those whose masked greedy token is the data's own at every
position (the same choice as the data's planner). Used for notes.md (2026-12-24)::

    python3 bench/results/unaided_loss/step_validity.py MODEL_OR_CHECKPOINT runs/unaided/dataset [TOKENIZER]
"""

from __future__ import annotations

import sys
from collections import defaultdict


def main(argv: list[str]) -> None:
    import torch
    from transformers import AutoModelForCausalLM, AutoTokenizer

    from gideon_cd.lm.training import (
        PadCollator,
        attach_allowed,
        canonical_record,
        domain_constant_facts,
        encode_split,
        load_dataset_dir,
        record_domain,
        record_roots,
        record_samples,
    )

    torch.set_num_threads(1)
    model_dir, data = argv[0], argv[1]
    tokenizer = AutoTokenizer.from_pretrained(argv[2] if len(argv) > 2 else model_dir)
    model = AutoModelForCausalLM.from_pretrained(model_dir, dtype="float32").eval()
    splits = load_dataset_dir(data)
    val = [canonical_record(r, {}) for r in splits["val"]]
    constants = domain_constant_facts([canonical_record(r, {}) for r in splits["train"]])
    prompts, answers, owners = record_samples(val, "ranked-best", constants)
    split = encode_split(tokenizer, prompts, answers, 1024)
    attach_allowed(tokenizer, split, record_roots(val, "ranked-best"))
    collate = PadCollator(tokenizer.pad_token_id, model.config.vocab_size)
    counts: dict[str, list[int]] = defaultdict(lambda: [0, 0, 0])
    for start in range(0, len(split.samples), 64):
        batch = split.samples[start : start + 64]
        inputs = collate(batch)
        with torch.no_grad():
            logits = model(input_ids=inputs["input_ids"], attention_mask=inputs["attention_mask"]).logits
        for row, sample in enumerate(batch):
            first = len(sample["input_ids"]) - len(sample["allowed"])
            scores = logits[row, first - 1 : first - 1 + len(sample["allowed"])]
            target = sample["input_ids"][first:]
            greedy = scores.argmax(-1).tolist()
            unaided = all(g in set(ids) for g, ids in zip(greedy, sample["allowed"]))
            state = all(
                int(ids[int(scores[j, torch.tensor(ids)].argmax())]) == target[j]
                for j, ids in enumerate(sample["allowed"])
            )
            domain = record_domain(val[owners[split.kept[start + row]]])
            counts[domain][0] += 1
            counts[domain][1] += unaided
            counts[domain][2] += state
    for domain, (n, unaided, state) in sorted(counts.items()):
        print(f"{domain:14s} n={n:5d} unaided-allowed {unaided / n:.3f} state-same-as-data {state / n:.3f}")


if __name__ == "__main__":
    main(sys.argv[1:])
