#!/usr/bin/env bash
# Single-GPU check of the deployment path and training, < 10 minutes, nothing downloaded:
#   1. gemnav-bench latency on random-init Gemma-4-E2B (real architecture, bf16): baseline vs
#      optimised (static KV cache + compiled decode step + goal-feature reuse), pose-only and
#      pose+ego, h = 0, 2, 4, with peak GPU memory;
#      every step decoding 18 tokens in both modes (--force-full on: the configurations are
#      comparable) and the tokens of every step compared between the modes;
#   2. LoRA training steps with gradient checkpointing on the same architecture (steps/s,
#      tokens/s, peak memory), h = 0 and 4;
#   3. one table, and the paper's targets on the medians: optimised <= 0.35x baseline and
#      < 421 ms (E2B on an A100: 1768 ms baseline, 421 ms optimised) for the h = 0 configurations.
#   QUANTIZE=int8 (or int4) adds an optimised row per configuration on torchao-quantized weights
#   (needs `pip install torchao`; ~1 more minute; skipped with a message where it cannot run).
#
# Usage (repository root, the project's Python environment with CUDA torch active or in .venv):
#   bash bench/gpu_check.sh              # on the GPU machine; results also in $OUT (or a temp dir)
#   bash bench/gpu_check.sh --smoke      # CPU dry run of the same script with the tiny model
set -euo pipefail
cd "$(dirname "$0")/.."
if [[ -n "${PYTHON:-}" ]]; then PY="$PYTHON"
elif [[ -x .venv/bin/python ]]; then PY=.venv/bin/python
else PY=python; fi
RESULTS="${OUT:-$(mktemp -d)}"
mkdir -p "$RESULTS"
export HF_HUB_OFFLINE=1 TRANSFORMERS_OFFLINE=1 TOKENIZERS_PARALLELISM=false

if [[ "${1:-}" == "--smoke" ]]; then
  LAT=(--tiny --device cpu --runs 3 --warmup 1 --histories 0,2,4 --compile off)
  TRAIN=(--smoke --steps 2 --warmup 1 --histories 0)
  LAT_S=240; TRAIN_S=120
else
  "$PY" -c "import torch, sys; sys.exit(0 if torch.cuda.is_available() else 'gpu_check: torch sees no CUDA device')"
  nvidia-smi --query-gpu=name,memory.total,driver_version --format=csv,noheader || true
  # 15 timed steps x 12 (configuration, mode) pairs: ~3.5 min of baseline steps at ~1.5 s each.
  LAT=(--random-e2b --device cuda --dtype bf16 --runs 15 --warmup 3 --histories 0,2,4)
  TRAIN=(--device cuda --dtype bf16 --steps 6 --warmup 2 --histories 0,4)
  LAT_S=390; TRAIN_S=150
fi
[[ -n "${QUANTIZE:-}" ]] && LAT+=(--quantize "$QUANTIZE") && LAT_S=$((LAT_S + 90))

echo "gpu_check: latency (limit ${LAT_S}s) -> $RESULTS/latency.jsonl" >&2
timeout "$LAT_S" "$PY" -m gemnav_model.latency latency "${LAT[@]}" --json > "$RESULTS/latency.jsonl" \
  || echo "gpu_check: latency stage failed or timed out (partial results kept)" >&2
echo "gpu_check: LoRA training steps (limit ${TRAIN_S}s) -> $RESULTS/train_steps.jsonl" >&2
timeout "$TRAIN_S" "$PY" bench/gpu_train_steps.py "${TRAIN[@]}" --json > "$RESULTS/train_steps.jsonl" \
  || echo "gpu_check: training stage failed or timed out (partial results kept)" >&2

"$PY" - "$RESULTS/latency.jsonl" "$RESULTS/train_steps.jsonl" <<'EOF'
import json, sys

def rows(path):
    try:
        return [json.loads(line) for line in open(path) if line.strip().startswith("{")]
    except FileNotFoundError:
        return []

lat, train = rows(sys.argv[1]), rows(sys.argv[2])
print("| what | config | baseline ms (mean/median/p95) | optimised ms (mean/median/p95) "
      "| opt/base (median) | tokens, steps equal | peak GiB | target |")
print("|---|---|---|---|---|---|---|---|")
by = {}
for r in lat:
    by.setdefault(r["config"], {})[r["mode"]] = r
ok = True
for config, m in by.items():
    b, o = m.get("baseline"), m.get("optimized")
    if not (b and o):
        continue
    ratio = o["median_ms"] / b["median_ms"]
    target = ""
    if config.endswith("h=0") and "cuda" in b["device"]:
        hit = ratio <= 0.35 and o["median_ms"] < 421 and o["tokens_match_baseline"]
        ok &= hit
        target = ("PASS" if hit else "FAIL") + " (<=0.35x, <421 ms, same tokens)"
    mem = max(b.get("peak_mem_gib", 0), o.get("peak_mem_gib", 0))
    print(f"| latency {b['model']} {b['dtype']} | {config} | {b['mean_ms']:.0f}/{b['median_ms']:.0f}/"
          f"{b['p95_ms']:.0f} | {o['mean_ms']:.0f}/{o['median_ms']:.0f}/{o['p95_ms']:.0f} | {ratio:.2f}x | "
          f"{o['n_tokens']}, {o['steps_tokens_equal']}/{o['steps_compared']} | {mem:.1f} | {target} |")
    for mode, q in m.items():
        if mode.startswith("optimized ") and q.get("quantize"):
            qmem = q.get("peak_mem_gib", 0)
            print(f"| latency {q['model']} {q['quantize']} | {config} | | {q['mean_ms']:.0f}/"
                  f"{q['median_ms']:.0f}/{q['p95_ms']:.0f} | {q['median_ms'] / b['median_ms']:.2f}x | "
                  f"{q['n_tokens']}, n/a | {qmem:.1f} | |")
for r in train:
    mem = f"{r['peak_mem_gib']:.1f}" if "peak_mem_gib" in r else "n/a"
    print(f"| LoRA train, grad ckpt, {r['model']} {r['dtype']} | h={r['history']} seq {r['seq_len']} | "
          f"{r['steps_per_s']:.2f} steps/s, {r['tokens_per_s']:.0f} tokens/s ({r['mean_step_ms']:.0f} ms/step) "
          f"| loss {r['loss_first']:.3f} -> {r['loss_last']:.3f} | trainable {r['trainable_params']:,} "
          f"(expected {r['trainable_expected']:,}) | | {mem} | |")
device = (lat or train or [{"device": "?"}])[0]["device"]
print(f"\ndevice: {device}; latency configs: {len(by)}; training rows: {len(train)}")
if lat and "cuda" in device:
    print("targets (h=0):", "PASS" if ok else "FAIL")
EOF
echo "gpu_check: raw results in $RESULTS" >&2
