#!/usr/bin/env bash
# `make model`: rebuild the shipped models in models/ from scratch, reproducibly.
#
# 1. A default campaign (5 sections x 3 repeats, both directions, 578 rows a trial) on the
#    digital twin: `cdmsense sim-dataset` when this build has it, else the in-process twin
#    generator (cdmsense.training.twin_data); the sidecars record which.
# 2. Train paper (width 1024), fast (width 128) and full (five joints, width 256) on one
#    seeded split by trial, export to ONNX, evaluate, time, write models/ and the trade-off.
#
# Environment: PYTHON (default .venv/bin/python), SEED (0), WORK (build/models), SWEEP (1).
# One torch thread on purpose: with other jobs on the 2 cores OpenMP spin-waits make two
# threads many times slower, and one thread keeps the run bit-for-bit reproducible.
set -euo pipefail
cd "$(dirname "$0")/.."

PYTHON=${PYTHON:-.venv/bin/python}
SEED=${SEED:-0}
WORK=${WORK:-build/models}
SWEEP=${SWEEP:-1}
export OMP_NUM_THREADS=1 MKL_NUM_THREADS=1

rm -rf "$WORK"
mkdir -p "$WORK"

if "$PYTHON" -m cdmsense.cli sim-dataset --help >/dev/null 2>&1; then
    echo "== dataset: cdmsense sim-dataset --seed $SEED"
    "$PYTHON" -m cdmsense.cli sim-dataset --out "$WORK/campaign" --seed "$SEED"
    DATA=$(find "$WORK/campaign" -maxdepth 2 -name '*.zip' | sort | head -n 1)
    if [ -z "$DATA" ]; then
        DATA=$(dirname "$(find "$WORK/campaign" -name manifest.json | sort | head -n 1)")
    fi
else
    echo "== dataset: cdmsense sim-dataset is not in this build; twin generator, seed $SEED"
    DATA="$WORK/twin-campaign-seed$SEED.zip"
    "$PYTHON" -m cdmsense.training.twin_data --out "$DATA" --seed "$SEED"
fi
echo "== data: $DATA"

ARGS=(--data "$DATA" --out models --sweep-dir "$WORK/sweep" --seed "$SEED")
if [ "$SWEEP" = "0" ]; then ARGS+=(--no-sweep); fi
"$PYTHON" -m cdmsense.training.build "${ARGS[@]}"
ls -l models
