#!/usr/bin/env bash
# `make model`: rebuild the shipped models in models/ from scratch, reproducibly.
#
# 1. Two campaigns on the digital twin's realistic profile, played directly on its world
#    (`cdmsense sim-dataset --direct`: the trial protocol of the runner, seconds, byte-for-byte
#    repeatable): the paper's dataset (5 sections x 3 repeats, seed $SEED) for the paper model,
#    and a larger one (5 sections x $REPEATS repeats, seed $SEED+1) for the fast and full models.
# 2. Train paper (width 1024, the paper's way), fast (width 128, with its ablation networks) and
#    full (five joints, width 256), each on one seeded split by trial; export to ONNX, evaluate,
#    time, write models/ and the trade-off (SWEEP=1 adds the width/int8 sweep).
# 3. history (issue 15): a mixed-pattern campaign (partial cycles, reversals, holds; 5 sections x
#    $MIXED_REPEATS repeats, seed $SEED+2) and the history-aware model trained on it
#    (cdmsense.training.history_tcn, a causal TCN; about 60 s of CPU together), then its 90 %
#    intervals on its held-out trials of that campaign (cdmsense.training.history_intervals).
# 4. The depth model: a campaign at depths drawn uniformly over the body (seed $SEED+4,
#    $DEPTH_REPEATS repeats, `--depths uniform`), with the larger campaign's trials added;
#    all five joints from (R_L, R_R, E_L, E_R, depth_mm) (cdmsense.training.build_depth).
# 5. The scan fusion's reading model (models/scan-fusion.json) from a scan campaign, seed
#    $SEED+5, and its scan joints' 90 % intervals (the filter's covariance times a per-joint
#    scale per sweep phase, widened by the profile's uneven bend) calibrated on held-out scan
#    trials, seeds $SEED+7 (a block beside the body: S-shapes) and $SEED+8 (a tip load)
#    (cdmsense.training.scan_intervals).
# The depth model's intervals are calibrated on a single-sample campaign of its own, seed $SEED+6.
# 6. After both: the full and depth models' partner intervals, each scaled by the other's distance,
#    on that campaign (cdmsense.training.partner_intervals).
# Step 2 also calibrates each shipped model's 90 % joint intervals on its held-out trials (into
# its sidecar) and checks their coverage on a fresh campaign, seed $SEED+3, that no model trains
# or calibrates on (models/intervals.json, .md). Each campaign has its own seed: SEED..SEED+8.
#
# Environment: PYTHON (default .venv/bin/python), SEED (0), REPEATS (9), WORK (build/models),
# SWEEP (0), DEPTH_REPEATS (6). One torch thread on purpose: with other jobs on the 2 cores OpenMP spin-waits make
# two threads many times slower, and one thread keeps the run bit-for-bit reproducible.
set -euo pipefail
cd "$(dirname "$0")/.."

PYTHON=${PYTHON:-.venv/bin/python}
SEED=${SEED:-0}
REPEATS=${REPEATS:-9}
WORK=${WORK:-build/models}
SWEEP=${SWEEP:-0}
MIXED_REPEATS=${MIXED_REPEATS:-8}
DEPTH_REPEATS=${DEPTH_REPEATS:-6}
export OMP_NUM_THREADS=1 MKL_NUM_THREADS=1

rm -rf "$WORK"
mkdir -p "$WORK"
started=$(date +%s)

echo "== datasets: the realistic twin, seeds $SEED (paper's dataset) and $((SEED + 1)) ($REPEATS repeats)"
"$PYTHON" -m cdmsense.cli sim-dataset --direct --out "$WORK/paper-campaign" --seed "$SEED"
"$PYTHON" -m cdmsense.cli sim-dataset --direct --out "$WORK/campaign" --seed "$((SEED + 1))" \
    --repeats "$REPEATS"
# The 90 % intervals' check: a fresh campaign (seed $SEED+3) no model trains or calibrates on.
"$PYTHON" -m cdmsense.cli sim-dataset --direct --out "$WORK/fresh-campaign" --seed "$((SEED + 3))"
FRESH_DATA="$WORK/fresh-campaign/cdmsense-dataset-seed$((SEED + 3)).zip"
PAPER_DATA="$WORK/paper-campaign/cdmsense-dataset-seed$SEED.zip"
DATA="$WORK/campaign/cdmsense-dataset-seed$((SEED + 1)).zip"
for f in "$PAPER_DATA" "$DATA" "$FRESH_DATA"; do
    if [ ! -e "$f" ]; then echo "make_models: no dataset $f was written" >&2; exit 1; fi
done

ARGS=(--paper-data "$PAPER_DATA" --data "$DATA" --out models --sweep-dir "$WORK/sweep" --seed "$SEED"
      --fresh-data "$FRESH_DATA")
if [ "$SWEEP" = "1" ]; then ARGS+=(--sweep); fi
# Steps 3-5 do not need step 2's models: they run beside it, one job per core (each one torch
# thread), and their output goes to $WORK/steps-3-5.log, shown when they are done.
"$PYTHON" -m cdmsense.training.build "${ARGS[@]}" &
build_pid=$!

steps_3_to_5() {
    echo "== history: a mixed-pattern campaign, seed $((SEED + 2)) ($MIXED_REPEATS repeats), and the history model"
    "$PYTHON" -m cdmsense.cli sim-dataset --direct --out "$WORK/mixed" --seed "$((SEED + 2))" \
        --repeats "$MIXED_REPEATS" --pattern mixed
    # The shipped history model is the causal TCN (issue 15 item 2, second attempt: the best
    # history variant on fresh trials; docs/training.md "History-aware").
    "$PYTHON" -m cdmsense.training.history_tcn build --data "$WORK/mixed/cdmsense-dataset-seed$((SEED + 2)).zip" \
        --out models --seed "$SEED" --quiet
    # Its 90 % joint intervals: split-conformal on its split's validation and test trials of the
    # same campaign, fed row by row (cdmsense.training.history_intervals, ~5 s).
    "$PYTHON" -m cdmsense.training.history_intervals calibrate --model models/history.onnx \
        --data "$WORK/mixed/cdmsense-dataset-seed$((SEED + 2)).zip"

    echo "== depth model: a campaign at uniform depths, seed $((SEED + 4)) ($DEPTH_REPEATS repeats)"
    "$PYTHON" -m cdmsense.cli sim-dataset --direct --out "$WORK/depth-campaign" --seed "$((SEED + 4))" \
        --depths uniform --repeats "$DEPTH_REPEATS"
    DEPTH_DATA="$WORK/depth-campaign/cdmsense-dataset-seed$((SEED + 4)).zip"
    if [ ! -e "$DEPTH_DATA" ]; then echo "make_models: no dataset $DEPTH_DATA was written" >&2; exit 1; fi
    # Its 90 % intervals are calibrated on single samples, as the stream reads them: a campaign
    # of its own at uniform depths, one sample per row, seed $SEED+6 (15 trials, ~20 s).
    "$PYTHON" -m cdmsense.cli sim-dataset --direct --out "$WORK/depth-calibration" \
        --seed "$((SEED + 6))" --depths uniform --repeats 3 --samples-per-step 1
    "$PYTHON" -m cdmsense.training.build_depth --data "$DEPTH_DATA" --also "$DATA" --out models \
        --seed "$SEED" --quiet \
        --calibrate-on "$WORK/depth-calibration/cdmsense-dataset-seed$((SEED + 6)).zip"

    # 5. The scan fusion's reading model (issue 15): scan trials (bend held, racks sweeping) on the
    #    same twin, seed $SEED+5, 3 trials (~35 s), fitted by least squares (docs/training.md,
    #    "Scan fusion").
    echo "== scan fusion: scan campaign seed $((SEED + 5)), reading model"
    "$PYTHON" -m cdmsense.cli sim-dataset --direct --pattern scan --sections 3 --repeats 3 \
        --out "$WORK/scan-campaign" --seed "$((SEED + 5))"
    "$PYTHON" -m cdmsense.cli scan-fusion fit --data \
        "$WORK/scan-campaign/cdmsense-dataset-seed$((SEED + 5)).zip" --out models/scan-fusion.json
    # Its scan joints' 90 % intervals: held-out scan trials out of the family, 3 with a block
    # beside the body (S-shapes, seed $SEED+7) and 3 with a tip load (seed $SEED+8).
    echo "== scan intervals: held-out scan campaigns, seeds $((SEED + 7)) and $((SEED + 8))"
    "$PYTHON" -m cdmsense.cli sim-dataset --direct --pattern scan --sections 3 --repeats 3 \
        --out "$WORK/scan-calibration-obstacle" --seed "$((SEED + 7))" --obstacle 30,75,9.3
    "$PYTHON" -m cdmsense.cli sim-dataset --direct --pattern scan --sections 3 --repeats 3 \
        --out "$WORK/scan-calibration-tip-load" --seed "$((SEED + 8))" --tip-load 0,-0.4 \
        --tip-load-sigma 0.15
    "$PYTHON" -m cdmsense.training.scan_intervals calibrate --model models/scan-fusion.json \
        --data "$WORK/scan-calibration-obstacle/cdmsense-dataset-seed$((SEED + 7)).zip" \
        --data "$WORK/scan-calibration-tip-load/cdmsense-dataset-seed$((SEED + 8)).zip"
}
steps_3_to_5 > "$WORK/steps-3-5.log" 2>&1 &
steps_pid=$!
failed=0
wait "$build_pid" || { echo "make_models: step 2 (cdmsense.training.build) failed" >&2; failed=1; }
wait "$steps_pid" || { echo "make_models: steps 3-5 failed" >&2; failed=1; }
cat "$WORK/steps-3-5.log"
[ "$failed" = 0 ] || exit 1

# 6. The full and depth models' partner intervals (issue 15, item 4): each one's radii scaled by
#    how far the other's estimate is, calibrated on the single-sample uniform campaign (seed
#    $SEED+6) neither trained on (cdmsense.training.partner_intervals, ~5 s); then the fresh
#    check of step 2 again, now with the full model's radii as the daemon computes them.
echo "== partner intervals: full <-> depth, on seed $((SEED + 6))"
for pair in "full depth" "depth full"; do
    read -r model partner <<< "$pair"
    "$PYTHON" -m cdmsense.training.partner_intervals calibrate --model "models/$model.onnx" \
        --partner "models/$partner.onnx" \
        --calibration "$WORK/depth-calibration/cdmsense-dataset-seed$((SEED + 6)).zip"
done
"$PYTHON" -m cdmsense.training.intervals --no-calibrate --model models/paper.onnx \
    --model models/fast.onnx --model models/full.onnx --check "$FRESH_DATA" \
    --out models/intervals.json > /dev/null
ls -l models
echo "make model: $(( $(date +%s) - started )) s"
