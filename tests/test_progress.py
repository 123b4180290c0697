"""Progress: a bar on a terminal, plain lines (no carriage returns) in a log; extract prints a
line per recording as it finishes."""

from __future__ import annotations

import io

import pytest

from gemnav_data.cli import main
from gemnav_data.progress import BagProgress, Progress, choose_mode


class Tty(io.StringIO):
    def isatty(self) -> bool:
        return True


def test_mode_follows_the_stream(monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.delenv("GEMNAV_PROGRESS", raising=False)
    assert choose_mode(io.StringIO()) == "lines" and choose_mode(Tty()) == "bar"
    assert choose_mode(Tty(), quiet=True) == "off"
    monkeypatch.setenv("GEMNAV_PROGRESS", "lines")
    assert choose_mode(Tty()) == "lines"


def test_lines_in_a_log_bar_on_a_terminal(monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.delenv("GEMNAV_PROGRESS", raising=False)
    log = io.StringIO()
    with Progress(10, "train", "step", every_s=0.0, stream=log) as p:
        for _ in range(10):
            p.update(1, postfix="loss 0.5")
    text = log.getvalue()
    assert "\r" not in text and "train: 10/10 steps" in text and "loss 0.5" in text
    assert len(text.splitlines()) == 11  # one a step (every_s=0) and the last at close
    quiet = io.StringIO()
    with Progress(10, "train", stream=quiet, every_s=3600) as p:
        p.update(5)
    assert len(quiet.getvalue().splitlines()) == 1  # only the closing line within the hour
    tty = Tty()
    with Progress(3, "eval", "row", stream=tty) as p:
        p.update(3)
    assert "\r" in tty.getvalue() and "3/3" in tty.getvalue()


def test_bag_progress_lines() -> None:
    log = io.StringIO()
    with BagProgress([1_000_000, 3_000_000], stream=log, mode="lines") as p:
        p.done({"group": "a", "status": "extracted", "frames_kept": 10, "segments": 1}, 1_000_000)
        p.done({"group": "b", "status": "skipped", "reason": "b: no image topic"}, 3_000_000)
    lines = log.getvalue().splitlines()
    assert lines[0].startswith("[1/2] a extracted: 10 frames, 1 segments")
    assert "extract 1/2 bags, 10 frames" in lines[0] and "ETA" in lines[0]
    assert lines[1].startswith("[2/2] b skipped (b: no image topic)")
    assert "\r" not in log.getvalue()


def test_extract_prints_a_line_per_recording(make_bag, tmp_path, capsys,
                                             monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.delenv("GEMNAV_PROGRESS", raising=False)
    bags = [make_bag(f"r{i}", "ros1") for i in range(2)]
    rc = main(["extract", *map(str, bags), "--corpus", "scand", "--out", str(tmp_path / "f"),
               "--workers", "2"])
    err = capsys.readouterr().err
    assert rc == 0
    done = sorted(ln.split("]")[0] + "]" for ln in err.splitlines() if ln.startswith("["))
    assert done == ["[1/2]", "[2/2]"] and "\r" not in err
