"""Reading generated ids into trajectories / stops / failures, and the step-logit alignment."""

# Fixtures imported from a shared module are redefined as test arguments by design.
# ruff: noqa: F811

from __future__ import annotations

from typing import Any

import numpy as np
import pytest
import torch
from model_fixtures import tiny_dir, tiny_processor, token_map  # noqa: F401

from gemnav_model.errors import GemNavModelError
from gemnav_model.generation import GenerateOptions, generate, parse_generation, stop_ids
from gemnav_model.prompt import PromptInputs, encode
from gemnav_model.tokens import BIN_CENTRES_M, N_BINS

EOS = 1  # the tiny tokenizer's <eos>


def logits_for(bins: list[int], n_steps: int, spread: float = 20.0) -> np.ndarray:
    """(n_steps, 64) value-bin logits peaked at ``bins[j]`` for steps 1..16 (step 0: <bot_traj>)."""
    z = np.zeros((n_steps, N_BINS))
    for j, b in enumerate(bins):
        z[1 + j, b] = spread
    return z


def test_trajectory_both_decodes(token_map: Any) -> None:
    bins = [40, 31, 45, 33, 50, 30, 52, 29, 55, 28, 57, 27, 60, 26, 63, 0]
    ids = [token_map.bot_id, *(token_map.bin_ids[b] for b in bins), token_map.eot_id]
    z = logits_for(bins, len(ids))
    # Step 4 predicts value 4 (y2, bin 33): bins 33 and 34 equally likely -> half-way between.
    z[4, 34] = 20.0
    pred = parse_generation(ids, z, token_map, [EOS])
    assert pred.kind == "trajectory" and pred.tokens == tuple(ids)
    np.testing.assert_allclose(pred.snapped_m, BIN_CENTRES_M[bins])
    expected = BIN_CENTRES_M[bins].copy()
    expected[3] = (BIN_CENTRES_M[33] + BIN_CENTRES_M[34]) / 2
    np.testing.assert_allclose(pred.continuous_m, expected, atol=1e-6)
    assert pred.waypoints("snapped") is pred.snapped_m


def test_continuous_reads_only_the_value_bins(token_map: Any) -> None:
    bins = [32] * 16
    ids = [token_map.bot_id, *(token_map.bin_ids[b] for b in bins), token_map.eot_id]
    z = np.zeros((18, N_BINS))  # uniform over the bins: the mean of all centres, 0 m
    pred = parse_generation(ids, z, token_map)
    np.testing.assert_allclose(pred.continuous_m, 0.0, atol=1e-9)
    np.testing.assert_allclose(pred.snapped_m, BIN_CENTRES_M[32])


@pytest.mark.parametrize("stop", ["goal_reached", "goal_unreachable"])
def test_stop_sequences(token_map: Any, stop: str) -> None:
    ids = [token_map.bot_id, token_map.role_id(stop), token_map.eot_id]
    pred = parse_generation(ids, np.zeros((3, N_BINS)), token_map, [EOS])
    assert pred.kind == stop and pred.snapped_m is None and pred.continuous_m is None


def test_parse_failures_are_invalid_not_errors(token_map: Any) -> None:
    bot, eot, b = token_map.bot_id, token_map.eot_id, token_map.bin_ids
    cases = [
        [],  # nothing generated
        [EOS],  # the model ended at once
        [bot, *b[:15], eot],  # 15 values
        [bot, *b[:16], b[0], eot],  # 17 values
        [bot, *b[:8], token_map.role_id("goal_coord"), *b[:7], eot],  # a role token among values
        [bot, *b[:8], EOS, *b[:8], eot],  # the model's <eos> ends it early
        [bot, token_map.role_id("goal_reached"), b[3], eot],  # stop with extra tokens
        list(range(40, 58)),  # ordinary text tokens
    ]
    for ids in cases:
        pred = parse_generation(ids, np.zeros((max(len(ids), 1), N_BINS)), token_map, [EOS])
        assert pred.kind == "invalid", ids
        assert pred.snapped_m is None and pred.continuous_m is None


def test_logits_must_cover_every_step(token_map: Any) -> None:
    with pytest.raises(GemNavModelError, match="one row of bin logits per generated token"):
        parse_generation([token_map.bot_id] * 5, np.zeros((4, N_BINS)), token_map)


def _prompt(tiny_processor: Any, token_map: Any) -> dict[str, torch.Tensor]:
    rng = np.random.default_rng(3)
    img = rng.integers(0, 256, (224, 224, 3), dtype=np.uint8)
    ex = encode(PromptInputs([], img, None, np.array([2.0, -1.0]), 4), token_map, tiny_processor)
    return {
        k: (v.unsqueeze(0) if k in ("input_ids", "attention_mask", "mm_token_type_ids") else v)
        for k, v in ex.items()
        if k != "labels"
    }


def test_generate_step_logits_align_with_teacher_forcing(
    tiny_dir: Any,
    tiny_processor: Any,
    token_map: Any,
) -> None:
    """Step j's bin logits are the ones that predicted generated token j (checked by re-running
    the prompt + generated ids through one forward), and a forced decode gives 18 tokens."""
    from gemnav_model.loading import load_model

    model = load_model(tiny_dir).eval()
    inputs = _prompt(tiny_processor, token_map)
    ids, bin_logits = generate(model, inputs, token_map, GenerateOptions(force_full=True))
    assert ids.shape == (18,) and bin_logits.shape == (18, N_BINS)
    n_prompt = inputs["input_ids"].shape[1]
    full = torch.cat([inputs["input_ids"], torch.as_tensor(ids)[None]], dim=1)
    with torch.no_grad():
        out = model(
            input_ids=full,
            attention_mask=torch.ones_like(full),
            mm_token_type_ids=torch.cat(
                [inputs["mm_token_type_ids"], torch.zeros(1, 18, dtype=torch.long)], 1
            ),
            pixel_values=inputs["pixel_values"],
            image_position_ids=inputs["image_position_ids"],
        )
    forced = out.logits[0, n_prompt - 1 : n_prompt + 17]  # position p predicts token p + 1
    np.testing.assert_allclose(bin_logits, forced[:, list(token_map.bin_ids)].numpy(), atol=2e-4)
    # Greedy: every generated token is its step's argmax over the full vocabulary (ends suppressed
    # only by force_full, and the tiny model's end ids are not value bins).
    argmax = forced.argmax(-1).numpy()
    ends = set(stop_ids(model, token_map))
    assert all(a == i for a, i in zip(argmax, ids, strict=True) if a not in ends)
