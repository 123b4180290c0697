"""Weight-only quantization of the language tower for ``gemnav-bench latency --quantize``.

Served by torchao (``quantize_`` with ``Int8WeightOnlyConfig`` / ``Int4WeightOnlyConfig``), a
maintained library, installed as the optional extra ``quantize``. ``quantize_model`` changes
the model in place and returns ``None``, or returns the reason it cannot (torchao missing, or
torchao has no kernel for this scheme on this device: int4 weight-only needs CUDA), so the
bench skips that row with the reason rather than failing. Quantized weights change the logits,
so a quantized row's tokens are not expected to equal the baseline's.
"""

from __future__ import annotations

from typing import Any

QUANT_SCHEMES = ("int8", "int4")


def quantize_model(model: Any, scheme: str) -> str | None:
    """Quantize the linear layers of ``model``'s language tower in place (int4: those whose
    input width is a multiple of its group size 128); ``None`` on success, else why not."""
    if scheme not in QUANT_SCHEMES:
        return f"unknown scheme {scheme!r} (valid: {', '.join(QUANT_SCHEMES)})"
    try:
        from torchao.quantization import (
            Int4WeightOnlyConfig,
            Int8WeightOnlyConfig,
            quantize_,
        )
    except ImportError:
        return "torchao is not installed (pip install 'gemnav[quantize]')"
    device = next(model.parameters()).device
    if scheme == "int4" and device.type != "cuda":
        return f"torchao int4 weight-only has no kernel on {device.type} (it needs CUDA)"
    config = Int8WeightOnlyConfig() if scheme == "int8" else Int4WeightOnlyConfig(group_size=128)
    language = model.model.language_model if hasattr(model, "model") else model

    import torch

    def is_linear(module: Any, fqn: str) -> bool:
        if not isinstance(module, torch.nn.Linear):
            return False
        return scheme == "int8" or module.in_features % 128 == 0

    chosen = [n for n, m in language.named_modules() if is_linear(m, n)]
    if not chosen:
        return f"no linear layer of the language tower suits {scheme}"
    try:
        quantize_(language, config, filter_fn=is_linear)
    except (RuntimeError, NotImplementedError, ValueError, TypeError) as exc:
        first = str(exc).strip().splitlines()[0] if str(exc).strip() else type(exc).__name__
        return f"torchao {scheme} failed on {device.type}: {first}"
    plain = [
        n
        for n, m in language.named_modules()
        if n in chosen and type(m.weight) is torch.nn.Parameter
    ]
    if plain:
        return f"torchao left {len(plain)} of {len(chosen)} layers unquantized (first {plain[0]})"
    return None
