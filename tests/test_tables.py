"""gemnav-eval matrix end to end on two tiny trained runs (h = 0 and h = 2), a handful of rows."""

# Fixtures imported from a shared module are redefined as test arguments by design.
# ruff: noqa: F811

from __future__ import annotations

import json
from pathlib import Path

import pandas as pd
import pytest
from eval_fixtures import run_h0, run_h2  # noqa: F401
from model_fixtures import data_dir, tiny_dir  # noqa: F401

from gemnav_model.evaluate import main


def test_matrix_writes_the_papers_tables(
    run_h0: Path, run_h2: Path, data_dir: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    out = tmp_path / "tables"
    common = [
        "matrix",
        *("--runs", str(run_h0), str(run_h2)),
        *("--manifest-dir", str(data_dir / "manifests"), "--manifest", "m_h{h}.parquet"),
        *("--manifest-ood", "m_h{h}.parquet", "--frames", str(data_dir / "frames")),
        *("--frames-ood", str(data_dir / "frames"), "--windows", "0,2", "--limit", "2"),
        *("--split", "train", "--quiet"),
    ]
    argv = [*common, "--out", str(out)]
    assert main(argv) == 0
    printed = capsys.readouterr().out
    md = (out / "tables.md").read_text()
    assert printed == md
    for heading in ("## Table 1", "## History depth", "## Matched and unmatched", "## Decode mode"):
        assert heading in md
    matrix = json.loads((out / "matrix.json").read_text())
    cells = matrix["cells"]
    # 2 runs x 2 windows x 2 sets, each cell both decode modes, 2 rows.
    assert len(cells) == 8 and all(c["n_rows"] == 2 for c in cells)
    assert {(c["trained_history"], c["window"], c["matched"]) for c in cells} == {
        (0, 0, True),
        (0, 2, False),
        (2, 2, True),
        (2, 0, False),
    }
    assert all(set(c["decode"]) == {"continuous", "snapped"} for c in cells)
    # Each run is read on the manifest of its own depth.
    assert {(c["trained_history"], Path(c["manifest"]).name) for c in cells} == {
        (0, "m_h0.parquet"),
        (2, "m_h2.parquet"),
    }
    # tables.json repeats the cells' numbers: recompute the history-depth row from matrix.json.
    numbers = json.loads((out / "tables.json").read_text())
    for row in numbers["history_depth"]:
        cell = next(
            c
            for c in cells
            if c["run"] == row["run"] and c["matched"] and c["set"] == "in_distribution"
        )
        assert row["ade_id"] == cell["decode"]["continuous"]["combined"]["ade_m"]
    assert len(numbers["decode_mode"]) == 4 and len(numbers["windows"]) == 8
    # Table 1's numbers are the matched cells' continuous ones.
    for row in numbers["table1"]:
        cell = next(
            c for c in cells if c["run"] == row["run"] and c["matched"] and c["set"] == row["set"]
        )
        g = cell["decode"]["continuous"]
        assert row["ade_combined"] == g["combined"]["ade_m"]
        assert (row["stop_correct"], row["stop_n"]) == (
            g["combined"]["stop_correct"],
            g["combined"]["stop_n"],
        )
    # Same command again: refused without --overwrite, same bytes with it (seeded sample).
    before = (out / "matrix.json").read_bytes()
    assert main(argv) == 2
    assert "is not empty" in capsys.readouterr().err
    assert main([*argv, "--overwrite"]) == 0
    assert (out / "matrix.json").read_bytes() == before
    # An output inside an input is refused, --overwrite or not.
    assert main([*common, "--out", str(run_h0 / "tables"), "--overwrite"]) == 2
    assert "lies inside the run folder" in capsys.readouterr().err
    assert not (run_h0 / "tables").exists()
    assert pd.read_parquet(data_dir / "manifests" / "m_h0.parquet").shape[0] > 0
