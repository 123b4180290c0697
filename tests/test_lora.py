"""LoRA on the language tower only; trainable count; exact warm-start loading; model loading."""
# Fixtures are imported from model_fixtures and rebound as test arguments:
# ruff: noqa: F401, F811

from __future__ import annotations

import json
import shutil
from pathlib import Path

import pytest
import torch
from model_fixtures import tiny_dir

from gemnav_model.errors import GemNavModelError
from gemnav_model.loading import (
    load_model,
    load_model_and_processor,
    load_processor,
    model_fingerprint,
)
from gemnav_model.lora import (
    LoraSettings,
    apply_lora,
    count_trainable,
    expected_trainable_params,
    load_adapter_weights,
)


def test_trainable_count_matches_the_config(tiny_dir: Path) -> None:
    model = load_model(tiny_dir)
    cfg = model.config.get_text_config()
    peft_model = apply_lora(model, LoraSettings(rank=32, alpha=16))
    n = count_trainable(peft_model)
    assert n == expected_trainable_params(cfg, 32)
    # The same by hand for the tiny text config (hidden 64, 2 heads, head_dim 32 / 64 on full
    # layers, 1 KV head, MLP 128, layers 2-3 KV-shared, so no k/v there): r * (in + out) each.
    r = 32
    sliding_qo, full_qo = r * (64 + 64), r * (64 + 128)
    sliding_kv, full_kv = r * (64 + 32), r * (64 + 64)
    mlp = 3 * r * (64 + 128)
    by_hand = (
        (2 * sliding_qo + 2 * sliding_kv + mlp)
        + (2 * full_qo + 2 * full_kv + mlp)
        + (2 * sliding_qo + mlp)
        + (2 * full_qo + mlp)
    )
    assert n == by_hand
    trainable = [name for name, p in peft_model.named_parameters() if p.requires_grad]
    assert trainable and all(".language_model.layers." in t and "lora_" in t for t in trainable)
    assert not any("vision" in name for name, _ in peft_model.named_modules() if "lora_A" in name)
    wrapped = {
        name.rsplit(".lora_A", 1)[0]
        for name, _ in peft_model.named_modules()
        if name.endswith("lora_A")
    }
    assert len(wrapped) == 7 + 7 + 5 + 5  # shared layers have no k_proj / v_proj
    assert (
        count_trainable(apply_lora(load_model(tiny_dir), LoraSettings(rank=64, alpha=16))) == 2 * n
    )


def test_warm_start_loads_the_adapter_exactly(tiny_dir: Path, tmp_path: Path) -> None:
    settings = LoraSettings()
    torch.manual_seed(1)
    source = apply_lora(load_model(tiny_dir), settings)
    with torch.no_grad():
        for p in source.parameters():
            if p.requires_grad:
                p.add_(torch.randn_like(p))  # B starts at zero: make every tensor distinctive
    source.save_pretrained(str(tmp_path / "run"))
    torch.manual_seed(2)
    target = apply_lora(load_model(tiny_dir), settings)
    load_adapter_weights(target, tmp_path / "run", settings)
    src = {n: p for n, p in source.named_parameters() if p.requires_grad}
    dst = {n: p for n, p in target.named_parameters() if p.requires_grad}
    assert src.keys() == dst.keys() and len(src) == 48
    assert all(torch.equal(src[k], dst[k]) for k in src)
    with pytest.raises(GemNavModelError, match=r"r=32, alpha=16, .*this run uses r=64"):
        load_adapter_weights(
            apply_lora(load_model(tiny_dir), LoraSettings(rank=64)),
            tmp_path / "run",
            LoraSettings(rank=64),
        )
    with pytest.raises(GemNavModelError, match="no peft adapter"):
        load_adapter_weights(target, tmp_path, settings)


def test_not_gemma4_folder_is_refused(tiny_dir: Path, tmp_path: Path) -> None:
    other = tmp_path / "llama"
    shutil.copytree(tiny_dir, other)
    cfg = json.loads((other / "config.json").read_text())
    cfg["model_type"] = "llama"
    (other / "config.json").write_text(json.dumps(cfg))
    with pytest.raises(GemNavModelError, match="model_type is 'llama', GemNav needs a Gemma 4"):
        load_model_and_processor(other)
    with pytest.raises(GemNavModelError, match="model folder not found"):
        load_processor(tmp_path / "nowhere")
    (tmp_path / "empty").mkdir()
    with pytest.raises(GemNavModelError, match=r"no config\.json"):
        load_processor(tmp_path / "empty")


def test_loaded_processor_and_fingerprint(tiny_dir: Path) -> None:
    model, proc = load_model_and_processor(tiny_dir)
    assert type(proc.image_processor).__name__ == "Gemma4ImageProcessorPil"
    assert proc.image_processor.max_soft_tokens == 70
    assert load_processor(tiny_dir, max_soft_tokens=280).image_processor.max_soft_tokens == 280
    assert model.config.image_token_id == proc.tokenizer.image_token_id
    assert model.config.get_text_config().vocab_size >= len(proc.tokenizer)
    assert model_fingerprint(tiny_dir) == model_fingerprint(tiny_dir)
    with pytest.raises(GemNavModelError, match="not a Gemma 4 budget"):
        load_processor(tiny_dir, max_soft_tokens=100)
