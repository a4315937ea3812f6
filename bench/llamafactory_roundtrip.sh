#!/usr/bin/env bash
# LLaMA-Factory round trip: LLaMA-Factory (from PyPI, in its own virtual environment so our
# pins stay ours) fine-tunes a small local Qwen2 checkpoint with LoRA on our dataset folder,
# its dataset_info.json exactly as `gideon-cd pipeline` wrote it; LLaMA-Factory merges the
# adapter; `gideon-cd plan` (our environment) loads the merged model and plans.
# What produced bench/results/llamafactory/:  bash bench/llamafactory_roundtrip.sh
#
# No hub is reachable here, so the base checkpoint is built locally: our from-scratch `tiny`
# Qwen2 (its byte-level BPE trained on the dataset) after one `gideon-cd train` step, in
# the `gideon` prompt format (the Alpaca layout the dataset's instruction/input/output
# columns hold). Everything goes under runs/llamafactory (gitignored); the venv is reused.
# Environment: RUN (folder), STEPS (LLaMA-Factory max_steps, 5), TEMPLATE (alpaca),
# PROBLEMS (joint-bar problems in the dataset, 10), PYTHON (our interpreter, python3).
set -euo pipefail
cd "$(dirname "$0")/.."
RUN=${RUN:-runs/llamafactory}
STEPS=${STEPS:-5}
TEMPLATE=${TEMPLATE:-alpaca}
PROBLEMS=${PROBLEMS:-10}
PY=${PYTHON:-python3}
VENV=$RUN/venv
mkdir -p "$RUN"
RUN=$(cd "$RUN" && pwd)
VENV=$RUN/venv
export OMP_NUM_THREADS=${OMP_NUM_THREADS:-1}
gideon() { "$PY" -m gideon_cd.cli "$@"; }
step() {  # step NAME COMMAND...: run it, print its wall time, keep its output in $RUN/NAME.log
    local name=$1 began=$SECONDS
    shift
    echo "== $name: $*"
    if "$@" >"$RUN/$name.log" 2>&1; then
        echo "   ok in $((SECONDS - began)) s (log: $RUN/$name.log)"
    else
        local rc=$?
        echo "   FAILED (exit $rc) after $((SECONDS - began)) s; last lines of $RUN/$name.log:"
        tail -n 25 "$RUN/$name.log" | sed 's/^/   | /'
        exit "$rc"
    fi
}

# 1. LLaMA-Factory's own environment, on torch 2.9.1 (a CUDA build from PyPI that runs on the
#    CPU; about 7 GB in the venv). Not this disk's CPU build of torch 2.13.0: llamafactory
#    requires torchvision and torchaudio and imports torchaudio unconditionally
#    (llamafactory/data/mm_plugin.py), and PyPI has only CUDA builds of both; beside the CPU
#    torch 2.13.0, torchvision 0.28.0 fails ("operator torchvision::nms does not exist", which
#    also breaks transformers' import of PreTrainedModel) and torchaudio 2.11.1, the newest,
#    fails ("libc10_cuda.so: cannot open shared object file"). torch 2.9.1 with torchvision
#    0.24.1 and torchaudio 2.9.1 import together. torch is installed first and then held by a
#    constraint file, so llamafactory's unpinned torch requirement pulls nothing else.
if [ ! -x "$VENV/bin/llamafactory-cli" ]; then
    step venv python3 -m venv "$VENV"
    echo "torch==2.9.1" >"$RUN/constraints.txt"
    step pip_torch "$VENV/bin/pip" install torch==2.9.1 torchvision==0.24.1
    step pip_torchaudio "$VENV/bin/pip" install -c "$RUN/constraints.txt" 'torchaudio==2.9.*'
    step pip_llamafactory "$VENV/bin/pip" install -c "$RUN/constraints.txt" llamafactory
fi
step imports "$VENV/bin/python" -c "import torch, torchvision, torchaudio, transformers, llamafactory"
echo "== versions (LLaMA-Factory's venv):"
"$VENV/bin/pip" list 2>/dev/null | grep -iE '^(llamafactory|torch|torchvision|torchaudio|transformers|peft|trl|accelerate|datasets|tokenizers) ' | sed 's/^/   /'

# 2. Our dataset: train/val/test.json and dataset_info.json, as the pipeline writes them.
if [ ! -f "$RUN/data/dataset/dataset_info.json" ]; then
    step pipeline gideon pipeline "joint_bar=$PROBLEMS" --planner builtin --workers 1 --seed 0 --out "$RUN/data" --quiet
fi
echo "   dataset: $(ls "$RUN/data/dataset" | tr '\n' ' ')"

# 3. The base checkpoint: our tiny from-scratch Qwen2 after one step (gideon prompt format).
if [ ! -f "$RUN/base/model.safetensors" ]; then
    step base gideon train --data "$RUN/data/dataset" --base tiny --out "$RUN/base" --prompt-format gideon \
        --max-steps 1 --batch-size 1 --cutoff 4096 --validity-modes '' --threads 1
fi

# 4. LLaMA-Factory SFT with LoRA on gideon_train, then its export merges the adapter.
rm -rf "$RUN/lora" "$RUN/merged"
cat >"$RUN/train_lora.yaml" <<EOF
model_name_or_path: $RUN/base
stage: sft
do_train: true
finetuning_type: lora
lora_target: all
lora_rank: 8
dataset_dir: $RUN/data/dataset
dataset: gideon_train
template: $TEMPLATE
cutoff_len: 4096
overwrite_cache: true
preprocessing_num_workers: 1
dataloader_num_workers: 0
output_dir: $RUN/lora
logging_steps: 1
save_steps: 1000
overwrite_output_dir: true
report_to: none
per_device_train_batch_size: 1
gradient_accumulation_steps: 1
learning_rate: 1.0e-3
max_steps: $STEPS
lr_scheduler_type: cosine
bf16: false
use_cpu: true
EOF
cat >"$RUN/export.yaml" <<EOF
model_name_or_path: $RUN/base
adapter_name_or_path: $RUN/lora
template: $TEMPLATE
finetuning_type: lora
export_dir: $RUN/merged
export_device: cpu
export_legacy_format: false
EOF
export HF_HUB_OFFLINE=1 TRANSFORMERS_OFFLINE=1 HF_DATASETS_OFFLINE=1 DISABLE_VERSION_CHECK=0
step lf_train "$VENV/bin/llamafactory-cli" train "$RUN/train_lora.yaml"
grep -E "'loss'|train_runtime|Num examples|Total optimization steps" "$RUN/lf_train.log" | sed 's/^/   /' | tail -n 12 || true
step lf_export "$VENV/bin/llamafactory-cli" export "$RUN/export.yaml"
echo "   merged: $(ls "$RUN/merged" | tr '\n' ' ')"

# 5. Our side: the merged model plans in state mode. It has had a few steps only, so the plan
#    is executable but stops at the step limit; `gideon-cd plan` then exits with 1 (0: goal
#    reached; bad input and internal errors have their own codes), and anything but 0 or 1
#    fails the round trip.
EXAMPLE=domains/joint_bar/examples/problem_00001.pddl
echo "== plan: gideon-cd plan joint_bar $EXAMPLE --model $RUN/merged --mode state --max-steps 5 --json"
began=$SECONDS
rc=0
gideon plan joint_bar "$EXAMPLE" --model "$RUN/merged" --mode state --max-steps 5 --json >"$RUN/plan.log" 2>&1 || rc=$?
echo "   exit $rc after $((SECONDS - began)) s (log: $RUN/plan.log)"
cut -c1-200 "$RUN/plan.log" | sed 's/^/   /'
[ "$rc" -le 1 ] && grep -q '"type": "result"' "$RUN/plan.log"
echo "== round trip done: LLaMA-Factory trained and merged the model, gideon-cd planned with it"
