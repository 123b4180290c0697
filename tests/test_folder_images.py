"""Image folder + pose table: the image column cannot reach outside the folder (issue 9)."""

from __future__ import annotations

import json
import os
from pathlib import Path

import pandas as pd
import pytest
from conftest import tiny_jpeg

from gemnav_data.cli import main
from gemnav_data.framestore import REPORT_FILE
from gemnav_data.jpeg import MAX_IMAGE_BYTES


def extract(capsys: pytest.CaptureFixture[str], folder: Path, out: Path) -> tuple[int, str, dict]:
    rc = main(["extract", str(folder), "--corpus", "scand", "--out", str(out), "--workers", "1"])
    text = capsys.readouterr()
    rows = json.loads((out / "scand" / REPORT_FILE).read_text())["bags"]
    return rc, text.out + text.err, rows[0]


def with_image(folder: Path, row: int, name: str) -> None:
    """Point row ``row`` of the folder's poses.csv at ``name``."""
    table = folder / "poses.csv"
    df = pd.read_csv(table, dtype={"image": str}, keep_default_na=False)
    df.loc[row, "image"] = name
    df.to_csv(table, index=False)


def stored_bytes(out: Path) -> list[bytes]:
    return [p.read_bytes() for p in sorted((out / "scand").rglob("*.jpg"))]


@pytest.mark.parametrize(
    "case", ["dotdot", "absolute", "symlink_out", "dev_zero", "fifo", "folder", "oversize"]
)
def test_hostile_image_paths_are_refused_naming_the_row(make_bag, tmp_path: Path, capsys,
                                                        case: str) -> None:
    folder = make_bag("rec", "folder-csv", duration_s=1.0)
    secret = tmp_path / "secret.jpg"  # a valid JPEG outside the recording folder
    secret.write_bytes(tiny_jpeg(7) + b"SECRET")
    images = folder / "images"
    if case == "dotdot":
        name = "../secret.jpg"
    elif case == "absolute":
        name = str(secret)
    elif case == "symlink_out":
        (images / "link.jpg").symlink_to(secret)
        name = "images/link.jpg"
    elif case == "dev_zero":
        (images / "zero.jpg").symlink_to("/dev/zero")
        name = "images/zero.jpg"
    elif case == "fifo":
        os.mkfifo(images / "pipe.jpg")  # reading it would block forever
        name = "images/pipe.jpg"
    elif case == "folder":
        (images / "dir.jpg").mkdir()
        name = "images/dir.jpg"
    else:
        with (images / "huge.jpg").open("wb") as f:  # sparse: no disk used
            f.truncate(MAX_IMAGE_BYTES + 1)
        name = "images/huge.jpg"
    with_image(folder, 3, name)
    rc, text, row = extract(capsys, folder, tmp_path / "frames")
    assert rc == 1 and row["status"] == "skipped"
    assert f"row 3 (image {name!r})" in row["reason"], row["reason"]
    assert "Traceback" not in text
    assert not any(b"SECRET" in b for b in stored_bytes(tmp_path / "frames"))


def test_symlinks_inside_the_folder_are_followed(make_bag, tmp_path: Path, capsys) -> None:
    folder = make_bag("rec", "folder-csv", duration_s=1.0)
    first = sorted((folder / "images").iterdir())[0]
    (folder / "images" / "again.jpg").symlink_to(first.name)
    with_image(folder, 3, "images/again.jpg")
    rc, _, row = extract(capsys, folder, tmp_path / "frames")
    assert rc == 0 and row["status"] == "extracted"
    assert row["dropped"]["corrupt_jpeg"] == 0


def test_a_missing_image_file_is_one_corrupt_frame(make_bag, tmp_path: Path, capsys) -> None:
    folder = make_bag("rec", "folder-csv", duration_s=1.0)
    with_image(folder, 3, "images/missing.jpg")
    rc, _, row = extract(capsys, folder, tmp_path / "frames")
    assert rc == 0 and row["dropped"]["corrupt_jpeg"] == 1
