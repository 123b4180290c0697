"""`inspect --plot`: checks its inputs before any work, says where the PNG is first, and draws
cards a person can read (legend, numbered waypoints, stop cards without a trajectory)."""

from __future__ import annotations

from pathlib import Path

import cv2
import numpy as np
import pytest
from manifest_fixtures import walking_store

from gemnav_data.cli import main
from gemnav_data.manifest import read_manifest, read_meta
from gemnav_data.plots import manifest_figure


@pytest.fixture(scope="module")
def built(tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, Path]:
    store = walking_store(tmp_path_factory.mktemp("frames") / "scand", n_groups=4, n_frames=300)
    out = tmp_path_factory.mktemp("m") / "scand_d_h2_m111.parquet"
    assert main(["build", "--frames", str(store), "--out", str(out), "--quiet",
                 "--history", "2"]) == 0
    return store, out


def test_missing_frames_fails_before_any_work(built: tuple[Path, Path], tmp_path: Path,
                                              capsys: pytest.CaptureFixture[str]) -> None:
    _, manifest = built
    png = tmp_path / "card.png"
    assert main(["inspect", str(manifest), "--plot", str(png), "--frames",
                 str(tmp_path / "nowhere")]) == 2
    cap = capsys.readouterr()
    assert cap.out == ""  # no summary printed first
    assert "nowhere" in cap.err and "neither" in cap.err and not png.exists()
    assert main(["inspect", str(manifest), "--plot", str(png)]) == 2
    assert "give --frames" in capsys.readouterr().err and not png.exists()
    assert main(["inspect", str(manifest), "--plot", str(tmp_path / "no" / "c.png"),
                 "--frames", str(built[0])]) == 2
    assert "does not exist" in capsys.readouterr().err
    # a PNG inside the frame store it reads is refused before anything else
    assert main(["inspect", str(manifest), "--plot", str(built[0] / "c.png"),
                 "--frames", str(built[0]), "--overwrite"]) == 2
    assert "lies inside the frame store" in capsys.readouterr().err


def test_png_path_comes_before_the_summary(built: tuple[Path, Path], tmp_path: Path,
                                           capsys: pytest.CaptureFixture[str]) -> None:
    store, manifest = built
    png = tmp_path / "card.png"
    for frames in (store, store.parent):  # the corpus folder or the root
        assert main(["inspect", str(manifest), "--plot", str(png), "--frames", str(frames),
                     "--overwrite"]) == 0
        out = capsys.readouterr().out.splitlines()
        assert out[0].startswith(f"wrote {png} (1400x") and "goal distance (m)" in "\n".join(out)
    img = cv2.imread(str(png))
    assert img is not None and img.shape[1] == 1400


def test_cards_show_what_the_row_means(built: tuple[Path, Path]) -> None:
    store, manifest = built
    df, meta = read_manifest(manifest)
    fig = manifest_figure(df, frames=store, n_cards=5, seed=0, counts=meta["counts"])
    axes = {ax.get_title(): ax for ax in fig.axes}
    answers = {t: ax for t, ax in axes.items() if t.startswith("answer:")}
    assert len(answers) == 5
    for title, ax in answers.items():
        scatters = [c for c in ax.collections if len(c.get_offsets())]
        if "8 waypoints" in title:  # numbered, coloured by index
            assert len(scatters) == 1 and len(scatters[0].get_offsets()) == 8
            assert {t.get_text() for t in ax.texts} == {"1", "4", "8"}
        else:  # stop / negative: the target only, no trajectory drawn
            assert "<goal_reached>" in title or "<goal_unreachable>" in title
            assert not scatters and len(ax.lines) == 2  # robot and goal markers
    assert any("<goal_reached>" in t for t in answers)
    assert any("<goal_unreachable>" in t for t in answers)
    # history frames when h > 0, images present (not the grey placeholder)
    hist = [ax for t, ax in axes.items() if t.startswith("history t=")]
    assert len(hist) == 5 and all(ax.images for ax in hist)
    # the legend names the goal star and the robot triangle
    labels = [t.get_text() for leg in fig.legends for t in leg.get_texts()]
    assert any("robot" in x for x in labels) and any("goal" in x for x in labels)
    # the drop panel shows the metadata's counts
    drops = next(ax for t, ax in axes.items() if t.startswith("dropped"))
    widths = sorted(round(p.get_width()) for p in drops.patches)
    want = sorted(v for k, v in read_meta(manifest)["counts"].items()
                  if k.startswith("dropped_"))
    assert widths == want
    # readable at 100%: no text below 9 pt
    sizes = [t.get_fontsize() for ax in fig.axes for t in
             [ax.title, ax.xaxis.label, ax.yaxis.label, *ax.texts]]
    assert min(sizes) >= 9, min(sizes)
    assert np.isfinite(fig.get_size_inches()).all()
