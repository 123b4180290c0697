"""Runs at once, full disks, interrupts: lock, one-line write failures, exit 130 (issue 9)."""

from __future__ import annotations

import fcntl
import os
import resource
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

from gemnav_data.cli import main
from gemnav_data.extract import LOCK_FILE
from gemnav_data.framestore import TMP_PREFIX, open_store


def extract_cmd(*argv: object) -> list[str]:
    return [sys.executable, "-m", "gemnav_data.cli", "extract", *map(str, argv),
            "--corpus", "scand"]


def run(capsys: pytest.CaptureFixture[str], *argv: object) -> tuple[int, str]:
    rc = main([str(a) for a in argv])
    text = capsys.readouterr()
    return rc, text.out + text.err


def leftovers(store: Path) -> list[str]:
    return sorted(p.name for p in store.rglob(f"{TMP_PREFIX}*"))


def test_a_second_extract_into_a_busy_store_exits_with_a_message(make_bag, tmp_path: Path,
                                                                 capsys) -> None:
    bag = make_bag("b", duration_s=1.0)
    store = tmp_path / "frames" / "scand"
    store.mkdir(parents=True)
    fd = os.open(store / LOCK_FILE, os.O_RDWR | os.O_CREAT)
    fcntl.flock(fd, fcntl.LOCK_EX)  # what a running extract holds
    try:
        rc, text = run(capsys, "extract", bag, "--corpus", "scand", "--out", tmp_path / "frames")
    finally:
        os.close(fd)
    assert rc == 1
    assert text.strip() == (
        f"gemnav-data extract: error: {store}: another gemnav-data extract is writing into this "
        f"output (it holds {LOCK_FILE}); wait for it to finish, then rerun: completed parts "
        "are kept")
    assert sorted(p.name for p in store.iterdir()) == [LOCK_FILE]
    rc, _ = run(capsys, "extract", bag, "--corpus", "scand", "--out", tmp_path / "frames")
    assert rc == 0 and len(open_store(store).index) == 1


def test_two_extracts_at_once_do_not_break_each_other(make_bag, tmp_path: Path,
                                                      capsys) -> None:
    bags = [make_bag(f"b{i}", duration_s=20.0) for i in range(3)]
    frames = tmp_path / "frames"
    first = subprocess.Popen(extract_cmd(*bags, "--out", frames, "--workers", "1"),
                             stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    lock, busy = frames / "scand" / LOCK_FILE, False
    while first.poll() is None and not busy:
        if lock.exists():
            fd = os.open(lock, os.O_RDONLY)
            try:
                fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
            except BlockingIOError:
                busy = True
            finally:
                os.close(fd)
        time.sleep(0.005)
    assert busy, "the first extract ended before it could be overlapped"
    rc, text = run(capsys, "extract", *bags, "--corpus", "scand", "--out", frames)
    _out, err = first.communicate(timeout=300)
    assert rc == 1 and "another gemnav-data extract is writing" in text
    assert first.returncode == 0, err
    assert len(open_store(frames / "scand").index) == 3 and not leftovers(frames / "scand")


def _limit_file_size(blocks: int) -> None:
    resource.setrlimit(resource.RLIMIT_FSIZE, (blocks * 1024, resource.RLIM_INFINITY))


@pytest.mark.parametrize("limit_kb, needle", [
    (0, "extract_report.json: cannot write (File too large)"),
    (4, "poses.parquet: cannot write (Error writing bytes to file"),
])
def test_a_full_disk_is_one_line_per_file_and_a_rerun_completes(
    make_bag, tmp_path: Path, capsys, limit_kb: int, needle: str
) -> None:
    bags = [make_bag(f"b{i}", duration_s=3.0) for i in range(2)]
    frames = tmp_path / "frames"
    done = subprocess.run(extract_cmd(*bags, "--out", frames, "--workers", "1"),
                          capture_output=True, text=True, timeout=300,
                          preexec_fn=lambda: _limit_file_size(limit_kb))
    assert done.returncode == 1
    text = done.stdout + done.stderr
    assert needle in text and "Traceback" not in text
    assert all(len(line) < 400 for line in text.splitlines())
    rc, text = run(capsys, "extract", *bags, "--corpus", "scand", "--out", frames)
    assert rc == 0, text
    assert len(open_store(frames / "scand").index) == 2 and not leftovers(frames / "scand")


def test_sigint_exits_130_quietly_and_a_rerun_completes(make_bag, tmp_path: Path,
                                                        capsys) -> None:
    bags = [make_bag(f"b{i}", duration_s=20.0) for i in range(4)]
    frames = tmp_path / "frames"
    proc = subprocess.Popen(extract_cmd(*bags, "--out", frames, "--workers", "2"),
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                            start_new_session=True)
    store, started = frames / "scand", False
    while proc.poll() is None and not started:
        started = store.is_dir() and any(p.name.startswith(TMP_PREFIX + "spool-")
                                         for p in store.iterdir())
        time.sleep(0.005)
    assert started, "the extract ended before it could be interrupted"
    os.killpg(proc.pid, signal.SIGINT)  # what Ctrl-C does: the whole process group
    _out, err = proc.communicate(timeout=300)
    assert proc.returncode == 130, err
    assert "Traceback" not in err and "KeyboardInterrupt" not in err
    assert err.strip().splitlines()[-1].startswith("gemnav-data extract: interrupted")
    rc, text = run(capsys, "extract", *bags, "--corpus", "scand", "--out", frames)
    assert rc == 0, text
    assert len(open_store(store).index) == 4 and not leftovers(store)


def test_exit_statuses(tmp_path: Path, capsys) -> None:
    with pytest.raises(SystemExit) as usage:  # argparse: a flag missing
        main(["extract", str(tmp_path)])
    assert usage.value.code == 2
    rc, text = run(capsys, "build", "--frames", tmp_path / "none", "--out", tmp_path / "m",
                   "--history", "-1")
    assert rc == 2 and "history = -1" in text
