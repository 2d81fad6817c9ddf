#!/usr/bin/env bash
# Where history helps (docs/training.md, "History-aware", "Which inputs carry the branch"): the
# TCN against the stateless network of the same size and budget on input subsets (RFS only,
# encoders only, all four), trained on the history model's campaign (rebuilt byte for byte as
# `make model` makes it: seed $SEED+2, $MIXED_REPEATS repeats) and scored on the fresh
# mixed-pattern campaign of scripts/evaluate_history.sh (seed $FRESH_SEED, 4 repeats, 20 trials
# none of the models saw); `python -m cdmsense.training.history_ablation` writes
# docs/data/history-ablation.json and the docs' tables are regenerated from it.
#
# Environment: PYTHON (.venv/bin/python), SEED (0, make model's), MIXED_REPEATS (8),
# FRESH_SEED (7), WORK (build/history-eval, shared with evaluate_history.sh), REUSE (0; 1 keeps
# the campaigns in WORK), SUBSETS (rfs,encoders,all,rfs_no_depth), SEEDS (training seeds,
# 0,1,2), EPOCHS (each arm's budget: 24, the TCN's make-model budget; report
# docs/data/history-ablation.json), CHECK_EPOCHS (60, the stateless comparator's budget in
# evaluate_history.sh: the same ablation again at that budget, report
# docs/data/history-ablation-e60.json; empty: skip), NICE (19).
# On this shared 2-core machine (load 5-11): about 1.5 min per campaign, then 5 min for the
# four subsets and three seeds at 24 epochs and 7 min at 60 (15-40 s per pair of arms).
set -euo pipefail
cd "$(dirname "$0")/.."

PYTHON=${PYTHON:-.venv/bin/python}
SUBSETS=${SUBSETS:-rfs,encoders,all,rfs_no_depth}
SEEDS=${SEEDS:-0,1,2}
EPOCHS=${EPOCHS:-24}
CHECK_EPOCHS=${CHECK_EPOCHS-60}
export OMP_NUM_THREADS=1 MKL_NUM_THREADS=1
RUN=(nice -n "${NICE:-19}" "$PYTHON")
source scripts/history_campaigns.sh
history_campaigns nice -n "${NICE:-19}"
echo "== the ablation at $EPOCHS epochs each arm"
"${RUN[@]}" -m cdmsense.training.history_ablation --train-data "$TRAIN" --fresh "$FRESH" \
    --subsets "$SUBSETS" --seeds "$SEEDS" --epochs "$EPOCHS" \
    --out docs/data/history-ablation.json
if [ -n "$CHECK_EPOCHS" ]; then
    echo "== the budget check: the same ablation at $CHECK_EPOCHS epochs each arm"
    "${RUN[@]}" -m cdmsense.training.history_ablation --train-data "$TRAIN" --fresh "$FRESH" \
        --subsets "$SUBSETS" --seeds "$SEEDS" --epochs "$CHECK_EPOCHS" \
        --out "docs/data/history-ablation-e$CHECK_EPOCHS.json"
fi
"$PYTHON" scripts/docs_tables.py
