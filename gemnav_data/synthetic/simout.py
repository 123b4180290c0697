"""What ``gemnav-sim run`` writes into its ``--out`` folder, and the plots.

- ``episodes.parquet``: one row per episode (outcome, end reason, time, path length, final
  displacement, nearest approach, collision, queries, invalid outputs, SPL, ...) and the driven
  path (``path_xy``: x0, y0, x1, y1, ... one point per control step, metres, world frame);
- ``summary.json``: the summary per modality and overall (``outcomes.summarize``), with the
  policy, episode file, world and simulator settings it was made with;
- ``summary.md``: the paper's deployment-table layout;
- with ``--plot``: ``paths.png`` (every episode's path over the world's landmarks, start, goal
  and where it ended) and ``episode_<k>.mp4`` (the camera at each query, for a few episodes).

Every file goes through a temporary name and a rename (``framestore.write_atomic``).
"""

from __future__ import annotations

import json
import os
import tempfile
from pathlib import Path
from typing import Any

import cv2
import numpy as np
import pandas as pd
import pyarrow as pa
import pyarrow.parquet as pq

from gemnav_data.errors import GemNavDataError
from gemnav_data.framestore import write_atomic, write_json_atomic
from gemnav_data.synthetic.episodes import records
from gemnav_data.synthetic.outcomes import summarize, summary_markdown
from gemnav_data.synthetic.world import CYLINDER, World

EPISODES_FILE, SUMMARY_JSON, SUMMARY_MD, PATHS_PNG = (
    "episodes.parquet", "summary.json", "summary.md", "paths.png")
MARK = "gemnav_sim_run"
_OUTCOME_COLOURS = {"stop": "tab:green", "partial": "tab:orange", "miss": "tab:red"}


def check_out_dir(out: Path, overwrite: bool) -> None:
    """A new or empty folder, or an earlier gemnav-sim run only with ``overwrite``."""
    if out.exists() and not out.is_dir():
        raise GemNavDataError(f"--out {out} exists and is not a folder; pick a folder")
    entries = sorted(os.listdir(out)) if out.is_dir() else []
    if entries and not overwrite:
        ours = (out / SUMMARY_JSON).is_file()
        what = "an earlier gemnav-sim run" if ours else "files that are not a gemnav-sim run"
        raise GemNavDataError(
            f"--out {out} is not empty (it holds {what}: {', '.join(entries[:4])}"
            f"{', ...' if entries[4:] else ''}); pick a new folder or pass --overwrite")


def write_results(out: Path, rows: list[dict[str, Any]], paths: list[np.ndarray],
                  info: dict[str, Any], label: str) -> dict[str, Any]:
    df = pd.DataFrame(rows)
    table = pa.Table.from_pandas(df, preserve_index=False).append_column(
        "path_xy", pa.array([p.astype(np.float32).ravel().tolist() for p in paths],
                            pa.list_(pa.float32())))
    out.mkdir(parents=True, exist_ok=True)
    write_atomic(out / EPISODES_FILE, lambda tmp: pq.write_table(table, tmp, compression="zstd"))
    summary = summarize(df)
    write_json_atomic({MARK: info, "label": label, **summary}, out / SUMMARY_JSON)
    md = summary_markdown(summary, label)
    write_atomic(out / SUMMARY_MD, lambda tmp: tmp.write_text(md))
    return summary


def plot_paths(out_png: Path, world: World, episodes: pd.DataFrame, results: pd.DataFrame,
               paths: list[np.ndarray], title: str) -> None:
    """Top-down: landmarks, and per episode its path coloured by outcome."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from matplotlib.patches import Circle, Polygon

    every = np.concatenate([*paths, episodes[["goal_x_m", "goal_y_m"]].to_numpy()])
    lo, hi = every.min(axis=0) - 3.0, every.max(axis=0) + 3.0
    fig, ax = plt.subplots(figsize=(9, 9 * (hi[1] - lo[1]) / max(hi[0] - lo[0], 1e-6) + 0.6))
    for i in range(len(world.xy_m)):
        c = world.xy_m[i]
        if np.any(c + world.bound_m[i] < lo) or np.any(c - world.bound_m[i] > hi):
            continue
        if world.kind[i] == CYLINDER:
            ax.add_patch(Circle(tuple(c), world.radius_m[i], color="0.45"))
        else:
            r = world.rot_rad[i]
            hx, hy = world.half_m[i]
            corners = np.array([[hx, hy], [-hx, hy], [-hx, -hy], [hx, -hy]])
            rot = np.array([[np.cos(r), -np.sin(r)], [np.sin(r), np.cos(r)]])
            ax.add_patch(Polygon(c + corners @ rot.T, closed=True, color="0.45"))
    for ep, res, path in zip(records(episodes), records(results), paths, strict=True):
        col = _OUTCOME_COLOURS[str(res["outcome"])]
        sx, sy, syaw = float(ep["start_x_m"]), float(ep["start_y_m"]), float(ep["start_yaw_rad"])
        gx, gy = float(ep["goal_x_m"]), float(ep["goal_y_m"])
        ax.plot(path[:, 0], path[:, 1], color=col, lw=1.2, alpha=0.85)
        ax.plot(sx, sy, "o", color="k", ms=4)
        ax.arrow(sx, sy, 0.8 * np.cos(syaw), 0.8 * np.sin(syaw), color="k", width=0.05,
                 head_width=0.3)
        ax.plot(gx, gy, "*", color="tab:blue", ms=11)
        ax.add_patch(Circle((gx, gy), 1.0, fill=False, ec="tab:blue", lw=0.6))
        ax.plot(path[-1, 0], path[-1, 1], "x" if res["collided"] else "s", color=col, ms=6)
        ax.annotate(str(ep["episode"]), (sx, sy), fontsize=7, xytext=(3, 3),
                    textcoords="offset points")
    handles = [plt.Line2D([], [], color=c, label=o) for o, c in _OUTCOME_COLOURS.items()]
    handles += [plt.Line2D([], [], marker="*", ls="", color="tab:blue", label="goal (1 m ring)"),
                plt.Line2D([], [], marker="o", ls="", color="k", label="start (arrow: heading)"),
                plt.Line2D([], [], marker="x", ls="", color="k", label="collision"),
                plt.Line2D([], [], marker="s", ls="", color="k", label="end")]
    ax.legend(handles=handles, loc="upper right", fontsize=8, framealpha=0.9)
    ax.set_xlim(lo[0], hi[0])
    ax.set_ylim(lo[1], hi[1])
    ax.set_aspect("equal")
    ax.set_xlabel("world x (m)")
    ax.set_ylabel("world y (m)")
    ax.set_title(title, fontsize=10)
    ax.grid(alpha=0.2)
    fig.tight_layout()

    def save(tmp: Path) -> None:
        fig.savefig(tmp, dpi=110, format="png")

    write_atomic(out_png, save)
    plt.close(fig)


def write_video(path: Path, frames: list[np.ndarray], fps: float, scale: int = 3) -> None:
    """The camera frames (BGR) as an MP4 (mp4v), each upscaled ``scale`` times to be seen."""
    if not frames:
        return
    h, w = frames[0].shape[:2]
    size = (w * scale, h * scale)
    with tempfile.TemporaryDirectory(dir=path.parent) as tmpdir:
        tmp = Path(tmpdir) / path.name
        writer = cv2.VideoWriter(str(tmp), cv2.VideoWriter.fourcc(*"mp4v"), fps, size)
        if not writer.isOpened():
            raise GemNavDataError(f"{path}: opencv cannot write MP4 here; run without --plot")
        for f in frames:
            writer.write(cv2.resize(f, size, interpolation=cv2.INTER_NEAREST))
        writer.release()
        os.replace(tmp, path)


def read_summary(run_dir: Path) -> dict[str, Any]:
    path = run_dir / SUMMARY_JSON
    try:
        data: dict[str, Any] = json.loads(path.read_text())
    except (OSError, ValueError) as exc:
        raise GemNavDataError(f"{path}: no readable gemnav-sim summary ({exc}); run "
                              "`gemnav-sim run --out` there first") from exc
    if MARK not in data:
        raise GemNavDataError(f"{path}: not a gemnav-sim summary")
    return data
