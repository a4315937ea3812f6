#!/usr/bin/env bash
# Benchmark of the bundled default model (gideon_cd/lm/default_model/) on reference joint-bar problems
# it never saw (the Teriyaki problems of shared/reference/joint-bar, solved by Probe there), in free,
# grammar and state mode, beside the builtin planner and Fast Downward, one time limit for all.
# Results go to bench/results/default_reference/ (results.jsonl, summary.json, summary.md, *.png).
# Resumable: run it again after an interruption and finished runs are skipped.
#
#   bench/run_default_bench.sh                       # 25 + 25 problems, 30 s limit
#   PER_DOMAIN=100 TIME_LIMIT=60 bench/run_default_bench.sh
#   MODEL=path/to/model OUT=bench/results/other bench/run_default_bench.sh   # another model
#
# Fast Downward needs most of the time: its translator spends ~6-10 s on each NO-MACRO problem and
# times out on the MACRO ones (conditional effects), so it costs about TIME_LIMIT s per MACRO problem.
set -euo pipefail
cd "$(dirname "$0")/.."
REFERENCE=${REFERENCE:-../shared/reference/joint-bar}
PER_DOMAIN=${PER_DOMAIN:-25}
TIME_LIMIT=${TIME_LIMIT:-30}
MAX_STEPS=${MAX_STEPS:-100}
OUT=${OUT:-bench/results/default_reference}
SPLIT=runs/bench/reference-test-${PER_DOMAIN}.json
# The default model's own dataset: reference problems that occur in its train/val splits are left out.
DATASET=${DATASET:-runs/default_model/dataset}  # bench/train_default_model.sh's merged dataset

EXCLUDE=()
if [ -d "$DATASET" ]; then
    EXCLUDE=(--exclude-seen "$DATASET")
else
    echo "note: $DATASET not found: reference problems are not checked against the training data" >&2
fi
python3 bench/reference_split.py --per-domain "$PER_DOMAIN" "${EXCLUDE[@]}" "$REFERENCE" "$SPLIT"
gideon-cd bench --data "$SPLIT" ${MODEL:+--model "$MODEL"} --modes free,grammar,state --baselines builtin,fast-downward \
    --time-limit "$TIME_LIMIT" --max-steps "$MAX_STEPS" --out "$OUT"
