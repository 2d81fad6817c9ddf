#!/usr/bin/env bash
# The scan fusion's evaluation (docs/training.md, "Scan fusion"; issue 15): two held-out scan
# campaigns on the realistic twin with seeds used nowhere else, out of the one-parameter family
# of C-shapes: a block beside the body (S-shapes when the tendon bends it into the block) and
# a tip load; 5 scan trials each (--pattern scan: 4 bend levels per direction, both racks
# sweeping 1..86 mm and back at each), played on the twin's world (--direct). The shipped
# reading model (models/scan-fusion.json, `make model`) fuses them; the shipped full-shape
# network (models/full.onnx) is scored on the same rows; the report goes to
# docs/data/scan-fusion.json and the docs' table is regenerated from it; the scan joints' 90 %
# intervals are checked on the same trials (docs/data/scan-intervals.json).
#
# The intervals are checked once more on a replicate pair of fresh campaigns (seeds
# REPLICATE_SEED and REPLICATE_SEED+1, same shapes, 5 trials each; docs/data/scan-intervals-
# replicate.json): their calibration picked a method among candidates, a second fresh pair shows
# the figures are not that pick's luck on the first.
#
# The alternatives to the shipped radius (docs/training.md, "What else was tried") are calibrated
# on make model's scan calibration campaigns (seeds MODEL_SEED+7 and +8, in MODEL_WORK; made
# here the same way when missing) and scored on the first fresh pair
# (docs/data/scan-intervals-alternatives.json).
#
# Environment: PYTHON (.venv/bin/python), SEED (92001), REPLICATE_SEED (SEED+1000), WORK
# (build/eval-scan), REUSE (0; 1 keeps the campaigns already in WORK: --direct campaigns are
# byte-for-byte the same for a seed), MODEL_SEED (0) and MODEL_WORK (build/models): make model's.
set -euo pipefail
cd "$(dirname "$0")/.."

PYTHON=${PYTHON:-.venv/bin/python}
SEED=${SEED:-92001}
REPLICATE_SEED=${REPLICATE_SEED:-$((SEED + 1000))}
WORK=${WORK:-build/eval-scan}
CLI=("$PYTHON" -m cdmsense.cli)
export OMP_NUM_THREADS=1 MKL_NUM_THREADS=1
mkdir -p "$WORK"

if [ "${REUSE:-0}" != "1" ]; then
    echo "== S-shapes: a block beside the body, seed $SEED"
    "${CLI[@]}" sim-dataset --direct --pattern scan --sections 3 --repeats 5 \
        --out "$WORK/obstacle" --seed "$SEED" --obstacle 30,75,9.3
    echo "== tip load, seed $((SEED + 1))"
    "${CLI[@]}" sim-dataset --direct --pattern scan --sections 3 --repeats 5 \
        --out "$WORK/tip-load" --seed "$((SEED + 1))" --tip-load 0,-0.4 --tip-load-sigma 0.15
    echo "== replicate for the intervals: S-shapes seed $REPLICATE_SEED, tip load $((REPLICATE_SEED + 1))"
    "${CLI[@]}" sim-dataset --direct --pattern scan --sections 3 --repeats 5 \
        --out "$WORK/replicate-obstacle" --seed "$REPLICATE_SEED" --obstacle 30,75,9.3
    "${CLI[@]}" sim-dataset --direct --pattern scan --sections 3 --repeats 5 \
        --out "$WORK/replicate-tip-load" --seed "$((REPLICATE_SEED + 1))" --tip-load 0,-0.4 \
        --tip-load-sigma 0.15
fi

"${CLI[@]}" scan-fusion evaluate --model models/scan-fusion.json --full-model models/full.onnx \
    --set "obstacle=$WORK/obstacle/cdmsense-dataset-seed$SEED.zip" \
    --set "tip-load=$WORK/tip-load/cdmsense-dataset-seed$((SEED + 1)).zip" \
    --out docs/data/scan-fusion.json
# The scan joints' 90 % intervals (calibrated by make model) on the same fresh campaigns.
"$PYTHON" -m cdmsense.training.scan_intervals check --model models/scan-fusion.json \
    --set "obstacle=$WORK/obstacle/cdmsense-dataset-seed$SEED.zip" \
    --set "tip-load=$WORK/tip-load/cdmsense-dataset-seed$((SEED + 1)).zip" \
    --out docs/data/scan-intervals.json
"$PYTHON" -m cdmsense.training.scan_intervals check --model models/scan-fusion.json \
    --set "obstacle=$WORK/replicate-obstacle/cdmsense-dataset-seed$REPLICATE_SEED.zip" \
    --set "tip-load=$WORK/replicate-tip-load/cdmsense-dataset-seed$((REPLICATE_SEED + 1)).zip" \
    --out docs/data/scan-intervals-replicate.json > /dev/null
MODEL_SEED=${MODEL_SEED:-0}
MODEL_WORK=${MODEL_WORK:-build/models}
CAL_OBSTACLE="$MODEL_WORK/scan-calibration-obstacle/cdmsense-dataset-seed$((MODEL_SEED + 7)).zip"
CAL_TIP_LOAD="$MODEL_WORK/scan-calibration-tip-load/cdmsense-dataset-seed$((MODEL_SEED + 8)).zip"
if [ ! -f "$CAL_OBSTACLE" ] || [ ! -f "$CAL_TIP_LOAD" ]; then
    echo "== make model's scan calibration campaigns (seeds $((MODEL_SEED + 7)), $((MODEL_SEED + 8)))"
    "${CLI[@]}" sim-dataset --direct --pattern scan --sections 3 --repeats 3 \
        --out "$MODEL_WORK/scan-calibration-obstacle" --seed "$((MODEL_SEED + 7))" \
        --obstacle 30,75,9.3
    "${CLI[@]}" sim-dataset --direct --pattern scan --sections 3 --repeats 3 \
        --out "$MODEL_WORK/scan-calibration-tip-load" --seed "$((MODEL_SEED + 8))" \
        --tip-load 0,-0.4 --tip-load-sigma 0.15
fi
"$PYTHON" -m cdmsense.training.scan_intervals_alternatives --model models/scan-fusion.json \
    --calibration "$CAL_OBSTACLE" --calibration "$CAL_TIP_LOAD" \
    --set "obstacle=$WORK/obstacle/cdmsense-dataset-seed$SEED.zip" \
    --set "tip-load=$WORK/tip-load/cdmsense-dataset-seed$((SEED + 1)).zip" \
    --out docs/data/scan-intervals-alternatives.json > /dev/null
"$PYTHON" scripts/docs_tables.py
