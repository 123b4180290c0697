"""Figures of a manifest (matplotlib, Agg): what ``gemnav-data inspect --plot`` draws.

A row of overview panels (goal distance by target, body-frame waypoints coloured by index,
goal positions, what each build stage dropped), then one card per sample row: its history
frames (when h > 0), current view, goal view and a top-down plot of the answer. A trajectory
card draws the eight numbered waypoints; a stop or negative card draws only its target (the
stop token), never a trajectory that is not the answer.

Body-frame plots follow the robot's view from above: x (forward) points up the page, y (left)
points left, so a left turn curves to the left on the page. Text is sized to be read at 100%
on a laptop screen (11 pt at 100 dpi; the figure is 1400 px wide).
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import cv2
import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt
import numpy as np
import pandas as pd
from matplotlib.axes import Axes
from matplotlib.figure import Figure
from matplotlib.lines import Line2D
from matplotlib.ticker import MaxNLocator

from gemnav_data.manifest import MODALITY_NAMES, TARGETS

DPI = 100
FONT: dict[str, Any] = {"font.size": 11, "axes.titlesize": 11, "axes.labelsize": 11,
                        "xtick.labelsize": 10, "ytick.labelsize": 10, "legend.fontsize": 10}
TARGET_COLOURS = {"trajectory": "tab:blue", "goal_reached": "tab:green",
                  "goal_unreachable": "tab:red"}
WAYPOINT_CMAP = "viridis"  # sequential: waypoint 1 dark, waypoint 8 yellow
STOP_TEXT = {"goal_reached": "<goal_reached> (stop)", "goal_unreachable": "<goal_unreachable>"}
DROP_LABELS = {"behind": "goal behind", "redraw_exhausted": "no goal after\nredraws",
               "rotation": "turn in place", "short_horizon": "short horizon\n(< 8 waypoints)"}
ROBOT: dict[str, Any] = {"marker": "^", "color": "black", "ms": 10, "ls": "none"}
GOAL: dict[str, Any] = {"marker": "*", "ms": 16, "ls": "none", "markeredgecolor": "black",
                        "markeredgewidth": 0.6}

# Card kinds in the order they are shown: a trajectory of each goal modality, then a stop row
# and a cross-trajectory negative (None: any modality).
CARD_KINDS = (("trajectory", 5), ("trajectory", 4), ("goal_reached", None),
              ("goal_unreachable", None), ("trajectory", 6))


def _waypoints(row: pd.Series) -> np.ndarray | None:
    w = row["waypoints"]
    return None if w is None else np.asarray(w, dtype=np.float64).reshape(8, 2)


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


def _strip(images: list[np.ndarray | None]) -> np.ndarray | None:
    """History frames side by side (oldest left), a white gap between them."""
    have = [im for im in images if im is not None]
    if not have:
        return None
    h = max(im.shape[0] for im in have)
    gap = np.full((h, max(2, h // 20), 3), 255, np.uint8)
    tiles: list[np.ndarray] = []
    for im in images:
        tile = np.full((h, have[0].shape[1], 3), 235, np.uint8) if im is None else cv2.resize(
            im, (round(im.shape[1] * h / im.shape[0]), h))
        tiles += [tile, gap]
    return np.concatenate(tiles[:-1], axis=1)


def _show(ax: Axes, img: np.ndarray | None, title: str, empty: str = "no image") -> None:
    ax.set_title(title)
    ax.set_xticks([])
    ax.set_yticks([])
    if img is None:
        ax.text(0.5, 0.5, empty, ha="center", va="center", transform=ax.transAxes,
                color="dimgrey")
        ax.set_facecolor("#f2f2f2")
    else:
        ax.imshow(img)


def _topdown(ax: Axes, row: pd.Series) -> None:
    """The row's answer from above: forward is up, left is left (-y on the page's x axis)."""
    target = str(row["target"])
    gx, gy = (float(v) for v in row["goal_xy"])
    ax.plot([0], [0], **ROBOT)
    ax.plot([-gy], [gx], color=TARGET_COLOURS[target], **GOAL)
    pts = [np.array([[0.0, 0.0], [-gy, gx]])]
    wp = _waypoints(row) if target == "trajectory" else None
    if wp is not None:
        ax.plot(-wp[:, 1], wp[:, 0], "-", color="lightgrey", lw=1.5, zorder=1)
        ax.scatter(-wp[:, 1], wp[:, 0], c=np.arange(1, 9), cmap=WAYPOINT_CMAP, vmin=1, vmax=8,
                   s=36, zorder=2, edgecolors="black", linewidths=0.4)
        for k in (0, 3, 7):  # numbers on the first, a middle and the last waypoint
            ax.annotate(str(k + 1), (-wp[k, 1], wp[k, 0]), xytext=(6, 0),
                        textcoords="offset points", va="center", fontsize=10)
        pts.append(np.c_[-wp[:, 1], wp[:, 0]])
    every = np.concatenate(pts)
    span = max(1.0, float(np.abs(every).max()) * 1.2)
    ax.set_xlim(-span, span)
    ax.set_ylim(min(-0.3 * span, float(every[:, 1].min()) - 0.15 * span), span * 1.1)
    ax.set_aspect("equal")
    ax.xaxis.set_major_locator(MaxNLocator(5))
    ax.grid(alpha=0.3)
    ax.set_xlabel("-y: right of the robot (m)")
    ax.set_ylabel("x: forward (m)")
    answer = "8 waypoints" if target == "trajectory" else STOP_TEXT[target]
    ax.set_title(f"answer: {answer}\ngoal {row['goal_dist_m']:.1f} m away",
                 color="black" if target == "trajectory" else TARGET_COLOURS[target])


def _legend_handles() -> list[Line2D]:
    return [Line2D([], [], label="robot at t (facing up)", **ROBOT),
            Line2D([], [], color="grey", label="goal position (colour: target)", **GOAL),
            Line2D([], [], marker="o", ls="-", color="lightgrey", markerfacecolor="tab:olive",
                   markeredgecolor="black", ms=7, label="waypoints 1-8 (trajectory rows)")]


def _drops(ax: Axes, counts: dict[str, Any]) -> None:
    """What each build stage removed, beside what it kept and added."""
    items = {DROP_LABELS.get(k.removeprefix("dropped_"), k.removeprefix("dropped_")): int(v)
             for k, v in counts.items() if k.startswith("dropped_") and isinstance(v, int)}
    if not items:
        ax.text(0.5, 0.5, "no drop counts in the metadata", ha="center", va="center",
                transform=ax.transAxes)
        ax.set_axis_off()
        return
    names = list(items)
    values = [items[n] for n in names]
    y = np.arange(len(names))
    ax.barh(y, values, color="tab:grey")
    ax.set_yticks(y, names)
    ax.invert_yaxis()
    for yi, v in enumerate(values):
        ax.text(v, yi, f" {v}", va="center", fontsize=10)
    ax.set_xlim(0, max(values) * 1.35 + 1)
    ax.set_xlabel("candidate rows dropped")
    kept = counts.get("candidates", "?")
    ax.set_title(f"dropped, of {kept} candidates")


def manifest_figure(df: pd.DataFrame, frames: str | Path | None = None, n_cards: int = 5,
                    seed: int = 0, title: str = "",
                    counts: dict[str, Any] | None = None) -> Figure:
    with plt.rc_context(FONT):  # type: ignore[arg-type]  # the stubs list rc keys as literals
        return _figure(df, Path(frames) if frames else None, n_cards, seed, title, counts or {})


def _figure(df: pd.DataFrame, frames: Path | None, n_cards: int, seed: int, title: str,
            counts: dict[str, Any]) -> Figure:
    cards = pick_cards(df, n_cards, seed)
    h = max((len(x) for x in df["history"]), default=0) if "history" in df else 0
    ncols = 4 if h else 3
    fig = plt.figure(figsize=(14, 4.9 + 3.5 * len(cards)), dpi=DPI)
    inch = 1 / fig.get_figheight()
    top = fig.add_gridspec(1, 4, left=0.05, right=0.97, top=1 - 1.0 * inch,
                           bottom=1 - 3.4 * inch, wspace=0.5, width_ratios=[1, 1.1, 1, 1.1])
    fig.suptitle(f"{title}  ({len(df)} rows, history h={h})", fontsize=14, y=1 - 0.2 * inch)

    ax = fig.add_subplot(top[0, 0])
    bins = np.linspace(0.0, max(1.0, float(df["goal_dist_m"].max())), 40)
    for target in TARGETS:
        d = df.loc[df["target"] == target, "goal_dist_m"].to_numpy()
        if d.size:
            ax.hist(d, bins=bins.tolist(), alpha=0.7, color=TARGET_COLOURS[target],
                    label=f"{target} ({d.size})")
    ax.set_xlabel("goal distance (m)")
    ax.set_ylabel("rows")
    ax.legend(fontsize=9)
    ax.set_title("goal distance by target")

    ax = fig.add_subplot(top[0, 1])
    traj = df[(df["target"] == "trajectory") & df["waypoints"].notna()]
    sample = traj.sample(n=min(len(traj), 2000), random_state=seed) if len(traj) else traj
    if len(sample):
        wp = np.stack(list(sample["waypoints"])).reshape(-1, 8, 2)
        k = np.broadcast_to(np.arange(1, 9), wp.shape[:2])
        sc = ax.scatter(-wp[..., 1].ravel(), wp[..., 0].ravel(), c=k.ravel(), s=3, alpha=0.5,
                        cmap=WAYPOINT_CMAP, vmin=1, vmax=8)
        bar = fig.colorbar(sc, ax=ax, ticks=[1, 4, 8], fraction=0.05, pad=0.02)
        bar.set_label("waypoint index")
        bar.solids.set_alpha(1.0)  # type: ignore[union-attr]
    ax.plot([0], [0], **ROBOT)
    ax.set_aspect("equal", adjustable="datalim")
    ax.grid(alpha=0.3)
    ax.set_xlabel("-y: right (m)")
    ax.set_ylabel("x: forward (m)")
    ax.set_title("waypoints, trajectory rows")

    ax = fig.add_subplot(top[0, 2])
    goals = df.sample(n=min(len(df), 3000), random_state=seed)
    gxy = np.stack(list(goals["goal_xy"]))
    for target in TARGETS:
        m = goals["target"].to_numpy() == target
        if m.any():
            ax.scatter(-gxy[m, 1], gxy[m, 0], s=3, alpha=0.4, color=TARGET_COLOURS[target],
                       label=target)
    ax.plot([0], [0], **ROBOT)
    ax.set_aspect("equal")
    ax.grid(alpha=0.3)
    ax.set_xlabel("-y: right (m)")
    ax.set_ylabel("x: forward (m)")
    ax.legend(fontsize=9, markerscale=4)
    ax.set_title("goal positions, body frame")

    _drops(fig.add_subplot(top[0, 3]), counts)

    if not len(cards):
        return fig
    body = fig.add_gridspec(len(cards), ncols, left=0.03, right=0.98, top=1 - 5.0 * inch,
                            bottom=0.5 * inch, hspace=0.55, wspace=0.32,
                            width_ratios=[1.6, 1, 1, 1.1] if h else [1, 1, 1.1])
    for i, (_, row) in enumerate(cards.iterrows()):
        flip = bool(row["flip"])
        modality = int(row["modality"])
        tag = (f"#{row['sample_id']} {row['split']}, goal {MODALITY_NAMES[modality]}"
               f"{', flipped' if flip else ''}")
        col = 0
        if h:
            hist = [int(k) for k in row["history"]]
            strip = _strip([_image(frames, row["traj_id"], k, flip) for k in hist])
            _show(fig.add_subplot(body[i, 0]), strip,
                  f"history t={', '.join(map(str, hist))} (oldest left)")
            col = 1
        _show(fig.add_subplot(body[i, col]), _image(frames, row["traj_id"], row["t"], flip),
              f"current {row['traj_id']} t={row['t']}\n{tag}")
        has_goal_image = modality in (5, 6)
        goal_img = (_image(frames, row["goal_traj_id"], row["goal_t"], flip)
                    if has_goal_image else None)
        goal_title = (f"goal view {row['goal_traj_id']} t={row['goal_t']}" if has_goal_image
                      else "goal view: none (pose goal)")
        _show(fig.add_subplot(body[i, col + 1]), goal_img, goal_title,
              empty="no goal image:\nthe goal is a coordinate" if not has_goal_image
              else "no image")
        _topdown(fig.add_subplot(body[i, col + 2]), row)
    fig.legend(handles=_legend_handles(), loc="center", ncol=3, frameon=False,
               bbox_to_anchor=(0.5, 1 - 4.2 * inch), fontsize=11,
               title="top-down plots (right column)")
    return fig
