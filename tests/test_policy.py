"""The robot-facing policy: optimised == baseline tokens, goal-feature reuse, bad inputs."""

# Fixtures imported from a shared module are redefined as test arguments by design.
# ruff: noqa: F811

from __future__ import annotations

import json
import shutil
from pathlib import Path
from typing import Any

import cv2
import numpy as np
import pytest
import torch
from eval_fixtures import run_h0, tiny_policy  # noqa: F401
from model_fixtures import data_dir, tiny_dir  # noqa: F401

from gemnav_model.errors import GemNavModelError
from gemnav_model.generation import GenerateOptions, generate
from gemnav_model.images import decode_view
from gemnav_model.policy import Policy
from gemnav_model.prompt import PromptInputs, encode

RNG = np.random.default_rng(7)
FRAMES = [RNG.integers(0, 256, (72, 128, 3), dtype=np.uint8) for _ in range(5)]
GOAL = RNG.integers(0, 256, (60, 80, 3), dtype=np.uint8)
JPEG = cv2.imencode(".jpg", FRAMES[0])[1].tobytes()


@pytest.mark.parametrize(
    ("goal_image", "goal_xy", "h"),
    [
        (None, (3.0, -1.5), 0),  # pose
        (GOAL, (3.0, -1.5), 2),  # ego+pose, two history frames
        (GOAL, None, 0),  # ego
    ],
)
def test_optimised_equals_baseline_tokens(
    tiny_policy: Any, goal_image: Any, goal_xy: Any, h: int
) -> None:
    opt = tiny_policy.variant(optimized=True, history=h, force_full=True)
    base = tiny_policy.variant(optimized=False, history=h, force_full=True)
    hist = FRAMES[1 : 1 + h]
    # A longer prompt first: the static cache is sized for it, then reused for this one.
    opt.reserve_cache(1000)
    for _ in range(2):  # the second optimised call reuses the cache (and the goal features)
        o = opt.step(FRAMES[0], goal_image=goal_image, goal_xy=goal_xy, history=hist)
        b = base.step(FRAMES[0], goal_image=goal_image, goal_xy=goal_xy, history=hist)
        assert o.raw_tokens == b.raw_tokens and len(o.raw_tokens) == 18
        assert o.kind == b.kind
    assert (
        o.modality
        == {(True, True): 5, (False, True): 4, (True, False): 6}[
            (goal_image is not None, goal_xy is not None)
        ]
    )
    assert o.goal_features_reused == (goal_image is not None)


def test_optimised_logits_equal_baseline(tiny_policy: Any) -> None:
    """Static cache + precomputed image features: the step logits themselves agree."""
    from transformers import StaticCache
    from transformers.modeling_outputs import BaseModelOutputWithPooling

    pol = tiny_policy
    views = [pol._prepare("x", f) for f in (FRAMES[0], GOAL)]
    ex = encode(
        PromptInputs([], views[0], views[1], np.array([2.0, 1.0]), 5), pol.token_map, pol.processor
    )
    text_in = {k: ex[k][None] for k in ("input_ids", "attention_mask", "mm_token_type_ids")}
    opts = GenerateOptions(force_full=True)
    ids_a, z_a = generate(
        pol.model,
        {
            **text_in,
            "pixel_values": ex["pixel_values"],
            "image_position_ids": ex["image_position_ids"],
        },
        pol.token_map,
        opts,
    )
    with torch.no_grad():
        cur = pol.model.get_image_features(
            ex["pixel_values"][:1], ex["image_position_ids"][:1]
        ).pooler_output
        goal = pol.model.get_image_features(
            ex["pixel_values"][1:], ex["image_position_ids"][1:]
        ).pooler_output
    cache = StaticCache(config=pol.model.config.get_text_config(decoder=True), max_cache_len=1500)
    mm = {"image": BaseModelOutputWithPooling(pooler_output=tuple(cur) + tuple(goal))}
    ids_b, z_b = generate(
        pol.model, text_in, pol.token_map, opts, cache=cache, mm_encoder_outputs=mm
    )
    np.testing.assert_array_equal(ids_a, ids_b)
    np.testing.assert_allclose(z_a, z_b, atol=1e-4)


def test_goal_feature_reuse_equals_recompute(tiny_policy: Any) -> None:
    pol = tiny_policy.variant(optimized=True)
    pol.clear_goal_cache()
    first = pol.step(FRAMES[0], goal_image=GOAL)
    assert not first.goal_features_reused
    ((_key, cached),) = pol._rt.goal_feats.items()
    again = pol.step(FRAMES[1], goal_image=GOAL)  # new current frame, same goal
    assert again.goal_features_reused
    fresh = pol.variant(optimized=False).step(FRAMES[1], goal_image=GOAL)
    assert again.raw_tokens == fresh.raw_tokens
    # The cached tensor is what the vision tower gives for that goal view now.
    view = pol._prepare("goal", GOAL)
    px = pol.processor.image_processor([view], return_tensors="pt")
    with torch.no_grad():
        recomputed = pol.model.get_image_features(
            px["pixel_values"], px["image_position_ids"]
        ).pooler_output
    torch.testing.assert_close(cached[0], recomputed[0])
    # One changed pixel is another goal: features recomputed, not reused.
    other = GOAL.copy()
    other[0, 0, 0] ^= 1
    assert not pol.step(FRAMES[1], goal_image=other).goal_features_reused


@pytest.mark.slow
def test_compiled_decode_equals_baseline(tiny_policy: Any) -> None:
    """torch.compile on the decode step (the CUDA default; ~30 s to compile on this CPU)."""
    comp = tiny_policy.variant(optimized=True, compile=True, force_full=True)
    base = tiny_policy.variant(optimized=False, force_full=True)
    for frame in FRAMES[:2]:
        assert (
            comp.step(frame, goal_xy=(5.0, 2.0)).raw_tokens
            == base.step(frame, goal_xy=(5.0, 2.0)).raw_tokens
        )


def test_goal_outside_bins_is_clamped_and_reported(tiny_policy: Any) -> None:
    with pytest.warns(UserWarning, match="clamped"):
        out = tiny_policy.step(FRAMES[0], goal_xy=(22.0, -40.0))
    assert out.goal_clamped and out.warnings
    np.testing.assert_array_equal(out.goal_xy_m, [15.0, -15.0])
    inside = tiny_policy.step(FRAMES[0], goal_xy=(15.0, -15.0))
    assert not inside.goal_clamped and inside.raw_tokens == out.raw_tokens


@pytest.mark.parametrize(
    ("kwargs", "match"),
    [
        ({"current_image": FRAMES[0]}, "no goal"),
        ({"current_image": FRAMES[0][:, :, 0], "goal_xy": (1, 0)}, "expected HxWx3"),
        (
            {"current_image": np.dstack([FRAMES[0], FRAMES[0][:, :, :1]]), "goal_xy": (1, 0)},
            "expected HxWx3",
        ),
        ({"current_image": FRAMES[0].astype(np.float32), "goal_xy": (1, 0)}, "dtype float32"),
        ({"current_image": FRAMES[0][:8, :8], "goal_xy": (1, 0)}, "at least 16 px"),
        ({"current_image": FRAMES[0], "goal_image": GOAL[:, :, :2]}, "goal_image has shape"),
        ({"current_image": FRAMES[0].tolist(), "goal_xy": (1, 0)}, "numpy HxWx3"),
        ({"current_image": FRAMES[0], "goal_xy": (1.0, float("nan"))}, "two finite numbers"),
        ({"current_image": FRAMES[0], "goal_xy": (1.0, 2.0, 3.0)}, "two finite numbers"),
        ({"current_image": FRAMES[0], "goal_xy": (1, 0), "history": [FRAMES[1]]}, "window is h=0"),
        ({"current_image": b"not a jpeg", "goal_xy": (1, 0)}, "current_image: not a complete JPEG"),
        ({"current_image": JPEG[:-40], "goal_xy": (1, 0)}, "current_image: not a complete JPEG"),
        ({"current_image": "/no/such/frame.jpg", "goal_xy": (1, 0)}, "cannot read image file"),
        ({"current_image": FRAMES[0], "goal_image": b"\xff\xd8"}, "goal_image: not a complete"),
    ],
)
def test_bad_inputs_are_clear_errors(tiny_policy: Any, kwargs: dict[str, Any], match: str) -> None:
    with pytest.raises(GemNavModelError, match=match):
        tiny_policy.step(**kwargs)


def test_history_rules(tiny_policy: Any) -> None:
    h2 = tiny_policy.variant(optimized=True, history=2)
    with pytest.raises(GemNavModelError, match="window is h=2"):
        h2.step(FRAMES[0], goal_xy=(1, 0), history=[FRAMES[1]])
    with pytest.raises(GemNavModelError, match="same camera"):
        h2.step(FRAMES[0], goal_xy=(1, 0), history=[FRAMES[1], FRAMES[2][:60]])
    small = cv2.imencode(".jpg", GOAL)[1].tobytes()
    with pytest.raises(
        GemNavModelError, match=r"history\[1\] is 80x60 JPEG, the current frame 128x72"
    ):
        h2.step(JPEG, goal_xy=(1, 0), history=[JPEG, small])
    out = h2.step(FRAMES[0], goal_xy=(1, 0), history=[FRAMES[1], FRAMES[2]])
    assert out.history == 2


def test_jpeg_bytes_and_paths_decode_as_in_training(tiny_policy: Any, tmp_path: Path) -> None:
    """JPEG bytes or a file path go through images.decode_view, the training decoder."""
    path = tmp_path / "frame.jpg"
    path.write_bytes(JPEG)
    pol = tiny_policy.variant(optimized=True)
    want = decode_view(JPEG, crop=pol.crop, size=pol.image_size)
    for given in (JPEG, bytearray(JPEG), memoryview(JPEG), path, str(path)):
        np.testing.assert_array_equal(pol._prepare("current_image", given), want)
    pol.clear_goal_cache()
    a = pol.step(JPEG, goal_image=path, goal_xy=(2.0, 1.0))
    b = pol.step(bytearray(JPEG), goal_image=JPEG, goal_xy=(2.0, 1.0))
    assert not a.goal_features_reused and b.goal_features_reused  # same bytes: same goal
    assert a.raw_tokens == b.raw_tokens
    base = pol.variant(optimized=False).step(path, goal_image=JPEG, goal_xy=(2.0, 1.0))
    assert base.raw_tokens == a.raw_tokens


def test_adapter_load_and_mismatch(run_h0: Path, tiny_dir: Path, tmp_path: Path) -> None:
    pol = Policy.load(adapter_dir=run_h0, compile=False)  # base model from gemnav.json
    assert pol.history == 0 and pol.crop == "stretch" and pol.run_info is not None
    # The adapter is live: its LoRA layers sit inside the model the policy runs.
    assert any("lora_A" in n for n, _ in pol.model.named_parameters())
    assert pol.step(FRAMES[0], goal_xy=(2.0, 0.0)).modality == 4

    bad_fp = tmp_path / "bad_fp"
    shutil.copytree(run_h0, bad_fp)
    info = json.loads((bad_fp / "gemnav.json").read_text())
    info["base_model"]["fingerprint"] = "0" * 16
    (bad_fp / "gemnav.json").write_text(json.dumps(info))
    with pytest.raises(GemNavModelError, match="fingerprint"):
        Policy.load(tiny_dir, bad_fp)

    bad_map = tmp_path / "bad_map"
    shutil.copytree(run_h0, bad_map)
    info = json.loads((bad_map / "gemnav.json").read_text())
    info["token_map"]["value_bins"][0], info["token_map"]["value_bins"][1] = (
        info["token_map"]["value_bins"][1],
        info["token_map"]["value_bins"][0],
    )
    (bad_map / "gemnav.json").write_text(json.dumps(info))
    with pytest.raises(GemNavModelError, match="token mapping differs"):
        Policy.load(tiny_dir, bad_map)

    with pytest.raises(GemNavModelError, match="give a model folder"):
        Policy.load()
