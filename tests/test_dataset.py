"""The manifest dataset: images (history, current, goal), flip, crop, targets, workers, checks."""
# Fixtures are imported from model_fixtures and rebound as test arguments:
# ruff: noqa: F401, F811

from __future__ import annotations

import shutil
from pathlib import Path

import numpy as np
import pytest
import torch
from model_fixtures import data_dir, tiny_dir, tiny_processor, token_map, write_test_manifest
from torch.utils.data import DataLoader

from gemnav_model.dataset import ManifestDataset, collate_single
from gemnav_model.errors import GemNavModelError
from gemnav_model.images import load_view


def _ds(data_dir: Path, proc, tm, name: str = "m_h2.parquet", **kw) -> ManifestDataset:
    return ManifestDataset(data_dir / "manifests" / name, data_dir / "frames", proc, tm, **kw)


def test_views_flip_and_goal(data_dir: Path, tiny_processor, token_map) -> None:
    ds = _ds(data_dir, tiny_processor, token_map)
    assert ds.history == 2 and len(ds) == 14
    store = ds.stores["synth"]
    for i in range(len(ds)):
        inp = ds.prompt_inputs(i)
        traj, flip = ds.traj[i], bool(ds.flip[i])
        frames = [*ds.hist[i].tolist(), int(ds.t[i])]
        want = [load_view(store.image_path(traj, f)) for f in frames]
        if flip:  # a flipped row mirrors every image, the goal view included
            want = [w[:, ::-1] for w in want]
        got = [*inp.history_views, inp.current_view]
        assert all(np.array_equal(g, w) for g, w in zip(got, want, strict=True))
        assert len(inp.history_views) == 2
        if ds.modality[i] == 4:
            assert inp.goal_view is None and inp.goal_xy_m is not None
        else:
            goal = load_view(store.image_path(ds.goal_traj[i], int(ds.goal_t[i])))
            assert inp.goal_view is not None
            assert np.array_equal(inp.goal_view, goal[:, ::-1] if flip else goal)
            assert (inp.goal_xy_m is None) == (ds.modality[i] == 6)
    # Cross-trajectory negatives take the goal view from goal_traj_id, not the row's trajectory.
    neg = [i for i in range(len(ds)) if ds.target[i] == "goal_unreachable"]
    assert neg and all(ds.goal_traj[i] != ds.traj[i] for i in neg)


def test_crop_mode_reaches_the_views(data_dir: Path, tiny_processor, token_map) -> None:
    ds = _ds(data_dir, tiny_processor, token_map, name="m_h0.parquet", crop="top")
    i = 0
    want = load_view(
        ds.stores["synth"].image_path(ds.traj[i], int(ds.t[i])), crop="top", flip=bool(ds.flip[i])
    )
    assert np.array_equal(ds.prompt_inputs(i).current_view, want)
    stretch = _ds(data_dir, tiny_processor, token_map, name="m_h0.parquet")
    assert not np.array_equal(stretch.prompt_inputs(i).current_view, want)


def test_items_targets_and_workers(data_dir: Path, tiny_processor, token_map) -> None:
    ds = _ds(data_dir, tiny_processor, token_map, name="m_h0.parquet")
    items = [ds[i] for i in range(4)]
    for i, ex in enumerate(items):
        n_t = int((ex["labels"] != -100).sum())
        assert n_t == (18 if ds.target[i] == "trajectory" else 3)
        assert ex["labels"][-n_t:].tolist() == ds.target_ids(i).tolist()
        assert bool(ex["is_trajectory"]) == (ds.target[i] == "trajectory")
        if ds.target[i] == "trajectory":
            assert torch.allclose(
                ex["waypoints"], torch.tensor(ds.waypoints[i], dtype=torch.float32)
            )
    loader = DataLoader(
        ds, batch_size=1, sampler=[0, 1, 2, 3], num_workers=2, collate_fn=collate_single
    )
    for ex, batch in zip(items, loader, strict=True):
        assert torch.equal(batch["input_ids"][0], ex["input_ids"])
        assert torch.equal(batch["pixel_values"], ex["pixel_values"])
    with pytest.raises(GemNavModelError, match="batch 1 per device"):
        collate_single(items[:2])


def test_missing_frames_are_refused_up_front(
    data_dir: Path, tiny_processor, token_map, tmp_path
) -> None:
    frames = tmp_path / "frames"
    shutil.copytree(data_dir / "frames", frames)
    ds = _ds(data_dir, tiny_processor, token_map, name="m_h0.parquet")
    (frames / "synth" / ds.traj[3] / "frames" / f"{int(ds.t[3]):06d}.jpg").unlink()
    with pytest.raises(
        GemNavModelError, match=r"1 frames it needs are missing from the frame store"
    ):
        ManifestDataset(data_dir / "manifests" / "m_h0.parquet", frames, tiny_processor, token_map)
    with pytest.raises(Exception, match="frame store not found"):
        ManifestDataset(
            data_dir / "manifests" / "m_h0.parquet", tmp_path / "nope", tiny_processor, token_map
        )


def test_split_and_history_checks(data_dir: Path, tiny_processor, token_map, tmp_path) -> None:
    with pytest.raises(GemNavModelError, match="no rows with split 'val'"):
        _ds(data_dir, tiny_processor, token_map, split="val")
    with pytest.raises(GemNavModelError, match="history depth 2, the run is configured for h=0"):
        _ds(data_dir, tiny_processor, token_map, history=0)
    path = write_test_manifest(tmp_path / "pose.parquet", n_rows=3, modalities=(4,))
    ds = ManifestDataset(path, data_dir / "frames", tiny_processor, token_map)
    assert all(ds[i]["pixel_values"].shape[0] == 1 for i in range(3))
