"""End to end on the embedded default: synthetic bags -> extract -> build -> validate -> inspect.

One small synthetic corpus (module-scoped) is pushed through the same CLI a user types, and every
stage's output is checked against the stage before it.
"""

from __future__ import annotations

import json
from pathlib import Path

import cv2
import numpy as np
import pandas as pd
import pyarrow.parquet as pq
import pytest

from gemnav_data.cli import main
from gemnav_data.inspection import summarize
from gemnav_data.manifest import read_manifest
from gemnav_data.synthetic.synth import synth_corpus


@pytest.fixture(scope="module")
def corpus(tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, Path]:
    """Four Spot-like and two Jackal-like bags (6 source groups), extracted; (frames, manifest)."""
    root = tmp_path_factory.mktemp("e2e")
    bags = root / "bags"
    synth_corpus(bags, "scand-spot", n_bags=4, duration_s=30, seed=11)
    synth_corpus(bags, "scand-jackal", n_bags=2, duration_s=30, seed=12)
    assert main(["extract", str(bags), "--corpus", "scand", "--out", str(root / "frames")]) == 0
    frames = root / "frames" / "scand"
    out = root / "scand_d_h2_m111.parquet"
    rc = main(["build", "--frames", str(frames), "--out", str(out), "--history", "2",
               "--val-frac", "0.34", "--quiet"])
    assert rc == 0
    return frames, out


def test_frame_store_holds_every_bag_cut_at_its_gap(corpus: tuple[Path, Path]) -> None:
    frames, _ = corpus
    index = pd.read_parquet(frames / "index.parquet")
    # every synthetic bag has one recording gap, so each bag gives two trajectories
    assert index.groupby("source_group").size().to_dict() == {g: 2 for g in
                                                              index["source_group"].unique()}
    assert len(index["source_group"].unique()) == 6
    assert set(index["robot"]) == {"spot", "jackal"}
    poses = pd.read_parquet(frames / index["traj_id"].iloc[0] / "poses.parquet")
    img = cv2.imread(str(frames / index["traj_id"].iloc[0] / poses["image"].iloc[0]))
    assert img is not None and img.shape[1::-1] == (poses["width"].iloc[0],
                                                   poses["height"].iloc[0])


def test_manifest_validates_and_matches_the_paper_rules(corpus: tuple[Path, Path],
                                                        capsys: pytest.CaptureFixture[str]) -> None:
    frames, manifest = corpus
    assert main(["validate", str(manifest), "--frames", str(frames), "--json"]) == 0
    report = json.loads(capsys.readouterr().out)
    assert report["ok"] and len(report["checks"]) > 10
    assert all(c["ok"] for c in report["checks"])
    df, meta = read_manifest(manifest)
    assert meta["config"]["history"] == 2
    assert (df["history"].map(len) == 2).all()
    assert set(df["modality"]) == {4, 5, 6}
    assert set(df["target"]) == {"trajectory", "goal_reached", "goal_unreachable"}
    assert df["flip"].sum() * 2 == len(df)
    # splits are disjoint by bag
    index = pd.read_parquet(frames / "index.parquet").set_index("traj_id")
    groups = df.assign(group=index.loc[df["traj_id"], "source_group"].to_numpy())
    assert groups.groupby("group")["split"].nunique().max() == 1
    traj = df[df["target"] == "trajectory"]
    assert traj["goal_dist_m"].between(0.5, 14.0 + 2.0).all()


def test_hand_edited_manifest_fails_validation(corpus: tuple[Path, Path], tmp_path: Path) -> None:
    frames, manifest = corpus
    table = pq.read_table(manifest)
    df = table.to_pandas()
    row = int(np.flatnonzero(df["target"].to_numpy() == "trajectory")[0])
    wp = df.at[row, "waypoints"].copy()
    wp[5] += 0.5
    df.at[row, "waypoints"] = wp
    edited = tmp_path / "edited.parquet"
    pq.write_table(pq.read_table(manifest).from_pandas(df, schema=table.schema,
                                                       preserve_index=False), edited)
    assert main(["validate", str(edited), "--frames", str(frames)]) == 1


def test_inspect_summary_json_and_plot(corpus: tuple[Path, Path], tmp_path: Path,
                                       capsys: pytest.CaptureFixture[str]) -> None:
    frames, manifest = corpus
    df, _ = read_manifest(manifest)
    info = summarize(manifest)
    table = info["rows_by_split_modality_target"]
    assert sum(n for mods in table.values() for by_t in mods.values()
               for n in by_t.values()) == len(df)
    val_ego_reached = int(((df["split"] == "val") & (df["modality"] == 6)
                           & (df["target"] == "goal_reached")).sum())
    assert table["val"]["ego"]["goal_reached"] == val_ego_reached
    assert info["per_split"]["val"]["trajectories"] == df.loc[df["split"] == "val",
                                                              "traj_id"].nunique()

    assert main(["inspect", str(manifest)]) == 0
    text = capsys.readouterr().out
    assert "goal distance (m)" in text and "ego+pose" in text

    assert main(["inspect", str(manifest), "--json"]) == 0
    assert json.loads(capsys.readouterr().out)["rows"] == len(df)

    png = tmp_path / "m.png"
    assert main(["inspect", str(manifest), "--plot", str(png), "--frames", str(frames)]) == 0
    img = cv2.imread(str(png))
    assert img is not None and img.shape[0] > 1000
    # a second plot to the same path needs --overwrite, and nothing half-written is left
    assert main(["inspect", str(manifest), "--plot", str(png)]) == 2
    assert sorted(p.name for p in tmp_path.iterdir()) == ["m.png"]


def test_same_inputs_same_bytes(corpus: tuple[Path, Path], tmp_path: Path) -> None:
    frames, manifest = corpus
    again = tmp_path / "again.parquet"
    assert main(["build", "--frames", str(frames), "--out", str(again), "--history", "2",
                 "--val-frac", "0.34", "--quiet"]) == 0
    assert again.read_bytes() == manifest.read_bytes()
