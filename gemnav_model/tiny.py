"""A tiny random Gemma 4 checkpoint with a small local tokenizer (tests and the embedded default).

``gemnav-model make-tiny DIR`` writes a normal checkpoint folder (config.json, safetensors,
tokenizer.json + tokenizer_config.json, preprocessor_config.json, chat_template.jinja) that
``loading.load_model_and_processor`` reads back exactly like a downloaded Gemma-4-E2B-it.

Architecture (notes/gemma4.md, "A tiny random Gemma 4"): text vocab 512, hidden 64, 4 layers
(sliding, full, sliding, full), 2 KV-shared layers; vision hidden 32, 2 layers, patch 16,
3x3 pooling; no audio. The tokenizer keeps Gemma's layout for pad/eos/bos (0/1/2), has the
Gemma 4 turn/image/audio/video specials, ``<unused0..98>`` (as Gemma 3 had) and a character
vocabulary with byte fallback, so any text tokenizes.
"""

from __future__ import annotations

import os
import shutil
from pathlib import Path
from typing import Any

import torch
from tokenizers import AddedToken
from transformers import Gemma4Config, Gemma4ForConditionalGeneration
from transformers.models.gemma.tokenization_gemma import GemmaTokenizer
from transformers.models.gemma4.image_processing_pil_gemma4 import Gemma4ImageProcessorPil

from gemnav_model.errors import GemNavModelError
from gemnav_model.loading import CHAT_TEMPLATE_FILE, quiet_hf_bars

VOCAB_SIZE = 512
N_UNUSED = 99
# The image budget of the tiny checkpoint: 70 -> 64 soft tokens for a square image (fast tests).
TINY_MAX_SOFT_TOKENS = 70

BASE_SPECIALS = ("<pad>", "<eos>", "<bos>", "<unk>", "<mask>")
NAMED_SPECIALS = {
    "image_token": "<|image|>",
    "boi_token": "<|image>",
    "eoi_token": "<image|>",
    "audio_token": "<|audio|>",
    "boa_token": "<|audio>",
    "eoa_token": "<audio|>",
}
TURN_SPECIALS = ("<|turn>", "<turn|>", "<|video|>")

# Gemma 4's user-turn layout (notes/gemma4.md): the role "assistant" is written "model", text is
# trimmed, an image part is "\n\n<|image|>\n\n", BOS comes from the template.
CHAT_TEMPLATE = (
    "{{ bos_token }}"
    "{%- for message in messages -%}"
    "{%- set role = 'model' if message['role'] == 'assistant' else message['role'] -%}"
    "{{ '<|turn>' + role + '\\n' }}"
    "{%- if message['content'] is string -%}{{ message['content'] | trim }}"
    "{%- else -%}{%- for item in message['content'] -%}"
    "{%- if item['type'] == 'image' -%}{{ '\\n\\n<|image|>\\n\\n' }}"
    "{%- elif item['type'] == 'text' -%}{{ item['text'] | trim }}{%- endif -%}"
    "{%- endfor -%}{%- endif -%}"
    "{{ '<turn|>\\n' }}"
    "{%- endfor -%}"
    "{%- if add_generation_prompt -%}{{ '<|turn>model\\n' }}{%- endif -%}"
)


# Standard deviation of the tiny model's (tied) token embeddings; see make_tiny.
TINY_EMBED_STD = 0.3


def tiny_tokenizer(n_unused: int = N_UNUSED) -> Any:
    """The small local tokenizer: Gemma 4 specials, ``<unused0..n-1>``, bytes and characters."""
    specials = [*BASE_SPECIALS, *NAMED_SPECIALS.values(), *TURN_SPECIALS]
    unused = [f"<unused{i}>" for i in range(n_unused)]
    vocab: dict[str, int] = {}
    for piece in [
        *specials,
        *unused,
        *(f"<0x{b:02X}>" for b in range(256)),
        "▁",
        *(chr(c) for c in range(33, 127)),
    ]:
        vocab.setdefault(piece, len(vocab))
    if len(vocab) > VOCAB_SIZE:
        raise GemNavModelError(
            f"tiny tokenizer needs {len(vocab)} ids, more than vocab {VOCAB_SIZE}"
        )
    tok: Any = GemmaTokenizer(vocab=vocab, merges=[], extra_special_tokens=dict(NAMED_SPECIALS))
    # Unnormalised, non-special added tokens: otherwise "<unused3>" is split into characters.
    tok.add_tokens([AddedToken(t, special=False, normalized=False) for t in unused])
    tok.add_special_tokens(
        {"extra_special_tokens": list(TURN_SPECIALS)}, replace_extra_special_tokens=False
    )
    tok.chat_template = CHAT_TEMPLATE
    return tok


def tiny_config(tokenizer: Any) -> Gemma4Config:
    ids = {name: int(tokenizer.convert_tokens_to_ids(tok)) for name, tok in NAMED_SPECIALS.items()}
    text = {
        "vocab_size": VOCAB_SIZE,
        "vocab_size_per_layer_input": VOCAB_SIZE,
        "hidden_size": 64,
        "intermediate_size": 128,
        "num_hidden_layers": 4,
        "layer_types": [
            "sliding_attention",
            "full_attention",
            "sliding_attention",
            "full_attention",
        ],
        "num_attention_heads": 2,
        "num_key_value_heads": 1,
        "head_dim": 32,
        "global_head_dim": 64,
        "hidden_size_per_layer_input": 16,
        "num_kv_shared_layers": 2,
        "sliding_window": 64,
        "max_position_embeddings": 4096,
        "final_logit_softcapping": 30.0,
        "pad_token_id": tokenizer.pad_token_id,
        "eos_token_id": tokenizer.eos_token_id,
        "bos_token_id": tokenizer.bos_token_id,
    }
    vision = {
        "hidden_size": 32,
        "intermediate_size": 64,
        "num_hidden_layers": 2,
        "num_attention_heads": 2,
        "num_key_value_heads": 2,
        "head_dim": 16,
        "patch_size": 16,
        "pooling_kernel_size": 3,
        "position_embedding_size": 512,
    }
    return Gemma4Config(
        text_config=text,
        vision_config=vision,
        audio_config=None,
        image_token_id=ids["image_token"],
        boi_token_id=ids["boi_token"],
        eoi_token_id=ids["eoi_token"],
        audio_token_id=ids["audio_token"],
        boa_token_id=ids["boa_token"],
        eoa_token_index=ids["eoa_token"],
        video_token_id=int(tokenizer.convert_tokens_to_ids("<|video|>")),
    )


def make_tiny(
    out_dir: str | Path,
    *,
    seed: int = 0,
    n_unused: int = N_UNUSED,
    max_soft_tokens: int = TINY_MAX_SOFT_TOKENS,
    overwrite: bool = False,
) -> Path:
    """Write the tiny checkpoint folder (through a temporary folder and a rename)."""
    out_dir = Path(out_dir)
    if out_dir.exists() and not overwrite:
        raise GemNavModelError(f"{out_dir}: already exists; pass --overwrite to replace it")
    if not out_dir.parent.is_dir():
        raise GemNavModelError(f"{out_dir.parent}: parent folder does not exist; create it first")
    tmp = out_dir.with_name(f".tmp-{out_dir.name}.{os.getpid()}")
    shutil.rmtree(tmp, ignore_errors=True)
    try:
        tokenizer = tiny_tokenizer(n_unused)
        # fork_rng: building the tiny model must not move the caller's global RNG.
        with torch.random.fork_rng(devices=[]):
            torch.manual_seed(seed)
            model = Gemma4ForConditionalGeneration(tiny_config(tokenizer)).eval()
            # The class initialiser (std 0.02) leaves a 64-wide tied head rows of norm ~0.16:
            # the logits then span about +-1.3 whatever the hidden state, so no training can
            # make one token likely and the tiny model never learns to emit a trajectory.
            # A trained head has well-separated rows; std 0.3 gives logits of +-20.
            with torch.no_grad():
                model.get_input_embeddings().weight.normal_(0.0, TINY_EMBED_STD)
        quiet_hf_bars()
        model.save_pretrained(str(tmp))
        tokenizer.save_pretrained(str(tmp))
        Gemma4ImageProcessorPil(max_soft_tokens=max_soft_tokens).save_pretrained(str(tmp))
        (tmp / CHAT_TEMPLATE_FILE).write_text(CHAT_TEMPLATE)
        if out_dir.exists():
            shutil.rmtree(out_dir)
        os.replace(tmp, out_dir)
    finally:
        shutil.rmtree(tmp, ignore_errors=True)
    return out_dir
