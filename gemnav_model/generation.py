"""Greedy generation of one target sequence and its reading into waypoints or a stop signal.

One ``generate`` call gives both decode modes of the paper's "Decode mode" appendix: the
generated ids (argmax, bin-snapped: each value token's bin centre) and the raw logits of every
step (``output_logits=True``), whose 64 value-bin entries at each value position give the
continuous decode (softmax expectation over bin centres, Eq. 3). Raw logits are the model's
(soft-capped) outputs before any logits processor, so forcing a full-length decode for a
benchmark does not change them.

Generation stops at ``<eot_traj>`` or the model's own end tokens, after at most 18 new tokens
(``<bot_traj>``, 16 values, ``<eot_traj>``). Anything that is not a well-formed trajectory or
stop sequence is ``invalid``: counted by the evaluator, never raised.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np
import torch

from gemnav_model.errors import GemNavModelError
from gemnav_model.metrics import INVALID
from gemnav_model.tokens import N_VALUES, TRAJECTORY_LEN, TokenMap, decode_continuous

MAX_NEW_TOKENS = TRAJECTORY_LEN  # 18
DECODE_MODES = ("continuous", "snapped")


@dataclass(frozen=True)
class Prediction:
    """One generated sequence read back; both decode modes of one generation."""

    kind: str  # trajectory | goal_reached | goal_unreachable | invalid
    tokens: tuple[int, ...]  # the generated ids, prompt excluded
    snapped_m: np.ndarray | None  # (16,) x1, y1, ..., y8: centres of the generated bins
    continuous_m: np.ndarray | None  # (16,) softmax expectation over bin centres

    def waypoints(self, decode: str) -> np.ndarray | None:
        if decode not in DECODE_MODES:
            raise GemNavModelError(f"decode mode must be one of {DECODE_MODES}, got {decode!r}")
        return self.continuous_m if decode == "continuous" else self.snapped_m

    def same_as(self, other: Prediction) -> bool:
        """Equal tokens and (to float tolerance) equal waypoints."""
        if self.kind != other.kind or self.tokens != other.tokens:
            return False
        for a, b in ((self.snapped_m, other.snapped_m), (self.continuous_m, other.continuous_m)):
            if a is None or b is None:
                if (a is None) != (b is None):
                    return False
            elif not np.allclose(a, b, atol=1e-4):
                return False
        return True


def stop_ids(model: Any, token_map: TokenMap) -> list[int]:
    """``<eot_traj>`` first, then the model's own end-of-sequence ids (``<eos>``, ``<turn|>``)."""
    eos = model.generation_config.eos_token_id
    eos_list = [] if eos is None else [eos] if isinstance(eos, int) else list(eos)
    return [token_map.eot_id, *(int(i) for i in eos_list if int(i) != token_map.eot_id)]


def parse_generation(
    new_ids: Sequence[int], bin_logits: np.ndarray, token_map: TokenMap, end_ids: Sequence[int] = ()
) -> Prediction:
    """Read generated ids (and the ``(n_steps, 64)`` value-bin logits of each step) back.

    The sequence is cut at the first of ``end_ids`` other than ``<eot_traj>`` (a model end
    token), then read by ``TokenMap.decode_ids``. For a trajectory, the 16 value tokens are the
    ones after ``<bot_traj>`` (or from the start, where ``decode_ids`` accepts none); step j's
    logits predicted new token j, so those steps' bin logits give the continuous decode.
    """
    ids = [int(i) for i in new_ids]
    logits = np.asarray(bin_logits, np.float64)
    if logits.ndim != 2 or logits.shape[0] < len(ids):
        raise GemNavModelError(
            f"need one row of bin logits per generated token ({len(ids)}), got shape {logits.shape}"
        )
    cut = next((k for k, i in enumerate(ids) if i in end_ids and i != token_map.eot_id), len(ids))
    body = ids[:cut]
    decoded = token_map.decode_ids(body)
    if decoded.kind != "trajectory" or decoded.waypoints_m is None:
        kind = decoded.kind if decoded.kind != "invalid" else INVALID
        return Prediction(kind, tuple(ids), None, None)
    start = body.index(token_map.bot_id) + 1 if token_map.bot_id in body else 0
    continuous = decode_continuous(logits[start : start + N_VALUES])
    return Prediction(
        "trajectory", tuple(ids), np.asarray(decoded.waypoints_m, np.float64), continuous
    )


@dataclass(frozen=True)
class GenerateOptions:
    """How ``generate`` runs; none of it changes the greedy tokens."""

    max_new_tokens: int = MAX_NEW_TOKENS
    force_full: bool = False  # suppress every end token: always max_new_tokens (benchmarks)
    compile: bool = False  # compile the decode step (needs a static cache)
    compile_mode: str | None = (
        None  # torch.compile mode; None: reduce-overhead on CUDA, default on CPU
    )


def _compile_config(model: Any, options: GenerateOptions) -> Any:
    from transformers import CompileConfig

    cuda = model.device.type == "cuda"
    mode = options.compile_mode or ("reduce-overhead" if cuda else "default")
    cfg = CompileConfig(fullgraph=False, mode=mode)
    if not cuda:
        cfg._compile_all_devices = True  # type: ignore[assignment]  # transformers auto-compiles on accelerators only
    return cfg


def generate(
    model: Any,
    inputs: Mapping[str, Any],
    token_map: TokenMap,
    options: GenerateOptions = GenerateOptions(),
    *,
    cache: Any = None,
    mm_encoder_outputs: Mapping[str, Any] | None = None,
) -> tuple[np.ndarray, np.ndarray]:
    """Greedy decode of one prompt (batch 1); returns the new ids ``(n,)`` and the value-bin
    logits of each step ``(n, 64)``.

    ``inputs`` holds ``input_ids``, ``attention_mask``, ``mm_token_type_ids`` (batch axis) and
    either ``pixel_values`` + ``image_position_ids`` or, with ``mm_encoder_outputs``, neither.
    ``cache`` is a (reset) ``StaticCache`` to decode into; without it a dynamic cache is used.
    """
    if options.compile and cache is None:
        raise GemNavModelError("compiling the decode step needs a static cache (pass cache=)")
    ends = stop_ids(model, token_map)
    kwargs: dict[str, Any] = dict(inputs)
    if mm_encoder_outputs is not None:
        kwargs["mm_encoder_outputs"] = dict(mm_encoder_outputs)
    if cache is not None:
        kwargs["cache"] = cache  # transformers 5 name (past_key_values is deprecated)
    if options.compile:
        kwargs["compile_config"] = _compile_config(model, options)
    else:
        kwargs["disable_compile"] = True
    if options.force_full:
        kwargs["min_new_tokens"] = options.max_new_tokens
    pad = model.generation_config.pad_token_id
    with torch.no_grad():
        out = model.generate(
            **kwargs,
            max_new_tokens=options.max_new_tokens,
            do_sample=False,
            num_beams=1,
            eos_token_id=ends,
            pad_token_id=ends[0] if pad is None else pad,
            output_logits=True,
            return_dict_in_generate=True,
            top_k=None,
            top_p=None,
        )
    n_prompt = int(inputs["input_ids"].shape[1])
    new_ids = out.sequences[0, n_prompt:].cpu().numpy().astype(np.int64)
    bins = torch.as_tensor(token_map.bin_ids, device=out.logits[0].device)
    bin_logits = torch.stack([step[0, bins] for step in out.logits]).float().cpu().numpy()
    return new_ids, bin_logits
