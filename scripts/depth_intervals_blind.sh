#!/usr/bin/env bash
# The blind check of the depth model's 90 % intervals (docs/training.md, "Intervals at any depth").
#
# Its calibration (the trial-bootstrapped quantile) was chosen after seeing seed 22, so seed 22
# no longer tests it blind. This script was committed, with its seed, before it was first run:
# a campaign no model trained, validated or was calibrated on, and no method was tuned on,
# generated as "Any depth" generates its uniform campaign (30 trials, one serial sample per row),
# scored with the shipped sidecars as they are (--no-calibrate).
#
# Environment: PYTHON (.venv/bin/python), BLIND_SEED (77), WORK (build/depth-blind).
set -euo pipefail
cd "$(dirname "$0")/.."

PYTHON=${PYTHON:-.venv/bin/python}
BLIND_SEED=${BLIND_SEED:-77}
WORK=${WORK:-build/depth-blind}
export OMP_NUM_THREADS=1 MKL_NUM_THREADS=1
mkdir -p "$WORK"

FRESH="$WORK/cdmsense-dataset-seed$BLIND_SEED.zip"
[ -e "$FRESH" ] || "$PYTHON" -m cdmsense.cli sim-dataset --direct --out "$WORK" \
    --seed "$BLIND_SEED" --depths uniform --repeats 6 --samples-per-step 1
"$PYTHON" -m cdmsense.training.intervals --no-calibrate --model models/depth.onnx \
    --model models/full.onnx --check "$FRESH" --out docs/data/intervals-depth-blind.json
"$PYTHON" scripts/docs_tables.py
