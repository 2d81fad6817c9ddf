# Sourced (not run) by the history scripts: evaluate_history.sh, evaluate_history_ablation.sh
# and history_intervals.sh score on the same two campaigns, kept in one place here.
#
# - TRAIN: the history model's training campaign, rebuilt byte for byte as `make model` makes it
#   (seed $SEED+2, $MIXED_REPEATS repeats, mixed patterns);
# - FRESH: the fresh mixed-pattern campaign (seed $FRESH_SEED, 4 repeats: each pattern once per
#   section, 20 trials none of the models saw).
#
# Reads PYTHON, SEED (0), MIXED_REPEATS (8), FRESH_SEED (7), WORK (build/history-eval), REUSE
# (0; 1 keeps a campaign already in WORK). `history_campaigns [PREFIX...]` builds them, each
# command behind PREFIX (e.g. `nice -n 19`).
SEED=${SEED:-0}
MIXED_REPEATS=${MIXED_REPEATS:-8}
FRESH_SEED=${FRESH_SEED:-7}
WORK=${WORK:-build/history-eval}
TRAIN="$WORK/mixed/cdmsense-dataset-seed$((SEED + 2)).zip"
FRESH="$WORK/fresh/cdmsense-dataset-seed$FRESH_SEED.zip"

history_campaigns() {
    mkdir -p "$WORK"
    if [ "${REUSE:-0}" != "1" ] || [ ! -e "$TRAIN" ]; then
        echo "== the history model's training campaign (seed $((SEED + 2)), $MIXED_REPEATS repeats)"
        "$@" "$PYTHON" -m cdmsense.cli sim-dataset --direct --out "$WORK/mixed" \
            --seed "$((SEED + 2))" --repeats "$MIXED_REPEATS" --pattern mixed
    fi
    if [ "${REUSE:-0}" != "1" ] || [ ! -e "$FRESH" ]; then
        echo "== fresh mixed-pattern campaign, seed $FRESH_SEED"
        "$@" "$PYTHON" -m cdmsense.cli sim-dataset --direct --out "$WORK/fresh" \
            --seed "$FRESH_SEED" --repeats 4 --pattern mixed
    fi
}
