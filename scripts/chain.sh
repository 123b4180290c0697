#!/usr/bin/env bash
# The four-phase warm-start chain of the paper (appendix "Implementation Details"), one history
# depth at a time, each phase loading the previous phase's adapter by name:
#
#   seed  fresh LoRA, ego-only (0,0,1)                     recipes/train/$CHAIN/seed.toml
#   A     fresh LoRA, pose + ego (1,0,1)  (comparator)     recipes/train/$CHAIN/A.toml
#   B     warm from seed, (1,0,1)                          recipes/train/$CHAIN/B.toml
#   C1    warm from B, modality 5 (0,1,0)                  recipes/train/$CHAIN/C1.toml
#   C2    warm from C1, all three (1,1,1): the deployable  recipes/train/$CHAIN/C2.toml
#
# Usage:
#   bash scripts/chain.sh MODEL_DIR H [STEPS] [FRAMES_DIR] [MANIFEST_DIR] [RUNS_DIR]
#     MODEL_DIR     local Gemma 4 folder (Gemma-4-E2B-it, or `gemnav-model make-tiny DIR`)
#     H             history depth: 0, 2 or 4 (manifests scand_d_h{H}_m*.parquet)
#     STEPS         steps per phase (default: the recipes' 40000); a few for the tiny model
#     FRAMES_DIR    frame store: the folder holding scand/ (default: data/synth/frames, what
#                   `make manifests` writes for the synthetic corpus)
#     MANIFEST_DIR  default: manifests
#     RUNS_DIR      default: runs; phases go to RUNS_DIR/${CHAIN}_h${H}_<crop>/{seed,...,C2}
#   Environment:
#     CHAIN=chain   recipe set under recipes/train/: chain (distance sampler), frame (frame-mode
#                   sampler ablation), crop_top or crop_center (crop-mode ablation: the chain
#                   recipes with crop = "top" / "center")
#     CROP=         override the recipes' crop mode for every phase (stretch, top or center);
#                   unset: each recipe's own (the folder name uses the seed recipe's)
#     EXTRA="..."   more gemnav-train flags for every phase (e.g. "--num-workers 4")
#     TRAIN=...     the trainer (default: the repository's .venv/bin/gemnav-train, else gemnav-train
#                   on PATH); several GPUs: TRAIN="torchrun --nproc-per-node 4 .venv/bin/gemnav-train"
#
# Rerunning the same command continues a chain: finished phases (gemnav.json present) are skipped
# and an interrupted phase resumes from its last checkpoint.
set -euo pipefail

if [[ $# -lt 2 ]]; then
    sed -n '2,33p' "$0" >&2
    exit 2
fi
MODEL_DIR=$1
H=$2
STEPS=${3:-}
FRAMES_DIR=${4:-data/synth/frames}
MANIFEST_DIR=${5:-manifests}
RUNS_DIR=${6:-runs}
CHAIN=${CHAIN:-chain}
CROP=${CROP:-}
read -r -a EXTRA_ARGS <<< "${EXTRA:-}"

HERE=$(cd "$(dirname "$0")/.." && pwd)
if [[ -z "${TRAIN:-}" ]]; then
    if [[ -x "$HERE/.venv/bin/gemnav-train" ]]; then
        TRAIN="$HERE/.venv/bin/gemnav-train"
    elif command -v gemnav-train >/dev/null; then
        TRAIN=gemnav-train
    else
        echo "chain.sh: no gemnav-train: run \`make install\` (it creates $HERE/.venv) or set TRAIN=" >&2
        exit 2
    fi
fi
RECIPES="$HERE/recipes/train/$CHAIN"
[[ -d "$RECIPES" ]] || {
    echo "chain.sh: no recipe set $RECIPES (CHAIN=chain|frame|crop_top|crop_center)" >&2
    exit 2
}
CROP_ARGS=()
if [[ -n "$CROP" ]]; then
    CROP_ARGS=(--crop "$CROP")
    CROP_LABEL=$CROP
else
    CROP_LABEL=$(sed -n 's/^crop *= *"\([a-z]*\)".*/\1/p' "$RECIPES/seed.toml")
    CROP_LABEL=${CROP_LABEL:-stretch}
fi
CHAIN_DIR="$RUNS_DIR/${CHAIN}_h${H}_${CROP_LABEL}"
mkdir -p "$CHAIN_DIR"

phase() {
    local name=$1 out="$CHAIN_DIR/$1" resume=()
    if [[ -f "$out/gemnav.json" ]]; then
        echo "chain.sh: $out is done, skipping" >&2
        return
    fi
    [[ -f "$out/config.json" ]] && resume=(--resume)
    echo "chain.sh: phase $name -> $out" >&2
    # shellcheck disable=SC2086  # TRAIN may be a command with arguments
    $TRAIN --recipe "$RECIPES/$name.toml" --history "$H" --model "$MODEL_DIR" \
        --frames "$FRAMES_DIR" --manifest-dir "$MANIFEST_DIR" --runs-dir "$CHAIN_DIR" \
        --out "$out" ${CROP_ARGS[@]+"${CROP_ARGS[@]}"} ${STEPS:+--steps "$STEPS"} \
        ${resume[@]+"${resume[@]}"} ${EXTRA_ARGS[@]+"${EXTRA_ARGS[@]}"}
}

for name in seed A B C1 C2; do
    phase "$name"
done
echo "chain.sh: done; deployable adapter: $CHAIN_DIR/C2" >&2
