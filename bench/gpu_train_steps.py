"""A few LoRA training steps with gradient checkpointing: steps/s, tokens/s and peak memory.

    python bench/gpu_train_steps.py --device cuda --dtype bf16 --steps 8 --warmup 2   # random E2B
    python bench/gpu_train_steps.py --smoke                                          # tiny, CPU

The step is the trainer's (gemnav_model/train.py): LoRA r=32 on the language tower
(``lora.apply_lora``), gradient checkpointing with ``use_reentrant=False``, one sample per step,
``logits_to_keep = target length + 1``, cross-entropy + 0.1 x auxiliary loss (``loss.batch_loss``),
gradient clipping at 1.0, AdamW. The sample is synthetic with the real shapes: 224x224 views
(h history frames, the current one and a goal view) and an 18-token trajectory target. Prints
one row per history depth (or one JSON object per line with --json).
"""

from __future__ import annotations

import argparse
import json
import tempfile
import time
from pathlib import Path
from typing import Any

import numpy as np
import torch

from gemnav_model.dataset import collate_single
from gemnav_model.latency import E2B_SOFT_TOKENS, random_e2b, tiny_assets
from gemnav_model.loading import load_model, load_processor, resolve_dtype
from gemnav_model.lora import LoraSettings, apply_lora, count_trainable, expected_trainable_params
from gemnav_model.loss import batch_loss
from gemnav_model.prompt import PromptInputs, encode
from gemnav_model.tokens import TokenMap


def sample(processor: Any, token_map: TokenMap, h: int, rng: np.random.Generator) -> dict[str, Any]:
    views = [rng.integers(0, 256, (224, 224, 3), dtype=np.uint8) for _ in range(h + 2)]
    wp = np.stack([0.5 * np.arange(1, 9), rng.normal(0, 0.3, 8)], axis=1).reshape(-1)
    inputs = PromptInputs(views[:h], views[h], views[h + 1], np.array([4.0, -1.0]), 5)
    ex = encode(inputs, token_map, processor, token_map.target_ids("trajectory", wp))
    ex["is_trajectory"] = torch.tensor(True)
    ex["waypoints"] = torch.as_tensor(wp, dtype=torch.float32)
    return collate_single([ex])


def run(args: argparse.Namespace, tmp: Path) -> list[dict[str, Any]]:
    device = torch.device(args.device)
    dtype = resolve_dtype(device, args.dtype)
    if args.smoke:
        model_dir = tiny_assets(tmp)
        processor = load_processor(model_dir)
        model = load_model(model_dir, device=device, dtype=dtype)
        label = "tiny"
    else:
        processor = load_processor(tiny_assets(tmp, E2B_SOFT_TOKENS))
        model = random_e2b(processor.tokenizer, str(device), dtype)
        label = "random-init E2B"
    token_map = TokenMap.from_tokenizer(processor.tokenizer)
    if not args.no_ckpt:
        model.activation_checkpointing_enable(
            activation_checkpointing_kwargs={"use_reentrant": False}
        )
    peft_model = apply_lora(model, LoraSettings())
    n_train = count_trainable(peft_model)
    n_expected = expected_trainable_params(model.config.get_text_config(), LoraSettings().rank)
    params = [p for p in peft_model.parameters() if p.requires_grad]
    opt = torch.optim.AdamW(params, lr=1e-4)
    peft_model.train()
    rng = np.random.default_rng(0)
    rows = []
    for h in args.histories:
        batch = sample(processor, token_map, h, rng)
        if device.type == "cuda":
            torch.cuda.reset_peak_memory_stats(device)
        times, losses = [], []
        for step in range(args.warmup + args.steps):
            t0 = time.perf_counter()
            parts = batch_loss(peft_model, batch, device, dtype, token_map, 0.1)
            parts.loss.backward()
            torch.nn.utils.clip_grad_norm_(params, 1.0)
            opt.step()
            opt.zero_grad(set_to_none=True)
            if device.type == "cuda":
                torch.cuda.synchronize(device)
            if step >= args.warmup:
                times.append(time.perf_counter() - t0)
                losses.append(float(parts.loss.detach()))
        row: dict[str, Any] = {
            "bench": "lora_train_steps",
            "model": label,
            "device": str(device)
            + (f" ({torch.cuda.get_device_name(device)})" if device.type == "cuda" else ""),
            "dtype": str(dtype).replace("torch.", ""),
            "history": h,
            "seq_len": int(batch["input_ids"].shape[1]),
            "steps": args.steps,
            "steps_per_s": len(times) / sum(times),
            # one sample per step: every prompt + target token goes through forward and backward
            "tokens_per_s": int(batch["input_ids"].shape[1]) * len(times) / sum(times),
            "mean_step_ms": 1000 * float(np.mean(times)),
            "loss_first": losses[0],
            "loss_last": losses[-1],
            "trainable_params": n_train,
            "trainable_expected": n_expected,
            "grad_checkpointing": True,
        }
        if device.type == "cuda":
            row["peak_mem_gib"] = torch.cuda.max_memory_allocated(device) / 2**30
        rows.append(row)
        if args.json:
            print(json.dumps(row), flush=True)
    return rows


def main() -> int:
    p = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    p.add_argument("--device", default="cuda" if torch.cuda.is_available() else "cpu")
    p.add_argument("--dtype", default="auto")
    p.add_argument("--steps", type=int, default=8)
    p.add_argument("--warmup", type=int, default=2)
    p.add_argument("--histories", type=lambda s: [int(x) for x in s.split(",")], default=[0, 4])
    p.add_argument("--smoke", action="store_true", help="tiny checkpoint instead of random E2B")
    p.add_argument("--json", action="store_true")
    p.add_argument("--no-ckpt", action="store_true", help="gradient checkpointing off (comparison)")
    args = p.parse_args()
    with tempfile.TemporaryDirectory(prefix="gemnav-train-bench-") as tmp:
        rows = run(args, Path(tmp))
    if not args.json:
        print(
            "| model | device | h | seq | steps/s | tokens/s | step ms | peak GiB "
            "| loss first -> last |"
        )
        print("|---|---|---|---|---|---|---|---|---|")
        for r in rows:
            mem = f"{r['peak_mem_gib']:.1f}" if "peak_mem_gib" in r else "n/a"
            print(
                f"| {r['model']} | {r['device']} | {r['history']} | {r['seq_len']} | "
                f"{r['steps_per_s']:.2f} | {r['tokens_per_s']:.0f} | {r['mean_step_ms']:.0f} | "
                f"{mem} | "
                f"{r['loss_first']:.3f} -> {r['loss_last']:.3f} |"
            )
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
