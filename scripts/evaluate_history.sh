#!/usr/bin/env bash
# The history model's evaluation (docs/training.md, "History-aware"): the mixed-pattern campaign
# it was trained on (rebuilt byte for byte, as `make model` makes it: seed $SEED+2,
# $MIXED_REPEATS repeats), a fresh mixed-pattern campaign (seed $FRESH_SEED, 4 repeats: each
# pattern once per section, 20 trials none of the models saw), then
# `python -m cdmsense.training.history_eval`: the shipped history model against the stateless
# network of the same size and split, a wide-play ablation, a GRU over rows and the shipped fast
# model; the report goes to docs/data/history.json and the docs' tables are regenerated from it.
#
# Environment: PYTHON (.venv/bin/python), SEED (0, make model's), MIXED_REPEATS (8),
# FRESH_SEED (7), WORK (build/history-eval), REUSE (0; 1 keeps the campaigns in WORK).
set -euo pipefail
cd "$(dirname "$0")/.."

PYTHON=${PYTHON:-.venv/bin/python}
export OMP_NUM_THREADS=1 MKL_NUM_THREADS=1
source scripts/history_campaigns.sh
history_campaigns
"$PYTHON" -m cdmsense.training.history_eval --model models/history.onnx --train-data "$TRAIN" \
    --fresh "$FRESH" --fast models/fast.onnx --out docs/data/history.json
"$PYTHON" scripts/docs_tables.py
