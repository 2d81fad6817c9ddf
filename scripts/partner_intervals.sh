#!/usr/bin/env bash
# The full-shape networks' partner intervals (docs/training.md, "Intervals that follow the
# trial"): the full and depth models each scale their 90 % radii by how far the other one's
# estimate is (cdmsense.training.partner_intervals), calibrated by `make model` on its
# single-sample uniform-depth campaign (seed 6). This script checks them on every fresh
# campaign the docs already use and on a BLIND one, seed $BLIND_SEED (78), committed with this
# script before the method's first run on it: generated as "Any depth" generates its uniform
# campaign (30 trials, one serial sample per row), scored with the shipped sidecars as they are.
#
# Campaigns it reuses (rebuilt when missing, byte for byte, by the scripts that own them):
#   build/models/fresh-campaign (make model, seed 3), build/fresh30 (seed 13),
#   build/any-depth/uniform (seed 22), build/depth-blind (seed 77),
#   build/eval/fresh (seed 62793) and build/eval/fresh-runner (seed 48213, through the runner),
#   and make model's calibration campaign (seed 6) for the floor alternatives.
#
# Environment: PYTHON (.venv/bin/python), BLIND_SEED (78), BLIND2_SEED (79),
# WORK (build/partner-blind).
set -euo pipefail
cd "$(dirname "$0")/.."

PYTHON=${PYTHON:-.venv/bin/python}
BLIND_SEED=${BLIND_SEED:-78}
BLIND2_SEED=${BLIND2_SEED:-79}
WORK=${WORK:-build/partner-blind}
export OMP_NUM_THREADS=1 MKL_NUM_THREADS=1
CLI=("$PYTHON" -m cdmsense.cli sim-dataset --direct)

need() {  # need PATH ARGS...: generate the campaign PATH names unless it is there
    local path=$1; shift
    [ -e "$path" ] || "${CLI[@]}" --out "$(dirname "$path")" "$@"
}
BLIND="$WORK/cdmsense-dataset-seed$BLIND_SEED.zip"
need "$BLIND" --seed "$BLIND_SEED" --depths uniform --repeats 6 --samples-per-step 1
BLIND2="$WORK/cdmsense-dataset-seed$BLIND2_SEED.zip"
need "$BLIND2" --seed "$BLIND2_SEED" --depths uniform --repeats 6 --samples-per-step 1
need build/any-depth/uniform/cdmsense-dataset-seed22.zip --seed 22 --depths uniform --repeats 6 \
    --samples-per-step 1
need build/depth-blind/cdmsense-dataset-seed77.zip --seed 77 --depths uniform --repeats 6 \
    --samples-per-step 1
need build/fresh30/cdmsense-dataset-seed13.zip --seed 13 --repeats 6
need build/models/fresh-campaign/cdmsense-dataset-seed3.zip --seed 3
need build/eval/fresh/cdmsense-dataset-seed62793.zip --seed 62793
RUNNER=build/eval/fresh-runner/cdmsense-dataset-seed48213.zip  # through the trial runner: no --direct
[ -e "$RUNNER" ] || "$PYTHON" -m cdmsense.cli sim-dataset --out "$(dirname "$RUNNER")" --seed 48213
CALIBRATION=build/models/depth-calibration/cdmsense-dataset-seed6.zip  # make model's, seed 6
need "$CALIBRATION" --seed 6 --depths uniform --repeats 3 --samples-per-step 1

"$PYTHON" -m cdmsense.training.partner_intervals check \
    --model models/full.onnx --model models/depth.onnx \
    --set "blind seed $BLIND2_SEED (uniform depths, single samples)=$BLIND2" \
    --set "blind seed $BLIND_SEED (uniform depths, single samples)=$BLIND" \
    --set "seed 22 (uniform depths, single samples)=build/any-depth/uniform/cdmsense-dataset-seed22.zip" \
    --set "seed 77 (uniform depths, single samples)=build/depth-blind/cdmsense-dataset-seed77.zip" \
    --set "seed 13 (sections, 30 trials)=build/fresh30/cdmsense-dataset-seed13.zip" \
    --set "seed 3 (sections, make model's check)=build/models/fresh-campaign/cdmsense-dataset-seed3.zip" \
    --set "seed 62793 (sections, evaluate_fresh.sh)=build/eval/fresh/cdmsense-dataset-seed62793.zip" \
    --set "seed 48213 (sections, the trial runner)=$RUNNER" \
    --calibration "$CALIBRATION" \
    --out docs/data/intervals-partner.json
"$PYTHON" scripts/docs_tables.py
