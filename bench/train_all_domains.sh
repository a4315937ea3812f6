#!/usr/bin/env bash
# The recipe for one model of all eight bundled domains (issue #13), end to end on CPU: data from
# our own pipeline, a `medium` Qwen2 (192 x 6 layers, 2.7M parameters) trained from scratch with
# its own BPE in canonical names, then its evaluation (bench/results/domains/). Generated data and
# checkpoints go under runs/ (gitignored). NOT yet the bundled model: 1,700 steps (49 min here) left
# it far from the joint-bar model it would replace (README, "One model for every bundled domain").
# Tried since, and no better (README): 1,200 more steps (val loss 0.553, a plateau); the classic problems
# labelled by the builtin planner (step 2 with --planner builtin --time-limit 5; 800 steps: val loss 0.543).
# Blocksworld alone from scratch on 4.3x its data (3,000 builtin-labelled problems, 1 epoch): val loss 0.88, 1/16.
# Run long jobs from a snapshot of the tree (git worktree add --detach), not the tree you edit: a job
# that imports an edited module mid-run dies (one did, at its first in-training validity check).
set -euo pipefail
cd "$(dirname "$0")/.."
RUN=${RUN:-runs/all_model}
JOINT_BAR=${JOINT_BAR:-runs/default_model/data_big}

# 1. Joint-bar data (builtin planner): 1,600 problems, then 2,400 more (each batch split 0.8/0.1/0.1).
JB=(--planner builtin --workers 2 --seed 0 --time-limit 60 --out "$JOINT_BAR")
python3 -m gideon_cd.cli pipeline joint_bar=1100 joint_bar_25=500 "${JB[@]}"
python3 -m gideon_cd.cli pipeline joint_bar=1700 joint_bar_25=700 --add 2400 "${JB[@]}"

# 2. The six classic domains (Fast Downward lama-first), sizes as the dpgc/ configs draw them.
python3 -m gideon_cd.cli pipeline blocksworld=700 gripper=400 logistics=500 ferry=400 miconic=400 spanner=400 \
    --workers 2 --seed 0 --time-limit 60 --out "$RUN/data_new"

# 3. One dataset: all classic problems, the first 1,120 + 480 joint-bar training problems (and the
#    same share of their val and test), domains interleaved; splits stay leak-free.
python3 bench/merge_datasets.py --out "$RUN/dataset" "$RUN/data_new/dataset" \
    "$JOINT_BAR/dataset:joint_bar=1120,joint_bar_25=480"

# 4. Training: stepwise (--prompt-format step), one sample per state on a training plan's path.
python3 -m gideon_cd.cli train --data "$RUN/dataset" --base medium --out "$RUN/step" --prompt-format step \
    --max-steps 1700 --batch-size 32 --lr 1.5e-3 --seed 0 --threads 1 --validity-sample 8 \
    --validity-modes state --validity-max-steps 60 --eval-steps 850 --group-by-length

# 5. Evaluation: every domain at training sizes, 2x and 3x, renamed copies, the no-model
#    baseline and Fast Downward; then the joint-bar reference problems.
python3 bench/eval_domains.py --model "$RUN/step" --dataset "$RUN/dataset" --out bench/results/domains
python3 bench/eval_default_model.py --model "$RUN/step" --dataset "$RUN/dataset" --out runs/all_model/eval_reference \
    --sets reference --modes state,search --limit 100 --max-steps 100 --workers 2 --threads 1
