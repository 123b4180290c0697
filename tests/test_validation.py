"""`gemnav-data validate`: passes on built manifests, catches hand edits."""

from __future__ import annotations

import json
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq
import pytest
from manifest_fixtures import walking_store

from gemnav_data.cli import main
from gemnav_data.manifest import META_KEY
from gemnav_data.validation import run_checks


@pytest.fixture(scope="module")
def store(tmp_path_factory: pytest.TempPathFactory) -> Path:
    return walking_store(tmp_path_factory.mktemp("frames") / "scand", n_groups=5, n_frames=360)


@pytest.fixture(scope="module")
def manifest(store: Path, tmp_path_factory: pytest.TempPathFactory) -> Path:
    out = tmp_path_factory.mktemp("m") / "scand_d_h2_m111.parquet"
    assert (
        main(["build", "--frames", str(store), "--out", str(out), "--quiet", "--history", "2"]) == 0
    )
    return out


def failed(manifest: Path, store: Path) -> set[str]:
    return {c.name for c in run_checks(manifest, store) if not c.ok}


@pytest.mark.parametrize(
    "flags",
    [
        [],
        ["--sampler", "frame"],
        ["--no-flip", "--stride", "3"],
        ["--mix", "0,0,1", "--neg-frac", "0.5", "--history", "4"],
        ["--val-only"],
    ],
)
def test_built_manifests_pass(store: Path, tmp_path: Path, flags: list[str]) -> None:
    out = tmp_path / "m.parquet"
    assert main(["build", "--frames", str(store), "--out", str(out), "--quiet", *flags]) == 0
    assert failed(out, store) == set()


def test_cli_summary_json_and_exit_status(
    manifest: Path, store: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    assert main(["validate", str(manifest), "--frames", str(store)]) == 0
    out = capsys.readouterr().out
    assert "[PASS] distance_rule" in out and "checks passed" in out and "[FAIL]" not in out
    assert main(["validate", str(manifest), "--frames", str(store), "--json"]) == 0
    doc = json.loads(capsys.readouterr().out)
    assert doc["ok"] is True and len(doc["checks"]) >= 15


def edit(manifest: Path, tmp_path: Path, column: str, fn: Callable[[Any], Any]) -> Path:
    """Rewrite ``manifest`` with one column changed by ``fn`` (or rows kept, for "rows")."""
    tab = pq.read_table(manifest)
    meta = tab.schema.metadata[META_KEY]
    if column == "rows":
        tab = tab.filter(pa.array(fn(tab.num_rows)))
    else:
        i = tab.schema.get_field_index(column)
        tab = tab.set_column(i, column, fn(tab.column(column).combine_chunks()))
    tmp_path.mkdir(parents=True, exist_ok=True)
    out = tmp_path / "edited.parquet"
    pq.write_table(tab.replace_schema_metadata({META_KEY: meta}), out)
    return out


def _row(target: str, manifest: Path) -> int:
    df = pq.read_table(manifest, columns=["target", "flip", "split"]).to_pandas()
    return int(np.flatnonzero((df["target"] == target) & ~df["flip"])[3])


def test_edited_waypoint_fails_waypoints(manifest: Path, store: Path, tmp_path: Path) -> None:
    def change(col: pa.Array) -> pa.Array:
        values = col.values.to_numpy(zero_copy_only=False).copy()
        values[7 * 16 + 5] += 0.25
        return pa.FixedSizeListArray.from_arrays(pa.array(values), 16, mask=col.is_null())

    assert "waypoints" in failed(edit(manifest, tmp_path, "waypoints", change), store)


def test_edited_split_fails_splits(manifest: Path, store: Path, tmp_path: Path) -> None:
    def change(col: pa.Array) -> pa.Array:
        s = col.to_pylist()
        s[11] = "val" if s[11] == "train" else "train"
        return pa.array(s, pa.string())

    assert "splits" in failed(edit(manifest, tmp_path, "split", change), store)


def test_edited_goal_t_fails_goal_checks(manifest: Path, store: Path, tmp_path: Path) -> None:
    row = _row("trajectory", manifest)

    def change(col: pa.Array) -> pa.Array:
        g = col.to_numpy().copy()
        g[row] += 3
        return pa.array(g)

    bad = failed(edit(manifest, tmp_path, "goal_t", change), store)
    assert "pos_goal_t" in bad and "flip_twins" in bad
    both = edit(edit(manifest, tmp_path, "goal_t", change), tmp_path / "b", "pos_goal_t", change)
    bad = failed(both, store)
    assert "goal_geometry" in bad and "flip_twins" in bad and "pos_goal_t" not in bad


def test_goal_t_moved_with_its_geometry_fails_distance_rule(
    manifest: Path, store: Path, tmp_path: Path
) -> None:
    # A consistent edit (goal and its geometry recomputed) still breaks "first frame beyond d".
    from gemnav_data import sampling
    from gemnav_data.build import load_poses
    from gemnav_data.framestore import open_store

    poses = load_poses(open_store(store))
    tab = pq.read_table(manifest)
    df = tab.to_pandas()
    rows = np.flatnonzero((df["target"] == "trajectory").to_numpy())
    traj = np.searchsorted(np.array(poses.traj_ids), df["traj_id"].to_numpy()[rows])
    t = df["t"].to_numpy()[rows].astype(np.int64)
    new_g = np.minimum(df["goal_t"].to_numpy()[rows] + 40, poses.n_frames[traj] - 1)
    xy, dist, dyaw = sampling.goal_geometry(poses, traj, t, traj, new_g)
    sgn = np.where(df["flip"].to_numpy()[rows], -1.0, 1.0)
    xy[:, 1] *= sgn
    g = df["goal_t"].to_numpy().copy()
    g[rows] = new_g
    gx = np.stack(df["goal_xy"].to_numpy()).astype(np.float64)
    gx[rows] = xy
    dd = df["goal_dist_m"].to_numpy().copy()
    dd[rows] = dist
    dy = df["goal_dyaw_rad"].to_numpy().copy()
    dy[rows] = np.mod(sgn * dyaw + np.pi, 2 * np.pi) - np.pi
    meta = tab.schema.metadata[META_KEY]
    for name, arr in (
        ("goal_t", pa.array(g.astype(np.int32))),
        ("pos_goal_t", pa.array(np.where(np.isin(np.arange(len(g)), rows), g,
                                         df["pos_goal_t"].to_numpy()).astype(np.int32))),
        (
            "goal_xy",
            pa.FixedSizeListArray.from_arrays(pa.array(gx.astype(np.float32).reshape(-1)), 2),
        ),
        ("goal_dist_m", pa.array(dd.astype(np.float32))),
        ("goal_dyaw_rad", pa.array(dy.astype(np.float32))),
    ):
        tab = tab.set_column(tab.schema.get_field_index(name), name, arr)
    out = tmp_path / "moved.parquet"
    pq.write_table(tab.replace_schema_metadata({META_KEY: meta}), out)
    bad = failed(out, store)
    assert "distance_rule" in bad and "goal_geometry" not in bad


def test_dropped_flip_twin_fails_flip_twins(manifest: Path, store: Path, tmp_path: Path) -> None:
    def keep(n: int) -> np.ndarray:
        k = np.ones(n, bool)
        k[21] = False
        return k

    bad = failed(edit(manifest, tmp_path, "rows", keep), store)
    assert "flip_twins" in bad


def test_other_edits_fail_their_checks(manifest: Path, store: Path, tmp_path: Path) -> None:
    def dup_id(col: pa.Array) -> pa.Array:
        s = col.to_numpy().copy()
        s[5] = s[6]
        return pa.array(s)

    assert failed(edit(manifest, tmp_path, "sample_id", dup_id), store) == {"sample_id"}

    def short_history(col: pa.Array) -> pa.Array:
        h = col.to_pylist()
        h[3] = h[3][:1]
        return pa.array(h, pa.list_(pa.int32()))

    assert "history" in failed(edit(manifest, tmp_path, "history", short_history), store)

    def eval_train(col: pa.Array) -> pa.Array:
        e = col.to_numpy(zero_copy_only=False).copy()
        e[:] = False
        return pa.array(e)

    assert failed(edit(manifest, tmp_path, "eval_subset", eval_train), store) == {"eval_subset"}

    df = pq.read_table(manifest, columns=["traj_id", "target"]).to_pandas()
    neg = int(np.flatnonzero(df["target"] == "goal_unreachable")[0])

    def same_group_goal(col: pa.Array) -> pa.Array:
        g = col.to_pylist()
        g[neg] = (
            df["traj_id"][neg].replace("_seg0", "_seg1")
            if g[neg] != df["traj_id"][neg].replace("_seg0", "_seg1")
            else df["traj_id"][neg].replace("_seg1", "_seg0")
        )
        return pa.array(g, pa.string())

    assert "negatives" in failed(edit(manifest, tmp_path, "goal_traj_id", same_group_goal), store)


def test_edited_modality_fails_modality(manifest: Path, store: Path, tmp_path: Path) -> None:
    """A pose row and its flip twin relabelled ego: consistent with each other, not with the
    build's seeded modality draw."""
    row = int(np.flatnonzero(pq.read_table(manifest, columns=["modality", "flip"]).to_pandas()
                             .eval("modality == 4 and not flip"))[2])

    def change(col: pa.Array) -> pa.Array:
        m = col.to_numpy(zero_copy_only=False).copy()
        m[row] = m[row + 1] = 6
        return pa.array(m, pa.int8())

    assert "modality" in failed(edit(manifest, tmp_path, "modality", change), store)


def test_missing_image_fails_frames_exist(manifest: Path, store: Path, tmp_path: Path) -> None:
    import shutil

    copy = tmp_path / "scand"
    shutil.copytree(store, copy)
    df = pq.read_table(manifest, columns=["traj_id", "t", "goal_t"]).to_pandas()
    (copy / df.at[9, "traj_id"] / "frames" / f"{int(df.at[9, 't']):06d}.jpg").unlink()
    assert "frames_exist" in failed(manifest, copy)
    # a poses-only check (benchmarks) skips it and passes
    assert main(["validate", str(manifest), "--frames", str(copy), "--poses-only"]) == 0


def test_unknown_schema_version_is_refused(manifest: Path, store: Path, tmp_path: Path,
                                           capsys: pytest.CaptureFixture[str]) -> None:
    tab = pq.read_table(manifest)
    meta = json.loads(tab.schema.metadata[META_KEY])
    meta["schema_version"] = 99
    out = tmp_path / "future.parquet"
    pq.write_table(tab.replace_schema_metadata({META_KEY: json.dumps(meta)}), out)
    for argv in (["validate", str(out), "--frames", str(store)], ["inspect", str(out)]):
        assert main(argv) == 2
        err = capsys.readouterr().err
        assert "schema_version 99" in err and "versions 1, 2" in err and str(out) in err
