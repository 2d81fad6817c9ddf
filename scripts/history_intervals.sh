#!/usr/bin/env bash
# The history model's 90 % joint intervals (issue 15 item 4; docs/training.md, "History model's
# intervals"), without retraining it: its training campaign rebuilt byte for byte as
# `make model` makes it (seed $SEED+2, $MIXED_REPEATS repeats, mixed patterns), the model
# recalibrated in place on its split's validation and test trials (only models/history.json's
# "intervals" key changes; models/history.onnx is not written), then the coverage on the fresh
# mixed-pattern campaign of scripts/evaluate_history.sh (seed $FRESH_SEED, 20 trials) into
# docs/data/intervals-history.json (+ .md); the same check on single-sample readings (the same
# protocol and seed, `--samples-per-step 1`: each row one serial sample, as the daemon feeds the
# model) into docs/data/intervals-history-single.json; and the docs' tables. About 2 min (the
# campaigns).
#
# Environment: PYTHON (.venv/bin/python), SEED (0), MIXED_REPEATS (8), FRESH_SEED (7),
# WORK (build/history-eval, shared with evaluate_history.sh), REUSE (0; 1 keeps the campaigns).
set -euo pipefail
cd "$(dirname "$0")/.."

PYTHON=${PYTHON:-.venv/bin/python}
export OMP_NUM_THREADS=1 MKL_NUM_THREADS=1
source scripts/history_campaigns.sh
SINGLE="$WORK/fresh-single/cdmsense-dataset-seed$FRESH_SEED.zip"
history_campaigns
if [ "${REUSE:-0}" != "1" ] || [ ! -e "$SINGLE" ]; then
    echo "== the same fresh campaign on single samples, seed $FRESH_SEED"
    "$PYTHON" -m cdmsense.cli sim-dataset --direct --out "$WORK/fresh-single" \
        --seed "$FRESH_SEED" --repeats 4 --pattern mixed --samples-per-step 1
fi
"$PYTHON" -m cdmsense.training.history_intervals calibrate --model models/history.onnx \
    --data "$TRAIN"
"$PYTHON" -m cdmsense.training.history_intervals check --model models/history.onnx \
    --fresh "$FRESH" --out docs/data/intervals-history.json
"$PYTHON" -m cdmsense.training.history_intervals check --model models/history.onnx \
    --fresh "$SINGLE" --out docs/data/intervals-history-single.json
"$PYTHON" scripts/docs_tables.py
