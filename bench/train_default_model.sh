#!/usr/bin/env bash
# Reproduces the bundled default model (gideon_cd/models/default/) end to end on CPU:
# data from our own pipeline (both joint-bar domains, builtin planner), a `small`
# Qwen2 trained from scratch, then its evaluation (bench/results/default_model/).
# Everything generated goes under runs/ (gitignored). Takes about an hour on 2 busy cores.
set -euo pipefail
cd "$(dirname "$0")/.."
RUN=${RUN:-runs/default_model}
SEED=${SEED:-0}

# 1. Data: 1,600 problems (1,100 NO-MACRO, 500 MACRO), solved and validated, split 0.8/0.1/0.1.
python3 -m gideon_cd.cli pipeline joint_bar=1100 joint_bar_25=500 --planner builtin --workers 2 \
    --seed "$SEED" --time-limit 60 --out "$RUN/data"

# 2. Training: `small` (hidden 128, 4 layers) from scratch with its own BPE, compact prompt.
python3 -m gideon_cd.cli train --data "$RUN/data/dataset" --base small --out "$RUN/model" \
    --epochs 6 --batch-size 8 --lr 2e-3 --seed "$SEED" --threads 1 --group-by-length \
    --validity-sample 6 --validity-max-steps 80

# 3. Ship it: weights, tokenizer, config (and the training log) into the package.
DEST=gideon_cd/models/default
mkdir -p "$DEST"
cp "$RUN"/model/{config.json,generation_config.json,model.safetensors,tokenizer.json,tokenizer_config.json} "$DEST"/
cp "$RUN"/model/{training_log.jsonl,training_summary.json} "$DEST"/

# 4. Evaluation on its test split and the reference problems, free and state modes.
python3 bench/eval_default_model.py --model "$DEST" --dataset "$RUN/data/dataset" \
    --out bench/results/default_model --workers 2 --threads 1
