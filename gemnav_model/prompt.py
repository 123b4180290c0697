"""The prompt of the paper's "Full Prompt Template" appendix, and the tokenized training example.

The user text is the appendix template byte for byte, with the processor's image placeholder
(``<|image|>`` for Gemma 4) on each image line; it is rendered as one user turn through the
model's own chat template (``add_generation_prompt=True``, so it ends with the model-turn
header), the processor expands each placeholder into the image's soft tokens, and the target
(18 or 3 ids, Eq. 2) is appended as token ids. Every prompt position is labelled -100.

Two choices the appendix leaves open, fixed here: "h frames" in the history header is the
number (``Recent views (oldest -> newest, 2 frames):``), and the user text carries the image
placeholders inline (one string content), so the text between images is exactly the template's
whatever a chat template does around image parts. The intro's line breaks are the appendix's.
No end-of-turn token follows the target: generation stops on ``<eot_traj>``.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np
import torch

from gemnav_data.manifest import IMAGE_MODALITIES, MODALITIES, MODALITY_EGO_POSE, MODALITY_POSE
from gemnav_model.errors import GemNavModelError
from gemnav_model.tokens import TokenMap

INTRO_NO_HISTORY = (
    "You are a VLA navigation agent. Given a current camera view and either\n"
    "a goal image or a goal coordinate, output an 8-waypoint trajectory in\n"
    "the robot-local North/East frame (meters). Emit <goal_reached> instead\n"
    "of waypoints if the goal is reached."
)
INTRO_HISTORY = (
    "You are a VLA navigation agent. Given a current camera view, optional\n"
    "recent past views, and either a goal image or a goal coordinate, output\n"
    "an 8-waypoint trajectory in the robot-local North/East frame (meters).\n"
    "Emit <goal_reached> instead of waypoints if the goal is reached."
)
IGNORE_INDEX = -100


def has_goal_image(modality: int) -> bool:
    return int(modality) in IMAGE_MODALITIES


def has_goal_coord(modality: int) -> bool:
    return int(modality) in (MODALITY_POSE, MODALITY_EGO_POSE)


def n_images(history: int, modality: int) -> int:
    """Images in a prompt: h history views, the current view, and the goal view if any."""
    return history + 1 + int(has_goal_image(modality))


def user_text(history: int, modality: int, goal_coord: str | None, image_token: str) -> str:
    """The user-turn text of the template, with ``image_token`` where each image goes."""
    if history < 0:
        raise GemNavModelError(f"history depth must be >= 0, got {history}")
    if int(modality) not in MODALITIES:
        raise GemNavModelError(
            f"modality must be one of {MODALITIES} (4 pose, 5 ego+pose, 6 ego), got {modality}"
        )
    if has_goal_coord(modality) != (goal_coord is not None):
        raise GemNavModelError(
            f"modality {modality}: goal coordinate text given={goal_coord is not None}"
        )
    blocks = [INTRO_HISTORY if history > 0 else INTRO_NO_HISTORY]
    if history > 0:
        views = "\n".join([image_token] * history)
        blocks.append(f"Recent views (oldest -> newest, {history} frames):\n{views}")
    blocks.append(f"Current view:\n{image_token}")
    if has_goal_image(modality):
        blocks.append(f"Goal view:\n{image_token}")
    if goal_coord is not None:
        blocks.append(f"Goal coord: {goal_coord}")
    blocks.append("Trajectory:")
    return "\n\n".join(blocks)


def render_prompt(processor: Any, text: str) -> str:
    """The user text as one user turn through the processor's chat template, model turn open."""
    messages = [{"role": "user", "content": text}]
    rendered: str = processor.apply_chat_template(
        messages, tokenize=False, add_generation_prompt=True
    )
    return rendered


@dataclass(frozen=True)
class PromptInputs:
    """What one row contributes to a prompt, images already prepared (RGB uint8, oldest first)."""

    history_views: Sequence[np.ndarray]
    current_view: np.ndarray
    goal_view: np.ndarray | None
    goal_xy_m: np.ndarray | None  # body frame at t; None when the modality has no coordinate
    modality: int


def prompt_text(inputs: PromptInputs, token_map: TokenMap, processor: Any) -> str:
    coord = None if inputs.goal_xy_m is None else token_map.goal_coord_text(inputs.goal_xy_m)
    text = user_text(len(inputs.history_views), inputs.modality, coord, processor.image_token)
    return render_prompt(processor, text)


def encode(
    inputs: PromptInputs,
    token_map: TokenMap,
    processor: Any,
    target_ids: np.ndarray | None = None,
) -> dict[str, torch.Tensor]:
    """Tokenize one example: ``input_ids``, ``attention_mask``, ``labels`` (1-D, aligned with the
    ids; -100 on every prompt position), ``mm_token_type_ids``, ``pixel_values`` and
    ``image_position_ids`` (one row per image). Without ``target_ids`` it is the inference
    prompt (labels all -100)."""
    if has_goal_image(inputs.modality) != (inputs.goal_view is not None):
        raise GemNavModelError(
            f"modality {inputs.modality}: goal view given={inputs.goal_view is not None}"
        )
    if has_goal_coord(inputs.modality) != (inputs.goal_xy_m is not None):
        raise GemNavModelError(
            f"modality {inputs.modality}: goal coordinate given={inputs.goal_xy_m is not None}"
        )
    images = [*inputs.history_views, inputs.current_view]
    if inputs.goal_view is not None:
        images.append(inputs.goal_view)
    text = prompt_text(inputs, token_map, processor)
    out = processor(text=[text], images=[images], add_special_tokens=False, return_tensors="pt")
    prompt_ids = out["input_ids"][0]
    if has_goal_coord(inputs.modality):
        _check_coord(prompt_ids, token_map, inputs.goal_xy_m)
    target = torch.as_tensor(np.asarray([] if target_ids is None else target_ids, dtype=np.int64))
    n_t = int(target.numel())
    ignore = torch.full((prompt_ids.numel(),), IGNORE_INDEX, dtype=torch.long)
    example = {
        "input_ids": torch.cat([prompt_ids, target]),
        "attention_mask": torch.ones(prompt_ids.numel() + n_t, dtype=torch.long),
        "labels": torch.cat([ignore, target]),
        "mm_token_type_ids": torch.cat(
            [out["mm_token_type_ids"][0], torch.zeros(n_t, dtype=torch.long)]
        ),
        "pixel_values": out["pixel_values"],
        "image_position_ids": out["image_position_ids"],
    }
    return example


def _check_coord(prompt_ids: torch.Tensor, token_map: TokenMap, goal_xy_m: Any) -> None:
    # The coordinate is written as token strings; make sure they became exactly these ids.
    want = torch.as_tensor(token_map.goal_coord_ids(goal_xy_m))
    windows = prompt_ids.unfold(0, 3, 1)
    if not bool((windows == want).all(dim=1).any()):
        raise GemNavModelError(
            "the goal coordinate tokens did not survive tokenization as single ids; "
            "the tokenizer splits <unusedN> strings"
        )


def display(
    input_ids: Sequence[int] | torch.Tensor,
    tokenizer: Any,
    labels: Sequence[int] | torch.Tensor | None = None,
) -> str:
    """What the model sees, readable: image soft tokens collapsed to ``<|image|> xN``; with
    labels, the supervised part is shown after a ``--- target`` line, token by token."""
    ids = [int(i) for i in input_ids]
    image_id = int(tokenizer.image_token_id)
    n_prompt = len(ids)
    if labels is not None:
        lab = [int(x) for x in labels]
        n_prompt = next((i for i, x in enumerate(lab) if x != IGNORE_INDEX), len(ids))
    parts: list[str] = []
    run: list[int] = []
    i = 0
    while i < n_prompt:
        if ids[i] == image_id:
            j = i
            while j < n_prompt and ids[j] == image_id:
                j += 1
            parts.append(tokenizer.decode(run, skip_special_tokens=False))
            parts.append(f"{tokenizer.image_token} x{j - i}")
            run = []
            i = j
            continue
        run.append(ids[i])
        i += 1
    parts.append(tokenizer.decode(run, skip_special_tokens=False))
    shown = "".join(parts)
    if n_prompt < len(ids):
        target = tokenizer.convert_ids_to_tokens(ids[n_prompt:])
        shown += f"\n--- target ({len(ids) - n_prompt} tokens, supervised)\n" + " ".join(target)
    return shown
