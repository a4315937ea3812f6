#!/usr/bin/env bash
# Reproduces the bundled default model (gideon_cd/lm/default_model/) end to end on CPU:
# data from our own pipeline (both joint-bar domains, builtin planner), a `medium`
# Qwen2 (192 x 6 layers, 2.7M parameters) trained from scratch with its own BPE,
# then its evaluation (bench/results/default_model/). Generated data and checkpoints
# go under runs/ (gitignored). About 1 h on 2 busy cores (data ~20 min, training ~28 min).
set -euo pipefail
cd "$(dirname "$0")/.."
RUN=${RUN:-runs/default_model}
DATA=$RUN/data_big
COMMON=(--planner builtin --workers 2 --seed 0 --time-limit 60 --out "$DATA")

# 1. Data: 1,600 problems (1,100 NO-MACRO, 500 MACRO), then a second batch of 2,400
#    (1,700 + 700); each batch split 0.8/0.1/0.1, so 3,200 train / 400 val / 400 test.
python3 -m gideon_cd.cli pipeline joint_bar=1100 joint_bar_25=500 "${COMMON[@]}"
python3 -m gideon_cd.cli pipeline joint_bar=1700 joint_bar_25=700 --add 2400 "${COMMON[@]}"

# 2. Training: a stepwise model (--prompt-format step): each of the ~44,000 states on the
#    training plans' paths is one sample, answered by the plan's next action; 3 epochs.
TRAIN=(train --data "$DATA/dataset" --base medium --out "$RUN/step" --prompt-format step --epochs 3
       --batch-size 32 --lr 1.5e-3 --seed 0 --threads 1 --validity-sample 8 --validity-max-steps 80
       --eval-steps 1400)
python3 -m gideon_cd.cli "${TRAIN[@]}"

# 3. Ship it: weights, tokenizer, config and the training log into the package.
DEST=gideon_cd/lm/default_model
mkdir -p "$DEST"
cp "$RUN"/step/{config.json,generation_config.json,model.safetensors,tokenizer.json,tokenizer_config.json} "$DEST"/
cp "$RUN"/step/{training_log.jsonl,training_summary.json} "$DEST"/

# 4. Evaluation, free and state modes: the first 50 NO-MACRO problems of its test split and
#    the first 50 reference NO-MACRO problems (leak-checked by problem key).
python3 bench/eval_default_model.py --model "$DEST" --dataset "$DATA/dataset" --out bench/results/default_model \
    --sets test/joint_bar,reference/no-macro --modes state,free --limit 50 --max-steps 100 \
    --free-max-new-tokens 768 --workers 2 --threads 1
