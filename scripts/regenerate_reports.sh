#!/usr/bin/env bash
# Every figure the docs quote, regenerated after the twin or a recipe changed: `make model` (the
# shipped models, their intervals and models/*.report.*), then each evaluation on its own fresh
# campaigns (seeds used nowhere else), then the docs' tables (scripts/docs_tables.py). The
# evaluations are independent: they run as two parallel chains, one per core.
#
#   bash scripts/regenerate_reports.sh            # about 20 min on 2 free cores
#   SKIP_MODELS=1 bash scripts/regenerate_reports.sh   # keep models/ as they are
#
# Environment: PYTHON (.venv/bin/python), SKIP_MODELS (0), FRESH30_SEED (13: the intervals'
# 30-trial check).
set -euo pipefail
cd "$(dirname "$0")/.."

PYTHON=${PYTHON:-.venv/bin/python}
FRESH30_SEED=${FRESH30_SEED:-13}
export PYTHON OMP_NUM_THREADS=1 MKL_NUM_THREADS=1
started=$(date +%s)
mkdir -p build/logs

if [ "${SKIP_MODELS:-0}" != "1" ]; then
    echo "== make model"
    bash scripts/make_models.sh
fi

intervals_fresh30() {
    local out=build/fresh30
    "$PYTHON" -m cdmsense.cli sim-dataset --direct --out "$out" --seed "$FRESH30_SEED" --repeats 6
    # The shipped calibrations as they are (make model's; recalibrating here would drop the
    # full model's partner rule, which make model adds after its fixed radii).
    "$PYTHON" -m cdmsense.training.intervals --no-calibrate \
        --model models/paper.onnx --model models/fast.onnx --model models/full.onnx \
        --check "$out/cdmsense-dataset-seed$FRESH30_SEED.zip" --out docs/data/intervals-fresh30.json
}

chain_a() {
    bash scripts/evaluate_fresh.sh
    bash scripts/evaluate_history.sh
}

chain_b() {
    bash scripts/any_depth.sh
    bash scripts/depth_intervals_blind.sh
    bash scripts/evaluate_scan_fusion.sh
    "$PYTHON" scripts/new_unit.py
    intervals_fresh30
}

echo "== evaluations (logs in build/logs/)"
chain_a > build/logs/chain-a.log 2>&1 &
a=$!
chain_b > build/logs/chain-b.log 2>&1 &
b=$!
status=0
wait "$a" || { echo "regenerate: chain A failed (build/logs/chain-a.log)" >&2; status=1; }
wait "$b" || { echo "regenerate: chain B failed (build/logs/chain-b.log)" >&2; status=1; }
[ "$status" = 0 ] || exit "$status"
# After both chains: it scores the campaigns they made (the fresh sets of both).
bash scripts/partner_intervals.sh > build/logs/partner-intervals.log 2>&1 \
    || { echo "regenerate: partner intervals failed (build/logs/partner-intervals.log)" >&2; exit 1; }
"$PYTHON" scripts/docs_tables.py
echo "regenerate: $(( $(date +%s) - started )) s"
