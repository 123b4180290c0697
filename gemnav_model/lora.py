"""LoRA on the language tower only (paper, "Model training and adaptation").

r = 32, alpha = 16, dropout 0 on q/k/v/o and gate/up/down of every language-model layer; the
vision (and any audio) tower has no LoRA targets and stays frozen. The targets are a regex that
peft full-matches against module names: a plain name list would also hit the vision tower's
``Gemma4ClippableLinear`` wrappers, which peft rejects (notes/gemma4.md).
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Any

import torch
from peft import LoraConfig, PeftModel, get_peft_model, set_peft_model_state_dict
from safetensors.torch import load_file

from gemnav_data.framestore import read_json_object
from gemnav_model.errors import GemNavModelError

TARGET_MODULES = (
    r"^model\.language_model\.layers\.\d+\."
    r"(self_attn\.(q_proj|k_proj|v_proj|o_proj)|mlp\.(gate_proj|up_proj|down_proj))$"
)
ADAPTER_CONFIG = "adapter_config.json"
ADAPTER_WEIGHTS = "adapter_model.safetensors"


@dataclass(frozen=True)
class LoraSettings:
    rank: int = 32
    alpha: int = 16
    dropout: float = 0.0

    def peft_config(self) -> LoraConfig:
        return LoraConfig(
            r=self.rank,
            lora_alpha=self.alpha,
            lora_dropout=self.dropout,
            target_modules=TARGET_MODULES,
            bias="none",
        )


def expected_trainable_params(text_config: Any, rank: int) -> int:
    """LoRA parameter count from the text config alone: r * (in + out) per wrapped Linear.

    Follows Gemma4TextAttention / Gemma4TextMLP: full-attention layers use their own head_dim,
    KV-shared layers have no k/v projections, ``attention_k_eq_v`` drops v on full layers, and
    ``use_double_wide_mlp`` doubles the MLP width on KV-shared layers.
    """
    c = text_config
    hidden = c.hidden_size
    total = 0
    for i, layer_type in enumerate(c.layer_types):
        layer = c.per_layer_config[i]
        head_dim, n_kv = layer.head_dim, layer.num_key_value_heads
        shared = c.kv_sharing_modes[i] == "reuse"
        q_out = c.num_attention_heads * head_dim
        total += rank * (hidden + q_out) * 2  # q_proj, o_proj
        if not shared:
            total += rank * (hidden + n_kv * head_dim)  # k_proj
            if not (c.attention_k_eq_v and layer_type != "sliding_attention"):
                total += rank * (hidden + n_kv * head_dim)  # v_proj
        inter = c.intermediate_size * (2 if c.use_double_wide_mlp and shared else 1)
        total += rank * (hidden + inter) * 3  # gate, up, down
    return total


def count_trainable(model: torch.nn.Module) -> int:
    return sum(p.numel() for p in model.parameters() if p.requires_grad)


def apply_lora(model: torch.nn.Module, settings: LoraSettings) -> PeftModel:
    """Wrap the base model; only LoRA weights are trainable afterwards."""
    peft_model = get_peft_model(model, settings.peft_config())
    stray = [
        n
        for n, p in peft_model.named_parameters()
        if p.requires_grad and ("language_model" not in n or "lora_" not in n)
    ]
    if stray:
        raise GemNavModelError(f"LoRA left non-adapter parameters trainable: {stray[:3]}")
    return peft_model


def read_adapter_config(run_dir: str | Path) -> dict[str, Any]:
    path = Path(run_dir) / ADAPTER_CONFIG
    if not path.is_file() or not (Path(run_dir) / ADAPTER_WEIGHTS).is_file():
        raise GemNavModelError(
            f"{run_dir}: no peft adapter ({ADAPTER_CONFIG} + {ADAPTER_WEIGHTS}); "
            "pass the RUN_DIR of a finished gemnav-train run"
        )
    return read_json_object(path, "the adapter is damaged: retrain the run or restore the file")


def load_adapter_weights(
    peft_model: PeftModel, run_dir: str | Path, settings: LoraSettings
) -> None:
    """Copy a saved adapter's weights into ``peft_model`` exactly (warm start).

    Refuses an adapter whose rank, alpha or targets differ from ``settings``, or whose tensors
    do not cover this model's LoRA weights one to one.
    """
    cfg = read_adapter_config(run_dir)
    seen = (cfg.get("r"), cfg.get("lora_alpha"), cfg.get("target_modules"))
    want = (settings.rank, settings.alpha, TARGET_MODULES)
    if seen != want:
        raise GemNavModelError(
            f"{run_dir}: adapter has r={seen[0]}, alpha={seen[1]}, targets {seen[2]!r}; this run "
            f"uses r={want[0]}, alpha={want[1]}; warm-start only between runs with the same "
            "LoRA shape"
        )
    state = load_file(str(Path(run_dir) / ADAPTER_WEIGHTS))
    result: Any = set_peft_model_state_dict(peft_model, state)
    missing = [k for k in result.missing_keys if "lora_" in k]
    unexpected = list(result.unexpected_keys)
    if missing or unexpected:
        raise GemNavModelError(
            f"{run_dir}: adapter tensors do not match this model ({len(missing)} missing, e.g. "
            f"{missing[:1]}; {len(unexpected)} unexpected, e.g. {unexpected[:1]}); it was "
            "trained on another base model"
        )
