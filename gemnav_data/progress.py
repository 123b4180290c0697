"""Progress a person can follow, on a terminal and in a log file alike.

One rule for every long command (extract, train, eval, bench): on a terminal, one tqdm bar on
stderr; anywhere else (``nohup``, ``make ... > log``, CI), plain lines at most every
``every_s`` seconds and at the end, never a carriage return. ``GEMNAV_PROGRESS=bar|lines|off``
overrides the choice (tests use it).

:class:`Progress` counts steps; :class:`BagProgress` is extract's: bags done of total, frames
kept, MB/s and an ETA from the bytes of the recordings still to read, and one line per
recording as it finishes.
"""

from __future__ import annotations

import os
import sys
import time
from typing import Any, TextIO

MODES = ("bar", "lines", "off")


def choose_mode(stream: TextIO, quiet: bool = False) -> str:
    """``bar`` on a terminal, ``lines`` elsewhere, ``off`` when quiet (env var first)."""
    forced = os.environ.get("GEMNAV_PROGRESS", "")
    if forced in MODES:
        return forced
    if quiet:
        return "off"
    isatty = getattr(stream, "isatty", None)
    return "bar" if isatty is not None and isatty() else "lines"


def fmt_duration(seconds: float) -> str:
    s = max(0, round(seconds))
    return f"{s // 3600}:{s // 60 % 60:02d}:{s % 60:02d}"


class Progress:
    """``update(n)`` per step; a bar on a terminal, a line every ``every_s`` s otherwise."""

    def __init__(self, total: int | None, desc: str, unit: str = "step", *, initial: int = 0,
                 every_s: float = 30.0, stream: TextIO | None = None, quiet: bool = False,
                 mode: str | None = None) -> None:
        self.stream = stream or sys.stderr
        self.mode = mode or choose_mode(self.stream, quiet)
        self.total, self.desc, self.unit = total, desc, unit
        self.n = self.initial = initial
        self.every_s = every_s
        self.t0 = self._last = time.monotonic()
        self.postfix = ""
        self._bar: Any = None
        if self.mode == "bar":
            from tqdm import tqdm

            self._bar = tqdm(total=total, initial=initial, desc=desc, unit=unit,
                             file=self.stream, dynamic_ncols=True)

    def update(self, n: int = 1, postfix: str | None = None) -> None:
        self.n += n
        if postfix is not None:
            self.postfix = postfix
        if self._bar is not None:
            if postfix is not None:
                self._bar.set_postfix_str(postfix, refresh=False)
            self._bar.update(n)
        elif self.mode == "lines" and time.monotonic() - self._last >= self.every_s:
            self._line()

    def write(self, text: str) -> None:
        """A line of its own (above the bar on a terminal); printed unless ``off``."""
        if self._bar is not None:
            self._bar.write(text, file=self.stream)
        elif self.mode != "off":
            print(text, file=self.stream, flush=True)

    def status(self) -> str:
        elapsed = time.monotonic() - self.t0
        done = self.n - self.initial
        rate = done / elapsed if elapsed > 0 else 0.0
        of = f"/{self.total}" if self.total is not None else ""
        eta = ""
        if self.total is not None and rate > 0:
            eta = f", ETA {fmt_duration((self.total - self.n) / rate)}"
        extra = f", {self.postfix}" if self.postfix else ""
        return (f"{self.desc}: {self.n}{of} {self.unit}s, {rate:.2f} {self.unit}/s, "
                f"elapsed {fmt_duration(elapsed)}{eta}{extra}")

    def _line(self) -> None:
        self._last = time.monotonic()
        print(self.status(), file=self.stream, flush=True)

    def close(self) -> None:
        if self._bar is not None:
            self._bar.close()
            self._bar = None
        elif self.mode == "lines" and self.n > self.initial:
            self._line()

    def __enter__(self) -> Progress:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


class BagProgress:
    """extract's overall progress: ``done(row, size)`` as each recording finishes."""

    def __init__(self, sizes: list[int], stream: TextIO | None = None,
                 mode: str | None = None) -> None:
        self.stream = stream or sys.stderr
        self.mode = mode or choose_mode(self.stream)
        self.total_bytes = max(1, sum(sizes))
        self.n_bags = len(sizes)
        self.done_bags = self.done_bytes = self.frames = 0
        self.t0 = time.monotonic()
        self._bar: Any = None
        if self.mode == "bar":
            from tqdm import tqdm

            self._bar = tqdm(total=self.n_bags, desc="extract", unit="bag", file=self.stream,
                             dynamic_ncols=True,
                             bar_format="{desc} {n_fmt}/{total_fmt} bags |{bar}| {postfix}")
            self._bar.set_postfix_str(self.status(), refresh=True)

    def status(self) -> str:
        elapsed = time.monotonic() - self.t0
        mbps = self.done_bytes / 1e6 / elapsed if elapsed > 0 else 0.0
        left = self.total_bytes - self.done_bytes
        eta = fmt_duration(left / (self.done_bytes / elapsed)) if self.done_bytes else "?"
        return (f"{self.frames} frames, {mbps:.1f} MB/s, elapsed {fmt_duration(elapsed)}, "
                f"ETA {eta}")

    def done(self, row: dict[str, Any], size: int) -> dict[str, Any]:
        """Count one finished recording and print its line; returns ``row``."""
        self.done_bags += 1
        self.done_bytes += size
        self.frames += int(row.get("frames_kept") or 0)
        what = row["status"]
        if row.get("segments") is not None and what != "skipped":
            what += f": {row.get('frames_kept', 0)} frames, {row['segments']} segments"
        if row.get("reason"):
            what += f" ({row['reason']})"
        line = f"[{self.done_bags}/{self.n_bags}] {row['group']} {what}"
        if self._bar is not None:
            self._bar.write(line, file=self.stream)
            self._bar.set_postfix_str(self.status(), refresh=False)
            self._bar.update(1)
        elif self.mode != "off":
            print(f"{line}  | extract {self.done_bags}/{self.n_bags} bags, {self.status()}",
                  file=self.stream, flush=True)
        return row

    def close(self) -> None:
        if self._bar is not None:
            self._bar.close()
            self._bar = None

    def __enter__(self) -> BagProgress:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()
