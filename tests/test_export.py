"""``gemnav-data export --format vnt``: read back as visualnav-transformer's loader reads it.

The reader here follows ``vint_train/data/vint_dataset.py`` and ``data_utils.get_data_path``:
``traj_names.txt`` split on newlines (empty names dropped), ``<data_folder>/<name>/traj_data.pkl``
unpickled, ``<data_folder>/<name>/<t>.jpg`` for frame t; positions and yaw are compared with
each trajectory's poses.parquet read with pandas, images byte for byte with the store's files.
"""

from __future__ import annotations

import os
import pickle
import shutil
import sys
from pathlib import Path

import cv2
import numpy as np
import pandas as pd
import pytest
from manifest_fixtures import walking_store

from gemnav_data.cli import main


@pytest.fixture(scope="module")
def store(tmp_path_factory: pytest.TempPathFactory) -> Path:
    root = walking_store(tmp_path_factory.mktemp("frames") / "scand", n_groups=4,
                         segs_per_group=2, n_frames=60)
    for traj in sorted(p for p in root.iterdir() if p.is_dir()):
        for i, f in enumerate(sorted((traj / "frames").iterdir())):  # a distinct JPEG per frame
            img = np.full((48, 64, 3), i * 4 % 256, np.uint8)
            img[: i % 48, :5] = 255
            f.write_bytes(cv2.imencode(".jpg", img)[1].tobytes())
    return root


def _vnt_load(data_folder: Path, split_folder: Path) -> dict[str, dict]:
    with open(split_folder / "traj_names.txt") as f:
        names = f.read().split("\n")
    if "" in names:
        names.remove("")
    out = {}
    for name in names:
        with open(os.path.join(data_folder, name, "traj_data.pkl"), "rb") as f:
            traj = pickle.load(f)  # the format's own reader: VNT loads exactly this
        out[name] = traj
    return out


def _export(store: Path, out: Path, *flags: str) -> int:
    return main(["export", "--frames", str(store), "--format", "vnt", "--out", str(out), *flags])


def test_vnt_export_reads_back_as_vnt_reads_it(store: Path, tmp_path: Path, capsys) -> None:
    val = tmp_path / "val.txt"
    val.write_text("# two bags\nbag01\nbag03\n")
    out = tmp_path / "vnt"
    assert _export(store, out, "--val-groups", str(val)) == 0
    printed = capsys.readouterr().out
    assert "8 trajectories (4 train, 4 test), 480 frames (480 hard-linked, 0 copied)" in printed
    index = pd.read_parquet(store / "index.parquet")
    train = _vnt_load(out, out / "data_splits" / "train")
    test = _vnt_load(out, out / "data_splits" / "test")
    assert sorted(test) == sorted(t for t in index["traj_id"] if t[:5] in ("bag01", "bag03"))
    assert sorted([*train, *test]) == sorted(index["traj_id"])
    steps = length = 0.0
    for name, traj in {**train, **test}.items():
        poses = pd.read_parquet(store / name / "poses.parquet")
        assert traj["position"].dtype == np.float64 and traj["position"].shape == (len(poses), 2)
        assert traj["yaw"].dtype == np.float64 and traj["yaw"].shape == (len(poses),)
        np.testing.assert_array_equal(traj["position"], poses[["x_m", "y_m"]].to_numpy())
        np.testing.assert_array_equal(traj["yaw"], poses["yaw_rad"].to_numpy())
        for t in range(len(poses)):  # get_data_path: f"{t}.jpg"; the stored bytes, untouched
            got = out / name / f"{t}.jpg"
            assert got.read_bytes() == (store / name / "frames" / f"{t:06d}.jpg").read_bytes()
        assert sorted(p.name for p in (out / name).iterdir()) == sorted(
            [f"{t}.jpg" for t in range(len(poses))] + ["traj_data.pkl"])
        xy = poses[["x_m", "y_m"]].to_numpy()
        length += np.linalg.norm(np.diff(xy, axis=0), axis=1).sum()
        steps += len(xy) - 1
    config = (out / "data_config.yaml").read_text()
    assert f"scand:\n  metric_waypoint_spacing: {length / steps:.6f}" in config
    assert not [p for p in tmp_path.iterdir() if p.name.startswith(".tmp-")]


def test_vnt_export_manifest_splits_and_resize(store: Path, tmp_path: Path) -> None:
    manifest = tmp_path / "m.parquet"
    assert main(["build", "--frames", str(store), "--out", str(manifest), "--quiet",
                 "--val-groups", str(_val(tmp_path))]) == 0
    rows = pd.read_parquet(manifest, columns=["traj_id", "split"]).drop_duplicates()
    out = tmp_path / "vnt"
    assert _export(store, out, "--manifest", str(manifest), "--resize", "32", "24") == 0
    test = (out / "data_splits" / "test" / "traj_names.txt").read_text().split()
    train = (out / "data_splits" / "train" / "traj_names.txt").read_text().split()
    assert sorted(test) == sorted(rows["traj_id"][rows["split"] == "val"])
    assert sorted(train) == sorted(rows["traj_id"][rows["split"] == "train"])
    img = cv2.imread(str(out / train[0] / "0.jpg"))
    assert img.shape == (24, 32, 3)
    assert os.stat(out / train[0] / "0.jpg").st_ino != os.stat(
        store / train[0] / "frames" / "000000.jpg").st_ino


def _val(tmp_path: Path) -> Path:
    val = tmp_path / "val.txt"
    val.write_text("bag02\n")
    return val


def test_vnt_export_refuses_bad_targets(store: Path, tmp_path: Path, capsys) -> None:
    out = tmp_path / "exists"
    out.mkdir()
    (out / "mine.txt").write_text("keep")
    assert _export(store, out) == 2
    assert "exists already" in capsys.readouterr().err and (out / "mine.txt").exists()
    for bad in (store, store / "inside", store / "bag00_seg0" / "x"):
        assert _export(store, bad) == 2
        err = capsys.readouterr().err
        assert "frame store" in err and ("is the" in err or "lies inside" in err), err
    assert not (store / "inside").exists()
    assert _export(store, tmp_path / "nope" / "vnt") == 2
    assert "does not exist" in capsys.readouterr().err
    assert _export(store, tmp_path / "v", "--resize", "0", "24") == 2
    assert "--resize" in capsys.readouterr().err
    unknown = tmp_path / "val.txt"
    unknown.write_text("bag99\n")
    assert _export(store, tmp_path / "v", "--val-groups", str(unknown)) == 2
    assert "bag99" in capsys.readouterr().err and not (tmp_path / "v").exists()


def test_vnt_export_failure_leaves_nothing(store: Path, tmp_path: Path, capsys) -> None:
    broken = tmp_path / "frames" / "scand"
    shutil.copytree(store, broken)
    (broken / "bag02_seg1" / "frames" / "000007.jpg").unlink()
    assert _export(broken, tmp_path / "vnt") == 2
    assert "000007.jpg: frame missing" in capsys.readouterr().err
    assert sorted(p.name for p in tmp_path.iterdir()) == ["frames"]


def test_hf_export_reads_back_with_load_from_disk(store: Path, tmp_path: Path, capsys) -> None:
    datasets = pytest.importorskip("datasets")  # the extra `hf`; .ci/run installs it
    manifest = tmp_path / "m.parquet"
    assert main(["build", "--frames", str(store), "--out", str(manifest), "--quiet",
                 "--val-groups", str(_val(tmp_path)), "--history", "2"]) == 0
    out = tmp_path / "hf"
    rc = main(["export", "--frames", str(store), "--format", "hf", "--out", str(out),
               "--manifest", str(manifest)])
    assert rc == 0, capsys.readouterr().err
    dd = datasets.load_from_disk(str(out))
    df = pd.read_parquet(manifest)
    assert sorted(dd) == sorted(set(df["split"]))
    feats = dd["train"].features
    assert feats["modality"].names == ["pose", "ego+pose", "ego"]
    assert feats["target"].names == ["trajectory", "goal_reached", "goal_unreachable"]
    assert isinstance(feats["current"], datasets.Image)
    n_checked = 0
    for split, part in dd.items():
        want = df[df["split"] == split].reset_index(drop=True)
        assert len(part) == len(want) > 0
        raw = part.cast_column("current", datasets.Image(decode=False)).cast_column(
            "goal", datasets.Image(decode=False)).cast_column(
            "history_images", datasets.List(datasets.Image(decode=False)))
        for i in range(0, len(want), max(1, len(want) // 25)):
            row, w = raw[i], want.iloc[i]
            assert row["sample_id"] == w["sample_id"] and row["t"] == w["t"]
            assert {4: 0, 5: 1, 6: 2}[int(w["modality"])] == row["modality"]
            assert feats["target"].names[row["target"]] == w["target"]
            frame = store / w["traj_id"] / "frames" / f"{w['t']:06d}.jpg"
            assert row["current"]["bytes"] == frame.read_bytes()
            goal = store / w["goal_traj_id"] / "frames" / f"{w['goal_t']:06d}.jpg"
            if w["modality"] in (5, 6):
                assert row["goal"]["bytes"] == goal.read_bytes()
            else:
                assert row["goal"] is None
            assert len(row["history_images"]) == len(w["history"]) == 2
            for img, h in zip(row["history_images"], w["history"], strict=True):
                assert img["bytes"] == (store / w["traj_id"] / "frames" / f"{h:06d}.jpg"
                                        ).read_bytes()
            np.testing.assert_allclose(row["goal_xy"], w["goal_xy"], rtol=0, atol=0)
            n_checked += 1
    assert n_checked > 20
    assert dd["train"][0]["current"].size == (64, 48)  # decodes as a PIL image
    assert main(["export", "--frames", str(store), "--format", "hf", "--out",
                 str(out), "--manifest", str(manifest)]) == 2
    assert "exists already" in capsys.readouterr().err
    broken = tmp_path / "frames" / "scand"
    shutil.copytree(store, broken)
    (broken / df["traj_id"].iloc[0] / "frames" / f"{df['t'].iloc[0]:06d}.jpg").unlink()
    rc = main(["export", "--frames", str(broken), "--format", "hf", "--out",
               str(tmp_path / "hf2"), "--manifest", str(manifest)])
    assert rc == 2 and "frame missing from the store" in capsys.readouterr().err
    assert not [p for p in tmp_path.iterdir() if p.name.startswith((".tmp-", "hf2"))]


def test_hf_export_without_datasets_says_how_to_install(store: Path, tmp_path: Path, capsys,
                                                        monkeypatch) -> None:
    monkeypatch.setitem(sys.modules, "datasets", None)  # import datasets -> ImportError
    manifest = tmp_path / "m.parquet"
    assert main(["build", "--frames", str(store), "--out", str(manifest), "--quiet"]) == 0
    rc = main(["export", "--frames", str(store), "--format", "hf", "--out", str(tmp_path / "hf"),
               "--manifest", str(manifest)])
    assert rc == 2 and "pip install 'gemnav[hf]'" in capsys.readouterr().err
    assert not (tmp_path / "hf").exists()
