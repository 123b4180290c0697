"""Damaged manifests and frame-store marker files: one line naming the file (issue 9)."""

from __future__ import annotations

import json
import shutil
from pathlib import Path

import pyarrow as pa
import pyarrow.parquet as pq
import pytest
from manifest_fixtures import walking_store

from gemnav_data.cli import main
from gemnav_data.framestore import INDEX_FILE
from gemnav_data.manifest import META_KEY


@pytest.fixture(scope="module")
def built(tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, Path]:
    root = tmp_path_factory.mktemp("built")
    store = walking_store(root / "frames" / "scand", n_groups=4, n_frames=200)
    manifest = root / "m.parquet"
    assert main(["build", "--frames", str(store), "--out", str(manifest), "--quiet"]) == 0
    return store, manifest


def run(capsys: pytest.CaptureFixture[str], *argv: object) -> tuple[int, str]:
    rc = main([str(a) for a in argv])
    text = capsys.readouterr()
    return rc, text.out + text.err


def damaged(manifest: Path, out: Path, how: str) -> Path:
    tab = pq.read_table(manifest)
    meta = dict(tab.schema.metadata)
    if how == "missing_column":
        tab = tab.drop_columns(["target"])
    elif how == "wrong_type":
        i = tab.schema.get_field_index("split")
        tab = tab.set_column(i, "split", pa.array(range(tab.num_rows), pa.int64()))
    elif how == "short_waypoints":  # a plain list column (allowed) with 4 values, not 16
        i = tab.schema.get_field_index("waypoints")
        tab = tab.set_column(i, "waypoints", pa.array([[0.5] * 4] * tab.num_rows,
                                                      pa.list_(pa.float32())))
    elif how == "bad_blob":
        meta[META_KEY] = b'{"schema_version": 1, "config": '
    elif how == "blob_not_object":
        meta[META_KEY] = b"[1, 2]"
    elif how == "config_wrong_type":
        blob = json.loads(meta[META_KEY])
        blob["config"]["sigma_frames"] = "x"
        meta[META_KEY] = json.dumps(blob).encode()
    elif how == "config_missing_key":
        blob = json.loads(meta[META_KEY])
        del blob["config"]["goal_radius_m"]
        meta[META_KEY] = json.dumps(blob).encode()
    elif how == "counts_not_object":
        blob = json.loads(meta[META_KEY])
        blob["counts"] = 5
        meta[META_KEY] = json.dumps(blob).encode()
    pq.write_table(tab.replace_schema_metadata(meta), out)
    return out


CASES = {  # how -> (what the message names, which commands read that part)
    "missing_column": ("column 'target' is missing", ("inspect", "validate")),
    "wrong_type": ("column 'split' holds integer, not string", ("inspect", "validate")),
    # read through the schema-v2 conversion, which names the rows without 16 values
    "short_waypoints": ("do not have 16 values (first: row 0)", ("inspect",)),
    "bad_blob": ("damaged 'gemnav' metadata (not JSON", ("inspect", "validate")),
    "blob_not_object": ("a JSON list, not an object", ("inspect", "validate")),
    "config_wrong_type": ("sigma_frames = 'x': must be an integer", ("validate",)),
    "config_missing_key": ("lacks build setting(s) ['goal_radius_m']", ("validate",)),
    "counts_not_object": ("metadata entry 'counts' is int, not an object",
                          ("inspect", "validate")),
}


@pytest.mark.parametrize("how", list(CASES))
def test_damaged_manifests_give_one_line(built: tuple[Path, Path], tmp_path: Path, capsys,
                                         how: str) -> None:
    store, manifest = built
    bad = damaged(manifest, tmp_path / f"{how}.parquet", how)
    needle, commands = CASES[how]
    for command in commands:
        extra = ["--frames", store] if command == "validate" else []
        rc, text = run(capsys, command, bad, *extra)
        assert rc == 2, (command, text)
        assert str(bad) in text and needle in text, (command, text)
        assert "Traceback" not in text and len(text.strip().splitlines()) <= 3


def test_a_pandas_round_trip_still_inspects(built: tuple[Path, Path], tmp_path: Path,
                                            capsys) -> None:
    """large_string / list columns are only another representation: inspect reads them."""
    _, manifest = built
    tab = pq.read_table(manifest)
    out = tmp_path / "rt.parquet"
    back = pa.Table.from_pandas(tab.to_pandas(), preserve_index=False)
    wide = pa.schema([f.with_type(pa.large_string()) if pa.types.is_string(f.type) else f
                      for f in back.schema])
    back = back.cast(wide).replace_schema_metadata({META_KEY: tab.schema.metadata[META_KEY]})
    assert back.schema.field("waypoints").type != tab.schema.field("waypoints").type
    pq.write_table(back, out)
    rc, text = run(capsys, "inspect", out)
    assert rc == 0, text


def test_a_damaged_marker_is_redone_and_another_named(make_bag, tmp_path: Path,
                                                      capsys) -> None:
    a, b = make_bag("a", duration_s=2.0), make_bag("b", duration_s=2.0)
    frames = tmp_path / "frames"
    assert run(capsys, "extract", a, b, "--corpus", "scand", "--out", frames)[0] == 0
    markers = frames / "scand" / ".gemnav-bags"
    # a damaged marker of a bag being extracted: the bag is redone, the marker rewritten
    (markers / "a.json").write_text('{"source": "a.bag", "index": [')
    rc, text = run(capsys, "extract", a, b, "--corpus", "scand", "--out", frames)
    assert rc == 0 and "extracted" in text and "Traceback" not in text
    json.loads((markers / "a.json").read_text())
    # a damaged marker of a bag not in this run: one line naming it
    info = json.loads((markers / "b.json").read_text())
    info["index"][0]["n_frames"] = "many"
    (markers / "b.json").write_text(json.dumps(info))
    rc, text = run(capsys, "extract", a, "--corpus", "scand", "--out", frames)
    assert rc == 1
    line = text.strip().splitlines()[-1]
    assert str(markers / "b.json") in line and "column 'n_frames'" in line
    assert "Traceback" not in text


@pytest.mark.parametrize("how, needle", [
    ("escape", "column 'traj_id' holds '../outside', not a trajectory folder name"),
    ("n_frames", "column 'n_frames' must be"),
    ("repeat", "column 'traj_id' repeats"),
])
def test_a_damaged_index_is_one_line(built: tuple[Path, Path], tmp_path: Path, capsys,
                                     how: str, needle: str) -> None:
    import pandas as pd

    store, manifest = built
    copy = tmp_path / "scand"
    shutil.copytree(store, copy)
    index = pd.read_parquet(copy / INDEX_FILE)
    if how == "escape":  # a trajectory folder outside the store, with a poses table
        shutil.copytree(copy / index.loc[0, "traj_id"], tmp_path / "outside")
        index.loc[0, "traj_id"] = "../outside"
    elif how == "n_frames":
        index["n_frames"] = index["n_frames"].astype(str)
    else:
        index.loc[1, "traj_id"] = index.loc[0, "traj_id"]
    index.to_parquet(copy / INDEX_FILE)
    for argv in (["validate", manifest, "--frames", copy],
                 ["build", "--frames", copy, "--out", tmp_path / "m.parquet"]):
        rc, text = run(capsys, *argv)
        assert rc == 2 and f"{copy / INDEX_FILE}: {needle}" in text, text
        assert "Traceback" not in text and len(text.strip().splitlines()) == 1
