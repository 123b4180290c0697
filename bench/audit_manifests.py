"""Audit: the shortcut and timing measures of docs/DESIGN.md ("Manifests"), recomputed from the
frame store's raw poses and index, for one or more manifests.

    python bench/audit_manifests.py --frames data/synth/frames/scand manifests/scand_*.parquet

Shares no code with the build: it reads the Parquet files with pandas and the pose tables with
pyarrow, and recomputes every figure from x, y and the index (robot, image topic). Prints one
table row per manifest. Works on manifests of any toolkit version (a column or metadata key that
is absent prints "-").
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import numpy as np
import pandas as pd
import pyarrow.parquet as pq


def load_store(frames: Path) -> tuple[pd.DataFrame, dict[str, pd.DataFrame]]:
    index = pd.read_parquet(frames / "index.parquet")
    poses = {tid: pq.read_table(frames / tid / "poses.parquet",
                                columns=["frame", "stamp_ns", "x_m", "y_m", "yaw_rad"]).to_pandas()
             for tid in index["traj_id"]}
    return index, poses


def audit(path: Path, index: pd.DataFrame, poses: dict[str, pd.DataFrame]) -> dict[str, object]:
    df = pd.read_parquet(path)
    meta = json.loads(pq.read_schema(path).metadata[b"gemnav"])
    cfg = meta["config"]
    robot = dict(zip(index["traj_id"], index["robot"], strict=True))
    group = dict(zip(index["traj_id"], index["source_group"], strict=True))
    xy = {k: v[["x_m", "y_m"]].to_numpy() for k, v in poses.items()}

    def disp(tids: pd.Series, a: np.ndarray, b: np.ndarray) -> np.ndarray:
        return np.array([np.hypot(*(xy[tid][j] - xy[tid][i]))
                         for tid, i, j in zip(tids, a, b, strict=True)])

    out: dict[str, object] = {"manifest": path.name, "rows": len(df)}
    val = df[df["split"] == "val"]
    val_groups = sorted({group[t] for t in val["traj_id"]})
    out["val_groups"] = len(val_groups)
    out["val_robots"] = ",".join(sorted({robot[t] for t in val["traj_id"]})) or "-"
    stop = df[df["target"] == "goal_reached"]
    out["stop_goal_t<=t"] = f"{(stop['goal_t'] <= stop['t']).mean():.1%}" if len(stop) else "-"
    for s in ("train", "val"):
        d = df[df["split"] == s]
        out[f"stop_share_{s}"] = f"{(d['target'] == 'goal_reached').mean():.1%}" if len(d) else "-"
    neg = df[df["target"] == "goal_unreachable"]
    cross = np.array([robot[a] != robot[b] for a, b in zip(neg["traj_id"], neg["goal_traj_id"],
                                                            strict=True)])
    out["neg_cross_robot"] = f"{cross.mean():.1%}" if len(neg) else "-"
    ev = df[df["eval_subset"]]
    twins = int(ev.duplicated(["traj_id", "t"]).sum())
    out["eval_rows"] = len(ev)
    out["eval_twin_pairs"] = twins
    out["eval_stop"] = int((ev["target"] == "goal_reached").sum())
    mods = ev["modality"].value_counts().reindex([4, 5, 6], fill_value=0)
    out["eval_mod_4/5/6"] = "/".join(str(int(v)) for v in mods)
    out["eval_robots"] = "/".join(f"{k}:{v}" for k, v in
                                  sorted(pd.Series([robot[t] for t in ev["traj_id"]])
                                         .value_counts().items()))
    traj = df[(df["target"] == "trajectory") & ~df["flip"]]
    # Goal distance recomputed from the poses (positives: goal_t on their own trajectory).
    dist = disp(traj["traj_id"], traj["t"].to_numpy(), traj["goal_t"].to_numpy())
    if cfg.get("sampler") == "distance" and len(dist):
        out["goal_0.5-2m"] = f"{((dist >= 0.5) & (dist < 2)).mean():.1%}"
        out["goal_mean_m"] = f"{dist.mean():.2f}"
    radius = float(cfg.get("goal_radius_m", 0.5))
    out["traj_goal_in_radius"] = f"{(dist <= radius).mean():.1%}" if len(dist) else "-"
    # Standing: the robot moves < 0.2 m over the 8-waypoint horizon (poses at t + 8 sigma s).
    sigma = int(cfg["sigma_frames"])
    n_of = {k: len(v) for k, v in xy.items()}
    end = np.minimum(traj["t"].to_numpy() + 8 * sigma,
                     np.array([n_of[t] - 1 for t in traj["traj_id"]]))
    move = disp(traj["traj_id"], traj["t"].to_numpy(), end)
    out["standing<0.2m"] = f"{(move < 0.2).mean():.1%}" if len(move) else "-"
    n_frames = int(index["n_frames"].sum())
    out["rows/frame"] = f"{(~df['flip']).sum() / n_frames:.2f}"
    # Waypoint timing: the time span of sigma frames (ms) at the rows' t.
    st = {k: v["stamp_ns"].to_numpy() for k, v in poses.items()}
    spans = np.array([(st[tid][min(i + sigma, n_of[tid] - 1)] - st[tid][i]) / 1e6
                      for tid, i in zip(traj["traj_id"], traj["t"], strict=True)])
    out["sigma_span_ms"] = f"{spans.min():.0f}-{spans.max():.0f}" if len(spans) else "-"
    # Waypoint timing: stored waypoints against the poses interpolated at the exact times
    # stamp(t) + k * sigma / rate (np.interp), in metres.
    rate = float(cfg.get("rate_hz") or index["rate_hz"].iloc[0])     # old manifests: the index
    errs = []
    for tid, t, wp in zip(traj["traj_id"], traj["t"], traj["waypoints"], strict=True):
        if wp is None:
            continue
        s_, p_ = st[tid], poses[tid]
        times = s_[t] + np.round(np.arange(1, 9) * sigma * 1e9 / rate)
        if times[-1] > s_[-1]:
            continue
        gx = np.interp(times, s_, p_["x_m"].to_numpy()) - xy[tid][t, 0]
        gy = np.interp(times, s_, p_["y_m"].to_numpy()) - xy[tid][t, 1]
        yaw = float(p_["yaw_rad"].iloc[t]) if "yaw_rad" in p_ else 0.0
        c, sn = np.cos(yaw), np.sin(yaw)
        w = np.asarray(wp, dtype=np.float64)
        errs.append(np.hypot(w[0::2] - (c * gx + sn * gy), w[1::2] - (c * gy - sn * gx)).max())
    out["wp_err_vs_exact_time_m"] = (f"max {max(errs):.3f} mean {np.mean(errs):.4f}"
                                     if errs else "-")
    counts = meta.get("counts", {})
    out["split_fp"] = meta.get("split", {}).get("fingerprint", "-")
    out["neg_fallbacks"] = counts.get("negatives_fallback", "-")
    return out


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--frames", required=True, type=Path)
    ap.add_argument("manifests", nargs="+", type=Path)
    ap.add_argument("--json", action="store_true")
    args = ap.parse_args()
    index, poses = load_store(args.frames)
    rows = [audit(m, index, poses) for m in args.manifests]
    if args.json:
        print(json.dumps(rows, indent=2))
        return
    for r in rows:
        print(r["manifest"])
        for k, v in r.items():
            if k != "manifest":
                print(f"  {k:22s} {v}")


if __name__ == "__main__":
    main()
