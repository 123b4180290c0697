"""The README's commands work as written on the embedded default.

Every fenced ``bash`` / ``python`` block in README.md is marked by an HTML comment on the line
before it:

- ``<!-- readme: run -->``: run by this test, in order, in one bash session (``python`` blocks
  through the venv's python), in a scratch copy of the repository after the two set-up
  commands; ``<!-- readme: run needs=polars -->`` runs only where that module imports.
- ``<!-- readme: skip REASON -->``: not run (real recordings, a downloaded model, GPUs); the
  reason is required.
- ``<!-- readme: setup -->``: the two set-up commands (``make manifests``, ``make test``), which
  must have been run in this checkout before the run blocks.

``test_every_block_is_marked`` always runs (it is instant). ``test_readme_blocks_run`` takes a
few minutes (it trains the tiny chain), so it is marked slow and runs only with
``GEMNAV_README=1``: ``make readme-check`` and ``.ci/run`` set it.
"""

from __future__ import annotations

import importlib.util
import os
import re
import shutil
import subprocess
import time
from dataclasses import dataclass
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
README = ROOT / "README.md"
MARK = re.compile(r"^<!-- readme: (run|skip|setup)\b\s*(.*?)\s*-->$")
FENCE = re.compile(r"^```([A-Za-z]*)\s*$")
COMMAND_LANGS = ("bash", "sh", "shell", "console", "python")
TIMEOUT_S = 1800


@dataclass(frozen=True)
class Block:
    line: int  # 1-based line of the opening fence
    lang: str
    text: str
    kind: str | None  # run | skip | setup, None when unmarked
    note: str  # skip reason, or run options (needs=...)

    @property
    def needs(self) -> list[str]:
        m = re.search(r"needs=([\w,]+)", self.note)
        return m[1].split(",") if m else []


def read_blocks(text: str) -> list[Block]:
    lines = text.splitlines()
    out, i = [], 0
    while i < len(lines):
        m = FENCE.match(lines[i])
        if not m:
            i += 1
            continue
        start, lang = i, m[1]
        j = i + 1
        while j < len(lines) and lines[j].strip() != "```":
            j += 1
        prev = next((lines[k].strip() for k in range(start - 1, -1, -1) if lines[k].strip()), "")
        mark = MARK.match(prev)
        out.append(Block(start + 1, lang, "\n".join(lines[start + 1 : j]) + "\n",
                         mark[1] if mark else None, mark[2] if mark else ""))
        i = j + 1
    return out


def test_every_block_is_marked() -> None:
    text = README.read_text()
    blocks = read_blocks(text)
    assert blocks, "no fenced blocks found in README.md"
    for b in blocks:
        if b.lang in COMMAND_LANGS:
            assert b.kind is not None, (
                f"README.md:{b.line}: a ```{b.lang} block needs a marker line before it: "
                "<!-- readme: run -->, <!-- readme: skip REASON --> or <!-- readme: setup -->")
        else:  # diagrams and tables only: no commands hide in an unmarked block
            assert b.kind is None, f"README.md:{b.line}: marker on a ```{b.lang} block"
            assert not re.search(r"^\s*(make |gemnav-|python |bash )", b.text, re.M), (
                f"README.md:{b.line}: commands in a block without a language; use ```bash")
        if b.kind == "skip":
            assert b.note, f"README.md:{b.line}: a skip marker needs its reason"
        if b.kind == "run":
            assert not re.search(r"(?<![\w.])/data/|\bDIR\b|\[--", b.text), (
                f"README.md:{b.line}: a run block names real data or a placeholder")
    setup = [b for b in blocks if b.kind == "setup"]
    assert len(setup) == 1 and [ln.split("#")[0].strip() for ln in setup[0].text.splitlines()
                                ] == ["make manifests", "make test"]
    runs = [b for b in blocks if b.kind == "run"]
    assert runs and runs[0].text.startswith("source .venv/bin/activate\n"), (
        "the first run block activates the venv, as the README says once")
    assert text.count("source .venv/bin/activate") == 1
    # the markers are recognised: a block moved away from its marker is unmarked
    moved = read_blocks("<!-- readme: run -->\n\ntext\n```bash\nls\n```\n")
    assert moved[0].kind is None
    assert read_blocks("<!-- readme: run -->\n```bash\nls\n```\n")[0].kind == "run"


def _script(blocks: list[Block]) -> tuple[str, list[str]]:
    parts = ["set -eo pipefail"]
    skipped = []
    for n, b in enumerate(blocks, start=1):
        missing = [m for m in b.needs if importlib.util.find_spec(m) is None]
        label = f"README.md:{b.line} ({b.lang})"
        if missing:
            skipped.append(f"{label}: {', '.join(missing)} not installed")
            continue
        parts.append(f"echo '=== block {n} {label}' >&2; t0=$(date +%s%N)")
        if b.lang == "python":
            parts.append(f"python - <<'GEMNAV_README_PY'\n{b.text}GEMNAV_README_PY")
        else:
            parts.append(b.text)
        parts.append(f"echo \"=== block {n} {label} took $(( ($(date +%s%N) - t0) / 1000000 )) ms\""
                     " >&2")
    return "\n".join(parts) + "\n", skipped


def _scratch(dst: Path) -> None:
    """A copy of the tracked files (mtimes kept, so make sees nothing to rebuild), with the
    venv, the synthetic frame stores and the built manifests of this checkout."""
    files = subprocess.run(["git", "ls-files", "-z"], cwd=ROOT, capture_output=True,
                           check=True).stdout.decode().split("\0")
    for rel in filter(None, files):
        src = ROOT / rel
        if src.is_file():
            (dst / rel).parent.mkdir(parents=True, exist_ok=True)
            shutil.copy2(src, dst / rel)
    (dst / ".venv").symlink_to(ROOT / ".venv")
    (dst / "data").mkdir(exist_ok=True)
    (dst / "data" / "synth").symlink_to(ROOT / "data" / "synth")
    (dst / "manifests").mkdir(exist_ok=True)
    for m in (ROOT / "manifests").glob("*.parquet"):
        shutil.copy2(m, dst / "manifests" / m.name)


@pytest.mark.slow
@pytest.mark.skipif(os.environ.get("GEMNAV_README") != "1",
                    reason="runs the README (minutes): GEMNAV_README=1, make readme-check, .ci/run")
def test_readme_blocks_run(tmp_path: Path) -> None:
    need = [ROOT / "manifests" / "scand_d_h0_m111.parquet",
            ROOT / "data" / "synth" / "frames" / "scand" / "index.parquet",
            ROOT / ".venv" / "bin" / "python"]
    missing = [str(p.relative_to(ROOT)) for p in need if not p.exists()]
    assert not missing, f"run the set-up commands first (make manifests): missing {missing}"
    blocks = [b for b in read_blocks(README.read_text()) if b.kind == "run"]
    script, skipped = _script(blocks)
    work = tmp_path / "repo"
    work.mkdir()
    _scratch(work)
    (tmp_path / "readme.sh").write_text(script)
    # a plain shell: no venv on PATH, no progress bar forced
    venv_bin = str(ROOT / ".venv" / "bin")
    env = {k: v for k, v in os.environ.items()
           if k not in ("VIRTUAL_ENV", "GEMNAV_PROGRESS", "PYTHONPATH")}
    env["PATH"] = os.pathsep.join(p for p in env.get("PATH", "").split(os.pathsep)
                                  if p != venv_bin)
    started = time.monotonic()
    res = subprocess.run(["bash", str(tmp_path / "readme.sh")], cwd=work, env=env,
                         capture_output=True, text=True, timeout=TIMEOUT_S)
    took = time.monotonic() - started
    report = "\n".join(ln for ln in res.stderr.splitlines() if ln.startswith("=== "))
    print(f"README blocks: {len(blocks) - len(skipped)} run, skipped: {skipped}, {took:.0f} s\n"
          + report)
    assert res.returncode == 0, (
        f"a README block failed (exit {res.returncode}):\n{report}\n--- stdout tail ---\n"
        f"{res.stdout[-4000:]}\n--- stderr tail ---\n{res.stderr[-4000:]}")
    assert "\r" not in res.stdout + res.stderr, "a progress bar wrote carriage returns to a log"
    for out in ("card.png", "runs/chain_h0_stretch/C2/gemnav.json", "eval/C2/metrics.json",
                "eval/C2/predictions_in_distribution.png", "runs/C2_again/gemnav.json"):
        assert (work / out).is_file(), f"README commands did not write {out}"
