"""`gemnav-data build`: config, recipes, determinism, counts, bad input."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pyarrow.parquet as pq
import pytest
from manifest_fixtures import walking_store, write_store

from gemnav_data import build
from gemnav_data.cli import main
from gemnav_data.manifest import MANIFEST_SCHEMA, read_manifest

RECIPES = Path(build.__file__).resolve().parent.parent / "recipes" / "manifests"


@pytest.fixture(scope="module")
def store(tmp_path_factory: pytest.TempPathFactory) -> Path:
    return walking_store(tmp_path_factory.mktemp("frames") / "scand", n_groups=6, n_frames=400)


def run_build(store: Path, out: Path, *flags: str) -> int:
    return main(["build", "--frames", str(store), "--out", str(out), "--quiet", *flags])


def test_same_inputs_and_seed_give_identical_bytes(store: Path, tmp_path: Path) -> None:
    assert run_build(store, tmp_path / "a.parquet") == 0
    assert run_build(store, tmp_path / "b.parquet") == 0
    assert (tmp_path / "a.parquet").read_bytes() == (tmp_path / "b.parquet").read_bytes()
    assert run_build(store, tmp_path / "c.parquet", "--seed", "1") == 0
    assert (tmp_path / "a.parquet").read_bytes() != (tmp_path / "c.parquet").read_bytes()


def test_manifest_content_and_counts(store: Path, tmp_path: Path) -> None:
    out = tmp_path / "m.parquet"
    assert run_build(store, out, "--history", "2") == 0
    df, meta = read_manifest(out)
    assert pq.read_schema(out).remove_metadata() == MANIFEST_SCHEMA
    c = meta["counts"]
    assert meta["config"]["sigma_frames"] == 4 and meta["config"]["val_only"] is False
    assert df["sample_id"].tolist() == list(range(len(df)))
    assert c["rows"] == len(df) and c["flips"] == df["flip"].sum() == len(df) // 2
    assert c["stop_rows"] == (df["target"] == "goal_reached").sum() > 0
    assert c["negatives"] == (df["target"] == "goal_unreachable").sum() > 0
    # stride = sigma = 4 by default: a candidate every 4th frame.
    assert c["frames"] == 12 * 400 and c["candidates"] == 12 * 100
    assert meta["config"]["stride"] == 4
    drops = sum(v for k, v in c.items() if k.startswith("dropped_"))
    assert (c["candidates"] - drops) * 2 == c["rows"]
    assert sum(s["rows"] for s in c["per_split"].values()) == len(df)
    val_samples = c["per_split"]["val"]["rows"] // 2          # flip twins are one sample
    assert c["per_split"]["val"]["eval_subset"] == df["eval_subset"].sum() == min(500,
                                                                                val_samples)
    assert set(df["split"]) == {"train", "val"}
    assert all(len(h) == 2 for h in df["history"])
    # sample_id follows (traj_id, t, flip): stable for the same inputs.
    key = list(zip(df["traj_id"], df["t"], df["flip"], strict=True))
    assert key == sorted(key)


def test_recipe_and_flags(store: Path, tmp_path: Path) -> None:
    recipe = tmp_path / "r.toml"
    recipe.write_text('sampler = "frame"\nhistory = 4\nmix = [0, 1, 0]\nneg_frac = 0.0\n')
    out = tmp_path / "m.parquet"
    assert run_build(store, out, "--recipe", str(recipe), "--history", "1") == 0
    df, meta = read_manifest(out)
    assert meta["config"]["sampler"] == "frame" and meta["config"]["history"] == 1
    assert set(df["modality"]) == {5} and set(df["sampler"]) == {"frame"}
    assert not (df["target"] == "goal_unreachable").any()
    out2 = tmp_path / "noflip.parquet"
    assert run_build(store, out2, "--no-flip", "--val-only", "--stop-frac", "0") == 0
    df2, _ = read_manifest(out2)
    assert not df2["flip"].any() and set(df2["split"]) == {"val"}
    assert not (df2["target"] == "goal_reached").any()


def test_every_shipped_recipe_loads(store: Path) -> None:
    names = sorted(p.stem for p in RECIPES.glob("*.toml"))
    assert len(names) == 20
    for name in names:
        values = build.load_recipe(RECIPES / f"{name}.toml")
        cfg = build.BuildConfig(**values)
        assert cfg.validate() == []
        corpus, mode, hist = name.split("_")[:3]
        assert cfg.corpus == corpus and cfg.sampler[0] == mode and f"h{cfg.history}" == hist
        mix = name.split("_")[3][1:]
        assert tuple(int(w) for w in cfg.mix) == tuple(int(ch) for ch in mix)


def test_bad_config_reports_every_problem(
    store: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    rc = run_build(
        store,
        tmp_path / "m.parquet",
        "--mix",
        "0,0,0",
        "--neg-frac",
        "1.5",
        "--val-frac",
        "-0.1",
        "--stride",
        "-1",
    )
    err = capsys.readouterr().err
    assert rc == 2
    for needle in ("all zero", "neg_frac", "val_frac", "stride"):
        assert needle in err
    recipe = tmp_path / "r.toml"
    recipe.write_text("hisotry = 2\n")
    assert run_build(store, tmp_path / "m.parquet", "--recipe", str(recipe)) == 2
    err = capsys.readouterr().err
    assert "hisotry" in err and "valid keys" in err and "'history'" in err
    assert not (tmp_path / "m.parquet").exists()


def test_wrong_corpus_and_existing_output(
    store: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    recipe = tmp_path / "r.toml"
    recipe.write_text('corpus = "tokenwalker"\n')
    assert run_build(store, tmp_path / "m.parquet", "--recipe", str(recipe)) == 2
    assert "tokenwalker" in capsys.readouterr().err
    out = tmp_path / "m.parquet"
    out.write_text("mine")
    assert run_build(store, out) == 2
    assert "--overwrite" in capsys.readouterr().err and out.read_text() == "mine"
    assert run_build(store, out, "--overwrite") == 0
    assert list(tmp_path.glob(".tmp-*")) == []


def test_half_written_store_is_refused(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    root = tmp_path / "scand"
    (root / ".tmp-bag0_seg0-123").mkdir(parents=True)
    assert run_build(root, tmp_path / "m.parquet") == 2
    assert "did not finish" in capsys.readouterr().err
    assert not (tmp_path / "m.parquet").exists()


def test_short_trajectories_warned_and_no_samples_is_an_error(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    rng = np.random.default_rng(0)
    x = np.cumsum(np.full(300, 0.05))
    long = ("bag0_seg0", "bag0", x, np.zeros(300), np.zeros(300))
    short = ("bag1_seg0", "bag1", np.zeros(5), np.zeros(5), rng.normal(0, 1, 5))
    root = write_store(tmp_path / "scand", [long, short])
    assert run_build(root, tmp_path / "m.parquet", "--stop-frac", "0") == 0
    assert "1 trajectories gave no sample" in capsys.readouterr().err
    tiny = write_store(tmp_path / "tiny" / "scand", [short])
    assert run_build(tiny, tmp_path / "t.parquet", "--stop-frac", "0") == 2
    assert "no samples" in capsys.readouterr().err
    assert not (tmp_path / "t.parquet").exists()


def test_goal_range_beyond_the_value_bins_is_refused(
    store: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    assert run_build(store, tmp_path / "m.parquet", "--d-max", "20") == 2
    err = capsys.readouterr().err
    assert "d_max_m 20.0 exceeds 15.0 m" in err
    assert not (tmp_path / "m.parquet").exists()
