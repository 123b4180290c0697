"""Figures of a manifest (matplotlib, Agg): what ``gemnav-data inspect --plot`` draws.

Body-frame plots follow the robot's view from above: x (forward) points up the page, y (left)
points left, so a left turn curves to the left on the page.
"""

from __future__ import annotations

from pathlib import Path

import cv2
import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt
import numpy as np
import pandas as pd
from matplotlib.axes import Axes
from matplotlib.figure import Figure

from gemnav_data.manifest import MODALITY_NAMES, TARGETS

TARGET_COLOURS = {"trajectory": "tab:blue", "goal_reached": "tab:green",
                  "goal_unreachable": "tab:red"}


def _waypoints(row: pd.Series) -> np.ndarray | None:
    w = row["waypoints"]
    return None if w is None else np.asarray(w, dtype=np.float64).reshape(8, 2)


# Card kinds in the order they are shown: a trajectory of each goal modality, then a stop row
# and a cross-trajectory negative (None: any modality).
CARD_KINDS = (("trajectory", 5), ("trajectory", 4), ("goal_reached", None),
              ("goal_unreachable", None), ("trajectory", 6))


def pick_cards(df: pd.DataFrame, n: int, seed: int) -> pd.DataFrame:
    """Rows that show the variety (CARD_KINDS first), then rows at random."""
    rng = np.random.default_rng(seed)
    shuffled = df.iloc[rng.permutation(len(df))]
    chosen: list[int] = []
    for target, modality in CARD_KINDS:
        m = shuffled["target"] == target
        if modality is not None:
            m &= shuffled["modality"] == modality
        hit = shuffled.index[m & ~shuffled.index.isin(chosen)]
        if len(hit):
            chosen.append(hit[0])
    rest = [i for i in shuffled.index if i not in set(chosen)][: max(0, n - len(chosen))]
    return df.loc[(chosen + rest)[:n]]


def _image(frames: Path | None, traj_id: str, t: int, flip: bool) -> np.ndarray | None:
    if frames is None:
        return None
    path = frames / traj_id / "frames" / f"{int(t):06d}.jpg"
    img = cv2.imread(str(path), cv2.IMREAD_COLOR)
    if img is None:
        return None
    img = cv2.cvtColor(img, cv2.COLOR_BGR2RGB)
    return img[:, ::-1] if flip else img


def _show(ax: Axes, img: np.ndarray | None, title: str) -> None:
    ax.set_title(title, fontsize=8)
    ax.set_xticks([])
    ax.set_yticks([])
    if img is None:
        ax.text(0.5, 0.5, "no image" if title else "", ha="center", va="center",
                transform=ax.transAxes, fontsize=8, color="grey")
        ax.set_facecolor("#f2f2f2")
    else:
        ax.imshow(img)


def _topdown(ax: Axes, row: pd.Series) -> None:
    """Waypoints and goal from above: forward is up, left is left (plot -y on the x axis)."""
    wp = _waypoints(row)
    gx, gy = (float(v) for v in row["goal_xy"])
    ax.plot([0], [0], marker="^", color="black", ms=8, label="robot at t")
    if wp is not None:
        ax.plot(-wp[:, 1], wp[:, 0], "-o", color="tab:blue", ms=3, label="waypoints")
    ax.plot([-gy], [gx], marker="*", color=TARGET_COLOURS[row["target"]], ms=12, label="goal")
    pts = [np.array([[0.0, 0.0], [-gy, gx]])]
    if wp is not None:
        pts.append(np.c_[-wp[:, 1], wp[:, 0]])
    span = max(1.0, float(np.abs(np.concatenate(pts)).max()) * 1.15)
    ax.set_xlim(-span, span)
    ax.set_ylim(-0.3 * span, span * 1.1)
    ax.set_aspect("equal")
    ax.grid(alpha=0.3)
    ax.set_xlabel("-y (m, right +)", fontsize=7)
    ax.set_ylabel("x forward (m)", fontsize=7)
    ax.tick_params(labelsize=7)
    ax.set_title(f"{row['target']}  d={row['goal_dist_m']:.1f} m", fontsize=8)


def manifest_figure(df: pd.DataFrame, frames: str | Path | None = None, n_cards: int = 4,
                    seed: int = 0, title: str = "") -> Figure:
    frames_path = Path(frames) if frames else None
    cards = pick_cards(df, n_cards, seed)
    fig = plt.figure(figsize=(12, 3.6 * (1 + len(cards))))
    grid = fig.add_gridspec(1 + len(cards), 3, hspace=0.45, wspace=0.25)
    fig.suptitle(f"{title}  ({len(df)} rows)", fontsize=12, y=0.995)
    fig.subplots_adjust(top=0.96, bottom=0.03)

    ax = fig.add_subplot(grid[0, 0])
    bins = np.linspace(0.0, max(1.0, float(df["goal_dist_m"].max())), 40)
    for target in TARGETS:
        d = df.loc[df["target"] == target, "goal_dist_m"].to_numpy()
        if d.size:
            ax.hist(d, bins=bins.tolist(), alpha=0.7, color=TARGET_COLOURS[target],
                    label=f"{target} ({d.size})")
    ax.set_xlabel("goal distance (m)")
    ax.set_ylabel("rows")
    ax.legend(fontsize=7)
    ax.set_title("goal distance by target", fontsize=9)

    ax = fig.add_subplot(grid[0, 1])
    traj = df[(df["target"] == "trajectory") & df["waypoints"].notna()]
    sample = traj.sample(n=min(len(traj), 3000), random_state=seed) if len(traj) else traj
    if len(sample):
        wp = np.stack(list(sample["waypoints"])).reshape(-1, 8, 2)
        for k, colour in zip((0, 3, 7), ("tab:cyan", "tab:blue", "navy"), strict=True):
            ax.scatter(-wp[:, k, 1], wp[:, k, 0], s=2, alpha=0.3, color=colour,
                       label=f"waypoint {k + 1}")
    ax.plot([0], [0], marker="^", color="black", ms=8)
    ax.set_aspect("equal", adjustable="datalim")
    ax.grid(alpha=0.3)
    ax.set_xlabel("-y (m, right +)")
    ax.set_ylabel("x forward (m)")
    ax.legend(fontsize=7, markerscale=4)
    ax.set_title("body-frame waypoints (trajectory rows)", fontsize=9)

    ax = fig.add_subplot(grid[0, 2])
    goals = df.sample(n=min(len(df), 3000), random_state=seed)
    gxy = np.stack(list(goals["goal_xy"]))
    for target in TARGETS:
        m = goals["target"].to_numpy() == target
        if m.any():
            ax.scatter(-gxy[m, 1], gxy[m, 0], s=2, alpha=0.4, color=TARGET_COLOURS[target],
                       label=target)
    ax.plot([0], [0], marker="^", color="black", ms=8)
    ax.set_aspect("equal")
    ax.grid(alpha=0.3)
    ax.set_xlabel("-y (m, right +)")
    ax.set_ylabel("x forward (m)")
    ax.legend(fontsize=7, markerscale=4)
    ax.set_title("goal positions, body frame", fontsize=9)

    for i, (_, row) in enumerate(cards.iterrows(), start=1):
        flip = bool(row["flip"])
        tag = (f"#{row['sample_id']} {row['split']} {MODALITY_NAMES[int(row['modality'])]}"
               f"{' flipped' if flip else ''}")
        _show(fig.add_subplot(grid[i, 0]),
              _image(frames_path, row["traj_id"], row["t"], flip),
              f"current: {row['traj_id']} t={row['t']}\n{tag}")
        has_goal_image = int(row["modality"]) in (5, 6)
        goal_img = (_image(frames_path, row["goal_traj_id"], row["goal_t"], flip)
                    if has_goal_image else None)
        goal_title = (f"goal view: {row['goal_traj_id']} t={row['goal_t']}" if has_goal_image
                      else "no goal image (pose goal)")
        _show(fig.add_subplot(grid[i, 1]), goal_img, goal_title)
        _topdown(fig.add_subplot(grid[i, 2]), row)
    return fig
