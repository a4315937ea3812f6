#!/usr/bin/env bash
# Reproduces the bundled default model (gideon_cd/lm/default_model/) end to end on CPU: one model
# of all eight bundled domains (issue #13). Data from our own pipeline (builtin planner: h_FF
# search, deterministic), a `medium` Qwen2 (192 x 6 layers, 3.1M parameters with its vocabulary) trained from scratch
# with its own BPE in canonical names on the `ranked-best` prompt, each training problem also as a copy with
# its object indices redrawn (--spread-indices), then its evaluation. Generated data
# and checkpoints go under runs/ (gitignored). Times on this machine's 2 cores: data ~35 min,
# training 37 min (2,195 s), evaluation ~50 min (Fast Downward's timeouts on joint_bar_25 and
# 2x/3x spanner, and the model's on 3x logistics, take most of it).
# The pipeline's 5 s timeouts depend on the machine, and each redraw shifts the split slots after it,
# so a rerun's gripper, ferry, logistics, miconic and joint_bar splits can differ from the shipped
# model's (blocksworld and spanner had no redraws and come out the same).
# Run long jobs from a snapshot of the tree (git worktree add --detach), not the tree you edit:
# a job that imports an edited module mid-run dies.
set -euo pipefail
cd "$(dirname "$0")/.."
RUN=${RUN:-runs/default_model}
BUILTIN=(--planner builtin --seed 22 --time-limit 5)

# 1. Data. The pipeline redraws a problem its planner cannot solve in 5 s (its log names each).
#    gripper: 2,000 problems in two batches (each split 0.8/0.1/0.1; 328 timeouts redrawn);
#    blocksworld: 1,200 problems of 3-10 blocks (seed 23, one worker, none redrawn);
#    the other six: 3,300 problems (58 timeouts redrawn).
python3 -m gideon_cd.cli pipeline gripper=400 "${BUILTIN[@]}" --workers 2 --out "$RUN/gripper"
python3 -m gideon_cd.cli pipeline gripper --add 1600 "${BUILTIN[@]}" --workers 2 --out "$RUN/gripper"
python3 -m gideon_cd.cli pipeline blocksworld=1200 --planner builtin --workers 1 --seed 23 --time-limit 5 \
    --out "$RUN/blocksworld"
python3 -m gideon_cd.cli pipeline logistics=500 ferry=400 miconic=400 spanner=400 joint_bar=1100 joint_bar_25=500 \
    "${BUILTIN[@]}" --workers 2 --out "$RUN/rest"

# 2. One dataset, splits kept leak-free, domains interleaved: 4,400 train / 550 val / 550 test problems
#    (the first 800 of gripper's 1,600 training problems and the same share of its val and test).
python3 bench/merge_datasets.py --out "$RUN/dataset" "$RUN/rest/dataset" "$RUN/gripper/dataset:gripper=800" \
    "$RUN/blocksworld/dataset"

# 3. Training: one sample per state on a training plan's path, the `ranked-best` prompt (the domain,
#    the unmet goals, and the state's helpful actions of the lowest change in h_FF, with that change),
#    the loss over the actions the state allows. Every training problem also comes as a copy whose object
#    indices are redrawn in order up to 3x the largest (--spread-indices), so the names of problems up to
#    3x the training sizes are trained too: 8,800 problems, 114,042 samples; 5,000 steps (1.40 epochs).
#    Interrupted, the same command with --resume goes on from the last checkpoint. It also records the
#    pruning check (gideon_pruning_check: random walks on 40 val problems a domain, pruned to the line
#    and not). The shipped weights were trained before train did that; their check was added with
#    `python3 bench/pruning_check.py --data "$RUN/dataset" --model gideon_cd/lm/default_model --write`.
python3 -m gideon_cd.cli train --data "$RUN/dataset" --base medium --out "$RUN/best" --prompt-format ranked-best \
    --max-steps 5000 --batch-size 32 --lr 5e-4 --seed 0 --threads 2 --constrained-loss --group-by-length \
    --validity-sample 16 --validity-modes state --validity-max-steps 60 --eval-steps 1000 --spread-indices

# 4. Ship it: weights, tokenizer, config and the training log into the package.
DEST=gideon_cd/lm/default_model
mkdir -p "$DEST"
cp "$RUN"/best/{config.json,generation_config.json,model.safetensors,tokenizer.json,tokenizer_config.json} "$DEST"/
cp "$RUN"/best/{training_log.jsonl,training_summary.json} "$DEST"/

# 5. Evaluation: every domain at training sizes (40 test problems a domain) and as renamed copies,
#    with the no-model rows (random, and random-helpful: the walk pruned to the line) and Fast Downward; 2x and 3x (10 problems a set); the joint-bar reference
#    problems (the first 100 of each domain, leak-checked by problem key). Plans are scored as plan() returns
#    them, shortened (gideon_cd.pddl.shorten), the no-model walks' too; each row keeps the length as written.
#    joint_bar_25 on its own, with 10 s for Fast Downward, which times out on every one at 60 s too.
python3 bench/eval_domains.py --model "$DEST" --dataset "$RUN/dataset" --modes state --factors "" --n 40 \
    --domains blocksworld,ferry,gripper,logistics,miconic,spanner,joint_bar \
    --workers 2 --time-limit 60 --max-steps 300 --out bench/results/domains/1x
python3 bench/eval_domains.py --model "$DEST" --dataset "$RUN/dataset" --modes state --factors "" --n 40 \
    --domains joint_bar_25 --workers 2 --time-limit 10 --max-steps 300 --out bench/results/domains/1x_joint_bar_25
python3 bench/eval_domains.py --model "$DEST" --dataset "$RUN/dataset" --modes state --factors 2,3 --n 10 \
    --no-renamed --workers 2 --time-limit 60 --max-steps 400 --out bench/results/domains/scaled
#    The same sets with a step limit that grows with the problems: 300 steps at 1x, 600 at 2x, 900 at 3x.
python3 bench/eval_domains.py --model "$DEST" --dataset "$RUN/dataset" --modes state --factors 2,3 --n 10 \
    --no-renamed --workers 2 --time-limit 60 --max-steps 300 --scale-steps --out bench/results/domains/scaled_steps
python3 bench/eval_default_model.py --model "$DEST" --dataset "$RUN/dataset" --sets reference --modes state \
    --limit 100 --max-steps 100 --workers 1 --threads 1 --out bench/results/default_model
# Time per plan and to the first action against Fast Downward (the first 10 test problems a domain, one at a time).
python3 -m gideon_cd.cli bench --data "$RUN/dataset/test.json" --model "$DEST" --modes state \
    --baselines fast-downward,random,random-helpful --limit 80 --time-limit 20 --max-steps 300 --batch-size 1 --workers 1 \
    --out bench/results/domains/time

# 6. The six IPC 2023 learning-track domains that are not bundled (2026-12-25; bench/results/ipc_bundled/notes.md).
#    Their data: each domain's `gideon-cd learn` dataset (4 of every 5 training problems as examples, the fifth
#    held out; --budget 5; the runs of bench/results/learn/notes.md, two domains side by side), and 1,300 fresh
#    problems of the eight (seed 24) so that fine-tuning does not forget them. Then the eight-domain weights
#    above fine-tuned on both: 2,400 steps, 2,404 s on 2 threads (44 min with the data).
IPC=${IPC:-../shared/ipc23}
for d in childsnack floortile rovers satellite sokoban transport; do
    ls "$IPC/$d/training" | awk 'NR%5!=0' | sed "s|^|$IPC/$d/training/|" > "$RUN/$d.train"
    python3 -m gideon_cd.cli learn "$IPC/$d/domain.pddl" $(cat "$RUN/$d.train") --out "$RUN/learn/$d" --budget 5
done
python3 -m gideon_cd.cli pipeline blocksworld=180 gripper=150 logistics=150 ferry=150 miconic=150 spanner=150 \
    joint_bar=220 joint_bar_25=150 --planner builtin --seed 24 --time-limit 5 --workers 2 --split 0.7,0.1,0.2 \
    --out "$RUN/ipcmix/data"
python3 bench/merge_datasets.py --out "$RUN/ipcmix/dataset" "$RUN/ipcmix/data/dataset" \
    $(for d in childsnack floortile rovers satellite sokoban transport; do echo "$RUN/learn/$d/learning/dataset"; done)
mkdir -p "$RUN/ipcmix/base" && cp "$DEST"/* "$RUN/ipcmix/base"/
python3 -m gideon_cd.cli train --data "$RUN/ipcmix/dataset" --base "$RUN/ipcmix/base" --out "$RUN/ipcmix/model" \
    --prompt-format ranked-best --canonical-names --cutoff 1024 --max-steps 2400 --batch-size 32 --grad-accum 1 \
    --lr 2e-4 --warmup-ratio 0.05 --seed 0 --threads 2 --constrained-loss --group-by-length --spread-indices \
    --validity-sample 28 --validity-modes state --validity-max-steps 100 --eval-steps 600
cp "$RUN"/ipcmix/model/{config.json,generation_config.json,model.safetensors,tokenizer.json,tokenizer_config.json} "$DEST"/
cp "$RUN"/ipcmix/model/{training_log.jsonl,training_summary.json} "$DEST"/
#    Its evaluation: the model alone on the merged test split against the eight-domain weights, and each new
#    domain's held-out training problems (five a domain) beside lama-first.
python3 -m gideon_cd.cli bench --data "$RUN/ipcmix/dataset/test.json" --model "$RUN/ipcmix/base" --model "$DEST" \
    --modes state --baselines none --time-limit 60 --max-steps 300 --workers 2 --out "$RUN/ipcmix/eval"
for d in childsnack floortile rovers satellite sokoban transport; do
    ls "$IPC/$d/training" | awk 'NR%5==0' | head -20 | awk 'NR%4==1' | sed "s|^|$IPC/$d/training/|" > "$RUN/$d.held"
    python3 bench/learn_heldout.py "$DEST" "$IPC/$d/domain.pddl" $(cat "$RUN/$d.held") --time-limit 20 \
        --out "bench/results/ipc_bundled/heldout_$d.json"
done
#    The same five problems a domain of all ten IPC domains at 60 s, the issue's limit, with the search alone
#    beside (2026-12-25; two domains at a time, one per core, 16 min): default 47/50 as lama-first, no-model 45/50.
for d in blocksworld childsnack ferry floortile miconic rovers satellite sokoban spanner transport; do
    ls "$IPC/$d/training" | awk 'NR%5==0' | head -20 | awk 'NR%4==1' | sed "s|^|$IPC/$d/training/|" > "$RUN/$d.held"
    python3 bench/learn_heldout.py "$DEST" "$IPC/$d/domain.pddl" $(cat "$RUN/$d.held") --time-limit 60 \
        --solvers default,ff-greedy,lama-first --out "bench/results/ipc_bundled/heldout60_$d.json"
done
# 7. Free mode (2026-12-25, commit dbfa5f7; 35 + 33 min on 2 threads, about 3 min of sample building each):
#    two more fine-tunes with the unaided term on joint-bar's samples only, on subsets of step 6's dataset
#    (every joint-bar record and the first 25 training / 3 val records of each other domain; the second run
#    all of spanner's too). config.json keeps step 6's metadata. Figures: bench/results/unaided_domains/notes.md.
python3 - "$RUN" <<'PY'
import collections, json, shutil, sys
run = sys.argv[1]
for name, whole in (("jbfree/dataset", {"joint_bar", "joint_bar_25"}), ("jbfree/dataset_b", {"joint_bar", "joint_bar_25", "spanner"})):
    out = f"{run}/{name}"
    shutil.os.makedirs(out, exist_ok=True)
    for split, first in (("train", 25), ("val", 3)):
        seen, kept = collections.Counter(), []
        for record in json.load(open(f"{run}/ipcmix/dataset/{split}.json")):
            seen[record["domain"]] += 1
            if record["domain"] in whole or seen[record["domain"]] <= first:
                kept.append(record)
        json.dump(kept, open(f"{out}/{split}.json", "w"))
    shutil.copy(f"{run}/ipcmix/dataset/dataset_info.json", out)
PY
mkdir -p "$RUN/jbfree/base" && cp "$DEST"/* "$RUN/jbfree/base"/
FREE=(--prompt-format ranked-best --canonical-names --cutoff 1024 --max-steps 3000 --batch-size 32 --grad-accum 1
    --lr 2e-4 --warmup-ratio 0.05 --threads 2 --constrained-loss --unaided-domains joint_bar,joint_bar_25
    --group-by-length --spread-indices --validity-sample 12 --validity-modes free,state --validity-max-steps 60
    --eval-steps 500)
python3 -m gideon_cd.cli train --data "$RUN/jbfree/dataset" --base "$RUN/jbfree/base" --out "$RUN/jbfree/w3" \
    "${FREE[@]}" --seed 0 --unaided-weight 3
python3 -m gideon_cd.cli train --data "$RUN/jbfree/dataset_b" --base "$RUN/jbfree/w3" --out "$RUN/jbfree/w3b" \
    "${FREE[@]}" --seed 1 --unaided-weight 5
cp "$RUN"/jbfree/w3b/{model.safetensors,training_log.jsonl,training_summary.json} "$DEST"/
python3 bench/eval_default_model.py --model "$DEST" --dataset "$RUN/ipcmix/dataset" --sets reference \
    --modes free,grammar,state --limit 100 --max-steps 100 --workers 2 --threads 1 --out "$RUN/jbfree/eval/reference"
python3 -m gideon_cd.cli bench --data "$RUN/ipcmix/dataset/test.json" --model "$DEST" --modes free,grammar,state \
    --baselines none --time-limit 60 --max-steps 300 --workers 2 --quiet --out "$RUN/jbfree/eval/test"
