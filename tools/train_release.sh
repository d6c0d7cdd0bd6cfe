#!/usr/bin/env bash
# The one prepared long training run: both networks, then their do-no-harm calibration and the held-out evaluation,
# on the sets and seeds the model card names. Resumable: run it again with the same RUNS folder and each network
# continues from its checkpoint (a finished one only re-exports); sets already rendered are kept. The trainer uses
# CUDA (with mixed precision) when PyTorch sees a GPU, else the CPU; nothing here depends on which.
#
#   tools/train_release.sh RUNS [MINUTES_PER_STAGE] [SVBSDF_CONFIG]
#
# The delighting recipe has two stages: configs/delight_supervised.toml, then configs/delight_identity.toml started
# from the first stage's weights (its `--init`).
#
# Environment: USDMAT (the command, default `usdmat`), CAL_COUNT (scans per calibration set, default 96), COUNT
# (scans per evaluation set, default 24),
# SIZE (their pixels per side, default usdmat synth's). RUNS/models/ ends up holding delight.onnx, svbsdf.onnx and
# calibration.json, ready to copy into usdmat/models/ once the figures in RUNS/eval/*.json earn it.
set -euo pipefail

RUNS=${1:?usage: tools/train_release.sh RUNS [MINUTES_PER_STAGE] [SVBSDF_CONFIG]}
MINUTES=${2:-60}
SVBSDF_CONFIG=${3:-configs/svbsdf_gloss.toml}
USDMAT=${USDMAT:-usdmat}
COUNT=${COUNT:-24}
CAL_COUNT=${CAL_COUNT:-96}
SIZE_ARGS=()
if [ -n "${SIZE:-}" ]; then SIZE_ARGS=(--size "$SIZE"); fi

mkdir -p "$RUNS/models" "$RUNS/eval" "$RUNS/sets"

train() {  # task run-name config [more arguments for a new run]
    local out="$RUNS/$2" more=("${@:4}")
    if [ -f "$out/checkpoint.pt" ]; then more=(--resume); fi
    "$USDMAT" train "$1" --config "$3" --out "$out" --max-minutes "$MINUTES" --quiet "${more[@]}"
    cp "$out/$1.onnx" "$RUNS/models/$1.onnx"
}

synth() {  # name seed args...
    local out="$RUNS/sets/$1" count=$COUNT
    if [[ $1 == cal_* ]]; then count=$CAL_COUNT; fi
    if [ ! -f "$out/index.json" ]; then
        "$USDMAT" synth -o "$out" --count "$count" "${SIZE_ARGS[@]}" --seed "$2" "${@:3}"
    fi
}

train delight delight_supervised configs/delight_supervised.toml
train delight delight_identity configs/delight_identity.toml --init "$RUNS/delight_supervised/checkpoint.pt"
train svbsdf svbsdf "$SVBSDF_CONFIG"

# calibration sets (seeds 8101-8104) and evaluation sets (7001-7004), as in usdmat/models/MODEL_CARD.md
synth cal_mixed 8101 --pool val
synth cal_procedural 8102 --pool none
synth cal_real 8103 --pool val --families real
synth cal_clean 8104 --pool val --clean
synth synth_val 7001 --pool val
synth procedural_val 7002 --pool none
synth real_val 7003 --pool val --families real
synth clean 7004 --pool val --clean
# the second world (Mitsuba 3, the `preview` extra): the synth_val materials, seed for seed
synth mitsuba_val24 7001 --pool val --size 256 --world mitsuba

"$USDMAT" calibrate "$RUNS"/sets/cal_{mixed,procedural,real,clean} --models "$RUNS/models" \
    -o "$RUNS/models/calibration.json"
for set in synth_val procedural_val real_val clean mitsuba_val24; do
    "$USDMAT" eval "$RUNS/sets/$set" --models "$RUNS/models" --json > "$RUNS/eval/$set.json"
done
echo "train_release: models in $RUNS/models, evaluation in $RUNS/eval"
