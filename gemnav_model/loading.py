"""Load any local Gemma 4 checkpoint folder with its processor, without torchvision.

``Gemma4Processor`` insists on a video processor, which needs torchvision (absent beside the CPU
torch wheel); ``GemNavProcessor`` is the same processor with only the tokenizer and the PIL
image processor (notes/gemma4.md). Everything (the real E2B folder, the tiny test checkpoint)
goes through ``load_model_and_processor``; nothing is fetched from a hub.
"""

from __future__ import annotations

import hashlib
import json
import sys
from pathlib import Path
from typing import Any

import torch
from transformers import AutoTokenizer, Gemma4ForConditionalGeneration
from transformers.models.gemma4.image_processing_pil_gemma4 import Gemma4ImageProcessorPil
from transformers.models.gemma4.processing_gemma4 import Gemma4Processor
from transformers.processing_utils import ProcessorMixin
from transformers.utils import logging as hf_logging

from gemnav_data.progress import choose_mode
from gemnav_model.errors import GemNavModelError

CHAT_TEMPLATE_FILE = "chat_template.jinja"
GEMMA4_MODEL_TYPE = "gemma4"
# Soft-token budgets the Gemma 4 image processor accepts (notes/gemma4.md).
SOFT_TOKEN_BUDGETS = (70, 140, 280, 560, 1120)


class GemNavProcessor(Gemma4Processor):
    """``Gemma4Processor`` without the video processor and audio feature extractor."""

    def __init__(
        self,
        image_processor: Any,
        tokenizer: Any,
        chat_template: str | None = None,
        image_seq_length: int = 280,
        **kwargs: Any,
    ) -> None:
        # What Gemma4Processor.__init__ sets, minus video/audio: its call path reads these.
        self.image_seq_length = image_seq_length
        self.image_token_id = tokenizer.image_token_id
        self.boi_token = tokenizer.boi_token
        self.eoi_token = tokenizer.eoi_token
        self.image_token = tokenizer.image_token
        self.video_token = None  # type: ignore[assignment]
        self.video_token_id = None
        self.audio_seq_length = 0
        self.audio_ms_per_token = 40
        self.audio_token_id = getattr(tokenizer, "audio_token_id", None)
        self.audio_token = getattr(tokenizer, "audio_token", None)
        # validate_inputs raises on every call unless these exist, even for image-only input.
        self.boa_token = getattr(tokenizer, "boa_token", None)
        self.eoa_token = getattr(tokenizer, "eoa_token", None)
        ProcessorMixin.__init__(
            self,
            image_processor=image_processor,
            tokenizer=tokenizer,
            chat_template=chat_template,
            **kwargs,
        )


def read_config(model_dir: str | Path) -> dict[str, Any]:
    """``config.json`` of a model folder; refuses anything that is not a Gemma 4 checkpoint."""
    model_dir = Path(model_dir)
    cfg_path = model_dir / "config.json"
    if not model_dir.is_dir():
        raise GemNavModelError(
            f"{model_dir}: model folder not found; pass --model with a local Gemma 4 checkpoint "
            "folder (or build one with `gemnav-model make-tiny DIR`)"
        )
    if not cfg_path.is_file():
        raise GemNavModelError(f"{model_dir}: no config.json; not a Hugging Face checkpoint folder")
    try:
        cfg: dict[str, Any] = json.loads(cfg_path.read_text())
    except json.JSONDecodeError as exc:
        raise GemNavModelError(f"{cfg_path}: not valid JSON ({exc})") from exc
    model_type = cfg.get("model_type")
    if model_type != GEMMA4_MODEL_TYPE:
        raise GemNavModelError(
            f"{model_dir}: model_type is {model_type!r}, GemNav needs a Gemma 4 image-text "
            f"checkpoint (model_type {GEMMA4_MODEL_TYPE!r}, e.g. Gemma-4-E2B-it)"
        )
    if cfg.get("vision_config") is None:
        raise GemNavModelError(
            f"{model_dir}: Gemma 4 checkpoint without a vision tower; GemNav needs one"
        )
    return cfg


FINGERPRINT_SPAN = 4 << 20  # bytes hashed at each end of a weight file


def model_fingerprint(model_dir: str | Path) -> str:
    """A digest of the config, tokenizer files and each weight file's size, head and tail.

    Hashing 10 GB of weights would take minutes per run; the first and last 4 MiB of every
    shard (which differ between any two trainings or random seeds) plus its size are enough
    to tell checkpoints apart.
    """
    model_dir = Path(model_dir)
    h = hashlib.sha256()
    for name in ("config.json", "tokenizer.json", "tokenizer_config.json", CHAT_TEMPLATE_FILE):
        p = model_dir / name
        if p.is_file():
            h.update(name.encode() + b"\0" + p.read_bytes())
    for p in sorted(model_dir.glob("*.safetensors")):
        size = p.stat().st_size
        h.update(f"{p.name}:{size}".encode())
        with p.open("rb") as f:
            h.update(f.read(FINGERPRINT_SPAN))
            if size > 2 * FINGERPRINT_SPAN:
                f.seek(size - FINGERPRINT_SPAN)
                h.update(f.read(FINGERPRINT_SPAN))
            else:
                h.update(f.read())
    return h.hexdigest()[:16]


def load_processor(model_dir: str | Path, max_soft_tokens: int | None = None) -> GemNavProcessor:
    """Tokenizer + PIL image processor + chat template of a Gemma 4 folder.

    ``max_soft_tokens`` overrides the folder's image-token budget (None keeps it).
    """
    model_dir = Path(model_dir)
    read_config(model_dir)
    if max_soft_tokens is not None and max_soft_tokens not in SOFT_TOKEN_BUDGETS:
        raise GemNavModelError(
            f"max_soft_tokens {max_soft_tokens} is not a Gemma 4 budget; "
            f"use one of {SOFT_TOKEN_BUDGETS}"
        )
    try:
        tokenizer = AutoTokenizer.from_pretrained(str(model_dir), local_files_only=True)
    except (OSError, ValueError) as exc:
        raise GemNavModelError(f"{model_dir}: cannot load the tokenizer ({exc})") from exc
    missing = [
        n for n in ("image_token", "boi_token", "eoi_token") if getattr(tokenizer, n, None) is None
    ]
    if missing:
        raise GemNavModelError(
            f"{model_dir}: tokenizer defines no {missing}; not a Gemma 4 tokenizer"
        )
    # Image-only input still needs these two (Gemma4Processor.validate_inputs); unused otherwise.
    for name, fallback in (("boa_token", "<|audio>"), ("eoa_token", "<audio|>")):
        if getattr(tokenizer, name, None) is None:
            setattr(tokenizer, name, fallback)
    overrides: dict[str, Any] = (
        {} if max_soft_tokens is None else {"max_soft_tokens": max_soft_tokens}
    )
    try:
        image_processor = Gemma4ImageProcessorPil.from_pretrained(
            str(model_dir), local_files_only=True, **overrides
        )
    except OSError as exc:
        raise GemNavModelError(f"{model_dir}: no image processor config ({exc})") from exc
    template_path = model_dir / CHAT_TEMPLATE_FILE
    template = template_path.read_text() if template_path.is_file() else tokenizer.chat_template
    if not template:
        raise GemNavModelError(
            f"{model_dir}: no chat template ({CHAT_TEMPLATE_FILE} or in the tokenizer)"
        )
    return GemNavProcessor(
        image_processor=image_processor,
        tokenizer=tokenizer,
        chat_template=template,
        image_seq_length=int(image_processor.max_soft_tokens),
    )


# How to get a torch that can use a GPU; the Makefile installs the CPU wheel by default.
CUDA_HINT = (
    "install a CUDA build of torch: `make install CUDA=1` (or "
    "`pip install torch==2.13.0 --index-url https://download.pytorch.org/whl/cu128`), "
    "or use device='cpu'"
)


def resolve_device(device: str | torch.device | None) -> torch.device:
    """``auto`` (or None): cuda when torch sees a GPU, else cpu. Asking for cuda where torch
    cannot use one is an error that says how to get a CUDA torch."""
    if device is None or device == "auto":
        return torch.device("cuda" if torch.cuda.is_available() else "cpu")
    try:
        dev = torch.device(device)
    except (RuntimeError, TypeError) as exc:
        raise GemNavModelError(f"device {device!r}: {exc}; use auto, cpu, cuda or cuda:N") from exc
    if dev.type == "cuda":
        if torch.version.cuda is None:
            raise GemNavModelError(
                f"device {str(device)!r}: this torch ({torch.__version__}) is a CPU-only build; "
                + CUDA_HINT
            )
        if not torch.cuda.is_available():
            raise GemNavModelError(
                f"device {str(device)!r}: torch {torch.__version__} has CUDA support but sees no "
                "GPU (check the driver and CUDA_VISIBLE_DEVICES), or use device='cpu'"
            )
        if dev.index is not None and dev.index >= torch.cuda.device_count():
            raise GemNavModelError(
                f"device {str(device)!r}: only {torch.cuda.device_count()} GPU(s) visible"
            )
    return dev


def resolve_dtype(device: str | torch.device, dtype: str | torch.dtype | None) -> torch.dtype:
    """bf16 on a GPU, fp32 on CPU unless asked otherwise."""
    if isinstance(dtype, torch.dtype):
        return dtype
    if dtype in (None, "auto"):
        return torch.bfloat16 if torch.device(device).type == "cuda" else torch.float32
    table = {
        "float32": torch.float32,
        "fp32": torch.float32,
        "bfloat16": torch.bfloat16,
        "bf16": torch.bfloat16,
        "float16": torch.float16,
        "fp16": torch.float16,
    }
    if dtype not in table:
        raise GemNavModelError(f"dtype {dtype!r} unknown; use one of {sorted(table)} or auto")
    return table[dtype]


def quiet_hf_bars() -> None:
    """transformers' own tqdm bars ("Loading weights", "Writing model shards") only on a
    terminal: in a log file they are a spray of carriage returns."""
    if choose_mode(sys.stderr) != "bar":
        hf_logging.disable_progress_bar()


def load_model(
    model_dir: str | Path,
    device: str | torch.device = "cpu",
    dtype: str | torch.dtype | None = None,
) -> Gemma4ForConditionalGeneration:
    model_dir = Path(model_dir)
    device = resolve_device(device)
    read_config(model_dir)
    torch_dtype = resolve_dtype(device, dtype)
    quiet_hf_bars()
    try:
        model = Gemma4ForConditionalGeneration.from_pretrained(
            str(model_dir), dtype=torch_dtype, local_files_only=True
        )
    except (OSError, ValueError) as exc:
        raise GemNavModelError(f"{model_dir}: cannot load the Gemma 4 weights ({exc})") from exc
    moved: Gemma4ForConditionalGeneration = model.to(device)  # type: ignore[arg-type]
    return moved


def load_model_and_processor(
    model_dir: str | Path,
    device: str | torch.device = "cpu",
    dtype: str | torch.dtype | None = None,
    max_soft_tokens: int | None = None,
) -> tuple[Gemma4ForConditionalGeneration, GemNavProcessor]:
    """The model (eval mode) and its processor from a local Gemma 4 folder."""
    processor = load_processor(model_dir, max_soft_tokens=max_soft_tokens)
    model = load_model(model_dir, device=device, dtype=dtype)
    model.eval()
    return model, processor
