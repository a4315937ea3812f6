#!/usr/bin/env bash
# README "Your own domain", end to end: a domain gideon-cd does not bundle (courier), from its
# generator config to a trained model, a plan and a benchmark. Prints each step's wall time and
# writes them to bench/results/own_domain/times.md. Data and model go under runs/own_domain.
set -euo pipefail
cd "$(dirname "$0")/../.."
RUN=${RUN:-runs/own_domain}
OUT=bench/results/own_domain
mkdir -p "$RUN" "$OUT"
TIMES=$OUT/times.md
printf '| step | command | wall time |\n| --- | --- | ---: |\n' > "$TIMES"

step() {  # step NAME COMMAND...: run it, print and record its wall time
  local name=$1; shift
  local start=$SECONDS
  "$@"
  printf '| %s | `%s` | %d s |\n' "$name" "$*" $((SECONDS - start)) | tee -a "$TIMES"
}

DOMAIN=bench/own_domain/domain.pddl
CONFIG=bench/own_domain/courier.json
step "check the config: draw 3 problems" gideon-cd generate "$DOMAIN" --dpgc "$CONFIG" -n 3 --seed 1 --out "$RUN/try"
step "data: 800 problems, solved and validated" \
  gideon-cd pipeline "$DOMAIN:$CONFIG=800" --planner builtin --workers 2 --seed 0 --out "$RUN/data" --quiet
# A problem none of the 800 is, to plan with the trained model.
step "a new problem" gideon-cd generate "$DOMAIN" --dpgc "$CONFIG" -n 1 --seed 2 --out "$RUN/new" \
  --exclude "$RUN/data/courier/problems"
# The bundled model's recipe (ranked-todo prompt, loss over the allowed actions, lr 5e-4, batch 32),
# on a `small` model for as many steps as fit in about ten minutes here.
step "train a small stepwise model" \
  gideon-cd train --data "$RUN/data/dataset" --base small --out "$RUN/model" --prompt-format ranked-todo \
  --constrained-loss --max-steps 1500 --batch-size 32 --lr 5e-4 --seed 0 --threads 1 --validity-sample 4 \
  --validity-modes state --eval-steps 500 --group-by-length
step "plan the new problem (search mode)" gideon-cd plan "$DOMAIN" "$RUN/new/courier_1.pddl" --model "$RUN/model" --mode search --time-limit 60 || true
step "benchmark on the first 20 of its 80 test problems" \
  gideon-cd bench --data "$RUN/data/dataset/test.json" --model "$RUN/model" --modes state,search --limit 20 --time-limit 20 \
  --baselines builtin --out "$OUT/bench" --quiet
cat "$OUT/bench/summary.md"
