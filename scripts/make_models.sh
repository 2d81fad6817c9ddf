#!/usr/bin/env bash
# `make model`: rebuild the shipped models in models/ from scratch, reproducibly.
#
# 1. A default campaign (5 sections x 3 repeats, both directions, 578 rows a trial) on the
#    digital twin: `cdmsense sim-dataset` (the trial runner against the twin's firmware, about
#    3 minutes) when this build has it, else the in-process twin generator
#    (cdmsense.training.twin_data, 15 s); the sidecars record which (dataset.source).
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
    echo "== dataset: cdmsense sim-dataset --seed $SEED (default campaign)"
    "$PYTHON" -m cdmsense.cli sim-dataset --out "$WORK/campaign" --seed "$SEED"
    DATA=$(find "$WORK/campaign" -maxdepth 2 -name '*.zip' | sort | head -n 1)
elif "$PYTHON" -c "import cdmsense.trials.simdataset" >/dev/null 2>&1; then
    # The library behind `cdmsense sim-dataset`, before its command is wired.
    echo "== dataset: cdmsense.trials.simdataset.sim_dataset, seed $SEED (default campaign)"
    DATA=$("$PYTHON" - "$WORK/campaign" "$SEED" <<'PY'
import asyncio, sys
from pathlib import Path
from cdmsense.trials.simdataset import sim_dataset
from cdmsense.trials.spec import CampaignSpec
print(asyncio.run(sim_dataset(Path(sys.argv[1]), int(sys.argv[2]), CampaignSpec())))
PY
)
else
    echo "== dataset: no sim-dataset in this build; the in-process twin generator, seed $SEED"
    DATA="$WORK/twin-campaign-seed$SEED.zip"
    "$PYTHON" -m cdmsense.training.twin_data --out "$DATA" --seed "$SEED"
fi
if [ -z "${DATA:-}" ] || [ ! -e "$DATA" ]; then
    echo "make_models: no dataset was written" >&2
    exit 1
fi
echo "== data: $DATA"

ARGS=(--data "$DATA" --out models --sweep-dir "$WORK/sweep" --seed "$SEED")
if [ "$SWEEP" = "0" ]; then ARGS+=(--no-sweep); fi
"$PYTHON" -m cdmsense.training.build "${ARGS[@]}"
ls -l models
