"""Every manifest rule of docs/DESIGN.md ("Manifests"), recomputed from the raw poses with code
that shares nothing with the build (pyarrow tables, plain numpy loops), and each shortcut edited
back into a manifest to watch ``validate`` fail."""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd
import pyarrow as pa
import pyarrow.parquet as pq
import pytest
from manifest_fixtures import walk, write_store

from gemnav_data.cli import main
from gemnav_data.manifest import META_KEY
from gemnav_data.validation import run_checks

SPOT = [f"spot_bag{i}" for i in range(5)]
JACKAL = [f"jackal_bag{i}" for i in range(4)]
VAL = ["spot_bag0", "spot_bag1", "jackal_bag0", "jackal_bag1"]


def two_robot_store(root: Path, groups: list[str], n_frames: int = 420,
                    rate_hz: float = 20.0) -> Path:
    rng = np.random.default_rng(7)
    trajs = [(f"{g}_000", g, *walk(rng, n_frames)) for g in groups]
    write_store(root, trajs, rate_hz=rate_hz)
    index = pd.read_parquet(root / "index.parquet")
    index["robot"] = [g.split("_")[0] for g in index["source_group"]]
    index["image_topic"] = ["/cam_" + r for r in index["robot"]]
    index.to_parquet(root / "index.parquet")
    return root


@pytest.fixture(scope="module")
def store(tmp_path_factory: pytest.TempPathFactory) -> Path:
    return two_robot_store(tmp_path_factory.mktemp("frames") / "scand", SPOT + JACKAL)


@pytest.fixture(scope="module")
def val_list(store: Path) -> Path:
    f = store.parent / "val.txt"
    f.write_text("# pinned\n" + "\n".join(VAL) + "\n")
    return f


def build(store: Path, out: Path, *flags: str) -> Path:
    assert main(["build", "--frames", str(store), "--out", str(out), "--quiet", *flags]) == 0
    return out


@pytest.fixture(scope="module")
def manifest(store: Path, val_list: Path, tmp_path_factory: pytest.TempPathFactory) -> Path:
    return build(store, tmp_path_factory.mktemp("m") / "m.parquet", "--val-groups",
                 str(val_list), "--neg-frac", "0.4")


def raw(store: Path) -> dict[str, dict[str, np.ndarray]]:
    """x, y, yaw, stamp_ns of every trajectory, read straight from the pose tables."""
    out = {}
    for tid in pd.read_parquet(store / "index.parquet")["traj_id"]:
        t = pq.read_table(store / tid / "poses.parquet").to_pandas()
        out[tid] = {k: t[k].to_numpy() for k in ("x_m", "y_m", "yaw_rad", "stamp_ns")}
    return out


def load(path: Path) -> tuple[pd.DataFrame, dict[str, Any]]:
    return pd.read_parquet(path), json.loads(pq.read_schema(path).metadata[META_KEY])


def failed(path: Path, store: Path) -> set[str]:
    return {c.name for c in run_checks(path, store) if not c.ok}


def rewrite(path: Path, out: Path, df: pd.DataFrame | None = None,
            meta: dict[str, Any] | None = None) -> Path:
    """The manifest with its table replaced by ``df`` (same schema) and/or its metadata."""
    tab = pq.read_table(path)
    blob = tab.schema.metadata[META_KEY] if meta is None else json.dumps(meta).encode()
    if df is not None:
        tab = pa.Table.from_pandas(df.reset_index(drop=True), schema=tab.schema.remove_metadata(),
                                   preserve_index=False)
    pq.write_table(tab.replace_schema_metadata({META_KEY: blob}), out)
    return out


def dist(p: dict[str, np.ndarray], a: int, b: int) -> float:
    return float(np.hypot(p["x_m"][b] - p["x_m"][a], p["y_m"][b] - p["y_m"][a]))


# --- splits -----------------------------------------------------------------------------------


def test_split_ignores_every_sampling_setting(store: Path, tmp_path: Path) -> None:
    blocks = []
    for i, flags in enumerate([[], ["--seed", "7"], ["--seed", "8", "--mix", "0,0,1"],
                               ["--history", "4", "--sampler", "frame"], ["--stride", "1"]]):
        _, meta = load(build(store, tmp_path / f"{i}.parquet", *flags))
        blocks.append(meta["split"])
    assert all(b == blocks[0] for b in blocks)
    _, other = load(build(store, tmp_path / "s.parquet", "--split-seed", "5"))
    assert other["split"]["split_seed"] == 5 and blocks[0]["split_seed"] == 0


def test_adding_or_removing_a_bag_moves_no_other_bag(tmp_path: Path) -> None:
    groups = [f"bag{i:02d}" for i in range(14)]
    full = two_robot_store(tmp_path / "a" / "scand", groups, n_frames=200)
    less = two_robot_store(tmp_path / "b" / "scand", groups[:-1], n_frames=200)
    more = two_robot_store(tmp_path / "c" / "scand", [*groups, "bag_new"], n_frames=200)
    sides = []
    for s in (full, less, more):
        _, meta = load(build(s, s.parent / "m.parquet", "--val-frac", "0.3"))
        sides.append(set(meta["split"]["val_groups"]))
    common = set(groups[:-1])
    assert sides[0] & common == sides[1] & common == sides[2] & common
    assert sides[0]                                  # the rule put something in val


def test_split_command_and_val_groups(store: Path, tmp_path: Path,
                                      capsys: pytest.CaptureFixture[str]) -> None:
    out = tmp_path / "val.txt"
    assert main(["split", "--frames", str(store), "--val-frac", "0.1", "--out", str(out)]) == 0
    text = out.read_text()
    assert "split_seed 0" in text and "val_frac 0.1" in text and "frame store" in text
    names = [ln for ln in text.splitlines() if ln and not ln.startswith("#")]
    assert sum(n.startswith("spot") for n in names) == 1   # round(0.1 * 5) raised to 1
    assert sum(n.startswith("jackal") for n in names) == 1
    assert main(["split", "--frames", str(store), "--val-frac", "0.1", "--out", str(out)]) == 2
    assert "--overwrite" in capsys.readouterr().err
    df, meta = load(build(store, tmp_path / "m.parquet", "--val-groups", str(out)))
    assert sorted(set(df.loc[df["split"] == "val", "traj_id"].str[:-4])) == sorted(names)
    assert meta["split"]["rule"] == "list" and meta["split"]["val_groups"] == sorted(names)
    assert main(["inspect", str(tmp_path / "m.parquet")]) == 0
    assert meta["split"]["fingerprint"] in capsys.readouterr().out
    bad = tmp_path / "bad.txt"
    bad.write_text("spot_bag0\nspot_bag77\n")
    assert main(["build", "--frames", str(store), "--out", str(tmp_path / "x.parquet"),
                 "--val-groups", str(bad)]) == 2
    assert "spot_bag77" in capsys.readouterr().err


def test_a_split_missing_a_robot_is_warned(store: Path, tmp_path: Path,
                                           capsys: pytest.CaptureFixture[str]) -> None:
    only_spot = tmp_path / "v.txt"
    only_spot.write_text("spot_bag0\nspot_bag1\n")
    build(store, tmp_path / "m.parquet", "--val-groups", str(only_spot))
    err = capsys.readouterr().err
    assert "robot 'jackal' (4 bags) has no bag in val" in err and "gemnav-data split" in err


# --- shortcuts in the rows --------------------------------------------------------------------


def test_stop_rows_goal_strictly_after_t_inside_the_radius(manifest: Path, store: Path) -> None:
    df, meta = load(manifest)
    poses = raw(store)
    stop = df[df["target"] == "goal_reached"]
    assert len(stop) > 20
    for tid, t, g in zip(stop["traj_id"], stop["t"], stop["goal_t"], strict=True):
        p = poses[tid]
        assert g > t
        assert all(dist(p, t, j) < meta["config"]["goal_radius_m"] for j in range(t + 1, g + 1))


def test_negatives_same_robot_and_pos_goal_t(manifest: Path, store: Path) -> None:
    df, meta = load(manifest)
    poses = raw(store)
    robot = {t: t.split("_")[0] for t in poses}
    neg = df[df["target"] == "goal_unreachable"]
    assert len(neg) > 20
    assert (neg["traj_id"].map(robot) == neg["goal_traj_id"].map(robot)).all()
    assert meta["counts"]["negatives_fallback"] == 0
    for _, r in neg.iterrows():
        p, t, g = poses[r["traj_id"]], r["t"], r["pos_goal_t"]
        dx, dy = p["x_m"][g] - p["x_m"][t], p["y_m"][g] - p["y_m"][t]
        c, s = np.cos(p["yaw_rad"][t]), np.sin(p["yaw_rad"][t])
        sign = -1.0 if r["flip"] else 1.0
        np.testing.assert_allclose(r["goal_xy"], [c * dx + s * dy, sign * (c * dy - s * dx)],
                                   atol=1e-4)
    pos = df[df["target"] != "goal_unreachable"]
    assert (pos["pos_goal_t"] == pos["goal_t"]).all()


def test_negative_fallback_is_counted(store: Path, tmp_path: Path) -> None:
    one_jackal = tmp_path / "v.txt"
    one_jackal.write_text("spot_bag0\nspot_bag1\njackal_bag0\n")
    df, meta = load(build(store, tmp_path / "m.parquet", "--val-groups", str(one_jackal),
                          "--neg-frac", "0.5"))
    neg = df[(df["target"] == "goal_unreachable") & ~df["flip"]]
    cross = neg["traj_id"].str[:4] != neg["goal_traj_id"].str[:4]
    # Only the lone val jackal bag falls back, and every fallback is counted.
    assert (neg.loc[cross, "traj_id"].str.startswith("jackal_bag0")).all()
    assert meta["counts"]["negatives_fallback"] == int(cross.sum()) > 0


@pytest.mark.parametrize("frac", [0.1, 0.25])
def test_stop_share_hit_after_filtering_per_split(store: Path, val_list: Path, tmp_path: Path,
                                                  frac: float) -> None:
    df, _ = load(build(store, tmp_path / "m.parquet", "--val-groups", str(val_list),
                       "--stop-frac", str(frac)))
    for split in ("train", "val"):
        d = df[(df["split"] == split) & ~df["flip"]]
        stops = int((d["target"] == "goal_reached").sum())
        assert abs(stops - frac * len(d)) <= 0.5, (split, stops, len(d))


@pytest.mark.parametrize("size", [500, 90])
def test_eval_subset_one_row_per_sample_balanced(store: Path, val_list: Path, tmp_path: Path,
                                                 size: int) -> None:
    df, _ = load(build(store, tmp_path / "m.parquet", "--val-groups", str(val_list),
                       "--eval-size", str(size)))
    ev = df[df["eval_subset"]]
    assert not ev.duplicated(["traj_id", "t"]).any()
    assert ev["flip"].any() and (~ev["flip"]).any()    # either twin may represent a sample
    val = df[(df["split"] == "val") & ~df["flip"]]
    assert len(ev) == min(size, len(val))
    by_mod = ev["modality"].value_counts()
    avail_mod = val["modality"].value_counts()
    for m, c in by_mod.items():     # a modality below the largest share ran out of samples
        assert c == avail_mod[m] or c >= by_mod.max() - 1
    for m in (4, 5, 6):
        robots = ev.loc[ev["modality"] == m, "traj_id"].str[:4].value_counts()
        avail = val.loc[val["modality"] == m, "traj_id"].str[:4].value_counts()
        for r, c in robots.items():
            assert c == avail[r] or c >= robots.max() - 1


def test_goal_distance_histogram_and_drop_counts(manifest: Path, store: Path,
                                                 tmp_path: Path) -> None:
    df, meta = load(manifest)
    poses = raw(store)
    c = meta["counts"]
    orig = df[~df["flip"]]
    plan = orig[orig["target"] != "goal_reached"]
    d = np.array([dist(poses[tid], t, g) for tid, t, g in
                  zip(plan["traj_id"], plan["t"], plan["pos_goal_t"], strict=True)])
    hist = np.histogram(np.clip(d, 0, 15), bins=np.arange(16))[0]
    assert hist.tolist() == c["goal_dist_hist_m"]["trajectory"]
    drops = sum(v for k, v in c.items() if k.startswith("dropped_"))
    assert c["candidates"] - drops == len(orig) and c["dropped_far_goal"] > 0
    assert meta["config"]["far_goal"] == "drop" and c["redraws"] == 0
    # redraw keeps more rows and shifts goals short: the distortion the setting makes explicit
    rd, rmeta = load(build(store, tmp_path / "r.parquet", "--far-goal", "redraw"))
    rplan = rd[~rd["flip"] & (rd["target"] != "goal_reached")]
    assert rmeta["counts"]["redraws"] > 0 and len(rplan) > len(plan)
    assert (rplan["goal_dist_m"] < 2).mean() > (plan["goal_dist_m"] < 2).mean()
    _, tmeta = load(build(store, tmp_path / "t.parquet", "--far-goal", "truncate"))
    assert tmeta["counts"]["dropped_far_goal"] < c["dropped_far_goal"]
    assert failed(tmp_path / "r.parquet", store) == set() == failed(tmp_path / "t.parquet", store)


def test_standing_rows_counted_and_optionally_dropped(manifest: Path, store: Path,
                                                      tmp_path: Path) -> None:
    df, meta = load(manifest)
    poses = raw(store)
    sigma = meta["config"]["sigma_frames"]

    def standing(d: pd.DataFrame) -> np.ndarray:
        return np.array([max(dist(poses[tid], t, t + k * sigma) for k in range(1, 9)) < 0.2
                         for tid, t in zip(d["traj_id"], d["t"], strict=True)])

    plan = df[~df["flip"] & (df["target"] != "goal_reached")]
    assert int(standing(plan).sum()) == meta["counts"]["standing_rows"] > 0
    df0, meta0 = load(build(store, tmp_path / "m.parquet", "--standing-keep", "0"))
    plan0 = df0[~df0["flip"] & (df0["target"] != "goal_reached")]
    assert not standing(plan0).any() and meta0["counts"]["dropped_standing"] > 0


def test_frame_sampler_goals_lie_outside_the_stop_radius(store: Path, tmp_path: Path) -> None:
    df, _ = load(build(store, tmp_path / "f.parquet", "--sampler", "frame"))
    poses = raw(store)
    plan = df[df["target"] != "goal_reached"]
    d = [dist(poses[tid], t, g) for tid, t, g in
         zip(plan["traj_id"], plan["t"], plan["pos_goal_t"], strict=True)]
    assert min(d) > 0.5
    assert ((plan["pos_goal_t"] - plan["t"]) % 4 == 0).all()


def test_stride_defaults_to_sigma(manifest: Path, store: Path) -> None:
    df, meta = load(manifest)
    assert meta["config"]["stride"] == meta["config"]["sigma_frames"] == 4
    assert (df["t"] % 4 == 0).all()
    n = pd.read_parquet(store / "index.parquet")["n_frames"]
    assert meta["counts"]["candidates"] == int(((n + 3) // 4).sum())


# --- time -------------------------------------------------------------------------------------


def test_uneven_rate_warns_and_waypoints_use_exact_times(tmp_path: Path,
                                                         capsys: pytest.CaptureFixture[str]
                                                         ) -> None:
    root = two_robot_store(tmp_path / "scand", ["spot_a", "spot_b"], n_frames=300, rate_hz=16.0)
    df, meta = load(build(root, tmp_path / "m.parquet", "--history", "2"))
    assert "mean frame rate differs from rate_hz 20.0" in capsys.readouterr().err
    assert meta["timing"]["rate_mismatch_trajectories"] == 2
    assert meta["timing"]["history_stride_s"] == 0.05
    assert meta["timing"]["history_stride_s_median"] == pytest.approx(1 / 16)
    poses = raw(root)
    rows = df[df["waypoints"].notna() & ~df["flip"]].head(60)
    for _, r in rows.iterrows():
        p, t = poses[r["traj_id"]], r["t"]
        times = p["stamp_ns"][t] + np.arange(1, 9) * 200_000_000      # sigma 4 at 20 Hz
        gx = np.interp(times, p["stamp_ns"], p["x_m"]) - p["x_m"][t]
        gy = np.interp(times, p["stamp_ns"], p["y_m"]) - p["y_m"][t]
        c, s = np.cos(p["yaw_rad"][t]), np.sin(p["yaw_rad"][t])
        np.testing.assert_allclose(r["waypoints"][0::2], c * gx + s * gy, atol=1e-4)
        np.testing.assert_allclose(r["waypoints"][1::2], c * gy - s * gx, atol=1e-4)
    assert failed(tmp_path / "m.parquet", root) == set()


# --- validate fails each shortcut edited back in ----------------------------------------------


def test_validate_passes_the_built_manifest(manifest: Path, store: Path) -> None:
    assert failed(manifest, store) == set()


def test_stop_goal_at_t_fails(manifest: Path, store: Path, tmp_path: Path) -> None:
    df, _ = load(manifest)
    i = df.index[df["target"] == "goal_reached"][:6]
    df.loc[i, "goal_t"] = df.loc[i, "t"]
    df.loc[i, "pos_goal_t"] = df.loc[i, "t"]
    assert "goal_ahead" in failed(rewrite(manifest, tmp_path / "e.parquet", df), store)


def test_cross_robot_negative_fails(manifest: Path, store: Path, tmp_path: Path) -> None:
    df, _ = load(manifest)
    i = df.index[(df["target"] == "goal_unreachable") & (df["split"] == "val")
                 & df["traj_id"].str.startswith("spot")][0]
    df.loc[i, "goal_traj_id"] = "jackal_bag1_000"      # val, another bag, but another robot
    df.loc[i, "goal_t"] = 3
    assert failed(rewrite(manifest, tmp_path / "e.parquet", df), store) >= {"negative_kind"}


def test_edited_pos_goal_t_fails(manifest: Path, store: Path, tmp_path: Path) -> None:
    df, _ = load(manifest)
    i = df.index[df["target"] == "goal_unreachable"][0]
    df.loc[i, "pos_goal_t"] += 6
    assert "goal_geometry" in failed(rewrite(manifest, tmp_path / "e.parquet", df), store)


def test_stop_share_off_fails(manifest: Path, store: Path, tmp_path: Path) -> None:
    df, _ = load(manifest)
    stop = df.index[(df["target"] == "goal_reached") & (df["split"] == "train")]
    df = df.drop(stop[: len(stop) // 2])          # half the stop rows (twins go together)
    assert "stop_share" in failed(rewrite(manifest, tmp_path / "e.parquet", df), store)


def test_both_twins_in_eval_fails(manifest: Path, store: Path, tmp_path: Path) -> None:
    df, _ = load(manifest)
    i = df.index[df["eval_subset"]][0]
    twin = i + 1 if not df.loc[i, "flip"] else i - 1
    df.loc[twin, "eval_subset"] = True
    assert "eval_subset" in failed(rewrite(manifest, tmp_path / "e.parquet", df), store)


def test_split_metadata_edit_fails(manifest: Path, store: Path, tmp_path: Path) -> None:
    _, meta = load(manifest)
    meta["split"]["val_groups"] = meta["split"]["val_groups"][:-1]
    assert "splits" in failed(rewrite(manifest, tmp_path / "e.parquet", meta=meta), store)


def test_goal_inside_the_radius_and_standing_edits_fail(manifest: Path, store: Path,
                                                        tmp_path: Path) -> None:
    _, meta = load(manifest)
    meta["config"]["goal_radius_m"] = 3.0     # the goals now lie inside the stated radius
    assert "goal_outside_radius" in failed(rewrite(manifest, tmp_path / "a.parquet",
                                                   meta=meta), store)
    _, meta = load(manifest)
    meta["config"]["standing_keep"] = 0.0     # standing rows present although dropped
    assert "standing" in failed(rewrite(manifest, tmp_path / "b.parquet", meta=meta), store)


def test_a_store_with_unordered_stamps_is_refused(tmp_path: Path,
                                                  capsys: pytest.CaptureFixture[str]) -> None:
    root = two_robot_store(tmp_path / "scand", ["spot_a", "spot_b"], n_frames=100)
    path = root / "spot_a_000" / "poses.parquet"
    tab = pq.read_table(path)
    stamps = tab.column("stamp_ns").to_numpy().copy()
    stamps[40] = stamps[39]
    pq.write_table(tab.set_column(tab.schema.get_field_index("stamp_ns"), "stamp_ns",
                                  pa.array(stamps)), path)
    assert main(["build", "--frames", str(root), "--out", str(tmp_path / "m.parquet")]) == 2
    err = capsys.readouterr().err
    assert "spot_a_000" in err and "not strictly increasing" in err
