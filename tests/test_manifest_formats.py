"""Manifests in pandas / polars / duckdb: schema v2 on disk, version 1 still read,
``load_manifest`` for analysis, and ``validate`` after a pandas round trip."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pandas as pd
import pyarrow as pa
import pyarrow.parquet as pq
import pytest
from manifest_fixtures import walking_store

from gemnav_data import load_manifest
from gemnav_data.cli import main
from gemnav_data.errors import GemNavDataError
from gemnav_data.manifest import META_KEY, SCHEMA_VERSION, read_manifest, read_meta
from gemnav_data.validation import run_checks


@pytest.fixture(scope="module")
def store(tmp_path_factory: pytest.TempPathFactory) -> Path:
    return walking_store(tmp_path_factory.mktemp("frames") / "scand", n_groups=4, n_frames=300)


@pytest.fixture(scope="module")
def manifest(store: Path, tmp_path_factory: pytest.TempPathFactory) -> Path:
    out = tmp_path_factory.mktemp("m") / "scand_d_h2_m111.parquet"
    assert main(["build", "--frames", str(store), "--out", str(out), "--quiet",
                 "--history", "2"]) == 0
    return out


def failed(manifest: Path, store: Path) -> dict[str, str]:
    """The failed checks; a manifest refused before the checks (a missing column, a column of
    the wrong kind: one error naming the file and the column) reports as a failed schema."""
    try:
        return {c.name: c.detail for c in run_checks(manifest, store) if not c.ok}
    except GemNavDataError as exc:
        assert str(manifest) in str(exc)
        return {"schema": str(exc)}


def rewrite(src: Path, dst: Path, table: pa.Table) -> Path:
    """``table`` with ``src``'s gemnav metadata, as a user would save an edited manifest."""
    meta = pq.read_schema(src).metadata[META_KEY]
    pq.write_table(table.replace_schema_metadata({META_KEY: meta}), dst)
    return dst


def test_on_disk_types(manifest: Path) -> None:
    schema = pq.read_schema(manifest)
    assert read_meta(manifest)["schema_version"] == SCHEMA_VERSION == 2
    assert schema.field("waypoints").type == pa.list_(pa.float32(), 16)
    assert schema.field("goal_xy").type == pa.list_(pa.float32(), 2)
    for name in ("corpus", "split", "target", "sampler"):
        assert pa.types.is_dictionary(schema.field(name).type), name
    df = pd.read_parquet(manifest)  # plain pandas: categoricals
    assert isinstance(df["target"].dtype, pd.CategoricalDtype)


def test_load_manifest(manifest: Path, store: Path) -> None:
    raw = pq.read_table(manifest).to_pylist()
    df = load_manifest(manifest, frames=store.parent)  # the root: FRAMES
    assert len(df) == len(raw)
    assert list(df["modality"].cat.categories) == ["pose", "ego+pose", "ego"]
    names = {4: "pose", 5: "ego+pose", 6: "ego"}
    assert [names[r["modality"]] for r in raw] == df["modality"].astype(str).tolist()
    assert (df["modality_id"].to_numpy() == [r["modality"] for r in raw]).all()
    for col in ("target", "split", "corpus", "sampler"):
        assert isinstance(df[col].dtype, pd.CategoricalDtype), col
    assert set(df["target"].cat.categories) == {"trajectory", "goal_reached", "goal_unreachable"}
    wp = np.stack(df["waypoints"])
    assert wp.shape == (len(raw), 8, 2) and wp.dtype == np.float32
    for i, r in enumerate(raw):  # NaN exactly where the file has null; values as stored
        if r["waypoints"] is None:
            assert np.isnan(wp[i]).all() and r["target"] == "goal_reached"
        else:
            assert np.array_equal(wp[i].reshape(-1), np.float32(r["waypoints"]))
    stop = df[df["target"] == "goal_reached"]
    assert np.stack(stop["waypoints"]).shape == (len(stop), 8, 2)  # after a filter too
    # image paths resolve to the store's files, from the corpus folder or the root alike
    df2 = load_manifest(manifest, frames=store)
    assert df2["image"].tolist() == df["image"].tolist()
    for r, img, goal, hist in zip(raw[:50], df["image"], df["goal_image"], df["history_images"],
                                  strict=False):
        assert Path(img) == store / r["traj_id"] / "frames" / f"{r['t']:06d}.jpg"
        assert Path(goal) == store / r["goal_traj_id"] / "frames" / f"{r['goal_t']:06d}.jpg"
        assert Path(img).is_file() and Path(goal).is_file()
        assert [Path(h).name for h in hist] == [f"{k:06d}.jpg" for k in r["history"]]
    rel = load_manifest(manifest)  # no frames: relative to FRAMES
    assert rel["image"].iloc[0] == f"scand/{raw[0]['traj_id']}/frames/{raw[0]['t']:06d}.jpg"
    with pytest.raises(GemNavDataError, match="neither"):
        load_manifest(manifest, frames=store.parent / "nowhere")


def test_readme_analysis_in_pandas(manifest: Path) -> None:
    df = load_manifest(manifest)
    counts = df.groupby(["split", "target"], observed=False).size().unstack(fill_value=0)
    raw = pq.read_table(manifest, columns=["split", "target"]).to_pylist()
    assert counts.loc["val", "goal_reached"] == sum(
        r["split"] == "val" and r["target"] == "goal_reached" for r in raw)
    wp = np.stack(df.waypoints)
    traj = (df.target == "trajectory").to_numpy()
    mean_wp = wp[traj & (df.split == "train").to_numpy()].mean(axis=0)
    ade = np.linalg.norm(wp[traj] - mean_wp, axis=-1).mean()
    assert np.isfinite(ade) and ade > 0


def test_polars_reads_fixed_size_arrays(manifest: Path) -> None:
    pl = pytest.importorskip("polars")
    df = pl.read_parquet(manifest)
    assert df.schema["waypoints"] == pl.Array(pl.Float32, 16)
    assert df.schema["goal_xy"] == pl.Array(pl.Float32, 2)
    traj = df.filter(pl.col("target") == "trajectory")
    wp = traj["waypoints"].to_numpy().reshape(-1, 8, 2)
    assert wp.shape[0] == traj.height and np.isfinite(wp).all()
    counts = df.group_by("split", "target").len()
    assert counts["len"].sum() == df.height


def test_duckdb_reads_it(manifest: Path) -> None:
    duckdb = pytest.importorskip("duckdb")
    n = duckdb.sql(f"SELECT count(*) FROM '{manifest}' WHERE target = 'trajectory'").fetchall()[0]
    raw = pq.read_table(manifest, columns=["target"]).to_pylist()
    assert n is not None and n[0] == sum(r["target"] == "trajectory" for r in raw)


def test_validate_accepts_a_pandas_round_trip(manifest: Path, store: Path,
                                              tmp_path: Path) -> None:
    df = pd.read_parquet(manifest)
    table = pa.Table.from_pandas(df, preserve_index=False)
    # the representation changed (lists, large strings, int8 dictionaries), not the content
    assert table.schema.field("waypoints").type != pa.list_(pa.float32(), 16)
    out = rewrite(manifest, tmp_path / "roundtrip.parquet", table)
    assert failed(out, store) == {}
    # plain strings (schema version 1's types) are fine too
    plain = table.cast(pa.schema([
        pa.field(f.name, pa.string()) if pa.types.is_dictionary(f.type) else f
        for f in table.schema]))
    assert failed(rewrite(manifest, tmp_path / "plain.parquet", plain), store) == {}


def test_validate_names_what_differs(manifest: Path, store: Path, tmp_path: Path) -> None:
    df = pd.read_parquet(manifest)
    bad = df.assign(goal_t=df["goal_t"].astype("float64")).drop(columns=["flip"])
    out = rewrite(manifest, tmp_path / "bad.parquet", pa.Table.from_pandas(bad))
    detail = failed(out, store)["schema"]
    assert "column 'flip' is missing" in detail
    assert "column 'goal_t' holds float, not integer" in detail
    with_index = pa.Table.from_pandas(df[df.index % 3 != 0])  # a non-range index: a column
    detail = failed(rewrite(manifest, tmp_path / "ix.parquet", with_index), store)["schema"]
    assert "not in a manifest" in detail
    short = df.assign(goal_xy=[np.zeros(3, np.float32)] * len(df))
    detail = failed(rewrite(manifest, tmp_path / "short.parquet",
                            pa.Table.from_pandas(short, preserve_index=False)), store)["schema"]
    assert "goal_xy" in detail and "do not have 2 values" in detail
    # a content edit that keeps the types is caught by the row checks, not the schema
    edited = df.copy()
    edited.loc[0, "goal_dist_m"] += 1.0
    out = rewrite(manifest, tmp_path / "edit.parquet",
                  pa.Table.from_pandas(edited, preserve_index=False))
    assert "schema" not in failed(out, store) and "goal_geometry" in failed(out, store)


def test_version_1_still_reads(manifest: Path, store: Path, tmp_path: Path) -> None:
    table = pq.read_table(manifest)
    meta = json.loads(table.schema.metadata[META_KEY])
    meta["schema_version"] = 1
    v1 = table.cast(pa.schema([
        pa.field(f.name, pa.string()) if pa.types.is_dictionary(f.type) else f
        for f in table.schema]))
    path = tmp_path / "v1.parquet"
    pq.write_table(v1.replace_schema_metadata({META_KEY: json.dumps(meta).encode()}), path)
    df, m = read_manifest(path)
    assert m["schema_version"] == 1 and len(df) == table.num_rows
    assert failed(path, store) == {}
    assert load_manifest(path)["modality"].notna().all()
    meta["schema_version"] = 99
    pq.write_table(v1.replace_schema_metadata({META_KEY: json.dumps(meta).encode()}), path)
    with pytest.raises(GemNavDataError, match=r"schema_version 99.*reads versions 1, 2"):
        read_meta(path)
