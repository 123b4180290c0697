"""The audit's ``--plot``: the closest val/train frame pairs side by side (matplotlib, Agg)."""

from __future__ import annotations

from pathlib import Path
from typing import Any

import cv2
import numpy as np

from gemnav_data.framestore import FrameStore, frame_name


def _rgb(store: FrameStore, ref: dict[str, Any]) -> np.ndarray:
    img = cv2.imread(str(store.root / ref["traj_id"] / frame_name(int(ref["frame"]))))
    if img is None:
        return np.zeros((8, 8, 3), np.uint8)
    return np.asarray(cv2.cvtColor(img, cv2.COLOR_BGR2RGB))


def plot_pairs(reports: list[dict[str, Any]], stores: dict[str, FrameStore],
               out: Path) -> None:
    """One row per pair (val frame left, its nearest train frame right), closest first."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    rows = [(r, p) for r in reports for p in r["near_duplicates"]["worst"]]
    n = max(1, len(rows))
    fig, axes = plt.subplots(n, 2, figsize=(7.0, 2.3 * n), squeeze=False)
    for ax in axes.ravel():
        ax.axis("off")
    if not rows:
        axes[0, 0].text(0.0, 0.5, "no val/train frame pairs to show", fontsize=10)
    for i, (r, p) in enumerate(rows):
        store = stores[r["corpus"]]
        near = p["distance"] <= r["near_duplicates"]["max_distance"]
        for j, side in enumerate(("val", "train")):
            ax = axes[i, j]
            ax.imshow(_rgb(store, p[side]))
            ax.set_title(f"{side} {p[side]['traj_id']} f{p[side]['frame']}", fontsize=7)
        axes[i, 0].text(1.02, 0.5, f"d={p['distance']}" + (" NEAR" if near else ""),
                        transform=axes[i, 0].transAxes, fontsize=9,
                        color="red" if near else "black", va="center")
    fig.suptitle("audit: closest val/train frame pairs (Hamming distance of 64-bit pHash)",
                 fontsize=9)
    fig.tight_layout()
    fig.savefig(out, format="png", dpi=110)
    plt.close(fig)
