"""The prompt template byte for byte, rendering, and the supervised positions."""
# Fixtures are imported from model_fixtures and rebound as test arguments:
# ruff: noqa: F401, F811

from __future__ import annotations

import numpy as np
import pytest
from model_fixtures import data_dir, tiny_dir, tiny_processor, token_map

from gemnav_model.errors import GemNavModelError
from gemnav_model.prompt import PromptInputs, display, encode, n_images, render_prompt, user_text
from gemnav_model.tokens import bin_index

IMG = "<|image|>"

# The appendix "Full Prompt Template", typed out independently of gemnav_model/prompt.py.
H0_POSE = """You are a VLA navigation agent. Given a current camera view and either
a goal image or a goal coordinate, output an 8-waypoint trajectory in
the robot-local North/East frame (meters). Emit <goal_reached> instead
of waypoints if the goal is reached.

Current view:
<|image|>

Goal coord: <C><X><Y>

Trajectory:"""

H0_EGO = """You are a VLA navigation agent. Given a current camera view and either
a goal image or a goal coordinate, output an 8-waypoint trajectory in
the robot-local North/East frame (meters). Emit <goal_reached> instead
of waypoints if the goal is reached.

Current view:
<|image|>

Goal view:
<|image|>

Trajectory:"""

H2_EGO_POSE = """You are a VLA navigation agent. Given a current camera view, optional
recent past views, and either a goal image or a goal coordinate, output
an 8-waypoint trajectory in the robot-local North/East frame (meters).
Emit <goal_reached> instead of waypoints if the goal is reached.

Recent views (oldest -> newest, 2 frames):
<|image|>
<|image|>

Current view:
<|image|>

Goal view:
<|image|>

Goal coord: <C><X><Y>

Trajectory:"""

H4_EGO = """You are a VLA navigation agent. Given a current camera view, optional
recent past views, and either a goal image or a goal coordinate, output
an 8-waypoint trajectory in the robot-local North/East frame (meters).
Emit <goal_reached> instead of waypoints if the goal is reached.

Recent views (oldest -> newest, 4 frames):
<|image|>
<|image|>
<|image|>
<|image|>

Current view:
<|image|>

Goal view:
<|image|>

Trajectory:"""


@pytest.mark.parametrize(
    ("h", "modality", "expected"),
    [
        (0, 4, H0_POSE),
        (0, 6, H0_EGO),
        (2, 5, H2_EGO_POSE),
        (4, 6, H4_EGO),
    ],
)
def test_user_text_byte_for_byte(h: int, modality: int, expected: str) -> None:
    coord = "<C><X><Y>" if modality in (4, 5) else None
    assert user_text(h, modality, coord, IMG) == expected
    assert user_text(h, modality, coord, IMG).count(IMG) == n_images(h, modality)


def test_every_modality_and_depth_has_its_blocks() -> None:
    for h in (0, 1, 2, 4):
        for modality in (4, 5, 6):
            coord = "<C><X><Y>" if modality != 6 else None
            text = user_text(h, modality, coord, IMG)
            assert ("Recent views" in text) == (h > 0)
            assert ("Goal view:\n" in text) == (modality in (5, 6))
            assert ("Goal coord: <C><X><Y>\n\nTrajectory:" in text) == (modality in (4, 5))
            assert text.endswith("\n\nTrajectory:")
    with pytest.raises(GemNavModelError, match="modality must be one of"):
        user_text(0, 3, None, IMG)


def test_rendered_as_one_user_turn(tiny_processor, token_map) -> None:
    coord = token_map.goal_coord_text(np.array([2.0, -1.0]))
    text = user_text(2, 5, coord, IMG)
    assert render_prompt(tiny_processor, text) == f"<bos><|turn>user\n{text}<turn|>\n<|turn>model\n"


def _views(n: int) -> list[np.ndarray]:
    rng = np.random.default_rng(n)
    return [rng.integers(0, 255, (224, 224, 3), dtype=np.uint8) for _ in range(n)]


@pytest.mark.parametrize(
    ("modality", "target"), [(4, "trajectory"), (5, "goal_reached"), (6, "goal_unreachable")]
)
def test_only_the_target_is_supervised(
    tiny_processor, token_map, modality: int, target: str
) -> None:
    h = 2
    views = _views(h + 2)
    goal_xy = np.array([3.3, 0.7]) if modality in (4, 5) else None
    wp = np.linspace(-2, 5, 16)
    tgt = token_map.target_ids(target, wp if target == "trajectory" else None)
    inputs = PromptInputs(
        history_views=views[:h],
        current_view=views[h],
        goal_view=views[h + 1] if modality != 4 else None,
        goal_xy_m=goal_xy,
        modality=modality,
    )
    ex = encode(inputs, token_map, tiny_processor, tgt)
    ids, labels = ex["input_ids"], ex["labels"]
    n_t = 18 if target == "trajectory" else 3
    assert ids.shape == labels.shape == ex["attention_mask"].shape == ex["mm_token_type_ids"].shape
    assert (labels[:-n_t] == -100).all()
    assert labels[-n_t:].tolist() == tgt.tolist() == ids[-n_t:].tolist()
    # Every image expands to 64 soft tokens at the tiny budget; one pixel row per image.
    n_img = n_images(h, modality)
    assert int((ids == tiny_processor.tokenizer.image_token_id).sum()) == 64 * n_img
    assert ex["pixel_values"].shape[0] == n_img
    assert int((ex["mm_token_type_ids"] == 1).sum()) == 64 * n_img
    # The goal coordinate sits in the prompt as <goal_coord> <bin x> <bin y> ids.
    prompt = ids[:-n_t].tolist()
    coord_id = token_map.role_id("goal_coord")
    assert (coord_id in prompt) == (goal_xy is not None)
    if goal_xy is not None:
        k = prompt.index(coord_id)
        assert prompt[k + 1 : k + 3] == [token_map.bin_ids[b] for b in bin_index(goal_xy)]


def test_display_collapses_image_tokens(tiny_processor, token_map) -> None:
    views = _views(2)
    inputs = PromptInputs(
        history_views=[], current_view=views[0], goal_view=views[1], goal_xy_m=None, modality=6
    )
    tgt = token_map.target_ids("goal_reached", None)
    ex = encode(inputs, token_map, tiny_processor, tgt)
    shown = display(ex["input_ids"], tiny_processor.tokenizer, ex["labels"])
    assert shown.count("<|image|> x64") == 2
    assert "Current view:\n<|image><|image|> x64<image|>\n\nGoal view:" in shown
    assert shown.endswith("--- target (3 tokens, supervised)\n<unused64> <unused66> <unused65>")


def test_inference_prompt_has_no_target(tiny_processor, token_map) -> None:
    views = _views(1)
    inputs = PromptInputs(
        history_views=[],
        current_view=views[0],
        goal_view=None,
        goal_xy_m=np.array([1.0, 1.0]),
        modality=4,
    )
    ex = encode(inputs, token_map, tiny_processor)
    assert (ex["labels"] == -100).all()
    assert tiny_processor.tokenizer.decode(ex["input_ids"][-7:]).endswith("<|turn>model\n")


def test_show_prompt_and_make_tiny_cli(data_dir, tiny_dir, tmp_path, capsys) -> None:
    from gemnav_model.cli import model_main

    argv = [
        "show-prompt",
        "--manifest",
        str(data_dir / "manifests" / "m_h2.parquet"),
        "--frames",
        str(data_dir / "frames"),
        "--row",
        "1",
        "--model",
        str(tiny_dir),
    ]
    assert model_main(argv) == 0
    out = capsys.readouterr().out
    assert "modality 5 (ego+pose)" in out and "Recent views (oldest -> newest, 2 frames):" in out
    assert out.count("<|image|> x64") == 4  # 2 history + current + goal
    assert "--- target (18 tokens, supervised)" in out and "as values: <bot_traj> " in out
    assert model_main([*argv[:-4], "--row", "99", "--model", str(tiny_dir)]) == 2
    assert "row 99 out of range" in capsys.readouterr().err
    assert model_main(["make-tiny", str(tiny_dir)]) == 2
    assert "already exists; pass --overwrite" in capsys.readouterr().err
