"""Never destroy an input: outputs over inputs are refused, --overwrite or not (issue 9)."""

from __future__ import annotations

import os
import shutil
from pathlib import Path

import pytest
from manifest_fixtures import walking_store

from gemnav_data.cli import main
from gemnav_data.errors import GemNavDataError
from gemnav_data.framestore import INDEX_FILE, POSES_FILE
from gemnav_data.paths import refuse_inputs_inside_output, refuse_output_over_inputs
from gemnav_data.profiles import CORPORA_DIR

RECIPE = Path(__file__).resolve().parent.parent / "recipes" / "manifests" / "scand_d_h0_m111.toml"


@pytest.fixture(scope="module")
def store(tmp_path_factory: pytest.TempPathFactory) -> Path:
    return walking_store(tmp_path_factory.mktemp("frames") / "scand", n_groups=4, n_frames=200)


def run(capsys: pytest.CaptureFixture[str], *argv: object) -> tuple[int, str]:
    rc = main([str(a) for a in argv])
    out = capsys.readouterr()
    return rc, out.out + out.err


def snapshot(root: Path) -> dict[str, bytes]:
    return {str(p.relative_to(root)): p.read_bytes() for p in sorted(root.rglob("*"))
            if p.is_file()}


@pytest.mark.parametrize("target", ["index", "poses", "symlink"])
def test_build_out_over_the_frame_store_is_refused(store: Path, tmp_path: Path, capsys,
                                                   target: str) -> None:
    before = snapshot(store)
    traj = sorted(p for p in store.iterdir() if p.is_dir())[0]
    out = {"index": store / INDEX_FILE, "poses": traj / POSES_FILE,
           "symlink": tmp_path / "m.parquet"}[target]
    if target == "symlink":
        out.symlink_to(store / INDEX_FILE)
    rc, text = run(capsys, "build", "--frames", store, "--out", out, "--overwrite", "--quiet")
    assert rc == 2
    assert "which this command reads" in text and "Traceback" not in text
    assert len(text.strip().splitlines()) == 1
    assert snapshot(store) == before


def test_build_out_over_the_recipe_or_the_profile_is_refused(store: Path, tmp_path: Path,
                                                            capsys) -> None:
    recipe = tmp_path / "r.toml"
    shutil.copy(RECIPE, recipe)
    rc, text = run(capsys, "build", "--frames", store, "--recipe", recipe, "--out", recipe,
                   "--overwrite", "--quiet")
    assert rc == 2 and "is the recipe" in text
    assert recipe.read_bytes() == RECIPE.read_bytes()
    profile = tmp_path / "p.toml"
    shutil.copy(CORPORA_DIR / "scand.toml", profile)
    rc, text = run(capsys, "build", "--frames", store, "--profile", profile, "--out", profile,
                   "--overwrite", "--quiet")
    assert rc == 2 and "is the corpus profile" in text
    assert profile.read_bytes() == (CORPORA_DIR / "scand.toml").read_bytes()
    # a hard link to the recipe is the recipe too
    link = tmp_path / "hard.toml"
    os.link(recipe, link)
    rc, text = run(capsys, "build", "--frames", store, "--recipe", recipe, "--out", link,
                   "--overwrite", "--quiet")
    assert rc == 2 and recipe.read_bytes() == RECIPE.read_bytes()


def test_inspect_plot_over_the_manifest_is_refused(store: Path, tmp_path: Path, capsys) -> None:
    manifest = tmp_path / "m.parquet"
    assert run(capsys, "build", "--frames", store, "--out", manifest, "--quiet")[0] == 0
    before = manifest.read_bytes()
    rc, text = run(capsys, "inspect", manifest, "--plot", manifest, "--overwrite")
    assert rc == 2 and "--plot" in text and "which this command reads" in text
    assert manifest.read_bytes() == before
    rc, text = run(capsys, "inspect", manifest, "--frames", store, "--plot",
                   store / "x.png", "--overwrite")
    assert rc == 2 and "lies inside the frame store" in text
    assert not (store / "x.png").exists()


def test_extract_out_inside_a_recording_folder_is_refused(make_bag, tmp_path: Path,
                                                          capsys) -> None:
    bag = make_bag("b", "ros2-sqlite3", duration_s=1.0)  # a ROS2 bag is a folder
    before = snapshot(bag)
    rc, text = run(capsys, "extract", bag, "--corpus", "scand", "--out", bag / "frames")
    assert rc == 2 and "lies inside the recording" in text
    assert snapshot(bag) == before and not (bag / "frames").exists()
    rc, text = run(capsys, "extract", tmp_path, "--corpus", "scand", "--out", tmp_path / "f")
    assert rc == 2 and "lies inside the recording" in text


def test_a_recording_under_out_is_refused(make_bag, tmp_path: Path, capsys) -> None:
    bag = make_bag("b", duration_s=1.0)
    rc, text = run(capsys, "extract", bag, "--corpus", "scand", "--out", tmp_path)
    assert rc == 2 and "lies inside --out" in text
    assert not (tmp_path / "scand").exists()


def test_a_frame_store_is_not_a_recording(make_bag, tmp_path: Path, capsys) -> None:
    bag = make_bag("b", duration_s=2.0)
    frames = tmp_path / "frames"
    assert run(capsys, "extract", bag, "--corpus", "scand", "--out", frames)[0] == 0
    before = snapshot(frames)
    # into itself, and into another store: a corpus folder, one trajectory, the root
    for src, out in ((frames / "scand", frames), (frames / "scand", tmp_path / "other"),
                     (next((frames / "scand").glob("b_*")), tmp_path / "other")):
        rc, text = run(capsys, "extract", src, "--corpus", "scand", "--out", out)
        assert rc == 2, text
        assert "GemNav frame store" in text or "lies inside --out" in text
    assert snapshot(frames) == before
    assert not (tmp_path / "other").exists()


def test_refuse_output_over_inputs_rules(tmp_path: Path) -> None:
    folder = tmp_path / "in"
    folder.mkdir()
    (folder / "a.txt").write_text("x")
    with pytest.raises(GemNavDataError, match="lies inside the thing"):
        refuse_output_over_inputs(folder / "sub" / "o", [("thing", folder)])
    with pytest.raises(GemNavDataError, match="is the thing"):
        refuse_output_over_inputs(tmp_path / "in" / ".." / "in" / "a.txt",
                                  [("thing", folder / "a.txt")])
    # beside an input, or an input that is not given: fine
    refuse_output_over_inputs(tmp_path / "in2", [("thing", folder), ("none", None)])
    refuse_output_over_inputs(tmp_path / "o.txt", [("thing", folder / "a.txt")])
    with pytest.raises(GemNavDataError, match="lies inside --out"):
        refuse_inputs_inside_output(tmp_path, [("recording", folder / "a.txt")])
